/* Colour-science core: grids, tables, illuminants, XYZ, sRGB, CIELAB, CIEDE2000.
 * Expected values are closed forms or published data, never this code's own output. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <errno.h>
#include <math.h>
#include <stdlib.h>

#include "colour.h"
#include "data_tables.h"
#include "illuminant.h"
#include "spectrum.h"

#define ARRAY_SIZE(a) ((int)(sizeof(a) / sizeof((a)[0])))

static void assert_near(double got, double want, double tol)
{
	if (!(fabs(got - want) <= tol))
		fail_msg("got %.12g, want %.12g (tolerance %g, off by %g)", got, want, tol,
			 fabs(got - want));
}

static const double *table_row(const struct data_table *t, int row)
{
	return &t->values[(long)row * t->cols];
}

/* Weights for light on start:stop:step; fails the test on error. */
static void weights_for(struct colour_weights *cw, double start_nm, double stop_nm,
			double step_nm, const struct illuminant *light)
{
	struct wavelength_grid grid;

	assert_int_equal(wavelength_grid_init(&grid, start_nm, stop_nm, step_nm), 0);
	assert_int_equal(colour_weights_init(cw, &grid, light), 0);
	assert_int_equal(cw->count, grid.count);
}

/* XYZ of a perfect reflector (value 1 at every sample) under light on start:stop:step. */
static void white_of(const struct illuminant *light, double start_nm, double stop_nm,
		     double step_nm, double xyz[3])
{
	struct colour_weights cw;
	double *ones;
	int i;

	weights_for(&cw, start_nm, stop_nm, step_nm, light);
	ones = malloc(sizeof(*ones) * (size_t)cw.count);
	assert_non_null(ones);
	for (i = 0; i < cw.count; i++)
		ones[i] = 1.0;
	colour_spectrum_to_xyz(&cw, ones, xyz);
	free(ones);
	colour_weights_free(&cw);
}

static void light_xy(enum illuminant_kind kind, double xy[2])
{
	struct illuminant light = { .kind = kind };
	double xyz[3];

	white_of(&light, 380, 780, 1, xyz);
	colour_xyz_to_xy(xyz, xy);
}

/* --- wavelength grids ------------------------------------------------------------------ */

static void test_grid_380_780_5_has_81_samples(void **state)
{
	struct wavelength_grid g;

	(void)state;
	assert_int_equal(wavelength_grid_init(&g, 380, 780, 5), 0);
	assert_int_equal(g.count, 81);
	assert_near(wavelength_grid_nm(&g, 0), 380, 0);
	assert_near(wavelength_grid_nm(&g, 80), 780, 1e-12);
}

static void test_grid_stop_rule(void **state)
{
	struct wavelength_grid g;

	(void)state;
	assert_int_equal(wavelength_grid_init(&g, 380, 780, 1), 0);
	assert_int_equal(g.count, 401);
	assert_int_equal(wavelength_grid_init(&g, 380, 780, 10), 0);
	assert_int_equal(g.count, 41);
	/* 400 / 3 is not an integer: the last sample is the one below stop (779). */
	assert_int_equal(wavelength_grid_init(&g, 380, 780, 3), 0);
	assert_int_equal(g.count, 134);
	/* 0.1 is inexact in binary; 380:780:0.1 must still end on 780. */
	assert_int_equal(wavelength_grid_init(&g, 380, 780, 0.1), 0);
	assert_int_equal(g.count, 4001);
	assert_int_equal(wavelength_grid_init(&g, 550, 550, 10), 0);
	assert_int_equal(g.count, 1);
}

static void test_grid_rejects_bad_input(void **state)
{
	struct wavelength_grid g;

	(void)state;
	assert_int_equal(wavelength_grid_init(&g, NAN, 780, 5), -EINVAL);
	assert_int_equal(wavelength_grid_init(&g, 380, INFINITY, 5), -EINVAL);
	assert_int_equal(wavelength_grid_init(&g, 380, 780, NAN), -EINVAL);
	assert_int_equal(wavelength_grid_init(&g, 380, 780, 0), -EINVAL);
	assert_int_equal(wavelength_grid_init(&g, 380, 780, -5), -EINVAL);
	assert_int_equal(wavelength_grid_init(&g, 780, 380, 5), -EINVAL);
	assert_int_equal(wavelength_grid_init(&g, 0, 780, 5), -EINVAL);
	assert_int_equal(wavelength_grid_init(&g, -10, 780, 5), -EINVAL);
	assert_int_equal(wavelength_grid_init(&g, 380, 780, 1e-300), -EINVAL);
}

