/* Helpers shared by the cmocka unit tests. Include after <cmocka.h>. */
#ifndef PEARLRIG_TEST_UTIL_H
#define PEARLRIG_TEST_UTIL_H

#include <errno.h>
#include <math.h>

/* cmocka 1.1 compares floats only; doubles need their full precision. NaN never passes. */
#define assert_double_equal(a, b, eps)                                                   \
	do {                                                                             \
		double a_ = (a), b_ = (b), e_ = (eps);                                   \
		if (!(fabs(a_ - b_) <= e_))                                              \
			fail_msg("%s = %.17g, expected %.17g (tolerance %g)", #a, a_, b_, e_); \
	} while (0)

#endif
