/* Tests for core/grade_table.c: the shipped table, classification at and around every bound,
 * colour names, the confidence, and every malformed-file error with its line. Run from the
 * repository root (config/grades.ini is read by its relative path). */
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

#include "colour.h"
#include "grade_table.h"
#include "nacre.h"
#include "pearl_preset.h"
#include "render.h"
#include "rng.h"
#include "test_util.h"

#define SHIPPED "config/grades.ini"

static struct grade_table shipped;

static int load_shipped(void **state)
{
	char err[512] = "";
	int ret = grade_table_load(SHIPPED, &shipped, err, sizeof(err));

	(void)state;
	if (ret)
		print_error("%s\n", err);
	return ret;
}

/* A pearl deep inside AAA of the shipped table; tests change one thing at a time. */
static struct grade_inputs pearl(void)
{
	struct grade_inputs in = {
		.diameter_mm = 7.2,
		.shape = SHAPE_ROUND,
		.albedo_rgb = { 0.315, 0.31, 0.30 },
		.interference_rgb = { 0.5, 0.35, 0.45 },
		.roughness_m = 0.055,
		.blemish_density_per_mm2 = 0.001,
	};
	return in;
}

static int class_index(const struct grade_class *list, int count, const char *name)
{
	for (int i = 0; i < count; i++)
		if (!strcmp(list[i].name, name))
			return i;
	fail_msg("no class '%s'", name);
	return -1;
}

static int grade_index(const struct grade_table *t, const char *name)
{
	for (int i = 0; i < t->grade_count; i++)
		if (!strcmp(t->grade[i].name, name))
			return i;
	fail_msg("no grade '%s'", name);
	return -1;
}

/* ---- the shipped table ---- */

static void test_shipped_table(void **state)
{
	static const char *const luster[] = { "excellent", "very-good", "good", "fair", "poor" };
	static const char *const surface[] = { "clean", "lightly-spotted", "moderately-spotted",
					       "heavily-spotted" };
	static const double surface_bound[] = { 0.005, 0.015, 0.03 };
	static const char *const grades[] = { "AAA", "AA", "A", "B" };
	const struct grade_table *t = &shipped;

	(void)state;
	assert_string_equal(t->path, SHIPPED);
	assert_double_equal(t->size_step_mm, 0.5, 0);
	assert_int_equal(t->luster_count, 5);
	for (int i = 0; i < 5; i++) {
		assert_string_equal(t->luster[i].name, luster[i]);
		if (i < 4) /* l = 0.8, 0.6, 0.4, 0.2 through m = 0.35 (1/7)^l, to 6 digits */
			assert_double_equal(t->luster[i].bound,
					    0.35 * pow(1.0 / 7.0, 0.8 - 0.2 * i),
					    1e-5 * t->luster[i].bound);
	}
	assert_true(isinf(t->luster[4].bound));
	assert_int_equal(t->surface_count, 4);
	for (int i = 0; i < 4; i++) {
		assert_string_equal(t->surface[i].name, surface[i]);
		if (i < 3)
			assert_double_equal(t->surface[i].bound, surface_bound[i], 0);
	}
	assert_true(isinf(t->surface[3].bound));
	assert_int_equal(t->grade_count, 4);
	for (int i = 0; i < 4; i++) {
		assert_string_equal(t->grade[i].name, grades[i]);
		/* the rig sees one side only: the shipped grades never ask for a shape */
		assert_int_equal(t->grade[i].shapes, 0);
	}
	assert_int_equal(t->grade[0].luster_worst, 0);
	assert_int_equal(t->grade[0].surface_worst, 0);
	assert_int_equal(t->grade[1].luster_worst, 1);
	assert_int_equal(t->grade[1].surface_worst, 1);
	assert_int_equal(t->grade[2].luster_worst, 2);
	assert_int_equal(t->grade[2].surface_worst, 2);
	assert_int_equal(t->grade[3].luster_worst, -1);
	assert_int_equal(t->grade[3].surface_worst, -1);
	assert_int_equal(t->body_colour_count, 6);
	assert_int_equal(t->overtone_count, 6);
	assert_double_equal(t->overtone_min_chroma, 3, 0);
}

/* ---- classification at and around every bound ---- */

static void check_bounds(const struct grade_class *list, int count, bool luster)
{
	struct grade_inputs in = pearl();
	struct grade_result r;

	for (int i = 0; i < count - 1; i++) {
		double b = list[i].bound;
		const double x[] = { b, b * (1 - 1e-9), nextafter(b, 0), b * (1 - 1e-3),
				     nextafter(b, INFINITY), b * (1 + 1e-9), b * (1 + 1e-3) };
		const int want[] = { i, i, i, i, i + 1, i + 1, i + 1 };

		for (size_t k = 0; k < sizeof(x) / sizeof(x[0]); k++) {
			if (luster)
				in.roughness_m = x[k];
			else
				in.blemish_density_per_mm2 = x[k];
			grade_classify(&shipped, &in, &r);
			if ((luster ? r.luster : r.surface) != want[k])
				fail_msg("%s = %.17g (bound %s = %.17g): class %d, want %d",
					 luster ? "m" : "density", x[k], list[i].name, b,
					 luster ? r.luster : r.surface, want[k]);
		}
		/* on the bound the margin is 0; 0.1 % inside it is the distance in its scale */
		if (luster)
			in.roughness_m = b;
		else
			in.blemish_density_per_mm2 = b;
		grade_classify(&shipped, &in, &r);
		assert_double_equal(luster ? r.luster_margin : r.surface_margin, 0, 0);
		if (luster)
			in.roughness_m = b * 1.001;
		else
			in.blemish_density_per_mm2 = b * 1.001;
		grade_classify(&shipped, &in, &r);
		assert_double_equal(luster ? r.luster_margin : r.surface_margin,
				    luster ? log(1.001) : b * 0.001, 1e-12);
	}
}

