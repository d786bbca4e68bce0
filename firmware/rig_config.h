/* The rig configuration: an INI file (read with libinih, every error "file:line: what") that
 * says which backends drive the lights, camera and feeder, where the LEDs and the camera sit,
 * the lighting patterns, the capture plan, storage and calibration.
 *
 *   [lights]      driver = gpiod|sim, chip, consumer, channels, lines = O,O,...,
 *                 active_low = 0|1 (all) or one 0/1 per channel, log = FILE (sim),
 *                 backlight = C (channel C drives a backlight panel under the seat, not an
 *                 LED: it needs no led.C; a pattern that switches it on is a silhouette)
 *   [camera]      driver = v4l2|libcamera|sim, device, format = yuyv|mjpg|grey|rgb24|
 *                 bayer-rggb8|bayer-bggr8|bayer-grbg8|bayer-gbrg8, width, height, buffers;
 *                 sim: bit_depth, read_noise_e, full_well_e, dark_current_e_per_s,
 *                 black_level_dn, vignetting, bayer, seed, fault_timeout_rate,
 *                 fault_garbage_rate, fault_vanish_after
 *   [feeder]      driver = gpiod|sim, chip, consumer, present_line, present_active_low, bins,
 *                 bin_lines = O,O,...; sim: seed, count, diameter_mm_min, diameter_mm_max,
 *                 aragonite_nm_min, aragonite_nm_max, aragonite_nm_step, off_round_fraction,
 *                 blemish_density_max_per_mm2, position_jitter_mm, timeout_ms
 *   [geometry]    camera_position_mm, camera_target_mm, camera_up = X,Y,Z; focal_length_mm,
 *                 sensor_width_mm, enclosure_rgb = R,G,B; led.N = X,Y,Z (one per channel,
 *                 N from 0); led_radius_mm, led_power, led_spectrum (every LED) and
 *                 led.N.radius_mm, led.N.power, led.N.spectrum (one LED); a spectrum is
 *                 E|D65|A|LED-B3|LED-B5|narrow:PEAK_NM:FWHM_NM; backlight_rgb = R,G,B
 *                 (the sim backlight's radiance at full drive, default 1, 1, 1)
 *   [pattern NAME] on = C,C,... (channels at full power) | power = P,P,... (one per channel)
 *   [plan]        steps = NAME:EXPOSURE_US[:GAIN], ... (in order), settle_ms,
 *                 include = FILE (patterns and a plan from another file),
 *                 measure = NAME (the step whose frame the outline — diameter, shape,
 *                 centre — is measured in; default: the first silhouette step, else the
 *                 first step). A silhouette step is measured dark on bright and takes the
 *                 colour and highlights from the first front-lit step (an LED on, the
 *                 backlight off), which the plan must then have; any other measuring step
 *                 gives the colour too. grain_kappa, grain_kappa_sd: κ of the fitter's
 *                 grain correction under this plan (pearl_fit_options; 0 = the fitter's
 *                 default, measured under config/sim.ini's plan; `pearlrig evaluate`
 *                 prints what its fitted pearls imply), so an included plan carries it;
 *                 grain_kappa_jpeg_gain, grain_kappa_jpeg_onset: how κ grows on JPEG
 *                 frames with their compression (pearl_fit_options).
 *   [storage]     db = FILE, frames_dir = DIR
 *   [calibration] file = FILE (written by pearlrig calibrate: mm_per_px and flat_field),
 *                 mm_per_px, flat_field = FILE.pfm, outline = NAME (the pattern whose frame
 *                 the scale was measured in; the station warns when it is not the plan's
 *                 measuring step's)
 *   [station]     retries, grab_timeout_ms
 *   [grading]     table = FILE (the grade table; default grades.ini beside this file),
 *                 aragonite_nm_min, aragonite_nm_max, aragonite_nm_step (the fitter's nacre
 *                 bank; default 280, 440, 10), nacre_periods (default the [feeder]'s, else
 *                 SIM_NACRE_PERIODS), responsivity_per_us (frame value per unit radiance per
 *                 µs at unity gain; required for a real camera, the sim's is
 *                 SENSOR_E_PER_RADIANCE_US / full_well_e), downsample, max_evaluations,
 *                 starts, residual_limit (pearl_fit_options; 0 = the fitter's defaults)
 *
 * Relative paths are relative to the directory of the file they are written in. Unknown
 * sections and keys, repeated keys, values out of range are errors. */
#ifndef PEARLRIG_RIG_CONFIG_H
#define PEARLRIG_RIG_CONFIG_H

#include <stdbool.h>
#include <stddef.h>

#include "hal.h"
#include "pearl_fit.h"
#include "sim_world.h"

#define RIG_PATH_LEN 1024
#define RIG_NAME_LEN 64
#define RIG_MAX_PATTERNS 32
#define RIG_MAX_STEPS 16

struct rig_pattern {
	char name[RIG_NAME_LEN];
	double power[HAL_MAX_CHANNELS]; /* [0, 1] per channel */
};

