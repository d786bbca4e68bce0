/* Monte Carlo subsurface BRDF: facet sampler densities, N^-1/2 error, limits against closed
 * forms, energy balance, reciprocity, determinism across thread counts, cache, hard cases; the
 * K-facet surface estimator against the plain walk, the vector lanes against the scalar walk,
 * the binning lookup against acos / atan2. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <dirent.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "film.h"
#include "subsurface_mc.h"
#include "test_util.h"

static void small_params(struct subsurface_mc_params *p)
{
	subsurface_mc_params_default(p);
	p->periods = 3;
	p->samples = 20000;
	p->theta_in_count = 1;
	p->theta_in_deg[0] = 30;
}

/* χ² critical value at upper tail 0.001 for k dof (Wilson–Hilferty, z = 3.0902). */
static double chi2_crit_001(int k)
{
	double a = 2.0 / (9.0 * k), t = 1 - a + 3.0902 * sqrt(a);

	return k * t * t * t;
}

static double phi_n(double x)
{
	return exp(-0.5 * x * x) / sqrt(2 * M_PI);
}

static double cdf_n(double x)
{
	return 0.5 * erfc(-x / sqrt(2));
}

/* Pearson χ² of counts against expected, merging adjacent bins until each expects >= 5.
 * Returns χ² and the dof in *dof. */
static double chi2(const double *count, const double *expect, int n, int *dof)
{
	double c = 0, e = 0, x2 = 0;
	int bins = 0;

	for (int i = 0; i < n; i++) {
		c += count[i];
		e += expect[i];
		if (e >= 5 || i == n - 1) {
			x2 += (c - e) * (c - e) / e;
			bins++;
			c = e = 0;
		}
	}
	*dof = bins - 1;
	return x2;
}

/* tan θ_m of the Gaussian-slope sampler is Rayleigh(σ): F(θ) = 1 − exp(−tan²θ / (2σ²)),
 * p(θ) = tan θ sec²θ / σ² exp(−tan²θ / (2σ²)); φ_m uniform. */
static void test_facet_sampler_matches_its_density(void **state)
{
	(void)state;
	enum { N = 100000, B = 20 };
	const double sigma = 0.3, d[3] = { 0, 0, -1 };
	double ct[B] = { 0 }, cp[B] = { 0 }, e[B];
	struct rng rng;
	int dof;

	for (int f = 0; f < 2; f++) {
		rng_seed(&rng, 7 + f);
		memset(ct, 0, sizeof(ct));
		memset(cp, 0, sizeof(cp));
		for (int i = 0; i < N; i++) {
			double m[3], th, F, ph;

			subsurface_mc_sample_facet(&rng, sigma, f, d, m);
			assert_true(m[2] > 0);
			th = acos(m[2]);
			F = 1 - exp(-tan(th) * tan(th) / (2 * sigma * sigma));
			ph = atan2(m[1], m[0]) + M_PI;
			ct[(int)fmin(F * B, B - 1)]++;
			cp[(int)fmin(ph / (2 * M_PI) * B, B - 1)]++;
		}
		for (int b = 0; b < B; b++)
			e[b] = (double)N / B;
		assert_true(chi2(ct, e, B, &dof) < chi2_crit_001(dof));
		assert_true(chi2(cp, e, B, &dof) < chi2_crit_001(dof));
	}
}

/* Oblique visible-normal sampling: the slope along the ray's horizontal direction, in units of
 * σ, has density φ(u)(1 + c u)^+ / (Φ(1/c) + c φ(1/c)), c = σ tan θ_d. */
static void test_visible_facets_match_their_density(void **state)
{
	(void)state;
	enum { N = 100000, B = 40 };
	const double sigma = 0.4, th = 60 * M_PI / 180;
	const double d[3] = { sin(th), 0, -cos(th) }, c = sigma * tan(th);
	const double lo = -1 / c, hi = 4.5, norm = cdf_n(1 / c) + c * phi_n(1 / c);
	double cnt[B] = { 0 }, e[B];
	struct rng rng;
	int dof;

	rng_seed(&rng, 3);
	for (int i = 0; i < N; i++) {
		double m[3], u;

		subsurface_mc_sample_facet(&rng, sigma, SUBSURFACE_MC_FACET_VISIBLE, d, m);
		assert_true(d[0] * m[0] + d[1] * m[1] + d[2] * m[2] < 0);
		u = -m[0] / m[2] / sigma;
		cnt[(int)fmin(fmax((u - lo) / (hi - lo) * (B - 1), 0), B - 1)]++;
	}
	for (int b = 0; b < B; b++) {
		double x0 = lo + b * (hi - lo) / (B - 1), x1 = b == B - 1 ? INFINITY : x0 + (hi - lo) / (B - 1);
		double F0 = cdf_n(x0) + c * (-phi_n(x0)), F1 = cdf_n(x1) + c * (x1 == INFINITY ? 0 : -phi_n(x1));

		e[b] = N * (F1 - F0) / norm;
	}
	assert_true(chi2(cnt, e, B, &dof) < chi2_crit_001(dof));
}

