/* The rig configuration: every key, errors at the right line, plan includes, defaults, the
 * calibration file, and the shipped configs. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "../core/test_util.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "rig_config.h"

static char dir[64];
static struct rig_config cfg;
static char err[2048];

static int setup(void **state)
{
	(void)state;
	strcpy(dir, "/tmp/pearlrig-rigcfg-XXXXXX");
	return mkdtemp(dir) ? 0 : -1;
}

static int teardown(void **state)
{
	char cmd[128];

	(void)state;
	snprintf(cmd, sizeof(cmd), "rm -rf '%s'", dir);
	return system(cmd);
}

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

static int mkdir_p_plans(void)
{
	char path[256];

	snprintf(path, sizeof(path), "%s/plans", dir);
	return mkdir(path, 0755) && errno != EEXIST ? -errno : 0;
}

static int load(const char *text)
{
	err[0] = '\0';
	return rig_config_load(write_file("rig.ini", text), &cfg, err, sizeof(err));
}

/* The load fails and the message starts with "rig.ini:LINE: " and contains what. */
static void expect_error_at(const char *text, int line, const char *what)
{
	char want[300];

	assert_int_equal(load(text), -EINVAL);
	snprintf(want, sizeof(want), "%s/rig.ini:%d: ", dir, line);
	if (strncmp(err, want, strlen(want)) || !strstr(err, what))
		fail_msg("expected '%s...%s', got '%s'", want, what, err);
}

/* The grain correction's kappa per plan ([plan] grain_kappa, grain_kappa_sd, and
 * grain_kappa_jpeg_gain, grain_kappa_jpeg_onset for JPEG frames, so an included plan file
 * carries it): read when given, 0 (the fitter's default) when not, refused out of
 * range. */
static void test_grain_kappa_keys(void **state)
{
	(void)state;
	assert_int_equal(load("[plan]\ngrain_kappa = 0.62\ngrain_kappa_sd = 0.15\n"), 0);
	assert_double_equal(cfg.grain_kappa, 0.62, 0);
	assert_double_equal(cfg.grain_kappa_sd, 0.15, 0);
	assert_int_equal(mkdir_p_plans(), 0);
	write_file("plans/k.ini", "[pattern a]\non = 0\n[plan]\nsteps = a:1000\ngrain_kappa = 0.5\n");
	assert_int_equal(load("[plan]\ninclude = plans/k.ini\n"), 0);
	assert_double_equal(cfg.grain_kappa, 0.5, 0);
	assert_int_equal(load("# defaults\n"), 0);
	assert_double_equal(cfg.grain_kappa, 0, 0);
	expect_error_at("[plan]\ngrain_kappa = 3\n", 2, "grain_kappa");
	expect_error_at("[plan]\ngrain_kappa_sd = -1\n", 2, "grain_kappa_sd");
	/* JPEG frames' κ beside it */
	assert_int_equal(load("[plan]\ngrain_kappa_jpeg_gain = 0.9\ngrain_kappa_jpeg_onset = 0.2\n"),
			 0);
	assert_double_equal(cfg.grain_kappa_jpeg_gain, 0.9, 0);
	assert_double_equal(cfg.grain_kappa_jpeg_onset, 0.2, 0);
	assert_double_equal(cfg.grain_kappa, 0, 0);
	expect_error_at("[plan]\ngrain_kappa_jpeg_gain = 0\n", 2, "grain_kappa_jpeg_gain");
}

/* [grading]'s fitter options (pearl_fit_option_set): the fitter's defaults unless given, each
 * key read into its field, a bad value or an unknown key refused at its line, the grain's κ
 * sent to [plan]. */