struct rig_step {
	int pattern;         /* index into rig_config.patterns */
	double exposure_us;
	double gain;         /* analogue gain, 1 = unity */
};

/* [grading] (firmware/grader.h reads it; 0 or "" = the default documented above) */
struct rig_grading {
	char table_path[RIG_PATH_LEN];
	double aragonite_nm_min, aragonite_nm_max, aragonite_nm_step;
	int nacre_periods;
	double responsivity_per_us;
	/* the fitter's options: its defaults, then any [grading] key named as one of them
	 * (pearl_fit_option_set; the grain's κ is [plan]'s) */
	struct pearl_fit_options fit;
};

struct rig_config {
	char path[RIG_PATH_LEN]; /* the file it was read from */
	struct lights_config lights;
	struct camera_config camera;
	struct feeder_config feeder;
	int feeder_timeout_ms;            /* how long to wait for the next pearl */
	struct sim_geometry geometry;     /* used when any driver is "sim" */
	struct sim_population population; /* used when the feeder is "sim" */
	int pattern_count;
	struct rig_pattern patterns[RIG_MAX_PATTERNS];
	int step_count;
	struct rig_step steps[RIG_MAX_STEPS];
	int settle_ms;
	double grain_kappa, grain_kappa_sd; /* [plan]: the fitter's grain κ; 0 = its default */
	double grain_kappa_jpeg_gain, grain_kappa_jpeg_onset; /* [plan]: κ on JPEG frames */
	char plan_path[RIG_PATH_LEN];     /* the included plan file, "" when none */
	char db_path[RIG_PATH_LEN];       /* "" = pearlrig.db in the working directory */
	char frames_dir[RIG_PATH_LEN];    /* "" = frames are not saved unless asked */
	char calibration_path[RIG_PATH_LEN]; /* "" = none */
	bool calibration_loaded;          /* the calibration file existed and was read */
	double mm_per_px;                 /* 0 = not calibrated */
	char flat_field_path[RIG_PATH_LEN]; /* "" = no flat-field correction */
	int retries;                      /* grab retries after a timeout */
	int grab_timeout_ms;
	/* the backlight and the measuring steps */
	int backlight_channel;            /* [lights] backlight; -1 = the rig has none */
	int measure_step;                 /* index into steps: the outline's frame (0 default) */
	int colour_step;                  /* index into steps: colour and highlights' frame */
	char calibration_outline[RIG_NAME_LEN]; /* [calibration] outline; "" = not recorded */
	struct rig_grading grading;       /* [grading] */
};

/* The defaults a file starts from (docs: rig_config.c). */
void rig_config_default(struct rig_config *cfg);

/* Read the rig configuration at path (and any plan it includes, and the calibration file it
 * names when that exists). Returns 0; -EINVAL with "file:line: what" in err for a bad file;
 * -ENOENT etc. with "file: reason" when a file cannot be read; -ENOMEM. */
int rig_config_load(const char *path, struct rig_config *cfg, char *err, size_t err_len);

/* Index of the pattern called name, or -1. */
int rig_config_find_pattern(const struct rig_config *cfg, const char *name);

/* Whether any of the three drivers is the simulator (then a sim_world is needed). */
bool rig_config_uses_sim(const struct rig_config *cfg);

/* Whether pattern index p switches the backlight on (a silhouette pattern). */
bool rig_config_pattern_is_silhouette(const struct rig_config *cfg, int pattern);
/* Whether pattern index p lights the pearl from the front: an LED on, the backlight off. */
bool rig_config_pattern_is_front_lit(const struct rig_config *cfg, int pattern);
/* Whether the outline is measured in a silhouette (the measuring step's pattern lights the
 * backlight). */
bool rig_config_measures_silhouette(const struct rig_config *cfg);

/* Whether all three drivers are the simulator (the sim's truth is there for every pearl). */
bool rig_config_all_sim(const struct rig_config *cfg);

/* Set measure_step and colour_step from the steps as [plan] measure does: the first step of
 * pattern measure_pattern (-1: the first silhouette step, else the first step); the colour
 * from the first front-lit step when the outline is a silhouette's, else the measuring step.
 * -ENOENT: no step uses measure_pattern; -EINVAL: a silhouette with no front-lit step. */
int rig_config_place_measuring_steps(struct rig_config *cfg, int measure_pattern);

/* Write the calibration file (an INI with [calibration] mm_per_px and flat_field, the flat
 * field's path written relative to the calibration file when it is in the same directory).
 * Atomic (a temporary file renamed over). Returns 0 or -errno with "file: reason" in err. */
int rig_config_write_calibration(const char *path, double mm_per_px, const char *flat_field_path,
				 char *err, size_t err_len);

/* The same, recording outline = the pattern the scale was measured in (NULL or "": none). */
int rig_config_write_calibration_outline(const char *path, double mm_per_px,
					 const char *flat_field_path, const char *outline,
					 char *err, size_t err_len);

/* The name of a pixel format ("yuyv") and back (-EINVAL). */
const char *rig_format_name(enum camera_pixel_format format);
int rig_format_from_name(const char *name, enum camera_pixel_format *format);

#endif