static void test_luster_bounds(void **state)
{
	struct grade_inputs in = pearl();
	struct grade_result r;

	(void)state;
	check_bounds(shipped.luster, shipped.luster_count, true);
	/* the sim's luster control l: the middle of each fifth lands in its class */
	for (int k = 0; k < 5; k++) {
		double l = 0.9 - 0.2 * k;

		in.roughness_m = 0.35 * pow(1.0 / 7.0, l);
		grade_classify(&shipped, &in, &r);
		assert_int_equal(r.luster, k);
		/* a fifth of l is 0.2 ln 7 in ln m: the middle of each is 0.1 ln 7 from the
		 * nearest bound (the ends have one bound only) */
		assert_double_equal(r.luster_margin, 0.1 * log(7.0), 1e-5);
	}
	in.roughness_m = 1e-6;
	grade_classify(&shipped, &in, &r);
	assert_int_equal(r.luster, 0);
	in.roughness_m = 5;
	grade_classify(&shipped, &in, &r);
	assert_int_equal(r.luster, 4);
}

static void test_surface_bounds(void **state)
{
	struct grade_inputs in = pearl();
	struct grade_result r;

	(void)state;
	check_bounds(shipped.surface, shipped.surface_count, false);
	in.blemish_density_per_mm2 = 0;
	grade_classify(&shipped, &in, &r);
	assert_int_equal(r.surface, 0);
	assert_double_equal(r.surface_margin, 0.005, 1e-15);
	in.blemish_density_per_mm2 = 2;
	grade_classify(&shipped, &in, &r);
	assert_int_equal(r.surface, 3);
	assert_double_equal(r.surface_margin, 2 - 0.03, 1e-12);
}

static void test_size_steps(void **state)
{
	static const double d[] = { 7.0, 7.2, 7.4999, 7.5, 7.5000001, 7.99, 8.0, 12.3, 0.6 };
	static const double want[] = { 7.0, 7.0, 7.0, 7.5, 7.5, 7.5, 8.0, 12.0, 0.5 };
	struct grade_inputs in = pearl();
	struct grade_result r;

	(void)state;
	for (size_t i = 0; i < sizeof(d) / sizeof(d[0]); i++) {
		in.diameter_mm = d[i];
		grade_classify(&shipped, &in, &r);
		assert_double_equal(r.size_mm, want[i], 0);
	}
	in.diameter_mm = 0;
	grade_classify(&shipped, &in, &r);
	assert_true(isnan(r.size_mm));
	in.diameter_mm = NAN;
	grade_classify(&shipped, &in, &r);
	assert_true(isnan(r.size_mm));
}

static void test_grades(void **state)
{
	const int lu_vg = class_index(shipped.luster, shipped.luster_count, "very-good");
	const int lu_good = class_index(shipped.luster, shipped.luster_count, "good");
	struct {
		double m, density;
		const char *grade;
	} cases[] = {
		{ 0.06, 0.001, "AAA" },
		{ 0.06, 0.01, "AA" },  /* excellent luster, lightly spotted */
		{ 0.09, 0.001, "AA" }, /* very good luster, clean */
		{ 0.09, 0.01, "AA" },
		{ 0.06, 0.02, "A" },
		{ 0.13, 0.001, "A" },
		{ 0.20, 0.001, "B" }, /* fair luster */
		{ 0.06, 0.04, "B" },  /* heavily spotted */
		{ 0.5, 0.5, "B" },
	};
	struct grade_inputs in = pearl();
	struct grade_result r;

	(void)state;
	for (size_t i = 0; i < sizeof(cases) / sizeof(cases[0]); i++) {
		in.roughness_m = cases[i].m;
		in.blemish_density_per_mm2 = cases[i].density;
		grade_classify(&shipped, &in, &r);
		if (r.grade != grade_index(&shipped, cases[i].grade))
			fail_msg("m %g density %g: grade %s, want %s", cases[i].m,
				 cases[i].density, shipped.grade[r.grade].name, cases[i].grade);
	}
	/* on the bounds the better class, so the better grade */
	in.roughness_m = shipped.luster[lu_vg].bound;
	in.blemish_density_per_mm2 = shipped.surface[1].bound;
	grade_classify(&shipped, &in, &r);
	assert_string_equal(shipped.grade[r.grade].name, "AA");
	in.roughness_m = shipped.luster[lu_good].bound;
	grade_classify(&shipped, &in, &r);
	assert_string_equal(shipped.grade[r.grade].name, "A");
	/* the shipped grades ignore the shape */
	in.roughness_m = 0.06;
	in.blemish_density_per_mm2 = 0.001;
	for (int s = SHAPE_ROUND; s <= SHAPE_BAROQUE; s++) {
		in.shape = (enum pearl_shape_class)s;
		grade_classify(&shipped, &in, &r);
		assert_string_equal(shipped.grade[r.grade].name, "AAA");
		assert_int_equal(r.shape, s);
	}
}

static void test_missing_data_never_grades_up(void **state)
{
	const double bad_m[] = { NAN, 0, -0.1, INFINITY };
	const double bad_d[] = { NAN, -1e-9, INFINITY };
	struct grade_inputs in;
	struct grade_result r;

	(void)state;
	for (size_t i = 0; i < sizeof(bad_m) / sizeof(bad_m[0]); i++) {
		in = pearl();
		in.roughness_m = bad_m[i];
		grade_classify(&shipped, &in, &r);
		assert_int_equal(r.luster, shipped.luster_count - 1);
		assert_double_equal(r.luster_margin, 0, 0);
		assert_int_equal(r.grade, shipped.grade_count - 1);
		assert_double_equal(grade_confidence(&shipped, &in, 0.1, 0.001), 0, 0);
	}
	for (size_t i = 0; i < sizeof(bad_d) / sizeof(bad_d[0]); i++) {
		in = pearl();
		in.blemish_density_per_mm2 = bad_d[i];
		grade_classify(&shipped, &in, &r);
		assert_int_equal(r.surface, shipped.surface_count - 1);
		assert_double_equal(r.surface_margin, 0, 0);
		assert_int_equal(r.grade, shipped.grade_count - 1);
		assert_double_equal(grade_confidence(&shipped, &in, 0.1, 0.001), 0, 0);
	}
	in = pearl();
	assert_double_equal(grade_confidence(&shipped, &in, -0.1, 0.001), 0, 0);
	assert_double_equal(grade_confidence(&shipped, &in, 0.1, NAN), 0, 0);
}

