/* The rig's hardware layer: small ops tables (as Zephyr's driver APIs and SQLite's VFS), one
 * file per backend. A device is a struct holding its ops and the backend's private state;
 * the application only ever calls the hal_* wrappers below. Functions that fail return a
 * negative errno and leave a message in the device's `error` text. */
#ifndef PEARLRIG_HAL_H
#define PEARLRIG_HAL_H

#include <stdbool.h>
#include <stdint.h>

#include "image.h"

#define HAL_MAX_CHANNELS 32
#define HAL_MAX_BINS 8
#define HAL_ERROR_LEN 256
#define HAL_NAME_LEN 128

struct sim_world; /* shared by the simulated lights, camera and feeder (sim/sim_world.h) */

/* ---- lights: a bank of LED channels ------------------------------------------------- */

struct lights_config {
	char driver[16];                 /* "gpiod" or "sim" */
	char chip[HAL_NAME_LEN];         /* gpiod: chip name ("gpiochip0"), path or label */
	char consumer[32];               /* gpiod: consumer name shown by gpioinfo */
	int channel_count;
	unsigned offsets[HAL_MAX_CHANNELS];   /* gpiod: line offset per channel */
	bool active_low[HAL_MAX_CHANNELS];    /* gpiod: per channel */
	char log_path[HAL_NAME_LEN];          /* sim: record every change here ("" = none) */
	bool fault_busy;                      /* sim: open fails as if a line were busy */
};

struct lights;

struct lights_ops {
	const char *name;
	int (*open)(struct lights *l, const struct lights_config *cfg, struct sim_world *world);
	/* power[c] in [0, 1] per channel; on/off backends switch on for power > 0 */
	int (*set)(struct lights *l, const double *power);
	int (*get)(struct lights *l, double *power);
	/* switch every channel off and release the hardware; safe on a half-open device */
	void (*close)(struct lights *l);
};

struct lights {
	const struct lights_ops *ops;
	void *priv;
	int channel_count;
	char error[HAL_ERROR_LEN];
};

/* ---- camera --------------------------------------------------------------------------- */

enum camera_pixel_format {
	CAMERA_FORMAT_YUYV,
	CAMERA_FORMAT_MJPG,
	CAMERA_FORMAT_GREY,
	CAMERA_FORMAT_RGB24,
	CAMERA_FORMAT_BAYER_RGGB8,
	CAMERA_FORMAT_BAYER_BGGR8,
	CAMERA_FORMAT_BAYER_GRBG8,
	CAMERA_FORMAT_BAYER_GBRG8,
};

struct camera_config {
	char driver[16];            /* "v4l2", "libcamera" or "sim" */
	char device[HAL_NAME_LEN];  /* v4l2: /dev/videoN; libcamera: camera id ("" = first) */
	enum camera_pixel_format format;
	int width, height;          /* requested; the driver may adjust (read back after open) */
	int buffer_count;           /* v4l2 mmap buffers, libcamera requests */
	/* sim sensor model and fault injection */
	int bit_depth;              /* 8..16 */
	double read_noise_e, full_well_e, dark_current_e_per_s, black_level_dn;
	double vignetting;          /* relative fall-off at the corner, 0..1 */
	bool bayer;                 /* mosaic (then demosaic) like a raw sensor */
	uint64_t seed;
	double fault_timeout_rate;  /* probability a grab times out */
	double fault_garbage_rate;  /* probability a frame is garbage */
	int fault_vanish_after;     /* the camera disappears after this many frames (0 = never) */
};

/* A captured frame: linear-ish RGB in [0, 1] of the sensor's full scale, converted from the
 * device's format with its stride respected. */
struct camera_frame {
	struct image rgb;       /* 3 channels, allocated by the backend on first grab, reused */
	uint32_t sequence;
	uint64_t timestamp_ns;  /* CLOCK_MONOTONIC */
};

struct camera;

struct camera_ops {
	const char *name;
	int (*open)(struct camera *cam, const struct camera_config *cfg, struct sim_world *world);
	/* manual exposure and analogue gain (1 = unity); clamped to the device's ranges */
	int (*set_exposure)(struct camera *cam, double exposure_us, double gain);
	int (*start)(struct camera *cam);
	/* -ETIMEDOUT when no frame in timeout_ms, -ENODEV when the camera has gone, -EIO for a
	 * frame that cannot be used (it is dropped; the next grab may succeed) */
	int (*grab)(struct camera *cam, struct camera_frame *frame, int timeout_ms);
	int (*stop)(struct camera *cam);
	void (*close)(struct camera *cam); /* stops streaming first; safe on a half-open device */
};

struct camera {
	const struct camera_ops *ops;
	void *priv;
	int width, height;  /* negotiated */
	enum camera_pixel_format format;
	double exposure_us, gain; /* as applied */
	char error[HAL_ERROR_LEN];
};

/* ---- feeder: pearls in, pearls out to a bin ------------------------------------------ */

struct feeder_config {
	char driver[16];                /* "gpiod" or "sim" */
	char chip[HAL_NAME_LEN];        /* gpiod */
	char consumer[32];
	unsigned present_offset;        /* gpiod: "pearl present" input line */
	bool present_active_low;
	int bin_count;
	unsigned bin_offsets[HAL_MAX_BINS]; /* gpiod: one output per eject bin */
	/* sim: the population the pearls are drawn from */
	uint64_t seed;
	int population;                 /* pearls available (the feeder then runs dry) */
};

struct feeder;

struct feeder_ops {
	const char *name;
	int (*open)(struct feeder *f, const struct feeder_config *cfg, struct sim_world *world);
	/* 0 when a pearl is in place (its id in *pearl_id), -ETIMEDOUT, -ENODATA when empty */
	int (*next)(struct feeder *f, uint64_t *pearl_id, int timeout_ms);
	int (*eject)(struct feeder *f, int bin);
	void (*close)(struct feeder *f);
};

struct feeder {
	const struct feeder_ops *ops;
	void *priv;
	int bin_count;
	char error[HAL_ERROR_LEN];
};

/* ---- backends: the one table that names them (hal/hal.c) --------------------------------- */

const struct lights_ops *hal_lights_backend(const char *driver);
const struct camera_ops *hal_camera_backend(const char *driver);
const struct feeder_ops *hal_feeder_backend(const char *driver);

/* Open by cfg->driver. Returns 0, -ENOENT (unknown driver: message in error), or the
 * backend's error; on failure the device is closed (lights off). */
int hal_lights_open(struct lights *l, const struct lights_config *cfg, struct sim_world *world);
int hal_camera_open(struct camera *c, const struct camera_config *cfg, struct sim_world *world);
int hal_feeder_open(struct feeder *f, const struct feeder_config *cfg, struct sim_world *world);

#endif
