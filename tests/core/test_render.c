/* The renderer core: the physics each component must show, robustness, determinism, alpha. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "blur_layered.h"
#include "film.h"
#include "nacre.h"
#include "render.h"
#include "render_controls.h"
#include "render_geometry.h"
#include "rng.h"
#include "subsurface_mc.h"
#include "test_util.h"

static struct nacre_tables tables;

static int setup_tables(void **state)
{
	struct nacre n;
	struct nacre_table_spec spec;

	(void)state;
	nacre_default(&n);
	n.periods = 30;
	nacre_table_spec_default(&spec);
	spec.angle_count = 31;
	spec.samples = 4;
	return nacre_tables_build(&n, &spec, &tables);
}

static int teardown_tables(void **state)
{
	(void)state;
	nacre_tables_free(&tables);
	return 0;
}

/* A smooth sphere (no grain, no spots) of size px with one light. */
static void plain_scene(struct render_scene *s, int px, double az_deg, double el_deg)
{
	render_scene_default(s);
	s->pearl.tables = &tables;
	s->camera.width = px;
	s->camera.height = px;
	s->pearl.grain_strength = 0;
	s->pearl.grain_sheen = 0;
	s->pearl.blemish_density_per_mm2 = 0;
	s->lights[0].az_deg = az_deg;
	s->lights[0].el_deg = el_deg;
}

static void render_scene_out(const struct render_scene *s, struct render_output *out)
{
	struct render_context *ctx;

	assert_int_equal(render_prepare(s, &ctx), 0);
	assert_int_equal(render_output_init(out, s), 0);
	assert_int_equal(render_components(ctx, out), 0);
	render_context_free(ctx);
}

static double lum(const struct image *img, int x, int y)
{
	const float *p = image_at(img, x, y);

	return 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
}

static void argmax(const struct image *img, int *bx, int *by)
{
	double best = -1;

	for (int y = 0; y < img->height; y++)
		for (int x = 0; x < img->width; x++)
			if (lum(img, x, y) > best) {
				best = lum(img, x, y);
				*bx = x;
				*by = y;
			}
}

static void test_interference_ignores_light_direction(void **state)
{
	(void)state;
	struct render_scene a, b;
	struct render_output oa, ob;
	size_t bytes = sizeof(float) * 3 * 96 * 96;

	render_scene_default(&a);
	a.pearl.tables = &tables;
	a.camera.width = a.camera.height = 96;
	a.light_count = 2;
	a.lights[1] = a.lights[0];
	b = a;
	a.lights[0].az_deg = 0;
	a.lights[0].el_deg = 10;
	a.lights[1].az_deg = 100;
	a.lights[1].el_deg = 70;
	b.lights[0].az_deg = 250;
	b.lights[0].el_deg = 45;
	b.lights[1].az_deg = 30;
	b.lights[1].el_deg = 150; /* behind the pearl */
	render_scene_out(&a, &oa);
	render_scene_out(&b, &ob);
	assert_memory_equal(oa.component[RENDER_INTERFERENCE].pixels,
			    ob.component[RENDER_INTERFERENCE].pixels, bytes);
	/* while the light-driven components do change */
	assert_memory_not_equal(oa.component[RENDER_DIFFUSE].pixels,
				ob.component[RENDER_DIFFUSE].pixels, bytes);
	render_output_free(&oa);
	render_output_free(&ob);
}

/* Bilinear sample at image coordinates (pixel centres at integer + 0.5). */
static void sample(const struct image *img, double fx, double fy, double rgb[3])
{
	int x0 = (int)floor(fx - 0.5), y0 = (int)floor(fy - 0.5);
	double tx = fx - 0.5 - x0, ty = fy - 0.5 - y0;

	for (int c = 0; c < 3; c++) {
		double a = image_at(img, x0, y0)[c], b = image_at(img, x0 + 1, y0)[c];
		double d = image_at(img, x0, y0 + 1)[c], e = image_at(img, x0 + 1, y0 + 1)[c];

		rgb[c] = (1 - ty) * ((1 - tx) * a + tx * b) + ty * ((1 - tx) * d + tx * e);
	}
}

static void test_interference_concentric(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output o;
	const struct image *img;
	int n = 128;
	double r_px = 0.4 * n, centre_rgb[3], rim_rgb[3];

	plain_scene(&s, n, 30, 50);
	s.mask = RENDER_MASK(RENDER_INTERFERENCE);
	render_scene_out(&s, &o);
	img = &o.component[RENDER_INTERFERENCE];
	/* exact: the pixel grid's 8 symmetries about the centre */
	for (int y = 0; y < n / 2; y++)
		for (int x = 0; x < n / 2; x++) {
			const float *p = image_at(img, x, y);
			const float *q[7] = {
				image_at(img, n - 1 - x, y), image_at(img, x, n - 1 - y),
				image_at(img, n - 1 - x, n - 1 - y), image_at(img, y, x),
				image_at(img, n - 1 - y, x), image_at(img, y, n - 1 - x),
				image_at(img, n - 1 - y, n - 1 - x),
			};

			for (int k = 0; k < 7; k++)
				for (int c = 0; c < 3; c++)
					assert_double_equal(q[k][c], p[c], 1e-7 + 1e-6 * p[c]);
		}
	/* any angle, within the bilinear interpolation's error */
	for (double rf = 0.1; rf < 0.95; rf += 0.2) {
		double ref[3], rgb[3];

		sample(img, n / 2 + rf * r_px, n / 2, ref);
		for (double a = 0.2; a < 2 * M_PI; a += 0.7) {
			sample(img, n / 2 + rf * r_px * cos(a), n / 2 - rf * r_px * sin(a), rgb);
			for (int c = 0; c < 3; c++)
				assert_double_equal(rgb[c], ref[c], 0.02 * ref[c] + 1e-6);
		}
	}
	/* and there are rings: the hue changes from centre to rim */
	sample(img, n / 2, n / 2, centre_rgb);
	sample(img, n / 2 + 0.85 * r_px, n / 2, rim_rgb);
	assert_true(fabs(centre_rgb[0] / centre_rgb[1] - rim_rgb[0] / rim_rgb[1]) > 1e-3 ||
		    fabs(centre_rgb[2] / centre_rgb[1] - rim_rgb[2] / rim_rgb[1]) > 1e-3);
	render_output_free(&o);
}

static void test_highlight_peak_at_mirror_direction(void **state)
{
	(void)state;
	static const double lights[][2] = { { 0, 30 }, { 90, 40 }, { 210, 60 }, { 315, 20 } };
	struct render_controls shiny = { 0.5, 1.0, 0.0 };
	int n = 128, last_x = -1, last_y = -1;

	for (size_t i = 0; i < sizeof(lights) / sizeof(lights[0]); i++) {
		struct render_scene s;
		struct render_output o;
		double az = lights[i][0] * M_PI / 180, el = lights[i][1] * M_PI / 180;
		double r = 0.4 * n * sin(el / 2);
		double ex = n / 2 + r * cos(az) - 0.5, ey = n / 2 - r * sin(az) - 0.5;
		int bx = 0, by = 0;

		plain_scene(&s, n, lights[i][0], lights[i][1]);
		render_controls_apply(&shiny, &s);
		s.mask = RENDER_MASK(RENDER_HIGHLIGHT);
		render_scene_out(&s, &o);
		argmax(&o.component[RENDER_HIGHLIGHT], &bx, &by);
		assert_true(hypot(bx - ex, by - ey) <= 1.5);
		assert_true(bx != last_x || by != last_y); /* it moves with the light */
		last_x = bx;
		last_y = by;
		render_output_free(&o);
	}
}

static void moments(const struct image *img, double cx, double cy, double *mx, double *my,
		    double *m2)
{
	double w = 0, sx = 0, sy = 0, s2 = 0;

	for (int y = 0; y < img->height; y++)
		for (int x = 0; x < img->width; x++) {
			double l = lum(img, x, y);

			w += l;
			sx += l * x;
			sy += l * y;
			s2 += l * ((x - cx) * (x - cx) + (y - cy) * (y - cy));
		}
	*mx = sx / w;
	*my = sy / w;
	*m2 = s2 / w;
}

static void test_blur_wider_than_highlight_and_centred(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output o;
	struct render_controls c = { 0.5, 0.8, 0.0 };
	int n = 128, hx = 0, hy = 0, bx = 0, by = 0;
	double hmx, hmy, h2, bmx, bmy, b2;

	/* light from the camera: the peak at the centre, nothing clipped by the terminator */
	plain_scene(&s, n, 0, 0);
	render_controls_apply(&c, &s);
	render_scene_out(&s, &o);
	argmax(&o.component[RENDER_HIGHLIGHT], &hx, &hy);
	argmax(&o.component[RENDER_BLUR], &bx, &by);
	moments(&o.component[RENDER_HIGHLIGHT], hx, hy, &hmx, &hmy, &h2);
	moments(&o.component[RENDER_BLUR], hx, hy, &bmx, &bmy, &b2);
	assert_true(hypot(bx - hx, by - hy) <= 1.5);
	assert_true(hypot(bmx - hmx, bmy - hmy) <= 1.0);
	assert_true(b2 > 2 * h2);
	render_output_free(&o);

	/* an oblique light: the blur's peak still sits on the highlight's */
	plain_scene(&s, n, 60, 40);
	render_controls_apply(&c, &s);
	render_scene_out(&s, &o);
	argmax(&o.component[RENDER_HIGHLIGHT], &hx, &hy);
	argmax(&o.component[RENDER_BLUR], &bx, &by);
	moments(&o.component[RENDER_HIGHLIGHT], hx, hy, &hmx, &hmy, &h2);
	moments(&o.component[RENDER_BLUR], hx, hy, &bmx, &bmy, &b2);
	assert_true(hypot(bx - hx, by - hy) <= 2.0);
	assert_true(b2 > 2 * h2);
	render_output_free(&o);
}