static void test_grading_fit_options(void **state)
{
	struct pearl_fit_options def;

	(void)state;
	pearl_fit_options_default(&def);
	assert_int_equal(load("# defaults\n"), 0);
	assert_memory_equal(&cfg.grading.fit, &def, sizeof(def));
	assert_int_equal(load("[grading]\ndownsample = 3\nmax_evaluations = 30\nstarts = 1\n"
			      "residual_limit = 6.5\ngrain_full_res = 0\nFull_Res_Min_Broadening = 0\n"
			      "grain_normals = 0\nfit_lean = 0\n"), 0);
	assert_int_equal(cfg.grading.fit.downsample, 3);
	assert_int_equal(cfg.grading.fit.max_evaluations, 30);
	assert_int_equal(cfg.grading.fit.starts, 1);
	assert_double_equal(cfg.grading.fit.residual_limit, 6.5, 0);
	assert_false(cfg.grading.fit.grain_full_res);
	assert_double_equal(cfg.grading.fit.full_res_min_broadening, 0, 0);
	assert_false(cfg.grading.fit.grain_normals);
	assert_false(cfg.grading.fit.fit_lean);
	assert_true(cfg.grading.fit.refine_geometry); /* untouched: the default */
	assert_double_equal(cfg.grading.fit.zone_deg, def.zone_deg, 0);
	expect_error_at("[grading]\n\ndownsample = 0\n", 3, "downsample = 0 is outside [1, 16]");
	expect_error_at("[grading]\nstarts = 1.5\n", 2, "not a whole number");
	expect_error_at("[grading]\ngrain_full_res = yes\n", 2, "not 0 or 1");
	expect_error_at("[grading]\nresidual_limit = 4x\n", 2, "residual_limit");
	expect_error_at("[grading]\ngrain_kappa = 0.5\n", 2, "[plan]");
	expect_error_at("[grading]\ndownsampling = 2\n", 2, "unknown key 'downsampling'");
	assert_non_null(strstr(err, "table"));
	assert_non_null(strstr(err, "grain_full_res"));
	assert_null(strstr(err, "grain_kappa"));
	expect_error_at("[grading]\ndownsample = 2\ndownsample = 3\n", 3, "set twice");
}

/* bench_grade's list form of the same options (pearl_fit_options_parse). */
static void test_fit_options_list(void **state)
{
	struct pearl_fit_options o;

	(void)state;
	pearl_fit_options_default(&o);
	assert_int_equal(pearl_fit_options_parse(&o, "downsample=4, grain_full_res=0 starts=1", err,
						 sizeof(err)), 0);
	assert_int_equal(o.downsample, 4);
	assert_false(o.grain_full_res);
	assert_int_equal(o.starts, 1);
	assert_int_equal(pearl_fit_options_parse(&o, "grain_kappa=0.7", err, sizeof(err)), 0);
	assert_double_equal(o.grain_kappa, 0.7, 0);
	assert_int_equal(pearl_fit_options_parse(&o, "downsample", err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "NAME=VALUE"));
	assert_int_equal(pearl_fit_options_parse(&o, "nope=1", err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "nope"));
	assert_int_equal(pearl_fit_options_parse(&o, "starts=", err, sizeof(err)), -EINVAL);
	assert_int_equal(o.starts, 1);
}

static void test_defaults(void **state)
{
	(void)state;
	assert_int_equal(load("# nothing but the defaults\n"), 0);
	assert_string_equal(cfg.lights.driver, "sim");
	assert_string_equal(cfg.camera.driver, "sim");
	assert_string_equal(cfg.feeder.driver, "sim");
	assert_int_equal(cfg.camera.width, 640);
	assert_int_equal(cfg.camera.height, 480);
	assert_int_equal(cfg.lights.channel_count, 4);      /* the default ring */
	assert_int_equal(cfg.geometry.led_count, 4);
	assert_true(cfg.geometry.leds[0].power > 0);
	assert_int_equal(cfg.feeder.bin_count, 2);
	assert_int_equal(cfg.feeder.population, cfg.population.count);
	assert_int_equal(cfg.step_count, 0);
	assert_int_equal(cfg.pattern_count, 0);
	assert_int_equal(cfg.retries, 2);
	assert_int_equal(cfg.grab_timeout_ms, 1000);
	assert_string_equal(cfg.db_path, "");
	assert_false(cfg.calibration_loaded);
	assert_double_equal(cfg.mm_per_px, 0, 0);
	assert_true(rig_config_uses_sim(&cfg));
	/* no backlight: the outline and the colour from the first step, as always */
	assert_int_equal(cfg.backlight_channel, -1);
	assert_false(cfg.geometry.backlight);
	assert_int_equal(cfg.measure_step, 0);
	assert_int_equal(cfg.colour_step, 0);
	assert_false(rig_config_measures_silhouette(&cfg));
}

/* The default ring and a backlight on channel 4: no led.4 needed. */
static const char backlit[] =
	"[lights]\n"
	"backlight = 4\n"
	"[geometry]\n"
	"backlight_rgb = 0.8, 0.9, 1\n"
	"[pattern dark]\n"
	"[pattern side]\n"
	"power = 1, 0, 0, 0, 0\n"
	"[pattern sil]\n"
	"on = 4\n"
	"[pattern mixed]\n"
	"on = 0, 4\n"
	"[plan]\n"
	"steps = dark:100, mixed:200, sil:300, side:400\n";

