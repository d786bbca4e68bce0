/* Grading on the rig (issue 6): the glue between a rig configuration and the two core
 * modules that grade — core/pearl_fit (analysis-by-synthesis) and core/grade_table (the
 * lab's thresholds). From a loaded rig config it builds what the fitter models (the pinhole
 * camera, the LEDs as disc lights, per plan step the drive vector, the frame value per unit
 * radiance and the sensor's noise), the nacre bank the fitter searches, and loads the grade
 * table; then it grades one pearl from its frames, as `pearlrig grade`, `references`,
 * `evaluate` and the station do, all through grader_grade_frames().
 *
 * The fitter's patterns are the plan's front-lit steps, in plan order (a step fixes the
 * exposure and gain, so it is the unit a frame is modelled in); a silhouette step (the
 * backlight on) is measured, as the station measures it (station_measure: the outline from
 * the measuring step, the colour from the colour step), but not fitted. The fitter's LEDs are
 * the light channels with an LED (not the backlight) of power > 0. Frames given to the
 * grader are one per plan step, in plan order.
 *
 * Frame values (full scale 1) per unit radiance (render.h: radiance in units of the LEDs'
 * power) of step s: exposure_us × gain × responsivity_per_us, where for the simulated camera
 * responsivity_per_us = SENSOR_E_PER_RADIANCE_US / full_well_e (sim/sensor_model.h: a frame
 * value is e⁻ × gain / full_well_e) and for a real camera the [grading] responsivity_per_us
 * key gives it (frame value per unit radiance per µs at unity gain; `pearlrig calibrate`
 * could measure it from a white target of known albedo).
 *
 * Noise, from sensor_model.h's flat-field variance in DN, var = mean·k + (read_noise_e·k)²
 * with k = dn_per_e × gain, divided by the full scale (max_dn − black_level_dn)²: a frame
 * value v has variance
 *     v · gain/full_well_e + (read_noise_e² + dark_e) · (gain/full_well_e)² + 1/(12 · S²),
 * S = 2^bit_depth − 1 − black_level_dn (uniform quantisation), dark_e = dark current ×
 * exposure. The fitter takes one (noise_gain, noise_floor) pair for every frame: the plan's
 * largest gain and exposure are used (an upper bound for the other steps, so a fit is never
 * held to a noise the sensor did not have). Frames read from 8-bit sRGB files add the
 * quantisation of the sRGB code: d(linear)/d(code) = (2.4/1.055)/255 · v^(1.4/2.4), so a
 * variance (2.275/255)² v^1.167 / 12, taken as 6.6·10⁻⁶ · v (exact at v = 1, an upper bound
 * below) on noise_gain.
 *
 * Flat field: the station multiplies every frame by the calibration's gain map before it
 * measures (and saves) them; frames given here are taken as already corrected that way
 * (`grade --raw` applies the map to files that were not). With no flat field the simulated
 * camera's own vignetting (sensor_model_vignette of its [camera] vignetting) is divided out
 * here, as the station takes the sim geometry's nominal scale when uncalibrated.
 *
 * Grade inputs from a fit: diameter, the measured shape class, the diffuse albedo
 * (FIT_ALBEDO_*), interference_rgb = interference strength × the linear sRGB colour under D65
 * of the bank's luminous-body spectrum at normal view (θ_v = 0), interpolated linearly in
 * aragonite thickness between bank entries (D65 whatever the rig's LEDs: the overtone is a
 * property of the pearl), the Beckmann m, the blemish density seen. */
#ifndef PEARLRIG_GRADER_H
#define PEARLRIG_GRADER_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "grade_table.h"
#include "hal.h"
#include "jpeg_error.h"
#include "nacre.h"
#include "pearl_fit.h"
#include "rig_config.h"
#include "sim_world.h"
#include "store.h"
#include "vision.h"

#define GRADER_MAX_REFERENCES 64
#define GRADER_NAME_LEN 64
#define GRADER_JSON_MAX 16384 /* one grading result as JSON fits in this */
#define GRADER_TABLE_FILE "grades.ini" /* default: beside the rig config */
#define GRADER_REFERENCES_FILE "references.ini"
/* sRGB 8-bit quantisation variance per unit frame value (see above) */
#define GRADER_SRGB8_NOISE_GAIN 6.6e-6

/* Where frames come from: the noise model of 8-bit files adds their quantisation. */
enum grader_source {
	GRADER_SOURCE_SENSOR, /* the camera's frames (the station, evaluate) */
	GRADER_SOURCE_8BIT,   /* 8-bit sRGB files (grade DIR, references) */
};

