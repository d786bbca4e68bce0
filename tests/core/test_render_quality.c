/* The speed–accuracy knobs and the tolerance search: the chosen configurations meet their
 * tolerance against the reference, looser tolerances never cost more, and the choice follows
 * the scene (a tiny pearl drops its texture). Small nacres (10 periods) and images keep it
 * under 30 s; the reference's tables are cached on disk across runs (CACHE_DIR), the first run
 * builds them. The reference here uses 10^5 Monte Carlo paths instead of 10^6 (its cost). */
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

struct scene_result {
	struct render_quality_choice choice[3];
};

static const double tolerances[3] = { 0.5, 2, 5 };

static void search_scene(const struct render_scene *s, const struct nacre *n,
			 struct scene_result *res)
{
	struct render_quality ref;
	struct render_quality_ladder *ld = malloc(sizeof(*ld));

	assert_non_null(ld);
	render_quality_reference(&ref);
	ref.mc_samples = 100000;
	assert_int_equal(render_quality_ladder_measure(n, s, &ref, CACHE_DIR, NULL, ld), 0);
	for (int i = 0; i < 3; i++) {
		struct render_quality_choice *c = &res->choice[i];
		struct render_quality_error e;

		assert_int_equal(render_quality_pick(ld, tolerances[i], n, s, CACHE_DIR, 1, NULL, c),
				 0);
		/* the check: mean and p95 ΔE2000 of the chosen configuration against the
		 * reference, at the scene's own size, both within the tolerance */
		assert_int_equal(render_quality_measure(&c->quality, &ref, n, s, NULL, CACHE_DIR, &e),
				 0);
		print_message("# %dx%d tol %g: steps %d, cost %.3f s, texture %d, blur %s, "
			      "dE mean %.3f p95 %.3f (proxy %.3f %.3f)\n", s->camera.width,
			      s->camera.height, tolerances[i], c->steps, c->cost_s,
			      c->quality.texture, blur_method_name(c->quality.blur), e.mean, e.p95,
			      c->measured_mean, c->measured_p95);
		assert_true(c->met);
		assert_true(e.mean <= tolerances[i]);
		assert_true(e.p95 <= tolerances[i]);
		if (i > 0) {
			/* looser: never costlier, no knob higher */
			assert_true(c->cost_s <= res->choice[i - 1].cost_s);
			for (int k = 0; k < RENDER_QUALITY_KNOBS; k++)
				assert_true(c->level[k] <= res->choice[i - 1].level[k]);
		}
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
	for (int i = 0; i < 3; i++)
		differs |= !r_tiny.choice[i].quality.texture && r_large.choice[i].quality.texture;
	assert_true(differs);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_defaults_and_names),
		cmocka_unit_test(test_table_modes),
		cmocka_unit_test(test_error_metric),
		cmocka_unit_test(test_tolerance_search),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
