/* The grader's glue (firmware/grader.c): the rig config as the fitter models it (LEDs,
 * drives, frame value per radiance, the backlight left out), the noise model against the
 * sensor model's own frames, the bank and the truth's grade inputs, a pearl graded end to end
 * and the station's row, the references file and the cross-check, and the perturbations
 * (JPEG through OpenCV's codec, noise, defocus). */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "../core/test_util.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "colour.h"
#include "evaluation.h"
#include "grader.h"
#include "rng.h"
#include "sensor_model.h"
#include "sim_world.h"

static char dir[64];
static char err[2048];
static struct rig_config cfg;
static struct grader *grader; /* the test rig's, built once (the bank is the slow part) */

static const char rig_text[] =
	"[lights]\ndriver = sim\nchannels = 4\n"
	"[camera]\ndriver = sim\nwidth = 160\nheight = 120\nbit_depth = 12\nread_noise_e = 3\n"
	"full_well_e = 10000\ndark_current_e_per_s = 5\nblack_level_dn = 64\nvignetting = 0\n"
	"seed = 3\n"
	"[feeder]\ndriver = sim\ncount = 10\nseed = 5\ndiameter_mm_min = 6\n"
	"diameter_mm_max = 8\naragonite_nm_min = 340\naragonite_nm_max = 360\n"
	"aragonite_nm_step = 20\nnacre_periods = 20\noff_round_fraction = 0\n"
	"position_jitter_mm = 0.3\n"
	"[geometry]\nfocal_length_mm = 50\ncamera_position_mm = 0, 0, 100\n"
	"led.0 = 40, 0, 40\nled.1 = 0, 40, 40\nled.2 = -40, 0, 40\nled.3 = 0, -40, 40\n"
	"led.2.power = 1600\n"
	"[pattern ring]\non = 0, 1, 2, 3\n[pattern right]\non = 0\n"
	"[pattern half]\npower = 0, 0.5, 0, 0.25\n"
	"[plan]\nsteps = ring:3000, right:10000:2, half:6000\nsettle_ms = 0\n"
	"[grading]\ntable = grades.ini\naragonite_nm_min = 340\naragonite_nm_max = 360\n"
	"aragonite_nm_step = 20\n";

static const char *write_file(const char *name, const char *text)
{
	static char path[4][256];
	static int next;
	char *p = path[next++ % 4];
	FILE *f;

	snprintf(p, 256, "%s/%s", dir, name);
	f = fopen(p, "w");
	assert_non_null(f);
	fputs(text, f);
	fclose(f);
	return p;
}

static char *read_all(const char *path)
{
	FILE *f = fopen(path, "r");
	char *buf;
	long n;

	if (!f)
		return NULL;
	fseek(f, 0, SEEK_END);
	n = ftell(f);
	fseek(f, 0, SEEK_SET);
	buf = malloc((size_t)n + 1);
	if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) {
		free(buf);
		buf = NULL;
	}
	if (buf)
		buf[n] = '\0';
	fclose(f);
	return buf;
}

static int setup(void **state)
{
	char cache[128], *table;
	const char *path;

	(void)state;
	strcpy(dir, "/tmp/pearlrig-grader-XXXXXX");
	if (!mkdtemp(dir))
		return -1;
	table = read_all("config/grades.ini"); /* tests run from the repository's top */
	if (!table)
		return -1;
	write_file("grades.ini", table);
	free(table);
	path = write_file("rig.ini", rig_text);
	if (rig_config_load(path, &cfg, err, sizeof(err))) {
		fprintf(stderr, "%s\n", err);
		return -1;
	}
	snprintf(cache, sizeof(cache), "%s/cache", dir);
	if (grader_open(&grader, &cfg, cache, err, sizeof(err))) {
		fprintf(stderr, "%s\n", err);
		return -1;
	}
	return 0;
}

static int teardown(void **state)
{
	char cmd[128];

	(void)state;
	grader_close(grader);
	snprintf(cmd, sizeof(cmd), "rm -rf '%s'", dir);
	return system(cmd);
}

/* ---- the fit rig ---------------------------------------------------------------------------- */

static void test_fit_rig_matches_config(void **state)
{
	struct pearl_fit_rig rig;
	int fit_step[PEARL_FIT_MAX_PATTERNS], led_channel[PEARL_FIT_MAX_LEDS];
	double k;

	(void)state;
	assert_int_equal(grader_fit_rig_from_config(&cfg, GRADER_SOURCE_SENSOR, &rig, fit_step,
						    led_channel, err, sizeof(err)), 0);
	assert_int_equal(rig.camera.kind, RENDER_CAMERA_PINHOLE);
	assert_int_equal(rig.camera.width, 160);
	assert_int_equal(rig.camera.height, 120);
	assert_double_equal(rig.camera.focal_length_mm, 50, 0);
	assert_double_equal(rig.camera.sensor_width_mm, 6.4, 1e-12);
	assert_double_equal(rig.camera.position_mm[2], 100, 0);
	assert_int_equal(rig.led_count, 4);
	for (int j = 0; j < 4; j++) {
		assert_int_equal(led_channel[j], j);
		assert_int_equal(rig.leds[j].kind, RENDER_LIGHT_DISC);
		assert_double_equal(rig.leds[j].power, j == 2 ? 1600 : 3200, 0);
		assert_double_equal(rig.leds[j].radius_mm, 2.5, 0);
		for (int c = 0; c < 3; c++)
			assert_double_equal(rig.leds[j].position_mm[c],
					    cfg.geometry.leds[j].position_mm[c], 0);
	}
	assert_double_equal(rig.leds[1].position_mm[1], 40, 0);
	assert_int_equal(rig.pattern_count, 3);
	assert_string_equal(rig.pattern_name[0], "ring");
	assert_string_equal(rig.pattern_name[2], "half");
	for (int s = 0; s < 3; s++)
		assert_int_equal(fit_step[s], s);
	for (int j = 0; j < 4; j++) {
		assert_double_equal(rig.drive[0][j], 1, 0);
		assert_double_equal(rig.drive[1][j], j == 0, 0);
	}
	assert_double_equal(rig.drive[2][1], 0.5, 0);
	assert_double_equal(rig.drive[2][3], 0.25, 0);
	assert_double_equal(rig.drive[2][0], 0, 0);
	/* exposure x gain x SENSOR_E_PER_RADIANCE_US / full_well_e */
	assert_double_equal(rig.frame_per_radiance[0], 3000 * 1 * 4.0 / 10000, 1e-12);
	assert_double_equal(rig.frame_per_radiance[1], 10000 * 2 * 4.0 / 10000, 1e-12);
	assert_double_equal(rig.frame_per_radiance[2], 6000 * 1 * 4.0 / 10000, 1e-12);
	/* the plan's largest gain (2) sets the noise; dark current at its exposure */
	k = 2.0 / 10000;
	assert_double_equal(rig.noise_gain, k, 1e-15);
	assert_double_equal(rig.noise_floor, (9 + 5 * 0.01) * k * k + 1 / (12.0 * 4031 * 4031),
			    1e-15);
	assert_double_equal(rig.saturation_level, 0.999, 0);
	/* 8-bit files: their quantisation on top */
	assert_int_equal(grader_fit_rig_from_config(&cfg, GRADER_SOURCE_8BIT, &rig, NULL, NULL,
						    err, sizeof(err)), 0);
	assert_double_equal(rig.noise_gain, k + GRADER_SRGB8_NOISE_GAIN, 1e-15);
	/* the grader's own copy agrees, and the enclosure it sees per pattern is camera_sim's */
	assert_double_equal(grader->rig.frame_per_radiance[1], 8, 1e-12);
	assert_double_equal(grader->background_rgb[1][0], 0.02 * (3200.0 / 3200) /
			    (3200.0 * 3 + 1600) * 3200 * 8, 1e-12);
}