/* One reference pearl of references.ini: what grading compares against. */
struct grader_reference {
	char name[GRADER_NAME_LEN];
	int grade;                    /* its intended grade: index into the grade table */
	bool fitted;                  /* it was graded when written (else it is skipped) */
	double ln_m, ln_m_stderr;     /* fitted ln Beckmann m and its standard error */
	double blemish, blemish_stderr; /* fitted blemish density per mm² and its stderr */
};

struct grader_references {
	char path[RIG_PATH_LEN];      /* DIR/references.ini */
	int count;
	struct grader_reference ref[GRADER_MAX_REFERENCES];
};

/* The cross-check of one pearl against the references: per grade, the nearest reference of
 * that grade and its distance in units of the combined stderr,
 *   d² = (Δ ln m)² / (σ²_lnm + σ²_lnm,ref) + (Δ density)² / (σ²_b + σ²_b,ref),
 * each σ at least GRADER_REF_MIN_STDERR_* (a noiseless reference is not infinitely sure). */
#define GRADER_REF_MIN_STDERR_LN_M 0.01
#define GRADER_REF_MIN_STDERR_BLEMISH 0.001
struct grader_reference_check {
	bool done;
	int nearest[GRADE_MAX_GRADES];      /* index into references, -1 when the grade has none */
	double distance[GRADE_MAX_GRADES];
	int nearest_any;                    /* the nearest of all (-1: none) */
	bool disagreement;                  /* its grade is not the table's grade */
};

struct grader_result {
	bool graded;                  /* status "graded"; else "ungradable" with reason */
	char status_name[32];         /* the fit status ("ok", "no-pearl", "high-residual", ...) */
	char reason[320];             /* ungradable: "STATUS: what" */
	bool measured;                /* the vision ran (measurement valid) */
	struct pearl_measurement measurement;
	bool fitted;                  /* pearl_fit ran to a result (fit valid, maybe not OK) */
	struct pearl_fit_result fit;
	struct grade_inputs inputs;   /* valid when fitted */
	struct grade_result grade;    /* valid when graded */
	double confidence;            /* grade_confidence, when graded */
	double ln_m_stderr;           /* stderr of ln m = stderr(m) / m */
	struct grader_reference_check refs;
	double seconds;               /* wall time of this grading */
};

/* Everything grading needs, built once from a rig config (read-only afterwards, so threads
 * may grade pearls with it at once). */
struct grader {
	const struct rig_config *cfg;
	char table_path[RIG_PATH_LEN];
	struct pearl_fit_rig rig;       /* sensor frames */
	int fit_step[PEARL_FIT_MAX_PATTERNS];  /* plan step of the fitter's pattern k */
	int led_channel[PEARL_FIT_MAX_LEDS];   /* light channel of the fitter's LED j */
	int measure_fit_index;          /* the fitter's pattern of the colour step */
	struct pearl_fit_rig rig_8bit;  /* the same with the 8-bit files' noise */
	struct nacre_bank bank;
	struct nacre_tables tables[PEARL_FIT_MAX_BANK];
	/* per bank entry: the luminous body at normal view, linear sRGB under D65, per unit
	 * interference strength */
	double body_rgb_normal[PEARL_FIT_MAX_BANK][3];
	struct grade_table table;
	struct pearl_fit_options fit_options;
	struct vision_params vision;    /* mm_per_px: calibrated, else the geometry's nominal */
	double mm_per_px_calibrated;    /* 0 = the fitter takes the camera geometry's */
	struct image flat_field;        /* for `grade --raw` (empty = none) */
	bool sim_camera;
	struct image vignette_inverse;  /* sim without flat field: 1/vignette (empty = none) */
	double background_rgb[PEARL_FIT_MAX_PATTERNS][3]; /* per fitter pattern: the enclosure
							    * seen, frame units (camera_sim.c) */
	int tables_built;               /* bank tables built (not loaded from the cache) */
};

/* What the fitter models for this rig (camera, LEDs, per step drive, frame_per_radiance and
 * noise for `source`; see above). Pure. fit_step[k] (may be NULL) gets the plan step of the
 * fitter's pattern k, led_channel[j] (may be NULL) the light channel of its LED j. Returns 0; -EINVAL with "FILE: what" in err for a
 * rig it cannot describe (no plan, more LEDs than the renderer takes, a real camera without
 * [grading] responsivity_per_us). */
int grader_fit_rig_from_config(const struct rig_config *cfg, enum grader_source source,
			       struct pearl_fit_rig *rig, int *fit_step, int *led_channel,
			       char *err, size_t err_len);