static void test_backlight(void **state)
{
	char text[1024];

	(void)state;
	assert_int_equal(load(backlit), 0);
	assert_int_equal(cfg.backlight_channel, 4);
	assert_int_equal(cfg.lights.channel_count, 5);
	assert_int_equal(cfg.geometry.led_count, 5);
	assert_true(cfg.geometry.backlight);
	assert_int_equal(cfg.geometry.backlight_channel, 4);
	assert_double_equal(cfg.geometry.backlight_rgb[0], 0.8, 0);
	assert_double_equal(cfg.geometry.backlight_rgb[2], 1, 0);
	assert_double_equal(cfg.geometry.leds[4].power, 0, 0);  /* not an LED */
	assert_true(cfg.geometry.leds[3].power > 0);
	assert_false(rig_config_pattern_is_silhouette(&cfg, 0));
	assert_false(rig_config_pattern_is_front_lit(&cfg, 0)); /* dark */
	assert_true(rig_config_pattern_is_silhouette(&cfg, 2));
	assert_true(rig_config_pattern_is_silhouette(&cfg, 3)); /* backlight and an LED */
	assert_false(rig_config_pattern_is_front_lit(&cfg, 3));
	assert_true(rig_config_pattern_is_front_lit(&cfg, 1));
	assert_false(rig_config_pattern_is_silhouette(&cfg, 9));
	/* the first silhouette step is measured, the colour from the first front-lit one */
	assert_true(rig_config_measures_silhouette(&cfg));
	assert_int_equal(cfg.measure_step, 1);
	assert_int_equal(cfg.colour_step, 3);

	/* measure = NAME picks the step */
	snprintf(text, sizeof(text), "%smeasure = sil\n", backlit);
	assert_int_equal(load(text), 0);
	assert_int_equal(cfg.measure_step, 2);
	assert_int_equal(cfg.colour_step, 3);
	/* a front-lit measuring step gives the colour too */
	snprintf(text, sizeof(text), "%smeasure = side\n", backlit);
	assert_int_equal(load(text), 0);
	assert_int_equal(cfg.measure_step, 3);
	assert_int_equal(cfg.colour_step, 3);
	assert_false(rig_config_measures_silhouette(&cfg));

	/* a backlit rig without a silhouette step measures the first step, as before */
	assert_int_equal(load("[lights]\nbacklight = 4\n[pattern a]\non = 0\n"
			      "[plan]\nsteps = a:100\n"), 0);
	assert_int_equal(cfg.measure_step, 0);
	assert_false(rig_config_measures_silhouette(&cfg));

	/* explicit channels and LEDs, the backlight between them */
	assert_int_equal(load("[lights]\nchannels = 3\nbacklight = 1\n[geometry]\n"
			      "led.0 = 1,0,1\nled.2 = -1,0,1\n[pattern s]\non = 1\n"
			      "[pattern f]\non = 0, 2\n[plan]\nsteps = f:10, s:20\n"), 0);
	assert_int_equal(cfg.measure_step, 1);
	assert_int_equal(cfg.colour_step, 0);
	assert_double_equal(cfg.geometry.leds[1].power, 0, 0);
}

static void test_backlight_errors(void **state)
{
	char text[1024];

	(void)state;
	expect_error_at("[lights]\nchannels = 4\nbacklight = 4\n", 3,
			"backlight = 4: the light bank has channels 0..3");
	expect_error_at("[lights]\nbacklight = x\n", 2, "backlight = 'x' is not an integer");
	expect_error_at("[lights]\nchannels = 2\nbacklight = 1\n[geometry]\nled.0 = 1,2,3\n"
			"led.1 = 1,2,3\n", 6, "led.1: channel 1 is the backlight");
	expect_error_at("[lights]\nchannels = 2\nbacklight = 1\n[geometry]\nled.0 = 1,2,3\n"
			"led.1.power = 5\n", 6, "channel 1 is the backlight");
	expect_error_at("[geometry]\nbacklight_rgb = 1, -1, 1\n", 2, "backlight_rgb");
	snprintf(text, sizeof(text), "%smeasure = nowhere\n", backlit);
	expect_error_at(text, 14, "measure = nowhere: no step of the plan uses pattern nowhere");
	expect_error_at("[pattern a]\non = 0\n[plan]\nmeasure = a b\n", 4,
			"not a pattern name");
	/* a silhouette to measure and nothing front-lit to take the colour from */
	expect_error_at("[lights]\nbacklight = 4\n[pattern s]\non = 4\n[pattern d]\n"
			"[plan]\nsteps = s:10, d:20\n", 7, "no step is front-lit");
	expect_error_at("[lights]\nbacklight = 4\n[pattern s]\non = 4\n[plan]\n"
			"steps = s:10\nmeasure = s\n", 7, "no step is front-lit");
	/* sim lights need a position for every LED but the backlight */
	assert_int_equal(load("[lights]\nchannels = 3\nbacklight = 2\n[geometry]\n"
			      "led.0 = 1,2,3\n"), -EINVAL);
	assert_non_null(strstr(err, "rig.ini: [geometry] led.1 = X, Y, Z is missing"));
}

