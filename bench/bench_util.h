/* Timing helpers for the benchmarks: monotonic clock, medians. Benchmarks print; they never
 * pass or fail on time. */
#ifndef PEARLRIG_BENCH_UTIL_H
#define PEARLRIG_BENCH_UTIL_H

#include <stdlib.h>
#include <time.h>

static inline double bench_now_s(void)
{
	struct timespec t;

	clock_gettime(CLOCK_MONOTONIC, &t);
	return t.tv_sec + 1e-9 * t.tv_nsec;
}

static int bench_compare_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;

	return (x > y) - (x < y);
}

/* Median of n samples (sorts them). */
static inline double bench_median(double *samples, int n)
{
	qsort(samples, n, sizeof(*samples), bench_compare_double);
	return n % 2 ? samples[n / 2] : 0.5 * (samples[n / 2 - 1] + samples[n / 2]);
}

#endif
