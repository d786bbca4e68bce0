/* Analysis-by-synthesis (issue 6): the physical pearl that, rendered under the same lights and
 * camera, reproduces the frames captured of one pearl under a plan's patterns.
 *
 * The image model is linear in the lights (a pattern is a weighted sum of one render per LED)
 * and, for fixed geometry, roughness, blur spread and nacre, linear in the component strengths
 * (diffuse albedo per channel, interference, blur): those are solved in closed form by
 * weighted least squares inside every evaluation (variable projection), so the optimiser
 * (NLopt) only searches the few nonlinear parameters. The aragonite thickness is searched over
 * a bank of precomputed nacre tables and refined between its entries.
 *
 * Grain and blemishes are random textures whose seed no fit can know. The grain's bump is
 * estimated as a tilt of the normal per pixel (linearised photometric stereo about the smooth
 * model, from the frames' diffuse and luminous body) and the roughness fitted again with it;
 * its rms gives the grain strength. Blemishes are found in the residual as spots of the
 * renderer's shape. Pure computation: no file I/O. pearl_fit.c documents every step (its
 * parts: pearl_fit_*.c). */
#ifndef PEARLRIG_PEARL_FIT_H
#define PEARLRIG_PEARL_FIT_H

#include <stdbool.h>
#include <stddef.h>

#include "image.h"
#include "nacre.h"
#include "render.h"
#include "vision.h"

#define PEARL_FIT_MAX_PATTERNS 16
#define PEARL_FIT_MAX_LEDS RENDER_MAX_LIGHTS
#define PEARL_FIT_MAX_BANK 64

/* What a frame of this rig is: the camera, every LED at full drive, and per pattern which
 * LEDs are on and how frame values relate to radiance. */
struct pearl_fit_rig {
	struct render_camera camera; /* PINHOLE at the frames' full size (e.g. 640 x 480) */
	int led_count;
	struct render_light leds[PEARL_FIT_MAX_LEDS]; /* DISC lights, power at full drive */
	int pattern_count;
	char pattern_name[PEARL_FIT_MAX_PATTERNS][64];
	double drive[PEARL_FIT_MAX_PATTERNS][PEARL_FIT_MAX_LEDS]; /* [0, 1] per LED */
	/* frame value (full scale 1) per unit radiance in this pattern's frame: exposure x gain
	 * x the sensor's responsivity (sim: exposure_us x gain x SENSOR_E_PER_RADIANCE_US /
	 * full_well_e) */
	double frame_per_radiance[PEARL_FIT_MAX_PATTERNS];
	/* per-pixel noise variance of a frame value v: noise_gain x v + noise_floor */
	double noise_gain, noise_floor;
	double saturation_level; /* frame values at or above this are clipped (e.g. 0.999) */
};

/* Nacre tables over a grid of aragonite thickness, every other nacre field equal. The tables
 * belong to the caller and must outlive the fit. */
struct nacre_bank {
	int count; /* 1..PEARL_FIT_MAX_BANK, ascending aragonite_nm */
	double aragonite_nm[PEARL_FIT_MAX_BANK];
	const struct nacre_tables *tables[PEARL_FIT_MAX_BANK];
};

struct pearl_fit_input {
	int frame_count; /* = rig pattern_count */
	/* linear RGB (3 or 4 channels, alpha ignored), full scale 1, flat-field corrected; one per
	 * pattern in the rig's order, each the camera's size */
	const struct image *frames[PEARL_FIT_MAX_PATTERNS];
	/* the station's measurement of frames[measure_frame]: centre, diameter, shape, orientation */
	struct pearl_measurement measurement;
	int measure_frame;
	double mm_per_px; /* calibrated scale at the seat; 0 = take the camera geometry's */
	/* per frame (may be NULL: a frame that never was a JPEG, and then the fit is as without
	 * the field): the frame's JPEG compression error (core/jpeg_error.h), whose variance of
	 * each downsampled value's mean (jpeg_error_window, the block's correlation kept) is
	 * added to the noise model's wherever the weights are made */
	const struct jpeg_error *jpeg_error[PEARL_FIT_MAX_PATTERNS];
};