static void test_fit_rig_backlight_and_real_camera(void **state)
{
	static const char text[] =
		"[lights]\ndriver = sim\nchannels = 3\nbacklight = 2\n"
		"[camera]\ndriver = sim\nwidth = 160\nheight = 120\n"
		"[geometry]\nled.0 = 40, 0, 40\nled.1 = -40, 0, 40\n"
		"[pattern sil]\non = 2\n[pattern left]\non = 1\n[pattern both]\non = 0, 1\n"
		"[plan]\nsteps = sil:500, left:8000, both:4000\n";
	struct rig_config *c = malloc(sizeof(*c));
	struct pearl_fit_rig *rig = malloc(sizeof(*rig));
	int fit_step[PEARL_FIT_MAX_PATTERNS], led_channel[PEARL_FIT_MAX_LEDS];

	(void)state;
	assert_non_null(c);
	assert_non_null(rig);
	assert_int_equal(rig_config_load(write_file("bl.ini", text), c, err, sizeof(err)), 0);
	assert_int_equal(grader_fit_rig_from_config(c, GRADER_SOURCE_SENSOR, rig, fit_step,
						    led_channel, err, sizeof(err)), 0);
	/* the silhouette is measured, not fitted; the backlight is no LED */
	assert_int_equal(rig->pattern_count, 2);
	assert_int_equal(fit_step[0], 1);
	assert_int_equal(fit_step[1], 2);
	assert_string_equal(rig->pattern_name[0], "left");
	assert_int_equal(rig->led_count, 2);
	assert_int_equal(led_channel[1], 1);
	assert_double_equal(rig->drive[0][0], 0, 0);
	assert_double_equal(rig->drive[0][1], 1, 0);
	assert_double_equal(rig->drive[1][0], 1, 0);

	/* a real camera has no known responsivity unless [grading] gives it */
	strcpy(c->camera.driver, "v4l2");
	assert_int_equal(grader_fit_rig_from_config(c, GRADER_SOURCE_SENSOR, rig, NULL, NULL, err,
						    sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "responsivity_per_us"));
	assert_non_null(strstr(err, "bl.ini"));
	c->grading.responsivity_per_us = 2e-5;
	assert_int_equal(grader_fit_rig_from_config(c, GRADER_SOURCE_SENSOR, rig, NULL, NULL, err,
						    sizeof(err)), 0);
	assert_double_equal(rig->frame_per_radiance[0], 8000 * 2e-5, 1e-15);
	free(rig);
	free(c);
}

/* ---- the noise model against the sensor model's frames ------------------------------------- */

static void check_noise(double radiance, double exposure_us, double gain)
{
	struct sensor_model m;
	struct image in = { 0 }, out = { 0 }, raw = { 0 };
	double ng, nf, sum = 0, sum2 = 0, mean, var, want;
	size_t n;

	sensor_model_default(&m);
	m.full_well_e = cfg.camera.full_well_e;
	m.read_noise_e = cfg.camera.read_noise_e;
	m.dark_current_e_per_s = cfg.camera.dark_current_e_per_s;
	m.black_level_dn = cfg.camera.black_level_dn;
	assert_int_equal(image_init(&in, 256, 256, 3), 0);
	n = (size_t)256 * 256 * 3;
	for (size_t i = 0; i < n; i++)
		in.pixels[i] = (float)radiance;
	assert_int_equal(sensor_model_apply(&m, &in, exposure_us, gain, 11, 1, &out, &raw), 0);
	for (size_t i = 0; i < n; i++) {
		sum += out.pixels[i];
		sum2 += (double)out.pixels[i] * out.pixels[i];
	}
	mean = sum / n;
	var = sum2 / n - mean * mean;
	grader_noise_model(&cfg.camera, gain, exposure_us, GRADER_SOURCE_SENSOR, &ng, &nf);
	want = ng * mean + nf;
	/* 196608 values: the variance is known to 0.3 %; 3 % is the model's claim */
	if (fabs(var / want - 1) > 0.03)
		fail_msg("radiance %g, %g us, gain %g: frame mean %g variance %g, model %g", radiance,
			 exposure_us, gain, mean, var, want);
	/* and the mean is what frame_per_radiance says */
	assert_double_equal(mean, radiance * exposure_us * gain * SENSOR_E_PER_RADIANCE_US /
			    m.full_well_e, 0.002 + 0.002 * mean);
	image_free(&in);
	image_free(&out);
	image_free(&raw);
}