static void test_no_negative_or_nan(void **state)
{
	(void)state;
	struct rng rng;

	rng_seed(&rng, 42);
	for (int trial = 0; trial < 24; trial++) {
		struct render_scene s;
		struct render_output o;
		struct render_controls c = { rng_uniform(&rng), rng_uniform(&rng),
					     rng_uniform(&rng) };
		int n = 48 + (int)(rng_uniform(&rng) * 24);

		render_scene_default(&s);
		s.pearl.tables = &tables;
		s.camera.width = n;
		s.camera.height = n + trial % 5;
		s.camera.fill = trial % 3 ? 0.3 + 0.7 * rng_uniform(&rng) : 1.0;
		render_controls_apply(&c, &s);
		s.pearl.grain_strength = trial % 2 ? 0.5 * rng_uniform(&rng) : s.pearl.grain_strength;
		s.pearl.blemish_density_per_mm2 = 0.2 * rng_uniform(&rng);
		s.pearl.seed = trial;
		for (int k = 0; k < 3; k++)
			s.pearl.body_rgb[k] = trial == 0 ? 0 : rng_uniform(&rng);
		s.surroundings.kind = RENDER_SURROUNDINGS_GRADIENT;
		s.surroundings.top_rgb[1] = rng_uniform(&rng);
		s.light_count = 1 + (int)(rng_uniform(&rng) * RENDER_MAX_LIGHTS);
		for (int k = 0; k < s.light_count; k++) {
			s.lights[k].az_deg = 360 * rng_uniform(&rng);
			/* include grazing lights exactly at 90° and lights behind */
			s.lights[k].el_deg = k == 0 ? 90.0 : 180 * rng_uniform(&rng);
			s.lights[k].power = 3 * rng_uniform(&rng);
			s.lights[k].spectrum.kind = (enum illuminant_kind)(k % 5);
		}
		render_rotation_axis_angle((double[3]){ 1, 2, 3 }, 360 * rng_uniform(&rng),
					   s.pearl.orientation);
		render_scene_out(&s, &o);
		for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
			for (size_t i = 0; i < (size_t)n * (n + trial % 5) * 3; i++) {
				float v = o.component[j].pixels[i];

				if (!(isfinite(v) && v >= 0))
					fail_msg("trial %d %s[%zu] = %g", trial,
						 render_component_name(j), i, v);
			}
		for (size_t i = 0; i < (size_t)n * (n + trial % 5) * 4; i++) {
			float v = o.composite.pixels[i];

			assert_true(isfinite(v) && v >= 0 && (i % 4 != 3 || v <= 1));
		}
		render_output_free(&o);
	}
}

static void test_mirror_fresnel_weight(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_context *ctx;
	struct render_output o;
	double out[RENDER_COMPONENT_COUNT][3], f0 = pow((1.68 - 1) / (1.68 + 1), 2), prev = 0;
	const double v[3] = { 0, 0, 1 };
	int n = 64;

	plain_scene(&s, n, 0, 30);
	s.mask = RENDER_MASK(RENDER_MIRROR) | RENDER_MASK_COMPOSITE;
	for (int c = 0; c < 3; c++)
		s.surroundings.top_rgb[c] = 0.5;
	assert_int_equal(render_prepare(&s, &ctx), 0);
	render_shade(ctx, (double[3]){ 0, 0, 1 }, v, out);
	for (int c = 0; c < 3; c++)
		assert_double_equal(out[RENDER_MIRROR][c], f0 * 0.5, 1e-6);
	/* toward grazing the weight follows Fresnel (within the cos θ table's interpolation)
	 * and rises monotonically to 1 */
	for (double th = 0; th < 89.95; th += 0.5) {
		double t = th * M_PI / 180, p[3] = { sin(t), 0, cos(t) };
		struct film_rt rt = fresnel_power(1.0, 1.68, t, FILM_POL_UNPOLARISED);

		render_shade(ctx, p, v, out);
		assert_true(out[RENDER_MIRROR][0] >= prev - 1e-7);
		assert_double_equal(out[RENDER_MIRROR][0], 0.5 * rt.R, 2e-3);
		prev = out[RENDER_MIRROR][0];
	}
	render_shade(ctx, (double[3]){ sin(89.9 * M_PI / 180), 0, cos(89.9 * M_PI / 180) }, v, out);
	assert_true(out[RENDER_MIRROR][0] > 0.5 * 0.98);
	render_shade(ctx, (double[3]){ 1, 0, 0 }, v, out);
	assert_double_equal(out[RENDER_MIRROR][0], 0.5, 1e-6);
	/* in the image: the centre pixels, and the rim */
	assert_int_equal(render_output_init(&o, &s), 0);
	assert_int_equal(render_components(ctx, &o), 0);
	assert_double_equal(image_at(&o.component[RENDER_MIRROR], n / 2, n / 2)[0], f0 * 0.5,
			    1e-4);
	assert_true(image_at(&o.component[RENDER_MIRROR], n / 2 + (int)(0.4 * n), n / 2)[0] >
		    0.5 * 0.5);
	render_output_free(&o);
	render_context_free(ctx);
}

/* The integrator: ∫ f(h) dω_h over the hemisphere in polar coordinates about z, midpoint. */
#define NT 400
#define NP 256

/* Directional albedo of a Cook–Torrance lobe with F = 1 (Walter 2007 eq. 20):
 * a(l) = ∫ D(h) G1(l) G1(v) / (4 (n·l)(n·v)) (n·v) dω_v, and with dω_v = 4 (v·h) dω_h,
 * a(l) = ∫ D(h) G1(l) G1(v) (l·h) / (n·l) dω_h over the h whose reflection v has n·v > 0. */
static double lobe_albedo(double m, double theta_l)
{
	double l[3] = { sin(theta_l), 0, cos(theta_l) }, tmax = fmin(M_PI / 2, 10 * m);
	double sum = 0, dt = tmax / NT, dp = 2 * M_PI / NP;

	for (int i = 0; i < NT; i++) {
		double t = (i + 0.5) * dt;

		for (int j = 0; j < NP; j++) {
			double p = (j + 0.5) * dp;
			double h[3] = { sin(t) * cos(p), sin(t) * sin(p), cos(t) };
			double lh = l[0] * h[0] + l[1] * h[1] + l[2] * h[2], vz;

			if (lh <= 0)
				continue;
			vz = 2 * lh * h[2] - l[2];
			if (vz <= 0)
				continue;
			sum += render_beckmann_d(h[2], m) * render_beckmann_g1(l[2], m) *
			       render_beckmann_g1(vz, m) * lh / l[2] * sin(t) * dt * dp;
		}
	}
	return sum;
}

static void test_white_furnace(void **state)
{
	(void)state;
	static const double ms[] = { 0.05, 0.1, 0.2, 0.35, 0.8, 1.5 };
	static const double thetas_deg[] = { 0, 30, 60, 80, 88 };

	/* (a) every lobe the highlight and blur use returns at most what falls on it, and D is
	 * normalised (∫ D cos δ dω = 1: the integrator itself is right) */
	for (size_t i = 0; i < sizeof(ms) / sizeof(ms[0]); i++) {
		double norm = 0, tmax = fmin(M_PI / 2, 10 * ms[i]), dt = tmax / 4000;

		for (int k = 0; k < 4000; k++) {
			double t = (k + 0.5) * dt;

			norm += render_beckmann_d(cos(t), ms[i]) * cos(t) * sin(t) * 2 * M_PI * dt;
		}
		assert_double_equal(norm, 1.0, 2e-3);
		for (size_t j = 0; j < sizeof(thetas_deg) / sizeof(thetas_deg[0]); j++) {
			double a = lobe_albedo(ms[i], thetas_deg[j] * M_PI / 180);

			if (!(a <= 1.005 && a > 0.2))
				fail_msg("m %g theta %g: albedo %g", ms[i], thetas_deg[j], a);
		}
	}

	/* (b) the shading itself: a non-absorbing pearl (albedo 1) whose light-driven weights sum
	 * to 1 (diffuse 0.4 + blur 0.3 + highlight 0.3 × its tint ≤ 1), one light of power 1 at
	 * θ_l from the normal: the reflected flux ∫ L(v) cos θ_v dω_v over every view direction
	 * is at most the irradiance P cos θ_l (per channel, relative to the light's white).
	 * Uniform light from many directions is the sum of such lights, so it holds for it too.
	 * The luminous body (interference) and the mirror are driven by the light inside the
	 * pearl and by the enclosure, not locally by l: they are masked off here; the mirror's
	 * weight is Fresnel ≤ 1 (test_mirror_fresnel_weight). */
	for (size_t j = 0; j < sizeof(thetas_deg) / sizeof(thetas_deg[0]); j++) {
		struct render_scene s;
		struct render_context *ctx;
		double th = thetas_deg[j] * M_PI / 180, flux[3] = { 0, 0, 0 }, white[3];
		double dt = (M_PI / 2) / 180, dp = 2 * M_PI / 180;
		double out[RENDER_COMPONENT_COUNT][3];
		const double n[3] = { 0, 0, 1 };

		plain_scene(&s, 16, 0, thetas_deg[j]);
		render_controls_apply(&(struct render_controls){ 0.5, 0.3, 0 }, &s);
		for (int c = 0; c < 3; c++)
			s.pearl.body_rgb[c] = 1;
		s.pearl.diffuse_strength = 0.4;
		s.blur.strength = 0.3;
		s.pearl.highlight_strength = 0.3;
		s.mask = RENDER_MASK(RENDER_DIFFUSE) | RENDER_MASK(RENDER_HIGHLIGHT) |
			 RENDER_MASK(RENDER_BLUR) | RENDER_MASK(RENDER_TEXTURE);
		assert_int_equal(render_prepare(&s, &ctx), 0);
		/* the light's white: diffuse at normal view, times π / 0.4 / cos θ_l */
		render_shade(ctx, n, n, out);
		for (int c = 0; c < 3; c++)
			white[c] = out[RENDER_DIFFUSE][c] * M_PI / 0.4 / fmax(cos(th), 1e-9);
		for (int a = 0; a < 180; a++) {
			double t = (a + 0.5) * dt;

			for (int b = 0; b < 180; b++) {
				double p = (b + 0.5) * dp;
				double v[3] = { sin(t) * cos(p), sin(t) * sin(p), cos(t) };

				render_shade(ctx, n, v, out);
				for (int k = 0; k < RENDER_COMPONENT_COUNT; k++)
					for (int c = 0; c < 3; c++)
						flux[c] += out[k][c] * cos(t) * sin(t) * dt * dp;
			}
		}
		if (thetas_deg[j] < 88)
			for (int c = 0; c < 3; c++)
				if (!(flux[c] <= 1.01 * cos(th) * white[c]))
					fail_msg("theta %g channel %d: out %g > in %g", thetas_deg[j], c,
						 flux[c], cos(th) * white[c]);
		render_context_free(ctx);
	}
}

