/* Where the blur methods fail (docs/model.md, "Where methods fail"): grazing incidence, total
 * internal reflection in the stack, a delta lobe (roughness → 0), very large roughness, tiny
 * sample counts, thousands of layers. Each test asserts what Pearlrig detects (finite values,
 * the energy balance, the capped energy, the stderr) and pins the failure the table states,
 * so the table cannot silently go stale. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "blur_layered.h"
#include "film.h"
#include "film_stack.h"
#include "subsurface_mc.h"
#include "test_util.h"

static void params_30(struct subsurface_mc_params *p, int periods, uint64_t samples)
{
	subsurface_mc_params_default(p);
	p->periods = periods;
	p->samples = samples;
	p->theta_in_count = 1;
	p->theta_in_deg[0] = 30;
}

static void assert_sane(const struct subsurface_mc_table *t)
{
	const struct subsurface_mc_params *p = &t->params;
	int cells = p->theta_in_count * p->theta_out_bins * p->phi_out_bins;

	for (int c = 0; c < cells; c++) {
		assert_true(isfinite(t->brdf[c]) && t->brdf[c] >= 0);
		assert_true(isfinite(t->brdf_stderr[c]) && t->brdf_stderr[c] >= 0);
	}
	for (int a = 0; a < p->theta_in_count; a++) {
		const struct subsurface_mc_energy *e = &t->energy[a];
		double sum = e->reflected + e->nucleus + e->absorbed + e->capped;

		assert_true(isfinite(e->reflected) && isfinite(e->reflected_stderr));
		assert_true(isfinite(e->total) && isfinite(e->mean_events));
		/* the energy balance: every path is accounted for */
		assert_double_equal(sum, e->total, 1e-6);
		assert_double_equal(e->total, 1, 1e-6);
	}
}

static double proj(const struct subsurface_mc_params *p, int j)
{
	double lo = j * 0.5 * M_PI / p->theta_out_bins, hi = (j + 1) * 0.5 * M_PI / p->theta_out_bins;

	return M_PI / p->phi_out_bins * (sin(hi) * sin(hi) - sin(lo) * sin(lo));
}

/* Σ f ∫cos dω over the bins of row a: the energy a table (or binned model) reflects. */
static double binned_energy(const struct subsurface_mc_params *p, const double *f, int a)
{
	double e = 0;

	for (int j = 0; j < p->theta_out_bins; j++)
		for (int k = 0; k < p->phi_out_bins; k++)
			e += f[subsurface_mc_cell(p, a, j, k)] * proj(p, j);
	return e;
}

/* ∫ f cos θ dω of the layered model for light at theta_l (fine midpoint rule). */
static double layered_albedo(const struct blur_layered_params *b, double theta_l_deg)
{
	const int nt = 300, np = 200;
	double t = theta_l_deg * M_PI / 180, l[3] = { -sin(t), 0, cos(t) }, sum = 0;

	for (int i = 0; i < nt; i++) {
		double th = (i + 0.5) * 0.5 * M_PI / nt;

		for (int k = 0; k < np; k++) {
			double ph = (k + 0.5) * 2 * M_PI / np;
			double v[3] = { sin(th) * cos(ph), sin(th) * sin(ph), cos(th) };

			sum += blur_layered_brdf(b, l, v, 1) * cos(th) * sin(th) * (0.5 * M_PI / nt) *
			       (2 * M_PI / np);
		}
	}
	return sum;
}

static void default_layered(struct blur_layered_params *b, double m)
{
	struct render_blur rb;

	render_blur_default(&rb);
	blur_layered_from_render(&rb, m, b);
}

/* θ_in → 90°: the MC stays finite and balanced and, flat, reflects everything (Fresnel → 1);
 * the layered model has no Fresnel rise: its albedo falls toward grazing (a bias nothing
 * detects). θ_in = 90° itself is refused. */
