/* The fit's private state and the functions its files share (core/pearl_fit*.c). Nothing
 * outside the fit includes this: pearl_fit.h is the interface. */
#ifndef PEARLRIG_PEARL_FIT_PRIVATE_H
#define PEARLRIG_PEARL_FIT_PRIVATE_H

#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <string.h>

#include "pearl_fit.h"
#include "render.h"

/* κ of the grain's broadening under config/sim.ini's plan: the rms the truth implies with the
 * tilt steps run until the roughness settles (TILT_STEPS_MIN..MAX) at the downsample, with the
 * outline's coverage exact and Levenberg–Marquardt's searches (roughness_gauss_newton): 0.441,
 * 0.485, 0.411, sd 0.19, 0.26, 0.20 (evaluate --count 60, seeds 3003, 2024, 1001; pooled rms
 * 0.448; held out, 23023, 0.435). With the count of 4 × 4 covered sub-rays and BOBYQA's
 * searches it was 0.54, 0.53, 0.55, 0.45, sd 0.27, 0.29, 0.27, 0.25 (seeds 3003, 2024, 1001,
 * 14014): κ 0.5. With five steps and the refit at full resolution (grain_full_res) it was 0.40,
 * 0.34, 0.42, sd 0.29, 0.24, 0.30 (--count 80, seeds 3003, 2024, 1001), with five steps
 * alone 0.55–0.61; 0.9 ± 0.3 when the highlight's values were left out of the tilt (the
 * theory's 1 were the highlight's whole tilt unexplained) */
#define GRAIN_KAPPA 0.45
#define GRAIN_KAPPA_SD 0.3
/* ... and on JPEG frames (never refitted) κ² grows by GRAIN_KAPPA_JPEG_GAIN per unit of the
 * luma table's scale beyond GRAIN_KAPPA_JPEG_ONSET (jpeg_error.luma_scale: 0.1 at IJG quality
 * 95, 0.3 at 85, 0.5 at 75, 0.8 at 60), its spread in proportion: the rms the truth implies on
 * seeds 14014 and 16016 (evaluate --count 60) 0.45, 0.53 plain; 0.51, 0.50 at jpeg:95; 0.63,
 * 0.65 at 85; 0.76 (14014) at 75; 0.95, 1.00 at 60; at 85 also 0.76, 0.67, 0.84, 0.84 on seeds
 * 3003, 2024, 1001, 17017 (docs/model.md, "JPEG and the grain") */
#define GRAIN_KAPPA_JPEG_GAIN 1.2
#define GRAIN_KAPPA_JPEG_ONSET 0.1
/* The roughness' model error: the standard error of ln m that the curvature and κ's spread do
 * not hold, added in quadrature. Its maximum likelihood over the 182 graded pearls of evaluate
 * --count 60, seeds 3003, 2024, 1001, 14014 (ln m's error against the stderr reported without
 * it): 0.015, 95 % interval 0.013-0.018. Without it a fifth of them claimed stderrs below
 * 0.005, some 1e-5, for errors of 0.01-0.07 (docs/model.md, "The model's errors") */
#define LN_ROUGHNESS_MODEL_SD 0.015
/* ... and the diameter's and the aragonite thickness's, measured the same way on the same
 * seeds (179 graded pearls): the diameter's 0.0073 mm (95 % 0.0065-0.0081) on the 146 fitted
 * as spheres and 0.071 mm (0.057-0.092) on the 33 fitted as spheroids or drops (a few whose
 * shape the model misses, 0.2 mm off: the end-on drop), the aragonite's 1.23 nm (1.10-1.38;
 * the bank's 10 nm steps). Without them the curvature's stderrs were 250-1850 times short of
 * the diameter's errors (rms of error / stderr) and 115-185 times of the aragonite's
 * (docs/model.md, "The model's errors") */