/* χ² of the visible slope u along the ray's horizontal direction against φ(u)(1 + c u)^+ / norm
 * for a ray of polar angle th and azimuth az (u measured along the azimuth). */
static void check_visible_density(double sigma, double th, double az, int n, uint64_t seed)
{
	enum { B = 40 };
	const double d[3] = { sin(th) * cos(az), sin(th) * sin(az), -cos(th) }, c = sigma * tan(th);
	const double lo = fmax(-1 / c, -4.5), hi = 4.5;
	const double norm = cdf_n(1 / c) + c * phi_n(1 / c);
	double cnt[B] = { 0 }, e[B], x2;
	struct rng rng;
	int dof;

	rng_seed(&rng, seed);
	for (int i = 0; i < n; i++) {
		double m[3], u;

		subsurface_mc_sample_facet(&rng, sigma, SUBSURFACE_MC_FACET_VISIBLE, d, m);
		assert_true(d[0] * m[0] + d[1] * m[1] + d[2] * m[2] < 0);
		assert_double_equal(m[0] * m[0] + m[1] * m[1] + m[2] * m[2], 1, 1e-12);
		u = -(m[0] * cos(az) + m[1] * sin(az)) / m[2] / sigma;
		cnt[(int)fmin(fmax((u - lo) / (hi - lo) * (B - 2) + 1, 0), B - 1)]++;
	}
	/* bin 0: u < lo, bins 1 .. B − 2 uniform over [lo, hi), bin B − 1: u >= hi */
	for (int b = 0; b < B; b++) {
		double x0 = b == 0 ? -1 / c : lo + (b - 1) * (hi - lo) / (B - 2);
		double x1 = b == B - 1 ? INFINITY : lo + b * (hi - lo) / (B - 2);
		double F0 = cdf_n(x0) - c * phi_n(x0), F1 = cdf_n(x1) - (isinf(x1) ? 0 : c * phi_n(x1));

		e[b] = n * (F1 - F0) / norm;
	}
	x2 = chi2(cnt, e, B, &dof);
	print_message("# sigma %.2f theta %.1f c %.3f: chi2 %.1f, %d dof (crit %.1f)\n", sigma,
		      th * 180 / M_PI, c, x2, dof, chi2_crit_001(dof));
	assert_true(x2 < chi2_crit_001(dof));
}

/* The visible sampler on both sides of its c = 1/8 switch (rejection-free below, rejection
 * above), at the bench's σ = 0.1, at a rotated azimuth and at grazing incidence. */
static void test_visible_facets_match_their_density_all_regimes(void **state)
{
	(void)state;
	const double deg = M_PI / 180;

	check_visible_density(0.1, 17 * deg, 0, 200000, 11);          /* c 0.031 */
	check_visible_density(0.1, 30 * deg, 0, 200000, 12);          /* c 0.058 */
	check_visible_density(0.1, atan(1.24), 0.7, 200000, 13);      /* c 0.124: just below */
	check_visible_density(0.1, atan(1.26), -2.1, 200000, 14);     /* c 0.126: just above */
	check_visible_density(0.3, 20 * deg, 2.5, 200000, 15);        /* c 0.109 */
	check_visible_density(0.3, 75 * deg, 0.3, 200000, 16);        /* c 1.12 */
	check_visible_density(0.05, 89 * deg, 0, 200000, 17);         /* c 2.86 */
}

/* The slopes at normal incidence are σ × standard normals (the ziggurat), tails included:
 * χ² of both components over 60 bins in [−4.5, 4.5] plus the two open tails, 10^6 draws. */
static void test_normal_slopes_are_gaussian(void **state)
{
	(void)state;
	enum { N = 1000000, B = 62 };
	const double sigma = 0.2, d[3] = { 0, 0, -1 }, lo = -4.5, hi = 4.5;
	static double cnt[2][B];
	double e[B], x2;
	struct rng rng;
	int dof;

	memset(cnt, 0, sizeof(cnt));
	rng_seed(&rng, 99);
	for (int i = 0; i < N; i++) {
		double m[3];

		subsurface_mc_sample_facet(&rng, sigma, SUBSURFACE_MC_FACET_VISIBLE, d, m);
		for (int k = 0; k < 2; k++) {
			double u = -m[k] / m[2] / sigma;

			cnt[k][(int)fmin(fmax((u - lo) / (hi - lo) * (B - 2) + 1, 0), B - 1)]++;
		}
	}
	for (int b = 0; b < B; b++) {
		double x0 = b == 0 ? -INFINITY : lo + (b - 1) * (hi - lo) / (B - 2);
		double x1 = b == B - 1 ? INFINITY : lo + b * (hi - lo) / (B - 2);

		e[b] = N * (cdf_n(x1) - cdf_n(x0));
	}
	for (int k = 0; k < 2; k++) {
		x2 = chi2(cnt[k], e, B, &dof);
		print_message("# slope %d: chi2 %.1f, %d dof (crit %.1f)\n", k, x2, dof,
			      chi2_crit_001(dof));
		assert_true(x2 < chi2_crit_001(dof));
	}
}

