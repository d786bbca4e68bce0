/* The analysis-by-synthesis fitter (core/pearl_fit.h) on simulated pearls: frames rendered as
 * the sim camera renders them (sim/camera_sim.c: a pinhole at the rig geometry, disc LEDs,
 * the enclosure behind and in the mirror) and exposed by its sensor model (sim/sensor_model.c,
 * config/sim.ini's settings, flat-fielded by the exact vignette as the grading glue does), the
 * station's measurement (core/vision), and the plan of config/sim.ini. Truths come from
 * sim_population_draw; tolerances are the larger of 4 reported standard errors and an
 * absolute bound from issue 6's targets. Also the renderer's additions the fitter stands on
 * (principal-point offset, surface samples, blemish centres), against render_components. */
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

#include "grader.h"
#include "image.h"
#include "jpeg_error.h"
#include "pearl_fit.h"
#include "pearl_fit_private.h" /* fit_post_direct */
#include "render.h"
#include "render_controls.h"
#include "sensor_model.h"
#include "sim_radiance.h"
#include "sim_world.h"
#include "vision.h"
#include "../core/test_util.h"

#define W 640
#define H 480
#define NPAT 4
#define BANK 3

/* config/sim.ini's plan */
static const char *const pat_name[NPAT] = { "ring", "right", "top", "left-bottom" };
static const double pat_drive[NPAT][4] = { { 1, 1, 1, 1 }, { 1, 0, 0, 0 }, { 0, 1, 0, 0 },
					   { 0, 0, 1, 1 } };
static const double pat_exposure_us[NPAT] = { 3000, 10000, 10000, 6000 };

static struct sim_geometry geom;
static struct sim_population pop;
static struct sensor_model sensor;
static struct pearl_fit_rig rig;
static struct nacre_tables bank_tables[BANK];
static struct nacre_bank bank;
static char cache_dir[1024];
static double vision_level = 0.05; /* vision_params_default's */

/* A cheap population: 50 nacre periods, three tablet thicknesses (the bank's). */
static void setup_population(void)
{
	sim_population_default(&pop);
	pop.nacre_periods = 50;
	pop.aragonite_nm_min = 340;
	pop.aragonite_nm_max = 380;
	pop.aragonite_nm_step = 20;
}

static void setup_rig(double exposure_factor)
{
	double max_dn = sensor_model_max_dn(&sensor) - sensor.black_level_dn;

	memset(&rig, 0, sizeof(rig));
	rig.camera.width = W;
	rig.camera.height = H;
	rig.camera.fill = 0.8;
	rig.camera.kind = RENDER_CAMERA_PINHOLE;
	rig.camera.focal_length_mm = geom.focal_length_mm;
	rig.camera.sensor_width_mm = geom.sensor_width_mm;
	memcpy(rig.camera.position_mm, geom.camera_position_mm, sizeof(double) * 3);
	memcpy(rig.camera.target_mm, geom.camera_target_mm, sizeof(double) * 3);
	memcpy(rig.camera.up, geom.camera_up, sizeof(double) * 3);
	rig.led_count = geom.led_count;
	for (int k = 0; k < geom.led_count; k++) {
		struct render_light *l = &rig.leds[k];

		l->kind = RENDER_LIGHT_DISC;
		memcpy(l->position_mm, geom.leds[k].position_mm, sizeof(double) * 3);
		l->radius_mm = geom.leds[k].radius_mm;
		l->power = geom.leds[k].power;
		l->spectrum = geom.leds[k].spectrum;
	}
	rig.pattern_count = NPAT;
	for (int p = 0; p < NPAT; p++) {
		snprintf(rig.pattern_name[p], sizeof(rig.pattern_name[p]), "%s", pat_name[p]);
		memcpy(rig.drive[p], pat_drive[p], sizeof(pat_drive[p]));
		rig.frame_per_radiance[p] = exposure_factor * pat_exposure_us[p] *
					    sensor.e_per_radiance_us / sensor.full_well_e;
	}
	/* the sensor's noise in frame units (sensor_model.h): shot noise at unity gain, read
	 * noise, quantisation */
	rig.noise_gain = 1.0 / sensor.full_well_e;
	rig.noise_floor = pow(sensor.read_noise_e / sensor.full_well_e, 2) +
			  1.0 / 12 / (max_dn * max_dn);
	rig.saturation_level = 0.999;
}

static void setup_bank(void)
{
	struct nacre_table_spec spec;

	sim_table_spec(&spec);
	bank.count = BANK;
	for (int e = 0; e < BANK; e++) {
		struct nacre n;
		enum nacre_tables_source src;
		int store_err;

		nacre_default(&n);
		n.periods = pop.nacre_periods;
		n.aragonite_nm = pop.aragonite_nm_min + e * pop.aragonite_nm_step;
		assert_int_equal(nacre_tables_get(&n, &spec, cache_dir, &bank_tables[e], &src,
						  &store_err), 0);
		bank.aragonite_nm[e] = n.aragonite_nm;
		bank.tables[e] = &bank_tables[e];
	}
}

static int group_setup(void **state)
{
	const char *env = getenv("PEARLRIG_CACHE_DIR");

	(void)state;
	snprintf(cache_dir, sizeof(cache_dir), "%s",
		 env && env[0] ? env : "/tmp/pearlrig-test-fit-cache");
	sim_geometry_default(&geom);
	sensor_model_default(&sensor);
	sensor.vignetting = 0.1; /* config/sim.ini */
	setup_population();
	setup_rig(1);
	setup_bank();
	return 0;
}

static int group_teardown(void **state)
{
	(void)state;
	for (int e = 0; e < BANK; e++)
		nacre_tables_free(&bank_tables[e]);
	return 0;
}

/* ---- frames as the sim camera makes them ------------------------------------------------ */

/* The radiance of up to two pearls (the second may be NULL) under pattern p, added over
 * the enclosure as the sim camera composites one. */
static void radiance(const struct sim_pearl_truth *t, const struct nacre_tables *tab,
		     const struct sim_pearl_truth *t2, const struct nacre_tables *tab2, int p,
		     struct image *rad)
{
	double power[HAL_MAX_CHANNELS] = { 0 };
	struct sim_radiance scratch;
	char err[256];

	memcpy(power, pat_drive[p], sizeof(pat_drive[p]));
	sim_radiance_init(&scratch);
	if (sim_radiance_render(&scratch, &geom, t, tab, power, W, H, rad, err, sizeof(err)) ||
	    (t2 && sim_radiance_over(&scratch, &geom, t2, tab2, power, rad, err, sizeof(err))))
		fail_msg("%s", err);
	sim_radiance_free(&scratch);
}

enum perturb { NONE = 0, NOISELESS = 1, BLUR = 2, CAST = 4, JPEG_LIKE = 8, JPEG85 = 16 };

/* A Gaussian blur of the radiance (defocus), σ in pixels, separable, edges clamped. */
static void blur_image(struct image *img, double sigma)
{
	int r = (int)ceil(3 * sigma), n = 2 * r + 1;
	double *k = malloc(sizeof(double) * n), ks = 0;
	struct image tmp;

	assert_non_null(k);
	for (int i = 0; i < n; i++)
		ks += k[i] = exp(-0.5 * (i - r) * (i - r) / (sigma * sigma));
	assert_int_equal(image_init(&tmp, img->width, img->height, 3), 0);
	for (int pass = 0; pass < 2; pass++) {
		const struct image *src = pass ? &tmp : img;
		struct image *dst = pass ? img : &tmp;

		for (int y = 0; y < img->height; y++)
			for (int x = 0; x < img->width; x++)
				for (int c = 0; c < 3; c++) {
					double s = 0;

					for (int i = 0; i < n; i++) {
						int xx = pass ? x : x + i - r, yy = pass ? y + i - r : y;

						xx = xx < 0 ? 0 : xx >= img->width ? img->width - 1 : xx;
						yy = yy < 0 ? 0 : yy >= img->height ? img->height - 1 : yy;
						s += k[i] * image_at(src, xx, yy)[c];
					}
					image_at(dst, x, y)[c] = (float)(s / ks);
				}
	}
	image_free(&tmp);
	free(k);
}

/* 8-bit sRGB code values and back: the quantisation of a JPEG/PNG pipeline. */
static float srgb8(float v)
{
	double x = v < 0 ? 0 : v > 1 ? 1 : v, e, q;

	e = x <= 0.0031308 ? 12.92 * x : 1.055 * pow(x, 1 / 2.4) - 0.055;
	q = floor(e * 255 + 0.5) / 255;
	return (float)(q <= 0.04045 ? q / 12.92 : pow((q + 0.055) / 1.055, 2.4));
}

/* The four frames of pearl t (and optionally a second pearl), exposed, flat-fielded. */
static void make_frames(const struct sim_pearl_truth *t, const struct nacre_tables *tab,
			const struct sim_pearl_truth *t2, const struct nacre_tables *tab2,
			unsigned perturb, uint64_t seq, struct image frames[NPAT])
{
	for (int p = 0; p < NPAT; p++) {
		struct image rad = { 0 }, raw = { 0 };

		radiance(t, tab, t2, tab2, p, &rad);
		if (perturb & BLUR)
			blur_image(&rad, 3.0);
		memset(&frames[p], 0, sizeof(frames[p]));
		if (perturb & NOISELESS) {
			double vmax = 1;

			assert_int_equal(image_init(&frames[p], W, H, 3), 0);
			for (size_t i = 0; i < (size_t)W * H * 3; i++) {
				double v = rad.pixels[i] * rig.frame_per_radiance[p];

				frames[p].pixels[i] = (float)(v > vmax ? vmax : v);
			}
		} else {
			struct sensor_model sm = sensor;

			/* the sensor model's exposure: frame_per_radiance × full well / e per µs */
			assert_int_equal(sensor_model_apply(&sm, &rad,
							    rig.frame_per_radiance[p] * sm.full_well_e /
								    sm.e_per_radiance_us,
							    1, 7, seq * NPAT + p, &frames[p], &raw),
					 0);
			/* the flat field: the exact vignette, divided out */
			for (int y = 0; y < H; y++)
				for (int x = 0; x < W; x++) {
					double v = sensor_model_vignette(&sm, W, H, x + 0.5, y + 0.5);
					float *px = image_at(&frames[p], x, y);

					for (int c = 0; c < 3; c++)
						if (px[c] < 1)
							px[c] = (float)fmin(px[c] / v, 1);
				}
		}
		if (perturb & CAST)
			for (size_t i = 0; i < (size_t)W * H; i++) {
				frames[p].pixels[3 * i] = fminf(1, frames[p].pixels[3 * i] * 1.08f);
				frames[p].pixels[3 * i + 2] *= 0.92f;
			}
		if (perturb & JPEG_LIKE)
			for (size_t i = 0; i < (size_t)W * H * 3; i++)
				frames[p].pixels[i] = srgb8(frames[p].pixels[i]);
		/* a photo as `pearlrig grade` reads one: baseline JPEG at quality 85 (OpenCV) */
		if (perturb & JPEG85)
			assert_int_equal(image_jpeg_roundtrip(&frames[p], 85, NULL, 0), 0);
		image_free(&rad);
		image_free(&raw);
	}
}

static void free_frames(struct image frames[NPAT])
{
	for (int p = 0; p < NPAT; p++)
		image_free(&frames[p]);
}

static void make_input(struct image frames[NPAT], struct pearl_fit_input *in)
{
	struct vision_params vp;

	memset(in, 0, sizeof(*in));
	in->frame_count = NPAT;
	for (int p = 0; p < NPAT; p++)
		in->frames[p] = &frames[p];
	vision_params_default(&vp);
	vp.background_level = vision_level;
	vp.mm_per_px = geom.sensor_width_mm / W * geom.camera_position_mm[2] / geom.focal_length_mm;
	assert_int_equal(vision_measure(&frames[0], &vp, &in->measurement), 0);
	in->measure_frame = 0;
}

/* The station's measurement as the rig takes it: from a backlit silhouette (the pearl's
 * coverage, dark on a bright panel), so spots and glints at the limb do not notch the outline
 * as they do in a front-lit frame. Replaces in->measurement. */
static void measure_silhouette(const struct sim_pearl_truth *t, const struct nacre_tables *tab,
			       struct pearl_fit_input *in)
{
	struct sim_geometry backlit = geom;
	double power[HAL_MAX_CHANNELS] = { 0 };
	struct sim_radiance scratch;
	struct vision_params vp;
	struct image sil = { 0 };
	char err[256];

	/* the panel on a channel of its own, alone: the pearl's coverage, dark on 1 */
	backlit.backlight = true;
	backlit.backlight_channel = geom.led_count;
	backlit.led_count = geom.led_count + 1;
	power[backlit.backlight_channel] = 1;
	sim_radiance_init(&scratch);
	if (sim_radiance_render(&scratch, &backlit, t, tab, power, W, H, &sil, err, sizeof(err)))
		fail_msg("%s", err);
	sim_radiance_free(&scratch);
	vision_params_default(&vp);
	vp.polarity = VISION_DARK_ON_BRIGHT;
	vp.background_level = 0.5; /* half the panel's radiance */
	vp.mm_per_px = geom.sensor_width_mm / W * geom.camera_position_mm[2] / geom.focal_length_mm;
	assert_int_equal(vision_measure(&sil, &vp, &in->measurement), 0);
	image_free(&sil);
}

