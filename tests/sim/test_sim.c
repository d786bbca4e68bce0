/* The simulated rig through its ops tables: lights and their log, the feeder's population
 * and truth, the camera's frames, injected faults, and the world shared between threads. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <dirent.h>
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "backends.h"
#include "sensor_model.h"
#include "sim_world.h"
#include "../core/test_util.h"

#define CW 160
#define CH 120

/* A cheap population: 30 nacre periods, three tablet thicknesses. */
static void small_population(struct sim_population *p, int count)
{
	sim_population_default(p);
	p->count = count;
	p->nacre_periods = 30;
	p->aragonite_nm_min = 340;
	p->aragonite_nm_max = 380;
	p->aragonite_nm_step = 20;
}

/* The tables the tests' worlds share through the disk cache (made in main). */
static char cache_dir[] = "/tmp/pearlrig-test-sim-XXXXXX";

static struct sim_world *make_world(int count)
{
	struct sim_geometry g;
	struct sim_population p;
	struct sim_world *w;

	sim_geometry_default(&g);
	small_population(&p, count);
	assert_int_equal(sim_world_create(&w, &g, &p, cache_dir), 0);
	return w;
}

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

static void open_lights(struct lights *l, struct sim_world *w, const char *log_path)
{
	struct lights_config cfg;

	memset(&cfg, 0, sizeof(cfg));
	memset(l, 0, sizeof(*l));
	snprintf(cfg.driver, sizeof(cfg.driver), "sim");
	cfg.channel_count = 4;
	if (log_path)
		snprintf(cfg.log_path, sizeof(cfg.log_path), "%s", log_path);
	l->ops = &lights_sim_ops;
	assert_int_equal(l->ops->open(l, &cfg, w), 0);
	assert_int_equal(l->channel_count, 4);
}

static void open_camera(struct camera *cam, struct sim_world *w, struct camera_config *cfg)
{
	struct camera_config def;

	if (!cfg) {
		sim_camera_config_default(&def);
		def.width = CW;
		def.height = CH;
		cfg = &def;
	}
	memset(cam, 0, sizeof(*cam));
	cam->ops = &camera_sim_ops;
	if (cam->ops->open(cam, cfg, w))
		fail_msg("camera open: %s", cam->error);
	assert_int_equal(cam->ops->start(cam), 0);
}

static void set4(struct lights *l, double a, double b, double c, double d)
{
	double p[4] = { a, b, c, d };

	assert_int_equal(l->ops->set(l, p), 0);
}

/* Seat a plain 8 mm white sphere at (x, y) mm. */
static void seat_sphere(struct sim_world *w, double x, double y)
{
	struct sim_pearl_truth t;
	char err[256];

	sim_population_draw(sim_world_population(w), 1, 0, &t);
	t.pearl.shape = RENDER_SHAPE_SPHERE;
	t.pearl.axis_ratio = 1;
	t.pearl.diameter_mm = 8;
	t.pearl.position_mm[0] = x;
	t.pearl.position_mm[1] = y;
	t.pearl.grain_strength = 0;
	t.pearl.blemish_density_per_mm2 = 0;
	for (int c = 0; c < 3; c++)
		t.pearl.body_rgb[c] = 0.9;
	if (sim_world_place(w, &t, err, sizeof(err)))
		fail_msg("%s", err);
}

static double mean_rgb(const struct camera_frame *f, int x, int y)
{
	const float *p = image_at(&f->rgb, x, y);

	return (p[0] + p[1] + p[2]) / 3;
}

/* ---- lights -------------------------------------------------------------------------------- */