static void test_grazing_incidence(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;
	struct blur_layered_params b;
	double a0, a89;

	params_30(&p, 10, 20000);
	p.theta_in_count = 2;
	p.theta_in_deg[0] = 89;
	p.theta_in_deg[1] = 89.99;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_sane(&t);
	assert_true(t.energy[0].capped == 0 && t.energy[1].capped == 0);
	print_message("# sigma 0.1: reflected %.3f at 89, %.3f at 89.99\n", t.energy[0].reflected,
		      t.energy[1].reflected);
	subsurface_mc_table_free(&t);

	p.sigma = 0;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_sane(&t);
	assert_true(t.energy[1].reflected > 0.99);
	subsurface_mc_table_free(&t);

	p.theta_in_deg[1] = 90;
	assert_int_equal(subsurface_mc_params_validate(&p), -EINVAL);

	default_layered(&b, sqrt(2) * 0.1);
	a0 = layered_albedo(&b, 0);
	a89 = layered_albedo(&b, 89.99);
	print_message("# layered albedo %.3f at 0, %.3f at 89.99 (strength %.3f)\n", a0, a89,
		      b.strength);
	assert_true(isfinite(a89) && a89 > 0);
	assert_true(a89 < a0); /* no Fresnel rise: the documented bias */
}

/* Flat interfaces never reach the aragonite → organic critical angle (58°) from the air; rough
 * ones do: TIR is counted (tir_events), costs events per path, and the balance still holds. */
static void test_total_internal_reflection(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table flat, rough;

	params_30(&p, 10, 20000);
	p.theta_in_deg[0] = 70;
	p.sigma = 0;
	assert_int_equal(subsurface_mc_build(&p, &flat), 0);
	p.sigma = 0.6;
	assert_int_equal(subsurface_mc_build(&p, &rough), 0);
	assert_sane(&flat);
	assert_sane(&rough);
	print_message("# TIR events per path: flat %.3f, sigma 0.6 %.3f; events per path %.1f vs "
		      "%.1f\n", flat.energy[0].tir_events / p.samples,
		      rough.energy[0].tir_events / p.samples, flat.energy[0].mean_events,
		      rough.energy[0].mean_events);
	assert_true(flat.energy[0].tir_events == 0);
	assert_true(rough.energy[0].tir_events > 0.1 * p.samples);
	assert_true(rough.energy[0].mean_events > flat.energy[0].mean_events);
	assert_true(rough.energy[0].capped < 1e-4);
	subsurface_mc_table_free(&flat);
	subsurface_mc_table_free(&rough);
}

/* σ → 0, MC: a delta lobe lands in one bin; the energy is right but the table's value is the
 * bin's average (R / ∫_bin cos dω), set by the binning, not by the physics: halving the bins
 * changes it by the bins' size ratio. σ = 1e-9 behaves as σ = 0 (no NaN from the sampler). */
static void test_delta_lobe_monte_carlo(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t[3];
	double peak[3];

	params_30(&p, 10, 20000);
	for (int i = 0; i < 3; i++) {
		int nonzero = 0, jm, km;

		p.sigma = i == 1 ? 1e-9 : 0;
		p.theta_out_bins = i == 2 ? 20 : 40;
		p.phi_out_bins = i == 2 ? 12 : 24;
		assert_int_equal(subsurface_mc_build(&p, &t[i]), 0);
		assert_sane(&t[i]);
		for (int c = 0; c < p.theta_out_bins * p.phi_out_bins; c++)
			nonzero += t[i].brdf[c] > 0;
		assert_int_equal(nonzero, 1);
		jm = subsurface_mc_theta_bin(&p, 30);
		km = subsurface_mc_phi_bin(&p, 0);
		peak[i] = t[i].brdf[subsurface_mc_cell(&p, 0, jm, km)] * proj(&p, jm);
		assert_double_equal(peak[i], t[i].energy[0].reflected, 1e-9);
		peak[i] = t[i].brdf[subsurface_mc_cell(&p, 0, jm, km)];
	}
	print_message("# delta lobe: table value %.2f /sr on 40x24 bins, %.2f on 20x12\n", peak[0],
		      peak[2]);
	assert_double_equal(peak[1], peak[0], 0.05 * peak[0]);
	assert_true(peak[0] > 2.5 * peak[2]); /* the value is the bin's, not the lobe's */
	for (int i = 0; i < 3; i++)
		subsurface_mc_table_free(&t[i]);
}

/* m → 0, layered: m = 0 is refused (validate); a tiny m makes D a spike that the binned
 * quadrature (sub × sub points per bin) either misses or hits: the binned energy depends on
 * sub by orders of magnitude, where at m = 0.05 it does not. Nothing detects this. */
