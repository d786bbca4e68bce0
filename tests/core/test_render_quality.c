/* The speed–accuracy knobs and the tolerance search: the chosen configurations meet their
 * tolerance against the reference, looser tolerances never cost more, the choice follows the
 * scene (a tiny pearl drops its texture), and each choice sits on or near the Pareto front of
 * the candidates measured here. Small nacres (10 periods) and images keep it near 20 s; the
 * tables are cached on disk across runs (CACHE_DIR), the first run builds them (about a
 * minute). The reference here uses 10^5 Monte Carlo paths instead of 10^6 (its cost). */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "render_quality.h"
#include "test_util.h"

#define CACHE_DIR "/tmp/pearlrig-test-render-quality-cache"

static void test_defaults_and_names(void **state)
{
	(void)state;
	struct render_quality q, r;
	enum blur_method b;

	render_quality_default(&q);
	assert_double_equal(q.wavelength_step_nm, 5, 0);
	assert_int_equal(q.table_angles, 46);
	assert_int_equal(q.periods, 0);
	assert_int_equal(q.disorder_samples, 32);
	assert_int_equal(q.interference, INTERFERENCE_PARTIAL);
	assert_int_equal(q.blur, BLUR_METHOD_LAYERED);
	assert_int_equal(q.blur_layers, 6);
	assert_true(q.antialias && q.texture && q.coherent_tint && q.supersample == 1);
	render_quality_reference(&r);
	assert_double_equal(r.wavelength_step_nm, 2, 0);
	assert_int_equal(r.table_angles, 91);
	assert_int_equal(r.disorder_samples, 128);
	assert_int_equal(r.blur, BLUR_METHOD_MC);
	assert_true(r.mc_samples == 1000000);
	assert_int_equal(r.supersample, 4);
	assert_int_equal(blur_method_from_name("mc", &b), 0);
	assert_int_equal(b, BLUR_METHOD_MC);
	assert_int_equal(blur_method_from_name("off", &b), 0);
	assert_int_equal(b, BLUR_METHOD_OFF);
	assert_int_equal(blur_method_from_name("x", &b), -EINVAL);
	assert_string_equal(blur_method_name(BLUR_METHOD_LAYERED), "layered");
	assert_string_equal(interference_mode_name(INTERFERENCE_INCOHERENT), "incoherent");
}

/* The nacre table modes: coherent equals partial without disorder; incoherent has no
 * interference colour (smooth in wavelength). */
static void test_table_modes(void **state)
{
	(void)state;
	struct nacre n, n0;
	struct nacre_table_spec spec;
	struct nacre_tables a, b, c;
	double rough = 0;

	nacre_default(&n);
	n.periods = 5;
	n0 = n;
	n0.aragonite_jitter_nm = n0.organic_jitter_nm = 0;
	nacre_table_spec_default(&spec);
	spec.angle_count = 4;
	spec.samples = 4;
	spec.mode = NACRE_TABLE_COHERENT;
	assert_int_equal(nacre_tables_build(&n, &spec, &a), 0);
	spec.mode = NACRE_TABLE_PARTIAL;
	assert_int_equal(nacre_tables_build(&n0, &spec, &b), 0);
	for (int i = 0; i < 4 * spec.grid.count; i++)
		assert_double_equal(a.highlight[i], b.highlight[i], 1e-12);
	spec.mode = NACRE_TABLE_INCOHERENT;
	assert_int_equal(nacre_tables_build(&n, &spec, &c), 0);
	for (int i = 1; i + 1 < spec.grid.count; i++)
		rough = fmax(rough, fabs(c.highlight[i + 1] - 2 * c.highlight[i] +
					 c.highlight[i - 1]));
	assert_true(rough < 1e-3);
	nacre_tables_free(&a);
	nacre_tables_free(&b);
	nacre_tables_free(&c);
}