#define DIAMETER_MODEL_SD_MM 0.007
#define DIAMETER_MODEL_SD_OFF_ROUND_MM 0.07
#define ARAGONITE_MODEL_SD_NM 1.2
#define ARAGONITE_MODEL_SD_JPEG_NM 1.5 /* ... on JPEG frames */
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
/* the spheroid's lean out of the image plane (fit_search_lean): a grid of 10° steps to ±70°, its
 * best refined to 0.2°; a spheroid's ratio between 0.4 and 2.5 (the sim's 0.65–1.35) */
#define LEAN_STEP_RAD (10 * M_PI / 180)
#define LEAN_MAX_RAD (70 * M_PI / 180)
#define LEAN_XTOL_RAD (0.2 * M_PI / 180)
#define LEAN_REFINE_EVALUATIONS 10
#define LEAN_RATIO_MIN 0.4
#define LEAN_RATIO_MAX 2.5
/* a round silhouette's spheroid seen along its axis (fit_search_end_on): probed at these ratios,
 * then ratio and the axis's tilt (up to 0.5, 27°) refined with this budget */
#define END_ON_PROBE_OBLATE 0.8
#define END_ON_PROBE_PROLATE 1.25
#define END_ON_TILT_MAX 0.5
#define END_ON_XTOL 0.002
#define END_ON_EVALUATIONS 30
/* a spheroid or drop seen near end-on (fit_search_end_on_drop) whose diameter its last
 * refinement moved more than this is not graded: half issue 6's 0.1 mm diameter target
 * (tests/sim/test_pearl_fit.c's check_fit bound) */
#define END_ON_SETTLED_MM 0.05
/* tilt steps, each followed by the roughness search: at least TILT_STEPS_MIN, then until a
 * search moves ln m by less than TILT_CONVERGED_LN_M, at most TILT_STEPS_MAX (the tilt and
 * the roughness converge together: a sharper highlight needs more tilt, which sharpens it) */
#define TILT_STEPS_MIN 3
#define TILT_STEPS_MAX 10
#define TILT_CONVERGED_LN_M 0.01

/* ---- small vector helpers --------------------------------------------------------------- */

static inline double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static inline void cross3(const double a[3], const double b[3], double c[3])
{
	c[0] = a[1] * b[2] - a[2] * b[1];
	c[1] = a[2] * b[0] - a[0] * b[2];
	c[2] = a[0] * b[1] - a[1] * b[0];
}

static inline int normalize3(double v[3])
{
	double n = sqrt(dot3(v, v));

	if (!(n > 0))
		return -1;
	for (int k = 0; k < 3; k++)
		v[k] /= n;
	return 0;
}
/* The pinhole camera's basis, as render.c builds it: back toward the camera, right, up. */
struct cam_basis {
	double pos[3], back[3], right[3], up[3];
	double focal_mm, pitch_mm; /* full-frame pitch */
	double pp[2];              /* principal point, full-frame pixels */
};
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
	/* a drop: the spheroid tapered along its axis (orient's third column), r(u) = r_s(u)
	 * (1 + taper u_z) as render.h's RENDER_SHAPE_DROP; 0 the spheroid (geom_taper) */
	double taper;
};

/* A clipped value of fit_solve_linear's: pattern, sample, channel. */
struct clipped_value {
	int p, i, c;
};