/* --- embedded tables ------------------------------------------------------------------- */

static const struct data_table *const all_tables[] = {
	&data_ciexyz31_1,
	&data_cie_daylight_components_10nm,
	&data_cie_led_b3_b5_5nm,
};

static void test_tables_have_expected_shape(void **state)
{
	(void)state;
	/* 380–780 at 1 nm; 300–830 at 10 nm; 380–780 at 5 nm. */
	assert_int_equal(data_ciexyz31_1.cols, 4);
	assert_int_equal(data_ciexyz31_1.rows, 401);
	assert_int_equal(data_cie_daylight_components_10nm.cols, 4);
	assert_int_equal(data_cie_daylight_components_10nm.rows, 54);
	assert_int_equal(data_cie_led_b3_b5_5nm.cols, 3);
	assert_int_equal(data_cie_led_b3_b5_5nm.rows, 81);
}

static void test_table_interp_exact_at_nodes(void **state)
{
	int t, row, col;

	(void)state;
	for (t = 0; t < ARRAY_SIZE(all_tables); t++) {
		const struct data_table *tab = all_tables[t];

		for (row = 0; row < tab->rows; row++) {
			const double *r = table_row(tab, row);

			for (col = 0; col < tab->cols; col++)
				assert_true(data_table_interp(tab, col, r[0]) == r[col]);
		}
	}
}

static void test_table_interp_linear_between(void **state)
{
	const double fractions[] = { 0.25, 0.5, 0.9 };
	int t, row, col, k;

	(void)state;
	for (t = 0; t < ARRAY_SIZE(all_tables); t++) {
		const struct data_table *tab = all_tables[t];

		for (row = 0; row + 1 < tab->rows; row++) {
			const double *r0 = table_row(tab, row), *r1 = table_row(tab, row + 1);

			for (k = 0; k < ARRAY_SIZE(fractions); k++) {
				double f = fractions[k], nm = r0[0] + f * (r1[0] - r0[0]);

				for (col = 1; col < tab->cols; col++)
					assert_near(data_table_interp(tab, col, nm),
						    (1 - f) * r0[col] + f * r1[col], 1e-12);
			}
		}
	}
	/* By hand from the CSVs: S0(305 nm) = (0.04 + 6) / 2, LED-B3(452.5) = (18.87 + 14.58) / 2. */
	assert_near(data_table_interp(&data_cie_daylight_components_10nm, 1, 305), 3.02, 1e-12);
	assert_near(data_table_interp(&data_cie_led_b3_b5_5nm, 1, 452.5), 16.725, 1e-12);
}

static void test_table_interp_zero_outside(void **state)
{
	const struct data_table *cmf = &data_ciexyz31_1;

	(void)state;
	assert_true(data_table_interp(cmf, 2, 379.999) == 0.0);
	assert_true(data_table_interp(cmf, 2, 780.001) == 0.0);
	assert_true(data_table_interp(cmf, 2, -550) == 0.0);
	assert_true(data_table_interp(cmf, 2, NAN) == 0.0);
	assert_true(data_table_interp(cmf, 2, INFINITY) == 0.0);
	assert_true(data_table_interp(&data_cie_daylight_components_10nm, 1, 299) == 0.0);
	assert_true(data_table_interp(&data_cie_daylight_components_10nm, 1, 831) == 0.0);
	/* Columns that do not exist. */
	assert_true(data_table_interp(cmf, 4, 550) == 0.0);
	assert_true(data_table_interp(cmf, -1, 550) == 0.0);
}

/* --- D65 ------------------------------------------------------------------------------- */

static void test_d65_white_xy(void **state)
{
	double white[3], xy[2];

	(void)state;
	colour_d65_white_xyz(white);
	assert_true(white[1] == 1.0);
	colour_xyz_to_xy(white, xy);
	/* CIE 15:2004 Table T.3: D65, 2° observer. */
	assert_near(xy[0], 0.31272, 2e-4);
	assert_near(xy[1], 0.32903, 2e-4);
}