static const char every_key[] =
	"[lights]\n"
	"driver = gpiod\n"
	"chip = gpiochip2\n"
	"consumer = test-rig\n"
	"channels = 3\n"
	"lines = 5, 6, 7\n"
	"active_low = 1, 0, 1\n"
	"log = lights.log\n"
	"[camera]\n"
	"driver = v4l2\n"
	"device = /dev/video3\n"
	"format = bayer-grbg8\n"
	"width = 320\n"
	"height = 240\n"
	"buffers = 6\n"
	"bit_depth = 12\n"
	"read_noise_e = 2.5\n"
	"full_well_e = 20000\n"
	"dark_current_e_per_s = 0.5\n"
	"black_level_dn = 64\n"
	"vignetting = 0.3\n"
	"bayer = 1\n"
	"seed = 42\n"
	"fault_timeout_rate = 0.1\n"
	"fault_garbage_rate = 0.2\n"
	"fault_vanish_after = 7\n"
	"[feeder]\n"
	"driver = gpiod\n"
	"chip = gpiochip3\n"
	"consumer = feed\n"
	"present_line = 12\n"
	"present_active_low = yes\n"
	"bins = 3\n"
	"bin_lines = 20,21,22\n"
	"timeout_ms = 500\n"
	"seed = 9\n"
	"count = 17\n"
	"diameter_mm_min = 5\n"
	"diameter_mm_max = 7.5\n"
	"aragonite_nm_min = 310\n"
	"aragonite_nm_max = 330\n"
	"aragonite_nm_step = 5\n"
	"off_round_fraction = 0.4\n"
	"blemish_density_max_per_mm2 = 0.1\n"
	"position_jitter_mm = 0.25\n"
	"nacre_periods = 20\n"
	"[geometry]\n"
	"camera_position_mm = 1, 2, 90\n"
	"camera_target_mm = 0, 0, 1\n"
	"camera_up = 0, -1, 0\n"
	"focal_length_mm = 12\n"
	"sensor_width_mm = 4.8\n"
	"enclosure_rgb = 0.1, 0.2, 0.3\n"
	"led_radius_mm = 3\n"
	"led_power = 1000\n"
	"led_spectrum = LED-B3\n"
	"led.0 = 40, 0, 40\n"
	"led.1 = -40, 0, 40   # a comment\n"
	"led.2 = 0, 40, 40\n"
	"led.1.radius_mm = 1.5\n"
	"led.1.power = 2000\n"
	"led.2.spectrum = narrow:450:20\n"
	"[pattern ring]\n"
	"on = 0, 1, 2\n"
	"[pattern half]\n"
	"power = 0.5, 0, 1\n"
	"[pattern dark]\n"
	"[plan]\n"
	"steps = ring:8000, half:12000:2.5, dark:1000\n"
	"settle_ms = 7\n"
	"[storage]\n"
	"db = results.db\n"
	"frames_dir = /var/lib/frames\n"
	"[calibration]\n"
	"mm_per_px = 0.04\n"
	"flat_field = flat.pfm\n"
	"[station]\n"
	"retries = 4\n"
	"grab_timeout_ms = 250\n";

