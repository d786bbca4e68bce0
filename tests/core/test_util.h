/* Helpers shared by the cmocka unit tests. Include after <cmocka.h>. */
#ifndef PEARLRIG_TEST_UTIL_H
#define PEARLRIG_TEST_UTIL_H

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* cmocka 1.1 compares floats only; doubles need their full precision. NaN never passes. */
#define assert_double_equal(a, b, eps)                                                   \
	do {                                                                             \
		double a_ = (a), b_ = (b), e_ = (eps);                                   \
		if (!(fabs(a_ - b_) <= e_))                                              \
			fail_msg("%s = %.17g, expected %.17g (tolerance %g)", #a, a_, b_, e_); \
	} while (0)

/* A fresh directory under /tmp for one test (free the returned path with
 * test_remove_temp_dir). */
static inline char *test_make_temp_dir(void)
{
	char tmpl[] = "/tmp/pearlrig-test-XXXXXX";
	char *dir = mkdtemp(tmpl);

	assert_non_null(dir);
	return strdup(dir);
}

static inline void test_remove_temp_dir(char *dir)
{
	char cmd[512];

	snprintf(cmd, sizeof(cmd), "rm -rf '%s'", dir);
	assert_int_equal(system(cmd), 0);
	free(dir);
}

#endif