static void test_lights_log(void **state)
{
	char path[] = "/tmp/pearlrig-lights-XXXXXX", line[256];
	const char *expect[] = { "1 0 0 0", "0 1 1 0", "0 0 0 1", "0 0 0 0", "0 0 0 0" };
	struct sim_world *w = make_world(1);
	struct lights l;
	double got[4], world_power[HAL_MAX_CHANNELS];
	long long last = -1;
	int fd, n = 0;
	FILE *f;

	(void)state;
	fd = mkstemp(path);
	assert_true(fd >= 0);
	close(fd);
	open_lights(&l, w, path);
	set4(&l, 1, 0, 0, 0);
	set4(&l, 1, 0, 0, 0);   /* no change: no line */
	set4(&l, 0, 1, 0.5, 0);
	set4(&l, 0, 1, 0.7, 0); /* the same on/off state: no line */
	assert_int_equal(l.ops->get(&l, got), 0);
	assert_double_equal(got[2], 0.7, 0);
	sim_world_get_lights(w, world_power);
	assert_double_equal(world_power[1], 1, 0);
	assert_double_equal(world_power[2], 0.7, 0);
	set4(&l, 0, 0, 0, 1);
	{
		double bad[4] = { 0, 2, 0, 0 };

		assert_int_equal(l.ops->set(&l, bad), -EINVAL); /* and all off */
		assert_non_null(strstr(l.error, "channel 1"));
		assert_int_equal(l.ops->get(&l, got), 0);
		assert_double_equal(got[3], 0, 0);
	}
	l.ops->close(&l);
	l.ops->close(&l); /* twice is harmless */
	sim_world_get_lights(w, world_power);
	for (int c = 0; c < 4; c++)
		assert_double_equal(world_power[c], 0, 0);

	f = fopen(path, "r");
	assert_non_null(f);
	while (fgets(line, sizeof(line), f)) {
		long long ms;
		int used = 0;

		assert_true(n < 5);
		assert_int_equal(sscanf(line, "%lld %n", &ms, &used), 1);
		assert_true(ms >= last);
		last = ms;
		assert_int_equal(line[strlen(line) - 1], '\n');
		line[strlen(line) - 1] = 0;
		assert_string_equal(line + used, expect[n]);
		n++;
	}
	assert_int_equal(n, 5);
	fclose(f);
	unlink(path);
	sim_world_destroy(w);
}

static void test_lights_busy_and_half_open(void **state)
{
	struct lights_config cfg;
	struct lights l;

	(void)state;
	memset(&cfg, 0, sizeof(cfg));
	memset(&l, 0, sizeof(l));
	cfg.channel_count = 4;
	cfg.fault_busy = true;
	l.ops = &lights_sim_ops;
	assert_int_equal(l.ops->open(&l, &cfg, NULL), -EBUSY);
	assert_non_null(strstr(l.error, "line busy (simulated)"));
	l.ops->close(&l); /* half open: nothing to do, no crash */
	cfg.fault_busy = false;
	cfg.channel_count = 0;
	assert_int_equal(l.ops->open(&l, &cfg, NULL), -EINVAL);
	l.ops->close(&l);
	/* the world's LED count must match */
	{
		struct sim_world *w = make_world(1);

		cfg.channel_count = 3;
		assert_int_equal(l.ops->open(&l, &cfg, w), -EINVAL);
		assert_non_null(strstr(l.error, "4 LEDs"));
		l.ops->close(&l);
		sim_world_destroy(w);
	}
}

/* ---- feeder -------------------------------------------------------------------------------- */

static void open_feeder(struct feeder *f, struct sim_world *w, uint64_t seed)
{
	struct feeder_config cfg;

	memset(&cfg, 0, sizeof(cfg));
	memset(f, 0, sizeof(*f));
	cfg.bin_count = 4;
	cfg.seed = seed;
	f->ops = &feeder_sim_ops;
	assert_int_equal(f->ops->open(f, &cfg, w), 0);
}