static void test_seed_determinism(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output a, b, c;
	size_t bytes = sizeof(float) * 3 * 80 * 80;

	render_scene_default(&s);
	s.pearl.tables = &tables;
	s.camera.width = s.camera.height = 80;
	s.pearl.blemish_density_per_mm2 = 0.1;
	s.pearl.grain_strength = 0.1;
	render_scene_out(&s, &a);
	render_scene_out(&s, &b);
	s.pearl.seed = 2;
	render_scene_out(&s, &c);
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		assert_memory_equal(a.component[j].pixels, b.component[j].pixels, bytes);
	assert_memory_equal(a.composite.pixels, b.composite.pixels, bytes / 3 * 4);
	assert_memory_not_equal(a.component[RENDER_TEXTURE].pixels,
				c.component[RENDER_TEXTURE].pixels, bytes);
	render_output_free(&a);
	render_output_free(&b);
	render_output_free(&c);
}

/* The texture is attached to the pearl: turning the pearl 90° about the camera axis under a
 * light from the camera turns the texture image by 90°. */
static void test_texture_turns_with_pearl(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output a, b;
	int n = 64, differ = 0;

	plain_scene(&s, n, 0, 0);
	s.pearl.grain_sheen = 0.05;
	s.pearl.grain_strength = 0.05;
	s.pearl.blemish_density_per_mm2 = 0.1;
	s.mask = RENDER_MASK(RENDER_TEXTURE);
	render_scene_out(&s, &a);
	render_rotation_axis_angle((double[3]){ 0, 0, 1 }, 90, s.pearl.orientation);
	render_scene_out(&s, &b);
	for (int y = 0; y < n; y++)
		for (int x = 0; x < n; x++) {
			/* turned +90° (counter-clockwise as seen), a feature at image (x, y)
			 * moves to (y, n−1−x) */
			const float *p = image_at(&a.component[RENDER_TEXTURE], x, y);
			const float *q = image_at(&b.component[RENDER_TEXTURE], y, n - 1 - x);

			for (int c = 0; c < 3; c++)
				assert_double_equal(q[c], p[c], 1e-4 * (p[c] + 1e-3));
			differ |= p[0] != image_at(&b.component[RENDER_TEXTURE], x, y)[0];
		}
	assert_true(differ);
	render_output_free(&a);
	render_output_free(&b);
}

static void test_alpha_coverage(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output o;
	int n = 100, edge = 0;
	double radius = 0.4 * n;

	plain_scene(&s, n, 20, 40);
	s.pearl.grain_strength = 0.2;
	render_scene_out(&s, &o);
	for (int y = 0; y < n; y++)
		for (int x = 0; x < n; x++) {
			const float *p = image_at(&o.composite, x, y);
			double r = hypot(x + 0.5 - n / 2.0, y + 0.5 - n / 2.0);

			if (r < radius - 0.5 - 1e-3) {
				assert_true(p[3] == 1.0f);
			} else if (r > radius + 0.5 + 1e-3) {
				assert_true(p[3] == 0.0f);
				assert_true(p[0] == 0 && p[1] == 0 && p[2] == 0);
			} else if (r > radius - 0.49 && r < radius + 0.49) {
				assert_true(p[3] > 0 && p[3] < 1);
				edge++;
			}
		}
	assert_true(edge > 100);
	render_output_free(&o);
}

/* The area of the pixel [x0, x0 + 1] × [y0, y0 + 1] inside the circle of radius r about (cx,
 * cy): the clipped chord integrated over x by the midpoint rule (4000 steps). */
static double square_in_circle(double x0, double y0, double cx, double cy, double r)
{
	double area = 0;

	for (int i = 0; i < 4000; i++) {
		double x = x0 + (i + 0.5) / 4000, h = r * r - (x - cx) * (x - cx), lo, hi;

		if (h <= 0)
			continue;
		h = sqrt(h);
		lo = fmax(y0, cy - h);
		hi = fmin(y0 + 1, cy + h);
		area += hi > lo ? (hi - lo) / 4000 : 0;
	}
	return area;
}

/* The outline's coverage where the shape is not drawn by the sphere's closed form (a drop of
 * ratio 1 and no taper: the sphere by the root search and edge_coverage): each pixel's alpha is
 * the share of the pixel inside the circle to 0.4/R at a radius of R px (a straight edge's
 * area: the arc's sagitta over a pixel's diagonal is 2/(8R), the area it leaves about 2/3 of
 * that times √2), wherever the centre sits within a pixel, so it moves continuously with the
 * pearl (a count of 4 × 4 covered sub-rays moves in steps of 1/16, and is 1/32 off on
 * average). */
static void test_outline_coverage_exact(void **state)
{
	(void)state;
	const int n = 128;
	const double offsets[4][2] = { { 0, 0 }, { 0.013, 0 }, { 0.25, 0.17 }, { 0.4711, -0.31 } };
	double r_px = 0.4 * n, worst = 0;

	for (int k = 0; k < 4; k++) {
		struct render_scene s;
		struct render_output o;
		double mm_per_px, cx, cy, sum = 0;

		plain_scene(&s, n, 20, 40);
		s.pearl.shape = RENDER_SHAPE_DROP;
		s.pearl.axis_ratio = 1;
		s.pearl.taper = 0;
		mm_per_px = s.pearl.diameter_mm / 2 / r_px;
		s.pearl.position_mm[0] = offsets[k][0] * mm_per_px;
		s.pearl.position_mm[1] = -offsets[k][1] * mm_per_px;
		cx = n / 2.0 + offsets[k][0];
		cy = n / 2.0 + offsets[k][1];
		render_scene_out(&s, &o);
		for (int y = 0; y < n; y++)
			for (int x = 0; x < n; x++) {
				double a = image_at(&o.composite, x, y)[3];
				double e = square_in_circle(x, y, cx, cy, r_px);

				sum += a;
				worst = fmax(worst, fabs(a - e));
				if (!(fabs(a - e) <= 0.4 / r_px))
					fail_msg("offset %d: pixel (%d, %d) alpha %.4f, the circle's %.4f",
						 k, x, y, a, e);
			}
		/* the scale assumed: the disc's area */
		assert_double_equal(sum, M_PI * r_px * r_px, 0.002 * M_PI * r_px * r_px);
		render_output_free(&o);
	}
	print_message("# outline coverage: alpha within %.4f of the pixel's share of the disc\n",
		      worst);
}

/* The outline's crossing in closed form (render_geometry_outline_crossing) against the
 * tangent's: a sphere's orthographic rays leave it at x = a, a pinhole's at the tangent cone's
 * half-angle asin(a / L); a leaning spheroid's crossing is where its ray grazes it. */
static void test_outline_crossing_closed_form(void **state)
{
	struct render_pearl p;
	struct render_geometry g;
	double t, a = 4, L = 120;

	(void)state;
	memset(&p, 0, sizeof(p));
	p.shape = RENDER_SHAPE_SPHERE;
	p.diameter_mm = 2 * a;
	p.axis_ratio = 1;
	render_rotation_axis_angle((double[3]){ 0, 0, 1 }, 0, p.orientation);
	render_geometry_init(&g, &p);
	/* orthographic: the ray through (x, 0.5, 0) along −z, x from 3 to 5 */
	assert_true(render_geometry_outline_crossing(&g, (double[3]){ 3, 0.5, 0 },
						     (double[3]){ 2, 0, 0 }, (double[3]){ 0, 0, -1 },
						     (double[3]){ 0, 0, 0 }, &t));
	assert_double_equal(3 + 2 * t, sqrt(a * a - 0.25), 1e-6);
	/* pinhole at (0, 0, L): direction (u, 0, −L), u from 0 to 10 */
	assert_true(render_geometry_outline_crossing(&g, (double[3]){ 0, 0, L },
						     (double[3]){ 0, 0, 0 }, (double[3]){ 0, 0, -L },
						     (double[3]){ 10, 0, 0 }, &t));
	assert_double_equal(10 * t / L, tan(asin(a / L)), 1e-9);
	/* no crossing within the segment, and shapes it does not take */
	assert_false(render_geometry_outline_crossing(&g, (double[3]){ 5, 0, 0 },
						      (double[3]){ 1, 0, 0 }, (double[3]){ 0, 0, -1 },
						      (double[3]){ 0, 0, 0 }, &t));
	p.shape = RENDER_SHAPE_DROP;
	p.taper = 0.2;
	render_geometry_init(&g, &p);
	assert_false(render_geometry_outline_crossing(&g, (double[3]){ 3, 0.5, 0 },
						      (double[3]){ 2, 0, 0 }, (double[3]){ 0, 0, -1 },
						      (double[3]){ 0, 0, 0 }, &t));
	/* a prolate spheroid leaning 50°: at the crossing the ray grazes it (hit just inside,
	 * miss just outside) */
	p.shape = RENDER_SHAPE_OVAL;
	p.taper = 0;
	p.axis_ratio = 1.3;
	render_rotation_axis_angle((double[3]){ 1, 0.4, 0 }, 50, p.orientation);
	render_geometry_init(&g, &p);
	for (int k = 0; k < 4; k++) {
		double y0 = -3 + 2 * k, x;
		float q[3], d[3] = { 0, 0, -1 };

		assert_true(render_geometry_outline_crossing(&g, (double[3]){ 0, y0, 0 },
							     (double[3]){ 7, 0, 0 },
							     (double[3]){ 0, 0, -1 },
							     (double[3]){ 0, 0, 0 }, &t));
		x = 7 * t;
		q[0] = (float)(x - 1e-3);
		q[1] = (float)y0;
		q[2] = 0;
		assert_true(render_geometry_covers(&g, q, d));
		q[0] = (float)(x + 1e-3);
		assert_false(render_geometry_covers(&g, q, d));
	}
}