/* ---- colour names ---- */

/* Linear sRGB of a CIELAB colour given as L*, C*, h (D65): the inverse of what is graded. */
static void lch_to_rgb(double l, double c, double h_deg, double rgb[3])
{
	const double epsilon = 216.0 / 24389.0, kappa = 24389.0 / 27.0;
	double white[3], f[3], xyz[3];

	colour_d65_white_xyz(white);
	f[1] = (l + 16) / 116;
	f[0] = f[1] + c * cos(h_deg * M_PI / 180) / 500;
	f[2] = f[1] - c * sin(h_deg * M_PI / 180) / 200;
	for (int i = 0; i < 3; i++) {
		double t = f[i] * f[i] * f[i];

		xyz[i] = white[i] * (t > epsilon ? t : (116 * f[i] - 16) / kappa);
	}
	colour_xyz_to_srgb_linear(xyz, rgb);
}

static const char *body_name(double r, double g, double b)
{
	static struct grade_result res;
	struct grade_inputs in = pearl();

	in.albedo_rgb[0] = r;
	in.albedo_rgb[1] = g;
	in.albedo_rgb[2] = b;
	grade_classify(&shipped, &in, &res);
	return res.body_colour;
}

/* The body colour of a preset: its body albedo times its diffuse strength (what a fit sees). */
static void test_body_colour_presets(void **state)
{
	static const struct {
		const char *preset, *name;
	} cases[] = {
		{ "akoya-white", "white" },
		{ "akoya-rose", "white" }, /* its rose is the overtone: the body is white */
		{ "south-sea-golden", "golden" },
		{ "tahitian-black", "black" },
		{ "freshwater-white", "white" },
	};

	(void)state;
	for (size_t i = 0; i < sizeof(cases) / sizeof(cases[0]); i++) {
		struct render_scene scene;
		struct nacre nacre;
		double a[3];

		render_scene_default(&scene);
		assert_int_equal(pearl_preset_apply(cases[i].preset, &scene, &nacre), 0);
		/* the preset's own depth, then the whole range depth gives (0.5 .. 0.2) */
		for (int k = 0; k < 3; k++) {
			double s = k == 0 ? scene.pearl.diffuse_strength : k == 1 ? 0.5 : 0.2;
			const char *got;

			for (int c = 0; c < 3; c++)
				a[c] = scene.pearl.body_rgb[c] * s;
			got = body_name(a[0], a[1], a[2]);
			if (strcmp(got, cases[i].name))
				fail_msg("%s at diffuse strength %g: body '%s', want '%s'",
					 cases[i].preset, s, got, cases[i].name);
		}
	}
}

static void test_body_colour_names(void **state)
{
	struct grade_inputs in = pearl();
	struct grade_result r;
	double rgb[3];

	(void)state;
	/* the sim's cream family (sim/feeder_sim.c) at mid depth */
	assert_string_equal(body_name(0.90 * 0.35, 0.85 * 0.35, 0.72 * 0.35), "cream");
	/* a pink freshwater body */
	assert_string_equal(body_name(0.90 * 0.35, 0.70 * 0.35, 0.72 * 0.35), "rose");
	/* light grey, darker than any white body at full depth */
	assert_string_equal(body_name(0.14, 0.14, 0.14), "silver");
	assert_string_equal(body_name(0.02, 0.02, 0.02), "black");
	/* a green body is in no box */
	assert_string_equal(body_name(0.05, 0.30, 0.05), GRADE_COLOUR_OTHER);
	assert_string_equal(body_name(NAN, 0.3, 0.3), GRADE_COLOUR_OTHER);
	/* the scores behind the name: L*, C*, h of the albedo */
	lch_to_rgb(60, 20, 85, rgb);
	memcpy(in.albedo_rgb, rgb, sizeof(rgb));
	grade_classify(&shipped, &in, &r);
	assert_string_equal(r.body_colour, "golden");
	assert_double_equal(r.body_lch[0], 60, 1e-9);
	assert_double_equal(r.body_lch[1], 20, 1e-9);
	assert_double_equal(r.body_lch[2], 85, 1e-9);
	/* the silver/white lightness bound at 47, either side */
	lch_to_rgb(46.99, 1, 90, rgb);
	assert_string_equal(body_name(rgb[0], rgb[1], rgb[2]), "silver");
	lch_to_rgb(47.01, 1, 90, rgb);
	assert_string_equal(body_name(rgb[0], rgb[1], rgb[2]), "white");
}

static const char *overtone_name(const double rgb[3])
{
	static struct grade_result res;
	struct grade_inputs in = pearl();

	memcpy(in.interference_rgb, rgb, sizeof(in.interference_rgb));
	grade_classify(&shipped, &in, &res);
	return res.overtone;
}

static void test_overtone_hues(void **state)
{
	static const struct {
		double l, c, h;
		const char *name;
	} cases[] = {
		{ 40, 20, 0, "rose" },     { 40, 20, 330, "rose" },   { 40, 20, 44.9, "rose" },
		{ 40, 20, 45.1, "gold" },  { 40, 20, 80, "gold" },    { 40, 20, 150, "green" },
		{ 40, 20, 250, "blue" },   { 40, 20, 310, "purple" }, { 40, 20, 319.9, "purple" },
		{ 70, 9, 320, "silver" },  { 70, 11.9, 150, "silver" }, { 70, 12.1, 150, "green" },
		{ 49.9, 9, 150, "green" }, { 40, 3.1, 150, "green" }, { 40, 2.9, 150, "none" },
		{ 80, 2.9, 330, "none" },
	};
	const double black[3] = { 0, 0, 0 };

	(void)state;
	for (size_t i = 0; i < sizeof(cases) / sizeof(cases[0]); i++) {
		double rgb[3];
		const char *got;

		lch_to_rgb(cases[i].l, cases[i].c, cases[i].h, rgb);
		got = overtone_name(rgb);
		if (strcmp(got, cases[i].name))
			fail_msg("L %g C %g h %g: overtone '%s', want '%s'", cases[i].l, cases[i].c,
				 cases[i].h, got, cases[i].name);
	}
	assert_string_equal(overtone_name(black), GRADE_OVERTONE_NONE);
}