static void test_error_metric(void **state)
{
	(void)state;
	struct image a, b;
	struct render_quality_error e;

	assert_int_equal(image_init(&a, 10, 10, 4), 0);
	assert_int_equal(image_init(&b, 10, 10, 4), 0);
	for (int i = 0; i < 100; i++)
		for (int c = 0; c < 4; c++) {
			a.pixels[4 * i + c] = c == 3 ? (i < 50 ? 1.0f : 0.0f) : 0.2f;
			b.pixels[4 * i + c] = a.pixels[4 * i + c];
		}
	assert_double_equal(render_quality_exposure(&a), 2.5, 1e-6);
	assert_int_equal(render_quality_error(&b, &a, 2.5, &e), 0);
	assert_int_equal(e.pixels, 50);
	assert_double_equal(e.mean, 0, 1e-12);
	for (int i = 0; i < 2; i++) /* 2 of 50 pixels differ: the p95 ignores them */
		b.pixels[4 * i] = 0.5f;
	assert_int_equal(render_quality_error(&b, &a, 2.5, &e), 0);
	assert_true(e.mean > 0 && e.p95 == 0);
	image_free(&a);
	image_free(&b);
}

static void small_nacre(struct nacre *n)
{
	nacre_default(n);
	n->periods = 10;
}

static void scene_of(struct render_scene *s, int size)
{
	render_scene_default(s);
	s->camera.width = s->camera.height = size;
	/* a fine grain (0.1 mm: 0.3 px on the tiny pearl, 1.3 px on the large one) and more
	 * spots, so the texture is seen on the large pearl only */
	s->pearl.grain_size_mm = 0.1;
	s->pearl.blemish_density_per_mm2 = 0.05;
}

#define N_TOL 4

struct scene_result {
	struct render_quality_choice choice[N_TOL];
};

static const double tolerances[N_TOL] = { 0.5, 2, 3, 5 };

static void search_scene(const struct render_scene *s, const struct nacre *n,
			 struct scene_result *res)
{
	struct render_quality ref;
	struct render_quality_ladder *ld = malloc(sizeof(*ld));

	assert_non_null(ld);
	render_quality_reference(&ref);
	ref.mc_samples = 100000;
	assert_int_equal(render_quality_ladder_measure(n, s, &ref, CACHE_DIR, NULL, ld), 0);
	for (int i = 0; i < N_TOL; i++) {
		struct render_quality_choice *c = &res->choice[i];
		struct render_quality_error e;

		assert_int_equal(render_quality_pick(ld, tolerances[i], n, s, CACHE_DIR, 1, NULL, c),
				 0);
		/* the check: mean and p95 ΔE2000 of the chosen configuration against the
		 * reference, at the scene's own size, both within the tolerance */
		assert_int_equal(render_quality_measure(&c->quality, &ref, n, s, NULL, CACHE_DIR, &e),
				 0);
		print_message("# %dx%d tol %g: steps %d, cost %.3f s, texture %d, blur %s, "
			      "dE mean %.3f p95 %.3f (the search's verification %.3f %.3f)\n",
			      s->camera.width, s->camera.height, tolerances[i], c->steps, c->cost_s,
			      c->quality.texture, blur_method_name(c->quality.blur), e.mean, e.p95,
			      c->measured_mean, c->measured_p95);
		assert_true(c->met);
		assert_true(e.mean <= tolerances[i]);
		assert_true(e.p95 <= tolerances[i]);
		/* looser: never costlier (a knob may rise where another falls further: the
		 * search spends the budget where it buys the most) */
		if (i > 0)
			assert_true(c->cost_s <= res->choice[i - 1].cost_s);
	}
	free(ld);
}

static void test_tolerance_search(void **state)
{
	(void)state;
	struct nacre n;
	struct render_scene large, tiny, two;
	struct scene_result r_large, r_tiny, r_two;
	int differs = 0;

	small_nacre(&n);
	scene_of(&large, 128); /* the pearl spans 102 px */
	scene_of(&tiny, 30);   /* 24 px */
	scene_of(&two, 64);    /* 51 px, two lights, a smoother pearl */
	two.light_count = 2;
	two.lights[1] = two.lights[0];
	two.lights[1].az_deg = 200;
	two.lights[1].el_deg = 50;
	two.lights[1].power = 0.6;
	search_scene(&large, &n, &r_large);
	search_scene(&tiny, &n, &r_tiny);
	search_scene(&two, &n, &r_two);
	/* the tiny pearl drops the texture the large one keeps at some tolerance */
	for (int i = 0; i < N_TOL; i++)
		differs |= !r_tiny.choice[i].quality.texture && r_large.choice[i].quality.texture;
	assert_true(differs);
}