static void test_noise_model_matches_sensor(void **state)
{
	(void)state;
	check_noise(0.1, 10000, 1);   /* v 0.4: shot noise */
	check_noise(0.1, 2500, 3);    /* v 0.3 at gain 3 */
	check_noise(0.0005, 10000, 1); /* v 0.002: the read noise is half the variance */
}

/* ---- grade inputs ---------------------------------------------------------------------------- */

static void test_bank_and_body_colour(void **state)
{
	struct colour_weights cw;
	struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	struct nacre n;
	double xyz[3], rgb[3], mid[3];

	(void)state;
	assert_int_equal(grader->bank.count, 2);
	assert_double_equal(grader->bank.aragonite_nm[0], 340, 0);
	assert_double_equal(grader->bank.aragonite_nm[1], 360, 0);
	grader_bank_nacre(&cfg, &n);
	assert_int_equal(n.periods, 20); /* the [feeder]'s, so the sim world shares the files */
	assert_int_equal(grader->tables[1].nacre.periods, 20);
	assert_double_equal(grader->tables[1].nacre.aragonite_nm, 360, 0);
	/* the luminous body at normal view under D65, straight from the table */
	assert_int_equal(colour_weights_init(&cw, &grader->tables[1].spec.grid, &d65), 0);
	colour_spectrum_to_xyz(&cw, grader->tables[1].body, xyz);
	colour_weights_free(&cw);
	colour_xyz_to_srgb_linear(xyz, rgb);
	grader_body_rgb_normal(grader, 360, mid);
	for (int c = 0; c < 3; c++)
		assert_double_equal(mid[c], rgb[c], 1e-12);
	grader_body_rgb_normal(grader, 350, mid);
	for (int c = 0; c < 3; c++)
		assert_double_equal(mid[c], 0.5 * (grader->body_rgb_normal[0][c] +
						   grader->body_rgb_normal[1][c]), 1e-12);
	grader_body_rgb_normal(grader, 500, mid); /* clamped at the bank's end */
	assert_double_equal(mid[0], rgb[0], 1e-12);
	assert_true(rgb[0] + rgb[1] + rgb[2] > 0.01);
}

static void test_truth_shape_classes(void **state)
{
	struct render_pearl p;

	(void)state;
	memset(&p, 0, sizeof(p));
	p.axis_ratio = 1;
	p.shape = RENDER_SHAPE_SPHERE;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_ROUND);
	p.shape = RENDER_SHAPE_OVAL;
	p.axis_ratio = 1.2;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_OVAL);
	p.axis_ratio = 1.01;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_ROUND);
	p.axis_ratio = 1.05;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_NEAR_ROUND);
	p.shape = RENDER_SHAPE_BUTTON;
	p.axis_ratio = 0.8;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_BUTTON);
	p.shape = RENDER_SHAPE_DROP;
	p.axis_ratio = 1.2;
	p.taper = -0.1;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_DROP);
	/* a taper below the least the sim's feeder makes: the spheroid's class */
	p.taper = 0.02;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_OVAL);
	p.axis_ratio = 1.05;
	p.taper = 0.3;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_NEAR_ROUND);
	p.taper = 0;
	p.shape = RENDER_SHAPE_BAROQUE;
	p.axis_ratio = 1;
	p.relief_amplitude = 0.1;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_SEMI_BAROQUE);
	p.relief_amplitude = 0.22;
	assert_int_equal(grader_pearl_shape(&p), SHAPE_BAROQUE);
}

/* The graded class is the fitted spheroid's or drop's, whatever its outline looked like (an
 * oval leaning towards the camera outlines near-round, a button's ellipse passes for an oval's,
 * the station's drop the fit found untapered is an oval), but a baroque outline stays the
 * station's: the fit does not model it. */
static void test_graded_shape(void **state)
{
	struct render_pearl p;

	(void)state;
	memset(&p, 0, sizeof(p));
	p.shape = RENDER_SHAPE_OVAL;
	p.axis_ratio = 1.3;
	assert_int_equal(grader_graded_shape(SHAPE_NEAR_ROUND, &p), SHAPE_OVAL);
	assert_int_equal(grader_graded_shape(SHAPE_ROUND, &p), SHAPE_OVAL);
	p.shape = RENDER_SHAPE_BUTTON;
	p.axis_ratio = 0.8;
	assert_int_equal(grader_graded_shape(SHAPE_OVAL, &p), SHAPE_BUTTON);
	p.shape = RENDER_SHAPE_SPHERE;
	p.axis_ratio = 1;
	assert_int_equal(grader_graded_shape(SHAPE_NEAR_ROUND, &p), SHAPE_ROUND);
	p.shape = RENDER_SHAPE_OVAL;
	p.axis_ratio = 1.2;
	assert_int_equal(grader_graded_shape(SHAPE_DROP, &p), SHAPE_OVAL);
	p.shape = RENDER_SHAPE_DROP;
	p.taper = 0.15;
	assert_int_equal(grader_graded_shape(SHAPE_OVAL, &p), SHAPE_DROP);
	assert_int_equal(grader_graded_shape(SHAPE_DROP, &p), SHAPE_DROP);
	assert_int_equal(grader_graded_shape(SHAPE_SEMI_BAROQUE, &p), SHAPE_SEMI_BAROQUE);
	assert_int_equal(grader_graded_shape(SHAPE_BAROQUE, &p), SHAPE_BAROQUE);
}