struct pearl_fit_options {
	int downsample;            /* fit at 1/downsample of the frame size; default 2 */
	int max_evaluations;       /* NLopt budget of the roughness search: half per start, a
				    * third per grain step, half for the polish; default 60 */
	bool roughness_gauss_newton; /* the roughness searches from a fitted state by
				    * Levenberg–Marquardt on the residuals
				    * (core/levenberg_marquardt.h), else BOBYQA on χ² as the
				    * searches from the scan's starts are; default true (κ,
				    * grain_kappa, measured with it: docs/model.md, "The
				    * outline's coverage") */
	int starts;                /* parts of the roughness range a search may start in (one
				    * from the best of a coarse scan, another from each part whose
				    * scan comes within 50 %); default 2 */
	double residual_limit;     /* reduced chi-square above this: not explained; default 4 */
	double identifiable_rel;   /* a parameter whose relative stderr exceeds this is not
				    * identifiable from this plan; default 0.25 (a luster class
				    * every 0.25 in l spans 0.49 in ln m) */
	/* added */
	double saturated_limit;    /* share of the pearl's pixels clipped in one frame above
				    * which it is FIT_SATURATED; default 0.6 (highlights clip in
				    * most frames of a lustrous pearl: the fit uses what is left) */
	double focus_limit;        /* measured / model edge sharpness below this: out of focus;
				    * default 0.85 (evaluate 40 seed 77: in focus 0.93-1.10 on
				    * every pearl the shape does not refuse, 0.80-0.83 on two it
				    * does; a 1.5 px blur 0.58-0.84, a 0.7 px one 0.73-1.06) */
	bool free_highlight;       /* fit a highlight scale too (default false: the highlight is
				    * physical, strength 1) */
	bool refine_geometry;      /* refine centre and diameter from the images; default true */
	bool fit_lean;             /* a spheroid's lean out of the image plane (and its own axis
				    * ratio with it) from the shading; default true */
	bool grain_normals;        /* estimate the grain's normal tilt per pixel from the
				    * frames (photometric stereo about the smooth model) and refit
				    * the roughness with it; default true */
	double zone_deg;           /* the blemish zone: surface whose normal is within this angle
				    * of the view direction; default 60 */
	double blemish_min_area_mm2; /* less usable zone than this: the blemish density is not
				      * identifiable; default 10 */
	double shape_tilt_limit_rad; /* the grain's tilt field may have a part smooth over the
				      * whole pearl (a quadratic in the image) of at most this rms
				      * per axis, plus 0.15 × the grain's own rms (its share of a
				      * quadratic); more is a shape the model does not have:
				      * FIT_HIGH_RESIDUAL; default 0.02 (sim spheres: ≤ 0.008
				      * below grain tilt 0.09 rad; off-round pearls and misfits:
				      * 0.026-0.16) */
	double model_error_rel;      /* the residual test allows each value a model error of this
				      * share of the model, besides the noise and the grain's
				      * texture (what no smooth model of a textured pearl gets
				      * right: rings crowding at the limb, spots beyond the
				      * blemish zone); default 0.02 */
	/* The grain's broadening of the highlight the roughness is corrected for: m² = m_fit² −
	 * 2 (κ σ_t)², κ the share of the grain's rms tilt σ_t the highlight still sees, a
	 * property of the plan (how well its lights pin down the per-pixel tilt); its spread
	 * counts as a standard error of ln m. Default 0.5 ± 0.3, measured on the sim's pearls
	 * under config/sim.ini's plan (0.4 ± 0.3 with grain_full_res); `pearlrig evaluate`
	 * reports the κ its graded pearls imply, to set for another plan ([plan] grain_kappa,
	 * grain_kappa_sd). */
	double grain_kappa;
	double grain_kappa_sd;
	/* κ for frames that were JPEGs (pearl_fit_input.jpeg_error): the compression
	 * quantises away the detail of the grain's glints that the tilt explains elsewhere, so
	 * more of the grain broadens the highlight: κ² + gain × (s − onset) for the coarsest
	 * frame's luma table scale s above onset (jpeg_error.luma_scale; 0.1 at IJG quality
	 * 95, 0.3 at 85, 0.8 at 60), κ's spread in proportion (pearl_fit_grain_kappa). The
	 * full-resolution refit (grain_full_res) is not run on them, as its pixels' detail is
	 * what the quantisation removed. Defaults 1.2 and 0.1, measured on the sim's pearls under
	 * config/sim.ini's plan (docs/model.md, "JPEG and the grain") */
	double grain_kappa_jpeg_gain;
	double grain_kappa_jpeg_onset;
	/* the roughness' model error: a standard error of ln m added in quadrature to the
	 * curvature's and κ's (pearl_fit_result.ln_roughness_stderr), what the model gets wrong
	 * on a pearl whatever the noise (the blur against the highlight's tail, the bank's
	 * steps); without it a smooth pearl's highlight claims errors near 0 and a pearl on a
	 * class bound a confidence near 1. Default 0.015, measured on the sim's pearls under
	 * config/sim.ini's plan (docs/model.md, "The model's errors") */
	double ln_roughness_model_sd;
	/* ... and the diameter's (mm; a pearl fitted as a sphere, and one fitted as a spheroid
	 * or a drop, whose shape from one view is the less certain) and the aragonite
	 * thickness's (nm; the bank's steps), added in quadrature to their stderrs the same way.
	 * Defaults 0.007 mm, 0.07 mm and 1.2 nm, measured as ln_roughness_model_sd */
	double diameter_model_sd_mm;
	double diameter_model_sd_off_round_mm;
	double aragonite_model_sd_nm;
	/* ... the thickness's in place of aragonite_model_sd_nm where a frame was a JPEG: what
	 * the compression error's weights leave (1.5 nm, the same at quality 85 and 60;
	 * docs/model.md, "The model's errors") */
	double aragonite_model_sd_jpeg_nm;
	/* the grain's tilt and the roughness fitted again at the frames' full resolution when
	 * the pearl has grain (grain_full_res, pearl_fit_full_res.c), never on JPEG frames;
	 * default false: the tilt steps at the downsample, run until the roughness settles, read
	 * the luster as well for about a fifth less CPU (docs/model.md, "The tilt steps until the
	 * roughness settles"). With it set, grain_kappa should be 0.4 */
	bool grain_full_res;
	/* ... only where the grain broadens the highlight by at least this share of its squared
	 * width, (σ_t / m)² at the downsample's fit: below it the refit moved ln m by at most
	 * 0.025 (and κ's correction is as small), so it is not run; default 0.05; 0: on every
	 * grainy pearl (docs/model.md, "The grain at full resolution") */
	double full_res_min_broadening;
	/* the drop's taper is searched (fit_search_taper) on an elongated outline the station
	 * measured at least this skewed (pearl_measurement.asymmetry); default 0.0004: an
	 * ellipse's silhouette measures ≤ 0.0001, a drop of the sim's least taper (0.1) leaning
	 * up to 60° ≥ 0.0006 wherever the station does not call it round (test_drop_asymmetry);
	 * the dev seeds' drops 0.0026-0.0085, their ovals 0-0.0011; 0: every one */
	double drop_min_asymmetry;
	/* a spheroid or drop seen near end-on is searched (fit_search_end_on_drop) on an outline
	 * the station calls round but measured less round than this (pearl_measurement.
	 * roundness); default 0.998: the 92 spheres of bench_grade 40 none 77, 2027 and 3003
	 * measured 0.9993-1.0000 (the pixels), 77's end-on drop (its axis 14.6° from the line of
	 * sight) 0.9954; 1: every round outline */
	double end_on_drop_max_roundness;
	/* ... and whose outline is smoother than this (pearl_measurement.outline_irregularity):
	 * a less round outline notched by spots and grain is not a shape's; default 0.0025: the
	 * backlit silhouettes of bench_grade's 120 pearls of those seeds (baroque ones aside)
	 * measured 0.0012-0.0017, the front-lit outlines of tests/sim/test_pearl_fit.c's grainy
	 * spheres less round than 0.998 0.0039-0.0088 */
	double end_on_drop_max_irregularity;
};