/* The share of pixel (px, py) inside the ellipse X·B X ≤ 1 (mm about the centre (cx, cy) mm,
 * orthographic pixels of mm_per_px, row 0 at the top, the image h px high, w wide): the
 * chord's length within the pixel's rows, integrated over 4000 columns. */
static double pixel_in_ellipse(int px, int py, int w, int h, double mm_per_px, double cx,
			       double cy, const double B[2][2])
{
	const int cols = 4000;
	double y_lo = (0.5 * h - py - 1) * mm_per_px - cy, y_hi = (0.5 * h - py) * mm_per_px - cy;
	double sum = 0;

	for (int k = 0; k < cols; k++) {
		double X = (px + (k + 0.5) / cols - 0.5 * w) * mm_per_px - cx;
		/* B11 Y² + 2 B01 X Y + B00 X² − 1 ≤ 0 */
		double qa = B[1][1], qb = B[0][1] * X, qc = B[0][0] * X * X - 1, disc = qb * qb - qa * qc;
		double lo, hi;

		if (disc <= 0)
			continue;
		lo = (-qb - sqrt(disc)) / qa;
		hi = (-qb + sqrt(disc)) / qa;
		lo = fmax(lo, y_lo);
		hi = fmin(hi, y_hi);
		if (hi > lo)
			sum += (hi - lo) / mm_per_px;
	}
	return sum / cols;
}

/* The renderer's outline by the closed form: a sphere under the pinhole camera against the
 * same surface as an untapered drop (bisection, exact on a sphere's surface), alike to the
 * bisection's resolution; a leaning spheroid under the orthographic camera against the exact
 * share of each pixel inside its silhouette's ellipse (the Schur complement of its quadric
 * in the view's axis), within the straight edge's 0.4 / ρ (ρ the least radius of curvature,
 * px; test_outline_coverage_exact's bound). */
static void test_outline_closed_form_coverage(void **state)
{
	const int n = 96;
	struct render_scene s;
	struct render_output a, b;
	double worst = 0, worst_exact = 0;

	(void)state;
	plain_scene(&s, n, 20, 40);
	/* the pearl's diameter 0.6 of the field at 150 mm */
	s.camera.kind = RENDER_CAMERA_PINHOLE;
	s.camera.position_mm[2] = 150;
	s.camera.focal_length_mm = 50;
	s.camera.sensor_width_mm = 50 * s.pearl.diameter_mm / 0.6 / 150;
	s.pearl.position_mm[0] = 0.37;
	s.pearl.position_mm[1] = -0.21;
	render_scene_out(&s, &a);
	s.pearl.shape = RENDER_SHAPE_DROP;
	s.pearl.axis_ratio = 1;
	s.pearl.taper = 0;
	render_scene_out(&s, &b);
	for (int y = 0; y < n; y++)
		for (int x = 0; x < n; x++) {
			double e = fabs(image_at(&a.composite, x, y)[3] - image_at(&b.composite, x, y)[3]);

			worst = fmax(worst, e);
			if (!(e <= 1e-3))
				fail_msg("pinhole sphere: pixel (%d, %d) alpha %.5f by the closed form, "
					 "%.5f by bisection", x, y, image_at(&a.composite, x, y)[3],
					 image_at(&b.composite, x, y)[3]);
		}
	render_output_free(&a);
	render_output_free(&b);

	plain_scene(&s, n, 20, 40);
	s.pearl.shape = RENDER_SHAPE_OVAL;
	s.pearl.axis_ratio = 1.25;
	s.pearl.position_mm[0] = 0.37;
	s.pearl.position_mm[1] = -0.21;
	render_rotation_axis_angle((double[3]){ 1, 0.3, 0.2 }, 35, s.pearl.orientation);
	render_scene_out(&s, &a);
	{
		double ra = s.pearl.diameter_mm / 2, rc = ra * s.pearl.axis_ratio;
		double mm_per_px = rc / (0.5 * s.camera.fill * n), M[3][3], B[2][2], tr, det, l1, l2;
		double rho_px;

		/* M = R diag(1/a², 1/a², 1/c²) Rᵀ; the outline along z: B = M_xy − M_xz M_zx / M_zz */
		for (int i = 0; i < 3; i++)
			for (int j = 0; j < 3; j++)
				M[i][j] = s.pearl.orientation[i][0] * s.pearl.orientation[j][0] / (ra * ra) +
					  s.pearl.orientation[i][1] * s.pearl.orientation[j][1] / (ra * ra) +
					  s.pearl.orientation[i][2] * s.pearl.orientation[j][2] / (rc * rc);
		for (int i = 0; i < 2; i++)
			for (int j = 0; j < 2; j++)
				B[i][j] = M[i][j] - M[i][2] * M[2][j] / M[2][2];
		/* semi-axes 1/√λ; the least radius of curvature b² / a */
		tr = B[0][0] + B[1][1];
		det = B[0][0] * B[1][1] - B[0][1] * B[1][0];
		l1 = 0.5 * (tr + sqrt(tr * tr - 4 * det));
		l2 = 0.5 * (tr - sqrt(tr * tr - 4 * det));
		rho_px = (1 / l1) / (1 / sqrt(l2)) / mm_per_px;
		for (int y = 0; y < n; y++)
			for (int x = 0; x < n; x++) {
				double al = image_at(&a.composite, x, y)[3];
				double ex = pixel_in_ellipse(x, y, n, n, mm_per_px, s.pearl.position_mm[0],
							     s.pearl.position_mm[1], B);

				worst_exact = fmax(worst_exact, fabs(al - ex));
				if (!(fabs(al - ex) <= 0.4 / rho_px))
					fail_msg("orthographic spheroid: pixel (%d, %d) alpha %.5f, the "
						 "ellipse's %.5f (limit %.5f)", x, y, al, ex,
						 0.4 / rho_px);
			}
	}
	render_output_free(&a);
	print_message("# outline by the closed form: within %.5f of bisection (sphere), %.5f of "
		      "the exact share (spheroid)\n", worst, worst_exact);
}

static void test_prepare_rejects(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_context *ctx;

	render_scene_default(&s);
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL); /* no tables */
	assert_null(ctx);
	s.pearl.tables = &tables;
	s.blur.model = RENDER_BLUR_MONTE_CARLO_TABLE;
	assert_int_equal(render_prepare(&s, &ctx), -EOPNOTSUPP);
	render_blur_default(&s.blur);
	s.pearl.roughness_m = 0;
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.pearl.roughness_m = 0.1;
	s.light_count = RENDER_MAX_LIGHTS + 1;
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.light_count = 1;
	s.pearl.orientation[0][1] = 0.5;
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.pearl.orientation[0][1] = 0;
	assert_int_equal(render_prepare(&s, &ctx), 0);
	render_context_free(ctx);
}

/* Alpha summed along the row and the column through pixel (cx, cy): the silhouette's width
 * and height in pixels. */
static void extent(const struct image *a, int cx, int cy, double *w, double *h)
{
	*w = 0;
	*h = 0;
	for (int x = 0; x < a->width; x++)
		*w += image_at(a, x, cy)[3];
	for (int y = 0; y < a->height; y++)
		*h += image_at(a, cx, y)[3];
}

static void shape_scene(struct render_scene *s, int n, enum render_shape shape, double ratio)
{
	plain_scene(s, n, 20, 40);
	s->pearl.shape = shape;
	s->pearl.axis_ratio = ratio;
	s->mask = RENDER_MASK_ALL;
}

static void test_spheroid_silhouette_ratio(void **state)
{
	(void)state;
	static const double ratios[] = { 1.5, 1.2, 0.6, 0.8 };
	int n = 160;

	for (size_t i = 0; i < sizeof(ratios) / sizeof(ratios[0]); i++) {
		struct render_scene s;
		struct render_output o;
		double w, h;

		shape_scene(&s, n, ratios[i] > 1 ? RENDER_SHAPE_OVAL : RENDER_SHAPE_BUTTON,
			    ratios[i]);
		/* the axis (pearl z) turned onto the image's y */
		render_rotation_axis_angle((double[3]){ 1, 0, 0 }, 90, s.pearl.orientation);
		render_scene_out(&s, &o);
		extent(&o.composite, n / 2, n / 2, &w, &h);
		if (!(fabs(h - ratios[i] * w) <= 1.0))
			fail_msg("ratio %g: %g x %g", ratios[i], w, h);
		render_output_free(&o);
	}
}

static void test_oval_orientation_turns_silhouette(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output a, b, c;
	double r1[3][3], r2[3][3], wa, ha, wb, hb, wc, hc;
	int n = 128;

	shape_scene(&s, n, RENDER_SHAPE_OVAL, 1.4);
	render_scene_out(&s, &a); /* the axis toward the camera: a circle */
	render_rotation_axis_angle((double[3]){ 1, 0, 0 }, 90, r1);
	memcpy(s.pearl.orientation, r1, sizeof(r1));
	render_scene_out(&s, &b); /* the axis along y */
	render_rotation_axis_angle((double[3]){ 0, 0, 1 }, 90, r2);
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++) {
			s.pearl.orientation[i][j] = 0;
			for (int k = 0; k < 3; k++)
				s.pearl.orientation[i][j] += r2[i][k] * r1[k][j];
		}
	render_scene_out(&s, &c); /* then turned 90° about the camera axis: along x */
	extent(&a.composite, n / 2, n / 2, &wa, &ha);
	extent(&b.composite, n / 2, n / 2, &wb, &hb);
	extent(&c.composite, n / 2, n / 2, &wc, &hc);
	assert_true(fabs(wa - ha) <= 0.5);
	assert_true(hb > 1.3 * wb);
	assert_true(fabs(wc - hb) <= 0.5 && fabs(hc - wb) <= 0.5);
	render_output_free(&a);
	render_output_free(&b);
	render_output_free(&c);
}