static void test_d65_white_is_srgb_white(void **state)
{
	double white[3], rgb[3];
	int c;

	(void)state;
	colour_d65_white_xyz(white);
	colour_xyz_to_srgb_linear(white, rgb);
	for (c = 0; c < 3; c++) {
		assert_near(rgb[c], 1.0, 2e-3);
		assert_near(colour_srgb_encode(rgb[c]), 1.0, 2e-3);
	}
}

/* CIE 15:2004 Table T.1, D65 at 10 nm.  The tabulated D65 uses M1, M2 rounded to 3 decimals;
 * ours are unrounded, which moves it by at most 0.00035 |S1| + 0.00013 |S2| < 0.02. */
static void test_d65_matches_cie_table(void **state)
{
	static const double cie_d65_380_700[] = {
		49.9755, 54.6482, 82.7549, 91.486,  93.4318, 86.6823, 104.865, 117.008, 117.812,
		114.861, 115.923, 108.811, 109.354, 107.802, 104.79,  107.689, 104.405, 104.046,
		100,     96.3342, 95.788,  88.6856, 90.0062, 89.5991, 87.6987, 83.2886, 83.6992,
		80.0268, 80.2146, 82.2778, 78.2842, 69.7213, 71.6091,
	};
	const struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	int i;

	(void)state;
	for (i = 0; i < ARRAY_SIZE(cie_d65_380_700); i++)
		assert_near(illuminant_spd(&d65, 380 + 10 * i), cie_d65_380_700[i], 0.02);
	/* S1 = S2 = 0 at 560 nm, so D65 is exactly S0 = 100 there. */
	assert_true(illuminant_spd(&d65, 560) == 100.0);
	assert_true(illuminant_spd(&d65, 299) == 0.0);
}

/* --- integration weights --------------------------------------------------------------- */

/* A perfect reflector is represented exactly by the hat functions on any grid that spans
 * 380–780 (they sum to 1), so Y = 1 and XYZ = the D65 white up to rounding on every grid. */
static void check_d65_perfect_reflector(double step_nm)
{
	const struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	double xyz[3], white[3];
	int c;

	white_of(&d65, 380, 780, step_nm, xyz);
	colour_d65_white_xyz(white);
	assert_near(xyz[1], 1.0, 1e-12);
	for (c = 0; c < 3; c++)
		assert_near(xyz[c], white[c], 1e-9);
}

static void test_weights_d65_1nm(void **state)
{
	(void)state;
	check_d65_perfect_reflector(1);
}

static void test_weights_d65_5nm(void **state)
{
	(void)state;
	check_d65_perfect_reflector(5);
}

static void test_weights_d65_10nm(void **state)
{
	(void)state;
	check_d65_perfect_reflector(10);
}

/* R(λ) = 0.5 + 0.4 sin(2π (λ − 380) / 250): |R''| <= 0.4 (2π/250)². */
static double smooth_reflectance(double nm)
{
	return 0.5 + 0.4 * sin(2 * 3.14159265358979323846 * (nm - 380) / 250);
}

/* On a grid of step h, the piecewise-linear R is within h²/8 max|R''| of R; the weights are
 * non-negative and sum to the white's X, Y, Z, so XYZ moves by at most that times the white.
 * The 1 nm grid samples R at every CMF wavelength, so it is the exact sum. */
static void check_coarse_grid_bound(double step_nm)
{
	const struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	const double w = 2 * 3.14159265358979323846 / 250;
	struct colour_weights fine, coarse;
	double xyz_fine[3], xyz_coarse[3], white[3], *v;
	int i, c;

	colour_d65_white_xyz(white);
	weights_for(&fine, 380, 780, 1, &d65);
	weights_for(&coarse, 380, 780, step_nm, &d65);
	v = malloc(sizeof(*v) * (size_t)fine.count);
	assert_non_null(v);

	for (i = 0; i < fine.count; i++)
		v[i] = smooth_reflectance(380 + i);
	colour_spectrum_to_xyz(&fine, v, xyz_fine);
	for (i = 0; i < coarse.count; i++)
		v[i] = smooth_reflectance(380 + step_nm * i);
	colour_spectrum_to_xyz(&coarse, v, xyz_coarse);

	for (c = 0; c < 3; c++)
		assert_near(xyz_coarse[c], xyz_fine[c],
			    step_nm * step_nm / 8 * 0.4 * w * w * white[c] + 1e-12);
	/* ... and the difference is real, not zero: coarse grids do interpolate. */
	assert_true(fabs(xyz_coarse[1] - xyz_fine[1]) > 1e-7);

	free(v);
	colour_weights_free(&fine);
	colour_weights_free(&coarse);
}