static void test_fresnel_matches_film(void **state)
{
	(void)state;
	for (double a = 0; a < 89; a += 7) {
		double rs, rp, ci = cos(a * M_PI / 180);
		struct film_rt s = fresnel_power(1.43, 1.68, a * M_PI / 180, FILM_POL_S);
		struct film_rt q = fresnel_power(1.43, 1.68, a * M_PI / 180, FILM_POL_P);

		subsurface_mc_fresnel(1.43, 1.68, ci, &rs, &rp);
		assert_double_equal(rs, s.R, 1e-12);
		assert_double_equal(rp, q.R, 1e-12);
	}
}

/* Standard deviation across 32 seeds of one well-populated bin falls as N^−1/2. */
static void test_error_falls_as_inverse_sqrt_n(void **state)
{
	(void)state;
	enum { SEEDS = 32, NN = 4 };
	const uint64_t ns[NN] = { 1000, 4000, 16000, 64000 };
	double x[NN], y[NN], mx = 0, my = 0, sxy = 0, sxx = 0, slope, rep = 0, spread = 0;
	struct subsurface_mc_params p;

	small_params(&p);
	p.theta_out_bins = 9;
	p.phi_out_bins = 4;
	for (int i = 0; i < NN; i++) {
		double s1 = 0, s2 = 0, se = 0;

		p.samples = ns[i];
		for (int s = 0; s < SEEDS; s++) {
			struct subsurface_mc_table t;
			int cell = subsurface_mc_cell(&p, 0, subsurface_mc_theta_bin(&p, 30), 0);

			p.seed = 100 + s;
			assert_int_equal(subsurface_mc_build(&p, &t), 0);
			s1 += t.brdf[cell];
			s2 += t.brdf[cell] * t.brdf[cell];
			se += t.brdf_stderr[cell];
			subsurface_mc_table_free(&t);
		}
		s1 /= SEEDS;
		x[i] = log((double)ns[i]);
		y[i] = 0.5 * log((s2 / SEEDS - s1 * s1) * SEEDS / (SEEDS - 1));
		rep = se / SEEDS;
		spread = exp(y[i]);
	}
	for (int i = 0; i < NN; i++) {
		mx += x[i] / NN;
		my += y[i] / NN;
	}
	for (int i = 0; i < NN; i++) {
		sxy += (x[i] - mx) * (y[i] - my);
		sxx += (x[i] - mx) * (x[i] - mx);
	}
	slope = sxy / sxx;
	print_message("# slope %.3f, reported stderr %.4g vs spread %.4g\n", slope, rep, spread);
	assert_double_equal(slope, -0.5, 0.1);
	assert_true(rep / spread < 1.5 && spread / rep < 1.5);
}

static void incoherent_r(const struct nacre *n0, int periods, double theta_deg, double out[2])
{
	struct nacre n = *n0;
	struct film_stack st;
	struct film_setup su;
	struct film_rt rt[2];

	n.periods = periods;
	assert_int_equal(nacre_stack_from_air(&n, &st), 0);
	assert_int_equal(film_setup_init(&su, &st, theta_deg * M_PI / 180), 0);
	film_setup_incoherent(&su, 550, rt);
	out[0] = rt[0].R;
	out[1] = rt[1].R;
	film_setup_free(&su);
	film_stack_free(&st);
}

/* σ → 0: every reflected path in the specular bin, total = the incoherent stack reflectance. */
static void test_flat_limit_is_incoherent_stack(void **state)
{
	(void)state;
	const enum subsurface_mc_pol pols[3] = { SUBSURFACE_MC_POL_SPLIT, SUBSURFACE_MC_POL_S,
						 SUBSURFACE_MC_POL_P };
	struct subsurface_mc_params p;
	double R[2];

	small_params(&p);
	p.periods = 8;
	p.sigma = 1e-9;
	p.samples = 40000;
	incoherent_r(&p.nacre, p.periods, 30, R);
	for (int i = 0; i < 3; i++) {
		struct subsurface_mc_table t;
		const struct subsurface_mc_energy *e;
		int spec = subsurface_mc_cell(&p, 0, subsurface_mc_theta_bin(&p, 30), 0);
		double expect = i == 0 ? 0.5 * (R[0] + R[1]) : R[i - 1], binned = 0;

		p.pol = pols[i];
		assert_int_equal(subsurface_mc_build(&p, &t), 0);
		e = &t.energy[0];
		for (int c = 0; c < p.theta_out_bins * p.phi_out_bins; c++)
			if (c != spec)
				assert_true(t.brdf[c] == 0);
		{
			int j = subsurface_mc_theta_bin(&p, 30);
			double lo = j * M_PI / 2 / p.theta_out_bins, hi = (j + 1) * M_PI / 2 / p.theta_out_bins;

			binned = t.brdf[spec] * M_PI / p.phi_out_bins *
				 (sin(hi) * sin(hi) - sin(lo) * sin(lo));
		}
		assert_double_equal(binned, e->reflected, 1e-9);
		assert_double_equal(e->reflected, expect, 4 * e->reflected_stderr);
		subsurface_mc_table_free(&t);
	}
}