void pearl_fit_options_default(struct pearl_fit_options *opt);

/* Set the option of that name (a field's name above, any case) from text: a number in the
 * option's range, 0 or 1 for a flag. Returns 0; -ENOENT (no such option), -EINVAL (a bad
 * value); err says which and why. */
int pearl_fit_option_set(struct pearl_fit_options *opt, const char *name, const char *value,
			 char *err, size_t err_len);
/* The i-th option's name (0, 1, ...), NULL past the last. */
const char *pearl_fit_option_name(int i);
/* "NAME=VALUE,NAME=VALUE ..." (commas or spaces between), each by pearl_fit_option_set.
 * Returns 0 or -EINVAL (err says which). */
int pearl_fit_options_parse(struct pearl_fit_options *opt, const char *list, char *err,
			    size_t err_len);
/* The κ ± sd the grain's part of the roughness is taken out with on frames whose coarsest
 * JPEG luma table has scale luma_scale (jpeg_error.luma_scale; ≤ 0: no JPEG, the plain
 * κ): κ² + grain_kappa_jpeg_gain × (luma_scale − grain_kappa_jpeg_onset) where that is
 * positive, the spread scaled with κ. */
void pearl_fit_grain_kappa(const struct pearl_fit_options *opt, double luma_scale, double *kappa,
			   double *kappa_sd);