/* The interference colour of real nacre, as grade_inputs describes it: strength x the body
 * table at normal view under D65 (cheap tables: 8 disorder samples, 10 nm). */
static void nacre_interference(double aragonite_nm, double jitter_nm, double strength,
			       double rgb[3])
{
	struct nacre n;
	struct nacre_table_spec spec;
	struct nacre_tables t;
	struct colour_weights cw;
	struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	double xyz[6];

	nacre_default(&n);
	n.aragonite_nm = aragonite_nm;
	n.aragonite_jitter_nm = jitter_nm;
	nacre_table_spec_default(&spec);
	assert_int_equal(wavelength_grid_init(&spec.grid, 380, 780, 10), 0);
	spec.angle_count = 2;
	spec.samples = 8;
	assert_int_equal(nacre_tables_build(&n, &spec, &t), 0);
	assert_int_equal(colour_weights_init(&cw, &spec.grid, &d65), 0);
	nacre_table_to_xyz(&t, t.body, &cw, xyz); /* row 0: normal view */
	colour_xyz_to_srgb_linear(xyz, rgb);
	for (int c = 0; c < 3; c++)
		rgb[c] *= strength;
	colour_weights_free(&cw);
	nacre_tables_free(&t);
}

static void test_overtone_of_nacre(void **state)
{
	struct render_scene scene;
	struct nacre nacre;
	double rgb[3];

	(void)state;
	/* the rose Akoya: 360 ± 30 nm tablets at its own interference strength */
	render_scene_default(&scene);
	assert_int_equal(pearl_preset_apply("akoya-rose", &scene, &nacre), 0);
	nacre_interference(nacre.aragonite_nm, nacre.aragonite_jitter_nm,
			   scene.pearl.interference_strength, rgb);
	assert_string_equal(overtone_name(rgb), "rose");
	/* the white Akoya: ± 45 nm washes the same tablets to silver */
	render_scene_default(&scene);
	assert_int_equal(pearl_preset_apply("akoya-white", &scene, &nacre), 0);
	nacre_interference(nacre.aragonite_nm, nacre.aragonite_jitter_nm,
			   scene.pearl.interference_strength, rgb);
	assert_string_equal(overtone_name(rgb), "silver");
	/* thinner tablets put the peak in the green */
	nacre_interference(300, 30, 0.5, rgb);
	assert_string_equal(overtone_name(rgb), "green");
	/* a luminous body too weak to see */
	nacre_interference(360, 30, 0.002, rgb);
	assert_string_equal(overtone_name(rgb), GRADE_OVERTONE_NONE);
}

/* ---- the confidence ---- */

static void test_confidence_on_bound(void **state)
{
	struct grade_inputs in = pearl();
	struct grade_result r;

	(void)state;
	/* luster exactly on the excellent bound (AAA | AA), surface 400 sigma inside clean */
	in.roughness_m = shipped.luster[0].bound;
	in.blemish_density_per_mm2 = 0.001;
	grade_classify(&shipped, &in, &r);
	assert_string_equal(shipped.grade[r.grade].name, "AAA");
	assert_double_equal(grade_confidence(&shipped, &in, 0.05, 1e-5), 0.5, 1e-12);
	assert_double_equal(grade_confidence(&shipped, &in, 0.001, 1e-5), 0.5, 1e-12);
	/* surface exactly on lightly | moderately (AA | A), very-good luster mid-class */
	in.roughness_m = sqrt(shipped.luster[0].bound * shipped.luster[1].bound);
	in.blemish_density_per_mm2 = shipped.surface[1].bound;
	grade_classify(&shipped, &in, &r);
	assert_string_equal(shipped.grade[r.grade].name, "AA");
	assert_double_equal(grade_confidence(&shipped, &in, 0.005, 1e-4), 0.5, 1e-9);
	/* a bound that does not decide the grade: good luster, clean | lightly both give A */
	in.roughness_m = sqrt(shipped.luster[1].bound * shipped.luster[2].bound);
	in.blemish_density_per_mm2 = shipped.surface[0].bound;
	grade_classify(&shipped, &in, &r);
	assert_string_equal(shipped.grade[r.grade].name, "A");
	assert_true(grade_confidence(&shipped, &in, 0.005, 1e-4) > 1 - 1e-9);
}

static void test_confidence_deep_inside(void **state)
{
	struct grade_inputs in = pearl();

	(void)state;
	/* m 0.055 is ln(0.0738/0.055) = 0.29 inside excellent, density 0.004 from clean */
	assert_true(grade_confidence(&shipped, &in, 0.01, 1e-4) > 1 - 1e-12);
	assert_double_equal(grade_confidence(&shipped, &in, 0, 0), 1, 0);
	/* with no uncertainty even a pearl on a bound is sure */
	in.roughness_m = shipped.luster[0].bound;
	assert_double_equal(grade_confidence(&shipped, &in, 0, 0), 1, 0);
	/* B deep in the worst classes */
	in.roughness_m = 0.6;
	in.blemish_density_per_mm2 = 0.2;
	assert_true(grade_confidence(&shipped, &in, 0.05, 0.005) > 1 - 1e-12);
}