static void test_weights_5nm_within_interpolation_bound(void **state)
{
	(void)state;
	check_coarse_grid_bound(5);
}

static void test_weights_10nm_within_interpolation_bound(void **state)
{
	(void)state;
	check_coarse_grid_bound(10);
}

/* A single sample stands for ±step/2 around it: under E its Y weight is
 * Σ_{545..555} ȳ / Σ_all ȳ straight from the CMF table. */
static void test_weights_single_sample_grid(void **state)
{
	const struct illuminant e = { .kind = ILLUMINANT_E };
	const struct data_table *cmf = &data_ciexyz31_1;
	struct colour_weights cw;
	double band = 0, all = 0;
	int row;

	(void)state;
	for (row = 0; row < cmf->rows; row++) {
		const double *r = table_row(cmf, row);

		all += r[2];
		if (r[0] >= 545 && r[0] <= 555)
			band += r[2];
	}
	weights_for(&cw, 550, 550, 10, &e);
	assert_int_equal(cw.count, 1);
	assert_near(cw.w[1][0], band / all, 1e-15);
	colour_weights_free(&cw);
}

/* A grid covering only part of 380–780 sees only part of the light: 0 < Y < 1. */
static void test_weights_partial_grid(void **state)
{
	const struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	double xyz[3];

	(void)state;
	white_of(&d65, 500, 600, 5, xyz);
	assert_true(xyz[1] > 0.3 && xyz[1] < 1.0);
}

static void test_weights_errors(void **state)
{
	const struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	const struct illuminant infrared = illuminant_narrowband(1200, 10);
	struct wavelength_grid empty = { .start_nm = 380, .step_nm = 5, .count = 0 };
	struct wavelength_grid grid;
	struct colour_weights cw;

	(void)state;
	assert_int_equal(colour_weights_init(&cw, &empty, &d65), -EINVAL);
	colour_weights_free(&cw);
	assert_int_equal(wavelength_grid_init(&grid, 380, 780, 5), 0);
	/* No power where the CMFs are: nothing to normalise by. */
	assert_int_equal(colour_weights_init(&cw, &grid, &infrared), -EINVAL);
	colour_weights_free(&cw);
	colour_weights_free(&cw);
}

/* --- illuminants ----------------------------------------------------------------------- */

static void test_illuminant_a_xy(void **state)
{
	double xy[2];

	(void)state;
	light_xy(ILLUMINANT_A, xy);
	/* CIE 15:2004 Table T.3: A, 2° observer. */
	assert_near(xy[0], 0.44757, 2e-4);
	assert_near(xy[1], 0.40745, 2e-4);
}

static void test_illuminant_a_is_100_at_560(void **state)
{
	const struct illuminant a = { .kind = ILLUMINANT_A };

	(void)state;
	assert_near(illuminant_spd(&a, 560), 100.0, 1e-12);
}

static void test_illuminant_e_xy(void **state)
{
	const struct illuminant e = { .kind = ILLUMINANT_E };
	double xy[2];

	(void)state;
	assert_true(illuminant_spd(&e, 450) == 1.0);
	light_xy(ILLUMINANT_E, xy);
	assert_near(xy[0], 1.0 / 3, 2e-4);
	assert_near(xy[1], 1.0 / 3, 2e-4);
}

/* CIE 015:2018 Table 11 gives LED-B3 (0.3756, 0.3723) and LED-B5 (0.3118, 0.3236); checked
 * loosely: B3 lies between D65 and A, B5 near D65. */
static void test_led_b3_xy(void **state)
{
	double xy[2];

	(void)state;
	light_xy(ILLUMINANT_LED_B3, xy);
	assert_true(xy[0] > 0.32 && xy[0] < 0.45);
	assert_true(xy[1] > 0.33 && xy[1] < 0.41);
	assert_near(xy[0], 0.3756, 2e-3);
	assert_near(xy[1], 0.3723, 2e-3);
}