/* The chosen configurations sit on or near the Pareto front of cost against error.
 *
 * For one small scene and four tolerances, a set of candidate configurations is measured at
 * the scene's own size against the reference: every knob's ladder with the others at the
 * defaults (the chart's points), every combination one knob below each choice (one level
 * down, and at the bottom of its ladder), every choice of the other tolerances, and what the
 * first search's equal split of the tolerance (each knob within tol/3 on its own) picked.
 * Cost is render_quality_cost, the predicted cold build plus one frame: counted work
 * (wavelengths × angles × samples × periods, Monte Carlo paths, pixels), not wall time. For
 * each tolerance the choice must meet it, and no candidate may both meet it and cost less
 * than the choice's cost / NEAR_FRONT_FACTOR. */
#define NEAR_FRONT_FACTOR 1.5
#define MAX_CANDIDATES 160

struct candidate {
	struct render_quality q;
	double cost_s;
	struct render_quality_error e;
	char what[48];
};

static int same_quality(const struct render_quality *a, const struct render_quality *b)
{
	return a->wavelength_step_nm == b->wavelength_step_nm &&
	       a->table_angles == b->table_angles && a->periods == b->periods &&
	       a->disorder_samples == b->disorder_samples && a->interference == b->interference &&
	       a->blur == b->blur && a->blur_layers == b->blur_layers &&
	       a->mc_samples == b->mc_samples && a->antialias == b->antialias &&
	       a->texture == b->texture && a->coherent_tint == b->coherent_tint &&
	       a->supersample == b->supersample && a->blur_fitted == b->blur_fitted;
}

static int add_candidate(struct candidate *c, int n, const struct render_quality *q,
			 const char *what, int arg)
{
	for (int i = 0; i < n; i++)
		if (same_quality(&c[i].q, q))
			return n;
	assert_true(n < MAX_CANDIDATES);
	c[n].q = *q;
	snprintf(c[n].what, sizeof(c[n].what), "%s %d", what, arg);
	return n + 1;
}

/* The composite at q, and its error against ref (at the scene's own size). */
static void measure_candidate(struct candidate *c, const struct nacre *n,
			      const struct render_scene *s, const struct image *ref,
			      double exposure)
{
	struct render_quality_setup *st = malloc(sizeof(*st));
	struct image img = { 0 };

	assert_non_null(st);
	assert_int_equal(render_quality_prepare(&c->q, n, s, CACHE_DIR, st), 0);
	assert_int_equal(render_quality_render(st, &img), 0);
	render_quality_setup_free(st);
	free(st);
	assert_int_equal(render_quality_error(&img, ref, exposure, &c->e), 0);
	c->cost_s = render_quality_cost(&c->q, n, s);
	image_free(&img);
}

static int meets(const struct render_quality_error *e, double tol)
{
	return e->mean <= tol && e->p95 <= tol;
}