static void test_every_key(void **state)
{
	char want[300];

	(void)state;
	assert_int_equal(load(every_key), 0);
	assert_string_equal(cfg.lights.driver, "gpiod");
	assert_string_equal(cfg.lights.chip, "gpiochip2");
	assert_string_equal(cfg.lights.consumer, "test-rig");
	assert_int_equal(cfg.lights.channel_count, 3);
	assert_int_equal(cfg.lights.offsets[0], 5);
	assert_int_equal(cfg.lights.offsets[2], 7);
	assert_true(cfg.lights.active_low[0]);
	assert_false(cfg.lights.active_low[1]);
	assert_true(cfg.lights.active_low[2]);
	snprintf(want, sizeof(want), "%s/lights.log", dir);
	assert_string_equal(cfg.lights.log_path, want);
	assert_string_equal(cfg.camera.driver, "v4l2");
	assert_string_equal(cfg.camera.device, "/dev/video3");
	assert_int_equal(cfg.camera.format, CAMERA_FORMAT_BAYER_GRBG8);
	assert_int_equal(cfg.camera.width, 320);
	assert_int_equal(cfg.camera.height, 240);
	assert_int_equal(cfg.camera.buffer_count, 6);
	assert_int_equal(cfg.camera.bit_depth, 12);
	assert_double_equal(cfg.camera.read_noise_e, 2.5, 0);
	assert_double_equal(cfg.camera.full_well_e, 20000, 0);
	assert_double_equal(cfg.camera.dark_current_e_per_s, 0.5, 0);
	assert_double_equal(cfg.camera.black_level_dn, 64, 0);
	assert_double_equal(cfg.camera.vignetting, 0.3, 0);
	assert_true(cfg.camera.bayer);
	assert_int_equal(cfg.camera.seed, 42);
	assert_double_equal(cfg.camera.fault_timeout_rate, 0.1, 0);
	assert_double_equal(cfg.camera.fault_garbage_rate, 0.2, 0);
	assert_int_equal(cfg.camera.fault_vanish_after, 7);
	assert_string_equal(cfg.feeder.driver, "gpiod");
	assert_string_equal(cfg.feeder.chip, "gpiochip3");
	assert_string_equal(cfg.feeder.consumer, "feed");
	assert_int_equal(cfg.feeder.present_offset, 12);
	assert_true(cfg.feeder.present_active_low);
	assert_int_equal(cfg.feeder.bin_count, 3);
	assert_int_equal(cfg.feeder.bin_offsets[1], 21);
	assert_int_equal(cfg.feeder_timeout_ms, 500);
	assert_int_equal(cfg.population.seed, 9);
	assert_int_equal(cfg.feeder.seed, 9);
	assert_int_equal(cfg.population.count, 17);
	assert_int_equal(cfg.feeder.population, 17);
	assert_double_equal(cfg.population.diameter_mm_min, 5, 0);
	assert_double_equal(cfg.population.diameter_mm_max, 7.5, 0);
	assert_double_equal(cfg.population.aragonite_nm_min, 310, 0);
	assert_double_equal(cfg.population.aragonite_nm_max, 330, 0);
	assert_double_equal(cfg.population.aragonite_nm_step, 5, 0);
	assert_double_equal(cfg.population.off_round_fraction, 0.4, 0);
	assert_double_equal(cfg.population.blemish_density_max_per_mm2, 0.1, 0);
	assert_double_equal(cfg.population.position_jitter_mm, 0.25, 0);
	assert_int_equal(cfg.population.nacre_periods, 20);
	assert_double_equal(cfg.geometry.camera_position_mm[1], 2, 0);
	assert_double_equal(cfg.geometry.camera_position_mm[2], 90, 0);
	assert_double_equal(cfg.geometry.camera_target_mm[2], 1, 0);
	assert_double_equal(cfg.geometry.camera_up[1], -1, 0);
	assert_double_equal(cfg.geometry.focal_length_mm, 12, 0);
	assert_double_equal(cfg.geometry.sensor_width_mm, 4.8, 0);
	assert_double_equal(cfg.geometry.enclosure_rgb[2], 0.3, 0);
	assert_int_equal(cfg.geometry.led_count, 3);
	assert_double_equal(cfg.geometry.leds[1].position_mm[0], -40, 0);
	assert_double_equal(cfg.geometry.leds[0].radius_mm, 3, 0);
	assert_double_equal(cfg.geometry.leds[1].radius_mm, 1.5, 0);
	assert_double_equal(cfg.geometry.leds[0].power, 1000, 0);
	assert_double_equal(cfg.geometry.leds[1].power, 2000, 0);
	assert_int_equal(cfg.geometry.leds[0].spectrum.kind, ILLUMINANT_LED_B3);
	assert_int_equal(cfg.geometry.leds[2].spectrum.kind, ILLUMINANT_NARROWBAND);
	assert_double_equal(cfg.geometry.leds[2].spectrum.peak_nm, 450, 0);
	assert_double_equal(cfg.geometry.leds[2].spectrum.fwhm_nm, 20, 0);
	assert_int_equal(cfg.pattern_count, 3);
	assert_int_equal(rig_config_find_pattern(&cfg, "half"), 1);
	assert_double_equal(cfg.patterns[0].power[2], 1, 0);
	assert_double_equal(cfg.patterns[1].power[0], 0.5, 0);
	assert_double_equal(cfg.patterns[1].power[1], 0, 0);
	assert_double_equal(cfg.patterns[2].power[0], 0, 0);
	assert_int_equal(cfg.step_count, 3);
	assert_int_equal(cfg.steps[0].pattern, 0);
	assert_double_equal(cfg.steps[0].exposure_us, 8000, 0);
	assert_double_equal(cfg.steps[0].gain, 1, 0);
	assert_int_equal(cfg.steps[1].pattern, 1);
	assert_double_equal(cfg.steps[1].gain, 2.5, 0);
	assert_int_equal(cfg.steps[2].pattern, 2);
	assert_int_equal(cfg.settle_ms, 7);
	snprintf(want, sizeof(want), "%s/results.db", dir);
	assert_string_equal(cfg.db_path, want);
	assert_string_equal(cfg.frames_dir, "/var/lib/frames");
	assert_double_equal(cfg.mm_per_px, 0.04, 0);
	snprintf(want, sizeof(want), "%s/flat.pfm", dir);
	assert_string_equal(cfg.flat_field_path, want);
	assert_int_equal(cfg.retries, 4);
	assert_int_equal(cfg.grab_timeout_ms, 250);
	assert_false(rig_config_uses_sim(&cfg));
}