/* The frames of t (and t2, NULL for none) under perturb, the station's measurement (from the
 * backlit silhouette when silhouette, else the first frame) and the fit, which must run. */
static void fit_truth_options(const struct sim_pearl_truth *t, const struct nacre_tables *tab,
			      const struct sim_pearl_truth *t2, const struct nacre_tables *tab2,
			      unsigned perturb, uint64_t seq, bool silhouette,
			      const struct pearl_fit_options *opt, struct pearl_fit_result *r)
{
	struct image fr[NPAT];
	struct pearl_fit_input in;

	make_frames(t, tab, t2, tab2, perturb, seq, fr);
	make_input(fr, &in);
	if (silhouette)
		measure_silhouette(t, tab, &in);
	assert_int_equal(pearl_fit(&rig, &bank, &in, opt, r), 0);
	free_frames(fr);
}

/* The same with the default options. */
static void fit_truth(const struct sim_pearl_truth *t, const struct nacre_tables *tab,
		      const struct sim_pearl_truth *t2, const struct nacre_tables *tab2,
		      unsigned perturb, uint64_t seq, bool silhouette, struct pearl_fit_result *r)
{
	fit_truth_options(t, tab, t2, tab2, perturb, seq, silhouette, NULL, r);
}

/* Pearl `index` of the population as a sphere with the given luster and grain (the other
 * draws kept), and its tables. A dark body is skipped for the next index: the station's
 * outline of a dark pearl on the dark enclosure (vision.c's fixed level) misses its limb,
 * which the rig's backlit silhouette is for; bench/bench_grade.c reports dark pearls. */
static void pearl_truth(uint64_t index, double luster, double grain, double blemish_density,
			struct sim_pearl_truth *t, struct nacre_tables *tab)
{
	struct render_scene s;
	struct render_controls c;
	struct nacre_table_spec spec;
	enum nacre_tables_source src;
	int store_err;

	do
		sim_population_draw(&pop, 11, index++, t);
	while (t->family == SIM_BODY_DARK);
	t->pearl.shape = RENDER_SHAPE_SPHERE;
	t->pearl.axis_ratio = 1;
	t->pearl.taper = 0;
	t->pearl.relief_amplitude = 0;
	t->luster = luster;
	t->grain = grain;
	render_scene_default(&s);
	c.depth = t->depth;
	c.luster = luster;
	c.grain = grain;
	render_controls_apply(&c, &s);
	t->pearl.roughness_m = s.pearl.roughness_m;
	t->pearl.grain_strength = s.pearl.grain_strength;
	t->pearl.grain_sheen = s.pearl.grain_sheen;
	t->pearl.blemish_density_per_mm2 = blemish_density;
	sim_table_spec(&spec);
	assert_int_equal(nacre_tables_get(&t->nacre, &spec, cache_dir, tab, &src, &store_err), 0);
}

static double luster_of(double m)
{
	return log(m / 0.35) / log(1.0 / 7);
}

/* The fit agrees with the truth within max(4 stderr, the absolute bound); the albedo within
 * albedo_rel of the truth. */
static void check_fit_tol(const struct sim_pearl_truth *t, const struct pearl_fit_result *r,
			  double albedo_rel)
{
	const struct pearl_fit_param *q = r->param;
	double l_err = luster_of(q[FIT_ROUGHNESS_M].value) - t->luster;
	double l_sd = r->ln_roughness_stderr / log(7.0);
	double d_err = q[FIT_DIAMETER_MM].value - t->pearl.diameter_mm;
	double a_err = q[FIT_ARAGONITE_NM].value - t->nacre.aragonite_nm;

	if (getenv("FIT_DEBUG"))
		fprintf(stderr, "fit: %s chi2 %.2f tex %.2f l %.3f/%.3f D %.3f/%.3f ar %.1f/%.0f gs %.3f/%.3f sat %.2f sharp %.2f %.0f ms\n",
			pearl_fit_status_name(r->status), r->reduced_chi2, r->reduced_chi2_texture, luster_of(q[FIT_ROUGHNESS_M].value),
			t->luster, q[FIT_DIAMETER_MM].value, t->pearl.diameter_mm, q[FIT_ARAGONITE_NM].value,
			t->nacre.aragonite_nm, q[FIT_GRAIN_STRENGTH_RAD].value, t->pearl.grain_strength,
			r->saturated_share, r->sharpness_ratio, 1e3 * r->seconds);
	if (r->status != FIT_OK)
		fail_msg("status %s: %s", pearl_fit_status_name(r->status), r->reason);
	if (!(fabs(l_err) <= fmax(4 * l_sd, 0.04)))
		fail_msg("luster %.3f, truth %.3f (stderr %.3f)", t->luster + l_err, t->luster, l_sd);
	if (!(fabs(d_err) <= fmax(4 * q[FIT_DIAMETER_MM].stderr_, 0.1)))
		fail_msg("diameter off by %.3f mm (stderr %.3f)", d_err, q[FIT_DIAMETER_MM].stderr_);
	if (!(fabs(a_err) <= 10))
		fail_msg("aragonite %.1f nm, truth %.0f", q[FIT_ARAGONITE_NM].value,
			 t->nacre.aragonite_nm);
	for (int c = 0; c < 3; c++) {
		/* the diffuse albedo absorbs the mean sheen (MEAN_TEXTURE) */
		double truth = t->pearl.body_rgb[c] * t->pearl.diffuse_strength +
			       t->pearl.grain_sheen / 2;
		double e = q[FIT_ALBEDO_R + c].value - truth;

		if (!(fabs(e) <= fmax(4 * q[FIT_ALBEDO_R + c].stderr_, albedo_rel * truth + 0.005)))
			fail_msg("albedo %d: %.4f, truth %.4f", c, q[FIT_ALBEDO_R + c].value, truth);
	}
	assert_true(r->reduced_chi2 > 0);
	assert_true(r->seconds > 0);
}

static void check_fit(const struct sim_pearl_truth *t, const struct pearl_fit_result *r)
{
	check_fit_tol(t, r, 0.1);
}

/* ---- the renderer's additions ----------------------------------------------------------- */

static void small_scene(struct render_scene *s, const struct nacre_tables *tab)
{
	render_scene_default(s);
	s->pearl.tables = tab;
	s->pearl.grain_strength = 0.05;
	s->pearl.blemish_density_per_mm2 = 0.05;
	s->camera = rig.camera;
	s->camera.width = 160;
	s->camera.height = 120;
	s->camera.sensor_width_mm = geom.sensor_width_mm / W * 160 * 2; /* 2 × the pitch */
	s->light_count = 2;
	s->lights[0] = rig.leds[0];
	s->lights[1] = rig.leds[1];
	s->lights[1].power *= 0.5;
}

/* Samples shaded by render_shade_samples are what render_components gives, bit for bit, and a
 * light mask shades as a scene of that light alone. */
static void test_samples_match_components(void **state)
{
	struct render_scene s, s1;
	struct render_context *ctx, *c1;
	struct render_output out, o1;
	struct render_sample *smp;
	int n, covered = 0;
	float (*sh)[RENDER_COMPONENT_COUNT][3];

	(void)state;
	small_scene(&s, &bank_tables[1]);
	s.mask = RENDER_MASK_ALL;
	assert_int_equal(render_prepare(&s, &ctx), 0);
	assert_int_equal(render_output_init(&out, &s), 0);
	assert_int_equal(render_components(ctx, &out), 0);
	assert_int_equal(render_samples(ctx, &smp, &n), 0);
	for (int i = 0; i < s.camera.width * s.camera.height; i++)
		covered += out.composite.pixels[4 * i + 3] > 0;
	assert_int_equal(n, covered);
	sh = malloc(sizeof(*sh) * (size_t)n);
	assert_non_null(sh);
	assert_int_equal(render_shade_samples(ctx, smp, n, 3u, sh), 0);
	for (int i = 0; i < n; i++) {
		size_t px = (size_t)smp[i].y * s.camera.width + smp[i].x;

		assert_true(out.composite.pixels[4 * px + 3] == smp[i].coverage);
		for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
			for (int c = 0; c < 3; c++)
				assert_true(sh[i][j][c] == out.component[j].pixels[3 * px + c]);
	}
	/* light 1 alone */
	s1 = s;
	s1.light_count = 1;
	s1.lights[0] = s.lights[1];
	assert_int_equal(render_prepare(&s1, &c1), 0);
	assert_int_equal(render_output_init(&o1, &s1), 0);
	assert_int_equal(render_components(c1, &o1), 0);
	assert_int_equal(render_shade_samples(ctx, smp, n, 2u, sh), 0);
	for (int i = 0; i < n; i++) {
		size_t px = (size_t)smp[i].y * s.camera.width + smp[i].x;

		for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
			for (int c = 0; c < 3; c++)
				assert_true(sh[i][j][c] == o1.component[j].pixels[3 * px + c]);
	}
	/* the per-pixel API agrees with the scan */
	{
		int px[3][2] = { { smp[0].x, smp[0].y }, { smp[n / 2].x, smp[n / 2].y }, { 0, 0 } };
		struct render_sample one[3];

		assert_int_equal(render_samples_pixels(ctx, 3, (const int (*)[2])px, one), 2);
		assert_memory_equal(&one[0], &smp[0], sizeof(one[0]));
		assert_memory_equal(&one[1], &smp[n / 2], sizeof(one[1]));
		assert_true(one[2].coverage == 0);
	}
	free(sh);
	free(smp);
	render_output_free(&o1);
	render_output_free(&out);
	render_context_free(c1);
	render_context_free(ctx);
}


/* small_scene without grain or spots (the specular terms' scene), its context and samples. */
static void smooth_samples(struct render_scene *s, struct render_context **ctx,
			   struct render_sample **smp, int *n)
{
	small_scene(s, &bank_tables[1]);
	s->pearl.grain_strength = 0;
	s->pearl.blemish_density_per_mm2 = 0;
	s->flags = RENDER_FLAG_MEAN_TEXTURE;
	s->mask = RENDER_MASK(RENDER_DIFFUSE);
	assert_int_equal(render_prepare(s, ctx), 0);
	assert_int_equal(render_samples(*ctx, smp, n), 0);
}

/* The highlight and blur from render_specular_terms are render_shade_samples', bit for bit,
 * for another roughness, blur, body and nacre table, tilted normals and a light mask; and so
 * are a context's made over by render_context_respecular. */
static void test_specular_terms_match_samples(void **state)
{
	struct render_scene s, s2;
	struct render_context *ctx, *c2;
	struct render_specular_terms *t;
	struct render_sample *smp;
	int n;
	float (*a)[RENDER_COMPONENT_COUNT][3], (*b)[RENDER_COMPONENT_COUNT][3];

	(void)state;
	smooth_samples(&s, &ctx, &smp, &n);
	assert_true(n > 100);
	for (int i = 0; i < n; i += 7) {
		/* a grain-like tilt, renormalised */
		float *nv = smp[i].normal, len;

		nv[0] += 0.05f * (float)((i % 5) - 2);
		len = sqrtf(nv[0] * nv[0] + nv[1] * nv[1] + nv[2] * nv[2]);
		for (int k = 0; k < 3; k++)
			nv[k] /= len;
	}
	a = malloc(sizeof(*a) * (size_t)n);
	b = malloc(sizeof(*b) * (size_t)n);
	assert_non_null(a);
	assert_non_null(b);
	s2 = s;
	s2.pearl.tables = &bank_tables[2];
	s2.pearl.roughness_m = 0.07;
	s2.pearl.body_rgb[0] = 0.9;
	s2.pearl.body_rgb[2] = 0.6;
	s2.blur.growth = 0.4;
	s2.mask = RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK(RENDER_BLUR);
	assert_int_equal(render_prepare(&s2, &c2), 0);
	for (unsigned mask = 2; mask <= 3; mask++) {
		assert_int_equal(render_specular_terms(ctx, smp, n, mask, &t), 0);
		assert_int_equal(render_shade_samples(c2, smp, n, mask, a), 0);
		assert_int_equal(render_shade_specular(c2, t, b), 0);
		for (int i = 0; i < n; i++)
			for (int c = 0; c < 3; c++) {
				assert_true(a[i][RENDER_HIGHLIGHT][c] == b[i][RENDER_HIGHLIGHT][c]);
				assert_true(a[i][RENDER_BLUR][c] == b[i][RENDER_BLUR][c]);
			}
		render_specular_terms_free(t);
	}
	/* a context made over for the roughness, blur and body shades as a new one */
	{
		struct render_scene s3 = s2;
		struct render_context *c3;

		s3.pearl.roughness_m = 0.2;
		s3.pearl.body_rgb[1] = 0.3;
		s3.blur.growth = 1.1;
		s3.mask = RENDER_MASK(RENDER_HIGHLIGHT);
		assert_int_equal(render_prepare(&s3, &c3), 0);
		assert_int_equal(render_context_respecular(c3, &s2), 0);
		assert_int_equal(render_shade_samples(c2, smp, n, 3u, a), 0);
		assert_int_equal(render_shade_samples(c3, smp, n, 3u, b), 0);
		for (int i = 0; i < n; i++)
			for (int c = 0; c < 3; c++) {
				assert_true(a[i][RENDER_HIGHLIGHT][c] == b[i][RENDER_HIGHLIGHT][c]);
				assert_true(a[i][RENDER_BLUR][c] == b[i][RENDER_BLUR][c]);
			}
		render_context_free(c3);
	}
	render_context_free(c2);
	/* a pearl with grain: its bump is the shading's, not the terms' */
	s2.pearl.grain_strength = 0.05;
	s2.flags = 0;
	assert_int_equal(render_prepare(&s2, &c2), 0);
	assert_int_equal(render_specular_terms(c2, smp, n, 3u, &t), -EOPNOTSUPP);
	assert_null(t);
	render_context_free(c2);
	free(a);
	free(b);
	free(smp);
	render_context_free(ctx);
}
/* render_specular_terms_widen is the mean over a Gaussian spread of the normal (Toksvig):
 * each sample's highlight and blur with the lobes widened by var against the weighted mean
 * of the sample shaded at normals spread by var/2 per tangent axis (a 33 × 33 grid to ±4σ);
 * within 3 % of the brightest value where the point value is up to a quarter off; a
 * variance of 0 changes nothing, bit for bit. */