/* The variance of a frame value v is noise_gain · v + noise_floor (formula above) for a
 * camera at `gain` and `exposure_us`. */
void grader_noise_model(const struct camera_config *cam, double gain, double exposure_us,
			enum grader_source source, double *noise_gain, double *noise_floor);

/* Frame value per unit radiance of plan step `step` (exposure × gain × responsivity, the sim
 * camera's clamps applied), 0 for a rig without a responsivity. */
double grader_step_frame_per_radiance(const struct rig_config *cfg, int step);

/* The nacre every bank entry shares with the simulated population: nacre_default with the
 * [grading] nacre_periods, else the [feeder] nacre_periods, else SIM_NACRE_PERIODS. */
void grader_bank_nacre(const struct rig_config *cfg, struct nacre *nacre);

/* Build the grader: the fit rigs, the bank (tables from cache_dir, built and stored when
 * missing: sim_table_spec, so the sim world's tables are the same files), the grade table
 * ([grading] table, else grades.ini beside the rig config), the calibration's flat field.
 * Returns 0; -EINVAL with "file[:line]: what" for a bad [grading] section or grade table
 * (exit 2); -ENOMEM; another -errno with a message. */
int grader_open(struct grader **grader, const struct rig_config *cfg, const char *cache_dir,
		char *err, size_t err_len);
void grader_close(struct grader *grader);

/* The grade inputs of a fitted pearl (see above). */
void grader_inputs_from_fit(const struct grader *g, const struct pearl_fit_result *fit,
			    enum pearl_shape_class shape, struct grade_inputs *in);

/* The luminous body's linear sRGB at normal view under D65, per unit interference strength,
 * at aragonite thickness nm (interpolated in the bank, clamped to its ends). */
void grader_body_rgb_normal(const struct grader *g, double aragonite_nm, double rgb[3]);

/* The shape class of a render pearl's shape (a simulated pearl's truth, or the fitted
 * spheroid or drop): the 3D roundness
 * min(r, 1/r) of its axis ratio r reads round at >= 0.98 and near-round at >= 0.94 (vision.c's
 * silhouette thresholds), else the kind: OVAL → oval, BUTTON → button, DROP → drop (a DROP
 * whose |taper| is below 0.05 reads as its spheroid: oval or button); BAROQUE
 * reads baroque from relief amplitude 0.2 (the silhouette's irregularity then passes vision's
 * 0.04, calibrated in core/vision.c: 0.1 → 0.014, 0.25 → 0.047), semi-baroque below. */
enum pearl_shape_class grader_pearl_shape(const struct render_pearl *pearl);

/* The shape class graded: the fitted spheroid's or drop's (grader_pearl_shape; its own ratio,
 * which the silhouette of a pearl leaning out of the image plane understates), unless the
 * station's outline is a baroque one, which the fit does not fit. */
enum pearl_shape_class grader_graded_shape(enum pearl_shape_class measured,
					   const struct render_pearl *fitted);

/* The grade inputs of a simulated pearl's truth, graded by the same table: diameter, shape
 * (grader_pearl_shape), albedo = body_rgb × diffuse_strength, interference_rgb from its
 * aragonite thickness and interference strength, roughness_m, and the blemish density as the
 * fit can see it (pearl_fit_visible_blemish_density at the seat position it had). Returns 0,
 * -EINVAL, -ENOMEM. */
int grader_truth_inputs(const struct grader *g, const struct sim_pearl_truth *truth,
			struct grade_inputs *in);

/* Grade one pearl from its frames (frame i = plan step i, the camera's size, linear RGB,
 * flat-field corrected as the station does; never modified). m: the station's measurement
 * (station_measure), or NULL to measure here the same way. refs (may be NULL): cross-check against them. Returns 0
 * with out->graded saying whether it was graded or why not (a valid answer); -EINVAL for
 * frames of the wrong count or size (message in out->reason); -EIO when the fitter failed on
 * frames that passed those checks (a bug; out->reason); -ENOMEM. Thread-safe. */
int grader_grade_frames(const struct grader *g, const struct image *const *frames,
			int frame_count, enum grader_source source,
			const struct pearl_measurement *m, const struct grader_references *refs,
			struct grader_result *out);
/* The same with each frame's JPEG compression error (jpeg[i] for frame i, from the JPEG it
 * was decoded from: jpeg_error_from_memory; jpeg or any jpeg[i] may be NULL = none), which the
 * fit adds to the noise model (pearl_fit_input.jpeg_error). The errors are in the decoded
 * frame's units; the vignetting divided out here scales them too. */