static void test_baroque_zero_amplitude_is_sphere(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output a, b, c;
	int n = 96;
	size_t bytes = sizeof(float) * 3 * n * n;

	render_scene_default(&s);
	s.pearl.tables = &tables;
	s.camera.width = s.camera.height = n;
	s.pearl.blemish_density_per_mm2 = 0.1;
	render_rotation_axis_angle((double[3]){ 1, 1, 0 }, 40, s.pearl.orientation);
	render_scene_out(&s, &a);
	s.pearl.shape = RENDER_SHAPE_BAROQUE;
	s.pearl.relief_seed = 7;
	render_scene_out(&s, &b);
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		assert_memory_equal(a.component[j].pixels, b.component[j].pixels, bytes);
	assert_memory_equal(a.composite.pixels, b.composite.pixels, bytes / 3 * 4);
	/* a vanishing relief, through the marching path, converges on the same image */
	s.pearl.relief_amplitude = 1e-7;
	render_scene_out(&s, &c);
	for (int y = 0; y < n; y++)
		for (int x = 0; x < n; x++) {
			double r = hypot(x + 0.5 - n / 2.0, y + 0.5 - n / 2.0);

			if (r < 0.4 * n - 1.5)
				for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
					for (int k = 0; k < 3; k++) {
						float p = image_at(&a.component[j], x, y)[k];
						float q = image_at(&c.component[j], x, y)[k];

						if (!(fabs(p - q) <= 2e-3 * p + 1e-5))
							fail_msg("%s (%d, %d): %g %g",
								 render_component_name(j), x, y, p,
								 q);
					}
			assert_double_equal(image_at(&c.composite, x, y)[3],
					    image_at(&a.composite, x, y)[3], 0.13);
		}
	render_output_free(&a);
	render_output_free(&b);
	render_output_free(&c);
}

/* Every shape, many orientations: the normals of the hits of an orthographic ray grid are unit
 * and face the camera; hits and coverage agree. */
static void test_shape_normals(void **state)
{
	(void)state;
	struct rng rng;

	rng_seed(&rng, 5);
	for (int trial = 0; trial < 20; trial++) {
		struct render_scene s;
		struct render_geometry g;
		int shape = trial % 5, hits = 0;

		render_scene_default(&s);
		s.pearl.shape = (enum render_shape)shape;
		s.pearl.axis_ratio = shape == RENDER_SHAPE_OVAL ? 1 + 1.5 * rng_uniform(&rng) :
				     shape == RENDER_SHAPE_BUTTON ? 0.4 + 0.5 * rng_uniform(&rng) :
				     0.7 + 0.6 * rng_uniform(&rng);
		s.pearl.taper = 0.6 * rng_uniform(&rng) - 0.3;
		s.pearl.relief_amplitude = 0.25 * rng_uniform(&rng);
		s.pearl.relief_seed = trial;
		render_rotation_axis_angle((double[3]){ rng_uniform(&rng) - 0.5,
							rng_uniform(&rng) - 0.5, 1 },
					   360 * rng_uniform(&rng), s.pearl.orientation);
		assert_int_equal(render_geometry_check(&s.pearl), 0);
		render_geometry_init(&g, &s.pearl);
		for (int iy = 0; iy < 120; iy++)
			for (int ix = 0; ix < 120; ix++) {
				float q[3] = { (ix + 0.5f) / 60 - 1, (iy + 0.5f) / 60 - 1, 0 };
				float d[3] = { 0, 0, -1 };
				struct render_hit h;
				int hit, cov;

				for (int k = 0; k < 2; k++)
					q[k] *= g.r_max_mm * 1.05f;
				hit = render_geometry_hit(&g, q, d, &h);
				cov = render_geometry_covers(&g, q, d);
				assert_int_equal(hit, cov);
				if (!hit)
					continue;
				hits++;
				assert_double_equal(h.normal[0] * h.normal[0] +
						    h.normal[1] * h.normal[1] +
						    h.normal[2] * h.normal[2], 1.0, 1e-4);
				if (!(h.normal[2] > -1e-3))
					fail_msg("shape %d trial %d: n_z %g at (%g, %g)", shape,
						 trial, h.normal[2], q[0], q[1]);
				/* the hit is on the ray */
				assert_double_equal(h.pos_mm[0], q[0], 1e-4);
				assert_double_equal(h.pos_mm[1], q[1], 1e-4);
			}
		assert_true(hits > 120 * 120 / 8);
	}
}

static void assert_sane(const struct render_output *o, int w, int h, const char *what)
{
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		for (size_t i = 0; i < (size_t)w * h * 3; i++) {
			float v = o->component[j].pixels[i];

			if (!(isfinite(v) && v >= 0))
				fail_msg("%s %s[%zu] = %g", what, render_component_name(j), i, v);
		}
	for (size_t i = 0; i < (size_t)w * h * 4; i++) {
		float v = o->composite.pixels[i];

		if (!(isfinite(v) && v >= 0 && (i % 4 != 3 || v <= 1)))
			fail_msg("%s composite[%zu] = %g", what, i, v);
	}
}

static void test_shapes_no_negative_or_nan(void **state)
{
	(void)state;
	struct rng rng;

	rng_seed(&rng, 9);
	for (int trial = 0; trial < 20; trial++) {
		struct render_scene s;
		struct render_output o;
		int n = 40 + trial, shape = trial % 5;
		char what[32];

		render_scene_default(&s);
		s.pearl.tables = &tables;
		s.camera.width = n;
		s.camera.height = n + 3;
		s.pearl.shape = (enum render_shape)shape;
		s.pearl.axis_ratio = shape == RENDER_SHAPE_OVAL ? 2.5 :
				     shape == RENDER_SHAPE_BUTTON ? 0.35 : 1.2;
		s.pearl.taper = 0.3;
		s.pearl.relief_amplitude = 0.25;
		s.pearl.grain_strength = 0.3;
		s.pearl.blemish_density_per_mm2 = 0.1;
		s.pearl.position_mm[0] = 2 * rng_uniform(&rng) - 1;
		if (trial % 2) {
			s.camera.kind = RENDER_CAMERA_PINHOLE;
			s.camera.position_mm[0] = 30;
			s.camera.position_mm[2] = 40;
			s.camera.sensor_width_mm = 10;
		}
		render_rotation_axis_angle((double[3]){ 1, 2, 3 }, 360 * rng_uniform(&rng),
					   s.pearl.orientation);
		s.light_count = 4;
		for (int k = 0; k < 4; k++) {
			s.lights[k] = s.lights[0];
			s.lights[k].az_deg = 90 * k;
			s.lights[k].el_deg = k == 0 ? 90 : k == 1 ? 120 : 89.99;
		}
		s.lights[3].kind = RENDER_LIGHT_DISC;
		s.lights[3].position_mm[0] = 60;
		s.lights[3].position_mm[2] = -1;
		s.lights[3].radius_mm = 3;
		s.lights[3].power = 2500;
		render_scene_out(&s, &o);
		snprintf(what, sizeof(what), "shape %d trial %d", shape, trial);
		assert_sane(&o, n, n + 3, what);
		render_output_free(&o);
	}
}

/* A pinhole camera far away with a narrow field sees what the orthographic camera sees. */
static void test_pinhole_far_equals_orthographic(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output a, b;
	int n = 96, shapes[] = { RENDER_SHAPE_SPHERE, RENDER_SHAPE_OVAL };

	for (int t = 0; t < 2; t++) {
		render_scene_default(&s);
		s.pearl.tables = &tables;
		s.camera.width = s.camera.height = n;
		s.pearl.blemish_density_per_mm2 = 0.1;
		s.pearl.shape = (enum render_shape)shapes[t];
		s.pearl.axis_ratio = t ? 1.3 : 1;
		render_rotation_axis_angle((double[3]){ 1, 0.3, 0 }, 70, s.pearl.orientation);
		s.surroundings.kind = RENDER_SURROUNDINGS_GRADIENT;
		s.surroundings.top_rgb[0] = 0.4;
		s.light_count = 2;
		s.lights[1] = s.lights[0];
		s.lights[1].az_deg = 200;
		s.lights[1].el_deg = 60;
		render_scene_out(&s, &a);
		/* 1 km away (at 10 m perspective still moves the blemishes' steep edges by a few
		 * per cent); the field spans the pearl's bounding diameter / fill */
		s.camera.kind = RENDER_CAMERA_PINHOLE;
		s.camera.position_mm[2] = 1e6;
		s.camera.focal_length_mm = 1e5;
		s.camera.sensor_width_mm = 1e5 * (s.pearl.diameter_mm * (t ? 1.3 : 1) / 0.8) / 1e6;
		render_scene_out(&s, &b);
		for (int y = 0; y < n; y++)
			for (int x = 0; x < n; x++) {
				float al = image_at(&a.composite, x, y)[3];

				assert_double_equal(image_at(&b.composite, x, y)[3], al, 0.13);
				if (al < 1 || image_at(&b.composite, x, y)[3] < 1)
					continue;
				for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
					for (int k = 0; k < 3; k++) {
						float p = image_at(&a.component[j], x, y)[k];
						float q = image_at(&b.component[j], x, y)[k];

						if (!(fabs(p - q) <= 1e-2 * p + 1e-4))
							fail_msg("%d %s (%d, %d): %g %g", t,
								 render_component_name(j), x, y, p,
								 q);
					}
			}
		render_output_free(&a);
		render_output_free(&b);
	}
}

/* A disc LED's highlight sits at the mirror reflection of its centre and is wider than a
 * point light's there. */
