/* Tests for core/film_stack.c: layer validation and the stack-file parser. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <complex.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "film_stack.h"

#define ORIGIN "t.stack"

static const char example[] =
	"ambient   1.0                  # n [k]   incident medium\n"
	"layer     1.68  0   360        # n k thickness_nm\n"
	"layer     1.43  0   20\n"
	"repeat    50                   # repeats the lines up to the matching 'end'; may nest\n"
	"  layer   1.68  0   360\n"
	"  layer   1.43  0   20\n"
	"end\n"
	"substrate 1.53  0              # n [k]   exit medium\n";

static double complex make_index(double n, double k)
{
	double complex z;

	((double *)&z)[0] = n;
	((double *)&z)[1] = k;
	return z;
}

static void assert_layer(const struct film_stack *s, int i, double n, double k, double d)
{
	assert_true(i < s->layer_count);
	assert_true(creal(s->layers[i].index) == n);
	assert_true(cimag(s->layers[i].index) == k);
	assert_true(s->layers[i].thickness_nm == d);
}

/* Parses text expecting failure on `line` with a message mentioning `what`. */
static void expect_error(const char *text, int line, const char *what)
{
	struct film_stack s;
	char err[256], prefix[64];
	int ret;

	ret = film_stack_parse(&s, text, ORIGIN, err, sizeof(err));
	snprintf(prefix, sizeof(prefix), ORIGIN ":%d: ", line);
	if (ret != -EINVAL || strncmp(err, prefix, strlen(prefix)) || !strstr(err, what))
		print_error("got %d \"%s\"; wanted \"%s...%s...\"\n", ret, err, prefix, what);
	assert_int_equal(ret, -EINVAL);
	assert_int_equal(strncmp(err, prefix, strlen(prefix)), 0);
	assert_non_null(strstr(err, what));
	assert_int_equal(s.layer_count, 0);
	film_stack_free(&s);
}

static void parse_ok(struct film_stack *s, const char *text)
{
	char err[256] = "";
	int ret = film_stack_parse(s, text, ORIGIN, err, sizeof(err));

	if (ret)
		print_error("parse failed: %s\n", err);
	assert_int_equal(ret, 0);
	assert_string_equal(err, "");
}

/* ---- film_stack_add_layer ---- */

static void test_add_layer_grows(void **state)
{
	struct film_stack s;
	int i;

	(void)state;
	film_stack_init(&s, 1.0, 1.5);
	for (i = 0; i < 1000; i++)
		assert_int_equal(film_stack_add_layer(&s, 1.5 + 0.01 * I, i), 0);
	assert_int_equal(s.layer_count, 1000);
	assert_true(s.layer_capacity >= 1000 && s.layer_capacity < 4000);
	for (i = 0; i < 1000; i++)
		assert_layer(&s, i, 1.5, 0.01, i);
	film_stack_free(&s);
	assert_null(s.layers);
	assert_int_equal(s.layer_count, 0);
	film_stack_free(&s);
}

static void test_add_layer_rejects_bad_values(void **state)
{
	struct film_stack s;

	(void)state;
	film_stack_init(&s, 1.0, 1.5);
	assert_int_equal(film_stack_add_layer(&s, 1.5, -1.0), -EINVAL);
	assert_int_equal(film_stack_add_layer(&s, 1.5, NAN), -EINVAL);
	assert_int_equal(film_stack_add_layer(&s, 1.5, INFINITY), -EINVAL);
	assert_int_equal(film_stack_add_layer(&s, 1.5 - 0.1 * I, 10), -EINVAL);
	assert_int_equal(film_stack_add_layer(&s, make_index(NAN, 0), 10), -EINVAL);
	assert_int_equal(film_stack_add_layer(&s, make_index(INFINITY, 0), 10), -EINVAL);
	assert_int_equal(film_stack_add_layer(&s, make_index(1.5, NAN), 10), -EINVAL);
	assert_int_equal(s.layer_count, 0);
	assert_int_equal(film_stack_add_layer(&s, 1.5, 0), 0);
	assert_int_equal(s.layer_count, 1);
	film_stack_free(&s);
}