static void test_choice_near_pareto(void **state)
{
	(void)state;
	static const double tols[4] = { 0.5, 1, 2, 5 };
	static struct candidate cand[MAX_CANDIDATES];
	struct render_quality_choice ch[4];
	struct render_quality ref_q, q;
	struct render_quality_ladder *ld = malloc(sizeof(*ld));
	struct render_quality_setup *st = malloc(sizeof(*st));
	struct render_scene s;
	struct nacre n;
	struct image ref = { 0 };
	double exposure;
	int nc = 0;

	assert_non_null(ld);
	assert_non_null(st);
	small_nacre(&n);
	scene_of(&s, 64); /* a 51 px pearl: the proxy is the scene itself */
	render_quality_reference(&ref_q);
	ref_q.mc_samples = 100000;
	assert_int_equal(render_quality_prepare(&ref_q, &n, &s, CACHE_DIR, st), 0);
	assert_int_equal(render_quality_render(st, &ref), 0);
	render_quality_setup_free(st);
	free(st);
	exposure = render_quality_exposure(&ref);
	assert_int_equal(render_quality_ladder_measure(&n, &s, &ref_q, CACHE_DIR, NULL, ld), 0);
	for (int t = 0; t < 4; t++)
		assert_int_equal(render_quality_pick(ld, tols[t], &n, &s, CACHE_DIR, 1, NULL, &ch[t]),
				 0);

	/* the candidates */
	for (int k = 0; k < RENDER_QUALITY_KNOBS; k++)
		for (int l = 0; l < ld->levels[k]; l++) {
			render_quality_default(&q);
			render_quality_set_level(&q, k, l, &ref_q, &n);
			nc = add_candidate(cand, nc, &q, "default, knob", k);
		}
	for (int t = 0; t < 4; t++) {
		int level[RENDER_QUALITY_KNOBS];

		nc = add_candidate(cand, nc, &ch[t].quality, "choice for tol x10",
				   (int)(10 * tols[t]));
		for (int k = 0; k < RENDER_QUALITY_KNOBS; k++) {
			if (ch[t].level[k] == 0)
				continue;
			memcpy(level, ch[t].level, sizeof(level));
			level[k]--;
			render_quality_of_levels(ld, level, &n, &q);
			nc = add_candidate(cand, nc, &q, "one level below, knob", k);
			level[k] = 0;
			render_quality_of_levels(ld, level, &n, &q);
			nc = add_candidate(cand, nc, &q, "bottom level, knob", k);
		}
		/* the first search: each knob its cheapest level within tol/3 on its own */
		for (int k = 0; k < RENDER_QUALITY_KNOBS; k++) {
			const double share = tols[t] / 3;

			level[k] = ld->levels[k] - 1;
			for (int l = 0; l < ld->levels[k] - 1; l++)
				if (ld->level[k][l].mean <= share && ld->level[k][l].p95 <= share) {
					level[k] = l;
					break;
				}
		}
		render_quality_of_levels(ld, level, &n, &q);
		nc = add_candidate(cand, nc, &q, "equal split for tol x10", (int)(10 * tols[t]));
	}
	for (int i = 0; i < nc; i++)
		measure_candidate(&cand[i], &n, &s, &ref, exposure);

	for (int t = 0; t < 4; t++) {
		struct candidate *chosen = NULL, *cheapest = NULL;

		for (int i = 0; i < nc; i++) {
			if (same_quality(&cand[i].q, &ch[t].quality))
				chosen = &cand[i];
			if (meets(&cand[i].e, tols[t]) &&
			    (!cheapest || cand[i].cost_s < cheapest->cost_s))
				cheapest = &cand[i];
		}
		assert_non_null(chosen);
		print_message("# tol %g: choice cost %.3f s, dE mean %.3f p95 %.3f; cheapest "
			      "candidate within it: %s, %.3f s (mean %.3f p95 %.3f); %d candidates\n",
			      tols[t], chosen->cost_s, chosen->e.mean, chosen->e.p95,
			      cheapest ? cheapest->what : "none", cheapest ? cheapest->cost_s : NAN,
			      cheapest ? cheapest->e.mean : NAN, cheapest ? cheapest->e.p95 : NAN,
			      nc);
		/* (a) the choice meets its tolerance against the reference */
		assert_true(ch[t].met);
		assert_true(meets(&chosen->e, tols[t]));
		/* (b) no candidate within the tolerance is cheaper by more than the factor */
		for (int i = 0; i < nc; i++)
			if (meets(&cand[i].e, tols[t]) &&
			    cand[i].cost_s * NEAR_FRONT_FACTOR < chosen->cost_s)
				fail_msg("tol %g: %s costs %.3f s against the choice's %.3f s and is "
					 "within it (mean %.3f p95 %.3f)", tols[t], cand[i].what,
					 cand[i].cost_s, chosen->cost_s, cand[i].e.mean,
					 cand[i].e.p95);
	}
	image_free(&ref);
	free(ld);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_defaults_and_names),
		cmocka_unit_test(test_table_modes),
		cmocka_unit_test(test_error_metric),
		cmocka_unit_test(test_tolerance_search),
		cmocka_unit_test(test_choice_near_pareto),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
