/* The Fisher information and Cramér–Rao bounds of capture plans (core/plan_fisher.c) and the
 * basis images they are made from (core/light_basis.c): the bound against closed forms and a
 * Monte Carlo estimator on a linear-Gaussian model, the per-pattern variance approximation
 * against the exact per-pixel sum on a rendered pearl, light transport's linearity, the
 * saturation cap, packing, a split across "ranks" giving the one-process result bit for
 * bit, the evaluation's arithmetic against its formula written out, and a batch (computed by
 * distinct patterns) giving what each plan gives alone. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "illuminant.h"
#include "light_basis.h"
#include "plan_fisher.h"
#include "render.h"
#include "rng.h"
#include "test_util.h"

#define P PLAN_PARAM_COUNT

/* ---- a synthetic pearl: constant basis, given derivative images ------------------------------- */

/* Fill gram and beta from kept images exactly as light_basis does (weight w). */
static void synth_reduce(struct plan_pearl *pp)
{
	int L = pp->led_count;
	size_t n = (size_t)pp->entry_count;

	pp->gram = calloc((size_t)L * L * P * P, sizeof(double));
	pp->beta = calloc((size_t)L * L * P, sizeof(double));
	assert_non_null(pp->gram);
	assert_non_null(pp->beta);
	for (int l = 0; l < L; l++)
		for (int l2 = 0; l2 < L; l2++)
			for (int p = 0; p < P; p++)
				for (int q = 0; q < P; q++) {
					double s = 0;

					for (size_t i = 0; i < n; i++)
						s += (double)pp->deriv[((size_t)l * P + p) * n + i] *
						     pp->deriv[((size_t)l2 * P + q) * n + i];
					pp->gram[(((size_t)l * L + l2) * P + p) * P + q] = pp->weight * s;
				}
	for (int l = 0; l < L; l++)
		for (int m = 0; m < L; m++)
			for (int p = 0; p < P; p++) {
				double s2 = 0, sb = 0;

				for (size_t i = 0; i < n; i++) {
					double d = pp->deriv[((size_t)l * P + p) * n + i];

					s2 += d * d;
					sb += d * d * pp->basis[(size_t)m * n + i];
				}
				pp->beta[((size_t)l * L + m) * P + p] = s2 > 0 ? sb / s2 : 0;
			}
	pp->sky_count = 1;
	pp->sky = malloc((size_t)L * sizeof(float));
	assert_non_null(pp->sky);
	for (int l = 0; l < L; l++) {
		pp->peak[l] = 0;
		for (size_t i = 0; i < n; i++)
			if (pp->basis[(size_t)l * n + i] > pp->peak[l])
				pp->peak[l] = pp->basis[(size_t)l * n + i];
		pp->sky[l] = (float)pp->peak[l];
	}
}

/* One LED, n entries of brightness b0, derivatives drawn from rng stream `seed`. */
static void synth_pearl(struct plan_pearl *pp, int n, double b0, uint64_t seed)
{
	struct rng r;

	memset(pp, 0, sizeof(*pp));
	pp->led_count = 1;
	pp->entry_count = n;
	pp->weight = 1;
	pp->basis = malloc((size_t)n * sizeof(float));
	pp->deriv = malloc((size_t)n * P * sizeof(float));
	assert_non_null(pp->basis);
	assert_non_null(pp->deriv);
	rng_stream(&r, seed, 0);
	for (int i = 0; i < n; i++)
		pp->basis[i] = (float)b0;
	for (int i = 0; i < n * P; i++)
		pp->deriv[i] = (float)rng_gaussian(&r);
	synth_reduce(pp);
}

static void problem_for(struct plan_problem *pb, const struct plan_pearl *pearls, int count,
			int leds)
{
	plan_problem_init(pb);
	pb->pearls = pearls;
	pb->pearl_count = count;
	pb->led_count = leds;
	pb->sensor.frame_per_radiance_us = 1e-3;
	pb->sensor.noise_gain = 0;       /* constant variance: the model is linear-Gaussian */
	pb->sensor.read_var = 1e-4;
	pb->sensor.saturation_level = 0.9;
	pb->sensor.clip_level = 0;       /* no clipping in these checks */
	pb->sat_count = 1;
	pb->sat_pearls[0] = 0;
}

/* Gauss–Jordan inverse of an n × n matrix (the test's own, independent of plan_fisher.c). */
static void invert(const double *A, int n, double *inv)
{
	double M[P][2 * P];

	for (int i = 0; i < n; i++)
		for (int j = 0; j < 2 * n; j++)
			M[i][j] = j < n ? A[i * n + j] : (j - n == i);
	for (int c = 0; c < n; c++) {
		int piv = c;

		for (int i = c + 1; i < n; i++)
			if (fabs(M[i][c]) > fabs(M[piv][c]))
				piv = i;
		for (int j = 0; j < 2 * n; j++) {
			double t = M[c][j];

			M[c][j] = M[piv][j];
			M[piv][j] = t;
		}
		for (int j = 2 * n - 1; j >= c; j--)
			M[c][j] /= M[c][c];
		for (int i = 0; i < n; i++)
			if (i != c)
				for (int j = 2 * n - 1; j >= c; j--)
					M[i][j] -= M[i][c] * M[c][j];
	}
	for (int i = 0; i < n; i++)
		for (int j = 0; j < n; j++)
			inv[i * n + j] = M[i][n + j];
}