enum pearl_fit_param_id {
	FIT_DIAMETER_MM,
	FIT_ALBEDO_R,              /* diffuse albedo (body_rgb x diffuse_strength), linear RGB */
	FIT_ALBEDO_G,
	FIT_ALBEDO_B,
	FIT_INTERFERENCE_STRENGTH,
	FIT_ARAGONITE_NM,
	FIT_ROUGHNESS_M,           /* Beckmann m of the outer surface */
	FIT_BLUR_GROWTH,
	FIT_BLUR_STRENGTH,
	FIT_GRAIN_STRENGTH_RAD,
	FIT_BLEMISH_DENSITY_PER_MM2, /* spots seen per mm² of the surface facing the camera */
	FIT_PARAM_COUNT
};

const char *pearl_fit_param_name(enum pearl_fit_param_id id); /* "diameter_mm", ... */

struct pearl_fit_param {
	double value;
	/* from the curvature of the residual at the optimum, (JᵀWJ)⁻¹, scaled by the square
	 * root of reduced_chi2_texture when it exceeds 1; the roughness's adds the grain's bias
	 * (pearl_fit.c), the aragonite's is the bank parabola's, the blemish density's Poisson
	 * (√count over the usable zone, one spot's worth when none is seen), the grain
	 * strength's the tilt estimate's noise and 10 % */
	double stderr_;
	/* false: the plan cannot pin it down — stderr above identifiable_rel × |value|; the
	 * blemish density: less usable zone than blemish_min_area_mm2 */
	bool identifiable;
};

enum pearl_fit_status {
	FIT_OK,
	FIT_NO_PEARL,        /* the measurement found no pearl */
	FIT_MANY_PEARLS,     /* more than one */
	FIT_CUT_BY_EDGE,
	FIT_SATURATED,       /* too much of the pearl clipped in some frame */
	FIT_OUT_OF_FOCUS,    /* the outline is too soft for the model's sharp silhouette */
	FIT_HIGH_RESIDUAL,   /* the best fit does not explain the images */
	FIT_NOT_IDENTIFIABLE, /* a parameter the grade needs (roughness, blemish density) is not
			       * pinned down */
	FIT_BAD_INPUT,       /* frames missing or of the wrong size, bank empty, no pattern
			      * lights an LED, or a model the renderer cannot take */
	FIT_SHAPE_NOT_MODELLED, /* the station measured a semi-baroque or baroque outline: the
				 * model takes spheres and spheroids only (not fitted) */
};

const char *pearl_fit_status_name(enum pearl_fit_status s); /* "ok", "no-pearl", ... */

