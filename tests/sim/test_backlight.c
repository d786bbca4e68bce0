/* The backlight of the simulated rig: the silhouette it makes, and what it is for — diameters
 * within 0.1 mm of the sim's truth after calibration for every body family, dark pearls too,
 * measured from config/sim.ini's plan exactly as the station measures them
 * (rig_calibrate_scale, rig_capture, station_measure). The front-lit measurement of the same
 * frames is the control: it misses dark pearls by millimetres, which is why the plan has a
 * silhouette step. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <dirent.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "backends.h"
#include "rig_config.h"
#include "sensor_model.h"
#include "sim_world.h"
#include "station.h"
#include "../core/test_util.h"

#define CW 160
#define CH 120
#define BACKLIGHT_CHANNEL 4
#define PER_FAMILY 8            /* pearls of each body family: 40 in all */
#define TOLERANCE_MM 0.1        /* issue 5: within 0.1 mm of the truth after calibration */

static char cache_dir[] = "/tmp/pearlrig-test-backlight-XXXXXX";

static void remove_dir(const char *dir)
{
	struct dirent *e;
	DIR *d = opendir(dir);

	if (!d)
		return;
	while ((e = readdir(d))) {
		char path[512];

		if (e->d_name[0] == '.')
			continue;
		snprintf(path, sizeof(path), "%s/%s", dir, e->d_name);
		unlink(path);
	}
	closedir(d);
	rmdir(dir);
}

/* ---- the sim camera's backlight ------------------------------------------------------------ */

/* The default geometry with channel 4 as the backlight: four LEDs and the panel. */
static void backlit_geometry(struct sim_geometry *g)
{
	sim_geometry_default(g);
	g->led_count = 5;
	memset(&g->leds[BACKLIGHT_CHANNEL], 0, sizeof(g->leds[0]));
	g->backlight = true;
	g->backlight_channel = BACKLIGHT_CHANNEL;
}

static struct sim_world *backlit_world(void)
{
	struct sim_geometry g;
	struct sim_population p;
	struct sim_world *w;

	backlit_geometry(&g);
	sim_population_default(&p);
	p.count = 1;
	p.nacre_periods = 30;
	p.aragonite_nm_min = p.aragonite_nm_max = 360;
	assert_int_equal(sim_world_create(&w, &g, &p, cache_dir), 0);
	return w;
}

/* A plain sphere of diameter_mm and grey body albedo at the seat. */
static void seat_sphere(struct sim_world *w, double diameter_mm, double albedo)
{
	struct sim_pearl_truth t;
	char err[256];

	sim_population_draw(sim_world_population(w), 1, 0, &t);
	t.pearl.shape = RENDER_SHAPE_SPHERE;
	t.pearl.axis_ratio = 1;
	t.pearl.diameter_mm = diameter_mm;
	memset(t.pearl.position_mm, 0, sizeof(t.pearl.position_mm));
	t.pearl.blemish_density_per_mm2 = 0;
	for (int c = 0; c < 3; c++)
		t.pearl.body_rgb[c] = albedo;
	if (sim_world_place(w, &t, err, sizeof(err)))
		fail_msg("%s", err);
}

static double lum_at(const struct camera_frame *f, int x, int y)
{
	const float *p = image_at(&f->rgb, x, y);

	return 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
}

static void grab(struct camera *cam, struct lights *l, const double *power, double exposure_us,
		 struct camera_frame *f)
{
	int ret;

	assert_int_equal(l->ops->set(l, power), 0);
	assert_int_equal(cam->ops->set_exposure(cam, exposure_us, 1), 0);
	ret = cam->ops->grab(cam, f, 100);
	if (ret)
		fail_msg("grab: %d %s", ret, cam->error);
}