/* ---- the bound ------------------------------------------------------------------------------- */

/* A 3 × 3 information matrix whose inverse is known by hand: det 12, cofactor 5, so the
 * marginal variance of the first parameter is 5/12 (and not 1/F_00 = 1/4). */
static void test_crb_schur_closed_form(void **state)
{
	const double F[9] = { 4, 2, 0, 2, 3, 1, 0, 1, 2 };
	double cov[4];

	(void)state;
	assert_int_equal(plan_crb_general(F, 3, 1, cov), 0);
	assert_double_equal(cov[0], 5.0 / 12.0, 1e-14);
	/* the first two: the upper-left 2 × 2 block of F⁻¹ = adj / 12 */
	assert_int_equal(plan_crb_general(F, 3, 2, cov), 0);
	assert_double_equal(cov[0], 5.0 / 12.0, 1e-14);
	assert_double_equal(cov[1], -4.0 / 12.0, 1e-14);
	assert_double_equal(cov[2], -4.0 / 12.0, 1e-14);
	assert_double_equal(cov[3], 8.0 / 12.0, 1e-14);
	/* not positive definite */
	{
		const double bad[4] = { 1, 2, 2, 1 };

		assert_int_equal(plan_crb_general(bad, 2, 1, cov), -EDOM);
	}
}

/* The linear-Gaussian model y = g Σ_p D_p θ_p + ε, ε ~ N(0, b): F = g² DᵀD / b exactly, so the
 * plan's bound equals the graded block of (g² DᵀD / b)⁻¹, the approximation equals the exact
 * sum (constant variance), and least squares — efficient here — scatters by exactly the
 * bound. */
static void test_crb_linear_gaussian(void **state)
{
	enum { N = 300, TRIALS = 4000 };
	struct plan_pearl pp;
	struct plan_problem pb;
	struct plan pl = { .pattern_count = 1 };
	struct plan_eval e_approx, e_exact;
	double F[P * P] = { 0 }, inv[P * P], g, b, sig[2], sum2[2] = { 0, 0 };
	double AtA[P * P], AtAinv[P * P];
	struct rng r;

	(void)state;
	synth_pearl(&pp, N, 0.5, 7);
	problem_for(&pb, &pp, 1, 1);
	pl.drive[0][0] = 1;
	pl.exposure_us[0] = 2000;
	g = pb.sensor.frame_per_radiance_us * pl.exposure_us[0];
	b = pb.sensor.read_var;
	for (int p = 0; p < P; p++)
		for (int q = 0; q < P; q++) {
			double s = 0;

			for (int i = 0; i < N; i++)
				s += (double)pp.deriv[p * N + i] * pp.deriv[q * N + i];
			AtA[p * P + q] = g * g * s;
			F[p * P + q] = AtA[p * P + q] / b;
		}
	invert(F, P, inv);
	assert_int_equal(plan_evaluate(&pb, &pl, 1, &e_approx, sig), 0);
	assert_double_equal(sig[0], sqrt(inv[0]), 1e-9 * sqrt(inv[0]));
	assert_double_equal(sig[1], sqrt(inv[P + 1]), 1e-9 * sqrt(inv[P + 1]));
	pb.exact = true;
	assert_int_equal(plan_evaluate(&pb, &pl, 1, &e_exact, NULL), 0);
	assert_double_equal(e_exact.objective, e_approx.objective, 1e-9 * e_approx.objective);

	/* least squares on simulated data: θ̂ − θ = (AᵀA)⁻¹ Aᵀ ε */
	invert(AtA, P, AtAinv);
	rng_stream(&r, 99, 0);
	for (int t = 0; t < TRIALS; t++) {
		double Ate[P] = { 0 };

		for (int i = 0; i < N; i++) {
			double eps = sqrt(b) * rng_gaussian(&r);

			for (int p = 0; p < P; p++)
				Ate[p] += g * pp.deriv[p * N + i] * eps;
		}
		for (int k = 0; k < 2; k++) {
			double d = 0;

			for (int p = 0; p < P; p++)
				d += AtAinv[k * P + p] * Ate[p];
			sum2[k] += d * d;
		}
	}
	/* the standard deviation of a 4000-sample spread is known to ≈ 1.1 %: 5 % is ~4.5 σ */
	for (int k = 0; k < 2; k++)
		assert_double_equal(sqrt(sum2[k] / TRIALS) / sig[k], 1.0, 0.05);
	plan_pearl_free(&pp);
}

/* Nothing seen: the bound is the population's spread (the prior); more exposure only
 * shrinks it. */