/* One rough interface (every index below the air the same): the reflected fraction is the
 * Fresnel reflectance averaged over the visible facets, ≈ Fresnel at θ_in for small σ. */
static void test_single_rough_interface_reflects_fresnel(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;
	double rs, rp, fr;

	small_params(&p);
	p.periods = 1;
	p.nacre.organic_index = p.nacre.nucleus_index = p.nacre.aragonite_index;
	p.sigma = 0.05;
	p.samples = 100000;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	subsurface_mc_fresnel(1, p.nacre.aragonite_index, cos(30 * M_PI / 180), &rs, &rp);
	fr = 0.5 * (rs + rp);
	assert_double_equal(t.energy[0].reflected, fr, 4 * t.energy[0].reflected_stderr + 0.01 * fr);
	subsurface_mc_table_free(&t);

	/* the same through the MEAN polarisation's Fresnel choice, and through s and p alone */
	p.pol = SUBSURFACE_MC_POL_MEAN;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_double_equal(t.energy[0].reflected, fr, 4 * t.energy[0].reflected_stderr + 0.01 * fr);
	subsurface_mc_table_free(&t);
	p.pol = SUBSURFACE_MC_POL_S;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_double_equal(t.energy[0].reflected, rs, 4 * t.energy[0].reflected_stderr + 0.01 * rs);
	subsurface_mc_table_free(&t);
	p.pol = SUBSURFACE_MC_POL_P;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_double_equal(t.energy[0].reflected, rp, 4 * t.energy[0].reflected_stderr + 0.01 * rp);
	subsurface_mc_table_free(&t);
}

/* reflected + nucleus + absorbed + capped = 1 within 4 stderr, with absorption and roulette. */
static void test_energy_balance(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;

	small_params(&p);
	p.periods = 10;
	p.theta_in_count = 3;
	p.theta_in_deg[1] = 60;
	p.theta_in_deg[2] = 85;
	p.absorb_aragonite_per_nm = 2e-4;
	p.absorb_organic_per_nm = 1e-3;
	p.roulette_threshold = 0.5;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	for (int a = 0; a < p.theta_in_count; a++) {
		const struct subsurface_mc_energy *e = &t.energy[a];
		double sum = e->reflected + e->nucleus + e->absorbed + e->capped;

		assert_true(e->absorbed > 0.01);
		assert_double_equal(sum, e->total, 1e-6);
		assert_double_equal(sum, 1, 4 * e->total_stderr + 1e-9);
		assert_true(e->capped < 1e-4);
	}
	subsurface_mc_table_free(&t);
}

/* The energy stopped by the bounce cap is tiny, even with steep facets. */
static void test_capped_energy_is_tiny(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;

	small_params(&p);
	p.periods = 10;
	p.sigma = 0.5;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	print_message("# capped %g (%g paths), mean events %.1f\n", t.energy[0].capped,
		      t.energy[0].capped_paths, t.energy[0].mean_events);
	assert_true(t.energy[0].capped < 1e-4);
	assert_double_equal(t.energy[0].total, 1, 1e-6);
	subsurface_mc_table_free(&t);
}

/* f(θ_a → θ_b) = f(θ_b → θ_a) in the plane of incidence (bin centres as θ_in). */
static void test_reciprocity(void **state)
{
	(void)state;
	const double th[3] = { 22.5, 37.5, 52.5 };
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;

	small_params(&p);
	p.sigma = 0.1;
	p.samples = 400000;
	p.theta_out_bins = 18;
	p.phi_out_bins = 12;
	p.theta_in_count = 3;
	memcpy(p.theta_in_deg, th, sizeof(th));
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	for (int a = 0; a < 3; a++)
		for (int b = a + 1; b < 3; b++) {
			int ab = subsurface_mc_cell(&p, a, subsurface_mc_theta_bin(&p, th[b]), 0);
			int ba = subsurface_mc_cell(&p, b, subsurface_mc_theta_bin(&p, th[a]), 0);
			double se = hypot(t.brdf_stderr[ab], t.brdf_stderr[ba]);

			print_message("# f(%g->%g) = %.4f, f(%g->%g) = %.4f, stderr %.4f\n", th[a],
				      th[b], t.brdf[ab], th[b], th[a], t.brdf[ba], se);
			assert_true(t.brdf[ab] > 5 * se);
			assert_double_equal(t.brdf[ab], t.brdf[ba], 4 * se);
		}
	subsurface_mc_table_free(&t);
}

static void assert_table_sane(const struct subsurface_mc_table *t)
{
	const struct subsurface_mc_params *p = &t->params;
	int cells = p->theta_in_count * p->theta_out_bins * p->phi_out_bins;

	for (int c = 0; c < cells; c++) {
		assert_true(isfinite(t->brdf[c]) && t->brdf[c] >= 0);
		assert_true(isfinite(t->brdf_stderr[c]) && t->brdf_stderr[c] >= 0);
	}
	for (int a = 0; a < p->theta_in_count; a++) {
		const struct subsurface_mc_energy *e = &t->energy[a];

		assert_true(isfinite(e->reflected) && isfinite(e->nucleus) && isfinite(e->total));
		assert_true(isfinite(e->reflected_stderr) && isfinite(e->total_stderr));
		assert_true(e->reflected >= 0 && e->nucleus >= 0);
	}
}