static void test_specular_terms_widen(void **state)
{
	enum { GRID = 33, MAX_PICK = 160 };
	const double m = 0.06, var = 0.03 * 0.03, sd = sqrt(var / 2);
	struct render_scene s, s2;
	struct render_context *ctx, *c2;
	struct render_specular_terms *t;
	struct render_sample *smp, *spread;
	float (*plain)[RENDER_COMPONENT_COUNT][3], (*wide)[RENDER_COMPONENT_COUNT][3];
	float (*sh)[RENDER_COMPONENT_COUNT][3], *v0, *vw;
	double w[GRID], wsum = 0, peak = 0, worst = 0, point_off = 0;
	int n, pick[MAX_PICK], np = 0;

	(void)state;
	smooth_samples(&s, &ctx, &smp, &n);
	s2 = s;
	s2.pearl.roughness_m = m;
	s2.mask = RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK(RENDER_BLUR);
	assert_int_equal(render_prepare(&s2, &c2), 0);
	plain = malloc(sizeof(*plain) * (size_t)n);
	wide = malloc(sizeof(*wide) * (size_t)n);
	v0 = calloc((size_t)n, sizeof(float));
	vw = malloc(sizeof(float) * (size_t)n);
	assert_true(plain && wide && v0 && vw);
	for (int i = 0; i < n; i++)
		vw[i] = (float)var;
	/* no widening: the same values */
	assert_int_equal(render_specular_terms(ctx, smp, n, 1u, &t), 0);
	assert_int_equal(render_shade_specular(c2, t, plain), 0);
	assert_int_equal(render_specular_terms_widen(t, v0), 0);
	assert_int_equal(render_shade_specular(c2, t, wide), 0);
	for (int i = 0; i < n; i++)
		assert_memory_equal(plain[i][RENDER_HIGHLIGHT], wide[i][RENDER_HIGHLIGHT],
				    sizeof(float) * 3);
	assert_int_equal(render_specular_terms_widen(t, vw), 0);
	assert_int_equal(render_shade_specular(c2, t, wide), 0);
	render_specular_terms_free(t);
	for (int i = 0; i < n; i++)
		peak = fmax(peak, plain[i][RENDER_HIGHLIGHT][1]);
	assert_true(peak > 0);
	/* the highlight's samples, every few */
	for (int i = 0; i < n && np < MAX_PICK; i++)
		if (plain[i][RENDER_HIGHLIGHT][1] > 0.02 * peak && i % 3 == 0)
			pick[np++] = i;
	assert_true(np > 30);
	for (int u = 0; u < GRID; u++) {
		double z = -4 + 8.0 * u / (GRID - 1);

		w[u] = exp(-0.5 * z * z);
		wsum += w[u];
	}
	spread = malloc(sizeof(*spread) * (size_t)np * GRID * GRID);
	sh = malloc(sizeof(*sh) * (size_t)np * GRID * GRID);
	assert_true(spread && sh);
	for (int k = 0; k < np; k++) {
		const float *nv = smp[pick[k]].normal;
		double e1[3] = { 1, 0, 0 }, e2[3], nd[3] = { nv[0], nv[1], nv[2] }, r = nd[0];

		/* a tangent basis at the normal */
		for (int c = 0; c < 3; c++)
			e1[c] -= r * nd[c];
		r = sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]);
		for (int c = 0; c < 3; c++)
			e1[c] /= r;
		e2[0] = nd[1] * e1[2] - nd[2] * e1[1];
		e2[1] = nd[2] * e1[0] - nd[0] * e1[2];
		e2[2] = nd[0] * e1[1] - nd[1] * e1[0];
		for (int u = 0; u < GRID; u++)
			for (int v = 0; v < GRID; v++) {
				struct render_sample *q = &spread[((size_t)k * GRID + u) * GRID + v];
				double a = sd * (-4 + 8.0 * u / (GRID - 1));
				double b = sd * (-4 + 8.0 * v / (GRID - 1)), len = 0, nn[3];

				*q = smp[pick[k]];
				for (int c = 0; c < 3; c++) {
					nn[c] = nd[c] + a * e1[c] + b * e2[c];
					len += nn[c] * nn[c];
				}
				for (int c = 0; c < 3; c++)
					q->normal[c] = (float)(nn[c] / sqrt(len));
			}
	}
	assert_int_equal(render_specular_terms(ctx, spread, np * GRID * GRID, 1u, &t), 0);
	assert_int_equal(render_shade_specular(c2, t, sh), 0);
	render_specular_terms_free(t);
	for (int k = 0; k < np; k++) {
		int i = pick[k];

		for (int j = RENDER_HIGHLIGHT; j <= RENDER_BLUR; j++) {
			double mean = 0;

			for (int u = 0; u < GRID; u++)
				for (int v = 0; v < GRID; v++)
					mean += w[u] * w[v] *
						sh[((size_t)k * GRID + u) * GRID + v][j][1];
			mean /= wsum * wsum;
			worst = fmax(worst, fabs(wide[i][j][1] - mean));
			point_off = fmax(point_off, fabs(plain[i][j][1] - mean));
		}
	}
	print_message("widen: worst %.4f, point %.4f of the peak (%d samples)\n", worst / peak,
		      point_off / peak, np);
	assert_true(worst < 0.03 * peak);
	assert_true(point_off > 0.1 * peak); /* the spread matters here */
	assert_int_equal(render_specular_terms_widen(NULL, vw), -EINVAL);
	free(spread);
	free(sh);
	free(plain);
	free(wide);
	free(v0);
	free(vw);
	free(smp);
	render_context_free(c2);
	render_context_free(ctx);
}

/* A crop rendered with the principal point offset is the full frame's window. */
static void test_principal_offset_crop(void **state)
{
	struct render_scene full, crop;
	struct render_context *cf, *cc;
	struct render_output of, oc;
	int x0 = 50, y0 = 35, cw = 48, ch = 40;
	double worst = 0;

	(void)state;
	small_scene(&full, &bank_tables[1]);
	full.mask = RENDER_MASK_COMPOSITE | RENDER_MASK(RENDER_DIFFUSE);
	crop = full;
	crop.camera.width = cw;
	crop.camera.height = ch;
	crop.camera.sensor_width_mm = full.camera.sensor_width_mm / full.camera.width * cw;
	crop.camera.principal_offset_px[0] = 0.5 * full.camera.width - x0 - 0.5 * cw;
	crop.camera.principal_offset_px[1] = 0.5 * full.camera.height - y0 - 0.5 * ch;
	assert_int_equal(render_prepare(&full, &cf), 0);
	assert_int_equal(render_prepare(&crop, &cc), 0);
	assert_int_equal(render_output_init(&of, &full), 0);
	assert_int_equal(render_output_init(&oc, &crop), 0);
	assert_int_equal(render_components(cf, &of), 0);
	assert_int_equal(render_components(cc, &oc), 0);
	for (int y = 0; y < ch; y++)
		for (int x = 0; x < cw; x++)
			for (int c = 0; c < 4; c++) {
				double a = image_at(&of.composite, x0 + x, y0 + y)[c];
				double b = image_at(&oc.composite, x, y)[c];

				worst = fmax(worst, fabs(a - b) / fmax(1e-3, fabs(a)));
			}
	/* the same rays up to float rounding of the pixel coordinate */
	assert_true(worst < 1e-3);
	/* a non-finite offset is refused */
	crop.camera.principal_offset_px[0] = NAN;
	render_context_free(cc);
	assert_int_equal(render_prepare(&crop, &cc), -EINVAL);
	render_output_free(&of);
	render_output_free(&oc);
	render_context_free(cf);
}

/* The blemish centres are the renderer's: the spot nearest the camera darkens its pixel. */
static void test_blemish_centres(void **state)
{
	struct render_scene s;
	struct render_context *ctx;
	struct render_output with, without;
	double (*c)[3];
	int n, best = 0;

	(void)state;
	render_scene_default(&s);
	s.pearl.tables = &bank_tables[1];
	s.pearl.grain_strength = 0;
	s.pearl.grain_sheen = 0;
	s.pearl.blemish_density_per_mm2 = 0.04;
	s.pearl.blemish_radius_mm = 0.3;
	s.light_count = 1;
	s.lights[0].el_deg = 0; /* from the camera: the spot's side is lit */
	n = render_blemish_count(&s.pearl);
	assert_int_equal(n, (int)lround(0.04 * M_PI * 8 * 8));
	c = malloc(sizeof(*c) * (size_t)n);
	assert_non_null(c);
	assert_int_equal(render_blemish_centres(&s.pearl, n, c), n);
	for (int i = 0; i < n; i++) {
		assert_double_equal(c[i][0] * c[i][0] + c[i][1] * c[i][1] + c[i][2] * c[i][2], 1, 1e-12);
		if (c[i][2] > c[best][2])
			best = i;
	}
	s.mask = RENDER_MASK_ALL;
	assert_int_equal(render_prepare(&s, &ctx), 0);
	assert_int_equal(render_output_init(&with, &s), 0);
	assert_int_equal(render_components(ctx, &with), 0);
	render_context_free(ctx);
	s.pearl.blemish_density_per_mm2 = 0;
	assert_int_equal(render_prepare(&s, &ctx), 0);
	assert_int_equal(render_output_init(&without, &s), 0);
	assert_int_equal(render_components(ctx, &without), 0);
	render_context_free(ctx);
	{
		/* the orthographic camera: 8 mm over 0.8 × 256 px, identity orientation */
		double mm_per_px = 8.0 / (0.8 * 256);
		int x = (int)(128 + 4 * c[best][0] / mm_per_px), y = (int)(128 - 4 * c[best][1] / mm_per_px);
		double a = image_at(&with.composite, x, y)[1], b = image_at(&without.composite, x, y)[1];

		assert_true(c[best][2] > 0.5);
		assert_true(a < 0.9 * b);
	}
	free(c);
	render_output_free(&with);
	render_output_free(&without);
}

/* ---- the fit ---------------------------------------------------------------------------- */

/* Noiseless frames of a lustrous and a matte pearl without grain: the model is exact up to
 * the box filter of the downsampling. */
static void test_fit_noiseless(void **state)
{
	const double lusters[2] = { 0.8, 0.3 };

	(void)state;
	for (int k = 0; k < 2; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r;

		pearl_truth(3 + k, lusters[k], 0.0, 0, &t, &tab);
		fit_truth(&t, &tab, NULL, NULL, NOISELESS, 0, false, &r);
		check_fit(&t, &r);
		nacre_tables_free(&tab);
	}
}

/* The sim camera's noise, a grainier pearl, blemishes; and determinism. */
static void test_fit_noisy_and_deterministic(void **state)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct image fr[NPAT];
	struct pearl_fit_input in;
	struct pearl_fit_result r, r2;

	(void)state;
	pearl_truth(5, 0.6, 0.35, 0.02, &t, &tab);
	make_frames(&t, &tab, NULL, NULL, NONE, 1, fr);
	make_input(fr, &in);
	assert_int_equal(pearl_fit(&rig, &bank, &in, NULL, &r), 0);
	check_fit(&t, &r);
	/* the grain's tilt is seen and mapped to a grain strength near the truth */
	assert_true(fabs(r.param[FIT_GRAIN_STRENGTH_RAD].value - t.pearl.grain_strength) <
		    fmax(4 * r.param[FIT_GRAIN_STRENGTH_RAD].stderr_, 0.3 * t.pearl.grain_strength));
	assert_int_equal(pearl_fit(&rig, &bank, &in, NULL, &r2), 0);
	r2.seconds = r.seconds;
	assert_memory_equal(&r, &r2, sizeof(r));
	free_frames(fr);
	nacre_tables_free(&tab);
}