/* The fit's stages, timed when PEARLRIG_FIT_STAGES is set (a line a pearl on stderr). */
enum fit_stage {
	FIT_STAGE_SETUP,      /* fit_setup, the first samples, the saturation check */
	FIT_STAGE_START,      /* fit_smooth's static images and coarse roughness scan */
	FIT_STAGE_GEOMETRY,   /* fit_search_geometry */
	FIT_STAGE_BANK,       /* fit_scan_bank (bank_by_texture's included) */
	FIT_STAGE_SPECULAR,   /* fit_smooth's roughness searches */
	FIT_STAGE_TILT,       /* fit_tilt_step */
	FIT_STAGE_TILT_SPEC,  /* the roughness search after each tilt step */
	FIT_STAGE_FULL_RES,   /* grain_full_res */
	FIT_STAGE_TEXTURE,    /* fit_texture_directions (bank_by_texture's and the final one) */
	FIT_STAGE_CURVATURE,  /* curvature */
	FIT_STAGE_BLEMISHES,  /* fit_estimate_blemishes */
	FIT_STAGE_END_ON_DROP, /* fit_search_end_on_drop */
	FIT_STAGE_REST,       /* the rest: solves, the verdict */
	FIT_STAGE_COUNT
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
					     * grain still unknown (fit_texture_directions; by
					     * sample) */
	float *ngeo;                        /* [npx][3] each sample's geometric (untilted) normal */
	float *cd, *ci, *chl, *cb, *cm;     /* per LED group [G][npx*3]; mirror [npx*3] */
	float *pd, *pi, *phl, *pb;          /* per fitted pattern [P][npx*3] */
	/* box-filtered pixels: where the model curves within a pixel, the point-sampled model
	 * differs from the box-averaged frames (a Gaussian's tail at 2σ is 1/24 h² f'' ≈ 13 %
	 * brighter averaged over a pixel of σ/2), so there the static components are the mean
	 * of ds² sub-samples at the full-resolution pixel centres, and on the outline the
	 * highlight and blur too (elsewhere their lobes are widened instead: shade_leds) */
	unsigned char *fine_px;             /* [npx] */
	/* the pixels the untilted model of geometry curved_g curves within (fit_fine_flag) */
	unsigned char *curved_px;           /* [npx] */
	struct geom curved_g;
	bool curved_ok;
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
	int robust;                         /* Huber weights in the linear solve
					     * (fit_solve_linear) */
	int hold_x;                         /* fit_solve_linear: keep x, only the chi-square */
	int bank_by_texture;                /* bank_chi2 scores by fit_chi2_texture */
	bool try_end_on;                    /* a round outline's spheroid seen along its axis is
					     * searched (fit_search_end_on) */
	bool try_taper;                     /* an elongated outline's drop is searched
					     * (fit_search_taper): the station's outline is
					     * skewed */
	bool try_end_on_drop;               /* a round outline's drop seen near end-on is
					     * searched (fit_search_end_on_drop) */
	double end_on_moved_mm;             /* ... and the diameter's change in the last round
					     * of the spheroid or drop it took */
	bool shape_refused;                 /* the verdict: the tilt field's smooth part beyond
					     * the shape's limit */
	float *rows;                        /* fit_solve_linear's rows */
	size_t rows_cap;
	struct clipped_value *clipped;      /* fit_solve_linear's clipped values */
	/* what fit_solve_linear's rows take that the roughness, blur and body leave alone (the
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
	float *plain_var;                   /* their normals' variance over the pixel (rad²) */
	int plain_cap;
	/* shade_leds: the box-filtered pixels whose highlight and blur are still their
	 * sub-samples' mean, the outline's (k into the fine_ arrays), and those sub-samples */
	int *edge_k, nedge, edge_cap;
	struct render_sample *edge_sub;
	/* the highlight's and blur's terms of the samples as they are (render_specular_terms),
	 * per LED group, of the plain samples [0] and the outline's sub-samples [1]: made
	 * by the first specular render after the samples change, freed where they change
	 * (fit_sample_geometry_in, fine_build) and by fit_render_static, which follows every
	 * change of their normals (fit_tilt_samples, fit_texture_directions) */
	struct render_specular_terms *terms[PEARL_FIT_MAX_LEDS][2];
	int terms_ok;
	/* the specular renders' context, for the geometry and the entry spec_entry: a new
	 * roughness, blur or body makes its lobes again (render_context_respecular) */
	struct render_context *spec_ctx;
	int spec_entry;
	/* the LEDs' colours under the bank's tables, for every context the fit prepares
	 * (fit_scene; render.h's render_colour_cache) */
	struct render_colour_cache *colours;
	/* the state the specular images (chl, cb, phl, pb) were rendered at: ln m, growth, the
	 * body tint and the entry; spec_ok while the samples are those they were made of
	 * (cleared with the terms) and no other render wrote them */
	int spec_ok, spec_at_entry;
	double spec_at[5];
	/* fit_search_specular: the images of the best point so far (swapped with the current ones,
	 * not copied) and that point */
	float *best_img[4];
	int best_on, best_ok;
	double best_chi, best_x[3], best_at[5];
	/* fit_solve_linear: when z_out is set, every row's and clipped value's normalised residual
	 * into it (z_n of them, the rows' z_n_rows first, their padding as 0), for the roughness search's Jacobian;
	 * lm_buf that search's residual vectors (lm_cap floats each, LM_BUFFERS of them) */
	float *z_out, *lm_buf;
	size_t z_n, z_n_rows, lm_cap;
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

/* The model at value (pattern p, pixel px, channel c) with the current images and linear
 * parameters: value_row's sum without the other channels' albedo terms (0 × x ≥ 0 adds
 * +0); the background where the pixel has no sample. Inline: the fit's loops over values
 * call it millions of times. */
static inline double fit_model_value(const struct fit *f, int p, int px, int c)
{
	int i = f->pix_smp[px];
	size_t o;
	double a, fa, bg, m;

	if (i < 0)
		return f->bg[p][c];
	o = ((size_t)p * f->npx + i) * 3 + c;
	a = f->smp[i].coverage;
	fa = f->F[p] * a;
	bg = f->bg[p][c];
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

/* The images a static and a specular render write (fit_render_static, fit_render_specular):
 * their samples' values, per LED group or pattern, to buf (save) or back from it; buf of
 * fit_images_size floats. */
static inline size_t fit_images_size(const struct fit *f)
{
	return (size_t)(4 * f->G + 1 + 4 * f->P) * f->ns * 3;
}

static inline void fit_images_keep(struct fit *f, float *buf, int save)
{
	float *const img[9] = { f->cd, f->ci, f->chl, f->cb, f->cm, f->pd, f->pi, f->phl, f->pb };
	const int blocks[9] = { f->G, f->G, f->G, f->G, 1, f->P, f->P, f->P, f->P };
	size_t n3 = (size_t)f->npx * 3, m = (size_t)f->ns * 3;

	for (int k = 0; k < 9; k++)
		for (int b = 0; b < blocks[k]; b++, buf += m) {
			float *a = img[k] + b * n3;

			memcpy(save ? buf : a, save ? a : buf, sizeof(float) * m);
		}
}

/* fit_spd_invert for n = 3 (the blemish planes' normal matrix, per value and window): its
 * operations in its order, so bit for bit the same; reads the lower triangle. 0 or -1. */
static inline int fit_spd_invert3(double a[9])
{
	double l00, l10, l11, l20, l21, l22, s;

	s = a[0];
	if (!(s > 0))
		return -1;
	l00 = sqrt(s);
	l10 = a[3] / l00;
	s = a[4] - l10 * l10;
	if (!(s > 0))
		return -1;
	l11 = sqrt(s);
	l20 = a[6] / l00;
	l21 = (a[7] - l20 * l10) / l11;
	s = a[8] - l20 * l20 - l21 * l21;
	if (!(s > 0))
		return -1;
	l22 = sqrt(s);
	/* the columns of L⁻¹ forward, then back through Lᵀ */
	for (int col = 0; col < 3; col++) {
		double y0 = (double)(col == 0) / l00;
		double y1 = ((double)(col == 1) - l10 * y0) / l11;
		double y2 = ((double)(col == 2) - l20 * y0 - l21 * y1) / l22;

		y2 = y2 / l22;
		y1 = (y1 - l21 * y2) / l11;
		y0 = (y0 - l10 * y1 - l20 * y2) / l00;
		a[col] = y0;
		a[3 + col] = y1;
		a[6 + col] = y2;
	}
	return 0;
}

/* ---- the fit's functions, by the file that defines them -------------------------------- */

/* pearl_fit.c */
int fit_setup(struct fit *f, const struct pearl_fit_input *in, struct geom *g0);
void fit_free(struct fit *f);
void fit_rows_static_free(struct fit *f);
void fit_terms_free(struct fit *f);
void fit_terms_drop(struct fit *f);
void fit_frame_from_axis(const double u[3], double r[3][3]);
void fit_scene(const struct fit *f, const struct geom *g, unsigned mask,
	       struct render_scene *s);
int fit_rig_ok(const struct pearl_fit_rig *rig);
int fit_bank_by_texture(struct fit *f, double tilt_var, double *t_nm, double *t_sd);

/* pearl_fit_render.c */
int fit_sample_geometry(struct fit *f, const struct geom *g);
void fit_sample_cache_free(struct fit *f);
int fit_sample_geometry_in(struct fit *f, const struct geom *g, const unsigned char *only);
int fit_fine_flag(struct fit *f);
int fit_render_static(struct fit *f);
int fit_render_interference(struct fit *f);
int fit_render_highlight(struct fit *f);
int fit_spec_current(const struct fit *f);
int fit_render_specular(struct fit *f);

/* pearl_fit_linear.c */
void fit_solve_linear(struct fit *f);

/* pearl_fit_search.c */
void fit_set_body(struct fit *f);
void fit_body_from_albedo(struct fit *f, int guess_brightness);
double fit_eval_specular(struct fit *f, double ln_m, double growth);
int fit_search_specular(struct fit *f, double ln_m0, double growth0, int budget,
		    int with_body, double *best);
int fit_scan_bank(struct fit *f, int near, double *t_nm, double *t_stderr);

/* pearl_fit_shape.c */
void fit_geom_at(const struct fit *f, const struct geom *base, double u, double v, double d,
	     struct geom *g);
double fit_eval_geometry(struct fit *f, const struct geom *g);
int fit_search_geometry(struct fit *f, int budget, double *best);
void fit_view_dir(const struct fit *f, const double pos_mm[3], double v[3]);
int fit_search_end_on(struct fit *f, double chi_sphere, double *best);
int fit_search_lean(struct fit *f, double *best);
int fit_refine_lean(struct fit *f, double chi_now, double *best);
int fit_search_taper(struct fit *f, double *best);
int fit_search_end_on_drop(struct fit *f, double *best);

/* pearl_fit_tilt.c */
void fit_model_samples(const struct fit *f, float *m);
void fit_tilt_samples(struct fit *f, int a, double eps);
int fit_tilt_render(struct fit *f);
int fit_tilt_step(struct fit *f, bool with_highlight, double *var_mean, long *npix);
int fit_tilt_step_unsolved(struct fit *f, bool with_highlight, double *var_mean, long *npix);
double fit_tilt_rms(const struct fit *f, double var_noise);
void fit_tilt_split(const struct fit *f, double var_noise, double *fine_rad, double *broad_rad);

/* pearl_fit_uncertainty.c */
int fit_spd_invert(double *a, int n);
int fit_curvature(struct fit *f, double *cov, int *npar);
/* tests: the closing stages as they were (curvature's estimate and texture's images rendered
 * again, not kept; the blemishes' second search run without candidates, each spot window's
 * plane sums its own, not from row sums) */
extern int fit_post_direct;

/* pearl_fit_texture.c */
double fit_noise_gradient_rms(void);
int fit_texture_directions(struct fit *f, double sigma_t);
double fit_chi2_texture(const struct fit *f);

double fit_texture_variance(const struct fit *f, size_t q);

/* pearl_fit_full_res.c */
int fit_grain_full_res(struct fit *f, const struct pearl_fit_input *in, double *ln_m,
		   double *growth);

/* pearl_fit_blemish.c */
int fit_estimate_blemishes(struct fit *f, double zone_cos, bool untilt, int *count,
		       double *area_mm2);

#endif