static void test_led_b5_xy(void **state)
{
	double xy[2];

	(void)state;
	light_xy(ILLUMINANT_LED_B5, xy);
	assert_near(xy[0], 0.31272, 0.02);
	assert_near(xy[1], 0.32903, 0.02);
	assert_near(xy[0], 0.3118, 2e-3);
	assert_near(xy[1], 0.3236, 2e-3);
}

static void test_leds_peak_at_one(void **state)
{
	const enum illuminant_kind kinds[] = { ILLUMINANT_LED_B3, ILLUMINANT_LED_B5 };
	int k, nm;

	(void)state;
	for (k = 0; k < ARRAY_SIZE(kinds); k++) {
		const struct illuminant led = { .kind = kinds[k] };
		double max = 0;

		for (nm = 380; nm <= 780; nm++) {
			double s = illuminant_spd(&led, nm);

			assert_true(s >= 0.0);
			if (s > max)
				max = s;
		}
		assert_near(max, 1.0, 1e-12);
		assert_true(illuminant_spd(&led, 379) == 0.0);
	}
}

static void test_narrowband_half_maximum(void **state)
{
	const struct illuminant led = illuminant_narrowband(525, 30);

	(void)state;
	assert_near(illuminant_spd(&led, 525), 1.0, 1e-15);
	assert_near(illuminant_spd(&led, 510), 0.5, 1e-12);
	assert_near(illuminant_spd(&led, 540), 0.5, 1e-12);
	assert_true(illuminant_spd(&led, 400) < 1e-9);
}

static void test_narrowband_on_spectral_locus(void **state)
{
	const struct illuminant led = illuminant_narrowband(550, 1);
	const double *r = table_row(&data_ciexyz31_1, 550 - 380);
	double xyz[3], xy[2];

	(void)state;
	assert_near(r[0], 550, 0);
	white_of(&led, 380, 780, 1, xyz);
	colour_xyz_to_xy(xyz, xy);
	assert_near(xy[0], r[1] / (r[1] + r[2] + r[3]), 1e-3);
	assert_near(xy[1], r[2] / (r[1] + r[2] + r[3]), 1e-3);
}

static void test_blackbody_2856_is_illuminant_a(void **state)
{
	const struct illuminant a = { .kind = ILLUMINANT_A };
	const struct illuminant bb = { .kind = ILLUMINANT_BLACKBODY, .temperature_k = 2856 };
	double ratio0 = illuminant_spd(&a, 380) / illuminant_spd(&bb, 380);
	int nm;

	(void)state;
	for (nm = 380; nm <= 780; nm += 5) {
		double ratio = illuminant_spd(&a, nm) / illuminant_spd(&bb, nm);

		assert_near(ratio, ratio0, 1e-12 * ratio0);
	}
}

/* Wien: the peak is at λ = c2 / (x T), x = 4.965114231744276 the root of x = 5 (1 − e^−x). */
static void test_blackbody_wien_peak(void **state)
{
	const struct illuminant bb = { .kind = ILLUMINANT_BLACKBODY, .temperature_k = 5000 };
	double peak_nm = 1.4388e-2 / (4.965114231744276 * 5000) * 1e9;
	double s = illuminant_spd(&bb, peak_nm);

	(void)state;
	assert_true(s > illuminant_spd(&bb, peak_nm - 0.5));
	assert_true(s > illuminant_spd(&bb, peak_nm + 0.5));
	assert_near(illuminant_spd(&bb, 560), 1.0, 1e-15);
}

static void test_illuminant_names(void **state)
{
	const char *names[] = { "E", "D65", "A", "LED-B3", "LED-B5" };
	struct illuminant light, bb = { .kind = ILLUMINANT_BLACKBODY };
	int i;

	(void)state;
	for (i = 0; i < ARRAY_SIZE(names); i++) {
		assert_int_equal(illuminant_from_name(&light, names[i]), 0);
		assert_string_equal(illuminant_name(&light), names[i]);
	}
	assert_int_equal(illuminant_from_name(&light, "led-b5"), 0);
	assert_int_equal(light.kind, ILLUMINANT_LED_B5);
	assert_int_equal(illuminant_from_name(&light, "d65"), 0);
	assert_int_equal(light.kind, ILLUMINANT_D65);
	assert_int_equal(illuminant_from_name(&light, "D50"), -EINVAL);
	assert_int_equal(illuminant_from_name(&light, "D6"), -EINVAL);
	assert_int_equal(illuminant_from_name(&light, ""), -EINVAL);
	assert_string_equal(illuminant_name(&bb), "blackbody");
	light = illuminant_narrowband(450, 20);
	assert_string_equal(illuminant_name(&light), "narrowband");
}