static void test_prior_and_monotone(void **state)
{
	struct plan_pearl pp;
	struct plan_problem pb;
	struct plan pl[3] = { { .pattern_count = 1 }, { .pattern_count = 1 },
			       { .pattern_count = 1 } };
	struct plan_eval e[3];
	double sig[3][2];

	(void)state;
	synth_pearl(&pp, 50, 0.5, 3);
	problem_for(&pb, &pp, 1, 1);
	for (int p = 0; p < P; p++)
		pb.prior_sigma[p] = 0.5;
	pl[0].drive[0][0] = 0;        /* dark */
	pl[0].exposure_us[0] = 1000;
	pl[1].drive[0][0] = 1;
	pl[1].exposure_us[0] = 1;
	pl[2].drive[0][0] = 1;
	pl[2].exposure_us[0] = 100;
	for (int i = 0; i < 3; i++)
		assert_int_equal(plan_evaluate(&pb, &pl[i], 1, &e[i], sig[i]), 0);
	assert_double_equal(sig[0][0], 0.5, 1e-12);
	assert_double_equal(sig[0][1], 0.5, 1e-12);
	assert_true(sig[1][0] < 0.5 && sig[2][0] < sig[1][0]);
	assert_true(sig[1][1] < 0.5 && sig[2][1] < sig[1][1]);
	/* a drive out of [0, 1] is refused */
	pl[2].drive[0][0] = 1.5;
	assert_int_equal(plan_evaluate(&pb, &pl[2], 1, &e[2], NULL), -EINVAL);
	plan_pearl_free(&pp);
}

/* ---- a split across ranks ------------------------------------------------------------------------ */

struct fake_ranks {
	struct plan_problem other; /* the second rank's problem */
	const struct plan *plans;
	int count;
	double *other_buf;
	size_t n;
};

static void capture_reduce(double *buf, size_t n, void *user)
{
	struct fake_ranks *f = user;

	f->other_buf = malloc(n * sizeof(double));
	assert_non_null(f->other_buf);
	memcpy(f->other_buf, buf, n * sizeof(double));
	f->n = n;
}

/* rank 0's reduce: run rank 1 (which hands its buffer over), then sum, as MPI_Allreduce */
static void fake_allreduce(double *buf, size_t n, void *user)
{
	struct fake_ranks *f = user;
	struct plan_eval *tmp = malloc((size_t)f->count * sizeof(*tmp));

	assert_non_null(tmp);
	f->other.reduce = capture_reduce;
	f->other.reduce_user = f;
	assert_int_equal(plan_evaluate(&f->other, f->plans, f->count, tmp, NULL), 0);
	assert_int_equal(f->n, n);
	for (size_t i = 0; i < n; i++)
		buf[i] += f->other_buf[i];
	free(f->other_buf);
	free(tmp);
}

static void test_rank_split_identical(void **state)
{
	enum { PEARLS = 5, LEDS = 3 };
	struct plan_pearl pp[PEARLS];
	struct plan_problem one, r0;
	struct fake_ranks f;
	struct plan plans[4];
	struct plan_eval e_one[4], e_two[4];
	struct rng r;

	(void)state;
	rng_stream(&r, 5, 1);
	for (int i = 0; i < PEARLS; i++) {
		synth_pearl(&pp[i], 40, 0.2 + 0.1 * i, 100 + i);
		/* three LEDs: rebuild with L = 3 and random brightness */
		free(pp[i].gram);
		free(pp[i].beta);
		free(pp[i].sky);
		free(pp[i].basis);
		free(pp[i].deriv);
		pp[i].led_count = LEDS;
		pp[i].basis = malloc(40 * LEDS * sizeof(float));
		pp[i].deriv = malloc(40 * LEDS * P * sizeof(float));
		for (int k = 0; k < 40 * LEDS; k++)
			pp[i].basis[k] = (float)(0.1 + rng_uniform(&r));
		for (int k = 0; k < 40 * LEDS * P; k++)
			pp[i].deriv[k] = (float)rng_gaussian(&r);
		synth_reduce(&pp[i]);
	}
	memset(plans, 0, sizeof(plans));
	for (int c = 0; c < 4; c++) {
		plans[c].pattern_count = 1 + c % 3;
		for (int k = 0; k < plans[c].pattern_count; k++) {
			for (int l = 0; l < LEDS; l++)
				plans[c].drive[k][l] = rng_uniform(&r) < 0.6 ? rng_uniform(&r) : 0;
			plans[c].drive[k][c % LEDS] = 1;
			plans[c].exposure_us[k] = 100 + 900 * rng_uniform(&r);
		}
	}
	problem_for(&one, pp, PEARLS, LEDS);
	one.sensor.noise_gain = 1e-4;
	for (int p = 0; p < P; p++)
		one.prior_sigma[p] = 1;
	r0 = one;
	r0.rank = 0;
	r0.rank_count = 2;
	r0.reduce = fake_allreduce;
	r0.reduce_user = &f;
	f.other = one;
	f.other.rank = 1;
	f.other.rank_count = 2;
	f.plans = plans;
	f.count = 4;
	assert_int_equal(plan_evaluate(&one, plans, 4, e_one, NULL), 0);
	assert_int_equal(plan_evaluate(&r0, plans, 4, e_two, NULL), 0);
	for (int c = 0; c < 4; c++) {
		assert_memory_equal(&e_one[c].objective, &e_two[c].objective, sizeof(double));
		assert_memory_equal(e_one[c].sigma_mean, e_two[c].sigma_mean,
				    sizeof(e_one[c].sigma_mean));
	}
	for (int i = 0; i < PEARLS; i++)
		plan_pearl_free(&pp[i]);
}