static void test_disc_light_highlight(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output a, b;
	struct render_controls shiny = { 0.5, 1.0, 0.0 };
	const double led[3] = { 30, 25, 60 };
	int n = 160, ax = 0, ay = 0, bx = 0, by = 0, ex = 0, ey = 0;
	double best = -2, amx, amy, a2, bmx, bmy, b2, radius_px = 0.4 * n, rmm = 4;

	plain_scene(&s, n, 0, 0);
	render_controls_apply(&shiny, &s);
	s.mask = RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK_COMPOSITE;
	s.lights[0].kind = RENDER_LIGHT_DISC;
	memcpy(s.lights[0].position_mm, led, sizeof(led));
	s.lights[0].power = 5000;
	s.lights[0].radius_mm = 0;
	render_scene_out(&s, &a);
	s.lights[0].radius_mm = 8;
	render_scene_out(&s, &b);
	/* the mirror point: the pixel whose normal best bisects v and the LED's direction */
	for (int y = 0; y < n; y++)
		for (int x = 0; x < n; x++) {
			double u = (x + 0.5 - n / 2.0) / radius_px, v = (n / 2.0 - y - 0.5) / radius_px;
			double nn[3] = { u, v, sqrt(fmax(0, 1 - u * u - v * v)) }, l[3], h[3], hl, d;

			if (u * u + v * v >= 1)
				continue;
			for (int k = 0; k < 3; k++)
				l[k] = led[k] - rmm * nn[k];
			d = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);
			h[0] = l[0] / d;
			h[1] = l[1] / d;
			h[2] = l[2] / d + 1;
			hl = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
			d = (nn[0] * h[0] + nn[1] * h[1] + nn[2] * h[2]) / hl;
			if (d > best) {
				best = d;
				ex = x;
				ey = y;
			}
		}
	argmax(&a.component[RENDER_HIGHLIGHT], &ax, &ay);
	argmax(&b.component[RENDER_HIGHLIGHT], &bx, &by);
	assert_true(hypot(ax - ex, ay - ey) <= 1.5);
	assert_true(hypot(bx - ex, by - ey) <= 1.5);
	moments(&a.component[RENDER_HIGHLIGHT], ex, ey, &amx, &amy, &a2);
	moments(&b.component[RENDER_HIGHLIGHT], ex, ey, &bmx, &bmy, &b2);
	assert_true(b2 > 1.5 * a2);
	/* and the lobe stays normalised: about the same flux, a lower peak */
	assert_true(lum(&b.component[RENDER_HIGHLIGHT], bx, by) <
		    0.8 * lum(&a.component[RENDER_HIGHLIGHT], ax, ay));
	render_output_free(&a);
	render_output_free(&b);
}

static void test_environment_image(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output a, b, c;
	struct image env;
	int n = 96, ew = 64, eh = 32;
	double radius_px = 0.4 * n;

	plain_scene(&s, n, 30, 40);
	s.mask = RENDER_MASK(RENDER_MIRROR) | RENDER_MASK_COMPOSITE;
	for (int k = 0; k < 3; k++)
		s.surroundings.top_rgb[k] = 0.3 + 0.1 * k;
	render_scene_out(&s, &a);
	/* a constant image is the uniform enclosure */
	assert_int_equal(image_init(&env, ew, eh, 3), 0);
	for (int i = 0; i < ew * eh; i++)
		for (int k = 0; k < 3; k++)
			env.pixels[3 * i + k] = (float)(0.3 + 0.1 * k);
	s.surroundings.kind = RENDER_SURROUNDINGS_IMAGE;
	s.surroundings.image = &env;
	render_scene_out(&s, &b);
	for (size_t i = 0; i < (size_t)n * n * 3; i++)
		assert_double_equal(b.component[RENDER_MIRROR].pixels[i],
				    a.component[RENDER_MIRROR].pixels[i], 1e-6);
	/* bright only in the upper hemisphere (rows of polar angle < 90°): only the upper
	 * half of the pearl mirrors it (r_y = 2 n_z n_y has the sign of n_y) */
	for (int y = 0; y < eh; y++)
		for (int i = 0; i < ew; i++)
			for (int k = 0; k < 3; k++)
				image_at(&env, i, y)[k] = y < eh / 2 ? 1.0f : 0.0f;
	render_scene_out(&s, &c);
	for (int y = 0; y < n; y++)
		for (int x = 0; x < n; x++) {
			double u = (x + 0.5 - n / 2.0) / radius_px, v = (n / 2.0 - y - 0.5) / radius_px;
			double nz = sqrt(fmax(0, 1 - u * u - v * v)), ry = 2 * nz * v;
			float m = image_at(&c.component[RENDER_MIRROR], x, y)[0];

			if (u * u + v * v > 0.95)
				continue;
			if (ry < -0.1)
				assert_true(m == 0);
			else if (ry > 0.1)
				assert_true(m > 0.03);
		}
	render_output_free(&a);
	render_output_free(&b);
	render_output_free(&c);
	image_free(&env);
}

/* Dense spots (the z-sorted band search), grain, a disc light, every shape path: the same bytes
 * on one thread and on every thread. */
/* A disc light of radius 2 mm at (30, 0, 30) mm, power 1000, otherwise base. */
static void disc_light_like(struct render_light *l, const struct render_light *base)
{
	*l = *base;
	l->kind = RENDER_LIGHT_DISC;
	l->position_mm[0] = 30;
	l->position_mm[2] = 30;
	l->radius_mm = 2;
	l->power = 1000;
}

static void test_threads_same_bytes(void **state)
{
	(void)state;
	static const enum render_shape shapes[] = { RENDER_SHAPE_SPHERE, RENDER_SHAPE_DROP,
						    RENDER_SHAPE_BAROQUE };
	int threads = omp_get_max_threads(), n = 72;

	for (size_t i = 0; i < sizeof(shapes) / sizeof(shapes[0]); i++) {
		struct render_scene s;
		struct render_output a, b;

		render_scene_default(&s);
		s.pearl.tables = &tables;
		s.camera.width = s.camera.height = n;
		s.pearl.shape = shapes[i];
		s.pearl.axis_ratio = 1.2;
		s.pearl.taper = 0.2;
		s.pearl.relief_amplitude = 0.2;
		s.pearl.blemish_density_per_mm2 = 8;
		s.pearl.grain_strength = 0.3;
		s.light_count = 2;
		disc_light_like(&s.lights[1], &s.lights[0]);
		omp_set_num_threads(1);
		render_scene_out(&s, &a);
		omp_set_num_threads(threads > 1 ? threads : 2);
		render_scene_out(&s, &b);
		omp_set_num_threads(threads);
		for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
			assert_memory_equal(a.component[j].pixels, b.component[j].pixels,
					    sizeof(float) * 3 * n * n);
		assert_memory_equal(a.composite.pixels, b.composite.pixels, sizeof(float) * 4 * n * n);
		render_output_free(&a);
		render_output_free(&b);
	}
}

static void test_prepare_rejects_new(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_context *ctx;

	render_scene_default(&s);
	s.pearl.tables = &tables;
	s.pearl.shape = RENDER_SHAPE_OVAL; /* axis_ratio 1 is not an oval */
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.pearl.axis_ratio = 1.2;
	assert_int_equal(render_prepare(&s, &ctx), 0);
	render_context_free(ctx);
	s.pearl.shape = RENDER_SHAPE_BUTTON;
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.pearl.shape = RENDER_SHAPE_DROP;
	s.pearl.taper = 0.5;
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.pearl.shape = RENDER_SHAPE_BAROQUE;
	s.pearl.relief_amplitude = 0.3;
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.pearl.shape = RENDER_SHAPE_SPHERE;
	s.camera.kind = RENDER_CAMERA_PINHOLE;
	s.camera.position_mm[2] = 3; /* inside the pearl */
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.camera.position_mm[2] = 100;
	s.camera.up[0] = 0;
	s.camera.up[1] = 0;
	s.camera.up[2] = 1; /* up along the view axis */
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.camera.up[1] = 1;
	s.camera.focal_length_mm = 0;
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	render_scene_default(&s);
	s.pearl.tables = &tables;
	s.lights[0].kind = RENDER_LIGHT_DISC; /* at the centre */
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.lights[0].position_mm[2] = 50;
	s.lights[0].radius_mm = -1;
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.lights[0].radius_mm = 1;
	s.surroundings.kind = RENDER_SURROUNDINGS_IMAGE; /* no image */
	assert_int_equal(render_prepare(&s, &ctx), -EINVAL);
	s.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	assert_int_equal(render_prepare(&s, &ctx), 0);
	render_context_free(ctx);
}

/* --- the Monte Carlo blur (issue 4) --- */

/* A small MC table of the test nacre for the surface roughness m. */
static void small_mc_table(double m, uint64_t samples, struct subsurface_mc_table *t)
{
	struct subsurface_mc_params p;

	subsurface_mc_params_default(&p);
	p.nacre = tables.nacre;
	p.periods = 10;
	p.sigma = m / M_SQRT2;
	p.samples = samples;
	assert_int_equal(subsurface_mc_build(&p, t), 0);
}

static double image_sum(const struct image *img)
{
	double s = 0;

	for (int y = 0; y < img->height; y++)
		for (int x = 0; x < img->width; x++)
			s += lum(img, x, y);
	return s;
}

static void test_mc_blur_finite_and_centred(void **state)
{
	(void)state;
	struct render_controls c = { 0.5, 0.8, 0.0 };
	struct subsurface_mc_table mc;
	struct render_scene s;
	struct render_output o;
	const double lights[3][2] = { { 0, 0 }, { 60, 40 }, { 200, 75 } };

	plain_scene(&s, 96, 0, 0);
	render_controls_apply(&c, &s);
	small_mc_table(s.pearl.roughness_m, 20000, &mc);
	for (int i = 0; i < 3; i++) {
		int hx = 0, hy = 0, bx = 0, by = 0;

		plain_scene(&s, 96, lights[i][0], lights[i][1]);
		render_controls_apply(&c, &s);
		s.blur.model = RENDER_BLUR_MONTE_CARLO_TABLE;
		s.blur.mc_table = &mc;
		render_scene_out(&s, &o);
		for (int y = 0; y < 96; y++)
			for (int x = 0; x < 96; x++)
				for (int k = 0; k < 3; k++) {
					float v = image_at(&o.component[RENDER_BLUR], x, y)[k];

					assert_true(isfinite(v) && v >= 0);
				}
		assert_true(image_sum(&o.component[RENDER_BLUR]) > 0);
		if (i < 2) {
			argmax(&o.component[RENDER_HIGHLIGHT], &hx, &hy);
			argmax(&o.component[RENDER_BLUR], &bx, &by);
			assert_true(hypot(bx - hx, by - hy) <= 3.0);
		}
		render_output_free(&o);
	}
	subsurface_mc_table_free(&mc);
}