/* --- sRGB ------------------------------------------------------------------------------ */

static void test_srgb_roundtrip(void **state)
{
	int i;

	(void)state;
	for (i = 0; i <= 1000; i++) {
		double x = i / 1000.0;

		assert_near(colour_srgb_encode(colour_srgb_decode(x)), x, 1e-12);
		assert_near(colour_srgb_decode(colour_srgb_encode(x)), x, 1e-12);
	}
}

/* With the IEC constants the branches meet to within 3e-8 (encoded) at 0.0031308. */
static void test_srgb_branches_meet(void **state)
{
	(void)state;
	assert_near(colour_srgb_encode(0.0031308), colour_srgb_encode(nextafter(0.0031308, 1)),
		    1e-7);
	assert_near(colour_srgb_decode(0.04045), colour_srgb_decode(nextafter(0.04045, 1)), 1e-8);
	assert_near(colour_srgb_encode(0.001), 12.92 * 0.001, 1e-15);
}

static void test_srgb_encode_half(void **state)
{
	(void)state;
	assert_near(colour_srgb_encode(0.5), 1.055 * pow(0.5, 1 / 2.4) - 0.055, 1e-15);
	assert_near(colour_srgb_encode(0.5), 0.735356983, 1e-9);
}

static void test_srgb_clamps(void **state)
{
	(void)state;
	assert_true(colour_srgb_encode(-0.5) == 0.0);
	assert_true(colour_srgb_encode(1.5) == 1.0);
	assert_true(colour_srgb_decode(-0.5) == 0.0);
	assert_true(colour_srgb_decode(2.0) == 1.0);
}

/* Lindbloom derives the matrix from the D65 white XYZ = (0.95047, 1, 1.08883), which it must
 * map to RGB (1, 1, 1); the IEC's rounded (x, y) = (0.3127, 0.3290) lands within 5e-4. */
static void test_srgb_matrix(void **state)
{
	const double lindbloom_white[3] = { 0.95047, 1.0, 1.08883 };
	const double iec_white[3] = { 0.3127 / 0.3290, 1.0, (1 - 0.3127 - 0.3290) / 0.3290 };
	const double xyz[3] = { 0.2, 0.35, 0.7 };
	double rgb[3], back[3];
	int c;

	(void)state;
	colour_xyz_to_srgb_linear(lindbloom_white, rgb);
	for (c = 0; c < 3; c++)
		assert_near(rgb[c], 1.0, 1e-6);
	colour_xyz_to_srgb_linear(iec_white, rgb);
	for (c = 0; c < 3; c++)
		assert_near(rgb[c], 1.0, 5e-4);
	colour_xyz_to_srgb_linear(xyz, rgb);
	colour_srgb_linear_to_xyz(rgb, back);
	for (c = 0; c < 3; c++)
		assert_near(back[c], xyz[c], 1e-14);
}

/* --- CIELAB ---------------------------------------------------------------------------- */

static void test_lab_white(void **state)
{
	double white[3], lab[3];

	(void)state;
	colour_d65_white_xyz(white);
	colour_xyz_to_lab(white, white, lab);
	assert_near(lab[0], 100, 1e-12);
	assert_near(lab[1], 0, 1e-12);
	assert_near(lab[2], 0, 1e-12);
}

static void test_lab_mid_grey(void **state)
{
	double white[3], grey[3], lab[3];
	int c;

	(void)state;
	colour_d65_white_xyz(white);
	for (c = 0; c < 3; c++)
		grey[c] = 0.18 * white[c];
	colour_xyz_to_lab(grey, white, lab);
	assert_near(lab[0], 116 * cbrt(0.18) - 16, 1e-12);
	assert_near(lab[1], 0, 1e-12);
	assert_near(lab[2], 0, 1e-12);
}

