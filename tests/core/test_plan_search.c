/* The lighting search (core/plan_search.c) on problems whose answer is known: a parameter
 * visible only under a grazing LED (dimmer than the others) must make the search light it;
 * with one pattern and no continuous phase the search finds the exhaustive optimum over
 * every on-set; exposures follow the caps and the budget; a seed gives one plan; a least
 * direction share is kept where the unconstrained plan repeats one LED. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "plan_directions.h"
#include "plan_fisher.h"
#include "plan_search.h"
#include "rng.h"
#include "test_util.h"

#define P PLAN_PARAM_COUNT
#define N 120

/* A pearl of L LEDs over N entries: basis brightness[l] (times 0.5..1 per entry), derivative
 * images from the rng, zeroed where mask says a parameter is invisible under an LED. Gram and
 * brightness weights as light_basis makes them (no variance tables: β alone). */
static void make_pearl(struct plan_pearl *pp, int L, const double *brightness,
		       const bool visible[][P], struct rng *r)
{
	memset(pp, 0, sizeof(*pp));
	pp->led_count = L;
	pp->entry_count = N;
	pp->weight = 1;
	pp->basis = malloc((size_t)L * N * sizeof(float));
	pp->deriv = malloc((size_t)L * P * N * sizeof(float));
	pp->gram = calloc((size_t)L * L * P * P, sizeof(double));
	pp->beta = calloc((size_t)L * L * P, sizeof(double));
	pp->sky = malloc((size_t)N * L * sizeof(float));
	assert_true(pp->basis && pp->deriv && pp->gram && pp->beta && pp->sky);
	for (int l = 0; l < L; l++)
		for (int i = 0; i < N; i++)
			pp->basis[l * N + i] = (float)(brightness[l] * (0.5 + 0.5 * rng_uniform(r)));
	for (int l = 0; l < L; l++)
		for (int p = 0; p < P; p++)
			for (int i = 0; i < N; i++)
				pp->deriv[((size_t)l * P + p) * N + i] =
					visible[l][p] ? (float)rng_gaussian(r) : 0.0f;
	for (int l = 0; l < L; l++)
		for (int l2 = 0; l2 < L; l2++)
			for (int p = 0; p < P; p++)
				for (int q = 0; q < P; q++) {
					double s = 0;

					for (int i = 0; i < N; i++)
						s += (double)pp->deriv[((size_t)l * P + p) * N + i] *
						     pp->deriv[((size_t)l2 * P + q) * N + i];
					pp->gram[(((size_t)l * L + l2) * P + p) * P + q] = s;
				}
	for (int l = 0; l < L; l++)
		for (int m = 0; m < L; m++)
			for (int p = 0; p < P; p++) {
				double s2 = 0, sb = 0;

				for (int i = 0; i < N; i++) {
					double d = pp->deriv[((size_t)l * P + p) * N + i];

					s2 += d * d;
					sb += d * d * pp->basis[m * N + i];
				}
				pp->beta[((size_t)l * L + m) * P + p] = s2 > 0 ? sb / s2 : 0;
			}
	/* every entry is a saturation candidate (exact, if not minimal) */
	pp->sky_count = N;
	for (int i = 0; i < N; i++)
		for (int l = 0; l < L; l++)
			pp->sky[i * L + l] = pp->basis[l * N + i];
	for (int l = 0; l < L; l++) {
		pp->peak[l] = 0;
		for (int i = 0; i < N; i++)
			pp->peak[l] = fmax(pp->peak[l], pp->basis[l * N + i]);
	}
}

static void make_problem(struct plan_problem *pb, const struct plan_pearl *pearls, int count,
			 int L)
{
	plan_problem_init(pb);
	pb->pearls = pearls;
	pb->pearl_count = count;
	pb->led_count = L;
	pb->sensor.frame_per_radiance_us = 1e-3;
	pb->sensor.noise_gain = 1e-4;
	pb->sensor.read_var = 1e-6;
	pb->sensor.saturation_level = 0.9;
	for (int p = 0; p < P; p++)
		pb->prior_sigma[p] = 1.0;
	plan_problem_pick_saturation_pearls(pb);
}