static void test_truth_inputs(void **state)
{
	(void)state;
	for (uint64_t i = 0; i < 6; i++) {
		struct sim_pearl_truth t;
		struct grade_inputs in;
		double body[3], visible;

		sim_population_draw(&cfg.population, 5, i, &t);
		t.pearl.blemish_density_per_mm2 = 0.02 + 0.01 * (double)i;
		assert_int_equal(grader_truth_inputs(grader, &t, &in), 0);
		assert_double_equal(in.diameter_mm, t.pearl.diameter_mm, 0);
		assert_int_equal(in.shape, SHAPE_ROUND); /* off_round_fraction = 0 */
		assert_double_equal(in.roughness_m, t.pearl.roughness_m, 0);
		grader_body_rgb_normal(grader, t.nacre.aragonite_nm, body);
		for (int c = 0; c < 3; c++) {
			assert_double_equal(in.albedo_rgb[c],
					    t.pearl.body_rgb[c] * t.pearl.diffuse_strength, 1e-15);
			assert_double_equal(in.interference_rgb[c],
					    t.pearl.interference_strength * body[c], 1e-15);
		}
		assert_int_equal(pearl_fit_visible_blemish_density(&grader->rig, &t.pearl,
								   &visible), 0);
		assert_double_equal(in.blemish_density_per_mm2, visible, 0);
		assert_true(visible >= 0);
	}
}

/* ---- one pearl graded -------------------------------------------------------------------------- */

/* The plan's frames of a pearl as the fitter models them, with one unit of the sensor's noise
 * (noise:sqrt(2) adds (2 - 1) x the model's variance to a noiseless frame). */
static void render_frames(const struct sim_pearl_truth *t, struct camera_frame *frames)
{
	struct render_scene scene;
	struct grader_perturb p;
	struct image *imgs[RIG_MAX_STEPS];

	sim_pearl_scene(t, &scene);
	scene.pearl.tables = grader->bank.tables[t->nacre.aragonite_nm > 350];
	for (int k = 0; k < grader->rig.pattern_count; k++) {
		assert_int_equal(pearl_fit_render_frame(&grader->rig, &scene.pearl, &scene.blur, k,
							grader->background_rgb[k], &frames[k].rgb),
				 0);
		imgs[k] = &frames[k].rgb;
	}
	grader_perturb_default(&p);
	p.noise_factor = sqrt(2.0);
	assert_int_equal(grader_perturb_apply(grader, &p, imgs, grader->rig.pattern_count, 9,
					      t->index), 0);
}

/* Population pearl 5 of draw 2 without spots or grain (the glue under test, not the fitter's
 * estimate of random texture: its own tests), and its frames (render_frames). */
static void plain_pearl_frames(struct sim_pearl_truth *t, struct camera_frame *frames)
{
	sim_population_draw(&cfg.population, 5, 2, t);
	t->pearl.blemish_density_per_mm2 = 0;
	t->pearl.grain_strength = 0;
	t->pearl.grain_sheen = 0;
	render_frames(t, frames);
}

static void test_station_grades_a_pearl(void **state)
{
	struct camera_frame frames[RIG_MAX_STEPS];
	struct grader_result *res = malloc(sizeof(*res));
	struct store_pearl row = { .seq = 1, .status = STORE_DONE, .bin = -1 };
	struct sim_pearl_truth t;
	struct grade_inputs truth;
	char *json = malloc(GRADER_JSON_MAX);

	(void)state;
	assert_non_null(res);
	assert_non_null(json);
	memset(frames, 0, sizeof(frames));
	plain_pearl_frames(&t, frames);
	assert_int_equal(grader_truth_inputs(grader, &t, &truth), 0);
	assert_int_equal(grader_station_grade(grader, frames, cfg.step_count, NULL, res, &row,
					      json, GRADER_JSON_MAX), 0);
	if (!res->graded)
		fail_msg("not graded: %s", res->reason);
	assert_true(row.graded);
	assert_true(row.grade_ok);
	assert_int_equal(row.status, STORE_DONE);
	assert_string_equal(row.grade, grader->table.grade[res->grade.grade].name);
	assert_string_equal(row.luster, grader->table.luster[res->grade.luster].name);
	assert_double_equal(row.fit_diameter_mm, res->fit.param[FIT_DIAMETER_MM].value, 0);
	assert_double_equal(res->inputs.diameter_mm, truth.diameter_mm, 0.2);
	assert_double_equal(log(res->inputs.roughness_m), log(truth.roughness_m), 0.3);
	assert_true(res->confidence >= 0 && res->confidence <= 1);
	assert_ptr_equal(row.grading_json, json);
	assert_int_equal(strncmp(json, "{\"status\":\"graded\"", 18), 0);
	assert_non_null(strstr(json, "\"luster\":{\"class\":"));
	for (int k = 0; k < RIG_MAX_STEPS; k++)
		image_free(&frames[k].rgb);
	free(json);
	free(res);
}

/* JPEG frames: without their compression error (jpeg NULL) grading is bit for bit
 * grader_grade_frames'; with it the fit's weights take the error in, so the reduced
 * chi-square of frames through JPEG at quality 60 falls toward that of the frames before. */