static void test_confidence_monotone_in_stderr(void **state)
{
	struct grade_inputs in = pearl();
	double prev = 1, c;

	(void)state;
	in.roughness_m = 0.07; /* excellent, 0.053 in ln m from its bound */
	in.blemish_density_per_mm2 = 0.004;
	for (double s = 1e-3; s < 3; s *= 1.25) {
		c = grade_confidence(&shipped, &in, s, 1e-4);
		assert_true(c >= 0 && c <= 1);
		if (!(c <= prev))
			fail_msg("stderr %g: confidence %.17g rose from %.17g", s, c, prev);
		prev = c;
	}
	assert_true(grade_confidence(&shipped, &in, 0.01, 1e-4) > 0.99999);
	assert_true(prev < 0.6);
	prev = 1;
	for (double s = 1e-5; s < 0.05; s *= 1.25) {
		c = grade_confidence(&shipped, &in, 0.01, s);
		if (!(c <= prev))
			fail_msg("density stderr %g: confidence %.17g rose from %.17g", s, c, prev);
		prev = c;
	}
	assert_true(prev < 0.6);
}

/* The share of n truths drawn around the estimate (ln m and density Gaussian) that get the
 * estimate's grade. A negative density draw is below every bound: clean, as the closed form
 * counts it. */
static double sampled_confidence(const struct grade_inputs *in, double sl, double sd, int n,
				 uint64_t seed)
{
	struct grade_inputs draw = *in;
	struct grade_result r, rd;
	struct rng rng;
	double hits = 0;

	grade_classify(&shipped, in, &r);
	rng_stream(&rng, seed, 0);
	for (int i = 0; i < n; i++) {
		draw.roughness_m = in->roughness_m * exp(sl * rng_gaussian(&rng));
		draw.blemish_density_per_mm2 =
			fmax(0, in->blemish_density_per_mm2 + sd * rng_gaussian(&rng));
		grade_classify(&shipped, &draw, &rd);
		hits += rd.grade == r.grade;
	}
	return hits / n;
}

/* The closed form against sampling where AA's region is not a rectangle: its corner
 * excellent x clean is AAA. */
static void test_confidence_matches_sampling(void **state)
{
	const int n = 40000;
	struct grade_inputs in = pearl();
	struct grade_result r;
	double p, q, tol, p_small, p_large, tol_small, tol_large;

	(void)state;
	/* very-good luster just above excellent, lightly spotted just above clean */
	in.roughness_m = 0.08;
	in.blemish_density_per_mm2 = 0.007;
	grade_classify(&shipped, &in, &r);
	assert_string_equal(shipped.grade[r.grade].name, "AA");
	p = grade_confidence(&shipped, &in, 0.15, 0.004);
	q = sampled_confidence(&in, 0.15, 0.004, n, 6);
	tol = 5 * sqrt(p * (1 - p) / n);
	if (fabs(q - p) > tol)
		fail_msg("closed form %.5f, sampled %.5f (tolerance %.5f)", p, q, tol);
	/* the rectangle luster <= very-good, surface <= lightly-spotted alone would be far off */
	{
		double z_l = log(shipped.luster[1].bound / in.roughness_m) / 0.15;
		double z_s = (shipped.surface[1].bound - in.blemish_density_per_mm2) / 0.004;
		double rect = (1 - 0.5 * erfc(z_l / M_SQRT2)) * (1 - 0.5 * erfc(z_s / M_SQRT2));

		assert_true(rect - p > 10 * tol);
	}
	/* excellent luster, surface just inside lightly-spotted: AA only because the surface is
	 * not clean. A larger luster error makes very-good luster, which keeps AA whatever the
	 * surface, likelier: the chance the grade is right truly rises with it here */
	in.roughness_m = 0.06;
	in.blemish_density_per_mm2 = 0.0051;
	grade_classify(&shipped, &in, &r);
	assert_string_equal(shipped.grade[r.grade].name, "AA");
	p_small = grade_confidence(&shipped, &in, 0.01, 0.001);
	p_large = grade_confidence(&shipped, &in, 0.25, 0.001);
	tol_small = 5 * sqrt(p_small * (1 - p_small) / n);
	tol_large = 5 * sqrt(p_large * (1 - p_large) / n);
	q = sampled_confidence(&in, 0.01, 0.001, n, 7);
	if (fabs(q - p_small) > tol_small)
		fail_msg("sigma 0.01: closed form %.5f, sampled %.5f", p_small, q);
	q = sampled_confidence(&in, 0.25, 0.001, n, 8);
	if (fabs(q - p_large) > tol_large)
		fail_msg("sigma 0.25: closed form %.5f, sampled %.5f", p_large, q);
	assert_true(p_large - p_small > 2 * (tol_small + tol_large));
}

/* ---- files ---- */

static char *tmp_dir;

static int make_dir(void **state)
{
	(void)state;
	tmp_dir = test_make_temp_dir();
	return 0;
}

static int remove_dir(void **state)
{
	(void)state;
	test_remove_temp_dir(tmp_dir);
	return 0;
}

static void write_file(const char *path, const char *text)
{
	FILE *f = fopen(path, "w");

	assert_non_null(f);
	assert_int_equal(fputs(text, f) >= 0, 1);
	assert_int_equal(fclose(f), 0);
}

/* A small valid table in parts, so a case can swap one part. */
#define LUSTER "[luster]\nexcellent = 0.07\ngood = 0.2\npoor = inf\n"
#define SURFACE "[surface]\nclean = 0.005\nspotted = inf\n"
#define COLOURS "[body-colour white]\nchroma = 0, 4\n[overtone rose]\nhue = 320, 45\n"
#define GRADES "[grade A]\nluster = excellent\n[grade B]\n"
#define VALID LUSTER SURFACE COLOURS GRADES

static int load_text(const char *text, struct grade_table *t, char *err, size_t len,
		     char *path, size_t path_len)
{
	snprintf(path, path_len, "%s/grades.ini", tmp_dir);
	write_file(path, text);
	return grade_table_load(path, t, err, len);
}

/* The line marked "<-" must be the one named, with `what` in the message; the table must
 * not change. */