static bool lights(const struct plan *pl, int led)
{
	for (int k = 0; k < pl->pattern_count; k++)
		if (pl->drive[k][led] > 0)
			return true;
	return false;
}

/* Four bright LEDs at 45° see everything but the roughness; a grazing LED five times dimmer
 * sees the roughness (and the rest). The best plan must light the grazing LED; a plan of the
 * four bright LEDs alone leaves the roughness at its prior. */
static void test_grazing_parameter_found(void **state)
{
	enum { PEARLS = 6, L = 5 };
	struct plan_pearl pearls[PEARLS];
	struct plan_problem pb;
	struct plan_search_options o;
	struct plan best, bright = { .pattern_count = 1 };
	struct plan_eval e, eb;
	static const double brightness[L] = { 1, 1, 1, 1, 0.2 };
	bool visible[L][P];
	double sig[PEARLS * 2];
	struct rng r;

	(void)state;
	for (int l = 0; l < L; l++)
		for (int p = 0; p < P; p++)
			visible[l][p] = p == PLAN_LN_ROUGHNESS ? l == 4 : true;
	rng_stream(&r, 21, 0);
	for (int i = 0; i < PEARLS; i++)
		make_pearl(&pearls[i], L, brightness, (const bool(*)[P])visible, &r);
	make_problem(&pb, pearls, PEARLS, L);
	plan_search_options_default(&o);
	o.max_patterns = 2;
	o.budget_us = 20000;
	o.continuous_evals = 100;
	assert_int_equal(plan_search(&pb, &o, &best, &e, NULL), 0);
	assert_true(lights(&best, 4));
	assert_true(plan_peak_level(&pb, &best) <= 0.9 * (1 + 1e-9));
	assert_true(e.capture_us <= o.budget_us * (1 + 1e-9));

	for (int l = 0; l < 4; l++)
		bright.drive[0][l] = 1;
	assert_int_equal(plan_allocate_exposures(&pb, &o, &bright, NULL), 0);
	assert_int_equal(plan_evaluate(&pb, &bright, 1, &eb, sig), 0);
	for (int i = 0; i < PEARLS; i++)
		assert_double_equal(sig[2 * i], 1.0, 1e-12); /* the prior: not seen */
	assert_true(e.objective < eb.objective);
	for (int i = 0; i < PEARLS; i++)
		plan_pearl_free(&pearls[i]);
}

/* With one pattern and every drive 1, the search's answer is the best of all 2^L − 1 on-sets. */
static void test_exhaustive_optimum(void **state)
{
	enum { PEARLS = 4, L = 5 };
	struct plan_pearl pearls[PEARLS];
	struct plan_problem pb;
	struct plan_search_options o;
	struct plan best, pl;
	struct plan_eval e, ee;
	static const double brightness[L] = { 1, 0.6, 0.3, 0.8, 0.1 };
	bool visible[L][P];
	double best_obj = INFINITY;
	struct rng r;

	(void)state;
	rng_stream(&r, 33, 0);
	for (int l = 0; l < L; l++)
		for (int p = 0; p < P; p++)
			visible[l][p] = rng_uniform(&r) < 0.6;
	for (int i = 0; i < PEARLS; i++)
		make_pearl(&pearls[i], L, brightness, (const bool(*)[P])visible, &r);
	make_problem(&pb, pearls, PEARLS, L);
	plan_search_options_default(&o);
	o.max_patterns = 1;
	o.budget_us = 5000;
	o.continuous_evals = 0;
	o.restarts = 4;
	for (unsigned m = 1; m < 1u << L; m++) {
		memset(&pl, 0, sizeof(pl));
		pl.pattern_count = 1;
		for (int l = 0; l < L; l++)
			pl.drive[0][l] = (m >> l) & 1;
		if (plan_allocate_exposures(&pb, &o, &pl, NULL))
			continue;
		assert_int_equal(plan_evaluate(&pb, &pl, 1, &ee, NULL), 0);
		best_obj = fmin(best_obj, ee.objective);
	}
	assert_int_equal(plan_search(&pb, &o, &best, &e, NULL), 0);
	assert_double_equal(e.objective, best_obj, 1e-12 * best_obj);
	for (int i = 0; i < PEARLS; i++)
		plan_pearl_free(&pearls[i]);
}