static void test_feeder_deterministic_and_runs_dry(void **state)
{
	struct sim_world *a = make_world(5), *b = make_world(5), *c = make_world(5);
	struct feeder fa, fb, fc;
	uint64_t id;
	int differ = 0;

	(void)state;
	open_feeder(&fa, a, 11);
	open_feeder(&fb, b, 11);
	open_feeder(&fc, c, 12);
	for (int i = 0; i < 5; i++) {
		struct sim_pearl_truth ta, tb, tc;

		assert_int_equal(fa.ops->next(&fa, &id, 100), 0);
		assert_int_equal(id, (uint64_t)i + 1);
		assert_int_equal(fb.ops->next(&fb, &id, 100), 0);
		assert_int_equal(fc.ops->next(&fc, &id, 100), 0);
		assert_int_equal(sim_world_truth(a, id, &ta), 0);
		assert_int_equal(sim_world_truth(b, id, &tb), 0);
		assert_int_equal(sim_world_truth(c, id, &tc), 0);
		assert_memory_equal(&ta, &tb, sizeof(ta));
		assert_int_equal(ta.bin, -1);
		differ += ta.pearl.diameter_mm != tc.pearl.diameter_mm;
		assert_int_equal(fa.ops->eject(&fa, i % 4), 0);
		assert_int_equal(sim_world_truth(a, id, &ta), 0);
		assert_int_equal(ta.bin, i % 4);
	}
	assert_int_equal(differ, 5);
	assert_int_equal(fa.ops->next(&fa, &id, 100), -ENODATA);
	assert_int_equal(fa.ops->next(&fa, &id, 100), -ENODATA);
	assert_int_equal(fa.ops->eject(&fa, 0), -ENOENT); /* nothing seated */
	assert_int_equal(fa.ops->eject(&fa, 4), -EINVAL);
	assert_int_equal(sim_world_pearl_count(a), 5);
	{
		struct sim_pearl_truth t;

		assert_int_equal(sim_world_truth(a, 0, &t), -ENOENT);
		assert_int_equal(sim_world_truth(a, 6, &t), -ENOENT);
	}
	/* three tablet thicknesses at most: three tables */
	assert_true(sim_world_table_count(a) <= 3);
	fa.ops->close(&fa);
	fb.ops->close(&fb);
	fc.ops->close(&fc);
	fa.ops->close(&fa);
	sim_world_destroy(a);
	sim_world_destroy(b);
	sim_world_destroy(c);
}

/* The population's spread, drawn without a world (pure). */
static void test_population_spread(void **state)
{
	struct sim_population p;
	int n = 3000, off_round = 0, family[SIM_BODY_FAMILY_COUNT] = { 0 }, shapes[5] = { 0 };

	(void)state;
	small_population(&p, n);
	p.position_jitter_mm = 0.5;
	for (int i = 0; i < n; i++) {
		struct sim_pearl_truth t, again;
		double k, r;

		sim_population_draw(&p, 99, (uint64_t)i, &t);
		sim_population_draw(&p, 99, (uint64_t)i, &again);
		assert_memory_equal(&t, &again, sizeof(t));
		assert_true(t.pearl.diameter_mm >= 6 && t.pearl.diameter_mm <= 10);
		k = (t.nacre.aragonite_nm - 340) / 20;
		assert_double_equal(k, round(k), 1e-9);
		assert_true(k >= 0 && k <= 2);
		assert_int_equal(t.nacre.periods, 30);
		assert_true(t.luster >= 0 && t.luster <= 1 && t.depth >= 0 && t.depth <= 1 &&
			    t.grain >= 0 && t.grain <= 1);
		assert_true(t.pearl.blemish_density_per_mm2 <= p.blemish_density_max_per_mm2);
		r = hypot(t.pearl.position_mm[0], t.pearl.position_mm[1]);
		assert_true(r <= 0.5);
		off_round += t.pearl.shape != RENDER_SHAPE_SPHERE;
		shapes[t.pearl.shape]++;
		family[t.family]++;
		assert_null(t.pearl.tables);
	}
	assert_double_equal((double)off_round / n, 0.2, 0.03);
	for (int s = 1; s < 5; s++)
		assert_true(shapes[s] > 60);
	for (int f = 0; f < SIM_BODY_FAMILY_COUNT; f++) {
		assert_true(family[f] > 150);
		assert_string_not_equal(sim_body_family_name(f), "unknown");
	}
}