static void test_active_low_one_value(void **state)
{
	(void)state;
	assert_int_equal(load("[lights]\nchannels = 4\nactive_low = 1\n"), 0);
	for (int i = 0; i < 4; i++)
		assert_true(cfg.lights.active_low[i]);
}

static void test_errors_name_the_line(void **state)
{
	(void)state;
	expect_error_at("[lights]\ndriver = sim\n[bogus]\nx = 1\n", 3, "unknown section [bogus]");
	expect_error_at("[lights]\n\n[empty-unknown]\n", 3, "unknown section");
	expect_error_at("[camera]\nwidth = 320\nwidht = 1\n", 3, "unknown key 'widht' in [camera]");
	expect_error_at("[camera]\nwidth = 320\nwidth = 640\n", 3, "set twice");
	expect_error_at("[camera]\nwidth = 3x\n", 2, "width = '3x' is not an integer");
	expect_error_at("[camera]\nformat = nv12\n", 2, "format = 'nv12'");
	expect_error_at("[camera]\ndriver = usb\n", 2, "driver = 'usb' is not one of");
	expect_error_at("[camera]\nvignetting = 2\n", 2, "not a number in [0, 1]");
	expect_error_at("# c\n[lights]\nchannels = 2\nlines = 1, 2, 3\n", 4, "3 lines for 2");
	expect_error_at("[lights]\nchannels = 3\nactive_low = 1, 0\n", 3, "active_low has 2");
	expect_error_at("[lights]\ndriver = gpiod\n", 2, "needs lines");
	expect_error_at("[feeder]\nbins = 2\nbin_lines = 1\n", 3, "1 lines for 2 bins");
	expect_error_at("[geometry]\nled.0 = 1, 2\n", 2, "led.0 = '1, 2' is not X, Y, Z");
	expect_error_at("[lights]\nchannels = 2\n[geometry]\nled.0 = 1,2,3\nled.1 = 1,2,3\n"
			"led.5 = 1,2,3\n", 6, "led.5");
	expect_error_at("[geometry]\nled.0 = 1,2,3\nled.1 = 1,2,3\nled.1.colour = 1\n", 4,
			"unknown key 'led.1.colour'");
	expect_error_at("[geometry]\nled.0 = 1,2,3\nled.0.spectrum = green\n", 3,
			"narrow:PEAK_NM:FWHM_NM");
	expect_error_at("[pattern a]\non = 0\n[pattern a]\n", 3, "defined twice");
	expect_error_at("[pattern a]\non = 9\n", 1, "channel 9 is not in the light bank");
	expect_error_at("[pattern a]\npower = 1, 0\n", 1, "power has 2 values for 4 channels");
	expect_error_at("[pattern a]\npower = 1, 0, 2, 0\n", 2, "'2' is not a number in [0, 1]");
	expect_error_at("[pattern a]\non = 0\npower = 1,0,0,0\n", 3, "twice");
	expect_error_at("[pattern off]\n", 1, "not 'off'");
	expect_error_at("[pattern a]\non = 0\n[plan]\nsteps = a:100, b:200\n", 4,
			"no [pattern b] (patterns: a)");
	expect_error_at("[pattern a]\n[plan]\nsteps = a\n", 3, "NAME:EXPOSURE_US");
	expect_error_at("[pattern a]\n[plan]\nsteps = a:-5\n", 3, "exposure '-5'");
	expect_error_at("[pattern a]\n[plan]\nsteps = a:5:1000\n", 3, "gain '1000'");
	expect_error_at("[station]\n  retries = 3\n", 2, "may not start with spaces");
	expect_error_at("[station]\nretries\n", 2, "not 'key = value'");
	expect_error_at("retries = 3\n", 1, "outside any section");
	/* checks of the whole file name the file */
	assert_int_equal(load("[feeder]\ndiameter_mm_min = 9\ndiameter_mm_max = 6\n"), -EINVAL);
	assert_non_null(strstr(err, "rig.ini: [feeder] diameter_mm_min 9 > diameter_mm_max 6"));
	assert_int_equal(load("[lights]\nchannels = 2\n[geometry]\nled.0 = 1,2,3\n"), -EINVAL);
	assert_non_null(strstr(err, "rig.ini: [geometry] led.1 = X, Y, Z is missing"));
}