static void test_delta_lobe_layered(void **state)
{
	(void)state;
	struct subsurface_mc_params lay;
	struct blur_layered_params b;
	double *f, e[2][2];
	const double ms[2] = { 0.05, 0.001 };
	size_t cells;

	params_30(&lay, 10, 1000);
	cells = (size_t)lay.theta_out_bins * lay.phi_out_bins;
	f = malloc(sizeof(double) * cells);
	assert_non_null(f);
	default_layered(&b, 0);
	assert_int_equal(blur_layered_validate(&b), -EINVAL);
	for (int i = 0; i < 2; i++) {
		b.m = ms[i];
		for (int s = 0; s < 2; s++) {
			assert_int_equal(blur_layered_fill_table(&b, &lay, s ? 8 : 1, f), 0);
			for (size_t c = 0; c < cells; c++)
				assert_true(isfinite(f[c]) && f[c] >= 0);
			e[i][s] = binned_energy(&lay, f, 0);
		}
		print_message("# m %.3f: binned energy %.3g (1 point per bin), %.3g (64 points); "
			      "strength %.3f\n", ms[i], e[i][0], e[i][1], b.strength);
	}
	assert_double_equal(e[0][0], e[0][1], 0.01 * e[0][1]);
	assert_double_equal(e[0][1], b.strength, 0.01 * b.strength);
	assert_true(e[1][0] < 1e-3 * e[1][1]);    /* one point per bin misses the spike */
	assert_true(e[1][1] < 0.9 * b.strength);  /* and 64 do not converge either */
	free(f);
}

/* σ = 2 (slopes up to ~60° typical): many multiple-scattering hits per interface, but the
 * table stays finite and balanced and the cap loses nothing; the layered model at m = 2√2
 * stays within its strength. */
static void test_very_large_roughness(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table smooth, rough;
	struct blur_layered_params b;
	double a;

	params_30(&p, 10, 20000);
	assert_int_equal(subsurface_mc_build(&p, &smooth), 0);
	p.sigma = 2;
	assert_int_equal(subsurface_mc_build(&p, &rough), 0);
	assert_sane(&rough);
	print_message("# sigma 2: reflected %.3f (sigma 0.1: %.3f), events per path %.1f (%.1f)\n",
		      rough.energy[0].reflected, smooth.energy[0].reflected,
		      rough.energy[0].mean_events, smooth.energy[0].mean_events);
	assert_true(rough.energy[0].capped < 1e-4);
	assert_true(rough.energy[0].mean_events > smooth.energy[0].mean_events);
	subsurface_mc_table_free(&smooth);
	subsurface_mc_table_free(&rough);

	default_layered(&b, 2 * sqrt(2));
	a = layered_albedo(&b, 30);
	assert_true(isfinite(a) && a > 0 && a <= b.strength * 1.01);
}

/* N = 1..10 paths: every value stays finite, and the reported stderr grows as N shrinks
 * (≈ N^-1/2). It is honest only once some paths have scattered differently: with all N paths
 * leaving the same way the sample spread is 0 and the stderr says 0 — the usual case below
 * N ≈ 6 here (each path's reflected weight is 0 or 1, P(reflect) ≈ 0.15). From N = 10 it
 * bounds the error of the reflected fraction in a majority of seeds (a 1σ bound: ≈ 68 %). */