static void test_grade_jpeg_error(void **state)
{
	struct camera_frame frames[RIG_MAX_STEPS];
	const struct image *ptrs[RIG_MAX_STEPS];
	struct image *imgs[RIG_MAX_STEPS];
	struct jpeg_error jpeg[RIG_MAX_STEPS];
	const struct jpeg_error *jptrs[RIG_MAX_STEPS], *none[RIG_MAX_STEPS];
	struct grader_result *a = malloc(sizeof(*a)), *b = malloc(sizeof(*b));
	struct grader_result *c = malloc(sizeof(*c)), *d = malloc(sizeof(*d));
	struct sim_pearl_truth t;
	struct grader_perturb p;

	(void)state;
	assert_non_null(a);
	assert_non_null(b);
	assert_non_null(c);
	assert_non_null(d);
	memset(frames, 0, sizeof(frames));
	memset(jpeg, 0, sizeof(jpeg));
	plain_pearl_frames(&t, frames);
	for (int k = 0; k < cfg.step_count; k++) {
		ptrs[k] = &frames[k].rgb;
		imgs[k] = &frames[k].rgb;
		jptrs[k] = &jpeg[k];
		none[k] = NULL;
	}
	/* the frames before JPEG, graded as 8-bit frames (the noise model's quantisation) */
	assert_int_equal(grader_grade_frames(grader, ptrs, cfg.step_count, GRADER_SOURCE_8BIT, NULL,
					     NULL, d), 0);
	grader_perturb_default(&p);
	p.jpeg_quality = 60;
	assert_int_equal(grader_perturb_apply_jpeg(grader, &p, imgs, cfg.step_count, 9, t.index,
						   jpeg), 0);
	for (int k = 0; k < cfg.step_count; k++) {
		assert_non_null(jpeg[k].slope);
		assert_int_equal(jpeg[k].width, frames[k].rgb.width);
	}
	assert_int_equal(grader_grade_frames(grader, ptrs, cfg.step_count, GRADER_SOURCE_8BIT, NULL,
					     NULL, a), 0);
	assert_int_equal(grader_grade_frames_jpeg(grader, ptrs, none, cfg.step_count,
						  GRADER_SOURCE_8BIT, NULL, NULL, b), 0);
	assert_int_equal(grader_grade_frames_jpeg(grader, ptrs, jptrs, cfg.step_count,
						  GRADER_SOURCE_8BIT, NULL, NULL, c), 0);
	/* bit for bit without the error */
	assert_memory_equal(&a->fit.param, &b->fit.param, sizeof(a->fit.param));
	assert_memory_equal(&a->fit.reduced_chi2, &b->fit.reduced_chi2, sizeof(double));
	assert_string_equal(a->status_name, b->status_name);
	print_message("# jpeg:60 reduced chi2 %.3f without the error, %.3f with it, %.3f before "
		      "the JPEG\n", a->fit.reduced_chi2, c->fit.reduced_chi2, d->fit.reduced_chi2);
	assert_true(c->fit.reduced_chi2 < a->fit.reduced_chi2);
	assert_true(c->fit.reduced_chi2 > 0.3 * d->fit.reduced_chi2);
	for (int k = 0; k < RIG_MAX_STEPS; k++) {
		image_free(&frames[k].rgb);
		jpeg_error_free(&jpeg[k]);
	}
	free(a);
	free(b);
	free(c);
	free(d);
}

static void test_empty_seat_is_ungradable(void **state)
{
	struct camera_frame frames[RIG_MAX_STEPS];
	struct grader_result *res = malloc(sizeof(*res));
	struct store_pearl row = { .seq = 1, .status = STORE_DONE, .bin = -1 };
	char json[GRADER_JSON_MAX];

	(void)state;
	assert_non_null(res);
	memset(frames, 0, sizeof(frames));
	for (int k = 0; k < cfg.step_count; k++) {
		size_t n = (size_t)160 * 120 * 3;

		assert_int_equal(image_init(&frames[k].rgb, 160, 120, 3), 0);
		for (size_t i = 0; i < n; i++)
			frames[k].rgb.pixels[i] = (float)grader->background_rgb[k][i % 3];
	}
	assert_int_equal(grader_station_grade(grader, frames, cfg.step_count, NULL, res, &row,
					      json, sizeof(json)), 0);
	assert_false(res->graded);
	assert_string_equal(res->status_name, "no-pearl");
	assert_true(row.graded);
	assert_false(row.grade_ok);
	assert_null(row.grade);
	assert_int_equal(row.status, STORE_UNGRADABLE); /* to the reject bin */
	assert_ptr_equal(row.reason, res->reason);
	assert_non_null(strstr(row.grade_reason, "no-pearl"));
	assert_int_equal(strncmp(json, "{\"status\":\"ungradable\"", 22), 0);
	/* frames of the wrong count are an error, not an answer */
	assert_int_equal(grader_station_grade(grader, frames, 2, NULL, res, &row, json,
					      sizeof(json)), -EINVAL);
	for (int k = 0; k < cfg.step_count; k++)
		image_free(&frames[k].rgb);
	free(res);
}

/* ---- references ---------------------------------------------------------------------------- */

static void test_references_file(void **state)
{
	struct grader_references refs;
	struct grader_result res;
	char sub[128];

	(void)state;
	snprintf(sub, sizeof(sub), "%s/refs", dir);
	mkdir(sub, 0755);
	write_file("refs/references.ini",
		   "[references]\ncount = 3\n"
		   "[reference a]\ngrade = AAA\nstatus = graded\nfitted_ln_m = -2.8\n"
		   "fitted_ln_m_stderr = 0.05\nfitted_blemish_density_per_mm2 = 0.001\n"
		   "fitted_blemish_density_per_mm2_stderr = 0.002\nrendered_ln_m = -2.75\n"
		   "[reference b]\ngrade = AA\nstatus = graded\nfitted_ln_m = -2.5\n"
		   "fitted_ln_m_stderr = 0.05\nfitted_blemish_density_per_mm2 = 0.001\n"
		   "fitted_blemish_density_per_mm2_stderr = 0.002\n"
		   "[reference c]\ngrade = B\nstatus = ungradable\n");
	assert_int_equal(grader_references_load(grader, sub, &refs, err, sizeof(err)), 0);
	assert_int_equal(refs.count, 3);
	assert_string_equal(refs.ref[1].name, "b");
	assert_int_equal(refs.ref[1].grade, 1);
	assert_true(refs.ref[0].fitted);
	assert_false(refs.ref[2].fitted);
	assert_double_equal(refs.ref[0].ln_m, -2.8, 0);

	/* a pearl at ln m -2.6, density 0.001, graded AA: nearer b (AA) than a (AAA) */
	memset(&res, 0, sizeof(res));
	res.graded = true;
	res.grade.grade = 1;
	res.inputs.roughness_m = exp(-2.6);
	res.inputs.blemish_density_per_mm2 = 0.001;
	res.ln_m_stderr = 0.05;
	res.fit.param[FIT_BLEMISH_DENSITY_PER_MM2].stderr_ = 0.002;
	grader_check_references(grader, &refs, &res);
	assert_true(res.refs.done);
	assert_int_equal(res.refs.nearest[0], 0);
	assert_int_equal(res.refs.nearest[1], 1);
	assert_int_equal(res.refs.nearest[3], -1); /* c was not graded */
	assert_double_equal(res.refs.distance[1], 0.1 / sqrt(0.05 * 0.05 * 2), 1e-9);
	assert_double_equal(res.refs.distance[0], 0.2 / sqrt(0.05 * 0.05 * 2), 1e-9);
	assert_int_equal(res.refs.nearest_any, 1);
	assert_false(res.refs.disagreement);
	res.grade.grade = 0; /* the table said AAA, the nearest reference is AA */
	grader_check_references(grader, &refs, &res);
	assert_true(res.refs.disagreement);

	write_file("refs/references.ini", "[references]\n[reference a]\ngrade = AAAA\n");
	assert_int_equal(grader_references_load(grader, sub, &refs, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "references.ini:3: grade 'AAAA' is not in the grade table"));
	write_file("refs/references.ini", "[references]\n[reference a]\ngrade = AA\n"
		   "status = graded\nfitted_ln_m = x\n");
	assert_int_equal(grader_references_load(grader, sub, &refs, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "references.ini:5: fitted_ln_m = 'x' is not a number"));
	write_file("refs/references.ini", "[references]\n[reference a]\ngrade = AA\n"
		   "status = graded\n");
	assert_int_equal(grader_references_load(grader, sub, &refs, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "references.ini:3: [reference a] lacks fitted_ln_m"));
	assert_int_equal(grader_references_load(grader, "/nonexistent", &refs, err, sizeof(err)),
			 -ENOENT);
	assert_non_null(strstr(err, "/nonexistent/references.ini"));
}