/* ---- camera -------------------------------------------------------------------------------- */

struct blob {
	double cx, cy, area;
};

/* Pixels brighter than threshold: centroid and count. */
static struct blob find_blob(const struct camera_frame *f, double threshold)
{
	struct blob b = { 0, 0, 0 };

	for (int y = 0; y < f->rgb.height; y++)
		for (int x = 0; x < f->rgb.width; x++)
			if (mean_rgb(f, x, y) > threshold) {
				b.cx += x + 0.5;
				b.cy += y + 0.5;
				b.area++;
			}
	if (b.area > 0) {
		b.cx /= b.area;
		b.cy /= b.area;
	}
	return b;
}

static void grab_ok(struct camera *cam, struct camera_frame *f)
{
	int ret = cam->ops->grab(cam, f, 100);

	if (ret)
		fail_msg("grab: %d %s", ret, cam->error);
}

static void test_frame_geometry_and_lights(void **state)
{
	struct sim_world *w = make_world(1);
	const struct sim_geometry *g = sim_world_geometry(w);
	struct lights l;
	struct camera cam;
	struct camera_frame f = { 0 };
	struct blob b;
	double px_mm = g->sensor_width_mm / CW, ex, ey, r_px, left = 0, right = 0, mx = 0;

	(void)state;
	open_lights(&l, w, NULL);
	open_camera(&cam, w, NULL);
	assert_int_equal(cam.width, CW);
	assert_int_equal(cam.height, CH);
	seat_sphere(w, 2, 1);

	/* all four LEDs, short exposure: the pearl is the bright disc where the pinhole puts it */
	set4(&l, 1, 1, 1, 1);
	assert_int_equal(cam.ops->set_exposure(&cam, 2000, 1), 0);
	grab_ok(&cam, &f);
	assert_int_equal(f.rgb.width, CW);
	assert_int_equal(f.rgb.channels, 3);
	b = find_blob(&f, 0.05);
	/* x image right = rig +x, y up = rig +y; depth 100 mm, focal 25 mm */
	ex = CW / 2.0 + 2 * g->focal_length_mm / 100 / px_mm;
	ey = CH / 2.0 - 1 * g->focal_length_mm / 100 / px_mm;
	assert_double_equal(b.cx, ex, 0.7);
	assert_double_equal(b.cy, ey, 0.7);
	r_px = tan(asin(4.0 / 100)) * g->focal_length_mm / px_mm;
	assert_double_equal(sqrt(b.area / M_PI), r_px, 1.5);

	/* LED 0 only (at +x): the right half of the pearl is the lit one */
	set4(&l, 1, 0, 0, 0);
	assert_int_equal(cam.ops->set_exposure(&cam, 10000, 1), 0);
	grab_ok(&cam, &f);
	for (int y = 0; y < CH; y++)
		for (int x = 0; x < CW; x++) {
			double dx = x + 0.5 - ex, dy = y + 0.5 - ey;

			if (dx * dx + dy * dy < 0.8 * r_px * r_px)
				*(dx > 0 ? &right : &left) += mean_rgb(&f, x, y);
		}
	assert_true(right > 3 * left);

	/* everything off: black apart from noise (black level is subtracted) */
	set4(&l, 0, 0, 0, 0);
	grab_ok(&cam, &f);
	for (int y = 0; y < CH; y++)
		for (int x = 0; x < CW; x++)
			for (int c = 0; c < 3; c++)
				mx = fmax(mx, image_at(&f.rgb, x, y)[c]);
	assert_true(mx < 0.01);

	image_free(&f.rgb);
	cam.ops->close(&cam);
	l.ops->close(&l);
	sim_world_destroy(w);
}