static void test_add_layer_cap(void **state)
{
	struct film_stack s;
	int i;

	(void)state;
	film_stack_init(&s, 1.0, 1.5);
	for (i = 0; i < FILM_STACK_MAX_LAYERS; i++)
		if (film_stack_add_layer(&s, 1.5, 1) != 0)
			break;
	assert_int_equal(i, FILM_STACK_MAX_LAYERS);
	assert_int_equal(film_stack_add_layer(&s, 1.5, 1), -E2BIG);
	assert_int_equal(s.layer_count, FILM_STACK_MAX_LAYERS);
	film_stack_free(&s);
}

/* ---- parsing ---- */

static void test_parse_example(void **state)
{
	struct film_stack s;
	int i;

	(void)state;
	parse_ok(&s, example);
	assert_true(s.ambient_index == 1.0);
	assert_true(s.substrate_index == 1.53);
	assert_int_equal(s.layer_count, 102);
	for (i = 0; i < 102; i += 2) {
		assert_layer(&s, i, 1.68, 0, 360);
		assert_layer(&s, i + 1, 1.43, 0, 20);
	}
	film_stack_free(&s);
}

static void test_parse_nested_repeat(void **state)
{
	static const char text[] =
		"ambient 1\n"
		"repeat 3\n"
		"  layer 1.1 0 1\n"
		"  repeat 2\n"
		"    layer 1.2 0 2\n"
		"  end\n"
		"end\n"
		"layer 1.3 0 3\n"
		"substrate 1.5\n";
	struct film_stack s;
	int i;

	(void)state;
	parse_ok(&s, text);
	assert_int_equal(s.layer_count, 10);
	for (i = 0; i < 9; i += 3) {
		assert_layer(&s, i, 1.1, 0, 1);
		assert_layer(&s, i + 1, 1.2, 0, 2);
		assert_layer(&s, i + 2, 1.2, 0, 2);
	}
	assert_layer(&s, 9, 1.3, 0, 3);
	film_stack_free(&s);
}

static void test_parse_adjacent_and_empty_repeats(void **state)
{
	static const char text[] =
		"ambient 1\n"
		"repeat 2\nlayer 1.1 0 1\nend\n"
		"repeat 1000000\nrepeat 1000000\nend\nend\n"	/* empty: no work, no layers */
		"repeat 3\nlayer 1.2 0 2\nend\n"
		"substrate 1.5\n";
	struct film_stack s;

	(void)state;
	parse_ok(&s, text);
	assert_int_equal(s.layer_count, 5);
	assert_layer(&s, 0, 1.1, 0, 1);
	assert_layer(&s, 1, 1.1, 0, 1);
	assert_layer(&s, 2, 1.2, 0, 2);
	assert_layer(&s, 4, 1.2, 0, 2);
	film_stack_free(&s);
}

static void test_parse_comments_blank_crlf(void **state)
{
	static const char text[] =
		"# a stack\r\n"
		"\r\n"
		"   \t \n"
		"\tambient\t1.0\t0 # air\r\n"
		"#layer 9 9 9\r\n"
		"layer 2.0 0.5 100#no space before comment\r\n"
		"repeat 2 #twice\r\n"
		"layer 1.5e0 0 1e1\r\n"
		"end#done\r\n"
		"substrate 1.53 0.25";	/* no final newline */
	struct film_stack s;

	(void)state;
	parse_ok(&s, text);
	assert_true(s.ambient_index == 1.0);
	assert_true(creal(s.substrate_index) == 1.53 && cimag(s.substrate_index) == 0.25);
	assert_int_equal(s.layer_count, 3);
	assert_layer(&s, 0, 2.0, 0.5, 100);
	assert_layer(&s, 1, 1.5, 0, 10);
	assert_layer(&s, 2, 1.5, 0, 10);
	film_stack_free(&s);
}

static void test_parse_zero_layers(void **state)
{
	struct film_stack s;

	(void)state;
	parse_ok(&s, "substrate 1.5 0.1\nambient 1.33\n");
	assert_int_equal(s.layer_count, 0);
	assert_true(s.ambient_index == 1.33);
	assert_true(creal(s.substrate_index) == 1.5 && cimag(s.substrate_index) == 0.1);
	film_stack_free(&s);
}

static void test_parse_zero_thickness_ok(void **state)
{
	struct film_stack s;

	(void)state;
	parse_ok(&s, "ambient 1\nlayer 1.5 0 0\nsubstrate 1.5\n");
	assert_int_equal(s.layer_count, 1);
	assert_layer(&s, 0, 1.5, 0, 0);
	film_stack_free(&s);
}