static void test_open_errors(void **state)
{
	struct rig_config *c = malloc(sizeof(*c));
	struct grader *g;

	(void)state;
	assert_non_null(c);
	*c = cfg;
	snprintf(c->grading.table_path, sizeof(c->grading.table_path), "%s/none.ini", dir);
	assert_int_equal(grader_open(&g, c, NULL, err, sizeof(err)), -EINVAL);
	assert_null(g);
	assert_non_null(strstr(err, "none.ini"));
	assert_non_null(strstr(err, "[grading] table"));
	*c = cfg;
	c->grading.aragonite_nm_step = 1;
	c->grading.aragonite_nm_max = 440;
	assert_int_equal(grader_open(&g, c, NULL, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "at most 64"));
	*c = cfg;
	c->grading.aragonite_nm_min = 400;
	assert_int_equal(grader_open(&g, c, NULL, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "aragonite_nm_min 400 > aragonite_nm_max 360"));
	free(c);
}

/* The plan's grain kappa ([plan] grain_kappa, and JPEG's grain_kappa_jpeg_gain and _onset)
 * reaches the fitter; unset, the fitter's default. */
static void test_grain_kappa_option(void **state)
{
	struct rig_config *c = malloc(sizeof(*c));
	struct pearl_fit_options def;
	struct grader *g;

	(void)state;
	assert_non_null(c);
	pearl_fit_options_default(&def);
	assert_double_equal(grader->fit_options.grain_kappa, def.grain_kappa, 0);
	assert_double_equal(grader->fit_options.grain_kappa_sd, def.grain_kappa_sd, 0);
	assert_double_equal(grader->fit_options.grain_kappa_jpeg_gain, def.grain_kappa_jpeg_gain, 0);
	assert_double_equal(grader->fit_options.grain_kappa_jpeg_onset, def.grain_kappa_jpeg_onset,
			    0);
	*c = cfg;
	c->grain_kappa = 0.6;
	c->grain_kappa_sd = 0.1;
	c->grain_kappa_jpeg_gain = 0.9;
	c->grain_kappa_jpeg_onset = 0.2;
	assert_int_equal(grader_open(&g, c, NULL, err, sizeof(err)), 0);
	assert_double_equal(g->fit_options.grain_kappa, 0.6, 0);
	assert_double_equal(g->fit_options.grain_kappa_sd, 0.1, 0);
	assert_double_equal(g->fit_options.grain_kappa_jpeg_gain, 0.9, 0);
	assert_double_equal(g->fit_options.grain_kappa_jpeg_onset, 0.2, 0);
	grader_close(g);
	free(c);
}

/* ---- perturbations ------------------------------------------------------------------------- */

/* evaluate's check of the reported uncertainties: z = each parameter's error over its stderr
 * over the graded pearls with a stderr, and the confidence against the exact share over all
 * graded. */
static void test_evaluation_calibration(void **state)
{
	struct evaluation_row rows[6];
	const double ln_m_err[6] = { 0.02, -0.01, 0.05, 0, 0.3, 0.01 };
	const double sd[6] = { 0.01, 0.01, 0.01, 0.02, 0.01, 0 };
	struct evaluation_calibration c;

	(void)state;
	memset(rows, 0, sizeof(rows));
	for (int i = 0; i < 6; i++) {
		rows[i].done = rows[i].captured = true;
		rows[i].graded = i != 4; /* row 4 ungradable: left out */
		rows[i].err_ln_m = ln_m_err[i];
		rows[i].ln_m_stderr = sd[i]; /* row 5: no stderr, no z */
		rows[i].err_diameter_mm = 0.01 * i;
		rows[i].diameter_mm_stderr = 0.01;
		rows[i].err_aragonite_nm = NAN; /* none: no z */
		rows[i].aragonite_nm_stderr = 2;
		rows[i].confidence = 0.5 + 0.1 * i;
		rows[i].grade[0] = 1;
		rows[i].grade[1] = i % 2 ? 2 : 1;
	}
	c = evaluation_calibration(rows, 6);
	assert_int_equal(c.z[EVALUATION_Z_LN_M].n, 4);
	assert_double_equal(c.z[EVALUATION_Z_LN_M].rms, sqrt((4.0 + 1 + 25 + 0) / 4), 1e-12);
	assert_int_equal(c.z[EVALUATION_Z_LN_M].over_2, 1); /* |z| 2 is not over 2 */
	assert_int_equal(c.z[EVALUATION_Z_DIAMETER_MM].n, 5); /* z 0, 1, 2, 3, 5 */
	assert_double_equal(c.z[EVALUATION_Z_DIAMETER_MM].rms, sqrt((0.0 + 1 + 4 + 9 + 25) / 5),
			    1e-12);
	assert_int_equal(c.z[EVALUATION_Z_DIAMETER_MM].over_2, 2);
	assert_int_equal(c.z[EVALUATION_Z_ARAGONITE_NM].n, 0);
	assert_true(isnan(c.z[EVALUATION_Z_ARAGONITE_NM].rms));
	assert_int_equal(c.graded, 5);
	assert_double_equal(c.confidence_mean, (0.5 + 0.6 + 0.7 + 0.8 + 1.0) / 5, 1e-12);
	assert_double_equal(c.exact_share, 2.0 / 5, 1e-12); /* rows 0 and 2 (4 ungraded) */
	c = evaluation_calibration(rows, 0);
	assert_int_equal(c.z[EVALUATION_Z_LN_M].n, 0);
	assert_true(isnan(c.z[EVALUATION_Z_LN_M].rms) && isnan(c.confidence_mean));
}