static void test_exposure_doubles_signal(void **state)
{
	struct sim_world *w = make_world(1);
	struct lights l;
	struct camera cam;
	struct camera_frame f[3];
	double sum[3] = { 0, 0, 0 };
	int used = 0;

	(void)state;
	memset(f, 0, sizeof(f));
	open_lights(&l, w, NULL);
	open_camera(&cam, w, NULL);
	seat_sphere(w, 0, 0);
	set4(&l, 0, 1, 0, 0);
	/* exposures 1, 2 ms and 1 ms at gain 2; compare where no frame saturates (highlights
	 * do) and the signal is well above the noise */
	for (int k = 0; k < 3; k++) {
		assert_int_equal(cam.ops->set_exposure(&cam, k == 1 ? 2000 : 1000, k == 2 ? 2 : 1), 0);
		assert_double_equal(cam.exposure_us, k == 1 ? 2000 : 1000, 0);
		grab_ok(&cam, &f[k]);
	}
	for (size_t i = 0; i < (size_t)CW * CH * 3; i++) {
		if (f[0].rgb.pixels[i] < 0.02f || f[1].rgb.pixels[i] > 0.99f ||
		    f[2].rgb.pixels[i] > 0.99f)
			continue;
		for (int k = 0; k < 3; k++)
			sum[k] += f[k].rgb.pixels[i];
		used++;
	}
	assert_true(used > 500);
	assert_double_equal(sum[1] / sum[0], 2, 0.04);
	assert_double_equal(sum[2] / sum[0], 2, 0.04); /* analogue gain doubles it too */
	for (int k = 0; k < 3; k++)
		image_free(&f[k].rgb);
	cam.ops->close(&cam);
	l.ops->close(&l);
	sim_world_destroy(w);
}

static void test_frames_reproducible_and_empty_seat(void **state)
{
	struct sim_world *w = make_world(3);
	struct lights l;
	struct camera a, b;
	struct feeder fd;
	struct camera_frame fa = { 0 }, fb = { 0 };
	size_t bytes = (size_t)CW * CH * 3 * sizeof(float);
	uint64_t id;

	(void)state;
	open_lights(&l, w, NULL);
	open_feeder(&fd, w, 5);
	set4(&l, 1, 0, 1, 0);

	/* nothing seated yet: the empty enclosure, uniform apart from noise */
	open_camera(&a, w, NULL);
	grab_ok(&a, &fa);
	assert_true(find_blob(&fa, 0.1).area == 0);
	assert_true(mean_rgb(&fa, CW / 2, CH / 2) > 0.005); /* the lit enclosure */
	a.ops->close(&a);

	assert_int_equal(fd.ops->next(&fd, &id, 100), 0);
	open_camera(&a, w, NULL);
	open_camera(&b, w, NULL);
	grab_ok(&a, &fa);
	grab_ok(&b, &fb);
	assert_int_equal(fa.sequence, 0);
	assert_int_equal(fb.sequence, 0);
	assert_memory_equal(fa.rgb.pixels, fb.rgb.pixels, bytes);
	assert_true(find_blob(&fa, 0.1).area > 100);
	grab_ok(&b, &fb); /* the next frame: new noise */
	assert_int_equal(fb.sequence, 1);
	assert_memory_not_equal(fa.rgb.pixels, fb.rgb.pixels, bytes);
	assert_true(fb.timestamp_ns >= fa.timestamp_ns);

	/* ejected: the seat is empty again */
	assert_int_equal(fd.ops->eject(&fd, 1), 0);
	grab_ok(&a, &fa);
	assert_true(find_blob(&fa, 0.1).area == 0);

	image_free(&fa.rgb);
	image_free(&fb.rgb);
	a.ops->close(&a);
	b.ops->close(&b);
	a.ops->close(&a);
	fd.ops->close(&fd);
	l.ops->close(&l);
	sim_world_destroy(w);
}

/* Grab n times; count each result. */
static void count_results(struct camera *cam, int n, int *ok, int *timeout, int *eio,
			  int *outcomes)
{
	struct camera_frame f = { 0 };

	*ok = *timeout = *eio = 0;
	for (int i = 0; i < n; i++) {
		int ret = cam->ops->grab(cam, &f, 50);

		outcomes[i] = ret;
		if (!ret)
			(*ok)++;
		else if (ret == -ETIMEDOUT)
			(*timeout)++;
		else if (ret == -EIO)
			(*eio)++;
		else
			fail_msg("unexpected %d: %s", ret, cam->error);
	}
	image_free(&f.rgb);
}