static void expect_error(const char *text, const char *what)
{
	struct grade_table t;
	char err[600] = "", path[512], prefix[600];
	int line = 1, ret;
	const char *mark = strstr(text, "<-");

	assert_non_null(mark);
	for (const char *q = text; q < mark; q++)
		line += *q == '\n';
	memset(&t, 0x5a, sizeof(t));
	ret = load_text(text, &t, err, sizeof(err), path, sizeof(path));
	snprintf(prefix, sizeof(prefix), "%s:%d: ", path, line);
	if (ret != -EINVAL || strncmp(err, prefix, strlen(prefix)) || !strstr(err, what))
		fail_msg("got %d \"%s\"; wanted \"%s...%s...\"", ret, err, prefix, what);
	for (size_t i = 0; i < sizeof(t); i++)
		assert_int_equal(((unsigned char *)&t)[i], 0x5a);
}

static void test_small_table_loads(void **state)
{
	struct grade_table t;
	char err[512] = "", path[512];

	(void)state;
	if (load_text(VALID, &t, err, sizeof(err), path, sizeof(path)))
		fail_msg("%s", err);
	assert_int_equal(t.luster_count, 3);
	assert_int_equal(t.surface_count, 2);
	assert_int_equal(t.grade_count, 2);
	assert_int_equal(t.grade[0].luster_worst, 0);
	assert_int_equal(t.grade[0].surface_worst, -1);
	assert_double_equal(t.size_step_mm, 0.5, 0); /* the default */
	assert_double_equal(t.overtone_min_chroma, 0, 0);
	assert_double_equal(t.body_colour[0].l_min, 0, 0);
	assert_true(isinf(t.body_colour[0].l_max));
	assert_double_equal(t.overtone[0].hue_min_deg, 320, 0);
	assert_double_equal(t.overtone[0].hue_max_deg, 45, 0);
	/* comments after values, ';' comments, case, a BOM, CRLF line ends */
	if (load_text("\xef\xbb\xbf; a table\r\n[Luster]\r\nExcellent = 0.07   # l 0.8\r\n"
		      "poor = INF ; the rest\r\n" SURFACE COLOURS
		      "[grade A]\nluster = excellent\n[grade B]\n",
		      &t, err, sizeof(err), path, sizeof(path)))
		fail_msg("%s", err);
	assert_string_equal(t.luster[0].name, "Excellent");
	assert_double_equal(t.luster[0].bound, 0.07, 0);
	assert_int_equal(t.grade[0].luster_worst, 0);
	/* grades may come before the classes they name; naming the worst class is no
	 * requirement, so the last grade may */
	if (load_text("[grade A]\nluster = good\nsurface = clean\n[grade B]\nluster = poor\n"
		      LUSTER SURFACE COLOURS, &t, err, sizeof(err), path, sizeof(path)))
		fail_msg("%s", err);
	assert_int_equal(t.grade[0].luster_worst, 1);
	assert_int_equal(t.grade[0].surface_worst, 0);
	assert_int_equal(t.grade[1].luster_worst, 2);
}

static void test_shapes_requirement(void **state)
{
	struct grade_table t;
	struct grade_inputs in = pearl();
	struct grade_result r;
	char err[512] = "", path[512];

	(void)state;
	if (load_text(LUSTER SURFACE COLOURS "[size]\nstep_mm = 0.1\n"
		      "[grade AAA]\nluster = excellent\nshapes = round, Near-Round\n"
		      "[grade AA]\nluster = excellent\n[grade B]\n",
		      &t, err, sizeof(err), path, sizeof(path)))
		fail_msg("%s", err);
	assert_int_equal(t.grade[0].shapes, (1u << SHAPE_ROUND) | (1u << SHAPE_NEAR_ROUND));
	for (int s = SHAPE_ROUND; s <= SHAPE_BAROQUE; s++) {
		in.shape = (enum pearl_shape_class)s;
		grade_classify(&t, &in, &r);
		assert_string_equal(t.grade[r.grade].name, s <= SHAPE_NEAR_ROUND ? "AAA" : "AA");
	}
	/* the shape is certain: a shape-decided grade is as sure as its luster and surface */
	in.shape = SHAPE_OVAL;
	assert_true(grade_confidence(&t, &in, 0.01, 1e-4) > 1 - 1e-12);
	/* 0.1 mm steps: 6.3 / 0.1 is 62.999... in binary, still the 6.3 step */
	in.diameter_mm = 6.3;
	grade_classify(&t, &in, &r);
	assert_double_equal(r.size_mm, 6.3, 1e-12);
	in.diameter_mm = 6.2999;
	grade_classify(&t, &in, &r);
	assert_double_equal(r.size_mm, 6.2, 1e-12);
}

static void test_missing_file(void **state)
{
	struct grade_table t;
	char err[512] = "", path[512];

	(void)state;
	snprintf(path, sizeof(path), "%s/absent.ini", tmp_dir);
	assert_int_equal(grade_table_load(path, &t, err, sizeof(err)), -ENOENT);
	assert_non_null(strstr(err, path));
	assert_non_null(strstr(err, "No such file"));
}

static void test_errors_sections(void **state)
{
	(void)state;
	expect_error("[colour]  # <-\n" VALID, "unknown section [colour]");
	expect_error(VALID "[grades AAA] # <-\n", "unknown section [grades AAA]");
	expect_error(VALID "[luster extra] # <-\n", "unknown section [luster extra]");
	expect_error(LUSTER SURFACE COLOURS "[luster] # <-\n" GRADES,
		     "section [luster] appears twice (first at line 1)");
	expect_error(LUSTER SURFACE COLOURS GRADES "[grade b] # <-\n",
		     "section [grade b] appears twice (first at line 14)");
	expect_error(LUSTER SURFACE COLOURS "[body-colour White] # <-\n" GRADES,
		     "section [body-colour White] appears twice");
	expect_error(VALID "[grade] # <-\n", "[grade] needs a name");
	expect_error(VALID "[overtone none] # <-\n", "'other' and 'none' are the names");
	expect_error(VALID "[body-colour other] # <-\n", "'other' and 'none' are the names");
	expect_error(VALID "[grade abcdefghijklmnopqrstuvwxyz0123456789] # <-\n",
		     "longer than 31 characters");
	expect_error("step_mm = 0.5 # <-\n" VALID, "'step_mm' is outside any section");
	expect_error(LUSTER "  clean = 0.1 # <-\n" SURFACE COLOURS GRADES,
		     "may not start with spaces");
	expect_error(LUSTER "fair # <-\n" SURFACE COLOURS GRADES,
		     "not 'key = value', '[section]' or a comment");
}

