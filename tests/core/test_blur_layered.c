/* Layered Beckmann blur: energy bound, reciprocity, mirror peak, width; the NLopt fit. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "blur_layered.h"
#include "test_util.h"

static void params(struct blur_layered_params *p)
{
	struct render_blur b;

	render_blur_default(&b);
	blur_layered_from_render(&b, 0.15, p);
}

static void dir(double th_deg, double ph_deg, double v[3])
{
	double t = th_deg * M_PI / 180, f = ph_deg * M_PI / 180;

	v[0] = sin(t) * cos(f);
	v[1] = sin(t) * sin(f);
	v[2] = cos(t);
}

/* ∫ f cos θ_v dω_v <= strength: midpoint rule in (cos² θ... ) θ and φ. */
static void test_energy_within_strength(void **state)
{
	(void)state;
	struct blur_layered_params p;
	const int nt = 400, np = 400;

	params(&p);
	p.growth = 2;
	for (double tl = 0; tl < 89; tl += 10) {
		double l[3], sum = 0;

		dir(tl, 180, l);
		for (int i = 0; i < nt; i++) {
			double t = (i + 0.5) * 0.5 * M_PI / nt;

			for (int j = 0; j < np; j++) {
				double v[3];

				dir(t * 180 / M_PI, (j + 0.5) * 360.0 / np, v);
				sum += blur_layered_brdf(&p, l, v, 1) * cos(t) * sin(t) *
				       (0.5 * M_PI / nt) * (2 * M_PI / np);
			}
		}
		print_message("# theta_l %2.0f: albedo %.4f of strength %.4f\n", tl, sum, p.strength);
		assert_true(sum <= p.strength * 1.01);
		assert_true(sum > 0);
	}
}

static void test_reciprocal_exactly(void **state)
{
	(void)state;
	struct blur_layered_params p;

	params(&p);
	srand(5);
	for (int i = 0; i < 1000; i++) {
		double l[3], v[3];

		dir(89.0 * rand() / RAND_MAX, 360.0 * rand() / RAND_MAX, l);
		dir(89.0 * rand() / RAND_MAX, 360.0 * rand() / RAND_MAX, v);
		assert_true(blur_layered_brdf(&p, l, v, 1) == blur_layered_brdf(&p, v, l, 1));
		assert_true(blur_layered_brdf(&p, l, v, 0.5) == blur_layered_brdf(&p, v, l, 0.5));
	}
}

/* In-plane scan: the peak θ_v and the half-maximum width. */
static void scan(const struct blur_layered_params *p, double tl, double *peak, double *width)
{
	double l[3], best = -1, lo = 90, hi = 0, fbest = 0;

	dir(tl, 180, l);
	for (double t = 0; t < 89.9; t += 0.05) {
		double v[3], f;

		dir(t, 0, v);
		f = blur_layered_brdf(p, l, v, 1);
		if (f > fbest) {
			fbest = f;
			best = t;
		}
	}
	for (double t = 0; t < 89.9; t += 0.05) {
		double v[3];

		dir(t, 0, v);
		if (blur_layered_brdf(p, l, v, 1) >= 0.5 * fbest) {
			lo = fmin(lo, t);
			hi = fmax(hi, t);
		}
	}
	*peak = best;
	*width = hi - lo;
}

static void test_peak_at_mirror_and_width_grows(void **state)
{
	(void)state;
	struct blur_layered_params p;
	double peak, w1, w2;

	/* narrow lobes peak at the mirror; wide ones drift off-specular through 1/cos θ_v */
	params(&p);
	p.m = 0.05;
	p.growth = 0.3;
	scan(&p, 30, &peak, &w1);
	assert_double_equal(peak, 30, 0.5);
	p.growth = 1.5;
	scan(&p, 30, &peak, &w2);
	assert_double_equal(peak, 30, 3);
	assert_true(w2 > 1.5 * w1);
}

static void layout(struct subsurface_mc_params *lay)
{
	subsurface_mc_params_default(lay);
	lay->theta_in_count = 3;
	lay->theta_in_deg[0] = 10;
	lay->theta_in_deg[1] = 30;
	lay->theta_in_deg[2] = 60;
}

/* A table made by the model itself: the fit finds the parameters again. */
static void test_fit_recovers_known_parameters(void **state)
{
	(void)state;
	struct subsurface_mc_table t;
	struct blur_layered_params truth = { 6, 0.8, 0.6, 0.3, 0.1 }, start = { 6, 0.3, 0.9, 0.15, 0.1 };
	struct blur_layered_fit_options o;
	struct blur_layered_fit_result r;
	size_t cells;

	memset(&t, 0, sizeof(t));
	layout(&t.params);
	cells = (size_t)t.params.theta_in_count * t.params.theta_out_bins * t.params.phi_out_bins;
	t.brdf = calloc(cells, sizeof(double));
	assert_non_null(t.brdf);
	assert_int_equal(blur_layered_fill_table(&truth, &t.params, 2, t.brdf), 0);
	blur_layered_fit_options_default(&o);
	o.max_evaluations = 2000;
	assert_int_equal(blur_layered_fit(&t, &start, &o, &r), 0);
	print_message("# growth %.5f decay %.5f strength %.5f, residual %.2e, %d evaluations\n",
		      r.params.growth, r.params.decay, r.params.strength, r.residual_all,
		      r.evaluations);
	assert_double_equal(r.params.growth, truth.growth, 1e-3);
	assert_double_equal(r.params.decay, truth.decay, 1e-3);
	assert_double_equal(r.params.strength, truth.strength, 1e-3);
	assert_true(r.residual_all < 1e-4);
	free(t.brdf);
}

/* Against a real Monte Carlo table the fit does better than the renderer's defaults. */
static void test_fit_improves_on_defaults_against_mc(void **state)
{
	(void)state;
	struct subsurface_mc_params mp;
	struct subsurface_mc_table t;
	struct blur_layered_params start;
	struct blur_layered_fit_options o;
	struct blur_layered_fit_result r0, r;

	layout(&mp);
	mp.periods = 5;
	mp.samples = 50000;
	assert_int_equal(subsurface_mc_build(&mp, &t), 0);
	params(&start);
	start.m = sqrt(2) * mp.sigma;
	assert_int_equal(blur_layered_residual(&start, &t, 2, &r0), 0);
	blur_layered_fit_options_default(&o);
	o.fit_m = 1;
	assert_int_equal(blur_layered_fit(&t, &start, &o, &r), 0);
	print_message("# default residual %.3f, fitted %.3f (30°: %.3f): growth %.3f decay %.3f "
		      "strength %.3f m %.4f\n", r0.residual_all, r.residual_all, r.residual[1],
		      r.params.growth, r.params.decay, r.params.strength, r.params.m);
	assert_true(r.residual_all < r0.residual_all);
	for (int a = 0; a < 3; a++)
		assert_true(isfinite(r.residual[a]));
	subsurface_mc_table_free(&t);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_energy_within_strength),
		cmocka_unit_test(test_reciprocal_exactly),
		cmocka_unit_test(test_peak_at_mirror_and_width_grows),
		cmocka_unit_test(test_fit_recovers_known_parameters),
		cmocka_unit_test(test_fit_improves_on_defaults_against_mc),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