static void test_default_table_is_finite_and_nonnegative(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;

	subsurface_mc_params_default(&p);
	p.periods = 5;
	p.samples = 5000;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_table_sane(&t);
	subsurface_mc_table_free(&t);
}

/* Σ_b (x_b − y_b)² / (se_x² + se_y²) over the bins both tables estimate well (both values > 0,
 * relative stderr < 0.3: an empty or nearly empty bin's stderr is not yet an estimate), its
 * count in *n, and the row quantities' largest |z| in *zmax. */
static double table_chi2(const struct subsurface_mc_table *x, const struct subsurface_mc_table *y,
			 int *n, double *zmax)
{
	const struct subsurface_mc_params *p = &x->params;
	const struct subsurface_mc_energy *ex = &x->energy[0], *ey = &y->energy[0];
	double c2 = 0, z[2];

	*n = 0;
	for (int c = 0; c < p->theta_out_bins * p->phi_out_bins; c++) {
		double a = x->brdf[c], b = y->brdf[c], sa = x->brdf_stderr[c], sb = y->brdf_stderr[c];

		if (!(a > 0 && b > 0 && sa < 0.3 * a && sb < 0.3 * b))
			continue;
		c2 += (a - b) * (a - b) / (sa * sa + sb * sb);
		(*n)++;
	}
	z[0] = (ex->reflected - ey->reflected) / hypot(ex->reflected_stderr, ey->reflected_stderr);
	z[1] = (ex->nucleus - ey->nucleus) / hypot(ex->nucleus_stderr, ey->nucleus_stderr);
	*zmax = fmax(fabs(z[0]), fabs(z[1]));
	return c2;
}

/* RMS relative stderr over the bins carrying 99 % of the reflected energy. */
static double rms_rel_99(const struct subsurface_mc_table *t)
{
	const struct subsurface_mc_params *p = &t->params;
	const int n = p->theta_out_bins * p->phi_out_bins;
	double *e = malloc(sizeof(double) * n), *r = malloc(sizeof(double) * n), tot = 0, acc = 0;
	double s2 = 0;
	int used = 0;

	assert_non_null(e);
	assert_non_null(r);
	for (int j = 0; j < p->theta_out_bins; j++) {
		double lo = j * M_PI / 2 / p->theta_out_bins, hi = (j + 1) * M_PI / 2 / p->theta_out_bins;
		double proj = M_PI / p->phi_out_bins * (sin(hi) * sin(hi) - sin(lo) * sin(lo));

		for (int k = 0; k < p->phi_out_bins; k++) {
			int c = subsurface_mc_cell(p, 0, j, k);

			e[c] = t->brdf[c] * proj;
			r[c] = t->brdf[c] > 0 ? t->brdf_stderr[c] / t->brdf[c] : INFINITY;
			tot += e[c];
		}
	}
	while (acc < 0.99 * tot) {
		int best = 0;

		for (int c = 1; c < n; c++)
			if (e[c] > e[best])
				best = c;
		acc += e[best];
		s2 += r[best] * r[best];
		e[best] = -1;
		used++;
	}
	free(e);
	free(r);
	return sqrt(s2 / used);
}

/* The K-facet surface estimator is the plain one-facet walk's expectation: the same tables
 * within their standard errors (χ² over the well-estimated bins below its 0.001 point, the row
 * fractions within 4 stderr), for several roughnesses, angles, K (also K not a multiple of the
 * four lanes), polarisation modes and both facet models; and it has the smaller errors. */