/* Below ε = 216/24389 the linear branch gives L = κ Y exactly, κ = 24389/27. */
static void test_lab_dark_branch(void **state)
{
	double white[3], dark[3], lab[3];
	int c;

	(void)state;
	colour_d65_white_xyz(white);
	for (c = 0; c < 3; c++)
		dark[c] = 0.001 * white[c];
	colour_xyz_to_lab(dark, white, lab);
	assert_near(lab[0], 24389.0 / 27 * 0.001, 1e-12);
}

/* --- CIEDE2000 ------------------------------------------------------------------------- */

/* Sharma, Wu & Dalal (2005), Table 1: the 34 test pairs and ΔE00 to 4 decimals. */
static const struct {
	double lab1[3], lab2[3], de;
} sharma[] = {
	{ { 50, 2.6772, -79.7751 }, { 50, 0, -82.7485 }, 2.0425 },
	{ { 50, 3.1571, -77.2803 }, { 50, 0, -82.7485 }, 2.8615 },
	{ { 50, 2.8361, -74.0200 }, { 50, 0, -82.7485 }, 3.4412 },
	{ { 50, -1.3802, -84.2814 }, { 50, 0, -82.7485 }, 1.0000 },
	{ { 50, -1.1848, -84.8006 }, { 50, 0, -82.7485 }, 1.0000 },
	{ { 50, -0.9009, -85.5211 }, { 50, 0, -82.7485 }, 1.0000 },
	{ { 50, 0, 0 }, { 50, -1, 2 }, 2.3669 },
	{ { 50, -1, 2 }, { 50, 0, 0 }, 2.3669 },
	{ { 50, 2.49, -0.001 }, { 50, -2.49, 0.0009 }, 7.1792 },
	{ { 50, 2.49, -0.001 }, { 50, -2.49, 0.0010 }, 7.1792 },
	{ { 50, 2.49, -0.001 }, { 50, -2.49, 0.0011 }, 7.2195 },
	{ { 50, 2.49, -0.001 }, { 50, -2.49, 0.0012 }, 7.2195 },
	{ { 50, -0.001, 2.49 }, { 50, 0.0009, -2.49 }, 4.8045 },
	{ { 50, -0.001, 2.49 }, { 50, 0.0010, -2.49 }, 4.8045 },
	{ { 50, -0.001, 2.49 }, { 50, 0.0011, -2.49 }, 4.7461 },
	{ { 50, 2.5, 0 }, { 50, 0, -2.5 }, 4.3065 },
	{ { 50, 2.5, 0 }, { 73, 25, -18 }, 27.1492 },
	{ { 50, 2.5, 0 }, { 61, -5, 29 }, 22.8977 },
	{ { 50, 2.5, 0 }, { 56, -27, -3 }, 31.9030 },
	{ { 50, 2.5, 0 }, { 58, 24, 15 }, 19.4535 },
	{ { 50, 2.5, 0 }, { 50, 3.1736, 0.5854 }, 1.0000 },
	{ { 50, 2.5, 0 }, { 50, 3.2972, 0 }, 1.0000 },
	{ { 50, 2.5, 0 }, { 50, 1.8634, 0.5757 }, 1.0000 },
	{ { 50, 2.5, 0 }, { 50, 3.2592, 0.3350 }, 1.0000 },
	{ { 60.2574, -34.0099, 36.2677 }, { 60.4626, -34.1751, 39.4387 }, 1.2644 },
	{ { 63.0109, -31.0961, -5.8663 }, { 62.8187, -29.7946, -4.0864 }, 1.2630 },
	{ { 61.2901, 3.7196, -5.3901 }, { 61.4292, 2.2480, -4.9620 }, 1.8731 },
	{ { 35.0831, -44.1164, 3.7933 }, { 35.0232, -40.0716, 1.5901 }, 1.8645 },
	{ { 22.7233, 20.0904, -46.6940 }, { 23.0331, 14.9730, -42.5619 }, 2.0373 },
	{ { 36.4612, 47.8580, 18.3852 }, { 36.2715, 50.5065, 21.2231 }, 1.4146 },
	{ { 90.8027, -2.0831, 1.4410 }, { 91.1528, -1.6435, 0.0447 }, 1.4441 },
	{ { 90.9257, -0.5406, -0.9208 }, { 88.6381, -0.8985, -0.7239 }, 1.5381 },
	{ { 6.7747, -0.2908, -2.4247 }, { 5.8714, -0.0985, -2.2286 }, 0.6377 },
	{ { 2.0776, 0.0795, -1.1350 }, { 0.9033, -0.0636, -0.5514 }, 0.9082 },
};

