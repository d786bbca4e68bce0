/* Analysis-by-synthesis (issue 6): pearl_fit.h says what; this file says how.
 *
 * The model of frame p (pattern p, LEDs k at drive d_pk, frame value F_p per unit radiance)
 * at a pixel of coverage α, per colour channel c:
 *
 *   y_pc = F_p α Σ_k d_pk [ a_c D_kc + s_I I_kc + s_B B_kc + s_H H_kc ] + α R_c b_pc
 *          + (1 − α) b_pc                                                            (1)
 *
 * D_k: Lambert term of LED k with a white body of unit strength; I_k: the luminous body
 * (interference) at unit strength; B_k: the layered blur at unit strength, tinted by the body;
 * H_k: the microfacet highlight (physical: s_H = 1 unless free_highlight); R: the Fresnel
 * mirror of a unit enclosure; b_pc the frame's background (the enclosure), measured in an
 * annulus around the pearl. Every image is the renderer's own (render_shade_samples with
 * RENDER_FLAG_MEAN_TEXTURE), so the model is the sim camera's rendering up to the texture.
 * For fixed nonlinear parameters — roughness m, blur growth, the nacre table, the geometry —
 * (1) is linear in x = (a_R, a_G, a_B, s_I, s_B[, s_H]); x is solved by non-negative weighted
 * least squares with the noise model's weights w = 1 / (noise_gain y + noise_floor) (variable
 * projection: Golub & Pereyra 1973), so NLopt's BOBYQA searches (ln m, growth) and the
 * geometry (centre, diameter) only. Clipped values are censored: they are left out of the
 * least squares and cost w (saturation − model)² where the model falls below saturation.
 *
 * The nacre bank is scanned entry by entry (the luminous body depends on the thickness, not on
 * the light's direction: one interference image per LED and entry) and the thickness refined
 * by a parabola through the three best entries' chi-square; its stderr from that parabola's
 * curvature, σ² = 2 / (∂²χ²/∂T²). Uncertainties of the rest from the Gauss–Newton curvature
 * JᵀWJ at the optimum (numerical Jacobian for the nonlinear parameters, the component images
 * for the linear ones), scaled by the reduced chi-square when it exceeds 1.
 *
 * Frames are fitted at 1/downsample of their size: box-averaged (variance / downsample²),
 * rendered at the reduced size with the same optics (pitch × downsample) in a crop window
 * around the pearl (principal-point offset). A point-sampled model is not a box average
 * where the image curves within a pixel — a highlight's tail, the luminous body's rings
 * crowding toward the limb, the outline — so there (fine_flag) a pixel's model is the box
 * average of its full-resolution pixels, sampled as the renderer samples them (coverage and
 * all). Without it a lustrous pearl's roughness came out 14 % high.
 *
 * What an evaluation renders: the components that do not depend on the roughness or the blur
 * (diffuse, interference, mirror: render_static) once per geometry and tilt; per (ln m,
 * growth, body) the highlight and blur alone, from each sample's light terms
 * (render_specular_terms: light direction, distance, disc size, half vector), which are kept
 * while the samples are, in a context whose lobes alone are remade
 * (render_context_respecular); and nothing where the images are already the state's (a
 * search's start, its best point kept by swapping image buffers). All of it gives the
 * renderer's values bit for bit, so the fit is the same as rendering each state afresh.
 *
 * The steps (fit_run, fit_smooth): the outline from the frames (the station's measurement
 * seeds it); a coarse scan of the luster range; the geometry (centre in the seat plane and
 * diameter) on a band of pixels about the outline; the bank; BOBYQA on (ln m, ln of the
 * blur's middle lobe width) from the scan's best basins; the geometry again; the bank; a
 * polish with the body's brightness; then the grain (below); the curvature; the spots. While
 * the grain is unknown the least squares are robust (Huber, k = 3): the grain's glints are
 * outliers to a smooth highlight. The grain: per pixel, the tilt of the normal that best
 * explains the residual through the model's response to a tilt (tilt_step, three rounds
 * with the roughness refitted between); dropped when it does not explain 3 % of the residual.
 * The tilt field is split by scale (tilt_split): its part smooth over the whole pearl (a
 * quadratic in the image) is a shape the model lacks — an off-round pearl fitted as a sphere
 * needs 0.03-0.16 rad of it, a sphere with grain below 0.01 plus 0.15 of the grain's rms — and
 * beyond shape_tilt_limit_rad the pearl is FIT_HIGH_RESIDUAL; the rest is the grain.
 * The misfit reported is plain least squares at the estimate; FIT_HIGH_RESIDUAL tests it
 * with each pixel's residuals weighed against the noise, a model error floor of
 * model_error_rel of each value, and the covariance of what the grain's tilt still unknown
 * would do to that pixel (texture_directions: sigma points at ± the grain's rms; half of it
 * where the pixel has a tilt estimate, all where it has none) — a Mahalanobis distance, so
 * that what a tilt can do (move a glint, wobble a ring) is forgiven and what it cannot (a
 * colour the highlight does not have: a cast) is not (chi2_texture). Tilt left unexplained
 * broadens the highlight, m_fit² = m² + 2 (κσ_t)², κ = 0.9 ± 0.3 measured on the sim's
 * spheres; the roughness reported has it taken out and its stderr gains the spread of κ:
 * where the grain's tilt is comparable to the roughness the luster cannot be told from the
 * grain, and the stderr says so (FIT_NOT_IDENTIFIABLE beyond identifiable_rel). Readings
 * within 3σ of the clip level are censored like clipped ones (their noise is cut off above).
 *
 * Known limits (measured, see the report of issue 6): heavy grain on a lustrous pearl
 * (tilt ≳ m) leaves a residual the tilt estimate does not remove, so such pearls come out
 * FIT_HIGH_RESIDUAL (or with a wide roughness stderr); the outline of a dark pearl against the
 * dark enclosure is faint, so its diameter rests on the shading; spheroids are fitted with
 * their axis in the image plane (tilted ones, drops and baroque shapes leave a residual). */
#include "pearl_fit.h"

#include <errno.h>
#include <math.h>
#include <nlopt.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#if defined(__SSE__)
#include <xmmintrin.h>
#endif
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "render_geometry.h"
#include "render_noise.h"
#include "rng.h"

/* κ of the grain's broadening under config/sim.ini's plan: the rms the truth implies over
 * 100 fitted grainy pearls (evaluate, seeds 77, 1001, 3003: 0.50, sd 0.29) with the tilt
 * estimated on the highlight's own pixels in every step; 0.55, sd 0.31 (99 pearls) with the
 * first step from the diffuse shading alone as now (tilt_step, fit_run), about 0.01 in ln m
 * apart; 0.9 ± 0.3 when the highlight's values were left out (the theory's 1 were the
 * highlight's whole tilt unexplained) */
#define GRAIN_KAPPA 0.5
#define GRAIN_KAPPA_SD 0.3
#define NLIN_MAX 6            /* a_R, a_G, a_B, s_I, s_B, s_H */
#define NNL 5                 /* ln m, growth, X, Y, D (the Jacobian's nonlinear columns) */
#define NPAR_MAX (NLIN_MAX + NNL)
#define TEX_DIRS 5            /* the grain's response per value: tilt (2 axes, linear and
                               * quadratic) and sheen */
#define LN_M_MIN (-4.0)       /* m in [0.018, 0.8] */
#define LN_M_MAX (-0.22)
#define GROWTH_MIN 0.0
#define GROWTH_MAX 1.6
#define BODY_DIFFUSE_GUESS 0.35 /* diffuse strength assumed to split albedo into body tint */
#define REGION_MARGIN_PX 3.0  /* the fit region: the pearl's disc plus this (reduced px) */
#define FINE_NOISE_SHARE 0.5  /* box-filter a pixel whose box correction exceeds this × σ */
#define HUBER_K 3.0           /* robust stage: residuals beyond 3 sigma count linearly */
#define RESIDUAL_HUBER_K 8.0  /* the residual test: beyond 8 sigma */
/* BOBYQA's budget per outline search (centre x, y and diameter): the partly covered pixels
 * of the outline are the frames' steepest values, a 0.005 mm error in the diameter leaves
 * them 3σ off, and 12 evaluations (BOBYQA's start-up and little more) left such errors */
#define GEOMETRY_EVALUATIONS 48
/* the spheroid's lean out of the image plane (search_lean): a grid of 10° steps to ±70°, its
 * best refined to 0.2°; a spheroid's ratio between 0.4 and 2.5 (the sim's 0.65–1.35) */
#define LEAN_STEP_RAD (10 * M_PI / 180)
#define LEAN_MAX_RAD (70 * M_PI / 180)
#define LEAN_XTOL_RAD (0.2 * M_PI / 180)
#define LEAN_REFINE_EVALUATIONS 10
#define LEAN_RATIO_MIN 0.4
#define LEAN_RATIO_MAX 2.5
/* a round silhouette's spheroid seen along its axis (search_end_on): probed at these ratios,
 * then ratio and the axis's tilt (up to 0.5, 27°) refined with this budget */
#define END_ON_PROBE_OBLATE 0.8
#define END_ON_PROBE_PROLATE 1.25
#define END_ON_TILT_MAX 0.5
#define END_ON_XTOL 0.002
#define END_ON_EVALUATIONS 30

/* ---- names and options ------------------------------------------------------------------ */

static const char *const param_names[FIT_PARAM_COUNT] = {
	"diameter_mm", "albedo_r", "albedo_g", "albedo_b", "interference_strength",
	"aragonite_nm", "roughness_m", "blur_growth", "blur_strength", "grain_strength_rad",
	"blemish_density_per_mm2",
};

const char *pearl_fit_param_name(enum pearl_fit_param_id id)
{
	return (unsigned)id < FIT_PARAM_COUNT ? param_names[id] : "?";
}

const char *pearl_fit_status_name(enum pearl_fit_status s)
{
	switch (s) {
	case FIT_OK:
		return "ok";
	case FIT_NO_PEARL:
		return "no-pearl";
	case FIT_MANY_PEARLS:
		return "many-pearls";
	case FIT_CUT_BY_EDGE:
		return "cut-by-edge";
	case FIT_SATURATED:
		return "saturated";
	case FIT_OUT_OF_FOCUS:
		return "out-of-focus";
	case FIT_HIGH_RESIDUAL:
		return "high-residual";
	case FIT_NOT_IDENTIFIABLE:
		return "not-identifiable";
	case FIT_BAD_INPUT:
		return "bad-input";
	case FIT_SHAPE_NOT_MODELLED:
		return "shape-not-modelled";
	}
	return "?";
}

void pearl_fit_options_default(struct pearl_fit_options *opt)
{
	memset(opt, 0, sizeof(*opt));
	opt->downsample = 2;
	opt->max_evaluations = 60;
	opt->starts = 2;
	opt->residual_limit = 4;
	opt->identifiable_rel = 0.25;
	opt->saturated_limit = 0.6;
	opt->focus_limit = 0.85;
	opt->shape_tilt_limit_rad = 0.02;
	opt->model_error_rel = 0.02;
	opt->grain_kappa = GRAIN_KAPPA;
	opt->grain_kappa_sd = GRAIN_KAPPA_SD;
	opt->free_highlight = false;
	opt->refine_geometry = true;
	opt->fit_lean = true;
	opt->grain_normals = true;
	opt->zone_deg = 60;
	opt->blemish_min_area_mm2 = 10;
}

/* ---- small vector helpers --------------------------------------------------------------- */

static double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void cross3(const double a[3], const double b[3], double c[3])
{
	c[0] = a[1] * b[2] - a[2] * b[1];
	c[1] = a[2] * b[0] - a[0] * b[2];
	c[2] = a[0] * b[1] - a[1] * b[0];
}

static int normalize3(double v[3])
{
	double n = sqrt(dot3(v, v));

	if (!(n > 0))
		return -1;
	for (int k = 0; k < 3; k++)
		v[k] /= n;
	return 0;
}

static double now_s(void)
{
	struct timespec t;

	clock_gettime(CLOCK_MONOTONIC, &t);
	return t.tv_sec + 1e-9 * t.tv_nsec;
}

static double thread_cpu_s(void)
{
	struct timespec t;

	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
	return t.tv_sec + 1e-9 * t.tv_nsec;
}

/* The pinhole camera's basis, as render.c builds it: back toward the camera, right, up. */
struct cam_basis {
	double pos[3], back[3], right[3], up[3];
	double focal_mm, pitch_mm; /* full-frame pitch */
	double pp[2];              /* principal point, full-frame pixels */
};

static int cam_basis_init(const struct render_camera *c, struct cam_basis *b)
{
	for (int k = 0; k < 3; k++) {
		b->pos[k] = c->position_mm[k];
		b->back[k] = c->position_mm[k] - c->target_mm[k];
	}
	if (normalize3(b->back))
		return -EINVAL;
	cross3(c->up, b->back, b->right);
	if (normalize3(b->right))
		return -EINVAL;
	cross3(b->back, b->right, b->up);
	b->focal_mm = c->focal_length_mm;
	b->pitch_mm = c->sensor_width_mm / c->width;
	b->pp[0] = 0.5 * c->width + c->principal_offset_px[0];
	b->pp[1] = 0.5 * c->height + c->principal_offset_px[1];
	return 0;
}

/* World point → full-frame pixel coordinates (x right, y down); depth along the axis. */
static void cam_project(const struct cam_basis *b, const double p[3], double px[2], double *depth)
{
	double v[3] = { p[0] - b->pos[0], p[1] - b->pos[1], p[2] - b->pos[2] };
	double z = -dot3(v, b->back);

	px[0] = b->pp[0] + b->focal_mm * dot3(v, b->right) / z / b->pitch_mm;
	px[1] = b->pp[1] - b->focal_mm * dot3(v, b->up) / z / b->pitch_mm;
	if (depth)
		*depth = z;
}

/* The ray through full-frame pixel coordinates px meets the plane through the camera's target
 * facing the camera (the seat plane) at p. */
static void cam_unproject_seat(const struct cam_basis *b, const struct render_camera *c,
			       const double px[2], double p[3])
{
	double xs = (px[0] - b->pp[0]) * b->pitch_mm, ys = (b->pp[1] - px[1]) * b->pitch_mm;
	double d[3], t, tv[3];

	for (int k = 0; k < 3; k++) {
		d[k] = xs * b->right[k] + ys * b->up[k] - b->focal_mm * b->back[k];
		tv[k] = c->target_mm[k] - b->pos[k];
	}
	t = dot3(tv, b->back) / dot3(d, b->back);
	for (int k = 0; k < 3; k++)
		p[k] = b->pos[k] + t * d[k];
}

/* ---- the fit's state -------------------------------------------------------------------- */

/* The model's shape: a sphere, or a spheroid whose axis lies along the outline's major
 * (OVAL, prolate) or minor (BUTTON, oblate) axis, leaning lean_rad out of the image plane
 * towards the camera; its own ratio follows the lean so that its silhouette keeps the
 * outline's (geom_lean). */
struct geom {
	double pos[3];          /* centre, rig frame, mm */
	double diameter;        /* the equator's diameter, mm */
	enum render_shape shape;
	double axis_ratio;      /* the spheroid's: polar over equatorial radius */
	double orient[3][3];
	double outline_axis[3]; /* the axis's direction in the image plane, rig frame */
	double outline_ratio;   /* the silhouette's extent along that direction over across it */
	double lean_rad;
	/* a round silhouette's spheroid: its axis near the view (geom_end_on), tilted off it
	 * by end_on_tilt[0] along the image's right and [1] along its up */
	bool end_on;
	double end_on_tilt[2];
};

/* A clipped value of solve_linear's: pattern, sample, channel. */
struct clipped_value {
	int p, i, c;
};

/* The fit's stages, timed when PEARLRIG_FIT_STAGES is set (a line a pearl on stderr). */
enum fit_stage {
	FIT_STAGE_SETUP,      /* fit_setup, the first samples, the saturation check */
	FIT_STAGE_START,      /* fit_smooth's static images and coarse roughness scan */
	FIT_STAGE_GEOMETRY,   /* search_geometry */
	FIT_STAGE_BANK,       /* scan_bank (bank_by_texture's included) */
	FIT_STAGE_SPECULAR,   /* fit_smooth's roughness searches */
	FIT_STAGE_TILT,       /* tilt_step */
	FIT_STAGE_TILT_SPEC,  /* the roughness search after each tilt step */
	FIT_STAGE_TEXTURE,    /* texture_directions (bank_by_texture's and the final one) */
	FIT_STAGE_CURVATURE,  /* curvature */
	FIT_STAGE_BLEMISHES,  /* estimate_blemishes */
	FIT_STAGE_REST,       /* the rest: solves, the verdict */
	FIT_STAGE_COUNT
};

static const char *const fit_stage_name[FIT_STAGE_COUNT] = {
	"setup", "start", "geometry", "bank", "specular", "tilt", "tilt-spec", "texture",
	"curvature", "blemishes", "rest"
};

struct fit {
	const struct pearl_fit_rig *rig;
	const struct nacre_bank *bank;
	const struct pearl_fit_options *opt;
	struct render_camera camera; /* the rig's, focal length matched to the calibration */
	struct cam_basis cam;
	int P, pat[PEARL_FIT_MAX_PATTERNS]; /* fitted patterns (some LED on): rig indices */
	int L, led[PEARL_FIT_MAX_LEDS];     /* LEDs a fitted pattern drives: rig indices */
	double drive[PEARL_FIT_MAX_PATTERNS][PEARL_FIT_MAX_LEDS];
	/* LEDs with the same drive in every fitted pattern are rendered together (their sum is
	 * all the model takes): G groups, each a mask of used LEDs, and the group's drive */
	int G;
	unsigned gmask[PEARL_FIT_MAX_LEDS];
	double gdrive[PEARL_FIT_MAX_PATTERNS][PEARL_FIT_MAX_LEDS];
	double F[PEARL_FIT_MAX_PATTERNS];
	int ds, wr, hr;                     /* downsample, reduced frame size */
	int x0, y0, cw, ch, npx;            /* the crop window, reduced pixels */
	double pitch_r;                     /* reduced pitch, mm on the sensor */
	double mm_per_px_r;                 /* reduced pixel at the seat, mm */
	float *y;                           /* [p][npx][3] reduced frames */
	float *w;                           /* [p][npx][3] weights; 0: clipped */
	unsigned char *region;              /* [npx] in the fit region */
	unsigned char *excl;                /* [npx] left out of the final chi-square (spots) */
	double bg[PEARL_FIT_MAX_PATTERNS][3];
	double vg, vf, sat;                 /* reduced noise model, saturation level */
	double region_c[2], region_r;       /* region disc, crop pixel coordinates */
	struct geom g;
	/* samples of the current geometry */
	struct render_sample *smp;
	int ns;
	int *spx;                           /* [ns] crop pixel of each sample */
	int *pix_smp;                       /* [npx] sample of each crop pixel, or -1 */
	float (*shade)[RENDER_COMPONENT_COUNT][3]; /* [npx] scratch */
	float *tilt;                        /* [npx][3] the grain's normal tilt, rig frame */
	float *tex_dir;                     /* [p][npx][3][TEX_DIRS] the model's response to the
					     * grain still unknown (texture_directions; by sample) */
	float *ngeo;                        /* [npx][3] each sample's geometric (untilted) normal */
	float *cd, *ci, *chl, *cb, *cm;     /* per LED group [G][npx*3]; mirror [npx*3] */
	float *pd, *pi, *phl, *pb;          /* per fitted pattern [P][npx*3] */
	/* box-filtered specular: where the highlight curves within a pixel, the point-sampled
	 * model differs from the box-averaged frames (a Gaussian's tail at 2σ is 1/24 h² f''
	 * ≈ 13 % brighter averaged over a pixel of σ/2), so there the highlight and blur are
	 * the mean of ds² sub-samples at the full-resolution pixel centres */
	unsigned char *fine_px;             /* [npx] */
	int nfine;
	int *fine_smp;                      /* [npx] the flagged samples */
	struct render_sample *fine_sub;     /* [nfine * ds²] */
	float *fine_cov;                    /* [nfine * ds²] their coverages */
	double *fine_covsum;                /* [nfine] the sum of a pixel's (0: shaded plain) */
	float (*fine_shade)[RENDER_COMPONENT_COUNT][3];
	float (*spec_shade)[2][3];          /* [npx] the highlight and blur alone (scratch) */
	float (*fine_spec)[2][3];           /* [nfine * ds²] the same of the sub-samples */
	double chi2_bg;                     /* region pixels with no sample: y vs background */
	long nval_bg;
	/* the nonlinear state */
	double ln_m, growth, body[3], chroma[3], body_max;
	int entry;
	/* the linear solution */
	int nlin;
	double x[NLIN_MAX];
	double chi2;
	long nval;
	int evals;
	int err;                            /* a render error inside an NLopt callback */
	int robust;                         /* Huber weights in the linear solve (solve_linear) */
	int hold_x;                         /* solve_linear: keep x, only the chi-square */
	int bank_by_texture;                /* bank_chi2 scores by chi2_texture */
	bool try_end_on;                    /* a round outline's spheroid seen along its axis is
					     * searched (search_end_on) */
	bool shape_refused;                 /* the verdict: the tilt field's smooth part beyond
					     * the shape's limit */
	float *rows;                        /* solve_linear's rows */
	size_t rows_cap;
	struct clipped_value *clipped;      /* solve_linear's clipped values */
	/* what solve_linear's rows take that the roughness, blur and body leave alone (the
	 * samples, the static images, the frames, the spots' pixels), per channel and row
	 * (rows_static): kept while static_gen, bumped by every change of those, is rows_gen */
	unsigned static_gen, rows_gen;
	int rows_ok, rows_nlin;
	size_t rows_nc[3], rows_nreal[3], rows_ncl, rows_nv; /* padded and real rows a channel */
	int *row_o;                         /* [3][cap] index into the pattern images */
	double *row_fa, *row_off;           /* [3][cap] F_p α, the known part without highlight */
	float *row_y;                       /* [3][cap] the frame's value */
	int *plain_idx;                     /* shade_leds: the samples shaded at their centre */
	struct render_sample *plain_smp;
	int plain_cap;
	/* the highlight's and blur's terms of the samples as they are (render_specular_terms),
	 * per LED group, of the plain samples [0] and the flagged pixels' sub-samples [1]: made
	 * by the first specular render after the samples change, freed where they change
	 * (sample_geometry_in, fine_build) and by render_static, which follows every change of
	 * their normals (tilt_samples, texture_directions) */
	struct render_specular_terms *terms[PEARL_FIT_MAX_LEDS][2];
	int terms_ok;
	/* the specular renders' context, for the geometry and the entry spec_entry: a new
	 * roughness, blur or body makes its lobes again (render_context_respecular) */
	struct render_context *spec_ctx;
	int spec_entry;
	/* the state the specular images (chl, cb, phl, pb) were rendered at: ln m, growth, the
	 * body tint and the entry; spec_ok while the samples are those they were made of
	 * (cleared with the terms) and no other render wrote them */
	int spec_ok, spec_at_entry;
	double spec_at[5];
	/* search_specular: the images of the best point so far (swapped with the current ones,
	 * not copied) and that point */
	float *best_img[4];
	int best_on, best_ok;
	double best_chi, best_x[3], best_at[5];
	/* the untilted samples of the geometry smp_g (render_samples' over the crop), and the
	 * sub-samples of the pixels sub_have marks ([npx × ds²], fine_build's): a geometry
	 * sampled again (the tilt steps, each search's box-filter flags) takes them from here,
	 * the same values as the renderer's */
	struct geom smp_g;
	int smp_g_ok, smp_g_n;
	struct render_sample *smp_g_smp, *sub_cache;
	unsigned char *sub_have;
	/* PEARLRIG_FIT_STAGES: thread CPU seconds and evaluations by stage (stage_to) */
	int stages_on, stage;
	double stage_t0, stage_s[FIT_STAGE_COUNT];
	int stage_e0, stage_evals[FIT_STAGE_COUNT];
};

/* Charge the time and evaluations since the last call to the current stage; then stage s
 * runs (PEARLRIG_FIT_STAGES; nothing when it is not set). Returns the stage left. */
static int stage_to(struct fit *f, int s)
{
	int was = f->stage;

	if (f->stages_on) {
		double t = thread_cpu_s();

		f->stage_s[was] += t - f->stage_t0;
		f->stage_evals[was] += f->evals - f->stage_e0;
		f->stage_t0 = t;
		f->stage_e0 = f->evals;
	}
	f->stage = s;
	return was;
}

static void rows_static_free(struct fit *f)
{
	free(f->row_o);
	free(f->row_fa);
	free(f->row_off);
	free(f->row_y);
	f->row_o = NULL;
	f->row_fa = f->row_off = NULL;
	f->row_y = NULL;
	f->rows_ok = 0;
}

static void terms_free(struct fit *f)
{
	for (int g = 0; g < PEARL_FIT_MAX_LEDS; g++)
		for (int k = 0; k < 2; k++) {
			render_specular_terms_free(f->terms[g][k]);
			f->terms[g][k] = NULL;
		}
	f->terms_ok = 0;
	f->spec_ok = 0;
}

/* The terms and the specular context (a new geometry). */
static void terms_drop(struct fit *f)
{
	terms_free(f);
	render_context_free(f->spec_ctx);
	f->spec_ctx = NULL;
}

/* Free the arrays sized by the window (not smp, which sample_geometry owns). */
static void fit_free_arrays(struct fit *f)
{
	free(f->y);
	free(f->w);
	free(f->region);
	free(f->excl);
	free(f->spx);
	free(f->pix_smp);
	free(f->shade);
	free(f->cd);
	free(f->ci);
	free(f->chl);
	free(f->cb);
	free(f->cm);
	free(f->pd);
	free(f->pi);
	free(f->phl);
	free(f->pb);
	free(f->fine_px);
	free(f->fine_smp);
	free(f->fine_sub);
	free(f->fine_cov);
	free(f->fine_covsum);
	free(f->fine_shade);
	free(f->spec_shade);
	free(f->fine_spec);
	free(f->tilt);
	free(f->tex_dir);
	free(f->ngeo);
	free(f->smp_g_smp);
	free(f->sub_cache);
	free(f->sub_have);
	f->smp_g_smp = f->sub_cache = NULL;
	f->sub_have = NULL;
	f->smp_g_ok = 0;
	for (int k = 0; k < 4; k++) {
		free(f->best_img[k]);
		f->best_img[k] = NULL;
	}
	free(f->rows);
	free(f->clipped);
	f->clipped = NULL;
	rows_static_free(f);
	free(f->plain_idx);
	free(f->plain_smp);
	f->plain_idx = NULL;
	f->plain_smp = NULL;
	f->plain_cap = 0;
	f->y = f->w = NULL;
	f->region = f->excl = f->fine_px = NULL;
	f->spx = f->pix_smp = f->fine_smp = NULL;
	f->shade = NULL;
	f->cd = f->ci = f->chl = f->cb = f->cm = NULL;
	f->pd = f->pi = f->phl = f->pb = NULL;
	f->fine_sub = NULL;
	f->fine_cov = NULL;
	f->fine_covsum = NULL;
	f->fine_shade = NULL;
	f->spec_shade = f->fine_spec = NULL;
	f->tilt = f->tex_dir = f->ngeo = NULL;
	f->rows = NULL;
	f->rows_cap = 0;
	f->nfine = 0;
}