/* Stderr falls as 1/√exposure when the shot noise falls: 4× the exposure halves it (a matte
 * pearl at exposures low enough that nothing clips). */
static void test_stderr_scaling(void **state)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct pearl_fit_options o;
	double sd[2][3];

	(void)state;
	pearl_truth(6, 0.0, 0.0, 0, &t, &tab);
	t.pearl.body_rgb[0] = 0.90;
	t.pearl.body_rgb[1] = 0.89;
	t.pearl.body_rgb[2] = 0.87;
	vision_level = 0.01; /* the dim frames' pearl against the enclosure */
	/* the noise's part of the stderrs alone: the model's errors do not scale */
	pearl_fit_options_default(&o);
	o.ln_roughness_model_sd = o.diameter_model_sd_mm = o.aragonite_model_sd_nm = 0;
	o.diameter_model_sd_off_round_mm = 0;
	for (int k = 0; k < 2; k++) {
		struct pearl_fit_result r;

		setup_rig(k ? 0.25 : 1.0 / 16);
		/* the plan's frames at 1/16 and 1/4 of their exposures */
		fit_truth_options(&t, &tab, NULL, NULL, NONE, 2 + k, false, &o, &r);
		assert_true(r.saturated_share == 0);
		sd[k][0] = r.ln_roughness_stderr;
		sd[k][1] = r.param[FIT_DIAMETER_MM].stderr_;
		sd[k][2] = r.param[FIT_ALBEDO_G].stderr_;
	}
	setup_rig(1);
	vision_level = 0.05;
	for (int j = 0; j < 3; j++) {
		double ratio = sd[0][j] / sd[1][j];

		if (!(ratio > 1.6 && ratio < 2.5))
			fail_msg("stderr %d: ratio %.3f for 4x the exposure (expect 2)", j, ratio);
	}
	nacre_tables_free(&tab);
}

/* The model's errors (pearl_fit_options.ln_roughness_model_sd, diameter_model_sd_mm,
 * aragonite_model_sd_nm): smooth pearls through the sim camera's noise, from lustrous to
 * matte, read ln m, the diameter and the aragonite thickness within 3 of their reported
 * standard errors of the truth (before the model's errors, with the curvature's alone, they
 * did not: FIT_DEBUG prints both), and each reported stderr is the curvature's and the model's
 * in quadrature. Where this rig's bank of three entries gives the thickness no curvature (the
 * parabola through them not opening upwards) its stderr stays infinite. */
static void test_model_errors(void **state)
{
	const double lusters[3] = { 0.85, 0.55, 0.25 };

	(void)state;
	for (int k = 0; k < 3; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_options o, o0;
		struct pearl_fit_result r, r0;
		const int par[3] = { FIT_ROUGHNESS_M, FIT_DIAMETER_MM, FIT_ARAGONITE_NM };
		double err[3], sd[3], sd0[3], floor_sd[3];

		pearl_truth(20 + k, lusters[k], 0.0, 0, &t, &tab);
		pearl_fit_options_default(&o);
		o0 = o;
		o0.ln_roughness_model_sd = o0.diameter_model_sd_mm = o0.aragonite_model_sd_nm = 0;
		o0.diameter_model_sd_off_round_mm = 0;
		fit_truth_options(&t, &tab, NULL, NULL, NONE, 40 + k, false, &o, &r);
		fit_truth_options(&t, &tab, NULL, NULL, NONE, 40 + k, false, &o0, &r0);
		assert_int_equal(r.status, FIT_OK);
		err[0] = log(r.param[FIT_ROUGHNESS_M].value / t.pearl.roughness_m);
		err[1] = r.param[FIT_DIAMETER_MM].value - t.pearl.diameter_mm;
		err[2] = r.param[FIT_ARAGONITE_NM].value - t.nacre.aragonite_nm;
		sd[0] = r.ln_roughness_stderr;
		sd0[0] = r0.ln_roughness_stderr;
		floor_sd[0] = o.ln_roughness_model_sd;
		floor_sd[1] = o.diameter_model_sd_mm; /* spheres */
		floor_sd[2] = o.aragonite_model_sd_nm;
		for (int q = 1; q < 3; q++) {
			sd[q] = r.param[par[q]].stderr_;
			sd0[q] = r0.param[par[q]].stderr_;
		}
		for (int q = 0; q < 3; q++) {
			if (getenv("FIT_DEBUG"))
				fprintf(stderr, "model error: luster %.2f parameter %d off by %+.5f, "
					"stderr %.5f (curvature's %.5f)\n", lusters[k], q, err[q], sd[q],
					sd0[q]);
			if (!isfinite(sd0[q])) {
				/* no curvature to tell it by */
				assert_false(isfinite(sd[q]));
				continue;
			}
			if (!(fabs(err[q]) <= 3 * sd[q]))
				fail_msg("luster %.2f: parameter %d off by %+.5f, stderr %.5f",
					 lusters[k], q, err[q], sd[q]);
			/* the same fit; only the stderr reported differs */
			assert_double_equal(r.param[par[q]].value, r0.param[par[q]].value, 0);
			assert_double_equal(sd[q] * sd[q], sd0[q] * sd0[q] + floor_sd[q] * floor_sd[q],
					    1e-12 * fmax(1, sd[q] * sd[q]));
		}
		nacre_tables_free(&tab);
	}
}

/* The roughness searches from a fitted state by Levenberg–Marquardt (roughness_gauss_newton,
 * the default) and by BOBYQA, on a smooth pearl (plain least squares after the first search)
 * and a grainy one (Huber's weights through the tilt steps): Levenberg–Marquardt's ln m
 * within 3 of its standard errors of the truth (the model's error left out of them; κ's spread
 * in them on the grainy one), and on the smooth one its misfit no worse than BOBYQA's by more
 * than 1 %. Not on the grainy one: there each search's ln m decides how many tilt steps run
 * (they stop when a search moves ln m by less than TILT_CONVERGED_LN_M), and a step more lowers
 * the misfit by several per cent (BOBYQA's sixth step to LM's five: reduced χ² 4.42 against
 * 4.64, ln m 0.003 apart). The two are not held to each other: BOBYQA stops where one step
 * gains less than its ftol (0.5 in χ²), and on the smooth sphere, with the outline's coverage
 * exact, that was 7 of the curvature's standard errors short in ln m (m 0.10928 against LM's
 * 0.10897 and the truth's 0.10890; its body brightness still rising 1 % a step). */
static void test_roughness_search_against_truth(void **state)
{
	const double grains[2] = { 0.0, 0.5 };

	(void)state;
	for (int k = 0; k < 2; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_options o_lm, o_bq;
		struct pearl_fit_result r_lm, r_bq;
		double e, sd;

		pearl_truth(30 + k, 0.6, grains[k], 0, &t, &tab);
		pearl_fit_options_default(&o_lm);
		o_lm.ln_roughness_model_sd = 0;
		assert_true(o_lm.roughness_gauss_newton);
		o_bq = o_lm;
		o_bq.roughness_gauss_newton = false;
		fit_truth_options(&t, &tab, NULL, NULL, NONE, 50 + k, false, &o_lm, &r_lm);
		fit_truth_options(&t, &tab, NULL, NULL, NONE, 50 + k, false, &o_bq, &r_bq);
		assert_int_equal(r_lm.status, FIT_OK);
		assert_int_equal(r_bq.status, FIT_OK);
		e = log(r_lm.param[FIT_ROUGHNESS_M].value / t.pearl.roughness_m);
		sd = r_lm.ln_roughness_stderr;
		if (getenv("FIT_DEBUG"))
			fprintf(stderr, "grain %.1f: ln m %+.5f off (BOBYQA's %+.5f), stderr %.5f; "
				"reduced chi2 %.4f / %.4f; evaluations %d / %d\n", grains[k], e,
				log(r_bq.param[FIT_ROUGHNESS_M].value / t.pearl.roughness_m), sd,
				r_lm.reduced_chi2, r_bq.reduced_chi2, r_lm.evaluations,
				r_bq.evaluations);
		if (!(fabs(e) <= 3 * sd))
			fail_msg("grain %.1f: ln m %+.5f off, stderr %.5f", grains[k], e, sd);
		if (grains[k] == 0)
			assert_true(r_lm.reduced_chi2 <= 1.01 * r_bq.reduced_chi2);
		nacre_tables_free(&tab);
	}
}

static void test_status_from_the_frames(void **state)
{
	struct sim_pearl_truth t, t2;
	struct nacre_tables tab, tab2;
	struct pearl_fit_result r;

	(void)state;
	pearl_truth(7, 0.5, 0.2, 0, &t, &tab);
	/* the empty seat: the second pearl slot carries nothing, the first is pushed away */
	t2 = t;
	t2.pearl.position_mm[0] = 60; /* far outside the field of view */
	fit_truth(&t2, &tab, NULL, NULL, NONE, 4, false, &r);
	assert_int_equal(r.status, FIT_NO_PEARL);
	assert_true(r.reason[0]);
	/* two pearls side by side */
	pearl_truth(8, 0.5, 0.2, 0, &t2, &tab2);
	t.pearl.position_mm[0] = -6;
	t2.pearl.position_mm[0] = 6;
	t2.pearl.position_mm[1] = 0;
	fit_truth(&t, &tab, &t2, &tab2, NONE, 5, false, &r);
	assert_int_equal(r.status, FIT_MANY_PEARLS);
	/* at the frame's right edge */
	t.pearl.position_mm[0] = 12.5;
	fit_truth(&t, &tab, NULL, NULL, NONE, 6, false, &r);
	assert_int_equal(r.status, FIT_CUT_BY_EDGE);
	nacre_tables_free(&tab);
	nacre_tables_free(&tab2);
}

/* Overexposed frames say saturated; defocused ones are not passed as a sharp pearl. */
static void test_status_saturated_and_blur(void **state)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct pearl_fit_result r;

	(void)state;
	pearl_truth(9, 0.5, 0.2, 0, &t, &tab);
	t.pearl.body_rgb[0] = 0.90; /* a white pearl, eight times overexposed */
	t.pearl.body_rgb[1] = 0.89;
	t.pearl.body_rgb[2] = 0.87;
	setup_rig(8);
	vision_level = 0.4; /* the enclosure is brighter too */
	fit_truth(&t, &tab, NULL, NULL, NONE, 7, false, &r);
	setup_rig(1);
	vision_level = 0.05;
	assert_int_equal(r.status, FIT_SATURATED);
	assert_true(r.saturated_share > 0.6);
	fit_truth(&t, &tab, NULL, NULL, BLUR, 8, false, &r);
	/* out of focus, the reason named (not a misfit's high residual) */
	if (r.status != FIT_OUT_OF_FOCUS)
		fail_msg("a 3 px defocus fitted as %s (sharpness %.2f, chi2 %.2f)",
			 pearl_fit_status_name(r.status), r.sharpness_ratio, r.reduced_chi2);
	assert_true(r.sharpness_ratio < 0.7);
	nacre_tables_free(&tab);
}

/* Known spots: the count in the zone the renderer's spots fall in. */
static void test_blemish_count(void **state)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct pearl_fit_result r;
	double truth;
	int n_true;

	(void)state;
	pearl_truth(10, 0.4, 0.0, 0.12, &t, &tab);
	assert_int_equal(pearl_fit_visible_blemish_density(&rig, &t.pearl, &truth), 0);
	fit_truth(&t, &tab, NULL, NULL, NONE, 9, false, &r);
	assert_true(r.blemish_zone_mm2 > 10);
	n_true = (int)lround(truth * r.blemish_zone_mm2);
	assert_true(n_true >= 3);
	/* the zone's usable part is most of it: the same spots, up to those in clipped parts */
	if (abs(r.blemish_count - n_true) > (int)fmax(1, 0.3 * n_true))
		fail_msg("%d spots found, about %d in the zone (density %.4f vs %.4f)",
			 r.blemish_count, n_true, r.param[FIT_BLEMISH_DENSITY_PER_MM2].value, truth);
	assert_true(r.param[FIT_BLEMISH_DENSITY_PER_MM2].identifiable);
	nacre_tables_free(&tab);
}

/* Clean grainy sphere `index` (luster 0.5) under perturb: the grain seen, and no spot found
 * in the usable zone. */
static void check_clean_grainy(uint64_t index, double grain, unsigned perturb, uint64_t seq)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct pearl_fit_result r;
	double truth;

	pearl_truth(index, 0.5, grain, 0, &t, &tab);
	assert_int_equal(pearl_fit_visible_blemish_density(&rig, &t.pearl, &truth), 0);
	assert_true(truth == 0);
	fit_truth(&t, &tab, NULL, NULL, perturb, seq, false, &r);
	assert_true(r.grain_tilt_rad > 0); /* the grain is there, and seen */
	assert_true(r.blemish_zone_mm2 > 10);
	if (r.blemish_count != 0)
		fail_msg("clean pearl %d, grain %.2f: %d spots found in %.1f mm² (%s)", (int)index,
			 grain, r.blemish_count, r.blemish_zone_mm2, pearl_fit_status_name(r.status));
	nacre_tables_free(&tab);
}