static void test_faults(void **state)
{
	struct sim_world *w = make_world(1); /* nothing seated: grabs are cheap */
	struct camera_config cfg;
	struct camera a, b;
	struct camera_frame f = { 0 };
	int n = 400, ok, to, eio, ok2, to2, eio2, out_a[400], out_b[400];

	(void)state;
	sim_camera_config_default(&cfg);
	cfg.width = 32;
	cfg.height = 24;
	cfg.seed = 77;
	cfg.fault_timeout_rate = 0.2;
	cfg.fault_garbage_rate = 0.25;
	open_camera(&a, w, &cfg);
	open_camera(&b, w, &cfg);
	count_results(&a, n, &ok, &to, &eio, out_a);
	count_results(&b, n, &ok2, &to2, &eio2, out_b);
	assert_memory_equal(out_a, out_b, sizeof(out_a)); /* seeded: the same faults */
	assert_double_equal((double)to / n, 0.2, 0.05);
	assert_double_equal((double)eio / n, 0.8 * 0.25, 0.05);
	assert_int_equal(ok + to + eio, n);
	a.ops->close(&a);
	b.ops->close(&b);

	/* a camera that vanishes after 5 frames */
	sim_camera_config_default(&cfg);
	cfg.width = 32;
	cfg.height = 24;
	cfg.fault_vanish_after = 5;
	open_camera(&a, w, &cfg);
	for (int i = 0; i < 5; i++)
		assert_int_equal(a.ops->grab(&a, &f, 50), 0);
	for (int i = 0; i < 3; i++)
		assert_int_equal(a.ops->grab(&a, &f, 50), -ENODEV);
	assert_non_null(strstr(a.error, "gone"));
	assert_int_equal(a.ops->start(&a), -ENODEV);
	assert_int_equal(a.ops->set_exposure(&a, 1000, 1), -ENODEV);
	a.ops->close(&a);

	/* bad configs and half-open devices */
	cfg.bit_depth = 20;
	memset(&a, 0, sizeof(a));
	a.ops = &camera_sim_ops;
	assert_int_equal(a.ops->open(&a, &cfg, w), -EINVAL);
	assert_non_null(strstr(a.error, "bit_depth"));
	assert_null(a.priv);
	a.ops->close(&a);
	assert_int_equal(a.ops->open(&a, &cfg, NULL), -EINVAL);
	sim_camera_config_default(&cfg);
	open_camera(&a, w, &cfg);
	assert_int_equal(a.ops->stop(&a), 0);
	assert_int_equal(a.ops->grab(&a, &f, 50), -EINVAL); /* not streaming */
	a.ops->close(&a);
	image_free(&f.rgb);
	sim_world_destroy(w);
}

static void test_tables_persist_in_cache_dir(void **state)
{
	char dir[] = "/tmp/pearlrig-simcache-XXXXXX";
	struct sim_geometry g;
	struct sim_population p;
	struct sim_world *w;
	struct nacre n;
	const struct nacre_tables *t1, *t2;
	char err[256];
	struct dirent *e;
	DIR *d;
	int files = 0;

	(void)state;
	assert_non_null(mkdtemp(dir));
	sim_geometry_default(&g);
	small_population(&p, 1);
	assert_int_equal(sim_world_create(&w, &g, &p, dir), 0);
	nacre_default(&n);
	n.periods = 20;
	assert_int_equal(sim_world_tables(w, &n, &t1, err, sizeof(err)), 0);
	assert_int_equal(sim_world_tables(w, &n, &t2, err, sizeof(err)), 0);
	assert_ptr_equal(t1, t2);
	assert_int_equal(t1->spec.angle_count, SIM_TABLE_ANGLE_COUNT);
	assert_int_equal(t1->spec.samples, SIM_TABLE_SAMPLES);
	assert_int_equal(sim_world_table_count(w), 1);
	sim_world_destroy(w);
	d = opendir(dir);
	assert_non_null(d);
	while ((e = readdir(d))) {
		char path[512];

		if (e->d_name[0] == '.')
			continue;
		files++;
		snprintf(path, sizeof(path), "%s/%s", dir, e->d_name);
		unlink(path);
	}
	closedir(d);
	rmdir(dir);
	assert_int_equal(files, 1);
}