/* The MC blur and the layered blur fitted to the same table (surface reflection removed)
 * carry about the same energy into the image. */
static void test_mc_blur_energy_matches_fitted_layered(void **state)
{
	(void)state;
	struct render_controls c = { 0.5, 0.6, 0.0 };
	struct subsurface_mc_table mc, sub;
	struct blur_layered_params start;
	struct blur_layered_fit_options opt;
	struct blur_layered_fit_result r;
	struct render_scene s;
	struct render_output o;
	double e_mc, e_layered;
	size_t cells;

	plain_scene(&s, 96, 30, 35);
	render_controls_apply(&c, &s);
	s.pearl.body_rgb[0] = s.pearl.body_rgb[1] = s.pearl.body_rgb[2] = 1.0;
	small_mc_table(s.pearl.roughness_m, 50000, &mc);
	cells = (size_t)mc.params.theta_in_count * mc.params.theta_out_bins *
		mc.params.phi_out_bins;
	sub = mc;
	sub.brdf = malloc(sizeof(double) * cells);
	assert_non_null(sub.brdf);
	assert_int_equal(render_mc_subsurface_brdf(&mc, 8, sub.brdf), 0);
	for (size_t i = 0; i < cells; i++)
		assert_true(sub.brdf[i] >= 0 && sub.brdf[i] <= mc.brdf[i]);
	blur_layered_from_render(&s.blur, s.pearl.roughness_m, &start);
	blur_layered_fit_options_default(&opt);
	opt.max_evaluations = 300;
	assert_int_equal(blur_layered_fit(&sub, &start, &opt, &r), 0);

	s.blur.model = RENDER_BLUR_MONTE_CARLO_TABLE;
	s.blur.mc_table = &mc;
	render_scene_out(&s, &o);
	e_mc = image_sum(&o.component[RENDER_BLUR]);
	render_output_free(&o);
	s.blur.model = RENDER_BLUR_LAYERED;
	s.blur.mc_table = NULL;
	s.blur.growth = r.params.growth;
	s.blur.decay = r.params.decay;
	s.blur.strength = r.params.strength;
	render_scene_out(&s, &o);
	e_layered = image_sum(&o.component[RENDER_BLUR]);
	render_output_free(&o);
	print_message("# blur energy: mc %.4g, fitted layered %.4g (strength %.3f)\n", e_mc,
		      e_layered, r.params.strength);
	assert_true(e_mc > 0.75 * e_layered && e_mc < 1.33 * e_layered);
	free(sub.brdf);
	subsurface_mc_table_free(&mc);
}

/* The hard edge: alpha is 0 or 1; the untinted highlight is grey under a white light. */
static void test_hard_edge_and_untinted_highlight(void **state)
{
	(void)state;
	struct render_scene s;
	struct render_output o;
	int partial = 0;
	double ratio[3] = { -1, -1, -1 };

	plain_scene(&s, 64, 30, 30);
	s.flags = RENDER_FLAG_HARD_EDGE | RENDER_FLAG_UNTINTED_HIGHLIGHT;
	render_scene_out(&s, &o);
	for (int y = 0; y < 64; y++)
		for (int x = 0; x < 64; x++) {
			float a = image_at(&o.composite, x, y)[3];
			const float *h = image_at(&o.component[RENDER_HIGHLIGHT], x, y);

			partial += a > 0 && a < 1;
			/* the light's own colour everywhere: the channel ratios do not vary */
			if (h[1] > 1e-3f)
				for (int c = 0; c < 3; c += 2) {
					if (ratio[c] < 0)
						ratio[c] = h[c] / h[1];
					assert_double_equal(h[c] / h[1], ratio[c], 1e-3 * ratio[c]);
				}
		}
	assert_int_equal(partial, 0);
	render_output_free(&o);
	s.flags = 0;
	render_scene_out(&s, &o);
	for (int y = 0; y < 64; y++)
		for (int x = 0; x < 64; x++) {
			float a = image_at(&o.composite, x, y)[3];

			partial += a > 0 && a < 1;
		}
	assert_true(partial > 0);
	render_output_free(&o);
}

/* --- blemish spots on every shape --- */

/* The renderer's spot profile at squared chord ratio t (render.c blemish_coverage), and its
 * integral ∫₀¹ β dt = 0.49 + 0.51 ∫₀¹ (3u² − 2u³) du = 0.745. */
static double spot_profile(double t)
{
	double u = (1 - t) / 0.51;

	return t <= 0.49 ? 1 : t >= 1 ? 0 : u * u * (3 - 2 * u);
}

#define SPOT_PROFILE_MEAN 0.745

/* A spheroid's surface point r(c) c (pearl frame, mm) and outward unit normal in the direction
 * c (unit), equatorial radius a, polar a k. Returns r(c). */
static double spheroid_at(const double c[3], double a, double k, double x[3], double n[3])
{
	double ia2 = 1 / (a * a), ic2 = 1 / (a * k * a * k), r, len;

	r = 1 / sqrt((c[0] * c[0] + c[1] * c[1]) * ia2 + c[2] * c[2] * ic2);
	for (int j = 0; j < 3; j++)
		x[j] = r * c[j];
	n[0] = x[0] * ia2;
	n[1] = x[1] * ia2;
	n[2] = x[2] * ic2;
	len = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
	for (int j = 0; j < 3; j++)
		n[j] /= len;
	return r;
}

/* One spot (density 1 / (π d²)) of texture seed `seed` on a spheroid of ratio k (1: the
 * sphere), turned so that the outward normal at the spot's centre faces a pinhole camera 100 m
 * away on the z axis and moved so that the centre's surface point is on the optical axis: a
 * 128-pixel window of 0.004 mm a pixel at the spot (37.5 pixels to the sphere's spot radius).
 * A spot scales the diffuse by 1 − β, so β = 1 − diffuse with the spot / without it. Gives the
 * least β of the four pixels about the centre and Σ β × pixel area: the spot's area projected
 * on the plane it faces, mm². */
static void spot_facing_camera(uint64_t seed, enum render_shape shape, double k, double *beta_c,
			       double *area_mm2)
{
	const double D = 1e5, px = 0.004;
	const int n = 128;
	struct render_scene s;
	struct render_output o1, o0;
	double c[3], x[3], nrm[3], w[3], axis[3], a, depth;

	plain_scene(&s, n, 0, 0);
	s.pearl.seed = seed;
	s.pearl.shape = shape;
	s.pearl.axis_ratio = k;
	s.pearl.blemish_density_per_mm2 = 1 / (M_PI * s.pearl.diameter_mm * s.pearl.diameter_mm);
	assert_int_equal(render_blemish_centres(&s.pearl, 1, &c), 1);
	a = s.pearl.diameter_mm / 2;
	spheroid_at(c, a, k, x, nrm);
	/* the normal onto +z: about n × e_z by acos(n_z) */
	axis[0] = nrm[1];
	axis[1] = -nrm[0];
	axis[2] = 0;
	if (hypot(axis[0], axis[1]) > 1e-12)
		render_rotation_axis_angle(axis, acos(nrm[2]) * 180 / M_PI, s.pearl.orientation);
	for (int i = 0; i < 3; i++) {
		w[i] = 0;
		for (int j = 0; j < 3; j++)
			w[i] += s.pearl.orientation[i][j] * x[j];
	}
	s.pearl.position_mm[0] = -w[0];
	s.pearl.position_mm[1] = -w[1];
	depth = D - w[2];
	s.camera.kind = RENDER_CAMERA_PINHOLE;
	s.camera.position_mm[0] = s.camera.position_mm[1] = 0;
	s.camera.position_mm[2] = D;
	s.camera.focal_length_mm = D;
	s.camera.sensor_width_mm = n * px * D / depth; /* px mm a pixel at the spot's depth */
	render_scene_out(&s, &o1);
	s.pearl.blemish_density_per_mm2 = 0;
	render_scene_out(&s, &o0);
	*area_mm2 = 0;
	*beta_c = 1;
	for (int y = 0; y < n; y++)
		for (int xx = 0; xx < n; xx++) {
			double d1 = image_at(&o1.component[RENDER_DIFFUSE], xx, y)[1];
			double d0 = image_at(&o0.component[RENDER_DIFFUSE], xx, y)[1], b;

			assert_true(d0 > 0 && image_at(&o0.composite, xx, y)[3] == 1);
			b = 1 - d1 / d0;
			*area_mm2 += b * px * px;
			if ((xx == n / 2 || xx == n / 2 - 1) && (y == n / 2 || y == n / 2 - 1) &&
			    b < *beta_c)
				*beta_c = b;
		}
	render_output_free(&o1);
	render_output_free(&o0);
}

/* A spot is the patch of the surface about its centre's direction, whatever the shape: on an
 * oval (k 1.3) and a button (k 0.75) a spot facing the camera at a mid latitude (where the
 * surface lies 5–10 % of a off the unit sphere, more than the spot's chord 0.0375: the
 * coverage taken on the point r(u) u / a drew nothing there) is drawn at full coverage, and
 * its area is the sphere's scaled by the area element there. Geometry: the directions within
 * α = radius / a of c map onto the surface with dA = r² / (n·u) dΩ, so the area is
 * (r(c)² / (a² n(c)·c)) A_sphere to first order; over the spot the element and the
 * foreshortening n(u)·n(c) vary as 1 + O(θ²), θ ≤ α = 0.0375, with coefficients of order
 * |k² − 1| < 1 (a quadrature at c_z 0, 0.3, 0.6, 0.9, 1 for both ratios: within 0.11 %, about
 * α² = 0.14 %). The sphere's, A_sphere = π (a · 2 sin(α/2))² × 0.745 (the profile's mean over
 * t, dΩ = π d(chord²)), projected: × (1 − O(chord²/4 = 0.04 %)). The pixel grid samples β at
 * 37.5 pixels to the radius with a C¹ profile: the midpoint sum's error ≈ h²/24 ∫ |∇²β| dA,
 * about 3 of 3300 px² (0.1 %). Tolerance 1 %, several times those together. */