/* Spotted grainy sphere `index` (luster 0.5, 0.1 spots per mm²) under perturb, measured in
 * the silhouette (a spot at the limb would notch a lit outline): the spots found within twice
 * the Poisson error plus one of the truth's expected count in the usable zone; adds both to
 * the pooled *expect and *found. */
static void check_spotted_grainy(uint64_t index, double grain, unsigned perturb, uint64_t seq,
				 double *expect, int *found)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct pearl_fit_result r;
	double truth, n;

	pearl_truth(index, 0.5, grain, 0.1, &t, &tab);
	assert_int_equal(pearl_fit_visible_blemish_density(&rig, &t.pearl, &truth), 0);
	fit_truth(&t, &tab, NULL, NULL, perturb, seq, true, &r);
	assert_true(r.blemish_zone_mm2 > 10);
	n = truth * r.blemish_zone_mm2; /* the truth's spots expected in the usable zone */
	assert_true(n >= 2);
	if (!(fabs(r.blemish_count - n) <= 2 * sqrt(n) + 1))
		fail_msg("grain %.2f: %d spots found, %.1f expected in %.1f mm² (%s)", grain,
			 r.blemish_count, n, r.blemish_zone_mm2, pearl_fit_status_name(r.status));
	*expect += n;
	*found += r.blemish_count;
	nacre_tables_free(&tab);
}

/* The blemish estimate on grainy pearls, against the renderer's truth
 * (pearl_fit_visible_blemish_density: the spots whose centres lie in the zone). The grain's
 * bump and sheen leave a residual far above the noise; none of it may count as a spot: a
 * clean pearl reads clean (no spot found at all, the grade's clean bound being less than one
 * spot in the zone). Spotted grainy pearls: the spots found, pooled, match the truth's
 * expected count in the usable zone within twice its Poisson error (and each pearl within
 * twice its own plus one), so spots are neither invented nor lost to the grain. */
static void test_blemish_grain(void **state)
{
	const double clean_grain[2] = { 0.5, 0.85 }, spotted_grain[2] = { 0.4, 0.7 };
	double expect = 0;
	int found = 0;

	(void)state;
	for (int k = 0; k < 2; k++)
		check_clean_grainy(40 + k, clean_grain[k], NONE, 20 + k);
	for (int k = 0; k < 2; k++)
		check_spotted_grainy(50 + k, spotted_grain[k], NONE, 30 + k, &expect, &found);
	if (!(fabs(found - expect) <= 2 * sqrt(expect)))
		fail_msg("%d spots found on the spotted pearls, %.1f expected", found, expect);
}

/* The spots of sphere `pearl` (as the renderer places them) whose outward normal n has
 * n·v ≥ cos_min, v the direction to the rig's camera. */
static int spots_facing(const struct render_pearl *pearl, double cos_min)
{
	int n = render_blemish_count(pearl), seen = 0;
	double (*c)[3];

	assert_true(n >= 0);
	if (!n)
		return 0;
	c = malloc(sizeof(*c) * (size_t)n);
	assert_non_null(c);
	assert_int_equal(render_blemish_centres(pearl, n, c), n);
	for (int i = 0; i < n; i++) {
		double nw[3] = { 0, 0, 0 }, v[3], vv = 0, nv = 0;

		for (int k = 0; k < 3; k++)
			for (int j = 0; j < 3; j++)
				nw[k] += pearl->orientation[k][j] * c[i][j];
		for (int k = 0; k < 3; k++) {
			v[k] = rig.camera.position_mm[k] -
			       (pearl->position_mm[k] + 0.5 * pearl->diameter_mm * nw[k]);
			vv += v[k] * v[k];
		}
		for (int k = 0; k < 3; k++)
			nv += nw[k] * v[k] / sqrt(vv);
		seen += nv >= cos_min;
	}
	free(c);
	return seen;
}

/* fit_spd_invert3 against fit_spd_invert at n = 3, bit for bit: random B Bᵀ + ε I (ε from
 * 1 down to 0, rank 1 and 2 with ε = 0, and some not positive definite). */
static void test_spd_invert3(void **state)
{
	uint64_t u = 88172645463325252u;

	(void)state;
	for (int t = 0; t < 4000; t++) {
		double b[9], a[9], a3[9], eps = t % 4 == 0 ? 0 : pow(10, -(t % 17));
		int rank = t % 4 == 0 ? 1 + t % 3 : 3, r, r3;

		for (int k = 0; k < 9; k++) {
			u ^= u << 13;
			u ^= u >> 7;
			u ^= u << 17;
			b[k] = (double)(u >> 11) / 9007199254740992.0 - 0.5;
		}
		for (int i = 0; i < 3; i++)
			for (int j = 0; j < 3; j++) {
				a[i * 3 + j] = (i == j) * eps;
				for (int k = 0; k < rank; k++)
					a[i * 3 + j] += b[i * 3 + k] * b[j * 3 + k];
			}
		if (t % 50 == 7)
			a[4] = -a[4];
		memcpy(a3, a, sizeof(a));
		r = fit_spd_invert(a, 3);
		r3 = fit_spd_invert3(a3);
		assert_int_equal(r, r3);
		assert_memory_equal(a, a3, sizeof(a));
	}
}

/* The closing stages' shortcuts (fit_curvature's cached estimate, the texture directions'
 * images at the estimate kept, no second blemish search without candidates, the spot
 * search's window sums of its planes made separably from row sums) against those stages the
 * direct way (fit_post_direct): the same result bit for bit, on a spotted grainy pearl (its
 * candidates' tilt refilled and restored) and a clean one. */
static void test_closing_stages_kept(void **state)
{
	const double grain[2] = { 0.4, 0.5 }, density[2] = { 0.1, 0 };

	(void)state;
	for (int k = 0; k < 2; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r, r2;

		pearl_truth(50 - 10 * k, 0.5, grain[k], density[k], &t, &tab);
		fit_truth(&t, &tab, NULL, NULL, NONE, 30 - 10 * k, true, &r);
		assert_true(r.grain_tilt_rad > 0);
		fit_post_direct = 1;
		fit_truth(&t, &tab, NULL, NULL, NONE, 30 - 10 * k, true, &r2);
		fit_post_direct = 0;
		r2.seconds = r.seconds;
		assert_memory_equal(&r, &r2, sizeof(r));
		nacre_tables_free(&tab);
	}
}

/* Central spots on light bodies under a light grain, against the renderer's truth. The
 * per-pixel tilt, fitted first, takes up part of a spot's dimming (its pixels tilt to darken
 * the lights), which left such spots at β̂ 0.15–0.4, below the coverage floor, and missed
 * (bench_grade 60 none 2024: 3 of them; here two of the three pearls'). The first light-bodied (white, cream) pearls of the
 * test population with a spot facing the camera (n·v ≥ 0.85, well inside the zone and away
 * from its rim, where spots come out weak for other reasons), at a luster whose highlight
 * does not hide them: each such spot found, and no more spots than the truth has in the zone
 * with its rim (n·v ≥ cos 65°: the fitted zone's edge, at n·v = cos 60°, may fall a pixel
 * either side of a spot there). */
static void test_blemish_light_grain(void **state)
{
	int pearls = 0;

	(void)state;
	for (uint64_t index = 100; pearls < 3 && index < 200; index++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r;
		int central, zone;

		pearl_truth(index, 0.35, 0.25, 0.03, &t, &tab);
		central = spots_facing(&t.pearl, 0.85);
		/* the zone (60°) and its rim, which the fitted zone may place a pixel out */
		zone = spots_facing(&t.pearl, cos(65 * M_PI / 180));
		if ((t.family != SIM_BODY_WHITE && t.family != SIM_BODY_CREAM) || central < 1) {
			nacre_tables_free(&tab);
			continue;
		}
		fit_truth(&t, &tab, NULL, NULL, NONE, 100 + index, true, &r);
		if (getenv("FIT_DEBUG"))
			fprintf(stderr, "light grain %d: %s, %d found, %d central, %d in the zone\n",
				(int)index, pearl_fit_status_name(r.status), r.blemish_count, central,
				zone);
		assert_true(r.grain_tilt_rad > 0); /* the grain is there, and seen */
		if (!(r.blemish_count >= central && r.blemish_count <= zone))
			fail_msg("pearl %d, grain 0.25: %d spots found, %d facing the camera, %d in "
				 "the zone", (int)index, r.blemish_count, central, zone);
		pearls++;
		nacre_tables_free(&tab);
	}
	assert_int_equal(pearls, 3);
}

/* Spots under the highlight. A spot dims the highlight too (1 − β), so the values the
 * highlight dominates see it, within their variance's (BLEMISH_SPEC_REL × highlight)²; left
 * out of the spot's fit, as they were, a spot facing the camera under the ring light's
 * highlight on a dark body (where the highlight is most of every value) was missed
 * (bench_grade 40 none 77, pearl 34: its spot at n·v 0.99). That pearl (seed 77's draw,
 * its aragonite moved into the test's bank): each spot well inside the zone (n·v ≥ 0.7)
 * found, and no more than the truth has in the zone and its rim (test_blemish_light_grain's
 * bound). */
static void test_blemish_under_highlight(void **state)
{
	struct sim_population p77;
	struct nacre_table_spec spec;
	enum nacre_tables_source src;
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct pearl_fit_result r;
	int inside, zone, store_err;

	(void)state;
	sim_table_spec(&spec);
	sim_population_default(&p77);
	sim_population_draw(&p77, 77, 34, &t);
	assert_int_equal(t.pearl.shape, RENDER_SHAPE_SPHERE);
	assert_int_equal(t.family, SIM_BODY_DARK);
	t.nacre.periods = pop.nacre_periods;
	t.nacre.aragonite_nm = 360; /* in the test's bank */
	assert_int_equal(nacre_tables_get(&t.nacre, &spec, cache_dir, &tab, &src, &store_err), 0);
	inside = spots_facing(&t.pearl, 0.7);
	zone = spots_facing(&t.pearl, cos(65 * M_PI / 180));
	assert_true(spots_facing(&t.pearl, 0.95) >= 1);
	/* measured in the silhouette: the station's lit outline misses a dark pearl's limb */
	fit_truth(&t, &tab, NULL, NULL, NONE, 400, true, &r);
	if (getenv("FIT_DEBUG"))
		fprintf(stderr, "under highlight: %s, %d found, %d at n·v >= 0.7, %d in the zone\n",
			pearl_fit_status_name(r.status), r.blemish_count, inside, zone);
	if (!(r.blemish_count >= inside && r.blemish_count <= zone))
		fail_msg("dark pearl: %d spots found, %d at n·v >= 0.7, %d in the zone",
			 r.blemish_count, inside, zone);
	nacre_tables_free(&tab);
}

/* Smooth pearls with spots: the first tilt step explains nothing, so a pearl is called smooth
 * and keeps its smooth fit's roughness, which spots on or about the highlight bias (Huber's
 * weights take only part of it out); with spots found, the roughness is searched again
 * without their pixels. Three spheres of m 0.1323, no grain, 0.1 spots/mm² (pearl_truth 24,
 * 25, 29; their 6–9 spots), whose smooth fits were the most biased of 40: ln m 0.0083, 0.021,
 * 0.017 off without the refit, 0.0008, 0.0008, 0.0015 with it. (Seed
 * 15015's pearl 26 under config/sim.ini, one spot: m 0.147 for 0.131, then 0.135.) */
static void test_spot_on_smooth_highlight(void **state)
{
	const int index[3] = { 24, 25, 29 };

	(void)state;
	for (int k = 0; k < 3; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r;
		double err_ln_m;

		pearl_truth((uint64_t)index[k], 0.5, 0.0, 0.1, &t, &tab);
		fit_truth(&t, &tab, NULL, NULL, NONE, 26, false, &r);
		err_ln_m = log(r.param[FIT_ROUGHNESS_M].value / t.pearl.roughness_m);
		assert_int_equal(r.status, FIT_OK);
		assert_true(r.blemish_count >= 1);
		assert_true(r.grain_tilt_rad == 0); /* called smooth */
		if (!(fabs(err_ln_m) < 0.005))
			fail_msg("pearl %d: m %.4f for %.4f (ln m %+.4f off, %d spots)", index[k],
				 r.param[FIT_ROUGHNESS_M].value, t.pearl.roughness_m, err_ln_m,
				 r.blemish_count);
		nacre_tables_free(&tab);
	}
}

/* The fit's noise of an 8-bit source for one test, the sensor's back after it. */
static struct pearl_fit_rig sensor_rig;

static int jpeg_rig_setup(void **state)
{
	(void)state;
	sensor_rig = rig;
	rig.noise_gain += GRADER_SRGB8_NOISE_GAIN;
	return 0;
}

static int jpeg_rig_teardown(void **state)
{
	(void)state;
	rig = sensor_rig;
	return 0;
}