static void test_inih_error_before_ours(void **state)
{
	(void)state;
	/* a syntax error on line 2 is reported even though line 3 is also wrong */
	expect_error_at("[camera]\nnonsense\nwidth = x\n", 2, "not 'key = value'");
}

static void test_long_line(void **state)
{
	char text[800];

	(void)state;
	snprintf(text, sizeof(text), "# %0300d\n[camera]\ndevice = %0300d\n", 0, 0);
	expect_error_at(text, 3, "line longer than");
}

static void test_include(void **state)
{
	char plan_path[300];

	(void)state;
	assert_int_equal(mkdir_p_plans(), 0);
	write_file("plans/four.ini", "[pattern p0]\non = 0\n[pattern p1]\non = 1\n"
				     "[plan]\nsteps = p0:1000, p1:2000:2\nsettle_ms = 9\n");
	assert_int_equal(load("[lights]\nchannels = 2\n[geometry]\nled.0 = 1,0,1\n"
			      "led.1 = -1,0,1\n[plan]\ninclude = plans/four.ini\n"), 0);
	snprintf(plan_path, sizeof(plan_path), "%s/plans/four.ini", dir);
	assert_string_equal(cfg.plan_path, plan_path);
	assert_int_equal(cfg.pattern_count, 2);
	assert_int_equal(cfg.step_count, 2);
	assert_int_equal(cfg.steps[1].pattern, 1);
	assert_double_equal(cfg.steps[1].gain, 2, 0);
	assert_int_equal(cfg.settle_ms, 9);

	/* an error inside the plan names the plan's line */
	write_file("plans/bad.ini", "[pattern p0]\non = 0\n[camera]\nwidth = 1\n");
	assert_int_equal(load("[plan]\ninclude = plans/bad.ini\n"), -EINVAL);
	snprintf(plan_path, sizeof(plan_path), "%s/plans/bad.ini:3: ", dir);
	assert_non_null(strstr(err, plan_path));
	assert_non_null(strstr(err, "not allowed in an included plan"));

	/* a missing plan names the include line */
	expect_error_at("[station]\nretries = 1\n[plan]\ninclude = nowhere.ini\n", 4,
			"include");
	/* steps in both the config and the plan */
	expect_error_at("[plan]\ninclude = plans/four.ini\nsteps = p0:5\n", 3, "set twice");
}