static void test_pack_roundtrip(void **state)
{
	struct plan_pearl pp, q;
	size_t size;
	void *buf;

	(void)state;
	synth_pearl(&pp, 30, 0.3, 11);
	pp.graded_value[0] = -2.5;
	pp.graded_value[1] = 0.01;
	pp.exact_count = 2;
	pp.exact_fisher = calloc(2 * P * P, sizeof(double));
	pp.exact_fisher[5] = 42;
	pp.hvar = calloc(plan_hvar_len(1), sizeof(double));
	pp.hvar[plan_hvar_len(1) - 1] = 7;
	pp.hv_b = 3e-8;
	size = plan_pearl_pack_size(&pp);
	buf = malloc(size);
	assert_non_null(buf);
	plan_pearl_pack(&pp, buf);
	assert_int_equal(plan_pearl_unpack(buf, size, &q), 0);
	assert_int_equal(q.led_count, 1);
	assert_int_equal(q.sky_count, pp.sky_count);
	assert_memory_equal(q.gram, pp.gram, P * P * sizeof(double));
	assert_memory_equal(q.beta, pp.beta, P * sizeof(double));
	assert_memory_equal(q.sky, pp.sky, sizeof(float));
	assert_memory_equal(q.graded_value, pp.graded_value, sizeof(q.graded_value));
	assert_int_equal(q.exact_count, 2);
	assert_double_equal(q.exact_fisher[5], 42, 0);
	assert_non_null(q.hvar);
	assert_double_equal(q.hvar[plan_hvar_len(1) - 1], 7, 0);
	assert_double_equal(q.hv_b, 3e-8, 0);
	assert_null(q.basis);
	/* a truncated or corrupt buffer is refused */
	{
		struct plan_pearl z;

		assert_int_equal(plan_pearl_unpack(buf, size - 1, &z), -EINVAL);
		((unsigned char *)buf)[0] ^= 1;
		assert_int_equal(plan_pearl_unpack(buf, size, &z), -EINVAL);
	}
	plan_pearl_free(&q);
	plan_pearl_free(&pp);
	free(buf);
}

/* ---- a rendered pearl ------------------------------------------------------------------------- */

static struct nacre_tables tables[3];

static int setup_tables(void **state)
{
	(void)state;
	for (int k = 0; k < 3; k++) {
		struct nacre n;
		struct nacre_table_spec spec;
		int ret;

		nacre_default(&n);
		n.periods = 20;
		n.aragonite_nm += 5.0 * (k - 1);
		nacre_table_spec_default(&spec);
		wavelength_grid_init(&spec.grid, 380, 780, 20);
		spec.angle_count = 16;
		spec.samples = 2;
		ret = nacre_tables_build(&n, &spec, &tables[k]);
		if (ret)
			return ret;
	}
	return 0;
}

static int teardown_tables(void **state)
{
	(void)state;
	for (int k = 0; k < 3; k++)
		nacre_tables_free(&tables[k]);
	return 0;
}

/* The default sim rig's geometry, small: a 160 × 120 pinhole, four LEDs at 45° and a grazing
 * one at 85°. */
static void rig_scene(struct light_basis_scene *s)
{
	struct render_scene sc;
	static const double el[5] = { 45, 45, 45, 45, 85 }, az[5] = { 0, 90, 180, 270, 30 };

	render_scene_default(&sc);
	memset(s, 0, sizeof(*s));
	s->pearl = sc.pearl;
	s->pearl.tables = &tables[1];
	s->pearl.roughness_m = 0.12;
	s->pearl.blemish_density_per_mm2 = 0.02;
	s->pearl.position_mm[0] = 0.3;
	s->blur = sc.blur;
	s->tables_thin = &tables[0];
	s->tables_thick = &tables[2];
	s->aragonite_step_nm = 5;
	s->camera = sc.camera;
	s->camera.kind = RENDER_CAMERA_PINHOLE;
	s->camera.width = 160;
	s->camera.height = 120;
	s->camera.focal_length_mm = 25;
	s->camera.sensor_width_mm = 6.4;
	s->camera.position_mm[0] = s->camera.position_mm[1] = 0;
	s->camera.position_mm[2] = 100;
	memset(s->camera.target_mm, 0, sizeof(s->camera.target_mm));
	s->camera.up[0] = 0;
	s->camera.up[1] = 1;
	s->camera.up[2] = 0;
	s->led_count = 5;
	for (int l = 0; l < 5; l++) {
		struct render_light *li = &s->leds[l];
		double e = el[l] * M_PI / 180, a = az[l] * M_PI / 180, d = 56.57;

		memset(li, 0, sizeof(*li));
		li->kind = RENDER_LIGHT_DISC;
		li->radius_mm = 2.5;
		li->power = 3200;
		assert_int_equal(illuminant_from_name(&li->spectrum, "D65"), 0);
		li->position_mm[0] = d * sin(e) * cos(a);
		li->position_mm[1] = d * sin(e) * sin(a);
		li->position_mm[2] = d * cos(e);
		for (int c = 0; c < 3; c++)
			s->enclosure_rgb[l][c] = 0.004;
	}
}

