/* The simulated camera: renders the seated pearl (the world's) under the LEDs that are on,
 * through a pinhole at the rig geometry's pose, then exposes the radiance on the sensor model
 * (sensor_model.h). Units: the renderer's radiance is in units of the LEDs' power (irradiance
 * at 1 mm); the sensor collects SENSOR_E_PER_RADIANCE_US electrons per unit radiance per µs.
 *
 * Behind and around the pearl the camera sees the enclosure, and the pearl mirrors it: its
 * radiance is geometry.enclosure_rgb with every LED at full drive, scaled by the share of the
 * LEDs' irradiance at the seat that is on (so all LEDs off is dark). With a backlight
 * (sim_world.h) its drive times backlight_rgb is added behind the pearl, which covers it by
 * its coverage (alpha): a dark silhouette, lit by the LEDs that are on and nothing else. A
 * frame with the backlight alone renders the pearl's coverage only (every component is 0).
 *
 * Faults, drawn per grab from (cfg->seed, grab number) so a run is reproducible:
 * fault_timeout_rate → -ETIMEDOUT after sleeping min(timeout_ms, 2) ms; fault_garbage_rate →
 * -EIO (the frame is dropped, as hal.h says of unusable frames); after fault_vanish_after
 * delivered frames every call returns -ENODEV. A grab that fails still uses up its sequence
 * number, as a dropped frame does on a real stream. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "backends.h"
#include "render.h"
#include "rng.h"
#include "sensor_model.h"
#include "sim_radiance.h"
#include "sim_world.h"

#define FAULT_SALT 0x6661756c74730a01ull /* fault draws use a stream apart from the noise */
#define TIMEOUT_SLEEP_MAX_MS 2
#define EXPOSURE_US_MIN 1.0
#define EXPOSURE_US_MAX 1e7
#define GAIN_MAX 64.0

struct camera_sim {
	struct sim_world *world;
	struct camera_config cfg;
	struct sensor_model sensor;
	bool started, vanished;
	uint32_t sequence;  /* grabs attempted */
	uint32_t delivered; /* frames handed out */
	struct sim_radiance scratch;
	struct image radiance; /* 3 channels */
	struct image raw;      /* the mosaic's scratch */
};