static void test_surface_facets_agree_with_plain_walk(void **state)
{
	(void)state;
	const struct {
		double sigma, theta;
		int ke, kx;
		enum subsurface_mc_pol pol;
		enum subsurface_mc_facet facet;
	} cases[] = {
		{ 0.1, 30, SUBSURFACE_MC_ENTRY_FACETS, SUBSURFACE_MC_EXIT_FACETS,
		  SUBSURFACE_MC_POL_SPLIT, SUBSURFACE_MC_FACET_VISIBLE },
		{ 0.3, 60, 7, 13, SUBSURFACE_MC_POL_SPLIT, SUBSURFACE_MC_FACET_VISIBLE },
		{ 0.2, 10, 64, 128, SUBSURFACE_MC_POL_MEAN, SUBSURFACE_MC_FACET_VISIBLE },
		{ 0.6, 70, 3, 5, SUBSURFACE_MC_POL_P, SUBSURFACE_MC_FACET_VISIBLE },
		{ 0.3, 45, 6, 16, SUBSURFACE_MC_POL_S, SUBSURFACE_MC_FACET_PAPER },
	};

	for (size_t i = 0; i < sizeof(cases) / sizeof(cases[0]); i++) {
		struct subsurface_mc_params p;
		struct subsurface_mc_table plain, split;
		double c2, zmax, rp, rs;
		int n;

		small_params(&p);
		p.periods = 5;
		p.theta_out_bins = 18;
		p.phi_out_bins = 8;
		p.samples = 200000;
		p.sigma = cases[i].sigma;
		p.theta_in_deg[0] = cases[i].theta;
		p.pol = cases[i].pol;
		p.facet = cases[i].facet;
		p.entry_facets = p.exit_facets = 1;
		p.seed = 31 + i;
		assert_int_equal(subsurface_mc_build(&p, &plain), 0);
		p.entry_facets = cases[i].ke;
		p.exit_facets = cases[i].kx;
		p.seed = 71 + i;
		assert_int_equal(subsurface_mc_build(&p, &split), 0);
		c2 = table_chi2(&plain, &split, &n, &zmax);
		rp = rms_rel_99(&plain);
		rs = rms_rel_99(&split);
		print_message("# sigma %.1f theta %.0f K %d/%d: chi2 %.1f over %d bins (crit %.1f), "
			      "max |z| %.2f; rel RMS stderr plain %.4f, K facets %.4f\n",
			      cases[i].sigma, cases[i].theta, cases[i].ke, cases[i].kx, c2, n,
			      chi2_crit_001(n), zmax, rp, rs);
		assert_true(n > 30);
		assert_true(c2 < chi2_crit_001(n));
		assert_true(zmax < 4);
		assert_double_equal(split.energy[0].total, 1, 1e-6); /* every path's balance */
		assert_true(rs < rp);
		subsurface_mc_table_free(&plain);
		subsurface_mc_table_free(&split);
	}
}

/* What the K facets buy at the bench's stack (20 periods, σ 0.1, 30°): at equal paths the
 * relative stderr over the bins with 99 % of the energy falls by more than 2.5× (variance
 * more than 6×) against the plain walk. */
static void test_surface_facets_reduce_the_error(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table plain, split;
	double rp, rs;

	subsurface_mc_params_default(&p);
	p.periods = 20;
	p.theta_in_count = 1;
	p.theta_in_deg[0] = 30;
	p.samples = 100000;
	assert_int_equal(subsurface_mc_build(&p, &split), 0);
	p.entry_facets = p.exit_facets = 1;
	assert_int_equal(subsurface_mc_build(&p, &plain), 0);
	rp = rms_rel_99(&plain);
	rs = rms_rel_99(&split);
	print_message("# rel RMS stderr (99 %% energy), 10^5 paths: plain %.4f, K facets %.4f "
		      "(%.1fx)\n", rp, rs, rp / rs);
	assert_true(rp > 2.5 * rs);
	subsurface_mc_table_free(&plain);
	subsurface_mc_table_free(&split);
}

/* The vector lanes (inner interfaces four paths at a time) and the scalar walk are the same
 * physics: a vanishing absorption (1e-12 per nm, a change of 10^-8 in the energy) sends every
 * event through the scalar walk; the tables agree within their errors. */
static void test_vector_lanes_agree_with_scalar_walk(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table vec, sca;
	double c2, zmax;
	int n;

	small_params(&p);
	p.periods = 10;
	p.sigma = 0.2;
	p.theta_in_deg[0] = 40;
	p.theta_out_bins = 18;
	p.phi_out_bins = 8;
	p.samples = 200000;
	assert_int_equal(subsurface_mc_build(&p, &vec), 0);
	p.absorb_aragonite_per_nm = 1e-12;
	p.seed = 5;
	assert_int_equal(subsurface_mc_build(&p, &sca), 0);
	c2 = table_chi2(&vec, &sca, &n, &zmax);
	print_message("# vector vs scalar: chi2 %.1f over %d bins (crit %.1f), max |z| %.2f, "
		      "events %.2f vs %.2f\n", c2, n, chi2_crit_001(n), zmax, vec.energy[0].mean_events,
		      sca.energy[0].mean_events);
	assert_true(n > 30);
	assert_true(c2 < chi2_crit_001(n));
	assert_true(zmax < 4);
	assert_double_equal(vec.energy[0].mean_events, sca.energy[0].mean_events, 0.2);
	subsurface_mc_table_free(&vec);
	subsurface_mc_table_free(&sca);
}

/* The binning lookup (cosine and pseudo-angle tables, no acos / atan2) gives every direction
 * the bin of its angles, on the default layout and on coarse, odd and the finest ones; only
 * directions within 10^-5 rad of an edge may go either way. */