/* Caps 900, 9000, 90000 µs (saturation 0.9 at 1e-3 per radiance per µs for brightness 1,
 * 0.1, 0.01), budget 20000 µs, 10 µs shortest: the first two are held at their caps and the
 * third takes the rest. */
static void test_exposure_allocation(void **state)
{
	struct plan_pearl pp;
	struct plan_problem pb;
	struct plan_search_options o;
	struct plan pl = { .pattern_count = 3 };

	(void)state;
	memset(&pp, 0, sizeof(pp));
	pp.led_count = 3;
	pp.sky_count = 1;
	pp.sky = malloc(3 * sizeof(float));
	pp.sky[0] = 1.0f;
	pp.sky[1] = 0.1f;
	pp.sky[2] = 0.01f;
	plan_problem_init(&pb);
	pb.pearls = &pp;
	pb.pearl_count = 1;
	pb.led_count = 3;
	pb.sensor.frame_per_radiance_us = 1e-3;
	pb.sensor.saturation_level = 0.9;
	pb.sat_count = 1;
	pb.sat_pearls[0] = 0;
	plan_search_options_default(&o);
	o.budget_us = 20000;
	o.min_exposure_us = 10;
	for (int k = 0; k < 3; k++)
		pl.drive[k][k] = 1;
	assert_int_equal(plan_allocate_exposures(&pb, &o, &pl, NULL), 0);
	assert_double_equal(pl.exposure_us[0], 900, 1e-6);
	assert_double_equal(pl.exposure_us[1], 9000, 1e-3);
	assert_double_equal(pl.exposure_us[2], 10100, 1e-3);
	/* time weights 1 : 1 : 4 with a budget that caps nothing but the first */
	{
		double u[3] = { 1, 1, 4 };

		o.budget_us = 6000;
		assert_int_equal(plan_allocate_exposures(&pb, &o, &pl, u), 0);
		assert_double_equal(pl.exposure_us[0], 10 + 890 * 1.0, 1e-3);
		assert_double_equal(pl.exposure_us[1] - 10, (6000 - 900 - 20) / 5.0, 1e-3);
		assert_double_equal(pl.exposure_us[2] - 10, 4 * (6000 - 900 - 20) / 5.0, 1e-3);
	}
	/* too little time for three patterns at the shortest exposure */
	o.budget_us = 25;
	assert_int_equal(plan_allocate_exposures(&pb, &o, &pl, NULL), -ERANGE);
	plan_pearl_free(&pp);
}

/* A seed gives one plan; the trace is monotone. */
static void test_deterministic(void **state)
{
	enum { PEARLS = 3, L = 4 };
	struct plan_pearl pearls[PEARLS];
	struct plan_problem pb;
	struct plan_search_options o;
	struct plan a, b;
	struct plan_eval ea, eb;
	struct plan_search_trace ta = { 0 }, tb = { 0 };
	static const double brightness[L] = { 1, 0.5, 0.7, 0.2 };
	bool visible[L][P];
	struct rng r;

	(void)state;
	rng_stream(&r, 44, 0);
	for (int l = 0; l < L; l++)
		for (int p = 0; p < P; p++)
			visible[l][p] = rng_uniform(&r) < 0.7;
	for (int i = 0; i < PEARLS; i++)
		make_pearl(&pearls[i], L, brightness, (const bool(*)[P])visible, &r);
	make_problem(&pb, pearls, PEARLS, L);
	plan_search_options_default(&o);
	o.max_patterns = 3;
	o.budget_us = 8000;
	o.seed = 5;
	o.continuous_evals = 150;
	assert_int_equal(plan_search(&pb, &o, &a, &ea, &ta), 0);
	assert_int_equal(plan_search(&pb, &o, &b, &eb, &tb), 0);
	assert_memory_equal(&a, &b, sizeof(a));
	assert_int_equal(ta.count, tb.count);
	assert_true(ta.count > 10);
	for (int i = 1; i < ta.count; i++)
		assert_true(ta.objective[i] <= ta.objective[i - 1]);
	/* the plan is the best seen, up to LEDs below drive 10⁻³ switched off */
	assert_double_equal(ea.objective, ta.objective[ta.count - 1], 1e-3 * ea.objective);
	plan_search_trace_free(&ta);
	plan_search_trace_free(&tb);
	for (int i = 0; i < PEARLS; i++)
		plan_pearl_free(&pearls[i]);
}