static void test_errors_keys(void **state)
{
	char text[1024], long_line[400];

	(void)state;
	expect_error("[size]\nstep = 0.5 # <-\n" VALID, "unknown key 'step' in [size]");
	expect_error("[size]\nstep_mm = 0.5\nstep_mm = 1 # <-\n" VALID,
		     "'step_mm' is set twice in [size] (first at line 2)");
	expect_error("[size]\nstep_mm = half # <-\n" VALID, "step_mm = 'half' is not a number");
	expect_error("[size]\nstep_mm = 0 # <-\n" VALID, "step_mm = '0' is not a number");
	expect_error("[overtone]\nchroma = 3 # <-\n" VALID, "unknown key 'chroma' in [overtone]");
	expect_error("[overtone]\nmin_chroma = -1 # <-\n" VALID, "min_chroma = '-1'");
	expect_error("[overtone]\nmin_chroma = 3\nmin_chroma = 4 # <-\n" VALID,
		     "'min_chroma' is set twice");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nlustre = good # <-\n[grade B]\n",
		     "unknown key 'lustre' in [grade A]");
	expect_error(LUSTER SURFACE COLOURS
		     "[grade A]\nluster = good\nluster = poor # <-\n[grade B]\n",
		     "'luster' is set twice in [grade A] (first at line 13)");
	expect_error(LUSTER SURFACE COLOURS
		     "[grade A]\nsurface = clean\nsurface = clean # <-\n[grade B]\n",
		     "'surface' is set twice");
	expect_error(LUSTER SURFACE COLOURS
		     "[grade A]\nshapes = round\nshapes = oval # <-\n[grade B]\n",
		     "'shapes' is set twice");
	expect_error(LUSTER SURFACE "[body-colour white]\nhue = 0, 90\nhue = 0, 80 # <-\n"
		     "[overtone rose]\n" GRADES, "'hue' is set twice in [body-colour white]");
	expect_error(LUSTER SURFACE "[body-colour white]\nsaturation = 0, 4 # <-\n"
		     "[overtone rose]\n" GRADES, "unknown key 'saturation' in [body-colour white]");
	memset(long_line, 'x', sizeof(long_line) - 1);
	long_line[sizeof(long_line) - 1] = '\0';
	snprintf(text, sizeof(text), "[luster]\nexcellent = 0.07\n%s = 1 # <-\n", long_line);
	expect_error(text, "line longer than");
	/* a long comment is fine */
	snprintf(text, sizeof(text), "# %s\n" VALID "[grade C] # <-\n", long_line);
	expect_error(text, "grade C is never given"); /* i.e. the comment was not the error */
}

static void test_errors_numbers(void **state)
{
	(void)state;
	expect_error("[luster]\nexcellent = fast # <-\ngood = 0.2\npoor = inf\n" SURFACE COLOURS
		     GRADES, "excellent = 'fast' is not a roughness m in (0, 10] or inf");
	expect_error("[luster]\nexcellent = 0.07abc # <-\npoor = inf\n" SURFACE COLOURS GRADES,
		     "excellent = '0.07abc'");
	expect_error("[luster]\nexcellent = 0 # <-\npoor = inf\n" SURFACE COLOURS GRADES,
		     "excellent = '0'");
	expect_error("[luster]\nexcellent = nan # <-\npoor = inf\n" SURFACE COLOURS GRADES,
		     "excellent = 'nan'");
	expect_error("[luster]\nexcellent = # <-\npoor = inf\n" SURFACE COLOURS GRADES,
		     "excellent = ''");
	expect_error(LUSTER "[surface]\nclean = -0.001 # <-\nspotted = inf\n" COLOURS GRADES,
		     "clean = '-0.001' is not a density");
	expect_error(LUSTER SURFACE "[body-colour white]\nchroma = 5, 2 # <-\n[overtone rose]\n"
		     GRADES, "chroma = '5, 2' is not MIN, MAX");
	expect_error(LUSTER SURFACE "[body-colour white]\nlightness = a, b # <-\n"
		     "[overtone rose]\n" GRADES, "lightness = 'a, b'");
	expect_error(LUSTER SURFACE "[body-colour white]\nlightness = 40 # <-\n"
		     "[overtone rose]\n" GRADES, "lightness = '40'");
	expect_error(LUSTER SURFACE "[body-colour white]\nlightness = 40, 50, 60 # <-\n"
		     "[overtone rose]\n" GRADES, "lightness = '40, 50, 60'");
	expect_error(LUSTER SURFACE "[body-colour white]\nlightness = inf, inf # <-\n"
		     "[overtone rose]\n" GRADES, "lightness = 'inf, inf'");
	expect_error(LUSTER SURFACE "[body-colour white]\n[overtone rose]\nhue = 10 # <-\n" GRADES,
		     "hue = '10' is not FROM, TO");
	expect_error(LUSTER SURFACE "[body-colour white]\n[overtone rose]\nhue = 0, 400 # <-\n"
		     GRADES, "hue = '0, 400'");
	expect_error(LUSTER SURFACE "[body-colour white]\n[overtone rose]\nhue = 30, 30 # <-\n"
		     GRADES, "two different angles");
}