static void test_bin_lookup_matches_angles(void **state)
{
	(void)state;
	enum { N = 20000 };
	const int layouts[4][2] = { { 40, 24 }, { 1, 1 }, { 7, 5 }, { 1024, 1024 } };
	static double d[N][3], th[N];
	static int cell[N], near[N];
	struct rng rng;

	rng_seed(&rng, 17);
	for (int L = 0; L < 4; L++) {
		struct subsurface_mc_params p;
		const double dth = M_PI / 2 / layouts[L][0], dph = M_PI / layouts[L][1];
		int checked = 0;

		subsurface_mc_params_default(&p);
		p.theta_out_bins = layouts[L][0];
		p.phi_out_bins = layouts[L][1];
		for (int i = 0; i < N; i++) {
			/* uniform over the hemisphere, and every fourth one on a bin edge ± 2e-5 */
			double t = acos(rng_uniform(&rng)), ph = (2 * rng_uniform(&rng) - 1) * M_PI;
			double fth, fph;

			if (i % 4 == 0) {
				t = fmin(fmax(round(t / dth) * dth + (rng_uniform(&rng) - 0.5) * 4e-5,
					      1e-7), M_PI / 2 - 1e-7);
				ph = round(ph / dph) * dph + (rng_uniform(&rng) - 0.5) * 4e-5;
			}
			d[i][0] = sin(t) * cos(ph);
			d[i][1] = sin(t) * sin(ph);
			d[i][2] = cos(t);
			th[i] = t;
			fth = t / dth;
			fph = fabs(atan2(d[i][1], d[i][0])) / dph;
			near[i] = fabs(fth - round(fth)) * dth < 1e-5 || fabs(fph - round(fph)) * dph < 1e-5;
		}
		assert_int_equal(subsurface_mc_out_cells(&p, N, d, cell), 0);
		for (int i = 0; i < N; i++) {
			if (near[i])
				continue;
			assert_int_equal(cell[i], subsurface_mc_theta_bin(&p, th[i] * 180 / M_PI) *
							  p.phi_out_bins +
						  subsurface_mc_phi_bin(&p, atan2(d[i][1], d[i][0]) *
									     180 / M_PI));
			checked++;
		}
		assert_true(checked > N / 2);
	}
	{
		/* straight up, φ = 180° exactly, and a direction into the surface refused */
		struct subsurface_mc_params p;
		const double dd[3][3] = { { 0, 0, 1 }, { -0.5, 0, 0.86602540378443865 },
					  { 0, 0, -1 } };
		int c[2];

		subsurface_mc_params_default(&p);
		assert_int_equal(subsurface_mc_out_cells(&p, 2, dd, c), 0);
		assert_int_equal(c[0], 0);
		assert_int_equal(c[1], subsurface_mc_theta_bin(&p, 30) * p.phi_out_bins +
					       p.phi_out_bins - 1);
		assert_int_equal(subsurface_mc_out_cells(&p, 3, dd, c), -EINVAL);
	}
}

/* Bit-identical tables on 1, 2 and 3 threads: with absorption and roulette (the scalar walk)
 * and without (the vector lanes), with a last chunk shorter than the others. */
static void test_same_table_for_any_thread_count(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	size_t cells;
	int saved = omp_get_max_threads();

	small_params(&p);
	p.samples = 30000;
	cells = (size_t)p.theta_out_bins * p.phi_out_bins;
	for (int mode = 0; mode < 2; mode++) {
		struct subsurface_mc_table t[3];

		p.absorb_organic_per_nm = mode ? 0 : 1e-3;
		p.roulette_threshold = mode ? 0.01 : 0.3;
		for (int n = 0; n < 3; n++) {
			omp_set_num_threads(n + 1);
			assert_int_equal(subsurface_mc_build(&p, &t[n]), 0);
		}
		omp_set_num_threads(saved);
		for (int n = 1; n < 3; n++) {
			assert_memory_equal(t[0].brdf, t[n].brdf, cells * sizeof(double));
			assert_memory_equal(t[0].brdf_stderr, t[n].brdf_stderr, cells * sizeof(double));
			assert_memory_equal(t[0].energy, t[n].energy, sizeof(*t[0].energy));
		}
		for (int n = 0; n < 3; n++)
			subsurface_mc_table_free(&t[n]);
	}
}

static void remove_dir(const char *dir)
{
	char cmd[512];

	snprintf(cmd, sizeof(cmd), "rm -rf '%s'", dir);
	assert_int_equal(system(cmd), 0);
}