static void fit_free(struct fit *f)
{
	terms_drop(f);
	fit_free_arrays(f);
	free(f->smp);
	memset(f, 0, sizeof(*f));
}

/* An orthonormal frame whose third column is the unit vector u. */
static void frame_from_axis(const double u[3], double r[3][3])
{
	double a[3] = { 1, 0, 0 }, x[3], y[3];

	if (fabs(u[0]) > 0.8) {
		a[0] = 0;
		a[1] = 1;
	}
	cross3(a, u, x);
	normalize3(x);
	cross3(u, x, y);
	for (int k = 0; k < 3; k++) {
		r[k][0] = x[k];
		r[k][1] = y[k];
		r[k][2] = u[k];
	}
}

/* The model pearl of the current state (tables from entry; strengths 1; no texture). */
static void model_pearl(const struct fit *f, const struct geom *g, struct render_pearl *p)
{
	memset(p, 0, sizeof(*p));
	p->diameter_mm = g->diameter;
	p->tables = f->bank->tables[f->entry];
	p->roughness_m = exp(f->ln_m);
	p->highlight_strength = 1;
	p->mirror_strength = 1;
	p->grain_size_mm = 0.4;
	p->blemish_radius_mm = 0.15;
	p->blemish_albedo = 0.35;
	p->seed = 1;
	p->shape = g->shape;
	p->axis_ratio = g->axis_ratio;
	p->relief_seed = 1;
	memcpy(p->orientation, g->orient, sizeof(p->orientation));
	memcpy(p->position_mm, g->pos, sizeof(p->position_mm));
}

/* The scene the fit renders: the crop camera at the reduced pitch, every used LED at full
 * drive, a unit enclosure (so the mirror component is the Fresnel reflectance R). */
static void fit_scene(const struct fit *f, const struct geom *g, unsigned mask,
		      struct render_scene *s)
{
	const struct render_camera *c = &f->camera;

	render_scene_default(s);
	model_pearl(f, g, &s->pearl);
	s->camera = *c;
	s->camera.kind = RENDER_CAMERA_PINHOLE;
	s->camera.width = f->cw;
	s->camera.height = f->ch;
	s->camera.sensor_width_mm = f->pitch_r * f->cw;
	/* the full frame's principal point in reduced pixels is its own /ds; in the crop: */
	s->camera.principal_offset_px[0] = f->cam.pp[0] / f->ds - f->x0 - 0.5 * f->cw;
	s->camera.principal_offset_px[1] = f->cam.pp[1] / f->ds - f->y0 - 0.5 * f->ch;
	s->light_count = f->L;
	for (int l = 0; l < f->L; l++)
		s->lights[l] = f->rig->leds[f->led[l]];
	s->surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	for (int k = 0; k < 3; k++) {
		s->surroundings.top_rgb[k] = 1;
		s->surroundings.bottom_rgb[k] = 1;
	}
	render_blur_default(&s->blur);
	s->blur.growth = f->growth;
	s->blur.strength = 1;
	s->mask = mask;
	s->flags = RENDER_FLAG_MEAN_TEXTURE;
}

/* ---- set-up: frames, window, background ------------------------------------------------- */

static int alloc_arrays(struct fit *f)
{
	size_t n3 = (size_t)f->npx * 3;

	f->y = calloc((size_t)f->P * n3, sizeof(float));
	f->w = calloc((size_t)f->P * n3, sizeof(float));
	f->region = calloc((size_t)f->npx, 1);
	f->excl = calloc((size_t)f->npx, 1);
	if (!f->excl)
		return -ENOMEM;
	f->spx = calloc((size_t)f->npx, sizeof(int));
	f->pix_smp = calloc((size_t)f->npx, sizeof(int));
	f->shade = calloc((size_t)f->npx, sizeof(*f->shade));
	f->spec_shade = calloc((size_t)f->npx, sizeof(*f->spec_shade));
	if (!f->spec_shade)
		return -ENOMEM;
	f->cd = calloc((size_t)f->L * n3, sizeof(float));
	f->ci = calloc((size_t)f->L * n3, sizeof(float));
	f->chl = calloc((size_t)f->L * n3, sizeof(float));
	f->cb = calloc((size_t)f->L * n3, sizeof(float));
	f->cm = calloc(n3, sizeof(float));
	f->pd = calloc((size_t)f->P * n3, sizeof(float));
	f->pi = calloc((size_t)f->P * n3, sizeof(float));
	f->phl = calloc((size_t)f->P * n3, sizeof(float));
	f->pb = calloc((size_t)f->P * n3, sizeof(float));
	f->fine_px = calloc((size_t)f->npx, 1);
	f->tilt = calloc(n3, sizeof(float));
	f->tex_dir = calloc((size_t)f->P * n3 * TEX_DIRS, sizeof(float));
	f->ngeo = calloc(n3, sizeof(float));
	if (!f->tilt || !f->tex_dir || !f->ngeo)
		return -ENOMEM;
	f->fine_smp = calloc((size_t)f->npx, sizeof(int));
	if (!f->fine_px || !f->fine_smp)
		return -ENOMEM;
	if (!f->y || !f->w || !f->region || !f->spx || !f->pix_smp || !f->shade || !f->cd ||
	    !f->ci || !f->chl || !f->cb || !f->cm || !f->pd || !f->pi || !f->phl || !f->pb)
		return -ENOMEM;
	return 0;
}

/* Box-average the crop of every fitted frame; a reduced value is clipped when any of its
 * full-resolution values is (or comes within 3σ of the clip). Weights from the noise model
 * of a mean of ds² values. */
static void reduce_frames(struct fit *f, const struct pearl_fit_input *in)
{
	int ds = f->ds;
	double inv = 1.0 / (ds * ds);
	/* a reading within 3σ of the clip level is censored too: its noise is cut off above,
	 * so near the clip a reading is biased low (measured: the boundary of every clipped
	 * highlight was a ring of values 2-8σ below the model). σ at full resolution, at the
	 * clip level, from the reduced noise model (vg, vf are per ds² readings) */
	double clip_at = f->sat - 3 * sqrt(ds * ds * (f->vg * f->sat + f->vf));

	for (int p = 0; p < f->P; p++) {
		const struct image *img = in->frames[f->pat[p]];
		float *y = f->y + (size_t)p * f->npx * 3, *w = f->w + (size_t)p * f->npx * 3;

		for (int j = 0; j < f->ch; j++)
			for (int i = 0; i < f->cw; i++) {
				size_t o = ((size_t)j * f->cw + i) * 3;
				double sum[3] = { 0, 0, 0 };
				int clip[3] = { 0, 0, 0 };

				for (int v = 0; v < ds; v++) {
					const float *row = image_at(img, (f->x0 + i) * ds,
								    (f->y0 + j) * ds + v);

					for (int u = 0; u < ds; u++, row += img->channels)
						for (int c = 0; c < 3; c++) {
							float x = row[img->channels >= 3 ? c : 0];

							sum[c] += x;
							clip[c] |= !(x < clip_at);
						}
				}
				for (int c = 0; c < 3; c++) {
					double m = sum[c] * inv;

					y[o + c] = (float)m;
					w[o + c] = clip[c] || !isfinite(m) ? 0.0f :
						   (float)(1.0 / (f->vg * (m > 0 ? m : 0) + f->vf));
				}
			}
	}
}

/* The background of each frame: the mean over the window's outer band (outside the pearl
 * whatever its size within reason), clipped at 4 sigma of the noise to skip dust. */
static void estimate_background(struct fit *f)
{
	int band = 3;

	for (int p = 0; p < f->P; p++) {
		const float *y = f->y + (size_t)p * f->npx * 3;

		for (int c = 0; c < 3; c++) {
			double mean = 0, lim = INFINITY;

			for (int pass = 0; pass < 2; pass++) {
				double s = 0;
				long n = 0;

				for (int j = 0; j < f->ch; j++)
					for (int i = 0; i < f->cw; i++) {
						double v;

						if (i >= band && i < f->cw - band && j >= band &&
						    j < f->ch - band)
							continue;
						v = y[((size_t)j * f->cw + i) * 3 + c];
						if (fabs(v - mean) > lim)
							continue;
						s += v;
						n++;
					}
				mean = n ? s / n : 0;
				lim = 4 * sqrt(f->vg * fmax(mean, 0) + f->vf);
			}
			f->bg[p][c] = mean;
		}
	}
}

/* The outline's radius (crop pixels) and centre from the frames themselves: the outermost
 * radius about the start centre where the pixels stand out of the background by 3 sigma on
 * average over the patterns and channels, and the centroid of the pixels that stand out. The
 * station's measurement segments one frame at a fixed level, which cuts the limb of dark or
 * limb-darkened pearls; this only seeds the geometry fit. */
static void outline_from_frames(const struct fit *f, double c[2], double *r)
{
	int nb = (int)(0.5 * (f->cw < f->ch ? f->cw : f->ch)) + 1;
	double *sum = calloc((size_t)nb, sizeof(double)), sx = 0, sy = 0, sn = 0;
	long *cnt = calloc((size_t)nb, sizeof(long));
	double r_out = *r;

	if (!sum || !cnt) {
		free(sum);
		free(cnt);
		return;
	}
	for (int j = 0; j < f->ch; j++)
		for (int i = 0; i < f->cw; i++) {
			double dx = i + 0.5 - c[0], dy = j + 0.5 - c[1], s = 0;
			int b = (int)sqrt(dx * dx + dy * dy), n = 0;

			for (int p = 0; p < f->P; p++)
				for (int k = 0; k < 3; k++) {
					size_t o = ((size_t)p * f->npx + (size_t)j * f->cw + i) * 3 + k;
					double sd = sqrt(f->vg * fmax(f->bg[p][k], 0) + f->vf);

					s += fabs(f->y[o] - f->bg[p][k]) / sd;
					n++;
				}
			s /= n;
			if (s > 3) {
				sx += i + 0.5;
				sy += j + 0.5;
				sn++;
			}
			if (b < nb) {
				sum[b] += s;
				cnt[b]++;
			}
		}
	for (int b = nb - 1; b >= 0; b--)
		if (cnt[b] && sum[b] / cnt[b] > 3) {
			r_out = b + 0.5;
			break;
		}
	if (sn > 0 && r_out > 2) {
		c[0] = sx / sn;
		c[1] = sy / sn;
	}
	*r = r_out;
	free(sum);
	free(cnt);
}

/* ---- rendering the model ---------------------------------------------------------------- */

/* A sample's normal tilted by the grain estimate of its pixel: n + t, normalised. */
static void apply_tilt(const struct fit *f, int px, struct render_sample *s)
{
	const float *t = f->tilt + (size_t)px * 3;
	float n[3], len;

	if (t[0] == 0 && t[1] == 0 && t[2] == 0)
		return;
	for (int k = 0; k < 3; k++)
		n[k] = s->normal[k] + t[k];
	len = sqrtf(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
	for (int k = 0; k < 3; k++)
		s->normal[k] = n[k] / len;
}

/* Whether a and b are the same geometry, bit for bit. */
static int geom_same(const struct geom *a, const struct geom *b)
{
	return !memcmp(a->pos, b->pos, sizeof(a->pos)) &&
	       !memcmp(&a->diameter, &b->diameter, sizeof(a->diameter)) && a->shape == b->shape &&
	       !memcmp(&a->axis_ratio, &b->axis_ratio, sizeof(a->axis_ratio)) &&
	       !memcmp(a->orient, b->orient, sizeof(a->orient));
}

/* The sub-samples of the flagged pixels: their ds² full-resolution pixels as the renderer
 * samples them at full resolution (coverage and shading point), so that a flagged pixel's
 * model is the box average of what the frames' pixels saw: its coverage the mean of theirs,
 * its shading their coverage-weighted mean (shade_leds). */
static int fine_build(struct fit *f)
{
	int d2 = f->ds * f->ds, n = 0, hits = 0, cached, nk = 0;
	int (*px)[2];
	struct render_scene s;
	struct render_context *ctx;

	f->nfine = 0;
	f->static_gen++; /* the flagged samples' coverage */
	terms_free(f);
	if (f->ds < 2)
		return 0;
	for (int i = 0; i < f->ns; i++)
		if (f->fine_px[f->spx[i]])
			f->fine_smp[n++] = i;
	free(f->fine_sub);
	free(f->fine_cov);
	free(f->fine_covsum);
	free(f->fine_shade);
	free(f->fine_spec);
	f->fine_sub = malloc(sizeof(*f->fine_sub) * (size_t)(n ? n : 1) * d2);
	f->fine_cov = malloc(sizeof(float) * (size_t)(n ? n : 1) * d2);
	f->fine_covsum = malloc(sizeof(double) * (size_t)(n ? n : 1));
	f->fine_shade = malloc(sizeof(*f->fine_shade) * (size_t)(n ? n : 1) * d2);
	f->fine_spec = malloc(sizeof(*f->fine_spec) * (size_t)(n ? n : 1) * d2);
	px = malloc(sizeof(*px) * (size_t)(n ? n : 1) * d2);
	if (!f->fine_sub || !f->fine_cov || !f->fine_covsum || !f->fine_shade || !f->fine_spec ||
	    !px) {
		free(px);
		return -ENOMEM;
	}
	/* the pixels of the cached geometry (sample_geometry_in's) from the cache, sampled the
	 * first time they are flagged; others sampled here */
	cached = f->smp_g_ok && geom_same(&f->smp_g, &f->g);
	if (cached && !f->sub_cache) {
		f->sub_cache = malloc(sizeof(*f->sub_cache) * (size_t)f->npx * d2);
		f->sub_have = calloc((size_t)f->npx, 1);
		if (!f->sub_cache || !f->sub_have) {
			free(px);
			return -ENOMEM;
		}
	}
	for (int k = 0; k < n; k++) {
		const struct render_sample *sm = &f->smp[f->fine_smp[k]];

		if (cached && f->sub_have[f->spx[f->fine_smp[k]]])
			continue;
		for (int b = 0; b < f->ds; b++)
			for (int a = 0; a < f->ds; a++) {
				px[nk * d2 + b * f->ds + a][0] = sm->x * f->ds + a;
				px[nk * d2 + b * f->ds + a][1] = sm->y * f->ds + b;
			}
		nk++;
	}
	if (nk > 0) {
		/* the crop at full resolution (the samples do not depend on the lights: none
		 * prepared) */
		fit_scene(f, &f->g, RENDER_MASK(RENDER_DIFFUSE), &s);
		s.light_count = 0;
		s.camera.width = f->cw * f->ds;
		s.camera.height = f->ch * f->ds;
		s.camera.sensor_width_mm = f->cam.pitch_mm * s.camera.width;
		s.camera.principal_offset_px[0] =
			f->cam.pp[0] - f->x0 * f->ds - 0.5 * s.camera.width;
		s.camera.principal_offset_px[1] =
			f->cam.pp[1] - f->y0 * f->ds - 0.5 * s.camera.height;
		hits = render_prepare(&s, &ctx);
		if (!hits) {
			hits = render_samples_pixels(ctx, nk * d2, (const int (*)[2])px,
						     f->fine_sub);
			render_context_free(ctx);
		}
	}
	free(px);
	if (hits < 0)
		return hits;
	if (cached) {
		/* the new ones (at the front of fine_sub, in order) into the cache, then every
		 * flagged pixel's from it */
		int j = 0;

		for (int k = 0; k < n; k++) {
			int p = f->spx[f->fine_smp[k]];

			if (f->sub_have[p])
				continue;
			memcpy(f->sub_cache + (size_t)p * d2, f->fine_sub + (size_t)j++ * d2,
			       sizeof(*f->sub_cache) * d2);
			f->sub_have[p] = 1;
		}
		for (int k = 0; k < n; k++)
			memcpy(f->fine_sub + (size_t)k * d2,
			       f->sub_cache + (size_t)f->spx[f->fine_smp[k]] * d2,
			       sizeof(*f->sub_cache) * d2);

	}
	f->nfine = n;
	for (int k = 0; k < n; k++) {
		double cov = 0;

		for (int q = 0; q < d2; q++) {
			cov += f->fine_sub[k * d2 + q].coverage;
			f->fine_cov[k * d2 + q] = f->fine_sub[k * d2 + q].coverage;
			if (f->fine_sub[k * d2 + q].coverage > 0)
				apply_tilt(f, f->spx[f->fine_smp[k]], &f->fine_sub[k * d2 + q]);
		}
		f->fine_covsum[k] = cov;
		f->smp[f->fine_smp[k]].coverage = (float)(cov / d2);
	}
	return 0;
}

/* Sample the geometry g: the covered pixels of the crop and the background-only residual of
 * the region's other pixels. */
static int sample_geometry_in(struct fit *f, const struct geom *g, const unsigned char *only);

static int sample_geometry(struct fit *f, const struct geom *g)
{
	return sample_geometry_in(f, g, NULL);
}

/* The covered pixels among those of `only` ([npx], row order), as render_samples finds
 * them. */
static int samples_only(struct fit *f, const struct render_context *ctx,
			const unsigned char *only)
{
	int n = 0, k = 0, (*px)[2];

	for (int i = 0; i < f->npx; i++)
		n += only[i] != 0;
	px = malloc(sizeof(*px) * (size_t)(n ? n : 1));
	f->smp = malloc(sizeof(*f->smp) * (size_t)(n ? n : 1));
	if (!px || !f->smp) {
		free(px);
		return -ENOMEM;
	}
	for (int i = 0; i < f->npx; i++)
		if (only[i]) {
			px[k][0] = i % f->cw;
			px[k++][1] = i / f->cw;
		}
	n = render_samples_pixels(ctx, n, (const int (*)[2])px, f->smp);
	free(px);
	if (n < 0)
		return n;
	f->ns = 0;
	for (int i = 0; i < k; i++)
		if (f->smp[i].coverage > 0)
			f->smp[f->ns++] = f->smp[i];
	return 0;
}

/* As sample_geometry, the pixels of `only` alone (NULL: all): for a chi-square over them
 * (band_chi2), which is then the same as over every sample. */
static int sample_geometry_in(struct fit *f, const struct geom *g, const unsigned char *only)
{
	struct render_scene s;
	struct render_context *ctx;
	int err;

	if (!only && f->smp_g_ok && geom_same(&f->smp_g, g)) {
		/* the geometry sampled last: its samples again */
		terms_drop(f);
		f->static_gen++; /* new samples (the tilt may have changed) */
		free(f->smp);
		f->ns = f->smp_g_n;
		f->smp = malloc(sizeof(*f->smp) * (size_t)(f->ns ? f->ns : 1));
		if (!f->smp) {
			f->ns = 0;
			return -ENOMEM;
		}
		memcpy(f->smp, f->smp_g_smp, sizeof(*f->smp) * (size_t)f->ns);
		ctx = NULL;
		goto sampled;
	}
	fit_scene(f, g, RENDER_MASK(RENDER_DIFFUSE), &s);
	s.light_count = 0; /* the samples do not depend on the lights: none prepared */
	err = render_prepare(&s, &ctx);
	if (err)
		return err;
	terms_drop(f);
	f->static_gen++; /* new samples */
	free(f->smp);
	f->smp = NULL;
	f->ns = 0;
	err = only ? samples_only(f, ctx, only) : render_samples(ctx, &f->smp, &f->ns);
	if (err) {
		render_context_free(ctx);
		return err;
	}
	if (!only) {
		/* kept for this geometry's next sampling; its sub-samples made anew */
		struct render_sample *c = realloc(f->smp_g_smp,
						  sizeof(*c) * (size_t)(f->ns ? f->ns : 1));

		f->smp_g_ok = 0;
		if (!c) {
			render_context_free(ctx);
			return -ENOMEM;
		}
		f->smp_g_smp = c;
		memcpy(c, f->smp, sizeof(*c) * (size_t)f->ns);
		f->smp_g_n = f->ns;
		f->smp_g = *g;
		f->smp_g_ok = 1;
		if (f->sub_have)
			memset(f->sub_have, 0, (size_t)f->npx);
	}
sampled:
	for (int i = 0; i < f->npx; i++)
		f->pix_smp[i] = -1;
	for (int i = 0; i < f->ns; i++) {
		int px = f->smp[i].y * f->cw + f->smp[i].x;

		f->spx[i] = px;
		f->pix_smp[px] = i;
		memcpy(f->ngeo + (size_t)i * 3, f->smp[i].normal, sizeof(float) * 3);
		apply_tilt(f, px, &f->smp[i]);
	}
	render_context_free(ctx);
	f->g = *g;
	/* the outline is always box-filtered (the limb's shading and the coverage are steep) */
	for (int i = 0; i < f->ns; i++)
		if (f->smp[i].coverage < 1)
			f->fine_px[f->spx[i]] = 1;
	err = fine_build(f);
	if (err)
		return err;
	f->chi2_bg = 0;
	f->nval_bg = 0;
	if (only) {
		/* a chi-square over `only` (band_chi2) has no background term: none until the
		 * geometry is sampled whole again */
		f->chi2_bg = NAN;
		return 0;
	}
	for (int px = 0; px < f->npx; px++) {
		if (!f->region[px] || f->pix_smp[px] >= 0)
			continue;
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c;
				double r = f->y[o] - f->bg[p][c];

				if (f->w[o] > 0) {
					f->chi2_bg += f->w[o] * r * r;
					f->nval_bg++;
				} else if (f->bg[p][c] < f->y[o]) {
					/* clipped where the model has background */
					double q = f->y[o] - f->bg[p][c];

					f->chi2_bg += q * q / (f->vg * f->y[o] + f->vf);
				}
			}
	}
	f->g = *g;
	return 0;
}

/* Put the shade of sample i into the asked component arrays (group g). */
static void shade_put(const struct fit *f, int g, int i, const float (*sh)[3], float *d,
		      float *it, float *hl, float *bl, float *mirror)
{
	size_t o = (size_t)g * f->npx * 3 + (size_t)i * 3;

	for (int c = 0; c < 3; c++) {
		if (d)
			d[o + c] = sh[RENDER_DIFFUSE][c];
		if (it)
			it[o + c] = sh[RENDER_INTERFERENCE][c];
		if (hl)
			hl[o + c] = sh[RENDER_HIGHLIGHT][c];
		if (bl)
			bl[o + c] = sh[RENDER_BLUR][c];
		if (mirror && g == 0)
			mirror[(size_t)i * 3 + c] = sh[RENDER_MIRROR][c];
	}
}

/* The coverage-weighted mean (fine_build) of d2 sub-samples' components in mask (0 else). */
static inline __attribute__((always_inline)) void
component_mean(const float *cv, const float (*sh)[RENDER_COMPONENT_COUNT][3], int d2,
	       double cov, unsigned mask, float mean[RENDER_COMPONENT_COUNT][3])
{
	memset(mean, 0, sizeof(float) * RENDER_COMPONENT_COUNT * 3);
	for (int j = 0; j < RENDER_TEXTURE; j++)
		for (int c = 0; c < 3 && (mask & RENDER_MASK(j)); c++) {
			double sum = 0;

			for (int q = 0; q < d2; q++)
				sum += cv[q] * sh[q][j][c];
			mean[j][c] = (float)(sum / cov);
		}
}

/* The static components of LED group g: the np plain samples shaded, and the flagged pixels'
 * coverage-weighted mean over their sub-samples (fine_build); copied to the asked arrays. */
static int shade_group(struct fit *f, const struct render_context *ctx, unsigned mask, int g,
		       int np, float *d, float *it, float *mirror)
{
	int d2 = f->ds * f->ds, err;

	err = render_shade_samples(ctx, f->plain_smp, np, f->gmask[g], f->shade);
	if (err)
		return err;
	for (int k = 0; k < np; k++)
		shade_put(f, g, f->plain_idx[k], (const float(*)[3])f->shade[k], d, it, NULL, NULL,
			  mirror);
	if (f->nfine <= 0)
		return 0;
	err = render_shade_samples(ctx, f->fine_sub, f->nfine * d2, f->gmask[g], f->fine_shade);
	for (int k = 0; k < f->nfine && !err; k++) {
		float mean[RENDER_COMPONENT_COUNT][3];
		const float *cv = f->fine_cov + (size_t)k * d2;
		double cov = f->fine_covsum[k];

		if (!(cov > 0))
			continue;
		/* the fit's downsample 2 with its 4 sub-samples unrolled */
		if (d2 == 4)
			component_mean(cv, f->fine_shade + (size_t)k * d2, 4, cov, mask, mean);
		else
			component_mean(cv, f->fine_shade + (size_t)k * d2, d2, cov, mask, mean);
		shade_put(f, g, f->fine_smp[k], (const float(*)[3])mean, d, it, NULL, NULL, mirror);
	}
	return err;
}

/* Sample i's highlight and blur (sh[0], sh[1]) into group g's arrays (those asked). */
static void specular_put(const struct fit *f, int g, int i, const float sh[2][3], float *hl,
			 float *bl)
{
	size_t o = (size_t)g * f->npx * 3 + (size_t)i * 3;

	for (int c = 0; c < 3; c++) {
		if (hl)
			hl[o + c] = sh[0][c];
		if (bl)
			bl[o + c] = sh[1][c];
	}
}

/* The coverage-weighted mean (fine_build) of d2 sub-samples' highlight and blur. */
static inline __attribute__((always_inline)) void
specular_mean(const float *cv, const float (*sh)[2][3], int d2, double cov, float mean[2][3])
{
	for (int j = 0; j < 2; j++)
		for (int c = 0; c < 3; c++) {
			double sum = 0;

			for (int q = 0; q < d2; q++)
				sum += cv[q] * sh[q][j][c];
			mean[j][c] = (float)(sum / cov);
		}
}

/* As shade_group for the highlight and blur alone, from the samples' terms. */
static int shade_group_specular(struct fit *f, const struct render_context *ctx, int g, int np,
				float *hl, float *bl)
{
	int d2 = f->ds * f->ds, err;

	err = render_shade_specular_pair(ctx, f->terms[g][0], f->spec_shade);
	if (err)
		return err;
	for (int k = 0; k < np; k++)
		specular_put(f, g, f->plain_idx[k], (const float(*)[3])f->spec_shade[k], hl, bl);
	if (f->nfine <= 0)
		return 0;
	err = render_shade_specular_pair(ctx, f->terms[g][1], f->fine_spec);
	for (int k = 0; k < f->nfine && !err; k++) {
		float mean[2][3];
		const float *cv = f->fine_cov + (size_t)k * d2;
		const float(*sh)[2][3] = f->fine_spec + (size_t)k * d2;
		double cov = f->fine_covsum[k];

		if (!(cov > 0))
			continue;
		/* the fit's downsample 2 with its 4 sub-samples unrolled */
		if (d2 == 4)
			specular_mean(cv, sh, 4, cov, mean);
		else
			specular_mean(cv, sh, d2, cov, mean);
		specular_put(f, g, f->fine_smp[k], (const float(*)[3])mean, hl, bl);
	}
	return err;
}

/* Shade the samples with each LED group alone; copy the asked components per group. A
 * flagged pixel's model is the mean over its sub-samples, so its own sample is not shaded
 * (unless none of its sub-samples is covered). The highlight and blur alone (a new
 * roughness, blur or nacre entry) from the samples' terms (the same values). */