static void test_silhouette_frame(void **state)
{
	static const double backlight[5] = { 0, 0, 0, 0, 1 }, front[5] = { 1, 1, 1, 1, 0 };
	static const double both[5] = { 1, 1, 1, 1, 1 }, half[5] = { 0, 0, 0, 0, 0.5 };
	struct sim_world *w = backlit_world();
	const struct sim_geometry *g = sim_world_geometry(w);
	struct lights_config lc;
	struct camera_config cc;
	struct lights l;
	struct camera cam;
	struct camera_frame f = { 0 };
	double px_mm = g->sensor_width_mm / CW, r_px, dark = 0, edge_bg, full;
	int n_dark = 0;

	(void)state;
	memset(&lc, 0, sizeof(lc));
	memset(&l, 0, sizeof(l));
	snprintf(lc.driver, sizeof(lc.driver), "sim");
	lc.channel_count = 5;
	l.ops = &lights_sim_ops;
	assert_int_equal(l.ops->open(&l, &lc, w), 0);
	sim_camera_config_default(&cc);
	cc.width = CW;
	cc.height = CH;
	cc.vignetting = 0;
	memset(&cam, 0, sizeof(cam));
	cam.ops = &camera_sim_ops;
	if (cam.ops->open(&cam, &cc, w))
		fail_msg("camera: %s", cam.error);
	assert_int_equal(cam.ops->start(&cam), 0);
	seat_sphere(w, 8, 0.1); /* a dark pearl */

	/* the backlight alone, 1500 us: 1 × SENSOR_E_PER_RADIANCE_US × 1500 e- of a 10000 e-
	 * well behind the pearl, and the pearl black: no LED lights it */
	grab(&cam, &l, backlight, 1500, &f);
	full = SENSOR_E_PER_RADIANCE_US * 1500 / cc.full_well_e;
	edge_bg = lum_at(&f, 3, 3);
	assert_double_equal(edge_bg, full, 0.03);
	assert_double_equal(lum_at(&f, CW - 4, CH / 2), full, 0.03);
	r_px = tan(asin(4.0 / 100)) * g->focal_length_mm / px_mm;
	for (int y = 0; y < CH; y++)
		for (int x = 0; x < CW; x++) {
			double dx = x + 0.5 - CW / 2.0, dy = y + 0.5 - CH / 2.0;

			if (lum_at(&f, x, y) < full / 2)
				n_dark++;
			if (dx * dx + dy * dy < 0.8 * r_px * r_px)
				dark = fmax(dark, lum_at(&f, x, y));
		}
	assert_true(dark < 0.005);
	assert_double_equal(sqrt(n_dark / M_PI), r_px, 1.0);

	/* half drive: half the radiance */
	grab(&cam, &l, half, 1500, &f);
	assert_double_equal(lum_at(&f, 3, 3), full / 2, 0.02);

	/* the LEDs alone: the enclosure stays dim (the backlight channel is no LED), the pearl
	 * lit */
	grab(&cam, &l, front, 1500, &f);
	assert_true(lum_at(&f, 3, 3) < 0.02);
	assert_true(lum_at(&f, CW / 2, CH / 2) > 0.01);

	/* both: the lit pearl over the bright panel */
	grab(&cam, &l, both, 1500, &f);
	assert_double_equal(lum_at(&f, 3, 3), full, 0.03);
	assert_true(lum_at(&f, CW / 2, CH / 2) < full / 2);

	image_free(&f.rgb);
	cam.ops->close(&cam);
	l.ops->close(&l);
	sim_world_destroy(w);
}

static void test_world_checks_the_backlight(void **state)
{
	struct sim_geometry g;
	struct sim_population p;
	char err[256];

	(void)state;
	sim_population_default(&p);
	backlit_geometry(&g);
	assert_int_equal(sim_world_check(&g, &p, err, sizeof(err)), 0);
	assert_true(sim_geometry_is_led(&g, 3));
	assert_false(sim_geometry_is_led(&g, BACKLIGHT_CHANNEL));
	assert_false(sim_geometry_is_led(&g, 5));
	{
		double power[HAL_MAX_CHANNELS] = { 0 };

		power[BACKLIGHT_CHANNEL] = 0.25;
		assert_double_equal(sim_geometry_backlight_drive(&g, power), 0.25, 0);
		g.backlight = false;
		assert_double_equal(sim_geometry_backlight_drive(&g, power), 0, 0);
		assert_true(sim_geometry_is_led(&g, BACKLIGHT_CHANNEL));
	}
	backlit_geometry(&g);
	g.backlight_channel = 5;
	assert_int_equal(sim_world_check(&g, &p, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "backlight channel 5"));
	backlit_geometry(&g);
	g.backlight_rgb[1] = -1;
	assert_int_equal(sim_world_check(&g, &p, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "backlight_rgb"));
}

/* ---- diameters by body family, config/sim.ini ---------------------------------------------- */

struct family_errors {
	int n;
	double max_mm, sum_mm;          /* |measured - truth| from the silhouette */
	double front_max_mm, front_sum_mm; /* the same frames measured front-lit (the control) */
	double lab_l_sum;               /* L* the station reports (from the front-lit step) */
};

/* config/sim.ini with a cheap nacre (one table of 30 periods), round pearls only, and no
 * calibration or log of its own. */