static void test_parse_exactly_max_layers(void **state)
{
	struct film_stack s;

	(void)state;
	parse_ok(&s, "ambient 1\nrepeat 1000000\nlayer 1.5 0 1\nend\nsubstrate 1.5\n");
	assert_int_equal(s.layer_count, FILM_STACK_MAX_LAYERS);
	assert_layer(&s, FILM_STACK_MAX_LAYERS - 1, 1.5, 0, 1);
	film_stack_free(&s);
}

static void test_parse_nesting_32_ok(void **state)
{
	char text[1024] = "ambient 1\n";
	struct film_stack s;
	int i;

	(void)state;
	for (i = 0; i < 32; i++)
		strcat(text, "repeat 1\n");
	strcat(text, "layer 1.5 0 1\n");
	for (i = 0; i < 32; i++)
		strcat(text, "end\n");
	strcat(text, "substrate 1.5\n");
	parse_ok(&s, text);
	assert_int_equal(s.layer_count, 1);
	film_stack_free(&s);
}

/* ---- errors ---- */

static void test_err_unknown_directive(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayre 1.5 0 10\nsubstrate 1.5\n", 2, "unknown directive 'layre'");
}

static void test_err_missing_field(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1.5 0\nsubstrate 1.5\n", 2, "thickness_nm");
}

static void test_err_missing_ambient_n(void **state)
{
	(void)state;
	expect_error("ambient # n goes here\nsubstrate 1.5\n", 1, "missing its n field");
}

static void test_err_extra_field(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1.5 0 10 7\nsubstrate 1.5\n", 2, "extra field '7'");
}

static void test_err_extra_field_ambient(void **state)
{
	(void)state;
	expect_error("ambient 1 0 3\nsubstrate 1.5\n", 1, "extra field '3'");
}

static void test_err_extra_field_end(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat 2\nlayer 1 0 1\nend 2\nsubstrate 1.5\n", 4,
		     "extra field '2'");
}

static void test_err_not_a_number(void **state)
{
	(void)state;
	expect_error("ambient 1\nsubstrate 1.5\nlayer 1.5 zero 10\n", 3,
		     "k 'zero' is not a number");
}

static void test_err_number_trailing_junk(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1.5 0 10nm\nsubstrate 1.5\n", 2, "'10nm' is not a number");
}

static void test_err_number_nan(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer nan 0 10\nsubstrate 1.5\n", 2, "'nan' is not a number");
}

static void test_err_number_inf(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1.5 0 inf\nsubstrate 1.5\n", 2, "'inf' is not a number");
}

static void test_err_number_overflow(void **state)
{
	(void)state;
	expect_error("ambient 1\nsubstrate 1e999\n", 2, "'1e999' is not a number");
}

static void test_err_negative_thickness(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1.5 0 -5\nsubstrate 1.5\n", 2,
		     "thickness_nm must not be negative");
}

static void test_err_negative_k(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1.5 -0.1 5\nsubstrate 1.5\n", 2, "k must not be negative");
}

static void test_err_negative_k_substrate(void **state)
{
	(void)state;
	expect_error("ambient 1\nsubstrate 1.5 -1\n", 2, "'substrate' k must not be negative");
}

static void test_err_zero_n(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 0 0 5\nsubstrate 1.5\n", 2, "n must be positive");
}

static void test_err_negative_n_ambient(void **state)
{
	(void)state;
	expect_error("ambient -1\nsubstrate 1.5\n", 1, "'ambient' n must be positive");
}

static void test_err_ambient_absorbs(void **state)
{
	(void)state;
	expect_error("ambient 1 0.01\nsubstrate 1.5\n", 1, "ambient must not absorb");
}

static void test_err_ambient_twice(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1.5 0 1\nambient 1.33\nsubstrate 1.5\n", 3,
		     "'ambient' given twice (first on line 1)");
}

static void test_err_substrate_twice(void **state)
{
	(void)state;
	expect_error("ambient 1\nsubstrate 1.5\n\nsubstrate 1.5\n", 4, "'substrate' given twice");
}