static int shade_leds(struct fit *f, const struct render_scene *s, float *d, float *it,
		      float *hl, float *bl, float *mirror)
{
	struct render_context *ctx;
	int err, d2 = f->ds * f->ds, np = 0;
	int specular = !(s->mask & ~(RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK(RENDER_BLUR)));

	if (f->ns > f->plain_cap) {
		free(f->plain_idx);
		free(f->plain_smp);
		f->plain_idx = malloc(sizeof(int) * (size_t)f->ns);
		f->plain_smp = malloc(sizeof(*f->plain_smp) * (size_t)f->ns);
		f->plain_cap = f->plain_idx && f->plain_smp ? f->ns : 0;
		if (!f->plain_cap)
			return -ENOMEM;
	}
	/* the samples shaded at their centre: mark the box-filtered ones */
	for (int i = 0; i < f->ns; i++)
		f->plain_idx[i] = 1;
	for (int k = 0; k < f->nfine; k++)
		if (f->fine_covsum[k] > 0)
			f->plain_idx[f->fine_smp[k]] = 0;
	/* (the samples themselves only for a render of their own or new terms) */
	for (int i = 0; i < f->ns; i++)
		if (f->plain_idx[i]) {
			f->plain_idx[np] = i;
			if (!specular || !f->terms_ok)
				f->plain_smp[np] = f->smp[i];
			np++;
		}
	if (specular && f->spec_ctx && f->spec_entry == f->entry) {
		err = render_context_respecular(f->spec_ctx, s);
	} else if (specular) {
		render_context_free(f->spec_ctx);
		f->spec_ctx = NULL;
		err = render_prepare(s, &f->spec_ctx);
		f->spec_entry = f->entry;
	} else {
		f->static_gen++; /* the static images */
		err = render_prepare(s, &ctx);
	}
	if (err) {
		terms_drop(f);
		return err;
	}
	if (specular)
		ctx = f->spec_ctx;
	if (specular && !f->terms_ok) {
		terms_free(f);
		for (int g = 0; g < f->G && !err; g++) {
			err = render_specular_terms(ctx, f->plain_smp, np, f->gmask[g],
						    &f->terms[g][0]);
			if (!err)
				err = render_specular_terms(ctx, f->fine_sub, f->nfine * d2,
							    f->gmask[g], &f->terms[g][1]);
		}
		f->terms_ok = !err;
	}
	for (int g = 0; g < f->G && !err; g++)
		err = specular ? shade_group_specular(f, ctx, g, np, hl, bl) :
				 shade_group(f, ctx, s->mask, g, np, d, it, mirror);
	if (!specular)
		render_context_free(ctx);
	return err;
}

/* The pattern sums of one component: out[p] = Σ_l d_pl comp[l]. */
static void combine(const struct fit *f, const float *comp, float *out)
{
	size_t n3 = (size_t)f->npx * 3, m = (size_t)f->ns * 3;

	for (int p = 0; p < f->P; p++) {
		float *o = out + (size_t)p * n3;
		int first = 1;

		for (int l = 0; l < f->G; l++) {
			const float *a = comp + (size_t)l * n3;
			float dr = (float)f->gdrive[p][l];

			if (dr == 0)
				continue;
			/* the first term onto 0 in the same pass (0 + d a, as after a memset) */
			for (size_t i = 0; i < m && first; i++)
				o[i] = 0.0f + dr * a[i];
			for (size_t i = 0; i < m && !first; i++)
				o[i] += dr * a[i];
			first = 0;
		}
		if (first)
			memset(o, 0, sizeof(float) * m);
	}
}

/* Flag the pixels whose box filter matters: where the model of some frame curves enough
 * within a pixel that its box average differs from its centre by FINE_NOISE_SHARE of the
 * noise —
 * f + h²/24 ∇²f for a box of side h, ∇²f by the 5-point Laplacian (h = 1 reduced pixel):
 * highlights, and the luminous body's rings where they crowd toward the limb — and their
 * neighbours. Then their sub-samples, and the components that do not depend on the
 * roughness anew (the caller renders the specular ones). */
static int render_static(struct fit *f);
static double model_value(const struct fit *f, int p, int px, int c, double *cols_out);

static int fine_flag(struct fit *f)
{
	unsigned char *flag;
	int err;

	if (f->ds < 2)
		return 0;
	flag = calloc((size_t)f->npx, 1);
	if (!flag)
		return -ENOMEM;
	for (int i = 0; i < f->ns; i++) {
		int px = f->spx[i], x = f->smp[i].x, y = f->smp[i].y, ok = 1;
		const int nb[4] = { px - 1, px + 1, px - f->cw, px + f->cw };

		if (!f->region[px])
			continue;
		if (f->smp[i].coverage < 1) {
			/* the outline: always (the limb's shading is steep) */
			flag[px] = 1;
			continue;
		}
		if (x < 1 || y < 1 || x >= f->cw - 1 || y >= f->ch - 1)
			continue;
		for (int k = 0; k < 4; k++)
			ok &= f->pix_smp[nb[k]] >= 0;
		if (!ok)
			continue;
		for (int p = 0; p < f->P && !flag[px]; p++)
			for (int c = 0; c < 3 && !flag[px]; c++) {
				double y0 = f->y[((size_t)p * f->npx + px) * 3 + c], sd, lap;

				lap = -4 * model_value(f, p, px, c, NULL);
				for (int k = 0; k < 4; k++)
					lap += model_value(f, p, nb[k], c, NULL);
				sd = sqrt(f->vg * fmax(y0, 0) + f->vf);
				if (fabs(lap / 24) > FINE_NOISE_SHARE * sd)
					flag[px] = 1;
			}
	}
	memset(f->fine_px, 0, (size_t)f->npx);
	for (int j = 0; j < f->ch; j++)
		for (int i = 0; i < f->cw; i++)
			if (flag[j * f->cw + i])
				for (int b = j - 1; b <= j + 1; b++)
					for (int a = i - 1; a <= i + 1; a++)
						if (a >= 0 && b >= 0 && a < f->cw && b < f->ch)
							f->fine_px[b * f->cw + a] = 1;
	free(flag);
	err = fine_build(f);
	return err ? err : render_static(f);
}

/* The components that do not depend on the roughness or blur: diffuse, mirror, interference
 * (white body, unit strengths). */
static int render_static(struct fit *f)
{
	struct render_scene s;
	int err;

	terms_free(f);
	fit_scene(f, &f->g, RENDER_MASK(RENDER_DIFFUSE) | RENDER_MASK(RENDER_INTERFERENCE) |
			    RENDER_MASK(RENDER_MIRROR), &s);
	for (int c = 0; c < 3; c++)
		s.pearl.body_rgb[c] = 1;
	s.pearl.diffuse_strength = 1;
	s.pearl.interference_strength = 1;
	err = shade_leds(f, &s, f->cd, f->ci, NULL, NULL, f->cm);
	if (err)
		return err;
	combine(f, f->cd, f->pd);
	combine(f, f->ci, f->pi);
	return 0;
}

/* The interference alone (a new bank entry). */
static int render_interference(struct fit *f)
{
	struct render_scene s;
	int err;

	fit_scene(f, &f->g, RENDER_MASK(RENDER_INTERFERENCE), &s);
	s.pearl.interference_strength = 1;
	err = shade_leds(f, &s, NULL, f->ci, NULL, NULL, NULL);
	if (!err)
		combine(f, f->ci, f->pi);
	return err;
}

/* The highlight alone (its tint is the nacre's; the blur does not depend on the nacre). */
static int render_highlight(struct fit *f)
{
	struct render_scene s;
	int err;

	fit_scene(f, &f->g, RENDER_MASK(RENDER_HIGHLIGHT), &s);
	f->spec_ok = 0;
	err = shade_leds(f, &s, NULL, NULL, f->chl, NULL, NULL);
	if (!err)
		combine(f, f->chl, f->phl);
	return err;
}

/* The state the specular images depend on besides the samples and the entry. */
static void spec_state(const struct fit *f, double at[5])
{
	at[0] = f->ln_m;
	at[1] = f->growth;
	for (int c = 0; c < 3; c++)
		at[2 + c] = f->body[c];
}

/* Whether the specular images are those of the current state. */
static int spec_current(const struct fit *f)
{
	double at[5];

	spec_state(f, at);
	return f->spec_ok && f->spec_at_entry == f->entry && !memcmp(at, f->spec_at, sizeof(at));
}

/* Highlight and blur at the current roughness, growth and body tint (unit blur strength). */
static int render_specular(struct fit *f)
{
	struct render_scene s;
	int err;

	fit_scene(f, &f->g, RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK(RENDER_BLUR), &s);
	for (int c = 0; c < 3; c++)
		s.pearl.body_rgb[c] = f->body[c];
	f->spec_ok = 0;
	err = shade_leds(f, &s, NULL, NULL, f->chl, f->cb, NULL);
	if (err)
		return err;
	combine(f, f->chl, f->phl);
	combine(f, f->cb, f->pb);
	spec_state(f, f->spec_at);
	f->spec_at_entry = f->entry;
	f->spec_ok = 1;
	return 0;
}

/* ---- the linear least squares ----------------------------------------------------------- */

/* Solve A x = b (n × n symmetric positive definite, row-major) by Cholesky on the index set
 * `free_` (others 0). Returns 0 or -1 (not positive definite). */
static int chol_solve_subset(const double *A, const double *b, int n, const int *free_,
			     double *x)
{
	double L[NPAR_MAX * NPAR_MAX], y[NPAR_MAX];
	int idx[NPAR_MAX], m = 0;

	for (int j = 0; j < n; j++) {
		x[j] = 0;
		if (free_[j])
			idx[m++] = j;
	}
	for (int i = 0; i < m; i++)
		for (int j = 0; j <= i; j++) {
			double s = A[idx[i] * n + idx[j]];

			for (int k = 0; k < j; k++)
				s -= L[i * NPAR_MAX + k] * L[j * NPAR_MAX + k];
			if (i == j) {
				if (!(s > 0))
					return -1;
				L[i * NPAR_MAX + i] = sqrt(s);
			} else {
				L[i * NPAR_MAX + j] = s / L[j * NPAR_MAX + j];
			}
		}
	for (int i = 0; i < m; i++) {
		double s = b[idx[i]];

		for (int k = 0; k < i; k++)
			s -= L[i * NPAR_MAX + k] * y[k];
		y[i] = s / L[i * NPAR_MAX + i];
	}
	for (int i = m - 1; i >= 0; i--) {
		double s = y[i];

		for (int k = i + 1; k < m; k++)
			s -= L[k * NPAR_MAX + i] * y[k];
		y[i] = s / L[i * NPAR_MAX + i];
	}
	for (int i = 0; i < m; i++)
		x[idx[i]] = y[i];
	return 0;
}

/* min ½ xᵀAx − bᵀx subject to x >= 0 (Lawson & Hanson's active set on the normal equations).
 * A column with no information (zero diagonal) stays at 0. */
static void nnls_normal(const double *A, const double *b, int n, double *x)
{
	int free_[NPAR_MAX];
	double xs[NPAR_MAX];

	for (int j = 0; j < n; j++) {
		free_[j] = A[j * n + j] > 0;
		x[j] = 0;
	}
	for (int iter = 0; iter < 4 * n + 4; iter++) {
		int worst = -1, add = -1;
		double gmax = 0;

		if (chol_solve_subset(A, b, n, free_, xs)) {
			/* degenerate: drop the free column with the smallest diagonal */
			int k = -1;

			for (int j = 0; j < n; j++)
				if (free_[j] && (k < 0 || A[j * n + j] < A[k * n + k]))
					k = j;
			if (k < 0)
				return;
			free_[k] = 0;
			continue;
		}
		for (int j = 0; j < n; j++)
			if (free_[j] && xs[j] < 0 && (worst < 0 || xs[j] < xs[worst]))
				worst = j;
		if (worst >= 0) {
			free_[worst] = 0;
			continue;
		}
		memcpy(x, xs, sizeof(double) * n);
		/* a fixed variable whose gradient wants it positive is freed */
		for (int j = 0; j < n; j++) {
			double g = b[j];

			if (free_[j] || !(A[j * n + j] > 0))
				continue;
			for (int k = 0; k < n; k++)
				g -= A[j * n + k] * x[k];
			if (g > gmax * (1 + 1e-12) && g > 1e-12 * fabs(b[j]) + 1e-300) {
				gmax = g;
				add = j;
			}
		}
		if (add < 0)
			return;
		free_[add] = 1;
	}
}

/* The columns of value (pattern p, sample i, channel c) for the linear parameters, and the
 * known part of (1): the mirror, the background, the highlight when it is not fitted. */
static inline void value_row(const struct fit *f, int p, int i, int c, double *cols,
			     double *offset)
{
	size_t o = ((size_t)p * f->npx + i) * 3 + c, oi = (size_t)i * 3 + c;
	double a = f->smp[i].coverage, fa = f->F[p] * a, bg = f->bg[p][c];

	cols[0] = cols[1] = cols[2] = 0;
	cols[c] = fa * f->pd[o]; /* component arrays: [pattern][sample][channel] */
	cols[3] = fa * f->pi[o];
	cols[4] = fa * f->pb[o];
	*offset = a * f->cm[oi] * bg + (1 - a) * bg;
	if (f->nlin > 5)
		cols[5] = fa * f->phl[o];
	else
		*offset += fa * f->phl[o];
}

/* The least squares' rows are kept by channel (a value's albedo column is its channel's;
 * the other two channels' are 0), each field an array of its own, 4 floats at a time: the
 * albedo column, interference, blur, highlight (when fitted), the target (frame less the
 * known part) and the weight (Huber's factor a block at a time: solve_linear). Every
 * channel's rows are padded to a multiple of 4 with rows of weight 0. */
enum { ROW_A, ROW_I, ROW_B, ROW_H, ROW_T, ROW_W, ROW_FIELDS };
#define ROW_BLOCK 64 /* rows summed in single precision before the double sums */

typedef float v4f __attribute__((vector_size(16)));

static inline v4f v4f_load(const float *p)
{
	v4f v;

	memcpy(&v, p, sizeof(v));
	return v;
}

static inline v4f v4f_set1(double x)
{
	float y = (float)x;

	return (v4f){ y, y, y, y };
}

static inline double v4f_sum(v4f v)
{
	return ((double)v[0] + v[1]) + ((double)v[2] + v[3]);
}

/* Huber's weights at x: w min(1, k / |z|), z the normalised residual (4 rows at a time),
 * of rows v0 .. v1 − 1 into we[0 .. v1 − v0 − 1]. */
static void rows_huber(const struct fit *f, float *const r[ROW_FIELDS], size_t v0, size_t v1,
		       int c, float *we)
{
	v4f xa = v4f_set1(f->x[c]), xi = v4f_set1(f->x[3]), xb = v4f_set1(f->x[4]);
	v4f xh = v4f_set1(f->nlin > 5 ? f->x[5] : 0), k = v4f_set1(HUBER_K);
	int hl = f->nlin > 5;

	for (size_t v = v0; v < v1; v += 4) {
		v4f w = v4f_load(r[ROW_W] + v), z, e;

		e = v4f_load(r[ROW_T] + v) - v4f_load(r[ROW_A] + v) * xa -
		    v4f_load(r[ROW_I] + v) * xi - v4f_load(r[ROW_B] + v) * xb;
		if (hl) /* else the column is 0, and e − 0 is e */
			e -= v4f_load(r[ROW_H] + v) * xh;
		z = e * e * w;
#if defined(__SSE__)
		z = (v4f)_mm_max_ps(_mm_sqrt_ps((__m128)z), (__m128)k);
#else
		for (int q = 0; q < 4; q++)
			z[q] = fmaxf(sqrtf(z[q]), HUBER_K);
#endif
		w = w * (k / z);
		memcpy(we + (v - v0), &w, sizeof(w));
	}
}

/* Huber's ρ in place over m squared normalised residuals z² (m even): z² within k, and
 * 2k|z| − k² beyond (Huber 1964). SSE2's square root is IEEE's, as sqrt() is: the same
 * values, two at a time and without sqrt()'s errno branch. */
static void huber_rho(double *z2, size_t m)
{
#if defined(__SSE2__)
	const __m128d k2 = _mm_set1_pd(HUBER_K * HUBER_K), k2x = _mm_set1_pd(2 * HUBER_K);

	for (size_t v = 0; v < m; v += 2) {
		__m128d z = _mm_loadu_pd(z2 + v);
		__m128d lin = _mm_sub_pd(_mm_mul_pd(k2x, _mm_sqrt_pd(z)), k2);
		__m128d beyond = _mm_cmpgt_pd(z, k2);

		_mm_storeu_pd(z2 + v, _mm_or_pd(_mm_and_pd(beyond, lin), _mm_andnot_pd(beyond, z)));
	}
#else
	for (size_t v = 0; v < m; v++) {
		double lin = 2 * HUBER_K * sqrt(z2[v]) - HUBER_K * HUBER_K;

		z2[v] = z2[v] > HUBER_K * HUBER_K ? lin : z2[v];
	}
#endif
}

/* Solve the linear parameters for the current images and set chi2 (and nval): the weighted
 * squares over the region's unclipped values, plus, for clipped ones, the squared shortfall
 * of the model below saturation (censored data). */
/* The rows' parts that the roughness, blur and body leave alone: the albedo and
 * interference columns, the weight, the target when the highlight is fitted (else the frame's
 * value and the known part, which the highlight joins: rows_specular), each row's index into
 * the pattern images and F_p α (as value_row); the clipped values listed for their own term.
 * Every channel's rows padded to a multiple of 4 with rows of weight 0. */
static void rows_static(struct fit *f, float *const rr[3][ROW_FIELDS])
{
	int hl = f->nlin > 5;
	size_t cap = f->rows_cap, nc[3] = { 0, 0, 0 }, ncl = 0;

	for (int p = 0; p < f->P; p++) {
		const float *y = f->y + (size_t)p * f->npx * 3, *w = f->w + (size_t)p * f->npx * 3;
		size_t op = (size_t)p * f->npx * 3; /* component arrays: [pattern][sample][channel] */
		const float *pd = f->pd + op, *pi = f->pi + op;

		for (int i = 0; i < f->ns; i++) {
			int px = f->spx[i];
			double a = f->smp[i].coverage, fa = f->F[p] * a;

			if (!f->region[px] || f->excl[px])
				continue;
			for (int c = 0; c < 3; c++) {
				size_t o = (size_t)i * 3 + c, v, r;
				double wt = w[(size_t)px * 3 + c], bg = f->bg[p][c];

				if (!(wt > 0)) {
					f->clipped[ncl++] = (struct clipped_value){ p, i, c };
					continue;
				}
				v = nc[c]++;
				r = (size_t)c * cap + v;
				rr[c][ROW_A][v] = (float)(fa * pd[o]);
				rr[c][ROW_I][v] = (float)(fa * pi[o]);
				rr[c][ROW_H][v] = 0.0f;
				rr[c][ROW_W][v] = (float)wt;
				f->row_o[r] = (int)(op + o);
				f->row_fa[r] = fa;
				f->row_off[r] = a * f->cm[o] * bg + (1 - a) * bg;
				f->row_y[r] = y[(size_t)px * 3 + c];
				if (hl)
					rr[c][ROW_T][v] = (float)(f->row_y[r] - f->row_off[r]);
			}
		}
	}
	f->rows_nv = nc[0] + nc[1] + nc[2];
	for (int c = 0; c < 3; c++) {
		f->rows_nreal[c] = nc[c];
		for (; nc[c] % 4; nc[c]++)
			for (int k = 0; k < ROW_FIELDS; k++)
				rr[c][k][nc[c]] = 0;
		f->rows_nc[c] = nc[c];
	}
	f->rows_ncl = ncl;
	f->rows_ok = 1;
	f->rows_gen = f->static_gen;
	f->rows_nlin = f->nlin;
}

/* The rows' parts that change with the roughness, blur and body: the blur column, and the
 * highlight's column (fitted) or the target (the highlight in the known part); of channel
 * c's rows v0 .. v1 − 1 (the real ones among them). */
static void rows_specular(struct fit *f, float *const rr[3][ROW_FIELDS], int c, size_t v0,
			  size_t v1)
{
	int hl = f->nlin > 5;
	size_t o0 = (size_t)c * f->rows_cap;
	const int *ro = f->row_o + o0;
	const double *fa = f->row_fa + o0, *off = f->row_off + o0;
	const float *y = f->row_y + o0;
	float *rb = rr[c][ROW_B], *rh = rr[c][ROW_H], *rt = rr[c][ROW_T];

	v1 = v1 < f->rows_nreal[c] ? v1 : f->rows_nreal[c];
	for (size_t v = v0; v < v1; v++) {
		rb[v] = (float)(fa[v] * f->pb[ro[v]]);
		if (hl)
			rh[v] = (float)(fa[v] * f->phl[ro[v]]);
		else
			rt[v] = (float)(y[v] - (off[v] + fa[v] * f->phl[ro[v]]));
	}
}

/* The rows' arrays for `need` rows a channel (solve_linear's, and rows_static's). */
static int rows_alloc(struct fit *f, size_t need)
{
	if (need <= f->rows_cap)
		return 0;
	free(f->rows);
	free(f->clipped);
	rows_static_free(f);
	f->rows = malloc(sizeof(float) * ROW_FIELDS * 3 * need);
	f->clipped = malloc(sizeof(*f->clipped) * 3 * need);
	f->row_o = malloc(sizeof(int) * 3 * need);
	f->row_fa = malloc(sizeof(double) * 3 * need);
	f->row_off = malloc(sizeof(double) * 3 * need);
	f->row_y = malloc(sizeof(float) * 3 * need);
	f->rows_cap = f->rows && f->clipped && f->row_o && f->row_fa && f->row_off && f->row_y ?
		      need : 0;
	return f->rows_cap ? 0 : -ENOMEM;
}

static void solve_linear(struct fit *f)
{
	int n = f->nlin, hl = n > 5;
	size_t need = (size_t)f->P * f->ns + 4, *nc = f->rows_nc, nv, ncl;
	double A[NLIN_MAX * NLIN_MAX], b[NLIN_MAX], chi2 = 0;
	float *rr[3][ROW_FIELDS];

	if (rows_alloc(f, need)) {
		f->err = -ENOMEM;
		f->chi2 = HUGE_VAL;
		return;
	}
	for (int c = 0; c < 3; c++)
		for (int k = 0; k < ROW_FIELDS; k++)
			rr[c][k] = f->rows + ((size_t)c * ROW_FIELDS + k) * f->rows_cap;
	/* the rows: the columns, the target (frame less the known part), the weight (as
	 * value_row); what the roughness, blur and body leave alone kept from the last solve
	 * unless it changed */
	if (!f->rows_ok || f->rows_gen != f->static_gen || f->rows_nlin != f->nlin)
		rows_static(f, rr);
	/* (with the solve, the first pass's blocks make their own, while they are in cache) */
	if (f->hold_x)
		for (int c = 0; c < 3; c++)
			rows_specular(f, rr, c, 0, nc[c]);
	nv = f->rows_nv;
	ncl = f->rows_ncl;
	/* weighted least squares; robust: iteratively reweighted with Huber's weights,
	 * min(1, k / |z|) for a normalised residual z (Huber 1964), k = HUBER_K */
	for (int iter = 0; iter < (f->hold_x ? 0 : f->robust ? 3 : 1); iter++) {
		/* per channel: its albedo against itself, interference, blur, highlight and the
		 * target; shared: the products of interference, blur and highlight */
		double saa[3] = { 0 }, sai[3] = { 0 }, sab[3] = { 0 }, sah[3] = { 0 }, sat[3] = { 0 };
		double sii = 0, sib = 0, sih = 0, sbb = 0, sbh = 0, shh = 0, sit = 0, sbt = 0, sht = 0;

		for (int c = 0; c < 3; c++) {
			const float *ra = rr[c][ROW_A], *ri = rr[c][ROW_I], *rb = rr[c][ROW_B];
			const float *rh = rr[c][ROW_H], *rt = rr[c][ROW_T];

			for (size_t v0 = 0; v0 < nc[c]; v0 += ROW_BLOCK) {
				size_t v1 = v0 + ROW_BLOCK < nc[c] ? v0 + ROW_BLOCK : nc[c];
				v4f caa = { 0 }, cai = { 0 }, cab = { 0 }, cat = { 0 }, cii = { 0 };
				v4f cib = { 0 }, cit = { 0 }, cbb = { 0 }, cbt = { 0 };
				float we[ROW_BLOCK];
				const float *rw = rr[c][ROW_W];
				size_t wo = 0; /* row v's weight at rw[v − wo] */

				/* the block's specular parts (first pass), or its Huber weights */
				if (iter == 0) {
					rows_specular(f, rr, c, v0, v1);
				} else {
					rows_huber(f, rr[c], v0, v1, c, we);
					rw = we;
					wo = v0;
				}

				for (size_t v = v0; v < v1; v += 4) {
					v4f a = v4f_load(ra + v), ii = v4f_load(ri + v);
					v4f bb = v4f_load(rb + v), t = v4f_load(rt + v);
					v4f wt = v4f_load(rw + (v - wo)), wa = wt * a, wi = wt * ii;
					v4f wb = wt * bb;

					caa += wa * a;
					cai += wa * ii;
					cab += wa * bb;
					cat += wa * t;
					cii += wi * ii;
					cib += wi * bb;
					cit += wi * t;
					cbb += wb * bb;
					cbt += wb * t;
				}
				saa[c] += v4f_sum(caa);
				sai[c] += v4f_sum(cai);
				sab[c] += v4f_sum(cab);
				sat[c] += v4f_sum(cat);
				sii += v4f_sum(cii);
				sib += v4f_sum(cib);
				sit += v4f_sum(cit);
				sbb += v4f_sum(cbb);
				sbt += v4f_sum(cbt);
				if (!hl)
					continue;
				{
					v4f cah = { 0 }, cih = { 0 }, cbh = { 0 }, chh = { 0 }, cht = { 0 };

					for (size_t v = v0; v < v1; v += 4) {
						v4f h = v4f_load(rh + v);
						v4f wh = v4f_load(rw + (v - wo)) * h;

						cah += wh * v4f_load(ra + v);
						cih += wh * v4f_load(ri + v);
						cbh += wh * v4f_load(rb + v);
						chh += wh * h;
						cht += wh * v4f_load(rt + v);
					}
					sah[c] += v4f_sum(cah);
					sih += v4f_sum(cih);
					sbh += v4f_sum(cbh);
					shh += v4f_sum(chh);
					sht += v4f_sum(cht);
				}
			}
		}
		memset(A, 0, sizeof(A));
		for (int c = 0; c < 3; c++) {
			A[c * n + c] = saa[c];
			A[c * n + 3] = A[3 * n + c] = sai[c];
			A[c * n + 4] = A[4 * n + c] = sab[c];
			b[c] = sat[c];
			if (hl)
				A[c * n + 5] = A[5 * n + c] = sah[c];
		}
		A[3 * n + 3] = sii;
		A[3 * n + 4] = A[4 * n + 3] = sib;
		A[4 * n + 4] = sbb;
		b[3] = sit;
		b[4] = sbt;
		if (hl) {
			A[3 * n + 5] = A[5 * n + 3] = sih;
			A[4 * n + 5] = A[5 * n + 4] = sbh;
			A[5 * n + 5] = shh;
			b[5] = sht;
		}
		nnls_normal(A, b, n, f->x);
		if (f->nlin == 5)
			f->x[5] = 1;
	}
	/* chi² (robust: Huber's ρ, z² within k and 2k|z| − k² beyond) */
	for (int c = 0; c < 3; c++) {
		const float *ra = rr[c][ROW_A], *ri = rr[c][ROW_I], *rb = rr[c][ROW_B];
		const float *rh = rr[c][ROW_H], *rt = rr[c][ROW_T], *rw = rr[c][ROW_W];
		double xa = f->x[c], xi = f->x[3], xb = f->x[4], xh = hl ? f->x[5] : 0;

		/* a block's terms apart (they vectorise), then summed in order */
		for (size_t v0 = 0; v0 < nc[c]; v0 += ROW_BLOCK) {
			size_t m = nc[c] - v0 < ROW_BLOCK ? nc[c] - v0 : ROW_BLOCK;
			double z2[ROW_BLOCK];

			/* (the highlight's column is 0 unless fitted, and e − 0 is e) */
			for (size_t v = 0; v < m && hl; v++) {
				size_t q = v0 + v;
				double e = rt[q] - ra[q] * xa - ri[q] * xi - rb[q] * xb - rh[q] * xh;

				z2[v] = e * e * rw[q];
			}
			for (size_t v = 0; v < m && !hl; v++) {
				size_t q = v0 + v;
				double e = rt[q] - ra[q] * xa - ri[q] * xi - rb[q] * xb;

				z2[v] = e * e * rw[q];
			}
			if (f->robust)
				huber_rho(z2, m);
			for (size_t v = 0; v < m; v++)
				chi2 += z2[v];
		}
	}
	/* clipped values: the model must reach their lower bound */
	for (size_t k = 0; k < ncl; k++) {
		int p = f->clipped[k].p, i = f->clipped[k].i, c = f->clipped[k].c;
		double cols[NLIN_MAX], off, m, lb = f->y[((size_t)p * f->npx + f->spx[i]) * 3 + c];

		value_row(f, p, i, c, cols, &off);
		m = off;
		for (int j = 0; j < n; j++)
			m += cols[j] * f->x[j];
		/* the mean of the readings, clipped ones at their clip, is a lower bound of the
		 * true value */
		if (m < lb)
			chi2 += (lb - m) * (lb - m) / (f->vg * lb + f->vf);
	}
	f->chi2 = chi2 + f->chi2_bg;
	f->nval = (long)nv + f->nval_bg;
	f->evals++;
}