static struct rig_config *sim_ini(void)
{
	struct rig_config *cfg = malloc(sizeof(*cfg));
	char err[2048];

	assert_non_null(cfg);
	if (rig_config_load("config/sim.ini", cfg, err, sizeof(err)))
		fail_msg("%s", err);
	cfg->population.nacre_periods = 30;
	cfg->population.aragonite_nm_min = cfg->population.aragonite_nm_max = 360;
	cfg->population.off_round_fraction = 0;
	cfg->lights.log_path[0] = '\0';
	cfg->calibration_path[0] = '\0';
	cfg->calibration_loaded = false;
	cfg->mm_per_px = 0;
	cfg->flat_field_path[0] = '\0';
	return cfg;
}

static void capture_step(struct rig *rig, int step, struct camera_frame *frames)
{
	char err[512];
	int attempts = 0, ret;

	ret = rig_capture(rig, &rig->cfg->steps[step], &frames[step], &attempts, err,
			  sizeof(err));
	if (ret)
		fail_msg("capture step %d: %s", step, err);
}

static void test_diameter_by_family(void **state)
{
	struct rig_config *cfg = sim_ini(), *front = malloc(sizeof(*front));
	struct family_errors fam[SIM_BODY_FAMILY_COUNT];
	struct camera_frame frames[RIG_MAX_STEPS];
	struct vision_params sil_params, front_params;
	struct rig rig;
	char err[1024];
	double mm_sil, mm_front;
	bool hw;
	int done = 0;

	(void)state;
	memset(fam, 0, sizeof(fam));
	memset(frames, 0, sizeof(frames));
	assert_non_null(front);
	/* the plan measures the silhouette and takes the colour from ring */
	assert_true(cfg->backlight_channel >= 0);
	assert_true(rig_config_measures_silhouette(cfg));
	assert_string_equal(cfg->patterns[cfg->steps[cfg->measure_step].pattern].name,
			    "silhouette");
	assert_string_equal(cfg->patterns[cfg->steps[cfg->colour_step].pattern].name, "ring");
	/* the control: the same rig measuring the outline front-lit, in ring (as before the
	 * backlight) */
	*front = *cfg;
	front->measure_step = front->colour_step = cfg->colour_step;
	assert_false(rig_config_measures_silhouette(front));

	if (rig_open(&rig, cfg, RIG_LIGHTS | RIG_CAMERA, cache_dir, err, sizeof(err)))
		fail_msg("%s", err);
	if (rig_calibrate_scale(&rig, 8.0, NULL, &mm_sil, &hw, err, sizeof(err)))
		fail_msg("calibrate (silhouette): %s", err);
	rig.cfg = front;
	if (rig_calibrate_scale(&rig, 8.0, NULL, &mm_front, &hw, err, sizeof(err)))
		fail_msg("calibrate (front-lit): %s", err);
	rig.cfg = cfg;
	vision_params_default(&sil_params);
	sil_params.mm_per_px = mm_sil;
	front_params = sil_params;
	front_params.mm_per_px = mm_front;
	print_message("scale: %.6f mm/px from the silhouette, %.6f front-lit (nominal %.6f)\n",
		      mm_sil, mm_front, rig.mm_per_px);

	for (uint64_t index = 0; done < SIM_BODY_FAMILY_COUNT && index < 2000; index++) {
		const struct sim_population *pop = sim_world_population(rig.world);
		struct sim_pearl_truth t;
		struct pearl_measurement m;
		struct family_errors *fe;
		char why[512];
		double e;

		sim_population_draw(pop, pop->seed, index, &t);
		fe = &fam[t.family];
		if (fe->n == PER_FAMILY)
			continue;
		assert_int_equal(t.pearl.shape, RENDER_SHAPE_SPHERE);
		if (sim_world_place(rig.world, &t, err, sizeof(err)))
			fail_msg("%s", err);
		capture_step(&rig, cfg->colour_step, frames);
		capture_step(&rig, cfg->measure_step, frames);
		assert_int_equal(sim_world_eject(rig.world, 0, NULL), 0);

		if (station_measure(cfg, &rig.flat_field, &sil_params, frames, &m, why,
				    sizeof(why)))
			fail_msg("pearl %llu (%s): %s", (unsigned long long)t.id,
				 sim_body_family_name(t.family), why);
		e = fabs(m.diameter_mm - t.pearl.diameter_mm);
		if (e > TOLERANCE_MM)
			print_message("pearl %llu (%s, %.3f mm): silhouette %.3f mm\n",
				      (unsigned long long)t.id, sim_body_family_name(t.family),
				      t.pearl.diameter_mm, m.diameter_mm);
		fe->max_mm = fmax(fe->max_mm, e);
		fe->sum_mm += e;
		fe->lab_l_sum += m.mean_lab[0];

		/* front-lit: a dark pearl may even be lost in the enclosure (then its error is
		 * the whole diameter) */
		e = t.pearl.diameter_mm;
		if (!station_measure(front, &rig.flat_field, &front_params, frames, &m, why,
				     sizeof(why)))
			e = fabs(m.diameter_mm - t.pearl.diameter_mm);
		fe->front_max_mm = fmax(fe->front_max_mm, e);
		fe->front_sum_mm += e;
		if (++fe->n == PER_FAMILY)
			done++;
	}
	assert_int_equal(done, SIM_BODY_FAMILY_COUNT);

	for (int f = 0; f < SIM_BODY_FAMILY_COUNT; f++) {
		const struct family_errors *fe = &fam[f];

		print_message("%-6s n %d  L* %5.1f  |error| silhouette max %.4f mean %.4f mm; "
			      "front-lit max %.3f mean %.3f mm\n", sim_body_family_name(f), fe->n,
			      fe->lab_l_sum / fe->n, fe->max_mm, fe->sum_mm / fe->n,
			      fe->front_max_mm, fe->front_sum_mm / fe->n);
		assert_true(fe->max_mm <= TOLERANCE_MM);
	}
	/* the colour comes from the front-lit step, not from the black silhouette */
	assert_true(fam[SIM_BODY_WHITE].lab_l_sum / PER_FAMILY >
		    fam[SIM_BODY_DARK].lab_l_sum / PER_FAMILY + 20);
	assert_true(fam[SIM_BODY_DARK].lab_l_sum / PER_FAMILY > 20);
	assert_true(fam[SIM_BODY_DARK].lab_l_sum / PER_FAMILY < 50);
	/* the control: front-lit, the dark pearls miss the tolerance (the problem the backlight
	 * solves: their limb is as dark as the enclosure) */
	assert_true(fam[SIM_BODY_DARK].front_max_mm > 5 * TOLERANCE_MM);

	for (int i = 0; i < RIG_MAX_STEPS; i++)
		image_free(&frames[i].rgb);
	rig_close(&rig);
	free(front);
	free(cfg);
}