static void test_de2000_sharma_table(void **state)
{
	int i;

	(void)state;
	for (i = 0; i < ARRAY_SIZE(sharma); i++) {
		double de = colour_delta_e2000(sharma[i].lab1, sharma[i].lab2);

		if (!(fabs(de - sharma[i].de) <= 1e-4))
			fail_msg("pair %d: ΔE00 %.6f, want %.4f", i + 1, de, sharma[i].de);
	}
}

static void test_de2000_symmetric(void **state)
{
	int i;

	(void)state;
	for (i = 0; i < ARRAY_SIZE(sharma); i++)
		assert_near(colour_delta_e2000(sharma[i].lab2, sharma[i].lab1),
			    colour_delta_e2000(sharma[i].lab1, sharma[i].lab2), 1e-12);
}

static void test_de2000_identical_is_zero(void **state)
{
	const double grey[3] = { 50, 0, 0 }, neg_zero[3] = { 50, -0.0, -0.0 };
	int i;

	(void)state;
	for (i = 0; i < ARRAY_SIZE(sharma); i++) {
		assert_true(colour_delta_e2000(sharma[i].lab1, sharma[i].lab1) == 0.0);
		assert_true(colour_delta_e2000(sharma[i].lab2, sharma[i].lab2) == 0.0);
	}
	/* atan2(−0, −0) is −π: signed zeros must not give a hue. */
	assert_true(colour_delta_e2000(grey, neg_zero) == 0.0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_grid_380_780_5_has_81_samples),
		cmocka_unit_test(test_grid_stop_rule),
		cmocka_unit_test(test_grid_rejects_bad_input),
		cmocka_unit_test(test_tables_have_expected_shape),
		cmocka_unit_test(test_table_interp_exact_at_nodes),
		cmocka_unit_test(test_table_interp_linear_between),
		cmocka_unit_test(test_table_interp_zero_outside),
		cmocka_unit_test(test_d65_white_xy),
		cmocka_unit_test(test_d65_white_is_srgb_white),
		cmocka_unit_test(test_d65_matches_cie_table),
		cmocka_unit_test(test_weights_d65_1nm),
		cmocka_unit_test(test_weights_d65_5nm),
		cmocka_unit_test(test_weights_d65_10nm),
		cmocka_unit_test(test_weights_5nm_within_interpolation_bound),
		cmocka_unit_test(test_weights_10nm_within_interpolation_bound),
		cmocka_unit_test(test_weights_single_sample_grid),
		cmocka_unit_test(test_weights_partial_grid),
		cmocka_unit_test(test_weights_errors),
		cmocka_unit_test(test_illuminant_a_xy),
		cmocka_unit_test(test_illuminant_a_is_100_at_560),
		cmocka_unit_test(test_illuminant_e_xy),
		cmocka_unit_test(test_led_b3_xy),
		cmocka_unit_test(test_led_b5_xy),
		cmocka_unit_test(test_leds_peak_at_one),
		cmocka_unit_test(test_narrowband_half_maximum),
		cmocka_unit_test(test_narrowband_on_spectral_locus),
		cmocka_unit_test(test_blackbody_2856_is_illuminant_a),
		cmocka_unit_test(test_blackbody_wien_peak),
		cmocka_unit_test(test_illuminant_names),
		cmocka_unit_test(test_srgb_roundtrip),
		cmocka_unit_test(test_srgb_branches_meet),
		cmocka_unit_test(test_srgb_encode_half),
		cmocka_unit_test(test_srgb_clamps),
		cmocka_unit_test(test_srgb_matrix),
		cmocka_unit_test(test_lab_white),
		cmocka_unit_test(test_lab_mid_grey),
		cmocka_unit_test(test_lab_dark_branch),
		cmocka_unit_test(test_de2000_sharma_table),
		cmocka_unit_test(test_de2000_symmetric),
		cmocka_unit_test(test_de2000_identical_is_zero),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