/* ---- the nonlinear search --------------------------------------------------------------- */

/* The body tint the blur is rendered with (its colour deepens with depth, albedo^(i/N)):
 * the body is the diffuse albedo over the diffuse strength, which the images see only through
 * that tint, so it is parametrised as body = b × chroma, chroma the albedo's colour
 * (albedo / its largest channel, from the last solve) and b the body's brightness, searched
 * in the final polish; until then b = the largest albedo over BODY_DIFFUSE_GUESS. */
static void set_body(struct fit *f)
{
	for (int c = 0; c < 3; c++) {
		double b = f->body_max * f->chroma[c];

		f->body[c] = b < 0.02 ? 0.02 : b > 1 ? 1 : b;
	}
}

static void body_from_albedo(struct fit *f, int guess_brightness)
{
	double mx = fmax(f->x[0], fmax(f->x[1], f->x[2]));

	if (!(mx > 0))
		return;
	for (int c = 0; c < 3; c++)
		f->chroma[c] = f->x[c] / mx;
	if (guess_brightness)
		f->body_max = fmin(1, fmax(0.02, mx / BODY_DIFFUSE_GUESS));
	set_body(f);
}

/* chi² at (ln m, growth), geometry and entry as they are (the images rendered unless they are
 * this state's already). */
static double eval_specular(struct fit *f, double ln_m, double growth)
{
	int err;

	f->ln_m = ln_m;
	f->growth = growth;
	err = spec_current(f) ? 0 : render_specular(f);
	if (err) {
		f->err = err;
		return HUGE_VAL;
	}
	solve_linear(f);
	return isfinite(f->chi2) ? f->chi2 : HUGE_VAL;
}

/* The search runs on u = ln m and v = ln(m (1 + BLUR_MID growth)), the log width of the blur's
 * middle lobe: the highlight and the blur trade width against each other, so that (ln m,
 * growth) lie along a curved valley while (u, v) are nearly independent. */
#define BLUR_MID 2.5

static double growth_of_uv(double u, double v)
{
	double g = (exp(v - u) - 1) / BLUR_MID;

	return g < GROWTH_MIN ? GROWTH_MIN : g > GROWTH_MAX ? GROWTH_MAX : g;
}

/* The specular images and search_specular's best ones trade places. */
static void swap_best(struct fit *f)
{
	float **cur[4] = { &f->chl, &f->cb, &f->phl, &f->pb };

	for (int k = 0; k < 4; k++) {
		float *t = *cur[k];

		*cur[k] = f->best_img[k];
		f->best_img[k] = t;
	}
}

static double nlopt_specular(unsigned n, const double *x, double *grad, void *data)
{
	struct fit *f = data;

	double chi;

	(void)grad;
	if (n > 2) {
		f->body_max = exp(x[2]);
		set_body(f);
	}
	chi = eval_specular(f, x[0], growth_of_uv(x[0], x[1]));
	if (f->best_on && f->spec_ok && chi < f->best_chi) {
		/* keep this point's images (the current ones are then free to overwrite) */
		swap_best(f);
		f->best_ok = 1;
		f->best_chi = chi;
		memcpy(f->best_x, x, sizeof(double) * n);
		memcpy(f->best_at, f->spec_at, sizeof(f->best_at));
		f->spec_ok = 0;
	}
	return chi;
}

/* BOBYQA on (u, v) from (ln m0, growth0); leaves the state at the best point. */
static int search_specular(struct fit *f, double ln_m0, double growth0, int budget,
			   int with_body, double *best)
{
	double lb[3] = { LN_M_MIN, LN_M_MIN, log(0.02) };
	double ub[3] = { LN_M_MAX, LN_M_MAX + log(1 + BLUR_MID * GROWTH_MAX), 0 };
	double x[3] = { ln_m0, ln_m0 + log(1 + BLUR_MID * growth0), log(f->body_max) };
	double step[3] = { 0.2, 0.2, 0.4 }, minf = HUGE_VAL;
	int n = with_body ? 3 : 2, ret;
	nlopt_opt o = nlopt_create(NLOPT_LN_BOBYQA, (unsigned)n);

	if (!o)
		return -ENOMEM;
	x[2] = fmin(fmax(x[2], lb[2]), ub[2]);
	/* the box-filtered pixels of the start point, kept through the search */
	eval_specular(f, ln_m0, growth0);
	if (!f->err)
		f->err = fine_flag(f);
	if (f->err) {
		nlopt_destroy(o);
		return f->err;
	}
	nlopt_set_lower_bounds(o, lb);
	nlopt_set_upper_bounds(o, ub);
	nlopt_set_initial_step(o, step);
	nlopt_set_min_objective(o, nlopt_specular, f);
	nlopt_set_xtol_abs1(o, 4e-3);
	nlopt_set_ftol_abs(o, 0.5);
	nlopt_set_maxeval(o, budget);
	if (!f->best_img[0]) {
		size_t g = (size_t)f->L * f->npx * 3, p = (size_t)f->P * f->npx * 3;
		size_t sz[4] = { g, g, p, p };

		for (int k = 0; k < 4; k++)
			f->best_img[k] = malloc(sizeof(float) * sz[k]);
	}
	f->best_on = f->best_img[0] && f->best_img[1] && f->best_img[2] && f->best_img[3];
	f->best_ok = 0;
	f->best_chi = HUGE_VAL;
	ret = nlopt_optimize(o, x, &minf);
	nlopt_destroy(o);
	f->best_on = 0;
	if (f->err)
		return f->err;
	if (ret < 0 && ret != NLOPT_ROUNDOFF_LIMITED)
		return -EIO;
	if (f->best_ok && !memcmp(x, f->best_x, sizeof(double) * n)) {
		/* the optimum's images are the kept ones */
		swap_best(f);
		memcpy(f->spec_at, f->best_at, sizeof(f->spec_at));
		f->spec_at_entry = f->entry;
		f->spec_ok = 1;
	}
	/* leave the images at the optimum */
	if (with_body) {
		f->body_max = exp(x[2]);
		set_body(f);
	}
	*best = eval_specular(f, x[0], growth_of_uv(x[0], x[1]));
	return f->err;
}

/* chi² of the bank's entries at the current roughness and geometry; picks the best entry and
 * returns the parabola's vertex and curvature through it and its neighbours. */
/* The images of the best entry so far (the lowest of the smallest chi-square), so that
 * scan_bank need not render it again. */
struct bank_keep {
	float *buf;
	int entry;
	double chi;
};

static void bank_images(struct fit *f, float *buf, int save)
{
	size_t g = (size_t)f->G * f->npx * 3, p = (size_t)f->P * f->npx * 3;
	float *a[4] = { f->ci, f->chl, f->pi, f->phl };
	size_t n[4] = { g, g, p, p };

	if (!save) {
		f->spec_ok = 0;
		f->static_gen++; /* the interference images */
	}
	for (int k = 0; k < 4; k++) {
		if (save)
			memcpy(buf, a[k], sizeof(float) * n[k]);
		else
			memcpy(a[k], buf, sizeof(float) * n[k]);
		buf += n[k];
	}
}

static double chi2_texture(const struct fit *f);

static int bank_chi2(struct fit *f, int e, double *chi, struct bank_keep *keep)
{
	int err;

	f->entry = e;
	err = render_interference(f);
	if (!err)
		err = render_highlight(f);
	if (err)
		return err;
	solve_linear(f);
	*chi = f->bank_by_texture ? chi2_texture(f) : f->chi2;
	if (keep->buf && (keep->entry < 0 || *chi < keep->chi ||
			  (*chi == keep->chi && e < keep->entry))) {
		bank_images(f, keep->buf, 1);
		keep->entry = e;
		keep->chi = *chi;
	}
	return 0;
}

/* near < 0: every entry; else the entry `near` (the best of an earlier scan) and its
 * neighbours, widened while the best lies at an end of the entries scanned. */
static int scan_bank(struct fit *f, int near, double *t_nm, double *t_stderr)
{
	const struct nacre_bank *bk = f->bank;
	double chi[PEARL_FIT_MAX_BANK];
	int best, err, lo = 0, hi = bk->count - 1;
	struct bank_keep keep = { .entry = -1 };

	/* without the memory the best entry is rendered again */
	keep.buf = malloc(sizeof(float) * (size_t)(f->G + f->P) * 2 * f->npx * 3);
	if (near >= 0 && bk->count > 3) {
		lo = near - 1 < 0 ? 0 : near - 1 > bk->count - 3 ? bk->count - 3 : near - 1;
		hi = lo + 2;
	}
	for (int e = lo; e <= hi; e++) {
		err = bank_chi2(f, e, &chi[e], &keep);
		if (err)
			goto out;
	}
	for (;;) {
		int e;

		best = lo;
		for (e = lo; e <= hi; e++)
			if (chi[e] < chi[best])
				best = e;
		e = best == lo && lo > 0 ? --lo : best == hi && hi < bk->count - 1 ? ++hi : -1;
		if (e < 0)
			break;
		err = bank_chi2(f, e, &chi[e], &keep);
		if (err)
			goto out;
	}
	*t_nm = bk->aragonite_nm[best];
	*t_stderr = INFINITY;
	if (bk->count >= 3) {
		int e = best < 1 ? 1 : best > bk->count - 2 ? bk->count - 2 : best;
		double x0 = bk->aragonite_nm[e - 1], x1 = bk->aragonite_nm[e],
		       x2 = bk->aragonite_nm[e + 1], y0 = chi[e - 1], y1 = chi[e], y2 = chi[e + 1];
		/* the parabola through three points (Lagrange); curvature = 2 × its x² term */
		double d01 = (y1 - y0) / (x1 - x0), d12 = (y2 - y1) / (x2 - x1);
		double a = (d12 - d01) / (x2 - x0), bq = d01 - a * (x0 + x1);

		if (a > 0) {
			double v = -bq / (2 * a);

			if (e == best)
				*t_nm = fmin(fmax(v, x0), x2);
			*t_stderr = sqrt(2 / (2 * a));
		}
	} else if (bk->count == 2) {
		double dchi = fabs(chi[1] - chi[0]), dx = bk->aragonite_nm[1] - bk->aragonite_nm[0];

		/* the best entry is the other's distance away at Δχ² = dchi: σ ≈ dx / √dchi */
		*t_stderr = dchi > 0 ? dx / sqrt(dchi) : INFINITY;
	}
	f->entry = best;
	if (keep.entry == best) {
		bank_images(f, keep.buf, 0);
		err = 0;
	} else {
		err = render_interference(f);
		if (!err)
			err = render_highlight(f);
	}
	if (!err)
		solve_linear(f);
out:
	free(keep.buf);
	return err;
}

/* The geometry at offset (u, v) mm along the camera's right and up from base, diameter d. */
static void geom_at(const struct fit *f, const struct geom *base, double u, double v, double d,
		    struct geom *g)
{
	*g = *base;
	for (int k = 0; k < 3; k++)
		g->pos[k] = base->pos[k] + u * f->cam.right[k] + v * f->cam.up[k];
	g->diameter = d;
}

/* chi² with every image rendered anew for geometry g (the linear parameters solved). */
static double eval_geometry(struct fit *f, const struct geom *g)
{
	int err = sample_geometry(f, g);

	if (!err)
		err = render_static(f);
	if (!err)
		err = render_specular(f);
	if (err) {
		f->err = err;
		return HUGE_VAL;
	}
	solve_linear(f);
	return f->chi2;
}

/* The outline is fitted on a band of pixels about it with the linear parameters held: the
 * edge carries the geometry, the interior the shading, so the roughness and the size cannot
 * trade. */
struct geom_search {
	struct fit *f;
	struct geom base;
	unsigned char *band;        /* [npx] */
};

/* Mark the region's pixels within `reach` (Chebyshev) of the outline of the current samples. */
static void band_mark(const struct fit *f, int reach, unsigned char *band)
{
	memset(band, 0, (size_t)f->npx);
	for (int j = 0; j < f->ch; j++)
		for (int i = 0; i < f->cw; i++) {
			int px = j * f->cw + i, s = f->pix_smp[px], edge;

			edge = s >= 0 && f->smp[s].coverage < 1;
			if (!edge && i > 0 && i < f->cw - 1 && j > 0 && j < f->ch - 1) {
				const int nb[4] = { px - 1, px + 1, px - f->cw, px + f->cw };

				for (int k = 0; k < 4; k++)
					edge |= (f->pix_smp[nb[k]] >= 0) != (s >= 0);
			}
			if (!edge)
				continue;
			for (int b = j - reach; b <= j + reach; b++)
				for (int a = i - reach; a <= i + reach; a++)
					if (a >= 0 && a < f->cw && b >= 0 && b < f->ch &&
					    f->region[b * f->cw + a])
						band[b * f->cw + a] = 1;
		}
}

/* chi² over the band for geometry g, the linear parameters and (ln m, growth) as they are. */
static double band_chi2(struct geom_search *gs, const struct geom *g)
{
	struct fit *f = gs->f;
	int err = sample_geometry_in(f, g, gs->band);
	double chi2 = 0;

	if (!err)
		err = render_static(f);
	if (!err)
		err = render_specular(f);
	if (err) {
		f->err = err;
		return HUGE_VAL;
	}
	for (int px = 0; px < f->npx; px++) {
		if (!gs->band[px])
			continue;
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c;
				double m = model_value(f, p, px, c, NULL), r = f->y[o] - m;

				if (f->w[o] > 0)
					chi2 += f->w[o] * r * r;
				else if (m < f->y[o])
					chi2 += r * r / (f->vg * f->y[o] + f->vf);
			}
	}
	f->evals++;
	return chi2;
}

static double nlopt_geometry(unsigned n, const double *x, double *grad, void *data)
{
	struct geom_search *gs = data;
	struct geom g;

	(void)n;
	(void)grad;
	geom_at(gs->f, &gs->base, x[0], x[1], x[2], &g);
	return band_chi2(gs, &g);
}

/* BOBYQA on the centre (in the seat plane) and the diameter over the outline's band; then
 * every image is rendered at the result and the linear parameters solved again. */
static int search_geometry(struct fit *f, int budget, double *best)
{
	struct geom_search gs = { .f = f, .base = f->g };
	double d0 = f->g.diameter, mpp = f->mm_per_px_r;
	double lb[3] = { -3 * mpp, -3 * mpp, d0 - 6 * mpp };
	double ub[3] = { 3 * mpp, 3 * mpp, d0 + 6 * mpp };
	double x[3] = { 0, 0, d0 }, step[3] = { 0.5 * mpp, 0.5 * mpp, mpp }, minf = HUGE_VAL;
	nlopt_opt o;
	struct geom g;
	int ret;

	gs.band = malloc((size_t)f->npx);
	o = nlopt_create(NLOPT_LN_BOBYQA, 3);
	if (!gs.band || !o) {
		ret = -ENOMEM;
		goto out;
	}
	if (f->nlin == 5)
		f->x[5] = 1;
	band_mark(f, 3, gs.band);
	nlopt_set_lower_bounds(o, lb);
	nlopt_set_upper_bounds(o, ub);
	nlopt_set_initial_step(o, step);
	nlopt_set_min_objective(o, nlopt_geometry, &gs);
	nlopt_set_xtol_abs1(o, 0.01 * mpp);
	nlopt_set_maxeval(o, budget);
	ret = nlopt_optimize(o, x, &minf);
	if (f->err) {
		ret = f->err;
		goto out;
	}
	if (ret < 0 && ret != NLOPT_ROUNDOFF_LIMITED) {
		ret = -EIO;
		goto out;
	}
	geom_at(f, &gs.base, x[0], x[1], x[2], &g);
	*best = eval_geometry(f, &g);
	ret = f->err;
out:
	if (o)
		nlopt_destroy(o);
	free(gs.band);
	return ret;
}

/* The unit vector from a point (rig frame, mm) to the camera. */
static void view_dir(const struct fit *f, const double pos_mm[3], double v[3])
{
	for (int k = 0; k < 3; k++)
		v[k] = f->cam.pos[k] - pos_mm[k];
	normalize3(v);
}

/* COBYLA from x within [lb, ub] (first steps `step`, to xtol, at most budget evaluations of
 * fn); *minf its best. 0, -ENOMEM, -EIO (NLopt failed), or the fit's render error. */
static int cobyla(struct fit *f, unsigned n, double *x, const double *lb, const double *ub,
		  const double *step, double xtol, int budget, nlopt_func fn, void *data,
		  double *minf)
{
	nlopt_opt o = nlopt_create(NLOPT_LN_COBYLA, n);
	int ret;

	*minf = HUGE_VAL;
	if (!o)
		return -ENOMEM;
	nlopt_set_lower_bounds(o, lb);
	nlopt_set_upper_bounds(o, ub);
	nlopt_set_initial_step(o, step);
	nlopt_set_min_objective(o, fn, data);
	nlopt_set_xtol_abs1(o, xtol);
	nlopt_set_maxeval(o, budget);
	ret = nlopt_optimize(o, x, minf);
	nlopt_destroy(o);
	if (f->err)
		return f->err;
	return ret < 0 && ret != NLOPT_ROUNDOFF_LIMITED ? -EIO : 0;
}

/* The spheroid leaning lean_rad out of the image plane towards the camera, with the outline's
 * silhouette. Seen along v, a spheroid of equatorial radius r and ratio a whose axis makes θ
 * with the image plane has the half-extents r √(a² cos²θ + sin²θ) along the axis's projection
 * and r across it (orthographic), so the silhouette's ratio ρ holds at
 * a = √(ρ² − sin²θ) / cos θ and the equator's diameter is the outline's either way. False
 * where no spheroid with a in [LEAN_RATIO_MIN, LEAN_RATIO_MAX] has this silhouette. */
static bool geom_lean(const struct fit *f, const struct geom *base, double lean_rad,
		      struct geom *g)
{
	double s = sin(lean_rad), c = cos(lean_rad), rho = base->outline_ratio;
	double a2 = (rho * rho - s * s) / (c * c), view[3], u[3], d;

	if (!(a2 >= LEAN_RATIO_MIN * LEAN_RATIO_MIN && a2 <= LEAN_RATIO_MAX * LEAN_RATIO_MAX))
		return false;
	*g = *base;
	view_dir(f, base->pos, view);
	d = dot3(base->outline_axis, view);
	for (int k = 0; k < 3; k++)
		u[k] = base->outline_axis[k] - d * view[k];
	normalize3(u);
	for (int k = 0; k < 3; k++)
		u[k] = c * u[k] + s * view[k];
	g->axis_ratio = sqrt(a2);
	g->lean_rad = lean_rad;
	frame_from_axis(u, g->orient);
	return true;
}

/* The other spheroid of an elliptical silhouette: a prolate spheroid along the outline's major
 * axis and an oblate one whose axis is along its minor axis both draw it, the equator the
 * outline's minor or major extent (so the diameter scales by the outline's ratio). */
static void geom_other_spheroid(const struct fit *f, const struct geom *base, struct geom *g)
{
	double view[3], across[3], rho = base->outline_ratio;

	*g = *base;
	view_dir(f, base->pos, view);
	cross3(view, base->outline_axis, across);
	normalize3(across);
	memcpy(g->outline_axis, across, sizeof(across));
	g->outline_ratio = 1 / rho;
	g->shape = base->shape == RENDER_SHAPE_OVAL ? RENDER_SHAPE_BUTTON : RENDER_SHAPE_OVAL;
	/* oval → button: the equator was the minor extent d, now the major d·ρ (ρ > 1); button →
	 * oval: the major extent d, now the minor d·ρ (ρ < 1) */
	g->diameter = base->diameter * rho;
	g->lean_rad = 0;
	g->axis_ratio = g->outline_ratio;
	frame_from_axis(g->outline_axis, g->orient);
}

/* what the lean and end-on searches' objectives take */
struct shape_search {
	struct fit *f;
	struct geom base;
};

static double nlopt_lean(unsigned n, const double *x, double *grad, void *data)
{
	struct shape_search *ls = data;
	struct geom g;

	(void)n;
	(void)grad;
	if (!geom_lean(ls->f, &ls->base, x[0], &g))
		return HUGE_VAL;
	return eval_geometry(ls->f, &g);
}

static int refine_lean(struct fit *f, double chi_now, double *best);

/* A spheroid of ratio a (polar over equatorial) whose axis points at the camera, tilted off the
 * view by (tx, ty) along the image's right and up: its silhouette is the equator's circle
 * (exactly so end-on, ρ = √(a² sin²θ + cos²θ) at a tilt θ), so a round outline may hide an
 * oval or a button seen along its axis. a = 1 is the sphere. */
static void geom_end_on(const struct fit *f, const struct geom *base, double a, double tx,
			double ty, struct geom *g)
{
	double view[3], u[3], right[3], up[3], d;

	*g = *base;
	g->end_on = true;
	g->end_on_tilt[0] = tx;
	g->end_on_tilt[1] = ty;
	g->lean_rad = 0;
	g->axis_ratio = a;
	g->shape = a > 1 ? RENDER_SHAPE_OVAL : a < 1 ? RENDER_SHAPE_BUTTON : RENDER_SHAPE_SPHERE;
	view_dir(f, base->pos, view);
	d = dot3(f->cam.right, view);
	for (int k = 0; k < 3; k++)
		right[k] = f->cam.right[k] - d * view[k];
	normalize3(right);
	cross3(view, right, up);
	for (int k = 0; k < 3; k++)
		u[k] = view[k] + tx * right[k] + ty * up[k];
	normalize3(u);
	frame_from_axis(u, g->orient);
}

static double nlopt_end_on(unsigned n, const double *x, double *grad, void *data)
{
	struct shape_search *es = data;
	struct geom g;

	(void)n;
	(void)grad;
	geom_end_on(es->f, &es->base, exp(x[0]), x[1], x[2], &g);
	return eval_geometry(es->f, &g);
}

/* COBYLA on ln a and the axis's tilt off the view from x (budget evaluations, first steps
 * `step`); f->g and the images end at the best of it and chi_now's state (*chi). */
static int end_on_optimize(struct fit *f, const struct geom *base, double x[3],
			   const double step[3], int budget, double chi_now, double *chi)
{
	struct shape_search es = { .f = f, .base = *base };
	double lb[3] = { log(LEAN_RATIO_MIN), -END_ON_TILT_MAX, -END_ON_TILT_MAX };
	double ub[3] = { log(LEAN_RATIO_MAX), END_ON_TILT_MAX, END_ON_TILT_MAX };
	double x0[3] = { x[0], x[1], x[2] }, minf;
	struct geom g;
	int err = cobyla(f, 3, x, lb, ub, step, END_ON_XTOL, budget, nlopt_end_on, &es, &minf);

	if (err)
		return err;
	if (!(minf < chi_now))
		memcpy(x, x0, sizeof(x0));
	geom_end_on(f, base, exp(x[0]), x[1], x[2], &g);
	*chi = eval_geometry(f, &g);
	return f->err;
}

/* A round silhouette's spheroid seen along its axis (geom_end_on): the sphere's chi-square
 * against an oblate and a prolate one end-on; where either explains the frames better, COBYLA
 * on the ratio and the axis's tilt from the better. A sphere's frames keep the sphere. */
static int search_end_on(struct fit *f, double chi_sphere, double *best)
{
	const double probe[2] = { END_ON_PROBE_OBLATE, END_ON_PROBE_PROLATE };
	double x[3] = { 0, 0, 0 }, step[3] = { 0.1, 0.15, 0.15 }, chi_best = chi_sphere;
	struct geom base = f->g, g;
	bool spheroid = false;
	int err;

	*best = chi_sphere;
	if (f->g.shape != RENDER_SHAPE_SPHERE)
		return 0;
	for (int k = 0; k < 2; k++) {
		double chi;

		geom_end_on(f, &base, probe[k], 0, 0, &g);
		chi = eval_geometry(f, &g);
		if (f->err)
			return f->err;
		if (chi < chi_best) {
			chi_best = chi;
			x[0] = log(probe[k]);
			spheroid = true;
		}
	}
	if (!spheroid) {
		/* the sphere it is: its images again */
		*best = eval_geometry(f, &base);
		return f->err;
	}
	err = end_on_optimize(f, &base, x, step, END_ON_EVALUATIONS, chi_best, best);
	if (!err && !(*best < chi_sphere))
		*best = eval_geometry(f, &base);
	return err ? err : f->err;
}

/* The spheroid's lean out of the image plane, which the outline cannot tell (a silhouette of
 * ratio ρ is a spheroid of ratio ρ in the plane or a longer one leaning; ±θ alike; and an
 * oblate one as well as a prolate one, geom_other_spheroid) but the shading can: every image
 * is rendered at each lean of a LEAN_STEP_RAD grid both ways for both spheroids (the linear
 * parameters solved, the roughness held), then COBYLA refines the best within a step of it.
 * f->g and the images end at the best. A sphere has none. */