static void test_err_repeat_zero(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat 0\nlayer 1 0 1\nend\nsubstrate 1.5\n", 2,
		     "repeat count '0' is not a positive integer");
}

static void test_err_repeat_negative(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat -3\nlayer 1 0 1\nend\nsubstrate 1.5\n", 2, "'-3'");
}

static void test_err_repeat_fraction(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat 2.5\nlayer 1 0 1\nend\nsubstrate 1.5\n", 2, "'2.5'");
}

static void test_err_repeat_not_number(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat many\nlayer 1 0 1\nend\nsubstrate 1.5\n", 2, "'many'");
}

static void test_err_repeat_too_many(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat 1000001\nlayer 1 0 1\nend\nsubstrate 1.5\n", 2,
		     "repeat count '1000001' is over 1000000");
}

static void test_err_repeat_huge(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat 99999999999999999999999\nend\nsubstrate 1.5\n", 2,
		     "repeat count");
}

static void test_err_repeat_missing_count(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat\nend\nsubstrate 1.5\n", 2, "missing its count field");
}

static void test_err_end_without_repeat(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat 2\nlayer 1 0 1\nend\nend\nsubstrate 1.5\n", 5,
		     "'end' without 'repeat'");
}

static void test_err_repeat_without_end(void **state)
{
	(void)state;
	expect_error("ambient 1\nsubstrate 1.5\nrepeat 2\nlayer 1 0 1\n", 3,
		     "'repeat' without 'end'");
}

static void test_err_nested_repeat_without_end(void **state)
{
	(void)state;
	expect_error("ambient 1\nsubstrate 1.5\nrepeat 2\nrepeat 3\nlayer 1 0 1\nend\n"
		     "repeat 4\nlayer 1 0 1\n", 7, "'repeat' without 'end'");
}

static void test_err_ambient_inside_repeat(void **state)
{
	(void)state;
	expect_error("repeat 2\nambient 1\nend\nsubstrate 1.5\n", 2, "'ambient' inside 'repeat'");
}

static void test_err_substrate_inside_repeat(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat 2\nrepeat 2\nsubstrate 1.5\nend\nend\n", 4,
		     "'substrate' inside 'repeat'");
}

static void test_err_missing_ambient(void **state)
{
	(void)state;
	expect_error("layer 1.5 0 10\nsubstrate 1.5\n# end of file\n", 3, "no 'ambient' line");
}

static void test_err_missing_substrate(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1.5 0 10", 2, "no 'substrate' line");
}

static void test_err_empty_text(void **state)
{
	(void)state;
	expect_error("", 1, "no 'ambient' line");
}

static void test_err_too_many_layers(void **state)
{
	(void)state;
	expect_error("ambient 1\nlayer 1 0 1\nrepeat 1000000\nlayer 1 0 1\nend\nsubstrate 1.5\n",
		     3, "expands past 1000000 layers");
}

static void test_err_too_many_layers_in_body(void **state)
{
	(void)state;
	expect_error("ambient 1\nrepeat 2\nrepeat 1000000\nlayer 1 0 1\nend\nlayer 1 0 1\nend\n"
		     "substrate 1.5\n", 6, "expands past");
}

/* 10^12 layers requested: must fail on the outer repeat without allocating or looping. */
static void test_err_repeat_bomb(void **state)
{
	static const char text[] =
		"ambient 1\n"
		"repeat 1000000\n"
		"  repeat 1000000\n"
		"    layer 1.5 0 1\n"
		"  end\n"
		"end\n"
		"substrate 1.5\n";
	struct film_stack s;
	struct timespec t0, t1;
	char err[128];
	double seconds;

	(void)state;
	clock_gettime(CLOCK_MONOTONIC, &t0);
	assert_int_equal(film_stack_parse(&s, text, ORIGIN, err, sizeof(err)), -EINVAL);
	clock_gettime(CLOCK_MONOTONIC, &t1);
	seconds = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
	assert_true(seconds < 0.5);
	assert_int_equal(strncmp(err, ORIGIN ":2: ", 10), 0);
	assert_non_null(strstr(err, "expands past"));
	assert_null(s.layers);
	assert_int_equal(s.layer_count, 0);
	film_stack_free(&s);
}