struct pearl_fit_result {
	enum pearl_fit_status status;
	char reason[256];                 /* for any status but OK: what and where */
	struct pearl_fit_param param[FIT_PARAM_COUNT];
	double reduced_chi2;              /* residual / (pixels - parameters), noise-weighted */
	double rms_residual;              /* in frame units over the pearl's pixels (at the fit's
					   * resolution: box means of downsample² pixels) */
	int pixels;                       /* pixels in the fit, summed over the frames */
	int evaluations;                  /* model evaluations made */
	double seconds;                   /* wall time */
	/* added */
	double ln_roughness_stderr;       /* stderr of ln m: the curvature's, κ's spread and
					   * ln_roughness_model_sd in quadrature (what
					   * grade_confidence takes) */
	double roughness_fit_m;           /* the smooth model's m before the grain's broadening is
					   * taken out (param[FIT_ROUGHNESS_M] is after) */
	bool roughness_full_res;          /* roughness_fit_m is the full-resolution refit's
					   * (pearl_fit_options.grain_full_res) */
	bool jpeg_frames;                 /* a frame was a JPEG: no refit, and JPEG's κ */
	double jpeg_luma_scale;           /* the coarsest JPEG frame's (0: none) */
	double grain_kappa, grain_kappa_sd; /* the κ the grain's part was taken out with */
	double centre_mm[3];              /* the fitted centre, rig frame */
	double background[PEARL_FIT_MAX_PATTERNS][3]; /* each frame's background, frame units */
	double saturated_share;           /* the largest share of the pearl clipped in a frame */
	double sharpness_ratio;           /* edge sharpness, frames / fitted model (1 in focus) */
	int blemish_count;                /* spots found in the usable part of the zone */
	double blemish_zone_mm2;          /* the usable zone's area on the surface */
	double grain_tilt_rad;            /* rms tilt of the normal per axis the grain causes: the
					   * tilt field's fine part (fit_tilt_split) */
	double shape_tilt_rad;            /* rms per axis of its smooth part (a quadratic over the
					   * image): what the sphere or spheroid does not explain */
	double axis_out_of_plane_deg;     /* the fitted spheroid's axis out of the image plane
					   * (0 in it, 90 along the view; 0 for a sphere) */
	double highlight_scale;           /* 1 unless free_highlight */
	/* the reduced chi-square with the variance of each value raised by what the grain's
	 * per-pixel tilt estimate leaves unexplained, counted robustly (Huber: values beyond 8σ
	 * count linearly; pearl_fit.c): what FIT_HIGH_RESIDUAL compares with residual_limit */
	double reduced_chi2_texture;
	/* the fitted pearl as the renderer takes it (sphere or spheroid after the measured
	 * shape; tables NULL; grain/blemishes from the estimates) */
	struct render_pearl pearl;
	struct render_blur blur;          /* layered, with the fitted growth and strength */
};

/* Fit. Returns 0 with result->status saying whether the pearl was fitted (FIT_OK) or why not
 * (result->reason: what and where; the parameters are filled whenever the fit ran, for
 * diagnosis); -EINVAL for bad arguments (NULL, options out of range, a rig that is not a
 * pinhole camera with disc LEDs); -ENOMEM. Single-threaded (callers run pearls in parallel);
 * deterministic; thread-safe. */
int pearl_fit(const struct pearl_fit_rig *rig, const struct nacre_bank *bank,
	      const struct pearl_fit_input *input, const struct pearl_fit_options *opt,
	      struct pearl_fit_result *result);

/* The rig's frame of a pearl as the fit models it, for pattern p: the render of every LED
 * weighted by the pattern's drive, times frame_per_radiance, over a background of
 * background_rgb (frame units). frame is (re)allocated (3 channels, camera size). For tests,
 * references and the lighting optimiser. Returns 0, -EINVAL, -ENOMEM. */
int pearl_fit_render_frame(const struct pearl_fit_rig *rig, const struct render_pearl *pearl,
			   const struct render_blur *blur, int pattern,
			   const double background_rgb[3], struct image *frame);

/* The truth the blemish estimate is scored against: the density of a pearl's spots (as the
 * renderer places them) whose centres lie on the part of the surface the fit can see (the
 * same zone the estimator searches, documented in pearl_fit_blemish.c), per mm² of that zone.
 * Returns 0, -EINVAL, -ENOMEM. */
int pearl_fit_visible_blemish_density(const struct pearl_fit_rig *rig,
				      const struct render_pearl *pearl, double *density_per_mm2);
/* The same for a zone of another angle (pearl_fit_options.zone_deg; the function above takes
 * the default). Returns 0, -EINVAL, -ENOMEM. */
int pearl_fit_visible_blemish_density_zone(const struct pearl_fit_rig *rig,
					   const struct render_pearl *pearl, double zone_deg,
					   double *density_per_mm2);

#endif