static int search_lean(struct fit *f, double *best)
{
	struct geom hyp[2], won, g;
	double chi_best = HUGE_VAL, lean_best = 0;
	int kmax = (int)floor(LEAN_MAX_RAD / LEAN_STEP_RAD + 1e-9);

	if (f->g.shape != RENDER_SHAPE_OVAL && f->g.shape != RENDER_SHAPE_BUTTON)
		return 0;
	hyp[0] = f->g;
	hyp[0].lean_rad = 0;
	geom_other_spheroid(f, &hyp[0], &hyp[1]);
	won = hyp[0];
	for (int h = 0; h < 2; h++)
		for (int k = -kmax; k <= kmax; k++) {
			double chi;

			if (!geom_lean(f, &hyp[h], k * LEAN_STEP_RAD, &g))
				continue;
			chi = eval_geometry(f, &g);
			if (f->err)
				return f->err;
			if (chi < chi_best) {
				chi_best = chi;
				lean_best = k * LEAN_STEP_RAD;
				won = hyp[h];
			}
		}
	if (!geom_lean(f, &won, lean_best, &g))
		return -EIO;
	f->g = g;
	return refine_lean(f, chi_best, best);
}

/* COBYLA on the lean within a grid step of the current one, the spheroid kept; f->g and the
 * images end at the best (chi_now: the chi-square at the current lean). */
static int refine_lean(struct fit *f, double chi_now, double *best)
{
	struct shape_search ls = { .f = f, .base = f->g };
	double x[1], lb[1], ub[1], step[1] = { 0.5 * LEAN_STEP_RAD }, minf;
	double lean_now = f->g.lean_rad;
	struct geom g;
	int err;

	if (f->g.end_on) {
		double xe[3] = { log(f->g.axis_ratio), f->g.end_on_tilt[0], f->g.end_on_tilt[1] };
		double se[3] = { 0.03, 0.05, 0.05 };

		return end_on_optimize(f, &f->g, xe, se, END_ON_EVALUATIONS / 2, chi_now, best);
	}
	if (f->g.shape != RENDER_SHAPE_OVAL && f->g.shape != RENDER_SHAPE_BUTTON)
		return 0;
	x[0] = lean_now;
	lb[0] = lean_now - LEAN_STEP_RAD;
	ub[0] = lean_now + LEAN_STEP_RAD;
	err = cobyla(f, 1, x, lb, ub, step, LEAN_XTOL_RAD, LEAN_REFINE_EVALUATIONS, nlopt_lean, &ls,
		     &minf);
	if (err)
		return err;
	if (!(minf < chi_now))
		x[0] = lean_now;
	if (!geom_lean(f, &ls.base, x[0], &g))
		return -EIO;
	*best = eval_geometry(f, &g);
	return f->err;
}

/* ---- the grain: the normal's tilt per pixel --------------------------------------------- */


/* The model of every sample's values, [p][ns][3], with the current images and x. */
static void model_samples(const struct fit *f, float *m)
{
	for (int p = 0; p < f->P; p++)
		for (int i = 0; i < f->ns; i++)
			for (int c = 0; c < 3; c++)
				m[((size_t)p * f->ns + i) * 3 + c] =
					(float)model_value(f, p, f->spx[i], c, NULL);
}

/* The tangent basis at normal n: e1 along the camera's right, e2 = n × e1. */
static void tangent_basis(const struct fit *f, const float n[3], double e1[3], double e2[3])
{
	double nd[3] = { n[0], n[1], n[2] }, r = dot3(f->cam.right, nd);

	for (int k = 0; k < 3; k++)
		e1[k] = f->cam.right[k] - r * nd[k];
	if (normalize3(e1)) {
		for (int k = 0; k < 3; k++)
			e1[k] = f->cam.up[k] - dot3(f->cam.up, nd) * nd[k];
		normalize3(e1);
	}
	cross3(nd, e1, e2);
}

/* Tilt every sample's normal (and its sub-samples') by eps along its basis vector a. */
static void tilt_samples(struct fit *f, int a, double eps)
{
	int d2 = f->ds * f->ds;

	for (int i = 0; i < f->ns; i++) {
		double e[2][3];
		struct render_sample *sm = &f->smp[i];

		tangent_basis(f, sm->normal, e[0], e[1]);
		for (int k = 0; k < 3; k++)
			sm->normal[k] += (float)(eps * e[a][k]);
		{
			float len = sqrtf(sm->normal[0] * sm->normal[0] + sm->normal[1] * sm->normal[1] +
					  sm->normal[2] * sm->normal[2]);

			for (int k = 0; k < 3; k++)
				sm->normal[k] /= len;
		}
	}
	for (int q = 0; q < f->nfine * d2; q++) {
		struct render_sample *sm = &f->fine_sub[q];
		double e[2][3];
		float len;

		if (!(sm->coverage > 0))
			continue;
		tangent_basis(f, sm->normal, e[0], e[1]);
		for (int k = 0; k < 3; k++)
			sm->normal[k] += (float)(eps * e[a][k]);
		len = sqrtf(sm->normal[0] * sm->normal[0] + sm->normal[1] * sm->normal[1] +
			    sm->normal[2] * sm->normal[2]);
		for (int k = 0; k < 3; k++)
			sm->normal[k] /= len;
	}
}

/* One Gauss–Newton step of the tilt field: per pixel, the tilt (two tangent components) that
 * best explains the residual of the frames through the model's response to a tilt of the
 * normal, J = ∂model/∂t by a forward difference of eps — linearised photometric stereo about
 * the fitted pearl, every light and component included — with a Gaussian prior of
 * TILT_PRIOR_RAD per axis. A tilt of the lobe's width is far from linear where the highlight
 * or blur is more than TILT_SPEC_SHARE of the model, so there a value's variance gains the
 * linearisation's error, taken as TILT_HIGHLIGHT_REL of its highlight and blur s:
 * σ² → σ² + (TILT_HIGHLIGHT_REL s)². Kept so (with_highlight), the highlight's own values pin
 * down the tilt of the highlight's pixels, where the other frames' diffuse shading sees it
 * poorly (under the shipped plan two of its three independent lights), and the steps converge
 * to a highlight the grain's tilt explains rather than broadens (docs/model.md: the κ the
 * truth implies 0.9 → 0.5 with TILT_STEPS 5; left out, the rest of the grain broadened the
 * lobe). Without with_highlight those values are left out: the first step's, which decides
 * whether the pearl has grain at all (fit_run) — a smooth pearl's highlight misfit would pass
 * for a tilt, and the later steps would take up its spots. The tilt goes into f->tilt;
 * *var_mean is the mean over the pixels of the step's variance per axis (the noise in the
 * estimate). */
#define TILT_PRIOR_RAD 0.15
#define TILT_EPS_RAD 0.01
#define TILT_MAX_RAD 0.35
#define TILT_SPEC_SHARE 0.15    /* values whose highlight and blur exceed this share: */
#define TILT_HIGHLIGHT_REL 0.3  /* their model error, relative to the highlight and blur */
#define TILT_STEPS 5            /* tilt steps, each followed by the roughness search */

/* A value's weight in the tilt step: 1 / σ², σ² raised by the linearisation's error where the
 * highlight and blur s are more than TILT_SPEC_SHARE of the model m (tilt_step). */
static double tilt_value_weight(double w, double spec, double m)
{
	if (!(spec > TILT_SPEC_SHARE * m))
		return w;
	return 1 / (1 / w + (TILT_HIGHLIGHT_REL * spec) * (TILT_HIGHLIGHT_REL * spec));
}

/* The samples again with f->tilt (apply_tilt), their images, and the linear solve. */
static int tilt_render(struct fit *f)
{
	int err = sample_geometry(f, &f->g);

	if (!err)
		err = render_static(f);
	if (!err)
		err = render_specular(f);
	if (!err)
		solve_linear(f);
	return err;
}

static int tilt_step(struct fit *f, bool with_highlight, double *var_mean, long *npix)
{
	size_t nv = (size_t)f->P * f->ns * 3;
	float *m0 = malloc(sizeof(float) * nv), *m1 = malloc(sizeof(float) * nv);
	float *m2 = malloc(sizeof(float) * nv), *step;
	double vsum = 0;
	long n = 0;
	int err = 0;

	step = calloc((size_t)f->npx * 4, sizeof(float));
	if (!m0 || !m1 || !m2 || !step) {
		err = -ENOMEM;
		goto out;
	}
	model_samples(f, m0);
	for (int a = 0; a < 2 && !err; a++) {
		tilt_samples(f, a, TILT_EPS_RAD);
		err = render_static(f);
		if (!err)
			err = render_specular(f);
		if (!err)
			model_samples(f, a ? m2 : m1);
		tilt_samples(f, a, -TILT_EPS_RAD);
	}
	if (err)
		goto out;
	for (int i = 0; i < f->ns; i++) {
		int px = f->spx[i], used = 0;
		double A[4], b[2] = { 0, 0 }, t[2], e[2][3], det;

		if (!f->region[px] || f->smp[i].coverage < 1)
			continue;
		A[0] = A[3] = 1 / (TILT_PRIOR_RAD * TILT_PRIOR_RAD);
		A[1] = A[2] = 0;
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c; /* frames: by pixel */
				size_t v = ((size_t)p * f->ns + i) * 3 + c;   /* m0..m2 */
				size_t q = ((size_t)p * f->npx + i) * 3 + c;  /* images: by sample */
				double w = f->w[o], r, j[2], spec;

				j[0] = (m1[v] - m0[v]) / TILT_EPS_RAD;
				j[1] = (m2[v] - m0[v]) / TILT_EPS_RAD;
				if (!(w > 0))
					continue;
				spec = f->F[p] * f->smp[i].coverage *
				       (f->phl[q] * f->x[5] + f->pb[q] * f->x[4]);
				if (!with_highlight && spec > TILT_SPEC_SHARE * m0[v])
					continue;
				w = tilt_value_weight(w, spec, m0[v]);
				r = f->y[o] - m0[v];
				for (int a = 0; a < 2; a++) {
					b[a] += w * j[a] * r;
					for (int k = 0; k < 2; k++)
						A[2 * a + k] += w * j[a] * j[k];
				}
				used++;
			}
		det = A[0] * A[3] - A[1] * A[2];
		if (used < 3 || !(det > 0))
			continue;
		t[0] = (A[3] * b[0] - A[1] * b[1]) / det;
		t[1] = (A[0] * b[1] - A[2] * b[0]) / det;
		if (!isfinite(t[0]) || !isfinite(t[1]))
			continue;
		vsum += 0.5 * (A[0] + A[3]) / det; /* half the trace of the inverse */
		n++;
		tangent_basis(f, f->smp[i].normal, e[0], e[1]);
		for (int k = 0; k < 3; k++)
			step[(size_t)px * 3 + k] = (float)(t[0] * e[0][k] + t[1] * e[1][k]);
		step[(size_t)f->npx * 3 + px] = 1;
	}
	/* the step smoothed by the binomial [1 2 1]² over the pixels that have one: the
	 * grain's features span several pixels (0.4 mm), the estimate's noise one; the
	 * smoothing divides the noise's variance by 4.2 per pixel */
	for (int j = 0; j < f->ch; j++)
		for (int i = 0; i < f->cw; i++) {
			int px = j * f->cw + i;
			double acc[3] = { 0, 0, 0 }, wsum = 0;

			if (!step[(size_t)f->npx * 3 + px])
				continue;
			for (int b = -1; b <= 1; b++)
				for (int a = -1; a <= 1; a++) {
					int x = i + a, y = j + b, q;
					double wk = (2 - abs(a)) * (2 - abs(b));

					if (x < 0 || y < 0 || x >= f->cw || y >= f->ch)
						continue;
					q = y * f->cw + x;
					if (!step[(size_t)f->npx * 3 + q])
						continue;
					for (int k = 0; k < 3; k++)
						acc[k] += wk * step[(size_t)q * 3 + k];
					wsum += wk;
				}
			for (int k = 0; k < 3; k++)
				f->tilt[(size_t)px * 3 + k] += (float)(acc[k] / wsum);
			/* no tilt beyond TILT_MAX_RAD: the grain's bump is gentle, and a larger
			 * step is the linearisation failing */
			{
				float *t = f->tilt + (size_t)px * 3;
				double len = sqrt((double)t[0] * t[0] + (double)t[1] * t[1] +
						  (double)t[2] * t[2]);

				if (!(len <= TILT_MAX_RAD))
					for (int k = 0; k < 3; k++)
						t[k] = isfinite(len) ? (float)(t[k] * TILT_MAX_RAD / len) : 0;
			}
		}
	*var_mean = n ? vsum / n / 4.2 : 0;
	*npix = n;
	err = tilt_render(f); /* the images with the new tilt */
out:
	free(m0);
	free(m1);
	free(m2);
	free(step);
	return err;
}

/* The rms tilt per axis over the pixels the estimate covers, less its noise. */
static double tilt_rms(const struct fit *f, double var_noise)
{
	double s = 0;
	long n = 0;

	for (int i = 0; i < f->ns; i++) {
		const float *t = f->tilt + (size_t)f->spx[i] * 3;

		if (t[0] == 0 && t[1] == 0 && t[2] == 0)
			continue;
		s += t[0] * t[0] + t[1] * t[1] + t[2] * t[2];
		n++;
	}
	if (!n)
		return 0;
	s = s / (2.0 * n) - var_noise;
	return s > 0 ? sqrt(s) : 0;
}

/* The tilt field split by scale: its part a quadratic in the image coordinates explains (per
 * component of the tilt, over the pixels with an estimate) — the signature of a shape the
 * model does not have, smooth over the whole pearl — and the rest, the grain's, whose
 * features (render.h grain_size_mm, 0.4 mm by default) are a few pixels across. Both as rms
 * per axis; the fine part less the estimate's noise var_noise. */
static void tilt_split(const struct fit *f, double var_noise, double *fine_rad, double *broad_rad)
{
	double A[36] = { 0 }, b[3][6] = { { 0 } }, coef[3][6], sxx = 0, sbb = 0, cx = 0, cy = 0;
	double cs = 0, rad;
	const int all[6] = { 0, 1, 2, 3, 4, 5 };
	long n = 0;

	*fine_rad = *broad_rad = 0;
	for (int i = 0; i < f->ns; i++) {
		double a = f->smp[i].coverage;

		cx += a * (f->spx[i] % f->cw);
		cy += a * (f->spx[i] / f->cw);
		cs += a;
	}
	if (!(cs > 0))
		return;
	cx /= cs;
	cy /= cs;
	rad = sqrt(cs / M_PI);
	for (int pass = 0; pass < 2; pass++) {
		for (int i = 0; i < f->ns; i++) {
			const float *t = f->tilt + (size_t)f->spx[i] * 3;
			double u = (f->spx[i] % f->cw - cx) / rad, v = (f->spx[i] / f->cw - cy) / rad;
			double phi[6] = { 1, u, v, u * u, u * v, v * v };

			if (t[0] == 0 && t[1] == 0 && t[2] == 0)
				continue;
			for (int k = 0; k < 3; k++) {
				if (pass == 0) {
					for (int a = 0; a < 6; a++)
						b[k][a] += phi[a] * t[k];
				} else {
					double lo = 0;

					for (int a = 0; a < 6; a++)
						lo += coef[k][a] * phi[a];
					sbb += lo * lo;
					sxx += (t[k] - lo) * (t[k] - lo);
				}
			}
			if (pass == 0) {
				for (int a = 0; a < 6; a++)
					for (int c = 0; c < 6; c++)
						A[a * 6 + c] += phi[a] * phi[c];
				n++;
			}
		}
		if (pass == 0) {
			if (n < 12)
				return;
			for (int k = 0; k < 3; k++)
				if (chol_solve_subset(A, b[k], 6, all, coef[k]))
					return;
		}
	}
	*broad_rad = sqrt(sbb / (2.0 * n));
	*fine_rad = sqrt(fmax(0, sxx / (2.0 * n) - var_noise));
}

/* ---- set-up from the input -------------------------------------------------------------- */

/* The start geometry from the station's measurement: the centre's ray met with the seat
 * plane, the diameter, and for an elongated or flattened outline a spheroid in the image
 * plane. */
static void geom_from_measurement(const struct fit *f, const struct pearl_measurement *m,
				  double mm_per_px, struct geom *g)
{
	double phi = m->orientation_deg * M_PI / 180, major[3], minor[3];

	memset(g, 0, sizeof(*g));
	cam_unproject_seat(&f->cam, &f->camera, m->centre_px, g->pos);
	g->shape = RENDER_SHAPE_SPHERE;
	g->axis_ratio = 1;
	g->diameter = m->diameter_mm > 0 ? m->diameter_mm : m->diameter_px * mm_per_px;
	for (int k = 0; k < 3; k++) {
		/* image directions (x right, y down) in the rig frame */
		major[k] = cos(phi) * f->cam.right[k] - sin(phi) * f->cam.up[k];
		minor[k] = -sin(phi) * f->cam.right[k] - cos(phi) * f->cam.up[k];
	}
	if (m->minor_px > 0 && m->major_px > m->minor_px &&
	    (m->shape == SHAPE_OVAL || m->shape == SHAPE_DROP || m->shape == SHAPE_BUTTON ||
	     m->shape == SHAPE_NEAR_ROUND)) {
		double ratio = m->major_px / m->minor_px;

		if (m->shape == SHAPE_BUTTON) {
			/* oblate: the axis along the outline's minor axis, the equator its major */
			g->shape = RENDER_SHAPE_BUTTON;
			g->axis_ratio = 1 / ratio;
			g->diameter = m->major_px * mm_per_px;
			memcpy(g->outline_axis, minor, sizeof(minor));
		} else {
			g->shape = RENDER_SHAPE_OVAL;
			g->axis_ratio = ratio;
			g->diameter = m->minor_px * mm_per_px;
			memcpy(g->outline_axis, major, sizeof(major));
		}
		g->outline_ratio = g->axis_ratio;
		frame_from_axis(g->outline_axis, g->orient);
	} else {
		for (int k = 0; k < 3; k++)
			g->orient[k][k] = 1;
	}
}

/* The largest radius of the model's outline over its equator's radius. */
static double outline_reach(const struct geom *g)
{
	return g->shape == RENDER_SHAPE_OVAL ? g->axis_ratio : 1;
}

static int fit_setup(struct fit *f, const struct pearl_fit_input *in, struct geom *g0)
{
	const struct pearl_fit_rig *rig = f->rig;
	double dist, mm_per_px, cpx[2], depth, r_r, half, c[2], r_out, reach;
	int err;

	f->camera = rig->camera;
	f->camera.kind = RENDER_CAMERA_PINHOLE;
	err = cam_basis_init(&f->camera, &f->cam);
	if (err)
		return err;
	dist = 0;
	for (int k = 0; k < 3; k++)
		dist += (rig->camera.position_mm[k] - rig->camera.target_mm[k]) * f->cam.back[k];
	mm_per_px = f->cam.pitch_mm * dist / f->cam.focal_mm;
	if (in->mm_per_px > 0) {
		/* the calibration wins: the focal length that gives its scale at the seat */
		f->camera.focal_length_mm = f->cam.pitch_mm * dist / in->mm_per_px;
		f->cam.focal_mm = f->camera.focal_length_mm;
		mm_per_px = in->mm_per_px;
	}
	for (int p = 0; p < rig->pattern_count; p++) {
		int on = 0;

		for (int k = 0; k < rig->led_count; k++)
			on |= rig->drive[p][k] > 0;
		if (on)
			f->pat[f->P++] = p;
	}
	for (int k = 0; k < rig->led_count; k++) {
		int on = 0;

		for (int q = 0; q < f->P; q++)
			on |= rig->drive[f->pat[q]][k] > 0;
		if (on)
			f->led[f->L++] = k;
	}
	for (int q = 0; q < f->P; q++) {
		f->F[q] = rig->frame_per_radiance[f->pat[q]];
		for (int l = 0; l < f->L; l++)
			f->drive[q][l] = rig->drive[f->pat[q]][f->led[l]];
	}
	for (int l = 0; l < f->L; l++) {
		int g = 0;

		for (; g < f->G; g++) {
			int l0 = 0, same = 1;

			while (!(f->gmask[g] & (1u << l0)))
				l0++;

			for (int q = 0; q < f->P; q++)
				same &= f->drive[q][l0] == f->drive[q][l];
			if (same)
				break;
		}
		if (g == f->G) {
			f->gmask[f->G++] = 0;
			for (int q = 0; q < f->P; q++)
				f->gdrive[q][g] = f->drive[q][l];
		}
		f->gmask[g] |= 1u << l;
	}
	f->ds = f->opt->downsample;
	f->wr = rig->camera.width / f->ds;
	f->hr = rig->camera.height / f->ds;
	f->pitch_r = f->cam.pitch_mm * f->ds;
	f->mm_per_px_r = mm_per_px * f->ds;
	f->vg = rig->noise_gain / (f->ds * f->ds);
	f->vf = rig->noise_floor / (f->ds * f->ds);
	f->sat = rig->saturation_level;

	geom_from_measurement(f, &in->measurement, mm_per_px, g0);
	cam_project(&f->cam, g0->pos, cpx, &depth);
	reach = outline_reach(g0);
	r_r = 0.5 * g0->diameter * reach / f->mm_per_px_r;
	half = 2.4 * r_r + 12; /* room for the outline of a pearl the measurement cut short */
	f->cw = (int)ceil(2 * half);
	f->ch = f->cw;
	if (f->cw > f->wr)
		f->cw = f->wr;
	if (f->ch > f->hr)
		f->ch = f->hr;
	f->x0 = (int)floor(cpx[0] / f->ds - 0.5 * f->cw);
	f->y0 = (int)floor(cpx[1] / f->ds - 0.5 * f->ch);
	f->x0 = f->x0 < 0 ? 0 : f->x0 > f->wr - f->cw ? f->wr - f->cw : f->x0;
	f->y0 = f->y0 < 0 ? 0 : f->y0 > f->hr - f->ch ? f->hr - f->ch : f->y0;
	f->npx = f->cw * f->ch;
	err = alloc_arrays(f);
	if (err)
		return err;
	reduce_frames(f, in);
	estimate_background(f);

	/* the outline's own estimate seeds the centre and the size */
	c[0] = cpx[0] / f->ds - f->x0;
	c[1] = cpx[1] / f->ds - f->y0;
	r_out = r_r;
	outline_from_frames(f, c, &r_out);
	/* taken when it lies within the window with room for the background band */
	if (r_out > 0.5 * r_r && r_out < 0.5 * (f->cw < f->ch ? f->cw : f->ch) - 4) {
		double full[2] = { (c[0] + f->x0) * f->ds, (c[1] + f->y0) * f->ds };

		cam_unproject_seat(&f->cam, &f->camera, full, g0->pos);
		if (r_out > r_r) {
			g0->diameter *= r_out / r_r;
			r_r = r_out;
		}
	} else {
		c[0] = cpx[0] / f->ds - f->x0;
		c[1] = cpx[1] / f->ds - f->y0;
	}
	f->region_r = 1.04 * r_r + REGION_MARGIN_PX;
	/* the window shrinks to the region's box: every later pass is over it */
	{
		int bx0 = (int)floor(c[0] - f->region_r - 1), bx1 = (int)ceil(c[0] + f->region_r + 1);
		int by0 = (int)floor(c[1] - f->region_r - 1), by1 = (int)ceil(c[1] + f->region_r + 1);
		int ow = f->cw, old_ch = f->ch, nw, nh;
		float *oy = f->y, *ow_ = f->w;

		bx0 = bx0 < 0 ? 0 : bx0;
		by0 = by0 < 0 ? 0 : by0;
		bx1 = bx1 > f->cw ? f->cw : bx1;
		by1 = by1 > f->ch ? f->ch : by1;
		nw = bx1 - bx0;
		nh = by1 - by0;
		f->y = NULL;
		f->w = NULL;
		fit_free_arrays(f);
		f->x0 += bx0;
		f->y0 += by0;
		f->cw = nw;
		f->ch = nh;
		f->npx = nw * nh;
		c[0] -= bx0;
		c[1] -= by0;
		err = alloc_arrays(f);
		if (!err)
			for (int p = 0; p < f->P; p++)
				for (int j = 0; j < nh; j++)
					for (int i = 0; i < nw; i++)
						for (int k = 0; k < 3; k++) {
							size_t o = (((size_t)p * nh + j) * nw + i) * 3 + k;
							size_t q = (((size_t)p * old_ch + (j + by0)) * ow +
								    (i + bx0)) * 3 + k;

							f->y[o] = oy[q];
							f->w[o] = ow_[q];
						}
		free(oy);
		free(ow_);
		if (err)
			return err;
	}
	f->region_c[0] = c[0];
	f->region_c[1] = c[1];
	for (int j = 0; j < f->ch; j++)
		for (int i = 0; i < f->cw; i++) {
			double dx = i + 0.5 - c[0], dy = j + 0.5 - c[1];

			f->region[j * f->cw + i] = dx * dx + dy * dy <= f->region_r * f->region_r;
		}
	return 0;
}

/* ---- uncertainties ---------------------------------------------------------------------- */

/* The model at every region value (index list vi: p, px, c packed), with the current images
 * and linear parameters. */
struct value_index {
	int n;
	int *p, *px, *c;
};

static int value_index_build(const struct fit *f, struct value_index *vi)
{
	int n = 0;

	for (int p = 0; p < f->P; p++)
		for (int px = 0; px < f->npx; px++)
			if (f->region[px])
				for (int c = 0; c < 3; c++)
					n += f->w[((size_t)p * f->npx + px) * 3 + c] > 0;
	vi->p = malloc(sizeof(int) * (size_t)(n ? n : 1));
	vi->px = malloc(sizeof(int) * (size_t)(n ? n : 1));
	vi->c = malloc(sizeof(int) * (size_t)(n ? n : 1));
	if (!vi->p || !vi->px || !vi->c)
		return -ENOMEM;
	vi->n = 0;
	for (int p = 0; p < f->P; p++)
		for (int px = 0; px < f->npx; px++)
			if (f->region[px])
				for (int c = 0; c < 3; c++)
					if (f->w[((size_t)p * f->npx + px) * 3 + c] > 0) {
						vi->p[vi->n] = p;
						vi->px[vi->n] = px;
						vi->c[vi->n] = c;
						vi->n++;
					}
	return 0;
}

static void value_index_free(struct value_index *vi)
{
	free(vi->p);
	free(vi->px);
	free(vi->c);
}

static double model_value(const struct fit *f, int p, int px, int c, double *cols_out)
{
	int i = f->pix_smp[px];
	double off, m, local[NLIN_MAX], *cols = cols_out ? cols_out : local;

	if (i < 0) {
		memset(cols, 0, sizeof(double) * NLIN_MAX);
		return f->bg[p][c];
	}
	if (!cols_out) {
		/* the same sum without the other channels' albedo terms: 0 × x ≥ 0 adds +0 */
		size_t o = ((size_t)p * f->npx + i) * 3 + c;
		double a = f->smp[i].coverage, fa = f->F[p] * a, bg = f->bg[p][c];

		m = a * f->cm[(size_t)i * 3 + c] * bg + (1 - a) * bg;
		if (f->nlin <= 5)
			m += fa * f->phl[o];
		m += fa * f->pd[o] * f->x[c];
		m += fa * f->pi[o] * f->x[3];
		m += fa * f->pb[o] * f->x[4];
		if (f->nlin > 5)
			m += fa * f->phl[o] * f->x[5];
		return m;
	}
	value_row(f, p, i, c, cols, &off);
	m = off;
	for (int j = 0; j < f->nlin; j++)
		m += cols[j] * f->x[j];
	return m;
}