/* Light transport is linear in the lights: the render with every LED on (and the enclosure
 * they light together) is the sum of the one-LED renders. */
static void test_linear_in_lights(void **state)
{
	struct light_basis_scene s;
	struct render_camera cam;
	struct render_scene sc;
	struct render_context *ctx;
	struct render_output out;
	struct image one = { 0 }, sum = { 0 };
	double worst = 0, peak = 0;

	(void)state;
	rig_scene(&s);
	assert_int_equal(light_basis_crop_camera(&s, 1, &cam), 0);
	assert_int_equal(image_init(&sum, cam.width, cam.height, 3), 0);
	for (int l = 0; l < s.led_count; l++) {
		assert_int_equal(light_basis_render(&s, &s.pearl, &s.blur, &cam, l, &one, NULL), 0);
		for (size_t i = 0; i < (size_t)cam.width * cam.height * 3; i++)
			sum.pixels[i] += one.pixels[i];
	}
	render_scene_default(&sc);
	sc.pearl = s.pearl;
	sc.camera = cam;
	sc.blur = s.blur;
	sc.light_count = s.led_count;
	memcpy(sc.lights, s.leds, sizeof(s.leds[0]) * (size_t)s.led_count);
	sc.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	for (int c = 0; c < 3; c++)
		sc.surroundings.top_rgb[c] = sc.surroundings.bottom_rgb[c] = 0.004 * s.led_count;
	sc.mask = RENDER_MASK_ALL;
	assert_int_equal(render_prepare(&sc, &ctx), 0);
	assert_int_equal(render_output_init_composite(&out, &sc), 0);
	assert_int_equal(render_components(ctx, &out), 0);
	for (size_t i = 0; i < (size_t)cam.width * cam.height; i++) {
		const float *in = out.composite.pixels + 4 * i;

		for (int c = 0; c < 3; c++) {
			double all = in[c] * in[3] + 0.004 * s.led_count * (1 - in[3]);

			worst = fmax(worst, fabs(all - sum.pixels[3 * i + c]));
			peak = fmax(peak, all);
		}
	}
	/* float rounding only */
	assert_true(worst <= 1e-5 * peak);
	render_output_free(&out);
	render_context_free(ctx);
	image_free(&one);
	image_free(&sum);
}

/* the sim camera: 10000 e⁻ full well, 3 e⁻ read noise, 12 bits */
static void sim_sensor(struct plan_sensor *s)
{
	memset(s, 0, sizeof(*s));
	s->frame_per_radiance_us = 4.0 / 10000;
	s->noise_gain = 1.0 / 10000;
	s->read_var = 9.0 / 1e8 + 1.0 / (12.0 * 4031.0 * 4031.0);
	s->saturation_level = 0.9;
	s->clip_level = 1.0;
}

static void rendered_problem(struct plan_problem *pb, struct plan_pearl *pp)
{
	plan_problem_init(pb);
	pb->pearls = pp;
	pb->pearl_count = 1;
	pb->led_count = pp->led_count;
	sim_sensor(&pb->sensor);
	for (int p = 0; p < P; p++)
		pb->prior_sigma[p] = 0; /* the likelihood's bound alone */
	plan_problem_pick_saturation_pearls(pb);
}

/* ---- the evaluation's arithmetic against the formula written out --------------------------- */

/* h_l,pq(t) from the tables as plan_fisher.h states it: q linear in t on [0, t_1], in log t
 * between grid points, constant beyond the last; divided by t + b. */
static double ref_h(const struct plan_pearl *pp, int l, int p, int q, double t)
{
	const int R = PLAN_HV_ROW, K = PLAN_HV_COUNT;
	const double *row = pp->hvar + ((size_t)l * P + p) * K * R;
	double v;

	if (t <= plan_hv_level(1)) {
		v = row[q] + (row[R + q] - row[q]) * t / plan_hv_level(1);
	} else if (t >= plan_hv_level(K - 1)) {
		v = row[(K - 1) * R + q];
	} else {
		int k = 1;
		double x;

		while (plan_hv_level(k + 1) <= t)
			k++;
		x = log(t / plan_hv_level(k)) / log(plan_hv_level(k + 1) / plan_hv_level(k));
		v = row[k * R + q] + (row[(k + 1) * R + q] - row[k * R + q]) * x;
	}
	return v / (t + pp->hv_b);
}

/* F_pq = Σ_l g² d_l² (h_l,pq(t_lp) + h_l,pq(t_lq)) / 2
 *      + Σ_{l≠l'} g² d_l d_l' G[l][l'][p][q] √(r_lp r_l'q),  r_lp = h_l,pp(t_lp) / G[l][l][p][p] */