/* A silhouette step whose backlight stays dark (a failed panel) is not measured: the pearl
 * is ungradable and the reason says why. */
static void test_dark_backlight_is_ungradable(void **state)
{
	struct rig_config *cfg = sim_ini();
	struct camera_frame frames[RIG_MAX_STEPS];
	struct vision_params params;
	struct pearl_measurement m;
	struct camera *cam;
	struct rig rig;
	char err[1024], why[512];

	(void)state;
	memset(frames, 0, sizeof(frames));
	if (rig_open(&rig, cfg, RIG_LIGHTS | RIG_CAMERA, cache_dir, err, sizeof(err)))
		fail_msg("%s", err);
	cam = &rig.camera;
	vision_params_default(&params);
	params.mm_per_px = rig.mm_per_px;
	capture_step(&rig, cfg->colour_step, frames);
	/* the silhouette step's exposure with every light off */
	assert_int_equal(rig_set_pattern(&rig, -1, err, sizeof(err)), 0);
	assert_int_equal(cam->ops->set_exposure(cam, cfg->steps[cfg->measure_step].exposure_us,
						1), 0);
	assert_int_equal(cam->ops->grab(cam, &frames[cfg->measure_step], 100), 0);
	assert_int_equal(station_measure(cfg, NULL, &params, frames, &m, why, sizeof(why)),
			 -ENOENT);
	assert_non_null(strstr(why, "not backlit"));
	assert_non_null(strstr(why, "channel 4"));
	for (int i = 0; i < RIG_MAX_STEPS; i++)
		image_free(&frames[i].rgb);
	rig_close(&rig);
	free(cfg);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_silhouette_frame),
		cmocka_unit_test(test_world_checks_the_backlight),
		cmocka_unit_test(test_diameter_by_family),
		cmocka_unit_test(test_dark_backlight_is_ungradable),
	};
	int failed;

	if (!mkdtemp(cache_dir)) {
		perror("mkdtemp");
		return 1;
	}
	failed = cmocka_run_group_tests(tests, NULL, NULL);
	remove_dir(cache_dir);
	return failed;
}