/* Render the state (ln m, growth, geometry g) without solving the linear parameters. */
static int render_state(struct fit *f, const struct geom *g, int geometry_changed)
{
	int err = 0;

	if (geometry_changed) {
		err = sample_geometry(f, g);
		if (!err)
			err = render_static(f);
	}
	if (!err)
		err = render_specular(f);
	return err;
}

/* Invert a symmetric positive definite n × n matrix in place (Cholesky). 0 or -1. */
static int spd_invert(double *a, int n)
{
	double L[NPAR_MAX * NPAR_MAX], inv[NPAR_MAX * NPAR_MAX];

	memset(L, 0, sizeof(L));
	for (int i = 0; i < n; i++)
		for (int j = 0; j <= i; j++) {
			double s = a[i * n + j];

			for (int k = 0; k < j; k++)
				s -= L[i * n + k] * L[j * n + k];
			if (i == j) {
				if (!(s > 0))
					return -1;
				L[i * n + i] = sqrt(s);
			} else {
				L[i * n + j] = s / L[j * n + j];
			}
		}
	/* columns of L⁻¹, then inv = L⁻ᵀ L⁻¹ */
	for (int col = 0; col < n; col++) {
		double y[NPAR_MAX];

		for (int i = 0; i < n; i++) {
			double s = i == col;

			for (int k = 0; k < i; k++)
				s -= L[i * n + k] * y[k];
			y[i] = s / L[i * n + i];
		}
		for (int i = n - 1; i >= 0; i--) {
			double s = y[i];

			for (int k = i + 1; k < n; k++)
				s -= L[k * n + i] * y[k];
			y[i] = s / L[i * n + i];
		}
		for (int i = 0; i < n; i++)
			inv[i * n + col] = y[i];
	}
	memcpy(a, inv, sizeof(double) * n * n);
	return 0;
}

/* The covariance of (x_0..x_{nlin−1}, ln m, growth, u, v, D) from JᵀWJ at the optimum; the
 * nonlinear columns by central differences with the linear parameters held. A column with
 * no information gets an infinite variance. */
static int curvature(struct fit *f, double *cov, int *npar)
{
	const double h[NNL] = { 0.03, 0.08, 0.15 * f->mm_per_px_r, 0.15 * f->mm_per_px_r,
				0.3 * f->mm_per_px_r };
	struct value_index vi = { 0 };
	struct geom g0 = f->g;
	double ln_m0 = f->ln_m, gr0 = f->growth, A[NPAR_MAX * NPAR_MAX];
	int n = f->nlin + NNL, err, keep[NPAR_MAX], nk = 0;
	float *d = NULL;

	err = value_index_build(f, &vi);
	if (!err) {
		d = malloc(sizeof(float) * (size_t)(vi.n ? vi.n : 1) * NNL);
		if (!d)
			err = -ENOMEM;
	}
	for (int q = 0; q < NNL && !err; q++)
		for (int sgn = -1; sgn <= 1 && !err; sgn += 2) {
			struct geom g = g0;
			/* a one-sided difference where the step would leave the bounds (growth
			 * at 0, ln m at its ends): the lower point is then the optimum itself */
			double lo = q == 0 ? ln_m0 - h[0] < LN_M_MIN : q == 1 ? gr0 - h[1] < GROWTH_MIN : 0;
			double hi = q == 0 ? ln_m0 + h[0] > LN_M_MAX : q == 1 ? gr0 + h[1] > GROWTH_MAX : 0;
			double step = sgn < 0 ? (lo ? 0 : -h[q]) : (hi ? 0 : h[q]);
			double span = (lo ? 0 : h[q]) + (hi ? 0 : h[q]);

			f->ln_m = ln_m0 + (q == 0 ? step : 0);
			f->growth = gr0 + (q == 1 ? step : 0);
			if (q >= 2)
				geom_at(f, &g0, q == 2 ? step : 0, q == 3 ? step : 0,
					g0.diameter + (q == 4 ? step : 0), &g);
			err = render_state(f, &g, q >= 2);
			for (int v = 0; v < vi.n && !err; v++) {
				double m = model_value(f, vi.p[v], vi.px[v], vi.c[v], NULL);
				float *dv = &d[(size_t)v * NNL + q];

				*dv = sgn < 0 ? (float)m : (float)((m - *dv) / span);
			}
		}
	f->ln_m = ln_m0;
	f->growth = gr0;
	if (!err)
		err = render_state(f, &g0, 1);
	if (err) {
		value_index_free(&vi);
		free(d);
		return err;
	}
	memset(A, 0, sizeof(A));
	for (int v = 0; v < vi.n; v++) {
		double row[NPAR_MAX], wt = f->w[((size_t)vi.p[v] * f->npx + vi.px[v]) * 3 + vi.c[v]];

		model_value(f, vi.p[v], vi.px[v], vi.c[v], row);
		for (int q = 0; q < NNL; q++)
			row[f->nlin + q] = d[(size_t)v * NNL + q];
		for (int j = 0; j < n; j++)
			for (int k = 0; k <= j; k++)
				A[j * n + k] += wt * row[j] * row[k];
	}
	value_index_free(&vi);
	free(d);
	for (int j = 0; j < n; j++)
		for (int k = 0; k < j; k++)
			A[k * n + j] = A[j * n + k];
	/* invert over the columns that carry information */
	for (int j = 0; j < n; j++)
		if (A[j * n + j] > 0)
			keep[nk++] = j;
	{
		double S[NPAR_MAX * NPAR_MAX];

		for (int a = 0; a < nk; a++)
			for (int b = 0; b < nk; b++)
				S[a * nk + b] = A[keep[a] * n + keep[b]];
		for (int j = 0; j < n * n; j++)
			cov[j] = 0;
		for (int j = 0; j < n; j++)
			cov[j * n + j] = INFINITY;
		if (nk > 0 && !spd_invert(S, nk))
			for (int a = 0; a < nk; a++)
				for (int b = 0; b < nk; b++)
					cov[keep[a] * n + keep[b]] = S[a * nk + b];
	}
	*npar = n;
	return 0;
}

/* ---- checks on the frames --------------------------------------------------------------- */

/* The rms of frame − model over the fitted values (frame units, at the fit's resolution) and
 * the number of (frame, pixel) pairs with a fitted value. */
static void residual_rms(const struct fit *f, double *rms, int *pixels)
{
	double s = 0;
	long n = 0, px_n = 0;

	for (int p = 0; p < f->P; p++)
		for (int px = 0; px < f->npx; px++) {
			int used = 0;

			if (!f->region[px] || f->excl[px])
				continue;
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c;
				double r;

				if (!(f->w[o] > 0))
					continue;
				r = f->y[o] - model_value(f, p, px, c, NULL);
				s += r * r;
				n++;
				used = 1;
			}
			px_n += used;
		}
	*rms = n ? sqrt(s / n) : NAN;
	*pixels = (int)px_n;
}

/* The largest share, over the fitted frames, of the pearl's pixels (coverage > 1/2) with a
 * clipped channel. */
static double saturated_share(const struct fit *f)
{
	double worst = 0;

	for (int p = 0; p < f->P; p++) {
		long n = 0, clipped = 0;

		for (int i = 0; i < f->ns; i++) {
			const float *w = f->w + ((size_t)p * f->npx + f->spx[i]) * 3;

			if (f->smp[i].coverage < 0.5f)
				continue;
			n++;
			clipped += !(w[0] > 0) || !(w[1] > 0) || !(w[2] > 0);
		}
		if (n && (double)clipped / n > worst)
			worst = (double)clipped / n;
	}
	return worst;
}

/* Edge sharpness: the squared gradient (central differences) of the frames across the
 * outline — the pixels the silhouette crosses and their neighbours — less what the noise
 * adds (the variance of a central difference is the sum of its two values' variances), over
 * the same of the fitted model. 1 when the frames are as sharp as the model; defocus spreads
 * the edge and lowers it (a step spread over s pixels keeps its total rise and so loses
 * squared gradient as 1/s). */
static double sharpness_ratio(const struct fit *f)
{
	double data = 0, model = 0, noise = 0;

	for (int j = 1; j < f->ch - 1; j++)
		for (int i = 1; i < f->cw - 1; i++) {
			int px = j * f->cw + i, s = f->pix_smp[px], edge = 0;
			const int nb[4] = { px - 1, px + 1, px - f->cw, px + f->cw };

			if (!f->region[px])
				continue;
			if (s >= 0 && f->smp[s].coverage < 1)
				edge = 1;
			for (int k = 0; k < 4 && !edge; k++) {
				int t = f->pix_smp[nb[k]];

				edge = (t >= 0) != (s >= 0) || (t >= 0 && f->smp[t].coverage < 1);
			}
			if (!edge)
				continue;
			for (int p = 0; p < f->P; p++)
				for (int c = 0; c < 3; c++) {
					double dy[2], dm[2], var = 0;
					int ok = 1;

					for (int a = 0; a < 2 && ok; a++) {
						int lo = nb[2 * a], hi = nb[2 * a + 1];
						size_t ol = ((size_t)p * f->npx + lo) * 3 + c;
						size_t oh = ((size_t)p * f->npx + hi) * 3 + c;

						ok = f->w[ol] > 0 && f->w[oh] > 0 && f->region[lo] &&
						     f->region[hi];
						if (!ok)
							break;
						dy[a] = 0.5 * (f->y[oh] - f->y[ol]);
						dm[a] = 0.5 * (model_value(f, p, hi, c, NULL) -
							       model_value(f, p, lo, c, NULL));
						var += 0.25 * (1 / f->w[ol] + 1 / f->w[oh]);
					}
					if (!ok)
						continue;
					data += dy[0] * dy[0] + dy[1] * dy[1];
					model += dm[0] * dm[0] + dm[1] * dm[1];
					noise += var;
				}
		}
	return model > 0 ? (data - noise) / model : 1;
}

/* ---- the grain's texture in the residual ----------------------------------------------- */

/* The grain strength (render.h's grain_strength, the bump's tilt scale) from the rms tilt per
 * axis: the renderer tilts the normal by grain_strength × the tangential gradient of its
 * value noise (∂n/∂q, q the noise coordinate), whose rms per axis c is a property of the
 * noise alone: √(E|∇n|² / 3), sampled here at 4096 points of a fixed lattice. The per-pixel
 * estimate at 1/downsample resolution averages the tilt over a pixel (and is smoothed over
 * 3 × 3): measured on the sim's pearls it recovers the true rms tilt to about 10 % (see
 * tests/core/test_pearl_fit.c), so grain_strength = σ_t / c. */
static struct {
	pthread_once_t once;
	double value_rms, gradient_rms;
} noise_stats = { PTHREAD_ONCE_INIT, 0, 0 };

/* The noise's rms value and rms gradient per axis: properties of the noise alone, sampled
 * once (every fit takes them). */
static void noise_stats_init(void)
{
	struct render_noise nz;
	struct rng r;
	double s = 0, v = 0;

	render_noise_init(&nz, 12345, 2);
	rng_stream(&r, 54321, 0);
	for (int i = 0; i < 4096; i++) {
		float q[3], g[3], n;

		for (int k = 0; k < 3; k++)
			q[k] = (float)(256 * rng_uniform(&r));
		n = render_noise_eval(&nz, q, g);
		v += (double)n * n;
		s += (double)g[0] * g[0] + (double)g[1] * g[1] + (double)g[2] * g[2];
	}
	noise_stats.value_rms = sqrt(v / 4096);
	noise_stats.gradient_rms = sqrt(s / 4096 / 3);
}

static double noise_gradient_rms(void)
{
	pthread_once(&noise_stats.once, noise_stats_init);
	return noise_stats.gradient_rms;
}

static double noise_value_rms(void)
{
	pthread_once(&noise_stats.once, noise_stats_init);
	return noise_stats.value_rms;
}

/* The model's response to the grain's tilt the estimate leaves unknown: of rms k σ_t per
 * axis, k = TILT_ERROR_SHARE where the pixel has a tilt estimate (measured: the per-pixel
 * estimate misses the true tilt by about half its rms) and 1 where it has none (the
 * outline's partly covered pixels, pixels with too few diffuse values). Taken by sigma
 * points at ±σ_t along both tangent axes (the unscented transform): for a model
 * f(t) ≈ f₀ + g t + ½ h t² and t ~ N(0, (kσ_t)²) per axis, a pixel's values vary along
 *
 *   l_a = k (f₊ − f₋) / 2   and   q_a = k² (f₊ + f₋ − 2 f₀) / √2       (a = 1, 2)
 *
 * with unit variance each (Var f = Σ_a l_a² + q_a²): the texture's covariance over the
 * pixel's frames and channels is Σ_a l_a l_aᵀ + q_a q_aᵀ, of rank 4. Unlike the linearised
 * |∂f/∂t|² this holds across a highlight narrower than the tilt. Four renders; the images
 * and normals are as they were on return. */
#define TILT_ERROR_SHARE 0.5
/* render_control_grain's sheen per grain strength (0.04 / 0.12): the grain control sets both */
#define SHEEN_PER_GRAIN_STRENGTH (1.0 / 3)

/* The grain's sheen (render.c: albedo grain_sheen (1 + n) / 2 added, n the grain's value
 * noise) varies the albedo by σ_a = grain_sheen × rms(n) / 2 about its mean, which the
 * fitted albedo takes; grain_sheen from the grain strength σ_t / c (noise_gradient_rms) as the grain
 * control sets them. A fifth direction per value, grey albedo times the diffuse shading:
 * d₅ = σ_a F α D. The noise's value and gradient at a point are uncorrelated, so it is
 * independent of the tilt's four. */
static void sheen_direction(struct fit *f, double sigma_t)
{
	double sigma_a = SHEEN_PER_GRAIN_STRENGTH * (sigma_t / noise_gradient_rms()) *
			 noise_value_rms() / 2;

	for (int i = 0; i < f->ns; i++)
		for (int p = 0; p < f->P; p++)
			for (int ch = 0; ch < 3; ch++) {
				size_t q = ((size_t)p * f->npx + i) * 3 + ch;

				f->tex_dir[q * TEX_DIRS + 4] =
					(float)(sigma_a * f->F[p] * f->smp[i].coverage * f->pd[q]);
			}
}

static int texture_directions(struct fit *f, double sigma_t)
{
	size_t nv = (size_t)f->P * f->ns * 3, nsub = (size_t)f->nfine * f->ds * f->ds;
	float *m0 = NULL, *mp = NULL, *mm = NULL, (*keep)[3] = NULL;
	int err = 0;

	memset(f->tex_dir, 0, sizeof(float) * (size_t)f->P * f->npx * 3 * TEX_DIRS);
	if (!(sigma_t > 0))
		return 0;
	m0 = malloc(sizeof(float) * nv);
	mp = malloc(sizeof(float) * nv);
	mm = malloc(sizeof(float) * nv);
	keep = malloc(sizeof(*keep) * ((size_t)f->ns + nsub));
	if (!m0 || !mp || !mm || !keep) {
		err = -ENOMEM;
		goto out;
	}
	for (int i = 0; i < f->ns; i++)
		memcpy(keep[i], f->smp[i].normal, sizeof(keep[i]));
	for (size_t q = 0; q < nsub; q++)
		memcpy(keep[f->ns + q], f->fine_sub[q].normal, sizeof(keep[0]));
	model_samples(f, m0);
	for (int a = 0; a < 2 && !err; a++) {
		for (int sgn = 0; sgn < 2 && !err; sgn++) {
			tilt_samples(f, a, sgn ? -sigma_t : sigma_t);
			err = render_static(f);
			if (!err)
				err = render_specular(f);
			if (!err)
				model_samples(f, sgn ? mm : mp);
			for (int i = 0; i < f->ns; i++)
				memcpy(f->smp[i].normal, keep[i], sizeof(keep[i]));
			for (size_t q = 0; q < nsub; q++)
				memcpy(f->fine_sub[q].normal, keep[f->ns + q], sizeof(keep[0]));
		}
		if (err)
			break;
		for (int i = 0; i < f->ns; i++) {
			const float *t = f->tilt + (size_t)f->spx[i] * 3;
			double k = t[0] != 0 || t[1] != 0 || t[2] != 0 ? TILT_ERROR_SHARE : 1;

			for (int p = 0; p < f->P; p++)
				for (int c = 0; c < 3; c++) {
					size_t v = ((size_t)p * f->ns + i) * 3 + c;
					float *d = f->tex_dir + (((size_t)p * f->npx + i) * 3 + c) * TEX_DIRS;

					d[a] = (float)(k * 0.5 * (mp[v] - mm[v]));
					d[2 + a] = (float)(k * k * (mp[v] + mm[v] - 2 * m0[v]) / M_SQRT2);
				}
		}
	}
	/* the images at the estimate again */
	if (!err)
		err = render_static(f);
	if (!err)
		err = render_specular(f);
	if (!err)
		sheen_direction(f, sigma_t);
out:
	free(m0);
	free(mp);
	free(mm);
	free(keep);
	return err;
}

/* chi² with the grain's unknown tilt allowed for: per pixel, the Mahalanobis distance of its
 * residuals r (every frame and channel not clipped) under the noise N plus the texture's
 * covariance D Dᵀ (texture_directions), by Woodbury
 *
 *   d² = rᵀ N⁻¹ r − bᵀ (I + Dᵀ N⁻¹ D)⁻¹ b,   b = Dᵀ N⁻¹ r
 *
 * so a residual the grain's tilt could make (a glint's shift, a ring's wobble) is forgiven
 * and one it could not (a colour the highlight does not have) is not. Robust: with n values
 * in the pixel, Huber's ρ (k = RESIDUAL_HUBER_K) of d²/n counts n times — a few pixels no
 * smooth model has (a spot the blemish search missed: tens of σ) count linearly, a misfit of
 * the whole pearl (colour, focus: a few σ everywhere) in full. */
static double chi2_texture(const struct fit *f)
{
	const int all[TEX_DIRS] = { 0, 1, 2, 3, 4 };
	double floor2 = f->opt->model_error_rel * f->opt->model_error_rel;
	double chi2 = f->chi2_bg;

	for (int i = 0; i < f->ns; i++) {
		int px = f->spx[i], n = 0;
		double rr = 0, b[TEX_DIRS] = { 0 }, M[TEX_DIRS * TEX_DIRS] = { 0 }, u[TEX_DIRS], d2, z2;

		if (!f->region[px] || f->excl[px])
			continue;
		for (int j = 0; j < TEX_DIRS; j++)
			M[j * TEX_DIRS + j] = 1;
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c;
				const float *d = f->tex_dir + (((size_t)p * f->npx + i) * 3 + c) * TEX_DIRS;
				double w = f->w[o], r, m;

				if (!(w > 0))
					continue;
				m = model_value(f, p, px, c, NULL);
				r = f->y[o] - m;
				w = 1 / (1 / w + floor2 * m * m);
				rr += w * r * r;
				for (int j = 0; j < TEX_DIRS; j++) {
					b[j] += w * d[j] * r;
					for (int k = 0; k < TEX_DIRS; k++)
						M[j * TEX_DIRS + k] += w * d[j] * d[k];
				}
				n++;
			}
		if (!n)
			continue;
		d2 = rr;
		if (!chol_solve_subset(M, b, TEX_DIRS, all, u))
			for (int j = 0; j < TEX_DIRS; j++)
				d2 -= b[j] * u[j];
		z2 = fmax(d2, 0) / n;
		chi2 += n * (z2 <= RESIDUAL_HUBER_K * RESIDUAL_HUBER_K ?
				     z2 :
				     2 * RESIDUAL_HUBER_K * sqrt(z2) - RESIDUAL_HUBER_K * RESIDUAL_HUBER_K);
	}
	return chi2;
}

/* One value's variance under the grain's texture: the diagonal of D Dᵀ (texture_directions),
 * q the value's index ([p][npx][3] by sample). */
static double texture_variance(const struct fit *f, size_t q)
{
	const float *d = f->tex_dir + q * TEX_DIRS;
	double v = 0;

	for (int j = 0; j < TEX_DIRS; j++)
		v += (double)d[j] * d[j];
	return v;
}

/* ---- blemishes -------------------------------------------------------------------------- */

/* The blemish zone (the part of the surface the estimator searches and the truth is counted
 * on): surface points whose outward normal is within zone_deg of the direction to the camera.
 * A spot is counted where its centre lies.
 *
 * A spot of coverage β dims every surface component by (1 − β) and adds β × grey albedo ×
 * irradiance/π (render.h), so with the model m of a value and D its white Lambert term the
 * residual is β t, t = BLEMISH_GREY F α D − (pearl part of m): one β for every frame and
 * channel. The grain leaves a residual far above the noise that no spot search may count:
 * its sheen (a grey albedo field with features of 0.4 mm, about five pixels), the error of
 * the per-pixel tilt estimate (largest where the shading is steep) and the highlight's
 * misfit (glints, a roughness or shape the model has not quite). So each candidate centre is
 * a weighted least squares over the (2 BLEMISH_WIN + 1)² pixels about it,
 *
 *   r_o(x) = β T(x) t_o(x) + c_o + c_o' dx + c_o'' dy + e,
 *
 * every value o (frame and channel) with a plane of its own (any smooth residual, whatever
 * its colour or frame, is not a spot), and T the spot's coverage as the renderer draws it (1
 * within 0.7 of the radius, a smoothstep to 0 at it, in the chord on the pearl's sphere),
 * averaged over each pixel's four full-resolution sub-pixels, from the pixels' surface
 * points: foreshortening and the sub-pixel position included, so a spot's β̂ is about 1. A
 * value's variance is the noise model's, plus the grain texture's (the diagonal of
 * chi2_texture's D Dᵀ: what the tilt the estimate leaves unknown does to it), plus (BLEMISH_SPEC_REL × its
 * highlight and blur)²; values the highlight and blur dominate (above BLEMISH_SPEC_MAX of
 * the model) are left out, as in tilt_step. A spot: the largest z = β̂ / σ(β̂) within
 * BLEMISH_SEP pixels (one count per spot; pixels outside the zone compete too, so a spot
 * centred just outside is not counted in the zone beside it), at a centre in the usable
 * zone, refined over a third of a pixel, with z
 * above BLEMISH_Z κ, β̂ within [BLEMISH_BETA_MIN, BLEMISH_BETA_MAX] (β is a coverage: grain
 * that happens to match the profile does so at any scale) and the spot's term explaining at
 * least BLEMISH_EXPLAINED of what is left under its profile once the planes are out (a spot
 * dims every frame alike; a glint does not). κ ≥ 1 scales the threshold to the residual's
 * real spread, what the variance model misses: 1.4826 × the median |z| over the zone's
 * centres (spots are few). The usable zone: centres with coverage 1 and at least half
 * their values, where a spot would clear the threshold (BLEMISH_Z κ σ(β̂) ≤ BLEMISH_SEEN);
 * its area is Σ pixel footprint / (n·v). Spots are counted on that area only, so the parts
 * of the zone where none could be seen (the highlight, a body whose albedo is the spot's
 * grey) do not bias the density. Dark spots on a light pearl and light spots on a dark one
 * alike. Measured (bench/bench_grade.c): a spot near the zone's rim (n·v ≈ 0.6) comes out
 * at β̂ ≈ 0.2–0.4 and is missed, as is one under a dark pearl's highlight. */
#define BLEMISH_GREY 0.35      /* render_scene_default's blemish_albedo, the sim's */
#define BLEMISH_RADIUS_MM 0.15 /* and its blemish_radius_mm (model_pearl's) */
#define BLEMISH_WIN 3
#define BLEMISH_Z 5.0
#define BLEMISH_BETA_MIN 0.5
#define BLEMISH_BETA_MAX 1.6
#define BLEMISH_SEEN 0.5
#define BLEMISH_EXPLAINED 0.5
#define BLEMISH_SPEC_MAX 0.5
#define BLEMISH_SPEC_REL 0.2
#define BLEMISH_SEP 3

/* The pixels: each one's surface point (from the pearl's centre, mm) and whether it has data;
 * per pixel and value t, r and the weight 1 / variance (0: no value). */
struct blemish_data {
	float *p;
	unsigned char *ok;
	float *tv, *rv, *wv;
	int nv;
};

/* The spot's coverage at squared chord ratio t (render.c's blemish_coverage). */
static double blemish_profile(double t)
{
	double u;

	if (t >= 1)
		return 0;
	if (t <= 0.49)
		return 1;
	u = (1 - t) / 0.51;
	return u * u * (3 - 2 * u);
}

/* The fit about centre pixel (cx, cy) shifted by (ox, oy) pixels: β̂, σ(β̂) and the share of
 * the residual's squares under the profile (the planes taken out) that the spot's term
 * explains; 0, or -1 where the window does not determine β. */