static void ref_pattern(const struct plan_problem *pb, const struct plan_pearl *pp,
			const double *d, double exposure_us, double *F)
{
	int L = pp->led_count;
	double g = pb->sensor.frame_per_radiance_us * exposure_us, t[PLAN_MAX_LEDS][P];
	double rr[PLAN_MAX_LEDS][P];

	for (int l = 0; l < L; l++)
		for (int p = 0; p < P; p++) {
			double m = 0, own = pp->beta[((size_t)l * L + l) * P + p], G;

			for (int u = 0; u < L; u++)
				m += d[u] * pp->beta[((size_t)l * L + u) * P + p];
			t[l][p] = pb->sensor.noise_gain * g * (own > 0 ? m / own : d[l]) * pp->peak[l];
			G = pp->gram[(((size_t)l * L + l) * P + p) * P + p];
			rr[l][p] = G > 0 ? ref_h(pp, l, p, p, t[l][p]) / G : 0;
		}
	for (int p = 0; p < P; p++)
		for (int q = 0; q < P; q++) {
			double f = 0;

			for (int l = 0; l < L; l++) {
				if (!(d[l] > 0))
					continue;
				f += g * g * d[l] * d[l] *
				     (ref_h(pp, l, p, q, t[l][p]) + ref_h(pp, l, p, q, t[l][q])) / 2;
				for (int u = 0; u < L; u++)
					if (u != l && d[u] > 0)
						f += g * g * d[l] * d[u] *
						     pp->gram[(((size_t)l * L + u) * P + p) * P + q] *
						     sqrt(rr[l][p] * rr[u][q]);
			}
			F[p * P + q] += f;
		}
}

/* Four LEDs with random images, Gram blocks from them and made-up tables (symmetric, varying
 * over the grid, the pair weights as light_basis writes them). */
static void random_pearl(struct plan_pearl *pp, int L, uint64_t seed)
{
	const int R = PLAN_HV_ROW, K = PLAN_HV_COUNT;
	struct rng r;

	synth_pearl(pp, 40, 0.5, seed);
	free(pp->gram);
	free(pp->beta);
	free(pp->sky);
	free(pp->basis);
	free(pp->deriv);
	pp->led_count = L;
	pp->basis = malloc(40 * (size_t)L * sizeof(float));
	pp->deriv = malloc(40 * (size_t)L * P * sizeof(float));
	assert_non_null(pp->basis);
	assert_non_null(pp->deriv);
	rng_stream(&r, seed, 2);
	for (int k = 0; k < 40 * L; k++)
		pp->basis[k] = (float)(0.1 + rng_uniform(&r));
	for (int k = 0; k < 40 * L * P; k++)
		pp->deriv[k] = (float)rng_gaussian(&r);
	synth_reduce(pp);
	pp->hv_b = 1e-4;
	pp->hvar = calloc(plan_hvar_len(L), sizeof(double));
	assert_non_null(pp->hvar);
	for (int l = 0; l < L; l++)
		for (int p = 0; p < P; p++)
			for (int k = 0; k < K; k++) {
				double *row = pp->hvar + (((size_t)l * P + p) * K + k) * R;
				const double *G = pp->gram + ((size_t)l * L + l) * P * P;

				for (int q = 0; q < P; q++)
					row[q] = G[p * P + q] *
						 (1 + 0.4 * ((k * 7 + (p + q) * 3 + p * q + l) % 11) / 11.0);
				row[P] = row[p] / G[p * P + p];
			}
}

/* plan_fisher_pattern (rows of the tables, per-pattern sums, vector loops) against the sums
 * written out above, over one- to four-LED patterns at exposures whose shot-noise levels span
 * the grid (below t_1, between points, beyond the last). */
static void test_pattern_matches_formula(void **state)
{
	enum { LEDS = 4 };
	struct plan_pearl pp;
	struct plan_problem pb;
	struct rng r;
	double worst = 0;

	(void)state;
	random_pearl(&pp, LEDS, 21);
	problem_for(&pb, &pp, 1, LEDS);
	pb.sensor.noise_gain = 1e-3;
	rng_stream(&r, 21, 3);
	for (int c = 0; c < 200; c++) {
		double d[PLAN_MAX_LEDS] = { 0 }, F[P * P] = { 0 }, Fr[P * P] = { 0 }, scale = 0;
		double e = pow(10, -8 + 14 * rng_uniform(&r));

		for (int l = 0; l < LEDS; l++)
			d[l] = rng_uniform(&r) < 0.5 ? 0.05 + rng_uniform(&r) : 0;
		d[c % LEDS] = 0.5;
		plan_fisher_pattern(&pb, 0, d, e, F);
		ref_pattern(&pb, &pp, d, e, Fr);
		for (int i = 0; i < P * P; i++)
			scale = fmax(scale, fabs(Fr[i]));
		for (int i = 0; i < P * P; i++)
			worst = fmax(worst, fabs(F[i] - Fr[i]) / scale);
		for (int p = 0; p < P; p++)
			for (int q = 0; q < P; q++)
				assert_memory_equal(&F[p * P + q], &F[q * P + p], sizeof(double));
	}
	print_message("# pattern vs formula: largest difference %.2e of the largest entry\n", worst);
	assert_true(worst < 1e-12);
	plan_pearl_free(&pp);
}

/* A batch is computed by distinct patterns: plans sharing patterns (the same plan twice, one
 * pattern changed, the patterns reordered, one exposure changed by one ulp) give, in one call,
 * what each gives alone, bit for bit; and plan_crb's fixed-size path gives the general one's. */