/* Unconstrained, the best plan repeats LED 0 (four times dimmer, so four times the exposure
 * before it saturates and a quarter of the shot noise: every pattern is LED 0 alone, one
 * direction); with a least direction share (plan_directions.h) the search returns a plan
 * that has it, within the budget and the saturation level, at a bound no better. */
static void test_three_directions_kept(void **state)
{
	enum { PEARLS = 3, L = 4 };
	struct plan_pearl pearls[PEARLS];
	struct plan_problem pb;
	struct plan_search_options o;
	struct plan free_plan, held;
	struct plan_eval ef, eh;
	static const double brightness[L] = { 0.25, 1, 1, 1 };
	bool visible[L][P];
	struct rng r;

	(void)state;
	for (int l = 0; l < L; l++)
		for (int p = 0; p < P; p++)
			visible[l][p] = true;
	rng_stream(&r, 5, 0);
	for (int i = 0; i < PEARLS; i++)
		make_pearl(&pearls[i], L, brightness, (const bool(*)[P])visible, &r);
	make_problem(&pb, pearls, PEARLS, L);
	for (int l = 0; l < L; l++) { /* a 45° ring */
		pb.irradiance[l][0] = sin(M_PI / 4) * cos(l * M_PI / 2);
		pb.irradiance[l][1] = sin(M_PI / 4) * sin(l * M_PI / 2);
		pb.irradiance[l][2] = cos(M_PI / 4);
	}
	plan_search_options_default(&o);
	o.max_patterns = 4;
	o.budget_us = 8000;
	o.continuous_evals = 200;

	assert_int_equal(plan_search(&pb, &o, &free_plan, &ef, NULL), 0);
	for (int k = 0; k < free_plan.pattern_count; k++)
		for (int l = 1; l < L; l++)
			assert_true(free_plan.drive[k][l] == 0);
	assert_true(ef.direction_share < 1e-12);

	pb.min_direction_share = 0.25;
	assert_int_equal(plan_search(&pb, &o, &held, &eh, NULL), 0);
	assert_true(eh.direction_share >= 0.25 - 1e-3);
	assert_double_equal(eh.direction_share,
			    plan_direction_share(pb.irradiance, L, &held), 1e-15);
	assert_true(plan_peak_level(&pb, &held) <= 0.9 * (1 + 1e-9));
	assert_true(eh.capture_us <= o.budget_us * (1 + 1e-9));
	assert_true(eh.objective >= ef.objective * (1 - 1e-9));

	/* three directions cannot come from fewer than three patterns */
	o.max_patterns = 2;
	assert_int_equal(plan_search(&pb, &o, &held, &eh, NULL), -EINVAL);
	for (int i = 0; i < PEARLS; i++)
		plan_pearl_free(&pearls[i]);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_grazing_parameter_found),
		cmocka_unit_test(test_exhaustive_optimum),
		cmocka_unit_test(test_exposure_allocation),
		cmocka_unit_test(test_deterministic),
		cmocka_unit_test(test_three_directions_kept),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