static int blemish_fit_at(const struct fit *f, const struct blemish_data *bd, int cx, int cy,
			  double ox, double oy, double *beta, double *sigma, double *explained)
{
	enum { W = 2 * BLEMISH_WIN + 1 };
	double Tw[W * W], J[2][3], pc[3], a2, sxx = 0, sxr = 0, srr = 0;
	int c = cy * f->cw + cx;

	/* the surface's Jacobian per pixel at the centre, by differences */
	for (int d = 0; d < 2; d++) {
		int lo = c, hi = c, span = 0;
		int xl = cx - (d == 0), yl = cy - (d == 1), xh = cx + (d == 0), yh = cy + (d == 1);

		if (xl >= 0 && yl >= 0 && bd->ok[yl * f->cw + xl]) {
			lo = yl * f->cw + xl;
			span++;
		}
		if (xh < f->cw && yh < f->ch && bd->ok[yh * f->cw + xh]) {
			hi = yh * f->cw + xh;
			span++;
		}
		if (!span)
			return -1;
		for (int k = 0; k < 3; k++)
			J[d][k] = (bd->p[3 * hi + k] - bd->p[3 * lo + k]) / span;
	}
	for (int k = 0; k < 3; k++)
		pc[k] = bd->p[3 * c + k] + ox * J[0][k] + oy * J[1][k];
	/* the spot's chord on the model's sphere, in mm: (a · 2 sin(α/2))², α = radius / a */
	{
		double ra = f->g.diameter / 2, ch = ra * 2 * sin(BLEMISH_RADIUS_MM / ra / 2);

		a2 = ch * ch;
	}
	/* the template: the coverage over each pixel's four sub-pixels (−1: no data) */
	for (int dy = -BLEMISH_WIN; dy <= BLEMISH_WIN; dy++)
		for (int dx = -BLEMISH_WIN; dx <= BLEMISH_WIN; dx++) {
			int xx = cx + dx, yy = cy + dy, q = yy * f->cw + xx;
			double T = 0;

			if (xx < 0 || yy < 0 || xx >= f->cw || yy >= f->ch || !bd->ok[q]) {
				Tw[(dy + BLEMISH_WIN) * W + dx + BLEMISH_WIN] = -1;
				continue;
			}
			for (int sy = -1; sy <= 1; sy += 2)
				for (int sx = -1; sx <= 1; sx += 2) {
					double d2 = 0;

					for (int k = 0; k < 3; k++) {
						double e = bd->p[3 * q + k] +
							   0.25 * (sx * J[0][k] + sy * J[1][k]) - pc[k];

						d2 += e * e;
					}
					T += 0.25 * blemish_profile(d2 / a2);
				}
			Tw[(dy + BLEMISH_WIN) * W + dx + BLEMISH_WIN] = T;
		}
	/* per value: X = T t and r regressed on (1, dx, dy); β from what is left of both */
	for (int o = 0; o < bd->nv; o++) {
		double G[9] = { 0 }, gx[3] = { 0 }, gr[3] = { 0 }, cxp[3] = { 0 }, crp[3] = { 0 };
		double xx = 0, xr = 0, xx_raw;
		int used = 0;

		for (int dy = -BLEMISH_WIN; dy <= BLEMISH_WIN; dy++)
			for (int dx = -BLEMISH_WIN; dx <= BLEMISH_WIN; dx++) {
				double T = Tw[(dy + BLEMISH_WIN) * W + dx + BLEMISH_WIN];
				double ph[3] = { 1, dx, dy }, w, X, r;
				size_t q;

				if (T < 0)
					continue;
				q = (size_t)((cy + dy) * f->cw + cx + dx) * bd->nv + o;
				w = bd->wv[q];
				if (!(w > 0))
					continue;
				X = T * bd->tv[q];
				r = bd->rv[q];
				for (int i = 0; i < 3; i++) {
					gx[i] += w * ph[i] * X;
					gr[i] += w * ph[i] * r;
					for (int j = 0; j < 3; j++)
						G[i * 3 + j] += w * ph[i] * ph[j];
				}
				xx += w * X * X;
				xr += w * X * r;
				used++;
			}
		/* a plane needs more than three pixels; values the highlight leaves on a few
		 * pixels in a line make G singular */
		if (used < 4 || !(G[0] > 0) || spd_invert(G, 3))
			continue;
		xx_raw = xx;
		for (int i = 0; i < 3; i++)
			for (int j = 0; j < 3; j++) {
				cxp[i] += G[i * 3 + j] * gx[j];
				crp[i] += G[i * 3 + j] * gr[j];
			}
		/* the projections' residuals: Σ w X̃ X̃ = Σ w X X − cxᵀ gx, Σ w X̃ r̃ likewise */
		for (int i = 0; i < 3; i++) {
			xx -= cxp[i] * gx[i];
			xr -= cxp[i] * gr[i];
		}
		/* what is left of Σ w X X lies in [0, Σ w X X]: outside it G⁻¹ is rounding's (a
		 * near-singular G that its Cholesky factor passed), and the value says nothing */
		if (!(xx >= 0 && xx <= xx_raw))
			continue;
		sxx += xx;
		sxr += xr;
		/* under the profile: the residual less its plane */
		for (int dy = -BLEMISH_WIN; dy <= BLEMISH_WIN; dy++)
			for (int dx = -BLEMISH_WIN; dx <= BLEMISH_WIN; dx++) {
				double T = Tw[(dy + BLEMISH_WIN) * W + dx + BLEMISH_WIN], w, r;
				size_t q;

				if (!(T > 0))
					continue;
				q = (size_t)((cy + dy) * f->cw + cx + dx) * bd->nv + o;
				w = bd->wv[q];
				if (!(w > 0))
					continue;
				r = bd->rv[q] - crp[0] - crp[1] * dx - crp[2] * dy;
				srr += w * r * r;
			}
	}
	if (!(sxx > 0))
		return -1;
	*beta = sxr / sxx;
	*sigma = 1 / sqrt(sxx);
	/* the spot's own χ² drop, β̂² / σ², against what is left under its profile */
	*explained = srr > 0 ? sxr * sxr / sxx / srr : 1;
	return isfinite(*beta) ? 0 : -1;
}

static int compare_float(const void *a, const void *b)
{
	float x = *(const float *)a, y = *(const float *)b;

	return (x > y) - (x < y);
}

/* A spot blemish_scan found: its centre pixel and surface point (from the pearl's centre,
 * mm). */
struct blemish_spot {
	int x, y;
	double pos_mm[3];
};

/* The search (above): spots with β̂ ≥ beta_min, up to max of them into spots (NULL: none
 * kept); with mark, their pixels leave the final chi-square. *count is every spot found. */
static int blemish_scan(struct fit *f, double zone_cos, double beta_min, double explained_min,
			int mark, struct blemish_spot *spots, int max, int *count, double *area_mm2)
{
	struct blemish_data bd = { NULL, NULL, NULL, NULL, NULL, f->P * 3 };
	float *z = malloc(sizeof(float) * (size_t)f->npx), *sg = malloc(sizeof(float) * (size_t)f->npx);
	float *az = malloc(sizeof(float) * (size_t)f->npx);
	unsigned char *zone = calloc((size_t)f->npx, 1);
	double area = 0, kappa = 1;
	int n = 0, nz = 0, err = 0;

	bd.p = calloc((size_t)f->npx * 3, sizeof(float));
	bd.ok = calloc((size_t)f->npx, 1);
	bd.tv = calloc((size_t)f->npx * bd.nv, sizeof(float));
	bd.rv = calloc((size_t)f->npx * bd.nv, sizeof(float));
	bd.wv = calloc((size_t)f->npx * bd.nv, sizeof(float));
	if (!z || !sg || !az || !zone || !bd.p || !bd.ok || !bd.tv || !bd.rv || !bd.wv) {
		err = -ENOMEM;
		goto out;
	}
	for (int i = 0; i < f->ns; i++) {
		int px = f->spx[i], good = 0;
		double d2 = 0, v[3], nv, stt = 0;
		const float *ng = f->ngeo + (size_t)i * 3;

		if (!f->region[px] || f->smp[i].coverage < 1)
			continue;
		for (int k = 0; k < 3; k++) {
			v[k] = f->cam.pos[k] - (f->g.pos[k] + f->smp[i].pos_mm[k]);
			d2 += v[k] * v[k];
			bd.p[3 * px + k] = f->smp[i].pos_mm[k];
		}
		nv = (ng[0] * v[0] + ng[1] * v[1] + ng[2] * v[2]) / sqrt(d2);
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c;
				size_t q = ((size_t)p * f->npx + i) * 3 + c;
				size_t u = (size_t)px * bd.nv + p * 3 + c;
				double m, t, spec, iv, bgpart = (1 - f->smp[i].coverage) * f->bg[p][c];

				if (!(f->w[o] > 0))
					continue;
				m = model_value(f, p, px, c, NULL);
				spec = f->F[p] * f->smp[i].coverage *
				       (f->phl[q] * f->x[5] + f->pb[q] * f->x[4]);
				if (spec > BLEMISH_SPEC_MAX * m)
					continue;
				t = BLEMISH_GREY * f->F[p] * f->smp[i].coverage * f->pd[q] - (m - bgpart);
				iv = 1 / (1 / f->w[o] + texture_variance(f, q) +
					  BLEMISH_SPEC_REL * BLEMISH_SPEC_REL * spec * spec);
				bd.tv[u] = (float)t;
				bd.rv[u] = (float)(f->y[o] - m);
				bd.wv[u] = (float)iv;
				stt += iv * t * t;
				good++;
			}
		bd.ok[px] = 2 * good >= 3 * f->P && stt > 0;
		if (bd.ok[px] && nv >= zone_cos) {
			double depth = sqrt(d2), side = f->pitch_r * depth / f->cam.focal_mm;

			zone[px] = 1;
			az[px] = (float)(side * side / nv); /* the pixel's footprint on the surface */
		}
	}
	/* every centre with data: z and σ (outside the zone too: a spot centred outside is a
	 * peak there, not in the zone next to it) */
	for (int px = 0; px < f->npx; px++) {
		double b, s, e;

		z[px] = NAN;
		if (!bd.ok[px])
			continue;
		if (blemish_fit_at(f, &bd, px % f->cw, px / f->cw, 0, 0, &b, &s, &e)) {
			zone[px] = 0;
			continue;
		}
		z[px] = (float)(b / s);
		sg[px] = (float)s;
		nz += zone[px];
	}
	/* κ: the spread of z over the zone, spots being few */
	if (nz > 20) {
		float *a = malloc(sizeof(float) * (size_t)nz);
		int k = 0;

		if (!a) {
			err = -ENOMEM;
			goto out;
		}
		for (int px = 0; px < f->npx; px++)
			if (zone[px])
				a[k++] = fabsf(z[px]);
		qsort(a, (size_t)k, sizeof(float), compare_float);
		kappa = fmax(1, 1.4826 * a[k / 2]);
		free(a);
	}
	for (int px = 0; px < f->npx; px++) {
		if (zone[px] && BLEMISH_Z * kappa * sg[px] <= BLEMISH_SEEN)
			area += az[px];
		else
			zone[px] = 0;
	}
	/* the spots: local maxima of z (over every pixel with data) in the usable zone that pass
	 * the tests */
	for (int y = 0; y < f->ch; y++)
		for (int x = 0; x < f->cw; x++) {
			int px = y * f->cw + x, peak = 1;
			double b = 0, s = 1, e = 0, best = -INFINITY;

			if (!zone[px] || !(z[px] >= 0.5 * BLEMISH_Z * kappa))
				continue;
			for (int dy = -BLEMISH_SEP; dy <= BLEMISH_SEP && peak; dy++)
				for (int dx = -BLEMISH_SEP; dx <= BLEMISH_SEP && peak; dx++) {
					int xx = x + dx, yy = y + dy, q;

					if ((!dx && !dy) || xx < 0 || yy < 0 || xx >= f->cw ||
					    yy >= f->ch)
						continue;
					q = yy * f->cw + xx;
					/* ties go to the first in raster order */
					if (z[q] > z[px] || (z[q] == z[px] && q < px))
						peak = 0;
				}
			if (!peak)
				continue;
			/* the centre within the pixel: the best of a 3 × 3 grid of shifts */
			for (int oy = -1; oy <= 1; oy++)
				for (int ox = -1; ox <= 1; ox++) {
					double bb, ss, ee;

					if (blemish_fit_at(f, &bd, x, y, ox / 3.0, oy / 3.0, &bb, &ss,
							   &ee) == 0 &&
					    bb / ss > best) {
						best = bb / ss;
						b = bb;
						s = ss;
						e = ee;
					}
				}
			if (!(b >= beta_min && b <= BLEMISH_BETA_MAX &&
			      e >= explained_min && b / s >= BLEMISH_Z * kappa))
				continue;
			if (spots && n < max) {
				spots[n].x = x;
				spots[n].y = y;
				for (int k = 0; k < 3; k++)
					spots[n].pos_mm[k] = bd.p[3 * px + k];
			}
			n++;
			if (!mark)
				continue;
			/* the spot's pixels leave the final chi-square: the smooth model has no
			 * spots */
			for (int dy = -2; dy <= 2; dy++)
				for (int dx = -2; dx <= 2; dx++) {
					int xx = x + dx, yy = y + dy;

					if (xx >= 0 && yy >= 0 && xx < f->cw && yy < f->ch &&
					    dx * dx + dy * dy <= 5)
						f->excl[yy * f->cw + xx] = 1;
				}
			f->static_gen++; /* solve_linear's rows leave them out */
		}
	*count = n;
	*area_mm2 = area;
out:
	free(bd.p);
	free(bd.ok);
	free(bd.tv);
	free(bd.rv);
	free(bd.wv);
	free(z);
	free(sg);
	free(az);
	free(zone);
	return err;
}

/* The per-pixel tilt (tilt_step) takes up part of a spot's dimming — the spot's pixels fit
 * the tilt that best darkens their lights, smoothed onto the surround — so a spot on a grainy
 * pearl came out at β̂ ≈ 0.2–0.4 (and a low share explained), below BLEMISH_BETA_MIN, where a
 * heavy grain's blob of a spot's size comes out too (bench_grade 60 none 2024: 3 central
 * spots on light grain missed; a floor of 0.2 read a clean pearl of grain 0.85 as spotted).
 * So with a tilt estimate a first search takes candidates down to BLEMISH_CAND_BETA_MIN and
 * BLEMISH_CAND_EXPLAINED; their pixels (those whose surface point lies within the spot's
 * radius plus BLEMISH_MASK_MARGIN_PX of the candidate's: the smoothing's reach) get their
 * surround's tilt instead of their own (inverse squared distance over the estimated pixels
 * up to BLEMISH_FILL_PX beyond), and with the images rendered again the search that counts
 * sees a spot's whole signature (β̂ ≈ 1, the spot left out of the tilt's fit) and a grain
 * blob its own unexplained tilt, which a spot's term does not explain. The candidates the
 * second search does not confirm (no spot within BLEMISH_SEP pixels) get their own tilt
 * back, so the chi-square is the estimate's. */
#define BLEMISH_CAND_BETA_MIN 0.15
#define BLEMISH_CAND_EXPLAINED 0.1
#define BLEMISH_MASK_MARGIN_PX 1.5
#define BLEMISH_FILL_PX 3
#define BLEMISH_CAND_MAX 64

/* Set mask[px] = 1 for the pixels of spots sp[0..n) (their surface points within the
 * spot's radius plus the margin of the spot's); returns how many it set. */
static int blemish_mask(const struct fit *f, const struct blemish_spot *sp, int n,
			unsigned char *mask)
{
	double reach = BLEMISH_RADIUS_MM + BLEMISH_MASK_MARGIN_PX * f->mm_per_px_r;
	int win = (int)ceil(reach / f->mm_per_px_r) + 1, set = 0;

	for (int k = 0; k < n; k++)
		for (int dy = -win; dy <= win; dy++)
			for (int dx = -win; dx <= win; dx++) {
				int x = sp[k].x + dx, y = sp[k].y + dy, i;
				double d2 = 0;

				if (x < 0 || y < 0 || x >= f->cw || y >= f->ch)
					continue;
				i = f->pix_smp[y * f->cw + x];
				if (i < 0 || mask[y * f->cw + x])
					continue;
				for (int c = 0; c < 3; c++) {
					double e = f->smp[i].pos_mm[c] - sp[k].pos_mm[c];

					d2 += e * e;
				}
				if (d2 <= reach * reach) {
					mask[y * f->cw + x] = 1;
					set++;
				}
			}
	return set;
}

/* The masked pixels' tilt from the estimated pixels about them: inverse squared distance
 * within the mask's reach plus BLEMISH_FILL_PX (zero where none). */
static int blemish_fill(struct fit *f, const unsigned char *mask)
{
	int r = (int)ceil((BLEMISH_RADIUS_MM + BLEMISH_MASK_MARGIN_PX * f->mm_per_px_r) /
			  f->mm_per_px_r) + 1 + BLEMISH_FILL_PX;
	float *out = malloc(sizeof(float) * 3 * (size_t)f->npx);

	if (!out)
		return -ENOMEM;
	for (int px = 0; px < f->npx; px++) {
		int x = px % f->cw, y = px / f->cw;
		double acc[3] = { 0, 0, 0 }, wsum = 0;

		if (!mask[px])
			continue;
		for (int dy = -r; dy <= r; dy++)
			for (int dx = -r; dx <= r; dx++) {
				int xx = x + dx, yy = y + dy, q;
				const float *t;
				double wk;

				if (xx < 0 || yy < 0 || xx >= f->cw || yy >= f->ch)
					continue;
				q = yy * f->cw + xx;
				t = f->tilt + (size_t)q * 3;
				if (mask[q] || (t[0] == 0 && t[1] == 0 && t[2] == 0))
					continue;
				wk = 1.0 / (dx * dx + dy * dy);
				for (int c = 0; c < 3; c++)
					acc[c] += wk * t[c];
				wsum += wk;
			}
		for (int c = 0; c < 3; c++)
			out[(size_t)px * 3 + c] = wsum > 0 ? (float)(acc[c] / wsum) : 0;
	}
	for (int px = 0; px < f->npx; px++)
		if (mask[px])
			memcpy(f->tilt + (size_t)px * 3, out + (size_t)px * 3, sizeof(float) * 3);
	free(out);
	return 0;
}

/* The spots (count) in the usable zone of area_mm2; untilt: with the candidates' tilt
 * taken out first (above). */
static int estimate_blemishes(struct fit *f, double zone_cos, bool untilt, int *count,
			      double *area_mm2)
{
	struct blemish_spot cand[BLEMISH_CAND_MAX], found[BLEMISH_CAND_MAX];
	unsigned char *mask = NULL, *spot = NULL;
	float *keep = NULL;
	int nc = 0, nf, restored = 0, err = 0;

	if (untilt)
		err = blemish_scan(f, zone_cos, BLEMISH_CAND_BETA_MIN, BLEMISH_CAND_EXPLAINED, 0,
				   cand, BLEMISH_CAND_MAX, &nc, area_mm2);
	if (err)
		return err;
	nc = nc < BLEMISH_CAND_MAX ? nc : BLEMISH_CAND_MAX;
	if (nc) {
		mask = calloc((size_t)f->npx, 1);
		keep = malloc(sizeof(float) * 3 * (size_t)f->npx);
		if (!mask || !keep) {
			err = -ENOMEM;
			goto out;
		}
		memcpy(keep, f->tilt, sizeof(float) * 3 * (size_t)f->npx);
		blemish_mask(f, cand, nc, mask);
		err = blemish_fill(f, mask);
		if (!err)
			err = tilt_render(f);
		if (err)
			goto out;
	}
	err = blemish_scan(f, zone_cos, BLEMISH_BETA_MIN, BLEMISH_EXPLAINED, 1, found,
			   BLEMISH_CAND_MAX, count, area_mm2);
	if (err || !nc)
		goto out;
	nf = *count < BLEMISH_CAND_MAX ? *count : BLEMISH_CAND_MAX;
	/* the unconfirmed candidates' own tilt back (but not where a spot's mask reaches) */
	spot = calloc((size_t)f->npx, 1);
	if (!spot) {
		err = -ENOMEM;
		goto out;
	}
	blemish_mask(f, found, nf, spot);
	memset(mask, 0, (size_t)f->npx);
	for (int k = 0; k < nc; k++) {
		int confirmed = 0;

		for (int j = 0; j < nf && !confirmed; j++)
			confirmed = abs(found[j].x - cand[k].x) <= BLEMISH_SEP &&
				    abs(found[j].y - cand[k].y) <= BLEMISH_SEP;
		if (!confirmed)
			blemish_mask(f, &cand[k], 1, mask);
	}
	for (int px = 0; px < f->npx; px++)
		if (mask[px] && !spot[px]) {
			memcpy(f->tilt + (size_t)px * 3, keep + (size_t)px * 3, sizeof(float) * 3);
			restored++;
		}
	if (restored)
		err = tilt_render(f);
out:
	free(mask);
	free(spot);
	free(keep);
	return err;
}

/* ---- the fit ---------------------------------------------------------------------------- */

static void set_status(struct pearl_fit_result *r, enum pearl_fit_status s, const char *fmt,
		       ...) __attribute__((format(printf, 3, 4)));

static void set_status(struct pearl_fit_result *r, enum pearl_fit_status s, const char *fmt,
		       ...)
{
	va_list ap;

	r->status = s;
	va_start(ap, fmt);
	vsnprintf(r->reason, sizeof(r->reason), fmt, ap);
	va_end(ap);
}

static int rig_ok(const struct pearl_fit_rig *rig)
{
	const struct render_camera *c = &rig->camera;

	if (c->kind != RENDER_CAMERA_PINHOLE || c->width < 1 || c->height < 1 ||
	    c->width > IMAGE_MAX_SIZE || c->height > IMAGE_MAX_SIZE ||
	    !(c->focal_length_mm > 0) || !(c->sensor_width_mm > 0))
		return 0;
	if (rig->led_count < 1 || rig->led_count > PEARL_FIT_MAX_LEDS || rig->pattern_count < 1 ||
	    rig->pattern_count > PEARL_FIT_MAX_PATTERNS)
		return 0;
	for (int k = 0; k < rig->led_count; k++)
		if (rig->leds[k].kind != RENDER_LIGHT_DISC || !(rig->leds[k].power >= 0))
			return 0;
	for (int p = 0; p < rig->pattern_count; p++) {
		if (!(rig->frame_per_radiance[p] > 0) || !isfinite(rig->frame_per_radiance[p]))
			return 0;
		for (int k = 0; k < rig->led_count; k++)
			if (!(rig->drive[p][k] >= 0 && rig->drive[p][k] <= 1))
				return 0;
	}
	return rig->noise_gain >= 0 && rig->noise_floor > 0 && isfinite(rig->noise_gain) &&
	       isfinite(rig->noise_floor) && rig->saturation_level > 0 &&
	       isfinite(rig->saturation_level);
}

static int options_ok(const struct pearl_fit_options *o)
{
	return o->downsample >= 1 && o->downsample <= 8 && o->max_evaluations >= 4 &&
	       o->starts >= 1 && o->starts <= 8 && o->residual_limit > 0 &&
	       o->identifiable_rel > 0 && o->saturated_limit > 0 && o->focus_limit >= 0 &&
	       o->shape_tilt_limit_rad > 0 && o->model_error_rel >= 0 &&
	       o->grain_kappa >= 0 && o->grain_kappa <= 2 && o->grain_kappa_sd >= 0 &&
	       o->grain_kappa_sd <= 2 &&
	       o->zone_deg > 0 && o->zone_deg <= 90 && o->blemish_min_area_mm2 >= 0;
}

/* Check what can be checked before fitting; 1 when the fit can go on. */
static int input_usable(const struct pearl_fit_rig *rig, const struct nacre_bank *bank,
			const struct pearl_fit_input *in, struct pearl_fit_result *r)
{
	const struct pearl_measurement *m = &in->measurement;
	int lit = 0;

	if (bank->count < 1) {
		set_status(r, FIT_BAD_INPUT, "the nacre bank is empty");
		return 0;
	}
	for (int e = 0; e < bank->count; e++)
		if (!bank->tables[e] || !bank->tables[e]->body || !bank->tables[e]->highlight ||
		    (e > 0 && !(bank->aragonite_nm[e] > bank->aragonite_nm[e - 1]))) {
			set_status(r, FIT_BAD_INPUT,
				   "nacre bank entry %d: no tables or thickness not ascending", e);
			return 0;
		}
	if (in->frame_count != rig->pattern_count || in->measure_frame < 0 ||
	    in->measure_frame >= in->frame_count) {
		set_status(r, FIT_BAD_INPUT, "%d frames for %d patterns (measured: frame %d)",
			   in->frame_count, rig->pattern_count, in->measure_frame);
		return 0;
	}
	for (int p = 0; p < in->frame_count; p++) {
		const struct image *img = in->frames[p];

		if (!img || !img->pixels || img->width != rig->camera.width ||
		    img->height != rig->camera.height ||
		    (img->channels != 3 && img->channels != 4 && img->channels != 1)) {
			set_status(r, FIT_BAD_INPUT,
				   "frame %d (%s): missing or not %d x %d", p, rig->pattern_name[p],
				   rig->camera.width, rig->camera.height);
			return 0;
		}
		for (int k = 0; k < rig->led_count; k++)
			lit |= rig->drive[p][k] > 0;
	}
	if (!lit) {
		set_status(r, FIT_BAD_INPUT, "no pattern switches an LED on");
		return 0;
	}
	if (m->pearl_count < 1) {
		set_status(r, FIT_NO_PEARL, "no pearl found in frame %d", in->measure_frame);
		return 0;
	}
	if (m->pearl_count > 1) {
		set_status(r, FIT_MANY_PEARLS, "%d pearls in frame %d", m->pearl_count,
			   in->measure_frame);
		return 0;
	}
	if (m->touches_edge) {
		set_status(r, FIT_CUT_BY_EDGE, "the pearl at (%.0f, %.0f) px is cut by the frame edge",
			   m->centre_px[0], m->centre_px[1]);
		return 0;
	}
	if (!(m->diameter_px > 0) || !isfinite(m->centre_px[0]) || !isfinite(m->centre_px[1])) {
		set_status(r, FIT_BAD_INPUT, "the measurement has no diameter or centre");
		return 0;
	}
	return 1;
}

static void result_init(struct pearl_fit_result *r)
{
	memset(r, 0, sizeof(*r));
	for (int j = 0; j < FIT_PARAM_COUNT; j++) {
		r->param[j].value = NAN;
		r->param[j].stderr_ = INFINITY;
		r->param[j].identifiable = false;
	}
	r->reduced_chi2 = NAN;
	r->rms_residual = NAN;
	r->ln_roughness_stderr = INFINITY;
	r->sharpness_ratio = NAN;
	r->reduced_chi2_texture = NAN;
	r->grain_tilt_rad = NAN;
	r->shape_tilt_rad = NAN;
	r->highlight_scale = 1;
}

#define SHAPE_GRAIN_SHARE 0.15

/* The roughness under the grain's broadening (fit_run): m² = m_fit² − 2 (κ σ_t)², floored at
 * (m_fit / 4)² (κ: pearl_fit_options.grain_kappa). */

static double roughness_less_grain(double m_fit, double sigma_t, double kappa)
{
	double m2 = m_fit * m_fit - 2 * (kappa * sigma_t) * (kappa * sigma_t);

	return sqrt(fmax(m2, m_fit * m_fit / 16));
}

/* The luster index l = ln(m / 0.35) / ln(1/7) (render_controls.h) and back. */
static double ln_m_of_luster(double l)
{
	return log(0.35) + l * log(1.0 / 7);
}