/* Photos arrive as JPEG (`pearlrig grade DIR` reads <pattern>.jpg): its 8 × 8 blocks'
 * quantisation error, a texture no fit models, must not read as spots. It did on clean
 * grainy pearls (seed 77's pearl 3 under `evaluate --perturb jpeg:85`: clean, read heavily
 * spotted; here pearls 206 and 207, 2 spots each): a block's error made a first-pass
 * candidate, and with its surround's tilt in place of its own the grain's bump there dimmed
 * the lights about as a spot would for the search that counts. The fit's noise is an 8-bit
 * source's, as the grader's (GRADER_SRGB8_NOISE_GAIN). Clean grainy spheres: no spot found.
 * Spotted grainy ones (test_blemish_grain's truths) under the same JPEG: the spots found as
 * test_blemish_grain asks (each pearl and pooled), so the test that rejects the grain's bumps
 * does not reject spots. */
static void test_blemish_jpeg(void **state)
{
	const uint64_t clean[2] = { 206, 207 };
	const double spotted_grain[2] = { 0.4, 0.7 };
	double expect = 0;
	int found = 0;

	(void)state;
	for (int k = 0; k < 2; k++)
		check_clean_grainy(clean[k], 0.65, JPEG85, 300 + k);
	for (int k = 0; k < 2; k++)
		check_spotted_grainy(50 + k, spotted_grain[k], JPEG85, 310 + k, &expect, &found);
	if (!(fabs(found - expect) <= 2 * sqrt(expect)))
		fail_msg("%d spots found on the spotted pearls under JPEG, %.1f expected", found,
			 expect);
}

/* The grain's sheen (a grey albedo that follows the grain's noise) on a golden body, whose
 * blue is low: a tilt cannot make its colour, so unless the residual test allows for it a
 * clean, fully graded grainy golden pearl would read as a misfit (here: reduced chi-square
 * 4.12 with the tilt alone, above the limit 4; 2.83 with the sheen). It must be gradable, with
 * its luster, size and nacre right; the albedo within 20 % (a grainy body's fitted albedo
 * runs high: 0.160 for 0.135 in green at luster 0.3, grain 0.8, more than the mean sheen the truth adds; open). */
static void test_grain_sheen_golden(void **state)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct pearl_fit_result r;
	uint64_t index = 0;

	(void)state;
	for (;; index++) {
		sim_population_draw(&pop, 11, index, &t);
		if (t.family == SIM_BODY_GOLDEN)
			break;
	}
	pearl_truth(index, 0.05, 0.95, 0, &t, &tab); /* rough and grainy: the sheen near its largest */
	assert_true(t.pearl.grain_sheen > 0);
	fit_truth(&t, &tab, NULL, NULL, NONE, 60, false, &r);
	check_fit_tol(&t, &r, 0.2);
	nacre_tables_free(&tab);
}

/* A lustrous pearl under heavy grain: the grain's broadening can take up the whole of the
 * highlight's width, and then no roughness is left to tell. Never a confident luster far
 * from the truth: either not identifiable, or within 4 standard errors. The pearl it
 * happened to in bench_grade (1 none 2024 127: luster 0.80, grain 0.96, read "excellent" at
 * confidence 0.74 when the floored correction left κ's spread no error; here, on this
 * rig's bank, it ends high residual either way), and one of the test population under the
 * same grain. A property check, not a reproduction: both pass without the floor's fix. */
static void test_grain_hides_roughness(void **state)
{
	struct sim_population p2024;
	struct nacre_table_spec spec;
	enum nacre_tables_source src;
	int store_err;

	(void)state;
	sim_table_spec(&spec);
	sim_population_default(&p2024);
	for (int k = 0; k < 2; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r;
		double l_err, l_sd;

		if (k == 0) {
			sim_population_draw(&p2024, 2024, 127, &t);
			assert_int_equal(t.pearl.shape, RENDER_SHAPE_SPHERE);
			t.nacre.aragonite_nm = 360; /* in the test's bank */
			assert_int_equal(nacre_tables_get(&t.nacre, &spec, cache_dir, &tab, &src,
							  &store_err), 0);
		} else {
			pearl_truth(0, 0.8, 0.96, 0, &t, &tab);
		}
		fit_truth(&t, &tab, NULL, NULL, NONE, 80 + k, k == 0, &r);
		l_err = luster_of(r.param[FIT_ROUGHNESS_M].value) - t.luster;
		l_sd = r.ln_roughness_stderr / log(7.0);
		if (getenv("FIT_DEBUG"))
			fprintf(stderr, "grain hides: %s l %+.3f +- %.3f (m %.4f, fit %.4f, tilt "
				"%.3f)\n", pearl_fit_status_name(r.status), l_err, l_sd,
				r.param[FIT_ROUGHNESS_M].value, r.roughness_fit_m, r.grain_tilt_rad);
		if (r.status == FIT_OK && !(fabs(l_err) <= 4 * l_sd))
			fail_msg("luster off by %.3f with stderr %.3f: a confident wrong luster",
				 l_err, l_sd);
		if (r.status == FIT_NOT_IDENTIFIABLE)
			assert_false(r.param[FIT_ROUGHNESS_M].identifiable);
		nacre_tables_free(&tab);
	}
}

/* Photos as JPEG, with the compression error the grader reads from the file (jpeg_error.h).
 * The quantisation takes the fine detail of a grainy highlight, its glints, which the
 * grain's tilt explains on an uncompressed frame, so the highlight reads broader (seed 14014's
 * heavy-grain pearls under `evaluate --perturb jpeg:85`: m 0.072 read 0.155 with ln m's
 * standard error 0.06), and the full-resolution refit, whose detail within a block is what
 * the quantisation took, read a sharp highlight sharper still (that seed's pearl 10, grain
 * 0.14: m 0.059 read 0.034, standard error 0.045). So JPEG frames get no refit and the
 * grain's part is taken out with JPEG's κ (pearl_fit_grain_kappa). Lustrous spheres from
 * slight to heavy grain: a graded luster within 3 standard errors (before: grain 0.15 read 3.9
 * standard errors smooth after its refit), or the roughness not identifiable; the result
 * says the frames were JPEGs and were not refitted. */
static void test_jpeg_grain_roughness(void **state)
{
	const double grain[4] = { 0.15, 0.3, 0.6, 0.9 };

	(void)state;
	for (int k = 0; k < 4; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r;
		struct image fr[NPAT];
		struct jpeg_error je[NPAT];
		struct pearl_fit_input in;
		double l_err, l_sd;

		pearl_truth(70 + k, 0.8, grain[k], 0, &t, &tab);
		make_frames(&t, &tab, NULL, NULL, NONE, 320 + k, fr);
		for (int p = 0; p < NPAT; p++) {
			void *jpeg = NULL;
			size_t len = 0;

			assert_int_equal(image_jpeg_roundtrip_keep(&fr[p], 85, &jpeg, &len, NULL, 0), 0);
			assert_int_equal(jpeg_error_from_memory(jpeg, len, &je[p], NULL, 0), 0);
			free(jpeg);
		}
		make_input(fr, &in);
		for (int p = 0; p < NPAT; p++)
			in.jpeg_error[p] = &je[p];
		assert_int_equal(pearl_fit(&rig, &bank, &in, NULL, &r), 0);
		l_err = luster_of(r.param[FIT_ROUGHNESS_M].value) - t.luster;
		l_sd = r.ln_roughness_stderr / log(7.0);
		if (getenv("FIT_DEBUG"))
			fprintf(stderr, "jpeg grain %.2f: %s l %+.3f +- %.3f (m %.4f / %.4f, fit %.4f, "
				"tilt %.3f) %s\n", grain[k], pearl_fit_status_name(r.status), l_err,
				l_sd, r.param[FIT_ROUGHNESS_M].value, t.pearl.roughness_m,
				r.roughness_fit_m, r.grain_tilt_rad, r.reason);
		assert_true(r.jpeg_frames);
		assert_false(r.roughness_full_res);
		assert_double_equal(r.jpeg_luma_scale, 0.3, 0.02); /* quality 85's table */
		{
			struct pearl_fit_options o;
			double kj, kj_sd;

			pearl_fit_options_default(&o);
			pearl_fit_grain_kappa(&o, r.jpeg_luma_scale, &kj, &kj_sd);
			assert_double_equal(r.grain_kappa, kj, 0);
			assert_double_equal(r.grain_kappa_sd, kj_sd, 0);
			assert_true(kj > o.grain_kappa);
		}
		if (r.status == FIT_OK && !(fabs(l_err) <= 3 * l_sd))
			fail_msg("grain %.2f: luster off by %.3f with stderr %.3f under JPEG", grain[k],
				 l_err, l_sd);
		if (k == 0) {
			/* the thickness's model error on JPEG frames is aragonite_model_sd_jpeg_nm's,
			 * in place of the plain frames' (set far off here to show it unused) */
			struct pearl_fit_options o1, o0;
			struct pearl_fit_result r1, r0;
			double sd1, sd0;

			pearl_fit_options_default(&o1);
			o1.aragonite_model_sd_nm = 7;
			o0 = o1;
			o0.aragonite_model_sd_jpeg_nm = 0;
			assert_int_equal(pearl_fit(&rig, &bank, &in, &o1, &r1), 0);
			assert_int_equal(pearl_fit(&rig, &bank, &in, &o0, &r0), 0);
			sd1 = r1.param[FIT_ARAGONITE_NM].stderr_;
			sd0 = r0.param[FIT_ARAGONITE_NM].stderr_;
			assert_double_equal(r1.param[FIT_ARAGONITE_NM].value,
					    r.param[FIT_ARAGONITE_NM].value, 0);
			assert_double_equal(sd1, r.param[FIT_ARAGONITE_NM].stderr_, 0);
			if (isfinite(sd0))
				assert_double_equal(sd1 * sd1, sd0 * sd0 + 1.5 * 1.5, 1e-9);
		}
		if (r.status == FIT_NOT_IDENTIFIABLE)
			assert_false(r.param[FIT_ROUGHNESS_M].identifiable);
		for (int p = 0; p < NPAT; p++)
			jpeg_error_free(&je[p]);
		free_frames(fr);
		nacre_tables_free(&tab);
	}
}

/* JPEG's κ: the plain κ without a JPEG or at a table no coarser than the onset; beyond it
 * κ² grows by the gain per unit of scale, the spread with κ (κ_sd / κ kept). */
static void test_grain_kappa_jpeg(void **state)
{
	struct pearl_fit_options o;
	double k, k_sd, s;

	(void)state;
	pearl_fit_options_default(&o);
	o.grain_kappa = 0.5;
	o.grain_kappa_sd = 0.3;
	o.grain_kappa_jpeg_gain = 1.2;
	o.grain_kappa_jpeg_onset = 0.1;
	pearl_fit_grain_kappa(&o, 0, &k, &k_sd);
	assert_double_equal(k, 0.5, 1e-15);
	assert_double_equal(k_sd, 0.3, 1e-15);
	pearl_fit_grain_kappa(&o, 0.1, &k, &k_sd);
	assert_double_equal(k, 0.5, 1e-15);
	s = 0.8;
	pearl_fit_grain_kappa(&o, s, &k, &k_sd);
	assert_double_equal(k * k, 0.25 + 1.2 * (s - 0.1), 1e-12);
	assert_double_equal(k_sd / k, 0.6, 1e-12);
}

/* The grain's tilt over a highlight it resolves. A grain whose features (2 mm) are several
 * times the highlight's width (≈ 0.6 mm on this 8 mm pearl at m ≈ 0.08) tilts a highlight's
 * pixels nearly alike: it moves and bends the lobe but hardly broadens it, so in that limit
 * a fit that sees the tilt on the highlight's own pixels renders the frames' highlight, and
 * its smooth roughness (before the grain's part is taken out) is the truth's. The bound: less
 * than a third of the broadening the whole tilt would give a fast grain, m_fit² = m² + 2 σ_t²
 * (slopes add in quadrature). A tilt estimated from the diffuse shading alone, the highlight's
 * values left out, sees the tilt poorly there (two lights of four under this plan). No
 * sheen: a tilt's signature only. */
static void test_grain_tilt_on_highlight(void **state)
{
	double luster[2] = { 0.75, 0.7 };

	(void)state;
	for (int k = 0; k < 2; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r;
		double m, st, full, got;

		pearl_truth(60 + k, luster[k], 0.8, 0, &t, &tab);
		t.pearl.grain_size_mm = 2.0;
		t.pearl.grain_sheen = 0;
		fit_truth(&t, &tab, NULL, NULL, NONE, 90 + k, false, &r);
		m = t.pearl.roughness_m;
		st = r.grain_tilt_rad;
		full = 0.5 * log1p(2 * st * st / (m * m));
		got = log(r.roughness_fit_m / m);
		if (getenv("FIT_DEBUG"))
			fprintf(stderr, "tilt on highlight: %s m %.4f fit %.4f tilt %.3f: ln %+.3f "
				"(whole tilt %.3f)\n", pearl_fit_status_name(r.status), m,
				r.roughness_fit_m, st, got, full);
		assert_true(st > 0.02); /* the grain is there, and seen */
		if (!(fabs(got) < full / 3))
			fail_msg("smooth fit's ln m off by %+.3f; the whole tilt would broaden it by "
				 "%.3f", got, full);
		nacre_tables_free(&tab);
	}
}