static void test_calibration_file(void **state)
{
	char cal[300], flat[300];

	(void)state;
	snprintf(cal, sizeof(cal), "%s/cal.ini", dir);
	snprintf(flat, sizeof(flat), "%s/flat.pfm", dir);
	/* not there yet: not an error, not calibrated */
	unlink(cal);
	assert_int_equal(load("[calibration]\nfile = cal.ini\nmm_per_px = 0.5\n"), 0);
	assert_false(cfg.calibration_loaded);
	assert_double_equal(cfg.mm_per_px, 0.5, 0);
	assert_int_equal(rig_config_write_calibration(cal, 0.0391, flat, err, sizeof(err)), 0);
	assert_int_equal(load("[calibration]\nfile = cal.ini\nmm_per_px = 0.5\n"), 0);
	assert_true(cfg.calibration_loaded);
	assert_double_equal(cfg.mm_per_px, 0.0391, 1e-12);
	assert_string_equal(cfg.flat_field_path, flat);
	/* the written file is relative: it names flat.pfm, not the directory */
	{
		FILE *f = fopen(cal, "r");
		char text[512];
		size_t n;

		assert_non_null(f);
		n = fread(text, 1, sizeof(text) - 1, f);
		text[n] = '\0';
		fclose(f);
		assert_non_null(strstr(text, "flat_field = flat.pfm\n"));
		assert_null(strstr(text, "outline"));
	}
	assert_string_equal(cfg.calibration_outline, "");
	/* the frame the scale was measured in */
	assert_int_equal(rig_config_write_calibration_outline(cal, 0.0392, NULL, "silhouette", err,
							      sizeof(err)), 0);
	assert_int_equal(load("[calibration]\nfile = cal.ini\n"), 0);
	assert_double_equal(cfg.mm_per_px, 0.0392, 1e-12);
	assert_string_equal(cfg.calibration_outline, "silhouette");
	assert_string_equal(cfg.flat_field_path, "");
	/* a bad calibration file names its own line */
	write_file("cal.ini", "[calibration]\nmm_per_px = -1\n");
	assert_int_equal(load("[calibration]\nfile = cal.ini\n"), -EINVAL);
	snprintf(flat, sizeof(flat), "%s/cal.ini:2: ", dir);
	assert_non_null(strstr(err, flat));
}

static void test_missing_file(void **state)
{
	(void)state;
	assert_int_equal(rig_config_load("/nonexistent/rig.ini", &cfg, err, sizeof(err)),
			 -ENOENT);
	assert_non_null(strstr(err, "/nonexistent/rig.ini: "));
}

static void test_shipped_configs(void **state)
{
	(void)state;
	assert_int_equal(rig_config_load("config/sim.ini", &cfg, err, sizeof(err)), 0);
	assert_true(rig_config_uses_sim(&cfg));
	assert_int_equal(cfg.lights.channel_count, 5);
	assert_int_equal(cfg.camera.width, 640);
	assert_int_equal(cfg.camera.height, 480);
	/* the four front-lit patterns others rely on, then the silhouette */
	assert_int_equal(cfg.step_count, 5);
	{
		static const char *const names[] = { "ring", "right", "top", "left-bottom",
						     "silhouette" };

		for (int i = 0; i < 5; i++)
			assert_string_equal(cfg.patterns[cfg.steps[i].pattern].name, names[i]);
	}
	assert_int_equal(cfg.backlight_channel, 4);
	assert_true(rig_config_measures_silhouette(&cfg));
	assert_int_equal(cfg.measure_step, 4);
	assert_int_equal(cfg.colour_step, 0);
	if (rig_config_load("config/rig-example.ini", &cfg, err, sizeof(err)))
		fail_msg("%s", err);
	assert_string_equal(cfg.lights.driver, "gpiod");
	assert_string_equal(cfg.camera.driver, "v4l2");
	assert_false(rig_config_uses_sim(&cfg));
}

static void test_formats(void **state)
{
	enum camera_pixel_format f;

	(void)state;
	assert_int_equal(rig_format_from_name("MJPG", &f), 0);
	assert_int_equal(f, CAMERA_FORMAT_MJPG);
	assert_string_equal(rig_format_name(CAMERA_FORMAT_BAYER_RGGB8), "bayer-rggb8");
	assert_int_equal(rig_format_from_name("nv12", &f), -EINVAL);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_defaults),
		cmocka_unit_test(test_grain_kappa_keys),
		cmocka_unit_test(test_grading_fit_options),
		cmocka_unit_test(test_fit_options_list),
		cmocka_unit_test(test_every_key),
		cmocka_unit_test(test_active_low_one_value),
		cmocka_unit_test(test_errors_name_the_line),
		cmocka_unit_test(test_inih_error_before_ours),
		cmocka_unit_test(test_long_line),
		cmocka_unit_test(test_include),
		cmocka_unit_test(test_calibration_file),
		cmocka_unit_test(test_missing_file),
		cmocka_unit_test(test_backlight),
		cmocka_unit_test(test_backlight_errors),
		cmocka_unit_test(test_shipped_configs),
		cmocka_unit_test(test_formats),
	};

	return cmocka_run_group_tests(tests, setup, teardown);
}