/* The smooth fit: roughness starts, bank scan, roughness search, geometry, and again. */
static int fit_smooth(struct fit *f, const struct geom *g0, double *t_nm, double *t_sd)
{
	const struct pearl_fit_options *o = f->opt;
	int nscan = 3 * o->starts + 1, order[25], err;
	double lscan[25], cscan[25], res_ln_m, res_growth, res_chi = HUGE_VAL, chi;

	f->nlin = o->free_highlight ? 6 : 5;
	f->entry = f->bank->count / 2;
	f->ln_m = ln_m_of_luster(0.5);
	f->growth = 0.75;
	for (int c = 0; c < 3; c++)
		f->chroma[c] = 1;
	f->body_max = 0.9;
	set_body(f);
	stage_to(f, FIT_STAGE_START);
	err = sample_geometry(f, g0);
	if (!err)
		err = render_static(f);
	if (err)
		return err;
	/* a coarse scan over the luster range [0, 1], the growth from the luster control */
	for (int s = 0; s < nscan; s++) {
		lscan[s] = (double)s / (nscan - 1);
		cscan[s] = eval_specular(f, ln_m_of_luster(lscan[s]), 1.2 - 0.9 * lscan[s]);
		if (f->err)
			return f->err;
		order[s] = s;
	}
	for (int a = 1; a < nscan; a++)
		for (int b = a; b > 0 && cscan[order[b]] < cscan[order[b - 1]]; b--) {
			int t = order[b];

			order[b] = order[b - 1];
			order[b - 1] = t;
		}
	res_ln_m = ln_m_of_luster(lscan[order[0]]);
	res_growth = 1.2 - 0.9 * lscan[order[0]];
	eval_specular(f, res_ln_m, res_growth);
	body_from_albedo(f, 1);
	/* the outline before the roughness: the edge residual of a misplaced outline is what a
	 * wide blur would bend to cover */
	if (o->refine_geometry) {
		stage_to(f, FIT_STAGE_GEOMETRY);
		err = search_geometry(f, GEOMETRY_EVALUATIONS, &chi);
		if (err)
			return err;
	}
	/* the lean, which only the shading tells, once the outline sits */
	if (o->fit_lean) {
		if (!o->refine_geometry)
			chi = eval_geometry(f, &f->g);
		if (f->g.shape != RENDER_SHAPE_SPHERE)
			err = search_lean(f, &chi);
		else if (f->try_end_on)
			err = search_end_on(f, chi, &chi);
		if (err)
			return err;
	}
	stage_to(f, FIT_STAGE_BANK);
	err = scan_bank(f, -1, t_nm, t_sd);
	if (err)
		return err;
	stage_to(f, FIT_STAGE_SPECULAR);
	/* a search from the scan's best point, and from the best point of each other part of the
	 * range (starts parts) whose scan came within 50 % of it: a narrow highlight over a wide
	 * blur can mimic a broad highlight where the core is clipped, and the residual has a
	 * basin for each */
	for (int b = 0; b < o->starts; b++) {
		int s = -1;

		for (int k = 0; k < nscan && s < 0; k++)
			if (order[k] * o->starts / nscan == b)
				s = order[k];
		if (s != order[0] && !(cscan[s] < 1.5 * cscan[order[0]]))
			continue;
		err = search_specular(f, ln_m_of_luster(lscan[s]), 1.2 - 0.9 * lscan[s],
				      o->max_evaluations / 2, 0, &chi);
		if (err)
			return err;
		if (chi < res_chi) {
			res_chi = chi;
			res_ln_m = f->ln_m;
			res_growth = f->growth;
		}
	}
	eval_specular(f, res_ln_m, res_growth);
	body_from_albedo(f, 0);
	/* the outline again with this shading, the nacre again at this roughness, then the
	 * body's brightness with the rest */
	if (o->refine_geometry) {
		stage_to(f, FIT_STAGE_GEOMETRY);
		err = search_geometry(f, GEOMETRY_EVALUATIONS, &chi);
		if (err)
			return err;
	}
	/* the lean again, both spheroids: the first search's shading was far from the frames
	 * (its χ² hundreds of times the noise's), enough to place the lean but not always to
	 * tell an oval from a button */
	if (o->fit_lean) {
		if (!o->refine_geometry)
			chi = eval_geometry(f, &f->g);
		err = f->g.end_on ? refine_lean(f, chi, &chi) : search_lean(f, &chi);
		if (err)
			return err;
	}
	stage_to(f, FIT_STAGE_BANK);
	err = scan_bank(f, f->entry, t_nm, t_sd);
	stage_to(f, FIT_STAGE_SPECULAR);
	if (!err)
		err = search_specular(f, f->ln_m, f->growth, o->max_evaluations / 2, 1, &chi);
	if (!err)
		body_from_albedo(f, 0);
	return err;
}

/* The nacre again, by the residual test's chi-square (the texture's covariance at the grain
 * the first tilt step saw): on a grainy pearl the plain chi-square is the grain's texture
 * more than the rings, and can pick the wrong entry (a white pearl of 300 nm, grain 0.9,
 * read 310 nm: reduced chi-square 246 there against 704 at 300, but 11.6 against 2.0 with
 * the texture allowed for). The tilt steps after it then see the right rings. */
static int bank_by_texture(struct fit *f, double tilt_var, double *t_nm, double *t_sd)
{
	double sigma_t, broad_rad;
	int err;

	tilt_split(f, tilt_var, &sigma_t, &broad_rad);
	if (!(sigma_t > 0))
		return 0;
	stage_to(f, FIT_STAGE_TEXTURE);
	err = texture_directions(f, sigma_t);
	if (err)
		return err;
	f->bank_by_texture = 1;
	stage_to(f, FIT_STAGE_BANK);
	err = scan_bank(f, f->entry, t_nm, t_sd);
	f->bank_by_texture = 0;
	return err;
}

/* The fit (pearl_fit.h): set-up, the smooth fit (robust while the grain is unknown), the
 * grain's tilt and the roughness with it, the curvature, the spots, and the verdict. */
static int fit_run(struct fit *f, const struct pearl_fit_input *input, struct pearl_fit_result *r)
{
	const struct pearl_fit_options *opt = f->opt;
	struct geom g0;
	double t_nm = NAN, t_sd = INFINITY, cov[NPAR_MAX * NPAR_MAX], dof, tilt_var = 0, sigma_t = 0;
	double m, scale, zone_area = 0, chi2_tex, ln_m_sd, shape_limit;
	int err, npar, spots = 0;

	err = fit_setup(f, input, &g0);
	if (!err)
		err = sample_geometry(f, &g0);
	if (err)
		return err;
	if (input->measurement.shape == SHAPE_SEMI_BAROQUE ||
	    input->measurement.shape == SHAPE_BAROQUE) {
		set_status(r, FIT_SHAPE_NOT_MODELLED,
			   "the outline is %s (irregularity %.3f): the model takes spheres and "
			   "spheroids only", vision_shape_name(input->measurement.shape),
			   input->measurement.outline_irregularity);
		return 0;
	}
	r->saturated_share = saturated_share(f);
	if (r->saturated_share > opt->saturated_limit) {
		set_status(r, FIT_SATURATED,
			   "%.0f %% of the pearl is clipped (or within 3 sigma of the clip) in a frame "
			   "(limit %.0f %%)",
			   100 * r->saturated_share, 100 * opt->saturated_limit);
		return 0;
	}
	/* the smooth fit is robust (Huber) while the grain is unknown: its glints are outliers
	 * to a smooth highlight; then the grain's tilt per pixel and the roughness with it, the
	 * first tilt step from the diffuse shading alone (is there grain?), the rest with the
	 * highlight's own values too (tilt_step) */
	f->robust = opt->grain_normals;
	err = fit_smooth(f, &g0, &t_nm, &t_sd);
	for (int it = 0; !err && opt->grain_normals && it < TILT_STEPS; it++) {
		double chi0 = f->chi2, chi;
		long npx = 0;

		stage_to(f, FIT_STAGE_TILT);
		err = tilt_step(f, it > 0, &tilt_var, &npx);
		if (err)
			break;
		if (it == 0 && !(f->chi2 < 0.97 * chi0) &&
		    !(tilt_rms(f, tilt_var) > 2 * sqrt(tilt_var))) {
			/* the tilt explains nothing and is no more than its noise: a smooth
			 * pearl, and the tilt only noise */
			memset(f->tilt, 0, sizeof(float) * 3 * (size_t)f->npx);
			err = tilt_render(f);
			tilt_var = 0;
			break;
		}
		/* the roughness with this tilt (a better highlight gives a better tilt next) */
		stage_to(f, FIT_STAGE_TILT_SPEC);
		err = search_specular(f, f->ln_m, f->growth, opt->max_evaluations / 3, 1, &chi);
		if (!err && it == 0)
			err = bank_by_texture(f, tilt_var, &t_nm, &t_sd);
	}
	if (err)
		return err;
	/* the grain is the tilt's fine part; a smooth part is a shape the model lacks */
	stage_to(f, FIT_STAGE_REST);
	tilt_split(f, tilt_var, &sigma_t, &r->shape_tilt_rad);
	/* the misfit reported: plain least squares at the (robust) estimate */
	f->robust = 0;
	f->hold_x = 1;
	solve_linear(f);
	stage_to(f, FIT_STAGE_CURVATURE);
	err = curvature(f, cov, &npar);
	stage_to(f, FIT_STAGE_TEXTURE);
	if (!err)
		err = texture_directions(f, sigma_t);
	stage_to(f, FIT_STAGE_BLEMISHES);
	if (!err)
		err = estimate_blemishes(f, cos(opt->zone_deg * M_PI / 180), sigma_t > 0, &spots,
					 &zone_area);
	stage_to(f, FIT_STAGE_REST);
	if (err)
		return err;
	if (spots > 0)
		solve_linear(f); /* the chi-square without the spots' pixels (x held) */

	dof = (double)(f->nval - npar - 1);
	r->reduced_chi2 = dof > 0 ? f->chi2 / dof : NAN;
	chi2_tex = chi2_texture(f);
	r->reduced_chi2_texture = dof > 0 ? chi2_tex / dof : NAN;
	residual_rms(f, &r->rms_residual, &r->pixels);
	scale = sqrt(fmax(1, r->reduced_chi2_texture));
	m = exp(f->ln_m);
	{
		int nl = f->nlin;
		/* the grain's part: the smooth model's highlight is the grain's broadened one,
		 * m_fit² = m² + 2 (κ σ_t)² (slopes add in quadrature, σ_t per axis), κ the share
		 * of the grain's tilt the highlight sees unexplained (the tilt estimate leaves
		 * out the highlight's own pixels); so m² = m_fit² − 2 (κ σ_t)², floored at
		 * (m_fit / 4)², and the spread of κ counts as a standard error of ln m */
		double k = opt->grain_kappa, k_sd = opt->grain_kappa_sd;
		double m_lo = roughness_less_grain(m, sigma_t, k + k_sd);
		double m_hi = roughness_less_grain(m, sigma_t, fmax(0, k - k_sd));
		double sys = 0.5 * log(m_hi / m_lo);

		/* the grain's broadening the whole of the highlight's width (the floor): no
		 * roughness is left to tell, so none is identifiable (κ's spread, floored at
		 * both ends, would otherwise read as no error at all) */
		if (!(m * m - 2 * (k * sigma_t) * (k * sigma_t) > m * m / 16))
			sys = INFINITY;
		m = roughness_less_grain(m, sigma_t, k);
		r->param[FIT_DIAMETER_MM].value = f->g.diameter;
		r->param[FIT_DIAMETER_MM].stderr_ = scale * sqrt(cov[(nl + 4) * npar + nl + 4]);
		for (int c = 0; c < 3; c++) {
			r->param[FIT_ALBEDO_R + c].value = f->x[c];
			r->param[FIT_ALBEDO_R + c].stderr_ = scale * sqrt(cov[c * npar + c]);
		}
		r->param[FIT_INTERFERENCE_STRENGTH].value = f->x[3];
		r->param[FIT_INTERFERENCE_STRENGTH].stderr_ = scale * sqrt(cov[3 * npar + 3]);
		r->param[FIT_BLUR_STRENGTH].value = f->x[4];
		r->param[FIT_BLUR_STRENGTH].stderr_ = scale * sqrt(cov[4 * npar + 4]);
		r->param[FIT_ARAGONITE_NM].value = t_nm;
		r->param[FIT_ARAGONITE_NM].stderr_ = scale * t_sd;
		ln_m_sd = scale * sqrt(cov[nl * npar + nl]);
		r->ln_roughness_stderr = sqrt(ln_m_sd * ln_m_sd + sys * sys);
		r->roughness_fit_m = exp(f->ln_m);
		r->param[FIT_ROUGHNESS_M].value = m;
		r->param[FIT_ROUGHNESS_M].stderr_ = m * r->ln_roughness_stderr;
		r->param[FIT_BLUR_GROWTH].value = f->growth;
		r->param[FIT_BLUR_GROWTH].stderr_ = scale * sqrt(cov[(nl + 1) * npar + nl + 1]);
		r->highlight_scale = f->x[5];
	}
	{
		double c = noise_gradient_rms();

		r->grain_tilt_rad = sigma_t;
		r->param[FIT_GRAIN_STRENGTH_RAD].value = sigma_t / c;
		/* the tilt's noise, and the resolution's 10 % */
		r->param[FIT_GRAIN_STRENGTH_RAD].stderr_ =
			sqrt(tilt_var + 0.01 * sigma_t * sigma_t) / c;
	}
	r->blemish_count = spots;
	r->blemish_zone_mm2 = zone_area;
	r->param[FIT_BLEMISH_DENSITY_PER_MM2].value = zone_area > 0 ? spots / zone_area : NAN;
	/* Poisson, with one spot's worth when none is seen */
	r->param[FIT_BLEMISH_DENSITY_PER_MM2].stderr_ =
		zone_area > 0 ? sqrt(spots > 1 ? spots : 1) / zone_area : INFINITY;
	for (int j = 0; j < FIT_PARAM_COUNT; j++) {
		struct pearl_fit_param *q = &r->param[j];

		q->identifiable = isfinite(q->value) && isfinite(q->stderr_) &&
				  q->stderr_ <= opt->identifiable_rel * fabs(q->value);
	}
	/* a count's relative error is Poisson's whatever the plan: the density is identifiable
	 * when the plan shows enough of the surface to count on */
	r->param[FIT_BLEMISH_DENSITY_PER_MM2].identifiable = zone_area >= opt->blemish_min_area_mm2;

	memcpy(r->centre_mm, f->g.pos, sizeof(r->centre_mm));
	for (int p = 0; p < f->P; p++)
		memcpy(r->background[f->pat[p]], f->bg[p], sizeof(f->bg[p]));
	r->sharpness_ratio = sharpness_ratio(f);

	/* the fitted pearl */
	model_pearl(f, &f->g, &r->pearl);
	if (f->g.shape != RENDER_SHAPE_SPHERE) {
		double view[3], axis[3] = { f->g.orient[0][2], f->g.orient[1][2], f->g.orient[2][2] };

		view_dir(f, f->g.pos, view);
		r->axis_out_of_plane_deg = asin(fmin(1, fabs(dot3(axis, view)))) * 180 / M_PI;
	}
	r->pearl.tables = NULL;
	r->pearl.roughness_m = m; /* with the grain, which broadens it back */
	{
		double amax = fmax(f->x[0], fmax(f->x[1], f->x[2]));
		double bmax = fmax(f->body[0], fmax(f->body[1], f->body[2]));

		for (int c = 0; c < 3; c++)
			r->pearl.body_rgb[c] = f->body[c];
		r->pearl.diffuse_strength = bmax > 0 ? amax / bmax : 0;
	}
	r->pearl.interference_strength = f->x[3];
	r->pearl.highlight_strength = f->x[5];
	r->pearl.grain_strength = fmin(1, r->param[FIT_GRAIN_STRENGTH_RAD].value);
	r->pearl.blemish_density_per_mm2 = fmax(0, r->param[FIT_BLEMISH_DENSITY_PER_MM2].value);
	render_blur_default(&r->blur);
	r->blur.growth = f->growth;
	r->blur.strength = f->x[4];

	/* the verdict. A random grain has a smooth part too: a quadratic's 6 terms take about
	 * √(6 / N) of the rms of N independent features (N ≈ 300 grain features of 0.4 mm
	 * on the visible half of an 8 mm pearl: 0.14) */
	shape_limit = opt->shape_tilt_limit_rad + SHAPE_GRAIN_SHARE * sigma_t;
	f->shape_refused = !(r->shape_tilt_rad <= shape_limit);
	if (r->sharpness_ratio < opt->focus_limit) {
		/* a blur bends the tilt field too, and a shape the model lacks softens the
		 * fitted outline: when both checks fail the message says so */
		bool shape_too = !(r->shape_tilt_rad <= shape_limit);

		set_status(r, FIT_OUT_OF_FOCUS,
			   "the outline is %.0f %% as sharp as the model's (limit %.0f %%)%s",
			   100 * r->sharpness_ratio, 100 * opt->focus_limit,
			   shape_too ? "; the normals also need a smooth tilt beyond the shape's "
				       "limit, so it may be the shape" : "");
	} else if (!(r->shape_tilt_rad <= shape_limit)) {
		set_status(r, FIT_HIGH_RESIDUAL,
			   "the frames need the normals tilted smoothly by %.3f rad rms (limit %.3f "
			   "with grain %.3f rad): the shape is not the model's", r->shape_tilt_rad,
			   shape_limit, sigma_t);
	} else if (!(r->reduced_chi2_texture <= opt->residual_limit)) {
		set_status(r, FIT_HIGH_RESIDUAL,
			   "reduced chi-square %.2f (%.2f with the grain's allowance) above %.2f",
			   r->reduced_chi2, r->reduced_chi2_texture, opt->residual_limit);
	} else if (!r->param[FIT_ROUGHNESS_M].identifiable) {
		set_status(r, FIT_NOT_IDENTIFIABLE,
			   "roughness m = %.3f ± %.3f: relative error above %.2f (grain tilt %.3f rad)",
			   m, r->param[FIT_ROUGHNESS_M].stderr_, opt->identifiable_rel, sigma_t);
	} else if (!r->param[FIT_BLEMISH_DENSITY_PER_MM2].identifiable) {
		set_status(r, FIT_NOT_IDENTIFIABLE,
			   "blemishes: only %.1f mm² of usable surface in view (need %.1f)", zone_area,
			   opt->blemish_min_area_mm2);
	} else {
		r->status = FIT_OK;
		r->reason[0] = '\0';
	}
	return 0;
}

/* One whole fit into r (with PEARLRIG_FIT_STAGES its stage line on stderr); try_end_on: a
 * round outline's spheroid seen along its axis is searched. *refused_sphere: the fit took a
 * sphere and the verdict refused it for its shape. Returns fit_run's error. */
static int fit_once(const struct pearl_fit_rig *rig, const struct nacre_bank *bank,
		    const struct pearl_fit_options *opt, const struct pearl_fit_input *input,
		    bool try_end_on, struct pearl_fit_result *r, bool *refused_sphere)
{
	struct fit f;
	int err;

	memset(&f, 0, sizeof(f));
	f.rig = rig;
	f.bank = bank;
	f.opt = opt;
	f.try_end_on = try_end_on;
	f.stages_on = getenv("PEARLRIG_FIT_STAGES") != NULL;
	f.stage = FIT_STAGE_SETUP;
	if (f.stages_on)
		f.stage_t0 = thread_cpu_s();
	err = fit_run(&f, input, r);
	r->evaluations = f.evals;
	if (f.stages_on) {
		char line[512];
		int n = 0;

		stage_to(&f, FIT_STAGE_REST);
		for (int k = 0; k < FIT_STAGE_COUNT && n < (int)sizeof(line); k++)
			n += snprintf(line + n, sizeof(line) - (size_t)n, " %s %.1f/%d",
				      fit_stage_name[k], 1e3 * f.stage_s[k], f.stage_evals[k]);
		fprintf(stderr, "fit stages (ms CPU/evaluations):%s (%d × %d px, %d samples, "
			"%d box-filtered)\n", line, f.cw, f.ch, f.ns, f.nfine);
	}
	*refused_sphere = !err && f.shape_refused && f.g.shape == RENDER_SHAPE_SPHERE;
	fit_free(&f);
	return err;
}

int pearl_fit(const struct pearl_fit_rig *rig, const struct nacre_bank *bank,
	      const struct pearl_fit_input *input, const struct pearl_fit_options *opt_in,
	      struct pearl_fit_result *r)
{
	struct pearl_fit_options opt;
	double t0 = now_s();
	int err;

	if (!rig || !bank || !input || !r)
		return -EINVAL;
	result_init(r);
	if (opt_in)
		opt = *opt_in;
	else
		pearl_fit_options_default(&opt);
	if (!options_ok(&opt) || !rig_ok(rig) || bank->count < 0 ||
	    bank->count > PEARL_FIT_MAX_BANK || input->frame_count < 0 ||
	    input->frame_count > PEARL_FIT_MAX_PATTERNS)
		return -EINVAL;
	if (input_usable(rig, bank, input, r)) {
		bool refused_sphere;

		err = fit_once(rig, bank, &opt, input, false, r, &refused_sphere);
		/* a round outline the sphere does not explain in shape: it may be a spheroid
		 * seen along its axis, searched only then (the search's extra freedom would
		 * otherwise trade a sphere's shape against its roughness early in the fit);
		 * its fit is taken when it is graded */
		if (!err && opt.fit_lean && refused_sphere) {
			struct pearl_fit_result *r2 = malloc(sizeof(*r2));

			if (!r2)
				return -ENOMEM;
			result_init(r2);
			err = fit_once(rig, bank, &opt, input, true, r2, &refused_sphere);
			r2->evaluations += r->evaluations;
			if (!err && r2->status == FIT_OK)
				*r = *r2;
			else
				r->evaluations = r2->evaluations;
			free(r2);
			err = err == -ENOMEM ? err : 0;
		}
		if (err == -ENOMEM) {
			result_init(r);
			return err;
		}
		if (err) {
			/* the renderer refused the model (a geometry or table it cannot take) */
			result_init(r);
			set_status(r, FIT_BAD_INPUT, "the model cannot be rendered: %s",
				   strerror(err < 0 ? -err : EIO));
		}
	}
	r->seconds = now_s() - t0;
	return 0;
}

/* ---- the model's frame and the blemish truth -------------------------------------------- */

int pearl_fit_render_frame(const struct pearl_fit_rig *rig, const struct render_pearl *pearl,
			   const struct render_blur *blur, int pattern,
			   const double background_rgb[3], struct image *frame)
{
	struct render_scene s;
	struct render_context *ctx;
	struct render_output out;
	double F, bg[3];
	int w, h, err;

	if (!rig || !pearl || !blur || !background_rgb || !frame || !rig_ok(rig) || pattern < 0 ||
	    pattern >= rig->pattern_count || !pearl->tables)
		return -EINVAL;
	w = rig->camera.width;
	h = rig->camera.height;
	F = rig->frame_per_radiance[pattern];
	for (int c = 0; c < 3; c++) {
		if (!(background_rgb[c] >= 0) || !isfinite(background_rgb[c]))
			return -EINVAL;
		bg[c] = background_rgb[c] / F; /* the enclosure's radiance, which the pearl mirrors */
	}
	if (!frame->pixels || frame->width != w || frame->height != h || frame->channels != 3) {
		image_free(frame);
		err = image_init(frame, w, h, 3);
		if (err)
			return err;
	}
	render_scene_default(&s);
	s.pearl = *pearl;
	s.camera = rig->camera;
	s.blur = *blur;
	s.light_count = 0;
	for (int k = 0; k < rig->led_count; k++)
		if (rig->drive[pattern][k] > 0 && rig->leds[k].power > 0) {
			s.lights[s.light_count] = rig->leds[k];
			s.lights[s.light_count].power *= rig->drive[pattern][k];
			s.light_count++;
		}
	s.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	memcpy(s.surroundings.top_rgb, bg, sizeof(bg));
	memcpy(s.surroundings.bottom_rgb, bg, sizeof(bg));
	s.mask = RENDER_MASK_ALL;
	err = render_prepare(&s, &ctx);
	if (err)
		return err;
	err = render_output_init_composite(&out, &s);
	if (!err) {
		err = render_components(ctx, &out);
		if (!err)
			for (size_t i = 0; i < (size_t)w * h; i++) {
				const float *in = out.composite.pixels + 4 * i;

				/* the pearl over the enclosure, in frame units */
				for (int c = 0; c < 3; c++)
					frame->pixels[3 * i + c] =
						(float)(F * (in[c] * in[3] + bg[c] * (1 - in[3])));
			}
		render_output_free(&out);
	}
	render_context_free(ctx);
	return err;
}

/* The outward unit normal (world) of the pearl's surface in its own direction u, from the
 * radial function: the surface is x = r(u) u, F(x) = |x| − r(x/|x|), ∇F = u − (∇r)_t / r
 * with (∇r)_t the part of ∂r/∂u across u. Also the point (world, from the centre) and the
 * area element dA / dΩ = r² / (n·u). */
static double surface_at(const struct render_geometry *g, const double rot[3][3],
			 const double u[3], double p[3], double n[3])
{
	float uf[3] = { (float)u[0], (float)u[1], (float)u[2] }, gr[3];
	double r = render_geometry_radius(g, uf, gr), gu = 0, nl[3], nu;

	for (int k = 0; k < 3; k++)
		gu += gr[k] * u[k];
	for (int k = 0; k < 3; k++)
		nl[k] = u[k] - (gr[k] - gu * u[k]) / r;
	normalize3(nl);
	nu = dot3(nl, u);
	for (int k = 0; k < 3; k++) {
		p[k] = 0;
		n[k] = 0;
		for (int j = 0; j < 3; j++) {
			p[k] += rot[k][j] * r * u[j];
			n[k] += rot[k][j] * nl[j];
		}
	}
	return r * r / nu;
}

static int in_zone(const struct pearl_fit_rig *rig, const struct render_pearl *pearl,
		   const double p[3], const double n[3], double zone_cos)
{
	double v[3];

	for (int k = 0; k < 3; k++)
		v[k] = rig->camera.position_mm[k] - (pearl->position_mm[k] + p[k]);
	return normalize3(v) == 0 && dot3(n, v) >= zone_cos;
}

int pearl_fit_visible_blemish_density_zone(const struct pearl_fit_rig *rig,
					   const struct render_pearl *pearl, double zone_deg,
					   double *density_per_mm2)
{
	struct render_geometry g;
	double zc = cos(zone_deg * M_PI / 180), area = 0, chord, (*c)[3];
	int n, seen = 0, nq = 16384;

	if (!rig || !pearl || !density_per_mm2 || !(zone_deg > 0 && zone_deg <= 90) ||
	    render_geometry_check(pearl) || !(pearl->diameter_mm > 0) ||
	    !(pearl->blemish_radius_mm > 0))
		return -EINVAL;
	n = render_blemish_count(pearl);
	if (n < 0)
		return n;
	c = malloc(sizeof(*c) * (size_t)(n ? n : 1));
	if (!c)
		return -ENOMEM;
	render_blemish_centres(pearl, n, c);
	render_geometry_init(&g, pearl);
	/* the zone's area: Fibonacci directions over the pearl's own sphere (Swinbank & Purser
	 * 2006), dA = r² / (n·u) dΩ */
	for (int i = 0; i < nq; i++) {
		double z = 1 - (2.0 * i + 1) / nq, rho = sqrt(1 - z * z), phi = i * M_PI * (3 - sqrt(5.0));
		double u[3] = { rho * cos(phi), rho * sin(phi), z }, p[3], nn[3];
		double da = surface_at(&g, pearl->orientation, u, p, nn);

		if (in_zone(rig, pearl, p, nn, zc))
			area += da * 4 * M_PI / nq;
	}
	/* the spots the renderer draws (a spot lies on the surface where the pearl-frame point
	 * r(u) u / a comes within the spot's chord of its unit centre) with centres in the zone */
	chord = 2 * sin(pearl->blemish_radius_mm / (pearl->diameter_mm / 2) / 2);
	for (int i = 0; i < n; i++) {
		double p[3], nn[3], r;
		float uf[3] = { (float)c[i][0], (float)c[i][1], (float)c[i][2] }, gr[3];

		r = render_geometry_radius(&g, uf, gr);
		if (!(fabs(r / g.a_mm - 1) < chord))
			continue;
		surface_at(&g, pearl->orientation, c[i], p, nn);
		seen += in_zone(rig, pearl, p, nn, zc);
	}
	free(c);
	*density_per_mm2 = area > 0 ? seen / area : 0;
	return 0;
}

int pearl_fit_visible_blemish_density(const struct pearl_fit_rig *rig,
				      const struct render_pearl *pearl, double *density_per_mm2)
{
	struct pearl_fit_options o;

	pearl_fit_options_default(&o);
	return pearl_fit_visible_blemish_density_zone(rig, pearl, o.zone_deg, density_per_mm2);
}