/* The grain's tilt at the frames' full resolution (grain_full_res, off by default). At the
 * fit's downsample the tilt is one value a 2 × 2 block and what it leaves there broadens the
 * highlight, so the smooth roughness (before the grain's part is taken out) reads high:
 * m_fit² = m² + 2 (κ σ_t)². With the tilt refitted at full resolution less is left: the
 * broadening the truth implies, ln(m_fit / m), must come out smaller than at the downsample
 * on the pearls together, and each pearl's corrected roughness within 0.1 in ln m of the
 * truth (a quarter of a luster class, 0.39 in ln m) where it is identifiable. Either way
 * (the default too, whose κ's spread must cover what the downsample leaves) within 2.5 of
 * its standard errors. Grainy spheres of the sim's grain size. */
static void test_grain_full_res(void **state)
{
	const uint64_t index[3] = { 70, 71, 72 };
	const double luster[3] = { 0.75, 0.6, 0.45 };
	double broad[2] = { 0, 0 };

	(void)state;
	for (int k = 0; k < 3; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		double m;

		pearl_truth(index[k], luster[k], 0.9, 0, &t, &tab);
		m = t.pearl.roughness_m;
		for (int full = 0; full < 2; full++) {
			struct pearl_fit_options o;
			struct pearl_fit_result r;
			double err;

			pearl_fit_options_default(&o);
			o.grain_full_res = full;
			fit_truth_options(&t, &tab, NULL, NULL, NONE, 100 + k, false, &o, &r);
			err = log(r.param[FIT_ROUGHNESS_M].value / m);
			if (getenv("FIT_DEBUG"))
				fprintf(stderr, "full res %d: %s m %.4f fit %.4f corrected %.4f tilt "
					"%.3f: ln %+.3f stderr %.3f\n", full,
					pearl_fit_status_name(r.status), m, r.roughness_fit_m,
					r.param[FIT_ROUGHNESS_M].value, r.grain_tilt_rad, err,
					r.ln_roughness_stderr);
			assert_true(r.grain_tilt_rad > 0.03); /* the grain is there, and seen */
			broad[full] += log(r.roughness_fit_m / m);
			/* identifiable: within a quarter class; else the stderr covers it */
			if (full && r.param[FIT_ROUGHNESS_M].identifiable && !(fabs(err) < 0.1))
				fail_msg("pearl %d: ln m off by %+.3f at full resolution", k, err);
			if (!(fabs(err) <= 2.5 * r.ln_roughness_stderr))
				fail_msg("pearl %d: ln m off by %+.3f, stderr %.3f", k, err,
					 r.ln_roughness_stderr);
		}
		nacre_tables_free(&tab);
	}
	if (!(broad[1] < broad[0]))
		fail_msg("broadening %.3f at full resolution, %.3f at the downsample", broad[1],
			 broad[0]);
}

/* Images the model does not contain: a colour cast and 8-bit quantisation. Either the fit
 * still recovers the pearl, or it says it cannot: never a confident wrong luster, size or
 * nacre. */
static void test_perturbed_frames(void **state)
{
	const unsigned kinds[2] = { CAST, JPEG_LIKE };

	(void)state;
	for (int k = 0; k < 2; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r;

		pearl_truth(12 + k, 0.7, 0.2, 0, &t, &tab);
		fit_truth(&t, &tab, NULL, NULL, kinds[k], 10 + k, false, &r);
		/* a cast is a redder pearl to any fit (the albedo takes the red the cast added to
		 * every component, so more than the cast's 8 %: the white calibration is what
		 * catches it); the luster, the size and the nacre must hold */
		if (r.status == FIT_OK)
			check_fit_tol(&t, &r, kinds[k] == CAST ? INFINITY : 0.1);
		else
			assert_true(r.reason[0]);
		nacre_tables_free(&tab);
	}
}

/* The pearl's orientation: its axis (the renderer's local z) leaning lean_deg out of the image
 * plane towards the camera (+z), its projection on the image plane at az_deg from x. */
static void orient_axis(double lean_deg, double az_deg, double r[3][3])
{
	double l = lean_deg * M_PI / 180, a = az_deg * M_PI / 180;
	double u[3] = { cos(l) * cos(a), cos(l) * sin(a), sin(l) };
	double ax[3] = { -u[1], u[0], 0 }, n = hypot(ax[0], ax[1]); /* z × u */

	for (int k = 0; k < 3; k++)
		ax[k] /= n;
	render_rotation_axis_angle(ax, acos(u[2]) * 180 / M_PI, r);
}

/* Pearl `index` (pearl_truth, luster and grain 0.3) of the given shape, ratio and taper, its
 * axis as orient_axis's; its tables into *tab (nacre_tables_free). */
static void shape_truth(uint64_t index, double luster, enum render_shape shape, double ratio,
			double taper, double lean_deg, double az_deg, struct sim_pearl_truth *t,
			struct nacre_tables *tab)
{
	pearl_truth(index, luster, 0.3, 0, t, tab);
	t->pearl.shape = shape;
	t->pearl.axis_ratio = ratio;
	t->pearl.taper = taper;
	orient_axis(lean_deg, az_deg, t->pearl.orientation);
}

/* shape_truth's pearl fitted (fit_truth: frames seq, the station's measurement from the
 * backlit silhouette when silhouette) into *r; the cosine between the fitted and the true
 * axis. */
static double fit_shape(uint64_t index, double luster, enum render_shape shape, double ratio,
			double taper, double lean_deg, double az_deg, uint64_t seq, bool silhouette,
			struct sim_pearl_truth *t, struct pearl_fit_result *r)
{
	struct nacre_tables tab;
	double dot = 0;

	shape_truth(index, luster, shape, ratio, taper, lean_deg, az_deg, t, &tab);
	fit_truth(t, &tab, NULL, NULL, NONE, seq, silhouette, r);
	for (int q = 0; q < 3; q++)
		dot += r->pearl.orientation[q][2] * t->pearl.orientation[q][2];
	nacre_tables_free(&tab);
	return dot;
}

/* A shape the model does not have: the fit without the lean (fit_lean false) takes an oval
 * pearl whose axis leans 45° out of the image plane (its outline an ellipse of ratio ≈ 1.15)
 * for a spheroid in the plane. The grain's tilt field takes up the shading's misfit as a tilt
 * smooth over the whole pearl, and the fit says so instead of grading it; a grainy sphere's
 * field has no such part. */
static void test_shape_not_the_models(void **state)
{
	const double axis[3] = { 1, 0, 0 };
	double sphere_tilt = 0;
	struct pearl_fit_options opt;

	(void)state;
	pearl_fit_options_default(&opt);
	opt.fit_lean = false;
	for (int k = 0; k < 2; k++) {
		struct sim_pearl_truth t;
		struct nacre_tables tab;
		struct pearl_fit_result r;
		struct image fr[NPAT];
		struct pearl_fit_input in;

		pearl_truth(20 + k, 0.4, k ? 0.3 : 0.8, 0, &t, &tab);
		if (k) {
			t.pearl.shape = RENDER_SHAPE_OVAL;
			t.pearl.axis_ratio = 1.3;
			render_rotation_axis_angle(axis, 45, t.pearl.orientation);
		}
		make_frames(&t, &tab, NULL, NULL, NONE, 30 + k, fr);
		make_input(fr, &in);
		assert_int_equal(pearl_fit(&rig, &bank, &in, &opt, &r), 0);
		free_frames(fr);
		if (getenv("FIT_DEBUG"))
			fprintf(stderr, "shape: %s %s tilt %.3f grain %.3f\n",
				pearl_fit_status_name(r.status), r.reason, r.shape_tilt_rad,
				r.grain_tilt_rad);
		if (!k) {
			/* the grainy sphere (grain tilt ≈ 0.08 rad): graded, its field's smooth
			 * part small against the limit */
			check_fit(&t, &r);
			sphere_tilt = r.shape_tilt_rad;
			assert_true(sphere_tilt < 0.5 * (0.02 + 0.15 * r.grain_tilt_rad));
		} else {
			assert_int_equal(r.status, FIT_HIGH_RESIDUAL);
			assert_non_null(strstr(r.reason, "shape"));
			assert_true(r.shape_tilt_rad > 3 * sphere_tilt);
		}
		nacre_tables_free(&tab);
	}
}

/* Spheroids leaning out of the image plane, which their outlines cannot tell (fit_search_lean,
 * fit_search_end_on): an oval leaning 45° and 70° (its outline near-round, ratio 1.05), a button
 * leaning away from the camera (its elliptical outline the station takes for an oval's), an
 * oval and a button seen along their axes and one 65° off it (round outlines), and a sphere.
 * Each is fitted with its own shape, ratio and axis (up to the axis's sign) and graded as a
 * sphere would be (check_fit); the smooth part of the grain's tilt field stays within the
 * limit that refuses the model without the lean (test_shape_not_the_models). End-on, only the
 * shading's curvature tells the ratio, and less sharply. */
static void test_spheroid_lean(void **state)
{
	const struct {
		enum render_shape shape;
		double ratio, lean_deg, az_deg, ratio_tol;
	} c[] = {
		{ RENDER_SHAPE_OVAL, 1.3, 45, 0, 0.03 },
		{ RENDER_SHAPE_OVAL, 1.3, 70, 0, 0.03 },
		{ RENDER_SHAPE_BUTTON, 0.7, -20, 110, 0.03 },
		{ RENDER_SHAPE_OVAL, 1.3, 90, 0, 0.08 },
		{ RENDER_SHAPE_BUTTON, 0.75, 90, 0, 0.05 },
		{ RENDER_SHAPE_BUTTON, 0.85, 65, 200, 0.05 },
		{ RENDER_SHAPE_SPHERE, 1, 0, 0, 0 },
	};

	(void)state;
	for (size_t k = 0; k < sizeof(c) / sizeof(c[0]); k++) {
		struct sim_pearl_truth t;
		struct pearl_fit_result r;
		double dot, axis_err_deg;

		dot = fit_shape(40 + k, 0.4 + 0.05 * k, c[k].shape, c[k].ratio, 0, c[k].lean_deg,
				c[k].az_deg, 50 + k, false, &t, &r);
		axis_err_deg = acos(fmin(1, fabs(dot))) * 180 / M_PI;
		if (getenv("FIT_DEBUG"))
			fprintf(stderr, "lean %zu: shape %d ratio %.3f/%.3f axis off %.1f deg tilt %.3f\n",
				k, (int)r.pearl.shape, r.pearl.axis_ratio, c[k].ratio, axis_err_deg,
				r.shape_tilt_rad);
		check_fit(&t, &r);
		assert_int_equal(r.pearl.shape, c[k].shape);
		assert_true(fabs(r.pearl.axis_ratio - c[k].ratio) <= c[k].ratio_tol);
		if (c[k].shape != RENDER_SHAPE_SPHERE)
			assert_true(axis_err_deg < 3);
		assert_true(r.shape_tilt_rad < 0.02);
	}
}

/* Drops (fit_search_taper): a spheroid tapered along its axis, r(u) = r_s(u) (1 + τ u_z), in the
 * image plane and leaning out of it, either end the fat one, near-round (ratio 1.1) and
 * elongated, is fitted as a drop, graded as a sphere would be (check_fit), with the truth's
 * taper within 0.05 (half the least the sim's feeder makes, and grader.c's DROP_TAPER_MIN: the
 * class is never in doubt) with its sign along the fitted axis (the taper of −u is −τ), the
 * ratio within 0.03 and the axis within 4° (test_spheroid_lean's 3°, and a degree for the
 * near-round outline's orientation); an oval leaning 20° and a sphere stay untapered. */
static void test_drop_taper(void **state)
{
	const struct {
		enum render_shape shape;
		double ratio, taper, lean_deg, az_deg;
	} c[] = {
		{ RENDER_SHAPE_DROP, 1.2, 0.2, 0, 30 },
		{ RENDER_SHAPE_DROP, 1.1, -0.25, 0, 120 },
		{ RENDER_SHAPE_DROP, 1.25, 0.2, 40, 0 },
		{ RENDER_SHAPE_DROP, 1.15, -0.15, -30, 200 },
		{ RENDER_SHAPE_OVAL, 1.2, 0, 20, 60 },
		{ RENDER_SHAPE_SPHERE, 1, 0, 0, 0 },
	};

	(void)state;
	for (size_t k = 0; k < sizeof(c) / sizeof(c[0]); k++) {
		struct sim_pearl_truth t;
		struct pearl_fit_result r;
		double dot, axis_err_deg, taper;

		dot = fit_shape(60 + k, 0.4 + 0.05 * k, c[k].shape, c[k].ratio, c[k].taper,
				c[k].lean_deg, c[k].az_deg, 70 + k, true, &t, &r);
		axis_err_deg = acos(fmin(1, fabs(dot))) * 180 / M_PI;
		taper = r.pearl.shape == RENDER_SHAPE_DROP ? (dot < 0 ? -1 : 1) * r.pearl.taper : 0;
		if (getenv("FIT_DEBUG"))
			fprintf(stderr, "drop %zu: shape %d ratio %.3f/%.3f taper %.3f/%.3f axis off "
				"%.1f deg tilt %.3f\n", k, (int)r.pearl.shape, r.pearl.axis_ratio,
				c[k].ratio, taper, c[k].taper, axis_err_deg, r.shape_tilt_rad);
		check_fit(&t, &r);
		assert_int_equal(r.pearl.shape, c[k].shape);
		assert_true(fabs(taper - c[k].taper) <= 0.05);
		if (c[k].shape != RENDER_SHAPE_SPHERE) {
			assert_true(fabs(r.pearl.axis_ratio - c[k].ratio) <= 0.03);
			assert_true(axis_err_deg < 4);
		}
	}
}