static void test_spot_direction_spheroids(void **state)
{
	(void)state;
	static const struct {
		enum render_shape shape;
		double k;
	} cases[] = { { RENDER_SHAPE_OVAL, 1.3 }, { RENDER_SHAPE_BUTTON, 0.75 } };
	double beta_s, area_s, a = 4, ch = 2 * sin(0.15 / a / 2);
	double area_ref = M_PI * (a * ch) * (a * ch) * SPOT_PROFILE_MEAN;
	uint64_t seed = 1;

	spot_facing_camera(seed, RENDER_SHAPE_SPHERE, 1, &beta_s, &area_s);
	assert_true(beta_s >= 1 - 1e-6);
	if (!(fabs(area_s / area_ref - 1) < 0.01))
		fail_msg("sphere: spot area %g mm², geometry %g", area_s, area_ref);
	for (size_t i = 0; i < sizeof(cases) / sizeof(cases[0]); i++) {
		struct render_pearl p;
		double c[3] = { 0, 0, 0 }, x[3], nrm[3], r, beta, area, want;

		/* the first seed whose one spot lies at a mid latitude, c_z in [0.5, 0.8] */
		p = (struct render_pearl){ .diameter_mm = 8, .blemish_density_per_mm2 =
								      1 / (M_PI * 64) };
		for (seed = 1; seed < 1000; seed++) {
			p.seed = seed;
			assert_int_equal(render_blemish_centres(&p, 1, &c), 1);
			if (fabs(c[2]) >= 0.5 && fabs(c[2]) <= 0.8)
				break;
		}
		assert_true(seed < 1000);
		r = spheroid_at(c, a, cases[i].k, x, nrm);
		assert_true(fabs(r / a - 1) > 2 * ch); /* off the unit sphere by more than a chord */
		spot_facing_camera(seed, cases[i].shape, cases[i].k, &beta, &area);
		if (!(beta >= 1 - 1e-6))
			fail_msg("ratio %g, c_z %.3f: coverage %g at the spot's centre", cases[i].k,
				 c[2], beta);
		want = area_s * r * r / (a * a * (nrm[0] * c[0] + nrm[1] * c[1] + nrm[2] * c[2]));
		if (!(fabs(area / want - 1) < 0.01))
			fail_msg("ratio %g, c_z %.3f: spot area %g mm², geometry %g (sphere's %g)",
				 cases[i].k, c[2], area, want, area_s);
	}
}

/* The sphere's spots as they always were: β at points about a spot's centre is the profile
 * of the squared chord between the pearl-frame point (render_shade's, on the unit sphere) and
 * the centre, over the spot's chord 2 sin(α/2): the formula without a direction. */
static void test_sphere_spot_coverage_unchanged(void **state)
{
	(void)state;
	struct render_scene s, s0;
	struct render_context *ctx, *ctx0;
	double c[3], ch, cw[3], e[3], len;
	int seen_mid = 0;

	plain_scene(&s, 16, 0, 0);
	s.pearl.seed = 5;
	s.pearl.blemish_density_per_mm2 = 1 / (M_PI * 64);
	render_rotation_axis_angle((double[3]){ 0.3, 1, 0.2 }, 35, s.pearl.orientation);
	assert_int_equal(render_blemish_centres(&s.pearl, 1, &c), 1);
	ch = 2 * sin(s.pearl.blemish_radius_mm / 4 / 2);
	/* the centre (world), a tangent across it, and the light and view along it */
	for (int i = 0; i < 3; i++) {
		cw[i] = 0;
		for (int j = 0; j < 3; j++)
			cw[i] += s.pearl.orientation[i][j] * c[j];
	}
	len = hypot(cw[0], cw[1]);
	assert_true(len > 0.1);
	e[0] = -cw[1] / len;
	e[1] = cw[0] / len;
	e[2] = 0;
	s.lights[0].el_deg = acos(cw[2]) * 180 / M_PI;
	s.lights[0].az_deg = atan2(cw[1], cw[0]) * 180 / M_PI;
	s0 = s;
	s0.pearl.blemish_density_per_mm2 = 0;
	assert_int_equal(render_prepare(&s, &ctx), 0);
	assert_int_equal(render_prepare(&s0, &ctx0), 0);
	for (int step = 0; step <= 12; step++) {
		double u[3], o1[RENDER_COMPONENT_COUNT][3], o0[RENDER_COMPONENT_COUNT][3];
		double d2 = 0, want, got, d = ch * step / 10.0;

		len = 0;
		for (int i = 0; i < 3; i++) {
			u[i] = cw[i] + d * e[i];
			len += u[i] * u[i];
		}
		for (int i = 0; i < 3; i++)
			u[i] /= sqrt(len);
		/* the pearl-frame point as the renderer takes it (Rᵀ u in float) */
		for (int j = 0; j < 3; j++) {
			float pj = 0;

			for (int i = 0; i < 3; i++)
				pj += (float)s.pearl.orientation[i][j] * (float)u[i];
			d2 += (pj - c[j]) * (pj - c[j]);
		}
		want = spot_profile(d2 / (ch * ch));
		render_shade(ctx, u, cw, o1);
		render_shade(ctx0, u, cw, o0);
		assert_true(o0[RENDER_DIFFUSE][1] > 0);
		got = 1 - o1[RENDER_DIFFUSE][1] / o0[RENDER_DIFFUSE][1];
		seen_mid += want > 0 && want < 1;
		if (!(fabs(got - want) < 1e-4))
			fail_msg("step %d: t %g, β %g, the formula %g", step, d2 / (ch * ch), got,
				 want);
	}
	render_context_free(ctx);
	render_context_free(ctx0);
	assert_true(seen_mid >= 2);
}

/* The lights' colour cache changes no byte: renders with one (filled, then read, across two
 * nacre tables of different aragonite indices, the untinted highlight, a disc light and more
 * lights' spectra than it has slots, so some are replaced and made again) equal those
 * without. */
static void expect_cache_same_bytes(const struct render_scene *s, struct render_colour_cache *c)
{
	struct render_scene sc = *s;
	struct render_output a, b;
	size_t n = (size_t)s->camera.width * s->camera.height;

	sc.colour_cache = NULL;
	render_scene_out(&sc, &a);
	sc.colour_cache = c;
	render_scene_out(&sc, &b);
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		assert_memory_equal(a.component[j].pixels, b.component[j].pixels,
				    sizeof(float) * 3 * n);
	assert_memory_equal(a.composite.pixels, b.composite.pixels, sizeof(float) * 4 * n);
	render_output_free(&a);
	render_output_free(&b);
}

static void test_colour_cache_same_bytes(void **state)
{
	struct nacre_tables thin;
	struct nacre n;
	struct nacre_table_spec spec;
	struct render_colour_cache *cache;
	struct render_scene s;

	(void)state;
	nacre_default(&n);
	n.periods = 30;
	n.aragonite_nm *= 0.8;
	n.aragonite_index -= 0.05; /* another Fresnel table too */
	nacre_table_spec_default(&spec);
	spec.angle_count = 31;
	spec.samples = 4;
	assert_int_equal(nacre_tables_build(&n, &spec, &thin), 0);
	assert_int_equal(render_colour_cache_new(&cache), 0);
	plain_scene(&s, 24, 30, 30);
	s.light_count = 3;
	s.lights[1] = s.lights[0];
	s.lights[1].az_deg = 200;
	s.lights[1].spectrum.kind = ILLUMINANT_A;
	disc_light_like(&s.lights[2], &s.lights[0]);
	s.lights[2].spectrum = illuminant_narrowband(520, 30);
	for (int round = 0; round < 2; round++) {
		s.pearl.tables = &tables;
		expect_cache_same_bytes(&s, cache);
		s.pearl.tables = &thin;
		expect_cache_same_bytes(&s, cache);
		s.flags = RENDER_FLAG_UNTINTED_HIGHLIGHT;
		expect_cache_same_bytes(&s, cache);
		s.flags = 0;
	}
	/* more spectra than slots, one light each, then the first again (replaced by then) */
	s.light_count = 1;
	s.pearl.tables = &tables;
	for (int k = 0; k <= 40; k++) {
		s.lights[0].spectrum = illuminant_narrowband(400 + 7 * (k % 40), 25);
		expect_cache_same_bytes(&s, cache);
	}
	render_colour_cache_free(cache);
	nacre_tables_free(&thin);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_interference_ignores_light_direction),
		cmocka_unit_test(test_interference_concentric),
		cmocka_unit_test(test_highlight_peak_at_mirror_direction),
		cmocka_unit_test(test_blur_wider_than_highlight_and_centred),
		cmocka_unit_test(test_no_negative_or_nan),
		cmocka_unit_test(test_mirror_fresnel_weight),
		cmocka_unit_test(test_white_furnace),
		cmocka_unit_test(test_seed_determinism),
		cmocka_unit_test(test_texture_turns_with_pearl),
		cmocka_unit_test(test_alpha_coverage),
		cmocka_unit_test(test_outline_coverage_exact),
		cmocka_unit_test(test_outline_crossing_closed_form),
		cmocka_unit_test(test_outline_closed_form_coverage),
		cmocka_unit_test(test_prepare_rejects),
		cmocka_unit_test(test_spheroid_silhouette_ratio),
		cmocka_unit_test(test_oval_orientation_turns_silhouette),
		cmocka_unit_test(test_baroque_zero_amplitude_is_sphere),
		cmocka_unit_test(test_shape_normals),
		cmocka_unit_test(test_shapes_no_negative_or_nan),
		cmocka_unit_test(test_pinhole_far_equals_orthographic),
		cmocka_unit_test(test_disc_light_highlight),
		cmocka_unit_test(test_environment_image),
		cmocka_unit_test(test_prepare_rejects_new),
		cmocka_unit_test(test_threads_same_bytes),
		cmocka_unit_test(test_mc_blur_finite_and_centred),
		cmocka_unit_test(test_mc_blur_energy_matches_fitted_layered),
		cmocka_unit_test(test_hard_edge_and_untinted_highlight),
		cmocka_unit_test(test_spot_direction_spheroids),
		cmocka_unit_test(test_sphere_spot_coverage_unchanged),
		cmocka_unit_test(test_colour_cache_same_bytes),
	};

	return cmocka_run_group_tests(tests, setup_tables, teardown_tables);
}