static void test_perturb_parse(void **state)
{
	struct grader_perturb p;

	(void)state;
	grader_perturb_default(&p);
	assert_false(grader_perturb_any_image(&p));
	assert_int_equal(grader_perturb_parse("jpeg:80", &p, err, sizeof(err)), 0);
	assert_int_equal(p.jpeg_quality, 80);
	assert_int_equal(grader_perturb_parse("defocus:1.5", &p, err, sizeof(err)), 0);
	assert_double_equal(p.defocus_px, 1.5, 0);
	assert_int_equal(grader_perturb_parse("noise:2", &p, err, sizeof(err)), 0);
	assert_int_equal(grader_perturb_parse("cast:1.1,1,0.9", &p, err, sizeof(err)), 0);
	assert_double_equal(p.cast[2], 0.9, 0);
	assert_int_equal(grader_perturb_parse("offset:2", &p, err, sizeof(err)), 0);
	assert_double_equal(p.offset_mm, 2, 0);
	assert_true(grader_perturb_any_image(&p));
	assert_int_equal(grader_perturb_parse("jpeg:101", &p, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "'jpeg:101'"));
	assert_int_equal(grader_perturb_parse("cast:1,1", &p, err, sizeof(err)), -EINVAL);
	assert_int_equal(grader_perturb_parse("blur:2", &p, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "not jpeg:Q"));
	assert_int_equal(grader_perturb_parse("noise", &p, err, sizeof(err)), -EINVAL);
}

/* A test picture: a lit sphere-like disc with a highlight over a gradient, some texture. */
static void test_picture(struct image *img, int w, int h)
{
	struct rng r;

	assert_int_equal(image_init(img, w, h, 3), 0);
	rng_stream(&r, 42, 0);
	for (int y = 0; y < h; y++)
		for (int x = 0; x < w; x++) {
			float *p = image_at(img, x, y);
			double dx = (x - 0.45 * w) / (0.3 * h), dy = (y - 0.5 * h) / (0.3 * h);
			double r2 = dx * dx + dy * dy;

			for (int c = 0; c < 3; c++)
				p[c] = (float)(0.02 + 0.05 * x / w);
			if (r2 < 1) {
				double shade = 0.35 * sqrt(1 - r2) + 0.6 * exp(-((dx + 0.3) * (dx + 0.3) +
								     (dy + 0.3) * (dy + 0.3)) / 0.02);

				p[0] = (float)(shade * 0.9 + 0.01 * rng_uniform(&r));
				p[1] = (float)(shade * 0.85);
				p[2] = (float)(shade * 0.8);
			}
		}
}

/* RMS and largest difference in 8-bit sRGB code values over the colour channels. */
static double rms_codes(const struct image *a, const struct image *b, double *max)
{
	size_t n = (size_t)a->width * a->height;
	double s = 0;

	*max = 0;
	for (size_t i = 0; i < n; i++)
		for (int c = 0; c < 3; c++) {
			size_t k = i * (size_t)a->channels + (size_t)c;
			double d = 255 * (colour_srgb_encode(a->pixels[k]) -
					  colour_srgb_encode(b->pixels[k]));

			s += d * d;
			*max = fmax(*max, fabs(d));
		}
	return sqrt(s / (3 * n));
}

/* JPEG's loss, against the 8-bit codes it was given (an 8-bit PNG's), grows as the quality
 * falls. At 100 (every quantiser 1) only the rounding of Y, Cb, Cr and the DCT terms is left,
 * and 4:2:0's loss of the chroma that changes from pixel to pixel: under a code rms, and on a
 * grey copy of the picture (no chroma to lose) every code within a couple of its own. Bad
 * arguments are refused and leave the image as it was. */
static void test_jpeg_roundtrip_loss(void **state)
{
	static const int quality[] = { 100, 95, 75, 50, 20, 5 };
	const int nq = (int)(sizeof(quality) / sizeof(quality[0]));
	struct image orig, img = { 0 }, q8 = { 0 }, grey = { 0 }, empty = { 0 };
	char path[128];
	double e[6], emax[6];
	size_t bytes;

	(void)state;
	test_picture(&orig, 160, 120);
	bytes = sizeof(float) * 160 * 120 * 3;
	snprintf(path, sizeof(path), "%s/q.png", dir);
	assert_int_equal(image_write_8bit(&orig, path, err, sizeof(err)), 0);
	assert_int_equal(image_read_8bit(&q8, path, err, sizeof(err)), 0);
	assert_int_equal(image_init(&img, 160, 120, 3), 0);
	for (int i = 0; i < nq; i++) {
		memcpy(img.pixels, orig.pixels, bytes);
		assert_int_equal(grader_jpeg_roundtrip(&img, quality[i]), 0);
		e[i] = rms_codes(&img, &q8, &emax[i]);
		if (i > 0 && !(e[i] > e[i - 1]))
			fail_msg("quality %d: %.3f codes rms, not more than quality %d's %.3f",
				 quality[i], e[i], quality[i - 1], e[i - 1]);
	}
	if (!(e[0] < 1))
		fail_msg("quality 100: %.3f codes rms: not near-lossless", e[0]);
	for (size_t i = 0; i < bytes / sizeof(float); i += 3)
		img.pixels[i] = img.pixels[i + 1] = img.pixels[i + 2] =
			(orig.pixels[i] + orig.pixels[i + 1] + orig.pixels[i + 2]) / 3;
	image_free(&q8);
	snprintf(path, sizeof(path), "%s/grey.png", dir);
	assert_int_equal(image_write_8bit(&img, path, err, sizeof(err)), 0);
	assert_int_equal(image_read_8bit(&q8, path, err, sizeof(err)), 0);
	assert_int_equal(grader_jpeg_roundtrip(&img, 100), 0);
	e[0] = rms_codes(&img, &q8, &emax[0]);
	if (!(emax[0] <= 2))
		fail_msg("quality 100, grey: %.3f codes rms, %.2f at most: not near-lossless",
			 e[0], emax[0]);
	memcpy(img.pixels, orig.pixels, bytes);
	assert_int_equal(grader_jpeg_roundtrip(&img, 0), -EINVAL);
	assert_int_equal(grader_jpeg_roundtrip(&img, 101), -EINVAL);
	assert_memory_equal(img.pixels, orig.pixels, bytes);
	assert_int_equal(image_init(&grey, 16, 16, 1), 0);
	assert_int_equal(grader_jpeg_roundtrip(&grey, 90), -EINVAL);
	assert_int_equal(grader_jpeg_roundtrip(&empty, 90), -EINVAL);
	image_free(&orig);
	image_free(&img);
	image_free(&q8);
	image_free(&grey);
}