/* The drop's gate (pearl_fit_options.drop_min_asymmetry): the station's silhouette of a drop
 * of the sim feeder's least taper (±0.1) and least to most elongated (1.05, 1.3), in the image
 * plane and leaning up to 60° out of it, either end the fat one, is skewed at least that much
 * wherever the station does not call it round (then it is fitted as a sphere, no drop
 * searched: the least elongated leaning 60°); an oval's, an ellipse's, is not (its skewness 0
 * but for the pixels). */
static void test_drop_asymmetry(void **state)
{
	const double ratio[] = { 1.05, 1.1, 1.3 }, lean_deg[] = { 0, 30, 45, 60 };
	const double taper[] = { -0.1, 0, 0.1 };
	struct pearl_fit_options o;
	int k = 0, rounds = 0;

	(void)state;
	pearl_fit_options_default(&o);
	for (size_t a = 0; a < sizeof(ratio) / sizeof(ratio[0]); a++)
		for (size_t b = 0; b < sizeof(lean_deg) / sizeof(lean_deg[0]); b++)
			for (size_t c = 0; c < sizeof(taper) / sizeof(taper[0]); c++, k++) {
				struct sim_pearl_truth t;
				struct nacre_tables tab;
				struct pearl_fit_input in;

				shape_truth(90 + k, 0.5,
					    taper[c] != 0 ? RENDER_SHAPE_DROP : RENDER_SHAPE_OVAL,
					    ratio[a], taper[c], lean_deg[b], 40 * k, &t, &tab);
				memset(&in, 0, sizeof(in));
				measure_silhouette(&t, &tab, &in);
				if (getenv("FIT_DEBUG"))
					fprintf(stderr, "ratio %.2f lean %2.0f taper %+.1f: asymmetry "
						"%.4f roundness %.3f shape %s\n", ratio[a], lean_deg[b],
						taper[c], in.measurement.asymmetry,
						in.measurement.roundness,
						vision_shape_name(in.measurement.shape));
				if (in.measurement.shape == SHAPE_ROUND)
					rounds++; /* fitted as a sphere: no drop searched */
				else if (taper[c] != 0)
					assert_true(in.measurement.asymmetry >= o.drop_min_asymmetry);
				else
					assert_true(in.measurement.asymmetry < o.drop_min_asymmetry);
				nacre_tables_free(&tab);
			}
	assert_true(rounds <= 3);
}

/* A drop seen near end-on (fit_search_end_on_drop): its outline is nearly round and is the
 * drop's widest cross-section, up to 5 % wider than its equator, so a sphere fitted to it is
 * that much too big, and its shading's misfit goes into the roughness (bench_grade's pearl 31:
 * diameter +0.30 mm, luster 16 standard errors off, graded). Either end towards the camera,
 * its axis 10–14° from the line of sight: each fit is either not graded or has the truth's
 * diameter within 3 of its standard errors and its luster within 3 of its; and the diameters
 * of the fits graded are within 0.1 mm of the truth on average. The first drop over three
 * noise draws: along the valley of ratio, taper and tilt its diameter moves with the noise
 * (+0.03 to +0.13 mm over six draws, one or two of them past 0.1; its standard error 0.07),
 * so one draw's diameter decides nothing; the second's is within 0.04 on every draw. */
static void test_drop_end_on(void **state)
{
	const struct {
		double ratio, taper, lean_deg, az_deg;
		int draws;
	} c[] = {
		{ 1.11, -0.3, 76, 110, 3 },
		{ 1.2, 0.25, 80, 20, 1 },
	};

	(void)state;
	for (size_t k = 0; k < sizeof(c) / sizeof(c[0]); k++) {
		double d_sum = 0;
		int graded = 0;

		for (int draw = 0; draw < c[k].draws; draw++) {
			struct sim_pearl_truth t;
			struct pearl_fit_result r;
			double d_err, d_sd, l_err, l_sd;

			fit_shape(120 + k, 0.8, RENDER_SHAPE_DROP, c[k].ratio, c[k].taper,
				  c[k].lean_deg, c[k].az_deg, draw ? 300 + 3 * draw + k : 130 + k, true,
				  &t, &r);
			d_err = r.param[FIT_DIAMETER_MM].value - t.pearl.diameter_mm;
			d_sd = r.param[FIT_DIAMETER_MM].stderr_;
			l_err = luster_of(r.param[FIT_ROUGHNESS_M].value) - t.luster;
			l_sd = r.ln_roughness_stderr / log(7.0);
			if (getenv("FIT_DEBUG"))
				fprintf(stderr, "end-on drop %zu draw %d: %s %s shape %d ratio %.3f "
					"taper %.3f diameter %+.3f ± %.3f mm luster %+.3f ± %.3f\n", k,
					draw, pearl_fit_status_name(r.status), r.reason,
					(int)r.pearl.shape, r.pearl.axis_ratio, r.pearl.taper, d_err, d_sd,
					l_err, l_sd);
			if (r.status != FIT_OK)
				continue;
			assert_true(fabs(d_err) <= 3 * d_sd);
			assert_true(fabs(l_err) <= 3 * l_sd);
			d_sum += d_err;
			graded++;
		}
		if (graded)
			assert_true(fabs(d_sum / graded) <= 0.1);
	}
}

/* A baroque outline is not fitted: the station's shape class says the model cannot take it. */
static void test_baroque_not_fitted(void **state)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct image fr[NPAT];
	struct pearl_fit_input in;
	struct pearl_fit_result r;

	(void)state;
	pearl_truth(22, 0.4, 0.3, 0, &t, &tab);
	t.pearl.shape = RENDER_SHAPE_BAROQUE;
	t.pearl.relief_amplitude = 0.18;
	t.pearl.relief_seed = 7;
	make_frames(&t, &tab, NULL, NULL, NONE, 32, fr);
	make_input(fr, &in);
	assert_true(in.measurement.shape == SHAPE_SEMI_BAROQUE ||
		    in.measurement.shape == SHAPE_BAROQUE);
	assert_int_equal(pearl_fit(&rig, &bank, &in, NULL, &r), 0);
	assert_int_equal(r.status, FIT_SHAPE_NOT_MODELLED);
	assert_non_null(strstr(r.reason, "baroque"));
	free_frames(fr);
	nacre_tables_free(&tab);
}

static void test_bad_input(void **state)
{
	struct pearl_fit_input in;
	struct pearl_fit_result r;
	struct nacre_bank empty = { 0 };
	struct image fr[NPAT];
	struct pearl_fit_options o;

	(void)state;
	memset(&in, 0, sizeof(in));
	assert_int_equal(pearl_fit(NULL, &bank, &in, NULL, &r), -EINVAL);
	assert_int_equal(pearl_fit(&rig, &bank, &in, NULL, NULL), -EINVAL);
	pearl_fit_options_default(&o);
	o.downsample = 0;
	assert_int_equal(pearl_fit(&rig, &bank, &in, &o, &r), -EINVAL);
	pearl_fit_options_default(&o);
	o.grain_kappa = 2.5;
	assert_int_equal(pearl_fit(&rig, &bank, &in, &o, &r), -EINVAL);
	/* frames missing */
	in.frame_count = NPAT;
	assert_int_equal(pearl_fit(&rig, &bank, &in, NULL, &r), 0);
	assert_int_equal(r.status, FIT_BAD_INPUT);
	/* an empty bank */
	for (int p = 0; p < NPAT; p++) {
		assert_int_equal(image_init(&fr[p], W, H, 3), 0);
		in.frames[p] = &fr[p];
	}
	assert_int_equal(pearl_fit(&rig, &empty, &in, NULL, &r), 0);
	assert_int_equal(r.status, FIT_BAD_INPUT);
	/* a frame of the wrong size */
	image_free(&fr[1]);
	assert_int_equal(image_init(&fr[1], W / 2, H, 3), 0);
	in.measurement.pearl_count = 1;
	assert_int_equal(pearl_fit(&rig, &bank, &in, NULL, &r), 0);
	assert_int_equal(r.status, FIT_BAD_INPUT);
	assert_string_equal(pearl_fit_status_name(FIT_CUT_BY_EDGE), "cut-by-edge");
	assert_string_equal(pearl_fit_param_name(FIT_BLEMISH_DENSITY_PER_MM2),
			    "blemish_density_per_mm2");
	free_frames(fr);
}

/* The model's own frame: the fitted parameters rendered back explain the frames. */
static void test_render_frame(void **state)
{
	struct sim_pearl_truth t;
	struct nacre_tables tab;
	struct image fr[NPAT], model = { 0 };
	struct render_scene s;
	double bg[3], diff = 0, ref = 0;

	(void)state;
	pearl_truth(14, 0.5, 0.0, 0, &t, &tab);
	make_frames(&t, &tab, NULL, NULL, NOISELESS, 12, fr);
	sim_pearl_scene(&t, &s);
	s.pearl.tables = &tab;
	for (int c = 0; c < 3; c++)
		bg[c] = geom.enclosure_rgb[c] * sim_radiance_enclosure_share(&geom, pat_drive[1]) * rig.frame_per_radiance[1];
	assert_int_equal(pearl_fit_render_frame(&rig, &s.pearl, &s.blur, 1, bg, &model), 0);
	for (size_t i = 0; i < (size_t)W * H * 3; i++) {
		double a = fr[1].pixels[i], b = fmin(1, model.pixels[i]);

		diff += fabs(a - b);
		ref += a;
	}
	/* the sim camera's frame, noiseless, is the fit's model of it */
	assert_true(diff < 1e-5 * ref);
	assert_int_equal(pearl_fit_render_frame(&rig, &s.pearl, &s.blur, NPAT, bg, &model), -EINVAL);
	image_free(&model);
	free_frames(fr);
	nacre_tables_free(&tab);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_samples_match_components),
		cmocka_unit_test(test_specular_terms_match_samples),
		cmocka_unit_test(test_specular_terms_widen),
		cmocka_unit_test(test_principal_offset_crop),
		cmocka_unit_test(test_blemish_centres),
		cmocka_unit_test(test_bad_input),
		cmocka_unit_test(test_render_frame),
		cmocka_unit_test(test_status_from_the_frames),
		cmocka_unit_test(test_status_saturated_and_blur),
		cmocka_unit_test(test_fit_noiseless),
		cmocka_unit_test(test_fit_noisy_and_deterministic),
		cmocka_unit_test(test_stderr_scaling),
		cmocka_unit_test(test_model_errors),
		cmocka_unit_test(test_roughness_search_against_truth),
		cmocka_unit_test(test_blemish_count),
		cmocka_unit_test(test_blemish_grain),
		cmocka_unit_test(test_blemish_light_grain),
		cmocka_unit_test(test_spd_invert3),
		cmocka_unit_test(test_closing_stages_kept),
		cmocka_unit_test_setup_teardown(test_blemish_jpeg, jpeg_rig_setup, jpeg_rig_teardown),
		cmocka_unit_test(test_blemish_under_highlight),
		cmocka_unit_test(test_spot_on_smooth_highlight),
		cmocka_unit_test(test_grain_sheen_golden),
		cmocka_unit_test(test_grain_hides_roughness),
		cmocka_unit_test_setup_teardown(test_jpeg_grain_roughness, jpeg_rig_setup,
						jpeg_rig_teardown),
		cmocka_unit_test(test_grain_kappa_jpeg),
		cmocka_unit_test(test_grain_tilt_on_highlight),
		cmocka_unit_test(test_grain_full_res),
		cmocka_unit_test(test_perturbed_frames),
		cmocka_unit_test(test_shape_not_the_models),
		cmocka_unit_test(test_spheroid_lean),
		cmocka_unit_test(test_drop_taper),
		cmocka_unit_test(test_drop_asymmetry),
		cmocka_unit_test(test_drop_end_on),
		cmocka_unit_test(test_baroque_not_fitted),
	};

	/* TEST_FILTER=name (cmocka's wildcards) runs only the tests it matches */
	if (getenv("TEST_FILTER"))
		cmocka_set_test_filter(getenv("TEST_FILTER"));
	return cmocka_run_group_tests(tests, group_setup, group_teardown);
}