static void test_tiny_sample_counts(void **state)
{
	(void)state;
	enum { SEEDS = 60 };
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;
	double ref, mean_se[3] = { 0 };
	const uint64_t ns[3] = { 10, 100, 1000 };
	int covered1 = 0, zero1 = 0, covered10 = 0;

	params_30(&p, 10, 200000);
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	ref = t.energy[0].reflected;
	subsurface_mc_table_free(&t);
	for (uint64_t n = 1; n <= 10; n++) {
		p.samples = n;
		p.seed = 77 + n;
		assert_int_equal(subsurface_mc_build(&p, &t), 0);
		assert_sane(&t);
		subsurface_mc_table_free(&t);
	}
	for (int i = 0; i < 3; i++)
		for (int s = 0; s < SEEDS; s++) {
			double err, se;

			p.samples = ns[i];
			p.seed = 1000 + s;
			assert_int_equal(subsurface_mc_build(&p, &t), 0);
			err = fabs(t.energy[0].reflected - ref);
			se = t.energy[0].reflected_stderr;
			mean_se[i] += se / SEEDS;
			if (i == 0)
				covered10 += err <= se;
			subsurface_mc_table_free(&t);
		}
	for (int s = 0; s < SEEDS; s++) {
		p.samples = 1;
		p.seed = 1000 + s;
		assert_int_equal(subsurface_mc_build(&p, &t), 0);
		covered1 += fabs(t.energy[0].reflected - ref) <= t.energy[0].reflected_stderr;
		zero1 += t.energy[0].reflected_stderr == 0;
		subsurface_mc_table_free(&t);
	}
	print_message("# reflected %.4f: N=1 stderr 0 in %d/%d seeds, bounds the error in %d; "
		      "N=10 bounds it in %d/%d; mean stderr N=10 %.4f, 100 %.4f, 1000 %.4f\n", ref,
		      zero1, SEEDS, covered1, covered10, SEEDS, mean_se[0], mean_se[1],
		      mean_se[2]);
	assert_true(covered10 > SEEDS / 2);
	assert_true(zero1 > SEEDS / 2); /* the documented failure: not detected */
	assert_true(mean_se[0] > mean_se[1] && mean_se[1] > mean_se[2]);
	assert_double_equal(mean_se[1] / mean_se[2], sqrt(10), 0.3 * sqrt(10));
}

/* Thousands of layers: MC cost grows with the periods (events per path ≈ 140× from 10 to 1000
 * periods), and the default 10,000-event cap then stops a large share of the paths: the lost
 * energy is reported as capped (the balance still closes), never silently dropped; raising
 * the cap recovers it. The film recursion itself is stable (tests/core/test_film.c,
 * test_stability_*; here 5000 periods stay finite with R + T = 1). */
static void test_thousands_of_layers(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;
	const int periods[3] = { 10, 100, 1000 };
	double events[3], capped[3], capped_big;

	params_30(&p, 10, 2048);
	p.nacre.periods = 1000;
	for (int i = 0; i < 3; i++) {
		p.periods = periods[i];
		assert_int_equal(subsurface_mc_build(&p, &t), 0);
		assert_sane(&t);
		events[i] = t.energy[0].mean_events;
		capped[i] = t.energy[0].capped;
		subsurface_mc_table_free(&t);
	}
	p.max_events = 200000;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_sane(&t);
	capped_big = t.energy[0].capped;
	print_message("# events per path %.1f, %.1f, %.1f at 10, 100, 1000 periods; capped %.3g, "
		      "%.3g, %.3g; with a 200000 cap %.3g (%.0f events per path)\n", events[0],
		      events[1], events[2], capped[0], capped[1], capped[2], capped_big,
		      t.energy[0].mean_events);
	subsurface_mc_table_free(&t);
	assert_true(events[1] > 5 * events[0] && events[2] > 5 * events[1]);
	assert_true(capped[0] == 0 && capped[1] < 1e-3);
	assert_true(capped[2] > 0.05);  /* detected: reported as capped */
	assert_true(capped_big < 0.01); /* the fallback: a larger cap */

	{
		struct nacre n;
		struct film_stack st;
		struct film_setup su;
		struct film_rt rt[2];

		nacre_default(&n);
		n.periods = 5000;
		assert_int_equal(nacre_stack_from_air(&n, &st), 0);
		assert_int_equal(film_setup_init(&su, &st, 60 * M_PI / 180), 0);
		film_setup_coherent(&su, NULL, 550, rt);
		for (int pol = 0; pol < 2; pol++) {
			assert_true(isfinite(rt[pol].R) && isfinite(rt[pol].T));
			assert_double_equal(rt[pol].R + rt[pol].T, 1, 1e-9);
		}
		film_setup_free(&su);
		film_stack_free(&st);
	}
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_grazing_incidence),
		cmocka_unit_test(test_total_internal_reflection),
		cmocka_unit_test(test_delta_lobe_monte_carlo),
		cmocka_unit_test(test_delta_lobe_layered),
		cmocka_unit_test(test_very_large_roughness),
		cmocka_unit_test(test_tiny_sample_counts),
		cmocka_unit_test(test_thousands_of_layers),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