static void test_batch_identical(void **state)
{
	enum { PEARLS = 3, LEDS = 4, PLANS = 7 };
	struct plan_pearl pp[PEARLS];
	struct plan_problem pb;
	struct plan plans[PLANS];
	struct plan_eval eb[PLANS], e1;
	double sb[PLANS * PEARLS * 2], s1[PEARLS * 2];
	struct rng r;

	(void)state;
	for (int i = 0; i < PEARLS; i++)
		random_pearl(&pp[i], LEDS, 30 + i);
	problem_for(&pb, pp, PEARLS, LEDS);
	pb.sensor.noise_gain = 1e-3;
	for (int p = 0; p < P; p++)
		pb.prior_sigma[p] = 1;
	rng_stream(&r, 31, 1);
	memset(plans, 0, sizeof(plans));
	plans[0].pattern_count = 3;
	for (int k = 0; k < 3; k++) {
		for (int l = 0; l < LEDS; l++)
			plans[0].drive[k][l] = rng_uniform(&r) < 0.6 ? rng_uniform(&r) : 0;
		plans[0].drive[k][k] = 1;
		plans[0].exposure_us[k] = 100 + 900 * rng_uniform(&r);
	}
	plans[1] = plans[0];
	plans[2] = plans[0];
	plans[2].drive[1][3] = plans[2].drive[1][3] > 0 ? 0 : 0.5;
	plans[3] = plans[0];
	plans[3].exposure_us[2] = nextafter(plans[0].exposure_us[2], 1e9);
	plans[4] = plans[0];
	memcpy(plans[4].drive[0], plans[0].drive[2], sizeof(plans[0].drive[0]));
	memcpy(plans[4].drive[2], plans[0].drive[0], sizeof(plans[0].drive[0]));
	plans[4].exposure_us[0] = plans[0].exposure_us[2];
	plans[4].exposure_us[2] = plans[0].exposure_us[0];
	plans[5] = plans[2];
	plans[5].pattern_count = 2;
	plans[6] = plans[0];
	plans[6].pattern_count = 4;
	memcpy(plans[6].drive[3], plans[0].drive[1], sizeof(plans[0].drive[0]));
	plans[6].exposure_us[3] = plans[0].exposure_us[1];
	assert_int_equal(plan_evaluate(&pb, plans, PLANS, eb, sb), 0);
	for (int c = 0; c < PLANS; c++) {
		assert_int_equal(plan_evaluate(&pb, &plans[c], 1, &e1, s1), 0);
		assert_memory_equal(&e1, &eb[c], sizeof(e1));
		assert_memory_equal(s1, sb + c * PEARLS * 2, sizeof(s1));
		assert_true(isfinite(e1.objective));
	}
	/* the same plan twice: the same; a changed pattern or exposure: not */
	assert_memory_equal(&eb[0], &eb[1], sizeof(eb[0]));
	assert_true(eb[2].objective != eb[0].objective);
	assert_true(eb[3].objective != eb[0].objective);
	assert_true(eb[6].objective < eb[0].objective);
	/* reordered patterns: the same sums in another order */
	assert_double_equal(eb[4].objective, eb[0].objective, 1e-12 * eb[0].objective);
	/* the fixed-size bound is the general one */
	for (int c = 0; c < 20; c++) {
		double F[P * P] = { 0 }, A[P * P], cf[4], cg[4];

		plan_fisher_pattern(&pb, c % PEARLS, plans[c % PLANS].drive[c % 3],
				    plans[c % PLANS].exposure_us[c % 3], F);
		memcpy(A, F, sizeof(A));
		for (int p = 0; p < P; p++)
			A[p * P + p] += 1; /* prior_sigma 1 */
		assert_int_equal(plan_crb(&pb, F, cf), 0);
		assert_int_equal(plan_crb_general(A, P, PLAN_GRADED, cg), 0);
		assert_memory_equal(cf, cg, sizeof(cf));
	}
	for (int i = 0; i < PEARLS; i++)
		plan_pearl_free(&pp[i]);
}

/* The variance approximation against the exact per-pixel sum on a rendered pearl (below
 * saturation, so nothing clips). With the one-LED tables a one-LED pattern is exact to the
 * table's interpolation (diagonal within 0.5 %, bounds within 1 %); with several LEDs the
 * bounds come out 3–11 % narrow here (tested within 15 %). Without them (β alone) a one-LED
 * diagonal can only be lower (Jensen: 1/E_w[var] <= E_w[1/var]) and the bounds are wide:
 * roughness 18–30 %, blemishes 1–2 % (tested: never narrow, at most 35 % wide). */