static void test_err_nesting_too_deep(void **state)
{
	char text[1024] = "ambient 1\nsubstrate 1.5\n";
	int i;

	(void)state;
	for (i = 0; i < 33; i++)
		strcat(text, "repeat 1\n");
	expect_error(text, 2 + 33, "nested more than 32 deep");
}

/* ---- the error buffer ---- */

static void test_err_truncated(void **state)
{
	struct film_stack s;
	char err[12];

	(void)state;
	memset(err, 'x', sizeof(err));
	assert_int_equal(film_stack_parse(&s, "bogus\n", "a-long-origin-name", err, 8), -EINVAL);
	assert_string_equal(err, "a-long-");
	assert_int_equal(err[8], 'x');
	film_stack_free(&s);
}

static void test_err_no_buffer(void **state)
{
	struct film_stack s;

	(void)state;
	assert_int_equal(film_stack_parse(&s, "bogus\n", ORIGIN, NULL, 0), -EINVAL);
	film_stack_free(&s);
}

static void test_err_cleared_on_success(void **state)
{
	struct film_stack s;
	char err[64] = "stale";

	(void)state;
	assert_int_equal(film_stack_parse(&s, "ambient 1\nsubstrate 2\n", ORIGIN, err,
					  sizeof(err)), 0);
	assert_string_equal(err, "");
	film_stack_free(&s);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_add_layer_grows),
		cmocka_unit_test(test_add_layer_rejects_bad_values),
		cmocka_unit_test(test_add_layer_cap),
		cmocka_unit_test(test_parse_example),
		cmocka_unit_test(test_parse_nested_repeat),
		cmocka_unit_test(test_parse_adjacent_and_empty_repeats),
		cmocka_unit_test(test_parse_comments_blank_crlf),
		cmocka_unit_test(test_parse_zero_layers),
		cmocka_unit_test(test_parse_zero_thickness_ok),
		cmocka_unit_test(test_parse_exactly_max_layers),
		cmocka_unit_test(test_parse_nesting_32_ok),
		cmocka_unit_test(test_err_unknown_directive),
		cmocka_unit_test(test_err_missing_field),
		cmocka_unit_test(test_err_missing_ambient_n),
		cmocka_unit_test(test_err_extra_field),
		cmocka_unit_test(test_err_extra_field_ambient),
		cmocka_unit_test(test_err_extra_field_end),
		cmocka_unit_test(test_err_not_a_number),
		cmocka_unit_test(test_err_number_trailing_junk),
		cmocka_unit_test(test_err_number_nan),
		cmocka_unit_test(test_err_number_inf),
		cmocka_unit_test(test_err_number_overflow),
		cmocka_unit_test(test_err_negative_thickness),
		cmocka_unit_test(test_err_negative_k),
		cmocka_unit_test(test_err_negative_k_substrate),
		cmocka_unit_test(test_err_zero_n),
		cmocka_unit_test(test_err_negative_n_ambient),
		cmocka_unit_test(test_err_ambient_absorbs),
		cmocka_unit_test(test_err_ambient_twice),
		cmocka_unit_test(test_err_substrate_twice),
		cmocka_unit_test(test_err_repeat_zero),
		cmocka_unit_test(test_err_repeat_negative),
		cmocka_unit_test(test_err_repeat_fraction),
		cmocka_unit_test(test_err_repeat_not_number),
		cmocka_unit_test(test_err_repeat_too_many),
		cmocka_unit_test(test_err_repeat_huge),
		cmocka_unit_test(test_err_repeat_missing_count),
		cmocka_unit_test(test_err_end_without_repeat),
		cmocka_unit_test(test_err_repeat_without_end),
		cmocka_unit_test(test_err_nested_repeat_without_end),
		cmocka_unit_test(test_err_ambient_inside_repeat),
		cmocka_unit_test(test_err_substrate_inside_repeat),
		cmocka_unit_test(test_err_missing_ambient),
		cmocka_unit_test(test_err_missing_substrate),
		cmocka_unit_test(test_err_empty_text),
		cmocka_unit_test(test_err_too_many_layers),
		cmocka_unit_test(test_err_too_many_layers_in_body),
		cmocka_unit_test(test_err_repeat_bomb),
		cmocka_unit_test(test_err_nesting_too_deep),
		cmocka_unit_test(test_err_truncated),
		cmocka_unit_test(test_err_no_buffer),
		cmocka_unit_test(test_err_cleared_on_success),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