static void test_errors_classes(void **state)
{
	(void)state;
	expect_error("[luster]\nexcellent = 0.1\ngood = 0.07 # <-\npoor = inf\n" SURFACE COLOURS
		     GRADES, "luster bounds must increase from best to worst: 'good' = 0.07 is "
			     "not above 'excellent' = 0.1");
	expect_error("[luster]\nexcellent = 0.1\ngood = 0.1 # <-\npoor = inf\n" SURFACE COLOURS
		     GRADES, "must increase");
	expect_error(LUSTER "[surface]\nclean = 0.01\nlight = 0.01 # <-\nheavy = inf\n" COLOURS
		     GRADES, "surface bounds must increase from best to worst");
	expect_error("[luster]\nexcellent = 0.1\ngood = inf\npoor = 0.3 # <-\n" SURFACE COLOURS
		     GRADES, "only the last luster class may be inf");
	expect_error("[luster]\nexcellent = 0.1\npoor = 0.3 # <-\n" SURFACE COLOURS GRADES,
		     "the last luster class 'poor' must be inf");
	expect_error(LUSTER "[surface]\nclean = 0.01 # <-\n" COLOURS GRADES,
		     "the only surface class 'clean' must be inf");
	expect_error("[luster]\nexcellent = 0.1\nGood = 0.2\ngood = 0.3 # <-\npoor = inf\n"
		     SURFACE COLOURS GRADES, "'good' is set twice in [luster] (first at line 3)");
	expect_error(LUSTER "[surface] # <-\n" COLOURS GRADES, "[surface] has no classes");
	expect_error(LUSTER COLOURS GRADES "# <-\n", "no [surface] section");
	expect_error(SURFACE COLOURS GRADES "# <-\n", "no [luster] section");
	expect_error(LUSTER SURFACE "[overtone rose]\n" GRADES "# <-\n",
		     "no [body-colour NAME] sections");
	expect_error(LUSTER SURFACE "[body-colour white]\n" GRADES "# <-\n",
		     "no [overtone NAME] sections");
	expect_error("[luster]\na = 1\nb = 2\nc = 3\nd = 4\ne = 5\nf = 6\ng = 7\nh = 8\n"
		     "i = inf # <-\n" SURFACE COLOURS GRADES, "more than 8 luster classes");
}

static void test_errors_grades(void **state)
{
	(void)state;
	expect_error(LUSTER SURFACE COLOURS "# <-\n", "no [grade NAME] sections");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nluster = superb # <-\n[grade B]\n",
		     "grade A: no luster class 'superb' (the classes are excellent, good, poor)");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nsurface = perfect # <-\n[grade B]\n",
		     "grade A: no surface class 'perfect' (the classes are clean, spotted)");
}

static void test_errors_grade_rules(void **state)
{
	char text[2048];
	size_t n;

	(void)state;
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nshapes = round, pear # <-\n[grade B]\n",
		     "shapes: 'pear' is not a shape");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nshapes = round,, oval # <-\n[grade B]\n",
		     "is not a comma-separated list");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nshapes = round, ROUND # <-\n[grade B]\n",
		     "'ROUND' is listed twice");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nluster = excellent\n"
		     "[grade B] # <-\nsurface = clean\n",
		     "the last grade (B) may not have requirements");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nluster = excellent\n"
		     "[grade B] # <-\nshapes = round\n", "the last grade (B)");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\nluster = good\n[grade AA] # <-\n"
		     "luster = excellent\n[grade B]\n",
		     "grade AA is never given: grade A above it takes every pearl it allows");
	expect_error(LUSTER SURFACE COLOURS "[grade A]\n[grade B] # <-\n",
		     "grade B is never given");
	n = (size_t)snprintf(text, sizeof(text), LUSTER SURFACE COLOURS);
	for (int i = 0; i < 8; i++)
		n += (size_t)snprintf(text + n, sizeof(text) - n,
				      "[grade G%d]\nluster = %s\nsurface = %s\n", i,
				      i < 4 ? "excellent" : "good", i % 4 == 0 ? "clean" : "spotted");
	snprintf(text + n, sizeof(text) - n, "[grade X] # <-\n");
	expect_error(text, "more than 8 [grade NAME] sections");
	n = (size_t)snprintf(text, sizeof(text), LUSTER SURFACE "[overtone rose]\n");
	for (int i = 0; i < 12; i++)
		n += (size_t)snprintf(text + n, sizeof(text) - n, "[body-colour c%d]\n", i);
	snprintf(text + n, sizeof(text) - n, "[body-colour c12] # <-\n" GRADES);
	expect_error(text, "more than 12 [body-colour NAME] sections");
}

int main(void)
{
	const struct CMUnitTest shipped_tests[] = {
		cmocka_unit_test(test_shipped_table),
		cmocka_unit_test(test_luster_bounds),
		cmocka_unit_test(test_surface_bounds),
		cmocka_unit_test(test_size_steps),
		cmocka_unit_test(test_grades),
		cmocka_unit_test(test_missing_data_never_grades_up),
		cmocka_unit_test(test_body_colour_presets),
		cmocka_unit_test(test_body_colour_names),
		cmocka_unit_test(test_overtone_hues),
		cmocka_unit_test(test_overtone_of_nacre),
		cmocka_unit_test(test_confidence_on_bound),
		cmocka_unit_test(test_confidence_deep_inside),
		cmocka_unit_test(test_confidence_monotone_in_stderr),
		cmocka_unit_test(test_confidence_matches_sampling),
	};
	const struct CMUnitTest file_tests[] = {
		cmocka_unit_test(test_small_table_loads),
		cmocka_unit_test(test_shapes_requirement),
		cmocka_unit_test(test_missing_file),
		cmocka_unit_test(test_errors_sections),
		cmocka_unit_test(test_errors_keys),
		cmocka_unit_test(test_errors_numbers),
		cmocka_unit_test(test_errors_classes),
		cmocka_unit_test(test_errors_grades),
		cmocka_unit_test(test_errors_grade_rules),
	};
	int failed = cmocka_run_group_tests_name("grade_table", shipped_tests, load_shipped, NULL);

	return failed + cmocka_run_group_tests_name("grade_table_files", file_tests, make_dir,
						    remove_dir);
}
