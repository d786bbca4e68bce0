/* The inspection station: the rig's devices opened from a rig config, and the cycle per
 * pearl (feed, light and grab each plan step, measure, store, report, eject).
 *
 * Safety: rig_close() switches the lights off and stops the camera, and every path out of
 * rig_open() and station_run() goes through it; SIGINT/SIGTERM (signals.h) end a run after
 * the pearl in the rig is finished or stored as abandoned. */
#ifndef PEARLRIG_STATION_H
#define PEARLRIG_STATION_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>

#include "hal.h"
#include "image.h"
#include "rig_config.h"
#include "sim_world.h"
#include "vision.h"

enum rig_part { RIG_LIGHTS = 1, RIG_CAMERA = 2, RIG_FEEDER = 4, RIG_ALL = 7 };

struct rig {
	const struct rig_config *cfg;
	struct sim_world *world;          /* when any driver is "sim" */
	struct lights lights;
	struct camera camera;
	struct feeder feeder;
	unsigned open;                    /* enum rig_part bits */
	bool streaming;
	struct image flat_field;          /* gain map; empty = none */
	double mm_per_px;                 /* applied to measurements (0 = uncalibrated) */
	const char *scale_source;         /* "calibration", "config", "geometry (nominal)", "none" */
};

/* Open the parts asked for (creating the sim world first when needed; cache_dir may be NULL)
 * and, with the camera, load the calibration (flat field, mm per pixel). Returns 0;
 * -EINVAL for a bad calibration or world (message in err, exit 2); another negative errno
 * for a device that failed (message names the device, exit 3). On failure everything opened
 * is closed again, lights off. */
int rig_open(struct rig *rig, const struct rig_config *cfg, unsigned parts,
	     const char *cache_dir, char *err, size_t err_len);
/* Lights off, camera stopped, devices closed, world destroyed. Safe to call twice. */
void rig_close(struct rig *rig);

/* Set the lights to pattern index p (-1 = all off). */
int rig_set_pattern(struct rig *rig, int pattern, char *err, size_t err_len);
/* Light, settle, expose and grab one plan step into frame, retrying timeouts and unusable
 * frames up to cfg->retries times. Returns 0, -ETIMEDOUT/-EIO after the retries (message in
 * err), -ENODEV when the camera vanished, -EINTR when a stop was requested before the grab,
 * or another device error. *attempts counts the grabs made. */
int rig_capture(struct rig *rig, const struct rig_step *step, struct camera_frame *frame,
		int *attempts, char *err, size_t err_len);
/* Sleep ms milliseconds (cut short by a stop request). */
void rig_sleep_ms(int ms);

struct station_options {
	int count;                /* pearls to inspect; 0 = until the feeder runs dry */
	const char *db_path;      /* "" or NULL: the config's, else pearlrig.db */
	const char *frames_dir;   /* NULL: the config's frames_dir, "" = none */
	const char *cache_dir;
	const char *version;      /* software version recorded with the run */
	bool grade;               /* grade each pearl (firmware/grader.h) and store the grade */
	FILE *out;                /* one JSON line per committed pearl */
	FILE *progress;           /* one line per pearl and the summary */
};

#define STATION_STAGES 5
enum station_stage { STAGE_FEED, STAGE_CAPTURE, STAGE_MEASURE, STAGE_STORE, STAGE_EJECT };

struct station_summary {
	int done, failed, ungradable, abandoned;
	int64_t run_id;
	double seconds;
	double stage_median_ms[STATION_STAGES];
	double stage_max_ms[STATION_STAGES];
	bool stopped;             /* by a signal */
	bool camera_vanished;
	char end_reason[640];     /* why the run ended early ("" = count reached / feeder dry) */
};

const char *station_stage_name(enum station_stage stage);

/* For the commands: load the rig config at path into a new struct (free() it), printing
 * "pearlrig COMMAND: file:line: what" on failure. Returns 0 or an exit status (2, 4). */
int station_load_config(const char *command, const char *path, struct rig_config **cfg);
/* The level between background and pearl for vision_params: 1.5 x the median luminance of the
 * frame's border (at least 0.02 above it), never below floor_level. */
double station_background_level(const struct image *img, double floor_level);

/* A silhouette's background (the backlight) must reach this share of full scale. */
#define STATION_BACKLIGHT_MIN 0.05

/* The level between a backlit background and the pearl's silhouette: half the median
 * luminance of the frame's border (the backlight), which *backlight gets (may be NULL);
 * 0 for a frame with fewer than 3 channels. */
double station_silhouette_level(const struct image *img, double *backlight);

/* The vision parameters for the outline in `frame`, the frame of cfg's measuring step
 * (cfg->measure_step), on top of what *params holds: dark on bright at
 * station_silhouette_level when that step is a silhouette, else bright on dark at
 * station_background_level (floor: params->background_level). Returns 0, or -ENOENT with
 * the reason in why when a silhouette's background is darker than STATION_BACKLIGHT_MIN (the
 * backlight is off or failed). */
int station_outline_params(const struct rig_config *cfg, const struct image *frame,
			   struct vision_params *params, char *why, size_t why_len);

/* Measure the pearl as the station does, from frames[i] grabbed for cfg->steps[i] (every
 * step): each frame flat-fielded in place (flat_field may be NULL or empty), the outline
 * from the measuring step's frame (station_outline_params over *base, which holds mm_per_px
 * and min_diameter_px), the colour, highlights and sharpness from cfg->colour_step's.
 * Returns 0 (one whole pearl, *m filled), -ENOENT when the frames hold no single whole pearl
 * (reason in why), or the vision error (-EINVAL, -ENOMEM, -EIO; reason in why). */
int station_measure(const struct rig_config *cfg, const struct image *flat_field,
		    const struct vision_params *base, struct camera_frame *frames,
		    struct pearl_measurement *m, char *why, size_t why_len);

/* Calibrate the scale on the rig: with the simulated feeder, a white sphere of ball_mm is
 * seated first; the plan's measuring step is grabbed (a silhouette when the plan has one),
 * flattened by flat (may be NULL or empty) and the ball measured as the station measures
 * pearls. Returns 0 with *mm_per_px, or a negative errno with the message in err and
 * *hardware true when the rig failed (not for -EINTR, nor when no ball was found: -ENOENT). */
int rig_calibrate_scale(struct rig *rig, double ball_mm, const struct image *flat,
			double *mm_per_px, bool *hardware, char *err, size_t err_len);

/* The exit status for a rig_open() error. */
int station_open_exit(int ret);

/* Run an inspection. Returns an exit status (enum pearlrig_exit): 0 also after a stop by
 * signal; 3 when the hardware failed (camera vanished: lights off, the pearl in the rig
 * stored as failed); 2 for a bad database or calibration; 1 when the store failed. Messages
 * go to opt->progress. */
int station_run(const struct rig_config *cfg, const struct station_options *opt,
		struct station_summary *summary);

#endif