static void test_world_rejects_bad_input(void **state)
{
	struct sim_geometry g;
	struct sim_population p;
	struct sim_world *w;
	char err[256];

	(void)state;
	sim_geometry_default(&g);
	small_population(&p, 1);
	assert_int_equal(sim_world_check(&g, &p, err, sizeof(err)), 0);
	g.led_count = RENDER_MAX_LIGHTS + 1;
	assert_int_equal(sim_world_check(&g, &p, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "led_count"));
	assert_int_equal(sim_world_create(&w, &g, &p, NULL), -EINVAL);
	assert_null(w);
	sim_geometry_default(&g);
	p.diameter_mm_max = 1;
	assert_int_equal(sim_world_check(&g, &p, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "diameters"));
	small_population(&p, 1);
	p.aragonite_nm_step = 0.01;
	assert_int_equal(sim_world_check(&g, &p, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "step"));
}

/* ---- threads: one grabs while the other feeds ---------------------------------------------- */

struct feeder_job {
	struct feeder *f;
	int fed, err;
};

static void *feed_thread(void *arg)
{
	struct feeder_job *job = arg;
	uint64_t id;

	for (;;) {
		int ret = job->f->ops->next(job->f, &id, 10);

		if (ret == -ENODATA)
			break;
		if (ret || job->f->ops->eject(job->f, (int)(id % 4))) {
			job->err = 1;
			break;
		}
		job->fed++;
	}
	return NULL;
}

static void test_threads_share_the_world(void **state)
{
	struct sim_world *w = make_world(12);
	struct lights l;
	struct camera cam;
	struct feeder fd;
	struct camera_frame f = { 0 };
	struct feeder_job job = { .f = &fd };
	pthread_t t;

	(void)state;
	open_lights(&l, w, NULL);
	open_feeder(&fd, w, 3);
	open_camera(&cam, w, NULL);
	assert_int_equal(pthread_create(&t, NULL, feed_thread, &job), 0);
	for (int i = 0; i < 12; i++) {
		set4(&l, i & 1, (i >> 1) & 1, 1, 0);
		grab_ok(&cam, &f);
	}
	assert_int_equal(pthread_join(t, NULL), 0);
	assert_int_equal(job.err, 0);
	assert_int_equal(job.fed, 12);
	assert_int_equal(sim_world_pearl_count(w), 12);
	for (uint64_t id = 1; id <= 12; id++) {
		struct sim_pearl_truth tr;

		assert_int_equal(sim_world_truth(w, id, &tr), 0);
		assert_int_equal(tr.bin, (int)(id % 4));
	}
	image_free(&f.rgb);
	cam.ops->close(&cam);
	fd.ops->close(&fd);
	l.ops->close(&l);
	sim_world_destroy(w);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_lights_log),
		cmocka_unit_test(test_lights_busy_and_half_open),
		cmocka_unit_test(test_feeder_deterministic_and_runs_dry),
		cmocka_unit_test(test_population_spread),
		cmocka_unit_test(test_frame_geometry_and_lights),
		cmocka_unit_test(test_exposure_doubles_signal),
		cmocka_unit_test(test_frames_reproducible_and_empty_seat),
		cmocka_unit_test(test_faults),
		cmocka_unit_test(test_tables_persist_in_cache_dir),
		cmocka_unit_test(test_world_rejects_bad_input),
		cmocka_unit_test(test_threads_share_the_world),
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