static void test_cache_round_trip_and_corrupt_file(void **state)
{
	(void)state;
	char dir[] = "/tmp/pearlrig-ssmc-XXXXXX", path[1024] = "";
	struct subsurface_mc_params p;
	struct subsurface_mc_table t0, t1, t2;
	enum subsurface_mc_source src;
	size_t cells;
	int store_error;
	struct dirent *de;
	DIR *dh;
	FILE *f;

	assert_non_null(mkdtemp(dir));
	small_params(&p);
	p.samples = 5000;
	cells = (size_t)p.theta_out_bins * p.phi_out_bins;
	assert_int_equal(subsurface_mc_table_get(&p, dir, &t0, &src, &store_error), 0);
	assert_int_equal(src, SUBSURFACE_MC_BUILT);
	assert_int_equal(store_error, 0);
	assert_int_equal(subsurface_mc_table_get(&p, dir, &t1, &src, &store_error), 0);
	assert_int_equal(src, SUBSURFACE_MC_LOADED);
	assert_memory_equal(t0.brdf, t1.brdf, cells * sizeof(double));
	assert_memory_equal(t0.brdf_stderr, t1.brdf_stderr, cells * sizeof(double));
	assert_memory_equal(t0.energy, t1.energy, sizeof(*t0.energy));

	dh = opendir(dir);
	assert_non_null(dh);
	while ((de = readdir(dh)))
		if (de->d_name[0] != '.')
			snprintf(path, sizeof(path), "%s/%s", dir, de->d_name);
	closedir(dh);
	f = fopen(path, "r+b");
	assert_non_null(f);
	fseek(f, -100, SEEK_END);
	fputs("corrupt", f);
	fclose(f);
	assert_int_equal(subsurface_mc_table_get(&p, dir, &t2, &src, &store_error), 0);
	assert_int_equal(src, SUBSURFACE_MC_REBUILT);
	assert_memory_equal(t0.brdf, t2.brdf, cells * sizeof(double));

	/* another seed, or another estimator (K facets), is another key: a miss, not a stale hit */
	subsurface_mc_table_free(&t2);
	p.seed = 2;
	assert_int_equal(subsurface_mc_table_get(&p, dir, &t2, &src, &store_error), 0);
	assert_int_equal(src, SUBSURFACE_MC_BUILT);
	subsurface_mc_table_free(&t2);
	p.exit_facets = 1;
	assert_int_equal(subsurface_mc_table_get(&p, dir, &t2, &src, &store_error), 0);
	assert_int_equal(src, SUBSURFACE_MC_BUILT);
	subsurface_mc_table_free(&t0);
	subsurface_mc_table_free(&t1);
	subsurface_mc_table_free(&t2);
	remove_dir(dir);
}

/* Grazing incidence, huge roughness, 1..10 paths: no crash, finite, stderr honest. */
static void test_hard_cases_stay_finite(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;

	small_params(&p);
	p.theta_in_deg[0] = 89;
	p.sigma = 2;
	p.samples = 20000;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_table_sane(&t);
	assert_double_equal(t.energy[0].total, 1, 1e-6);
	subsurface_mc_table_free(&t);

	for (uint64_t n = 1; n <= 10; n++) {
		p.samples = n;
		p.theta_in_deg[0] = 30;
		p.sigma = n % 2 ? 0.1 : 2;
		assert_int_equal(subsurface_mc_build(&p, &t), 0);
		assert_table_sane(&t);
		for (int c = 0; c < p.theta_out_bins * p.phi_out_bins; c++)
			if (t.brdf[c] > 0)
				assert_true(t.brdf_stderr[c] > 0);
		subsurface_mc_table_free(&t);
	}
	p.samples = 0;
	assert_int_equal(subsurface_mc_build(&p, &t), -EINVAL);
	p.samples = 10;
	p.exit_facets = 0;
	assert_int_equal(subsurface_mc_params_validate(&p), -EINVAL);
	p.exit_facets = SUBSURFACE_MC_MAX_FACETS + 1;
	assert_int_equal(subsurface_mc_params_validate(&p), -EINVAL);
	p.exit_facets = SUBSURFACE_MC_MAX_FACETS;
	p.entry_facets = 0;
	assert_int_equal(subsurface_mc_params_validate(&p), -EINVAL);
}

/* Steep facets send rays past the aragonite → organic critical angle (58°): TIR, all finite. */
static void test_total_internal_reflection_in_the_stack(void **state)
{
	(void)state;
	struct subsurface_mc_params p;
	struct subsurface_mc_table t;

	small_params(&p);
	p.periods = 10;
	p.sigma = 0.6;
	p.theta_in_deg[0] = 70;
	assert_int_equal(subsurface_mc_build(&p, &t), 0);
	assert_true(t.energy[0].tir_events > 100);
	assert_table_sane(&t);
	assert_double_equal(t.energy[0].total, 1, 1e-6);
	subsurface_mc_table_free(&t);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_facet_sampler_matches_its_density),
		cmocka_unit_test(test_visible_facets_match_their_density),
		cmocka_unit_test(test_visible_facets_match_their_density_all_regimes),
		cmocka_unit_test(test_normal_slopes_are_gaussian),
		cmocka_unit_test(test_fresnel_matches_film),
		cmocka_unit_test(test_error_falls_as_inverse_sqrt_n),
		cmocka_unit_test(test_flat_limit_is_incoherent_stack),
		cmocka_unit_test(test_single_rough_interface_reflects_fresnel),
		cmocka_unit_test(test_energy_balance),
		cmocka_unit_test(test_capped_energy_is_tiny),
		cmocka_unit_test(test_reciprocity),
		cmocka_unit_test(test_default_table_is_finite_and_nonnegative),
		cmocka_unit_test(test_surface_facets_agree_with_plain_walk),
		cmocka_unit_test(test_surface_facets_reduce_the_error),
		cmocka_unit_test(test_vector_lanes_agree_with_scalar_walk),
		cmocka_unit_test(test_bin_lookup_matches_angles),
		cmocka_unit_test(test_same_table_for_any_thread_count),
		cmocka_unit_test(test_cache_round_trip_and_corrupt_file),
		cmocka_unit_test(test_hard_cases_stay_finite),
		cmocka_unit_test(test_total_internal_reflection_in_the_stack),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