int grader_grade_frames_jpeg(const struct grader *g, const struct image *const *frames,
			     const struct jpeg_error *const *jpeg, int frame_count,
			     enum grader_source source, const struct pearl_measurement *m,
			     const struct grader_references *refs, struct grader_result *out);

/* THE STATION'S HOOK, one call per measured pearl (firmware/station.c inspect_one, after
 * the row's reason and frames are set and before its bin is chosen): grades the pearl from
 * the plan's frames and the station's measurement, and fills the row's grade fields (their
 * strings point into g, result and json, which must outlive store_add_pearl). An ungradable
 * verdict turns a done row into STORE_UNGRADABLE with the grader's reason (so it goes to the
 * reject bin). json (GRADER_JSON_MAX bytes) receives the whole result, row->grading_json
 * points to it. Returns 0, or a negative errno (the row is then left ungraded). */
int grader_station_grade(const struct grader *g, const struct camera_frame *frames,
			 int frame_count, const struct pearl_measurement *m,
			 struct grader_result *result, struct store_pearl *row, char *json,
			 size_t json_len);

/* Read DIR/references.ini (written by `pearlrig references`) against this grader's table.
 * Returns 0; -EINVAL with "file:line: what" (not a references file, a grade the table does
 * not have, a bad number); -ENOENT etc. with "file: reason". */
int grader_references_load(const struct grader *g, const char *dir,
			   struct grader_references *refs, char *err, size_t err_len);

/* Cross-check a graded result against the references (fills result->refs). */
void grader_check_references(const struct grader *g, const struct grader_references *refs,
			     struct grader_result *result);

/* One JSON object (no newline) for a result: status, reason, grade, factors with classes and
 * scores, fitted parameters with stderr, residual, confidence, measurement, references. */
void grader_print_json(FILE *f, const struct grader *g, const struct grader_result *r,
		       const struct grader_references *refs);

/* ---- perturbations for the robustness study (pearlrig evaluate --perturb) ------------------ */

struct grader_perturb {
	int jpeg_quality;    /* 0 = none; else 1..100 */
	double defocus_px;   /* 0 = none; Gaussian sigma in pixels */
	double noise_factor; /* 1 = none; the sensor noise's standard deviation times this */
	double cast[3];      /* 1, 1, 1 = none; per channel gain */
	double offset_mm;    /* 0 = none; pearls anywhere within this of the seat */
};

void grader_perturb_default(struct grader_perturb *p);
/* Parse one "jpeg:Q", "defocus:SIGMA_PX", "noise:FACTOR", "cast:R,G,B" or "offset:MM" into p.
 * Returns 0 or -EINVAL with a message naming the text. */
int grader_perturb_parse(const char *text, struct grader_perturb *p, char *err, size_t err_len);
/* Whether any image perturbation (all but offset) is set. */
bool grader_perturb_any_image(const struct grader_perturb *p);
/* Perturb the frames of one pearl in place, in this order: defocus (a Gaussian blur, with
 * the noise it smooths away added back), cast (clamped to full scale), extra sensor noise
 * (variance (F² − 1) × the noise model), JPEG. seed and pearl_index make the noise
 * reproducible. Returns 0, -ENOMEM. */
int grader_perturb_apply(const struct grader *g, const struct grader_perturb *p,
			 struct image *const *frames, int frame_count, uint64_t seed,
			 uint64_t pearl_index);
/* The same, and with JPEG set, jpeg[i] (jpeg may be NULL) gets frame i's compression error
 * read from the very JPEG it went through (jpeg_error_from_memory; free each with
 * jpeg_error_free; left zeroed without JPEG). Returns 0, -ENOMEM, -EIO. */
int grader_perturb_apply_jpeg(const struct grader *g, const struct grader_perturb *p,
			      struct image *const *frames, int frame_count, uint64_t seed,
			      uint64_t pearl_index, struct jpeg_error *jpeg);

/* A linear RGB(A) frame through baseline JPEG at quality (1..100) and back, in place, as a
 * camera's JPEG output would show it: 8-bit sRGB codes, libjpeg's encoder and decoder through
 * OpenCV (image_jpeg_roundtrip: the IJG tables scaled to quality, 4:2:0 chroma), sRGB decoded
 * to linear; alpha untouched. Returns 0, -EINVAL (no pixels, grey, quality out of range),
 * -ENOMEM, -EIO (the codec failed). */
int grader_jpeg_roundtrip(struct image *img, int quality);
/* The same, and *jpeg (may be NULL) gets the compression error of the JPEG it went through. */
int grader_jpeg_roundtrip_error(struct image *img, int quality, struct jpeg_error *jpeg);

#endif