static void test_variance_approximation(void **state)
{
	struct light_basis_scene s;
	struct light_basis_options o;
	struct plan_pearl pp;
	struct plan_problem pb;
	struct plan_sensor sensor;
	struct plan pl = { .pattern_count = 1 };
	static const double drives[3][5] = { { 1, 0, 0, 0, 0 }, { 1, 1, 1, 1, 0 },
					     { 0.3, 0, 1, 0, 0.7 } };

	(void)state;
	rig_scene(&s);
	sim_sensor(&sensor);
	light_basis_options_default(&o);
	o.downsample = 1;
	o.keep_images = true;
	o.sensor = &sensor;
	assert_int_equal(light_basis_compute(&s, &o, &pp), 0);
	assert_true(pp.entry_count > 1000);
	assert_non_null(pp.hvar);
	/* each table row's last entry is its diagonal over the Gram block's */
	for (int l = 0; l < pp.led_count; l++)
		for (int p = 0; p < P; p++)
			for (int k = 0; k < PLAN_HV_COUNT; k++) {
				const double *row = pp.hvar + (((size_t)l * P + p) * PLAN_HV_COUNT + k) *
								      PLAN_HV_ROW;
				double G = pp.gram[(((size_t)l * pp.led_count + l) * P + p) * P + p];

				assert_true(G > 0);
				assert_double_equal(row[P], row[p] / G, 1e-15 * row[P]);
			}
	rendered_problem(&pb, &pp);
	for (int pass = 0; pass < 2; pass++) {
		double *hvar = pp.hvar;

		if (pass == 1)
			pp.hvar = NULL; /* β alone */
		for (int t = 0; t < 3; t++) {
			double Fa[P * P] = { 0 }, Fe[P * P] = { 0 }, ca[4], ce[4];

			memcpy(pl.drive[0], drives[t], sizeof(drives[t]));
			pl.exposure_us[0] = plan_pattern_exposure_cap_us(&pb, pl.drive[0]);
			assert_true(isfinite(pl.exposure_us[0]));
			plan_fisher_pattern(&pb, 0, pl.drive[0], pl.exposure_us[0], Fa);
			plan_fisher_pattern_exact(&pb, 0, pl.drive[0], pl.exposure_us[0], Fe);
			for (int p = 0; t == 0 && p < P; p++) {
				if (pass == 0)
					assert_double_equal(Fa[p * P + p] / Fe[p * P + p], 1, 0.005);
				else
					assert_true(Fa[p * P + p] <= Fe[p * P + p] * (1 + 1e-6));
			}
			assert_int_equal(plan_crb(&pb, Fa, ca), 0);
			assert_int_equal(plan_crb(&pb, Fe, ce), 0);
			for (int g = 0; g < 2; g++) {
				double ratio = sqrt(ca[g * 3]) / sqrt(ce[g * 3]);

				print_message("# %s, drive %d, %s: approximated / exact bound %.4f\n",
					      pass ? "beta" : "tables", t, plan_param_name(g), ratio);
				if (pass == 0)
					assert_double_equal(ratio, 1, t == 0 ? 0.01 : 0.15);
				else
					assert_true(ratio >= 0.99 && ratio <= 1.35);
			}
		}
		pp.hvar = hvar;
	}
	plan_pearl_free(&pp);
}

/* At the cap the brightest entry of the pearl (checked over every entry of the kept images,
 * not just the skyline) reaches the saturation level and no entry exceeds it; with highlight
 * cores allowed to clip, the cap is longer and only core entries pass it. */
static void test_saturation_cap(void **state)
{
	struct light_basis_scene s;
	struct light_basis_options o;
	struct plan_pearl pp, hp;
	struct plan_problem pb, hb;
	static const double drive[5] = { 0.5, 1, 0, 0.8, 0.4 };
	double cap, hcap, worst = 0;
	size_t n;
	long over = 0;

	(void)state;
	rig_scene(&s);
	light_basis_options_default(&o);
	o.keep_images = true;
	assert_int_equal(light_basis_compute(&s, &o, &pp), 0);
	o.highlight_share = 0.05;
	assert_int_equal(light_basis_compute(&s, &o, &hp), 0);
	rendered_problem(&pb, &pp);
	rendered_problem(&hb, &hp);
	n = (size_t)pp.entry_count;
	cap = plan_pattern_exposure_cap_us(&pb, drive);
	hcap = plan_pattern_exposure_cap_us(&hb, drive);
	for (size_t i = 0; i < n; i++) {
		double v = 0;

		for (int l = 0; l < 5; l++)
			v += drive[l] * pp.basis[(size_t)l * n + i];
		worst = fmax(worst, v * pb.sensor.frame_per_radiance_us * cap);
		over += v * pb.sensor.frame_per_radiance_us * hcap > 0.9 * (1 + 1e-6);
	}
	assert_double_equal(worst, 0.9, 1e-6);
	assert_true(pp.sky_count >= 1 && (size_t)pp.sky_count < n);
	assert_true(hcap > cap);
	/* at most the union of five LEDs' 5 % cores passes the level */
	assert_true(over > 0 && over <= (long)(5 * 0.05 * n) + 5);
	plan_pearl_free(&pp);
	plan_pearl_free(&hp);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_crb_schur_closed_form),
		cmocka_unit_test(test_crb_linear_gaussian),
		cmocka_unit_test(test_prior_and_monotone),
		cmocka_unit_test(test_rank_split_identical),
		cmocka_unit_test(test_pack_roundtrip),
		cmocka_unit_test(test_linear_in_lights),
		cmocka_unit_test(test_pattern_matches_formula),
		cmocka_unit_test(test_batch_identical),
		cmocka_unit_test(test_variance_approximation),
		cmocka_unit_test(test_saturation_cap),
	};

	return cmocka_run_group_tests(tests, setup_tables, teardown_tables);
}
