/* Tests for core/rng.c: reference outputs, reproducibility, streams and distributions. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>

#include "rng.h"

#define SAMPLES 1000000

/* rotl(s[1] * 5, 7) * 9 with s[1] = 2 is rotl(10, 7) * 9 = 1280 * 9; the update leaves s[1] = 0. */
static void test_known_state(void **state)
{
	struct rng rng = { .s = { 1, 2, 3, 4 } };

	(void)state;
	assert_int_equal(rng_next(&rng), 11520);
	assert_int_equal(rng_next(&rng), 0);
}

/* The same outputs through the double mappings: 11520 >> 11 = 5, then 0. */
static void test_uniform_mapping(void **state)
{
	struct rng a = { .s = { 1, 2, 3, 4 } };
	struct rng b = a;

	(void)state;
	assert_true(rng_uniform(&a) == 5 * 0x1.0p-53);
	assert_true(rng_uniform(&a) == 0.0);
	assert_true(rng_uniform_pos(&b) == 6 * 0x1.0p-53);
	assert_true(rng_uniform_pos(&b) == 0x1.0p-53);
}

/* splitmix64 from 0 gives 0xe220a8397b1dcdaf, 0x6e789e6aa1b965f4, ... (reference vectors). */
static void test_seed_splitmix(void **state)
{
	struct rng rng;

	(void)state;
	rng_seed(&rng, 0);
	assert_true(rng.s[0] == 0xe220a8397b1dcdafULL);
	assert_true(rng.s[1] == 0x6e789e6aa1b965f4ULL);
	assert_true(rng.s[2] == 0x06c45d188009454fULL);
	assert_true(rng.s[3] == 0xf88bb8a8724c81ecULL);
}

static void test_same_seed_same_sequence(void **state)
{
	struct rng a, b;
	int i;

	(void)state;
	rng_seed(&a, 12345);
	rng_seed(&b, 12345);
	for (i = 0; i < 1000; i++)
		assert_true(rng_next(&a) == rng_next(&b));
}

static void test_different_seeds_differ(void **state)
{
	struct rng a, b;
	int i, same = 0;

	(void)state;
	rng_seed(&a, 1);
	rng_seed(&b, 2);
	for (i = 0; i < 1000; i++)
		same += rng_next(&a) == rng_next(&b);
	assert_int_equal(same, 0);
}

static void test_stream_reproducible(void **state)
{
	struct rng a, b;
	int i;

	(void)state;
	rng_stream(&a, 99, 7);
	rng_stream(&b, 99, 7);
	for (i = 0; i < 1000; i++)
		assert_true(rng_next(&a) == rng_next(&b));
}

/* Neighbouring streams share no outputs, nor a shifted copy of each other's sequence. */
static void test_streams_differ(void **state)
{
	enum { STREAMS = 16, N = 256 };
	static uint64_t out[STREAMS][N];
	struct rng rng;
	int i, j, a, b, same = 0;

	(void)state;
	for (i = 0; i < STREAMS; i++) {
		rng_stream(&rng, 42, (uint64_t)i);
		for (j = 0; j < N; j++)
			out[i][j] = rng_next(&rng);
	}
	for (a = 0; a < STREAMS; a++)
		for (b = a + 1; b < STREAMS; b++)
			for (i = 0; i < N; i++)
				for (j = 0; j < N; j++)
					same += out[a][i] == out[b][j];
	assert_int_equal(same, 0);
}

static void test_stream_seed_matters(void **state)
{
	struct rng a, b;

	(void)state;
	rng_stream(&a, 1, 0);
	rng_stream(&b, 2, 0);
	assert_true(rng_next(&a) != rng_next(&b));
}

static void test_uniform_range_and_mean(void **state)
{
	struct rng rng;
	double sum = 0, se = sqrt(1.0 / 12.0 / SAMPLES);
	int i;

	(void)state;
	rng_seed(&rng, 2024);
	for (i = 0; i < SAMPLES; i++) {
		double u = rng_uniform(&rng);

		assert_true(u >= 0.0 && u < 1.0);
		sum += u;
	}
	assert_true(fabs(sum / SAMPLES - 0.5) < 4 * se);
}

static void test_uniform_pos_range_and_mean(void **state)
{
	struct rng rng;
	double sum = 0, se = sqrt(1.0 / 12.0 / SAMPLES);
	int i;

	(void)state;
	rng_seed(&rng, 2025);
	for (i = 0; i < SAMPLES; i++) {
		double u = rng_uniform_pos(&rng);

		assert_true(u > 0.0 && u <= 1.0);
		sum += u;
	}
	assert_true(fabs(sum / SAMPLES - 0.5) < 4 * se);
}

static void test_gaussian_moments(void **state)
{
	struct rng rng;
	double sum = 0, sum2 = 0, mean, var;
	int i;

	(void)state;
	rng_seed(&rng, 7);
	for (i = 0; i < SAMPLES; i++) {
		double g = rng_gaussian(&rng);

		assert_true(isfinite(g));
		sum += g;
		sum2 += g * g;
	}
	mean = sum / SAMPLES;
	var = (sum2 - SAMPLES * mean * mean) / (SAMPLES - 1);
	assert_true(fabs(mean) < 4 * sqrt(1.0 / SAMPLES));
	assert_true(fabs(var - 1.0) < 4 * sqrt(2.0 / SAMPLES));
}

/* No cached second value: each gaussian consumes exactly two outputs. */
static void test_gaussian_consumes_two(void **state)
{
	struct rng a, b;
	int i;

	(void)state;
	rng_seed(&a, 5);
	rng_seed(&b, 5);
	for (i = 0; i < 3; i++)
		rng_gaussian(&a);
	for (i = 0; i < 6; i++)
		rng_next(&b);
	assert_true(rng_next(&a) == rng_next(&b));
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_known_state),
		cmocka_unit_test(test_uniform_mapping),
		cmocka_unit_test(test_seed_splitmix),
		cmocka_unit_test(test_same_seed_same_sequence),
		cmocka_unit_test(test_different_seeds_differ),
		cmocka_unit_test(test_stream_reproducible),
		cmocka_unit_test(test_streams_differ),
		cmocka_unit_test(test_stream_seed_matters),
		cmocka_unit_test(test_uniform_range_and_mean),
		cmocka_unit_test(test_uniform_pos_range_and_mean),
		cmocka_unit_test(test_gaussian_moments),
		cmocka_unit_test(test_gaussian_consumes_two),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