/* A flat colour stays flat through JPEG, whatever the quality, on a frame that is no whole
 * number of 8 x 8 (or 16 x 16) blocks: each block is its DC term alone. The DC quantisers
 * at quality 50 (16 luma, 17 chroma, over the DCT's 8) move Y by up to a code and Cb, Cr by
 * up to 17/16, so each of R, G, B by up to 1 + 1.772 x 17/16 < 3.5 codes. Alpha is kept. */
static void test_jpeg_roundtrip_flat(void **state)
{
	static const float linear[3] = { 0.2f, 0.5f, 0.05f };
	static const int quality[] = { 95, 50, 5 };
	struct image img = { 0 };
	const float *first;

	(void)state;
	assert_int_equal(image_init(&img, 37, 21, 4), 0);
	for (int q = 0; q < 3; q++) {
		for (int y = 0; y < 21; y++)
			for (int x = 0; x < 37; x++) {
				memcpy(image_at(&img, x, y), linear, sizeof(linear));
				image_at(&img, x, y)[3] = 0.3f;
			}
		assert_int_equal(grader_jpeg_roundtrip(&img, quality[q]), 0);
		first = image_at(&img, 0, 0);
		for (int y = 0; y < 21; y++)
			for (int x = 0; x < 37; x++) {
				const float *p = image_at(&img, x, y);

				assert_memory_equal(p, first, 3 * sizeof(float));
				assert_true(p[3] == 0.3f);
			}
		if (quality[q] == 50)
			for (int c = 0; c < 3; c++)
				assert_double_equal(255 * colour_srgb_encode(first[c]),
						    255 * colour_srgb_encode(linear[c]), 3.5);
	}
	image_free(&img);
}

static void test_perturb_noise_and_defocus(void **state)
{
	struct grader_perturb p;
	struct image img = { 0 };
	struct image *imgs[1] = { &img };
	struct rng r;
	double ng, nf, v = 0.3, sum, sum2, mean, var, want;
	size_t n = (size_t)160 * 120 * 3;

	(void)state;
	/* frame 0 is the ring step (gain 1, 3000 us) */
	grader_noise_model(&cfg.camera, 1, 3000, GRADER_SOURCE_SENSOR, &ng, &nf);
	want = ng * v + nf;
	for (int pass = 0; pass < 2; pass++) {
		assert_int_equal(image_init(&img, 160, 120, 3), 0);
		rng_stream(&r, 7, (uint64_t)pass);
		for (size_t i = 0; i < n; i++)
			img.pixels[i] = (float)(v + sqrt(want) * rng_gaussian(&r));
		grader_perturb_default(&p);
		if (pass == 0)
			p.noise_factor = 2; /* variance x 4 */
		else
			p.defocus_px = 2; /* smooths the noise, then puts it back */
		assert_int_equal(grader_perturb_apply(grader, &p, imgs, 1, 3, 0), 0);
		sum = sum2 = 0;
		for (size_t i = 0; i < n; i++) {
			sum += img.pixels[i];
			sum2 += (double)img.pixels[i] * img.pixels[i];
		}
		mean = sum / n;
		var = sum2 / n - mean * mean;
		assert_double_equal(mean, v, 0.001);
		if (pass == 0 && fabs(var / (4 * want) - 1) > 0.03)
			fail_msg("noise:2: variance %g, want %g", var, 4 * want);
		if (pass == 1 && fabs(var / want - 1) > 0.05)
			fail_msg("defocus:2: variance %g, want %g (the sensor's)", var, want);
		image_free(&img);
	}
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_fit_rig_matches_config),
		cmocka_unit_test(test_fit_rig_backlight_and_real_camera),
		cmocka_unit_test(test_noise_model_matches_sensor),
		cmocka_unit_test(test_bank_and_body_colour),
		cmocka_unit_test(test_truth_shape_classes),
		cmocka_unit_test(test_graded_shape),
		cmocka_unit_test(test_truth_inputs),
		cmocka_unit_test(test_station_grades_a_pearl),
		cmocka_unit_test(test_grade_jpeg_error),
		cmocka_unit_test(test_empty_seat_is_ungradable),
		cmocka_unit_test(test_references_file),
		cmocka_unit_test(test_open_errors),
		cmocka_unit_test(test_grain_kappa_option),
		cmocka_unit_test(test_evaluation_calibration),
		cmocka_unit_test(test_perturb_parse),
		cmocka_unit_test(test_jpeg_roundtrip_loss),
		cmocka_unit_test(test_jpeg_roundtrip_flat),
		cmocka_unit_test(test_perturb_noise_and_defocus),
	};

	return cmocka_run_group_tests(tests, setup, teardown);
}