static uint64_t now_ns(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static void sleep_ms(int ms)
{
	struct timespec ts = { .tv_sec = ms / 1000, .tv_nsec = (long)(ms % 1000) * 1000000L };

	while (nanosleep(&ts, &ts) && errno == EINTR)
		;
}

static int camera_sim_open_priv(struct camera *cam, const struct camera_config *cfg,
			   struct sim_world *world)
{
	struct camera_sim *s;
	int ret;

	if (!world) {
		snprintf(cam->error, sizeof(cam->error), "sim camera: no sim world");
		return -EINVAL;
	}
	s = calloc(1, sizeof(*s));
	if (!s) {
		snprintf(cam->error, sizeof(cam->error), "sim camera: out of memory");
		return -ENOMEM;
	}
	cam->priv = s;
	s->world = world;
	s->cfg = *cfg;
	if (!s->cfg.width)
		s->cfg.width = 640;
	if (!s->cfg.height)
		s->cfg.height = 480;
	if (!s->cfg.bit_depth)
		s->cfg.bit_depth = 12;
	if (!(s->cfg.full_well_e > 0))
		s->cfg.full_well_e = 10000;
	if (s->cfg.width < 1 || s->cfg.height < 1 || s->cfg.width > IMAGE_MAX_SIZE ||
	    s->cfg.height > IMAGE_MAX_SIZE) {
		snprintf(cam->error, sizeof(cam->error), "sim camera: size %d x %d not supported",
			 s->cfg.width, s->cfg.height);
		return -EINVAL;
	}
	if (!(cfg->fault_timeout_rate >= 0 && cfg->fault_timeout_rate <= 1) ||
	    !(cfg->fault_garbage_rate >= 0 && cfg->fault_garbage_rate <= 1) ||
	    cfg->fault_vanish_after < 0) {
		snprintf(cam->error, sizeof(cam->error),
			 "sim camera: fault rates must be in [0, 1], vanish_after >= 0");
		return -EINVAL;
	}
	s->sensor.bit_depth = s->cfg.bit_depth;
	s->sensor.full_well_e = s->cfg.full_well_e;
	s->sensor.read_noise_e = s->cfg.read_noise_e;
	s->sensor.dark_current_e_per_s = s->cfg.dark_current_e_per_s;
	s->sensor.black_level_dn = s->cfg.black_level_dn;
	s->sensor.vignetting = s->cfg.vignetting;
	s->sensor.bayer = s->cfg.bayer;
	s->sensor.e_per_radiance_us = SENSOR_E_PER_RADIANCE_US;
	ret = sensor_model_validate(&s->sensor, cam->error, sizeof(cam->error));
	if (ret)
		return ret;
	cam->width = s->cfg.width;
	cam->height = s->cfg.height;
	cam->format = CAMERA_FORMAT_RGB24; /* the sim delivers RGB whatever was asked */
	cam->exposure_us = 10000.0;
	cam->gain = 1.0;
	return 0;
}

static void camera_sim_close(struct camera *cam);

static int camera_sim_open(struct camera *cam, const struct camera_config *cfg,
			   struct sim_world *world)
{
	int ret = camera_sim_open_priv(cam, cfg, world);

	if (ret)
		camera_sim_close(cam); /* the message in cam->error stays */
	return ret;
}

static int camera_sim_set_exposure(struct camera *cam, double exposure_us, double gain)
{
	struct camera_sim *s = cam->priv;

	if (!s)
		return -EBADF;
	if (s->vanished) {
		snprintf(cam->error, sizeof(cam->error), "sim camera: device gone (simulated)");
		return -ENODEV;
	}
	if (!isfinite(exposure_us) || !isfinite(gain)) {
		snprintf(cam->error, sizeof(cam->error), "sim camera: exposure and gain must be finite");
		return -EINVAL;
	}
	cam->exposure_us = exposure_us < EXPOSURE_US_MIN ? EXPOSURE_US_MIN :
			   exposure_us > EXPOSURE_US_MAX ? EXPOSURE_US_MAX : exposure_us;
	cam->gain = gain < 1.0 ? 1.0 : gain > GAIN_MAX ? GAIN_MAX : gain;
	return 0;
}

static int camera_sim_start(struct camera *cam)
{
	struct camera_sim *s = cam->priv;

	if (!s)
		return -EBADF;
	if (s->vanished) {
		snprintf(cam->error, sizeof(cam->error), "sim camera: device gone (simulated)");
		return -ENODEV;
	}
	s->started = true;
	return 0;
}

static int camera_sim_stop(struct camera *cam)
{
	struct camera_sim *s = cam->priv;

	if (!s)
		return -EBADF;
	s->started = false;
	return 0;
}

/* Render the view into s->radiance (3 channels): the pearl over the enclosure (and the
 * backlight, when it is on). */
static int render_view(struct camera *cam, struct camera_sim *s, const struct sim_view *view)
{
	return sim_radiance_render(&s->scratch, sim_world_geometry(s->world),
				   view->pearl_present ? &view->truth : NULL, view->tables, view->power,
				   cam->width, cam->height, &s->radiance, cam->error, sizeof(cam->error));
}

static int camera_sim_grab(struct camera *cam, struct camera_frame *frame, int timeout_ms)
{
	struct camera_sim *s = cam->priv;
	struct sim_view view;
	struct rng r;
	uint32_t seq;
	double u_timeout, u_garbage;
	int ret;

	if (!s)
		return -EBADF;
	if (s->vanished || (s->cfg.fault_vanish_after > 0 &&
			    s->delivered >= (uint32_t)s->cfg.fault_vanish_after)) {
		s->vanished = true;
		s->started = false;
		snprintf(cam->error, sizeof(cam->error), "sim camera: device gone (simulated)");
		return -ENODEV;
	}
	if (!s->started) {
		snprintf(cam->error, sizeof(cam->error), "sim camera: grab before start");
		return -EINVAL;
	}
	seq = s->sequence++;
	rng_stream(&r, s->cfg.seed ^ FAULT_SALT, seq);
	u_timeout = rng_uniform(&r);
	u_garbage = rng_uniform(&r);
	if (u_timeout < s->cfg.fault_timeout_rate) {
		int ms = timeout_ms < TIMEOUT_SLEEP_MAX_MS ? timeout_ms : TIMEOUT_SLEEP_MAX_MS;

		if (ms > 0)
			sleep_ms(ms);
		snprintf(cam->error, sizeof(cam->error),
			 "sim camera: no frame in %d ms (simulated timeout)", timeout_ms);
		return -ETIMEDOUT;
	}
	if (u_garbage < s->cfg.fault_garbage_rate) {
		snprintf(cam->error, sizeof(cam->error),
			 "sim camera: frame %u corrupt, dropped (simulated)", seq);
		return -EIO;
	}

	sim_world_view(s->world, &view);
	ret = render_view(cam, s, &view);
	if (ret)
		return ret;
	ret = sensor_model_apply(&s->sensor, &s->radiance, cam->exposure_us, cam->gain,
				 s->cfg.seed, seq, &frame->rgb, &s->raw);
	if (ret) {
		snprintf(cam->error, sizeof(cam->error), "sim camera: sensor model failed: %s",
			 strerror(-ret));
		return ret;
	}
	frame->sequence = seq;
	frame->timestamp_ns = now_ns();
	s->delivered++;
	return 0;
}

static void camera_sim_close(struct camera *cam)
{
	struct camera_sim *s = cam->priv;

	if (!s)
		return;
	s->started = false;
	sim_radiance_free(&s->scratch);
	image_free(&s->radiance);
	image_free(&s->raw);
	free(s);
	cam->priv = NULL;
}

const struct camera_ops camera_sim_ops = {
	.name = "sim",
	.open = camera_sim_open,
	.set_exposure = camera_sim_set_exposure,
	.start = camera_sim_start,
	.grab = camera_sim_grab,
	.stop = camera_sim_stop,
	.close = camera_sim_close,
};
