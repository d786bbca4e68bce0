/* Analysis-by-synthesis (issue 6): pearl_fit.h says what; this file and its parts say how.
 * This file: options, the fit's state and set-up, the checks on the frames and the steps
 * (fit_run, fit_smooth, pearl_fit). Its parts, sharing struct fit through
 * pearl_fit_private.h: pearl_fit_render.c (the model images), pearl_fit_linear.c (the linear
 * least squares), pearl_fit_search.c (roughness, blur, body, the nacre bank),
 * pearl_fit_shape.c (outline, lean, end-on, a drop's taper), pearl_fit_tilt.c (the grain's
 * tilt), pearl_fit_full_res.c (the tilt and the roughness again at full resolution),
 * pearl_fit_texture.c (the grain in the residual test), pearl_fit_uncertainty.c (the model's
 * value, the curvature), pearl_fit_blemish.c (spots), pearl_fit_truth.c (the model frame and
 * the blemish truth for the sim).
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
 * crowding toward the limb, the outline. The highlight and blur of every pixel are shaded
 * with the lobes widened by the spread of its geometric normal over its full-resolution
 * pixels (Toksvig: m'² = m² + var, render_specular_terms_widen), which is their mean; where
 * the rest curves (fit_fine_flag) and on the outline a pixel's model is the box average of
 * its full-resolution pixels, sampled as the renderer samples them (coverage and all), and
 * the outline's highlight too. Without either a lustrous pearl's roughness came out 14 %
 * high.
 *
 * What an evaluation renders: the components that do not depend on the roughness or the blur
 * (diffuse, interference, mirror: fit_render_static) once per geometry and tilt; per (ln m,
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
 * explains the residual through the model's response to a tilt (fit_tilt_step, three rounds
 * with the roughness refitted between); dropped when it does not explain 3 % of the residual.
 * The tilt field is split by scale (fit_tilt_split): its part smooth over the whole pearl (a
 * quadratic in the image) is a shape the model lacks — an off-round pearl fitted as a sphere
 * needs 0.03-0.16 rad of it, a sphere with grain below 0.01 plus 0.15 of the grain's rms — and
 * beyond shape_tilt_limit_rad the pearl is FIT_HIGH_RESIDUAL; the rest is the grain.
 * The misfit reported is plain least squares at the estimate; FIT_HIGH_RESIDUAL tests it
 * with each pixel's residuals weighed against the noise, a model error floor of
 * model_error_rel of each value, and the covariance of what the grain's tilt still unknown
 * would do to that pixel (fit_texture_directions: sigma points at ± the grain's rms; half of it
 * where the pixel has a tilt estimate, all where it has none) — a Mahalanobis distance, so
 * that what a tilt can do (move a glint, wobble a ring) is forgiven and what it cannot (a
 * colour the highlight does not have: a cast) is not (fit_chi2_texture). Tilt left unexplained
 * broadens the highlight, m_fit² = m² + 2 (κσ_t)², κ = 0.9 ± 0.3 measured on the sim's
 * spheres; the roughness reported has it taken out and its stderr gains the spread of κ:
 * where the grain's tilt is comparable to the roughness the luster cannot be told from the
 * grain, and the stderr says so (FIT_NOT_IDENTIFIABLE beyond identifiable_rel). Readings
 * within 3σ of the clip level are censored like clipped ones (their noise is cut off above).
 *
 * Known limits (measured, see the report of issue 6): heavy grain on a lustrous pearl
 * (tilt ≳ m) leaves a residual the tilt estimate does not remove, so such pearls come out
 * FIT_HIGH_RESIDUAL (or with a wide roughness stderr); the outline of a dark pearl against the
 * dark enclosure is faint, so its diameter rests on the shading; semi-baroque and baroque
 * shapes are not modelled (refused), and a drop seen within a few degrees of its axis (its
 * outline round to the pixels) is fitted as a sphere: one whose outline is a little less
 * round is searched as a drop seen near end-on (fit_search_end_on_drop). */
#include "pearl_fit.h"
#include "pearl_fit_private.h"
#include "jpeg_error.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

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

/* ---- the camera ------------------------------------------------------------------------- */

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

static const char *const fit_stage_name[FIT_STAGE_COUNT] = {
	"setup", "start", "geometry", "bank", "specular", "tilt", "tilt-spec", "full-res",
	"texture", "curvature", "blemishes", "end-on-drop", "rest"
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

void fit_rows_static_free(struct fit *f)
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

void fit_terms_free(struct fit *f)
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
void fit_terms_drop(struct fit *f)
{
	fit_terms_free(f);
	render_context_free(f->spec_ctx);
	f->spec_ctx = NULL;
}

/* Free the arrays sized by the window (not smp, which fit_sample_geometry owns). */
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
	free(f->curved_px);
	f->curved_px = NULL;
	f->curved_ok = false;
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
	fit_sample_cache_free(f);
	for (int k = 0; k < 4; k++) {
		free(f->best_img[k]);
		f->best_img[k] = NULL;
	}
	free(f->rows);
	free(f->clipped);
	f->clipped = NULL;
	free(f->lm_buf);
	f->lm_buf = NULL;
	f->lm_cap = 0;
	fit_rows_static_free(f);
	free(f->plain_idx);
	free(f->plain_smp);
	free(f->plain_var);
	f->plain_idx = NULL;
	f->plain_smp = NULL;
	f->plain_var = NULL;
	f->plain_cap = 0;
	free(f->edge_k);
	free(f->edge_sub);
	f->edge_k = NULL;
	f->edge_sub = NULL;
	f->edge_cap = f->nedge = 0;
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

void fit_free(struct fit *f)
{
	fit_terms_drop(f);
	fit_free_arrays(f);
	free(f->smp);
	render_colour_cache_free(f->colours);
	memset(f, 0, sizeof(*f));
}

/* An orthonormal frame whose third column is the unit vector u. */
void fit_frame_from_axis(const double u[3], double r[3][3])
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
	if (g->taper != 0) {
		p->shape = RENDER_SHAPE_DROP;
		p->taper = g->taper;
	}
	p->relief_seed = 1;
	memcpy(p->orientation, g->orient, sizeof(p->orientation));
	memcpy(p->position_mm, g->pos, sizeof(p->position_mm));
}

/* The scene the fit renders: the crop camera at the reduced pitch, every used LED at full
 * drive, a unit enclosure (so the mirror component is the Fresnel reflectance R). */
void fit_scene(const struct fit *f, const struct geom *g, unsigned mask,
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
	s->colour_cache = f->colours;
}

/* ---- set-up: frames, window, background ------------------------------------------------- */

/* The frames of the first, larger window alone (fit_setup): what the background and the
 * outline read (reduce_frames without the weights). */
static int alloc_frames(struct fit *f)
{
	f->y = malloc(sizeof(float) * (size_t)f->P * f->npx * 3);
	return f->y ? 0 : -ENOMEM;
}

/* Every array sized by the window. */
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
	f->curved_px = calloc((size_t)f->npx, 1);
	f->tilt = calloc(n3, sizeof(float));
	f->tex_dir = calloc((size_t)f->P * n3 * TEX_DIRS, sizeof(float));
	f->ngeo = calloc(n3, sizeof(float));
	if (!f->tilt || !f->tex_dir || !f->ngeo)
		return -ENOMEM;
	f->fine_smp = calloc((size_t)f->npx, sizeof(int));
	if (!f->fine_px || !f->curved_px || !f->fine_smp)
		return -ENOMEM;
	if (!f->y || !f->w || !f->region || !f->spx || !f->pix_smp || !f->shade || !f->cd ||
	    !f->ci || !f->chl || !f->cb || !f->cm || !f->pd || !f->pi || !f->phl || !f->pb)
		return -ENOMEM;
	return 0;
}

/* The sums per channel of the ds × ds readings of image img from (x, y), full-resolution
 * pixels, and whether any is at or above clip_at (reduce_frames). */
static inline __attribute__((always_inline)) void
block_sum(const struct image *img, int x, int y, int ds, double clip_at, double sum[3],
	  int clip[3])
{
	for (int v = 0; v < ds; v++) {
		const float *row = image_at(img, x, y + v);

		for (int u = 0; u < ds; u++, row += img->channels)
			for (int c = 0; c < 3; c++) {
				float r = row[img->channels >= 3 ? c : 0];

				sum[c] += r;
				clip[c] |= !(r < clip_at);
			}
	}
}

/* Box-average the crop of every fitted frame; a reduced value is clipped when any of its
 * full-resolution values is (or comes within 3σ of the clip). Weights from the noise model
 * of a mean of ds² values (none when f->w is not allocated). */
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
		float *y = f->y + (size_t)p * f->npx * 3;
		float *w = f->w ? f->w + (size_t)p * f->npx * 3 : NULL;
		const struct jpeg_error *je = in->jpeg_error[f->pat[p]];
		/* the JPEG's window sums, made once per block content and position */
		struct jpeg_error_windows jw;

		if (w && je)
			jpeg_error_windows_init(&jw, je, ds, f->x0 * ds, f->y0 * ds, f->cw * ds,
						f->ch * ds);
		for (int j = 0; j < f->ch; j++)
			for (int i = 0; i < f->cw; i++) {
				size_t o = ((size_t)j * f->cw + i) * 3;
				double sum[3] = { 0, 0, 0 };
				int clip[3] = { 0, 0, 0 };

				/* (the full resolution's one reading unrolled) */
				if (ds == 1)
					block_sum(img, f->x0 + i, f->y0 + j, 1, clip_at, sum, clip);
				else
					block_sum(img, (f->x0 + i) * ds, (f->y0 + j) * ds, ds,
						  clip_at, sum, clip);
				/* a JPEG frame's compression error over the ds × ds mean, given
				 * the sensor noise of one full-resolution reading (vg, vf are per
				 * ds² readings) */
				double xv[3] = { 0, 0, 0 };

				if (w && je) {
					double sn[3];

					for (int c = 0; c < 3; c++)
						sn[c] = ds * ds * (f->vg * fmax(sum[c] * inv, 0) +
								   f->vf);
					jpeg_error_windows_get(&jw, (f->x0 + i) * ds,
							       (f->y0 + j) * ds, sn, 1, xv);
				}
				/* (xv 0 without a JPEG: the noise model's variance + 0 is itself) */
				for (int c = 0; c < 3; c++) {
					double m = sum[c] * inv;

					y[o + c] = (float)m;
					if (w)
						w[o + c] = clip[c] || !isfinite(m) ? 0.0f :
							   (float)(1.0 / (f->vg * (m > 0 ? m : 0) +
									  f->vf + xv[c]));
				}
			}
		if (w && je)
			jpeg_error_windows_free(&jw);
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

				for (int j = 0; j < f->ch; j++) {
					/* a row within the band's rows: its band's two ends alone,
					 * in the same order */
					int gap0 = j >= band && j < f->ch - band ? band : f->cw;
					int gap1 = f->cw - band;

					for (int i = 0; i < f->cw; i++) {
						double v;

						if (i == gap0 && gap1 > gap0)
							i = gap1;
						v = y[((size_t)j * f->cw + i) * 3 + c];
						if (fabs(v - mean) > lim)
							continue;
						s += v;
						n++;
					}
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
	double r_out = *r, sd[PEARL_FIT_MAX_PATTERNS][3];

	if (!sum || !cnt) {
		free(sum);
		free(cnt);
		return;
	}
	/* the noise at each frame's background */
	for (int p = 0; p < f->P; p++)
		for (int k = 0; k < 3; k++)
			sd[p][k] = sqrt(f->vg * fmax(f->bg[p][k], 0) + f->vf);
	for (int j = 0; j < f->ch; j++)
		for (int i = 0; i < f->cw; i++) {
			double dx = i + 0.5 - c[0], dy = j + 0.5 - c[1], s = 0;
			int b = (int)sqrt(dx * dx + dy * dy), n = 0;

			for (int p = 0; p < f->P; p++)
				for (int k = 0; k < 3; k++) {
					size_t o = ((size_t)p * f->npx + (size_t)j * f->cw + i) * 3 + k;

					s += fabs(f->y[o] - f->bg[p][k]) / sd[p][k];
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
		fit_frame_from_axis(g->outline_axis, g->orient);
	} else {
		/* a round outline: its ellipse's major axis and ratio too, which the end-on drop's
		 * tilt starts from (fit_search_end_on_drop) */
		memcpy(g->outline_axis, major, sizeof(major));
		g->outline_ratio = m->minor_px > 0 && m->major_px > m->minor_px ?
				   m->major_px / m->minor_px : 1;
		for (int k = 0; k < 3; k++)
			g->orient[k][k] = 1;
	}
}

/* The largest radius of the model's outline over its equator's radius. */
static double outline_reach(const struct geom *g)
{
	return g->shape == RENDER_SHAPE_OVAL ? g->axis_ratio : 1;
}

int fit_setup(struct fit *f, const struct pearl_fit_input *in, struct geom *g0)
{
	const struct pearl_fit_rig *rig = f->rig;
	double dist, mm_per_px, cpx[2], depth, r_r, half, c[2], r_out, reach;
	int err;

	if (!f->colours && render_colour_cache_new(&f->colours))
		return -ENOMEM;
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
	err = alloc_frames(f);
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
	/* the window shrinks to the region's box: every later pass is over it, its frames
	 * reduced again (the same values as the larger window's) */
	{
		int bx0 = (int)floor(c[0] - f->region_r - 1), bx1 = (int)ceil(c[0] + f->region_r + 1);
		int by0 = (int)floor(c[1] - f->region_r - 1), by1 = (int)ceil(c[1] + f->region_r + 1);

		bx0 = bx0 < 0 ? 0 : bx0;
		by0 = by0 < 0 ? 0 : by0;
		bx1 = bx1 > f->cw ? f->cw : bx1;
		by1 = by1 > f->ch ? f->ch : by1;
		fit_free_arrays(f);
		f->x0 += bx0;
		f->y0 += by0;
		f->cw = bx1 - bx0;
		f->ch = by1 - by0;
		f->npx = f->cw * f->ch;
		c[0] -= bx0;
		c[1] -= by0;
		err = alloc_arrays(f);
		if (err)
			return err;
		reduce_frames(f, in);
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
				r = f->y[o] - fit_model_value(f, p, px, c);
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
						dm[a] = 0.5 * (fit_model_value(f, p, hi, c) -
							       fit_model_value(f, p, lo, c));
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

int fit_rig_ok(const struct pearl_fit_rig *rig)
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
	       o->grain_kappa_sd <= 2 && o->full_res_min_broadening >= 0 &&
	       o->drop_min_asymmetry >= 0 && o->ln_roughness_model_sd >= 0 &&
	       o->diameter_model_sd_mm >= 0 && o->diameter_model_sd_off_round_mm >= 0 &&
	       o->aragonite_model_sd_nm >= 0 && o->aragonite_model_sd_jpeg_nm >= 0 &&
	       o->end_on_drop_max_roundness >= 0 &&
	       o->end_on_drop_max_roundness <= 1 && o->end_on_drop_max_irregularity >= 0 &&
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

/* The share of the highlight's squared width the grain's tilt takes, (σ_t / m)², σ_t its
 * fine part's rms per axis (fit_tilt_split) and m the roughness fitted with it. */
static double grain_broadening(double sigma_t, double ln_m)
{
	double m = exp(ln_m);

	return sigma_t * sigma_t / (m * m);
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
	fit_set_body(f);
	stage_to(f, FIT_STAGE_START);
	err = fit_sample_geometry(f, g0);
	if (!err)
		err = fit_render_static(f);
	if (err)
		return err;
	/* a coarse scan over the luster range [0, 1], the growth from the luster control */
	for (int s = 0; s < nscan; s++) {
		lscan[s] = (double)s / (nscan - 1);
		cscan[s] = fit_eval_specular(f, ln_m_of_luster(lscan[s]), 1.2 - 0.9 * lscan[s]);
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
	fit_eval_specular(f, res_ln_m, res_growth);
	fit_body_from_albedo(f, 1);
	/* the outline before the roughness: the edge residual of a misplaced outline is what a
	 * wide blur would bend to cover */
	if (o->refine_geometry) {
		stage_to(f, FIT_STAGE_GEOMETRY);
		err = fit_search_geometry(f, GEOMETRY_EVALUATIONS, &chi);
		if (err)
			return err;
	}
	/* the lean, which only the shading tells, once the outline sits */
	if (o->fit_lean) {
		if (!o->refine_geometry)
			chi = fit_eval_geometry(f, &f->g);
		if (f->g.shape != RENDER_SHAPE_SPHERE)
			err = fit_search_lean(f, &chi);
		else if (f->try_end_on)
			err = fit_search_end_on(f, chi, &chi);
		if (err)
			return err;
	}
	stage_to(f, FIT_STAGE_BANK);
	err = fit_scan_bank(f, -1, t_nm, t_sd);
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
		err = fit_search_specular(f, ln_m_of_luster(lscan[s]), 1.2 - 0.9 * lscan[s],
				      o->max_evaluations / 2, 0, &chi);
		if (err)
			return err;
		if (chi < res_chi) {
			res_chi = chi;
			res_ln_m = f->ln_m;
			res_growth = f->growth;
		}
	}
	fit_eval_specular(f, res_ln_m, res_growth);
	fit_body_from_albedo(f, 0);
	/* the outline again with this shading, the nacre again at this roughness, then the
	 * body's brightness with the rest */
	if (o->refine_geometry) {
		stage_to(f, FIT_STAGE_GEOMETRY);
		err = fit_search_geometry(f, GEOMETRY_EVALUATIONS, &chi);
		if (err)
			return err;
	}
	/* the lean again, both spheroids: the first search's shading was far from the frames
	 * (its χ² hundreds of times the noise's), enough to place the lean but not always to
	 * tell an oval from a button */
	if (o->fit_lean) {
		if (!o->refine_geometry)
			chi = fit_eval_geometry(f, &f->g);
		err = f->g.end_on ? fit_refine_lean(f, chi, &chi) : fit_search_lean(f, &chi);
		/* then the drop's taper, with this shading (fit_search_taper) */
		if (!err)
			err = fit_search_taper(f, &chi);
		if (!err && f->try_end_on_drop && f->g.shape == RENDER_SHAPE_SPHERE) {
			stage_to(f, FIT_STAGE_END_ON_DROP);
			err = fit_search_end_on_drop(f, &chi);
		}
		if (err)
			return err;
	}
	stage_to(f, FIT_STAGE_BANK);
	err = fit_scan_bank(f, f->entry, t_nm, t_sd);
	stage_to(f, FIT_STAGE_SPECULAR);
	if (!err)
		err = fit_search_specular(f, f->ln_m, f->growth, o->max_evaluations / 2, 1, &chi);
	if (!err)
		fit_body_from_albedo(f, 0);
	return err;
}

/* The nacre again, by the residual test's chi-square (the texture's covariance at the grain
 * the first tilt step saw): on a grainy pearl the plain chi-square is the grain's texture
 * more than the rings, and can pick the wrong entry (a white pearl of 300 nm, grain 0.9,
 * read 310 nm: reduced chi-square 246 there against 704 at 300, but 11.6 against 2.0 with
 * the texture allowed for). The tilt steps after it then see the right rings. */
int fit_bank_by_texture(struct fit *f, double tilt_var, double *t_nm, double *t_sd)
{
	double sigma_t, broad_rad;
	int err;

	fit_tilt_split(f, tilt_var, &sigma_t, &broad_rad);
	if (!(sigma_t > 0))
		return 0;
	stage_to(f, FIT_STAGE_TEXTURE);
	err = fit_texture_directions(f, sigma_t);
	if (err)
		return err;
	f->bank_by_texture = 1;
	stage_to(f, FIT_STAGE_BANK);
	err = fit_scan_bank(f, f->entry, t_nm, t_sd);
	f->bank_by_texture = 0;
	return err;
}

/* A pearl called smooth (the first tilt step explained nothing) keeps its smooth fit's
 * roughness, which spots on or about the highlight bias: they dim it unevenly, and Huber's
 * weights take only part of that out (seed 15015's pearl 26, one spot: m 0.147 for 0.131,
 * ln m's standard error 0.001). On a grainy pearl the tilt stage's per-pixel tilt takes a
 * spot's dimming up. So with spots found and no tilt: the roughness search again with the
 * spots' pixels left out (f->excl), robust as the smooth fit was, then the misfit and the
 * curvature at the new estimate. */
static int refit_without_spots(struct fit *f, double *cov, int *npar)
{
	double chi;
	int err;

	stage_to(f, FIT_STAGE_SPECULAR);
	f->robust = f->opt->grain_normals;
	f->hold_x = 0;
	err = fit_search_specular(f, f->ln_m, f->growth, f->opt->max_evaluations / 3, 1, &chi);
	f->robust = 0;
	f->hold_x = 1;
	if (err)
		return err;
	fit_solve_linear(f);
	stage_to(f, FIT_STAGE_CURVATURE);
	err = fit_curvature(f, cov, npar);
	stage_to(f, FIT_STAGE_REST);
	return err;
}

/* The fit (pearl_fit.h): set-up, the smooth fit (robust while the grain is unknown), the
 * grain's tilt and the roughness with it, the curvature, the spots, and the verdict. */
static int fit_run(struct fit *f, const struct pearl_fit_input *input, struct pearl_fit_result *r)
{
	const struct pearl_fit_options *opt = f->opt;
	struct geom g0;
	double t_nm = NAN, t_sd = INFINITY, cov[NPAR_MAX * NPAR_MAX], dof, tilt_var = 0, sigma_t = 0;
	double m, scale, zone_area = 0, chi2_tex, ln_m_sd, shape_limit, t_model_sd;
	int err, npar, spots = 0;
	bool jpeg = false;
	double luma_scale = 0;

	err = fit_setup(f, input, &g0);
	if (!err)
		err = fit_sample_geometry(f, &g0);
	if (err)
		return err;
	for (int p = 0; p < f->P; p++) {
		const struct jpeg_error *je = input->jpeg_error[f->pat[p]];

		if (je) {
			jpeg = true;
			luma_scale = fmax(luma_scale, je->luma_scale);
		}
	}
	r->jpeg_frames = jpeg;
	r->jpeg_luma_scale = luma_scale;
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
	 * highlight's own values too (fit_tilt_step), until a roughness search moves ln m by
	 * less than TILT_CONVERGED_LN_M: on a lustrous grainy pearl each step's tilt sharpens the
	 * highlight and the sharper highlight needs more tilt, and five steps had left seed
	 * 17017's pearl 14 (m 0.061) at 0.088, still falling 5 % a step (ten: 0.078) */
	f->robust = opt->grain_normals;
	r->roughness_full_res = f->ds < 2;
	err = fit_smooth(f, &g0, &t_nm, &t_sd);
	for (int it = 0; !err && opt->grain_normals && it < TILT_STEPS_MAX; it++) {
		double chi0 = f->chi2, ln_m0 = f->ln_m, chi;
		long npx = 0;

		stage_to(f, FIT_STAGE_TILT);
		err = fit_tilt_step(f, it > 0, &tilt_var, &npx);
		if (err)
			break;
		if (it == 0 && !(f->chi2 < 0.97 * chi0) &&
		    !(fit_tilt_rms(f, tilt_var) > 2 * sqrt(tilt_var))) {
			/* the tilt explains nothing and is no more than its noise: a smooth
			 * pearl, and the tilt only noise */
			memset(f->tilt, 0, sizeof(float) * 3 * (size_t)f->npx);
			err = fit_tilt_render(f);
			tilt_var = 0;
			break;
		}
		/* the roughness with this tilt (a better highlight gives a better tilt next) */
		stage_to(f, FIT_STAGE_TILT_SPEC);
		err = fit_search_specular(f, f->ln_m, f->growth, opt->max_evaluations / 3, 1, &chi);
		if (!err && it == 0)
			err = fit_bank_by_texture(f, tilt_var, &t_nm, &t_sd);
		if (it + 1 >= TILT_STEPS_MIN && fabs(f->ln_m - ln_m0) < TILT_CONVERGED_LN_M)
			break;
	}
	/* the grain is the tilt's fine part; a smooth part is a shape the model lacks (the
	 * full-resolution refit below leaves f's tilt as it is) */
	if (!err)
		fit_tilt_split(f, tilt_var, &sigma_t, &r->shape_tilt_rad);
	/* the grain's tilt and the roughness again at full resolution (grain_full_res) where the
	 * grain's broadening is a part of the highlight's width that can move the roughness
	 * (pearl_fit_options.full_res_min_broadening); the rest of the fit keeps its
	 * resolution. Not on JPEG frames: the detail within a block of the downsample that
	 * the refit reads is what the compression quantised away (seed 14014's pearl 10 under
	 * JPEG 85: m 0.060 at the downsample, 0.045 or 0.034 after the refit as the frames'
	 * last bits differ, truth 0.059) */
	if (!err && opt->grain_full_res && !jpeg && tilt_var > 0 &&
	    grain_broadening(sigma_t, f->ln_m) >= opt->full_res_min_broadening) {
		double ln_m_full, growth_full;
		int done;

		stage_to(f, FIT_STAGE_FULL_RES);
		done = fit_grain_full_res(f, input, &ln_m_full, &growth_full);
		if (done < 0) {
			err = done;
		} else if (done == 0) {
			fit_eval_specular(f, ln_m_full, growth_full);
			err = f->err;
			r->roughness_full_res = true;
		}
	}
	if (err)
		return err;
	stage_to(f, FIT_STAGE_REST);
	/* the misfit reported: plain least squares at the (robust) estimate */
	f->robust = 0;
	f->hold_x = 1;
	fit_solve_linear(f);
	stage_to(f, FIT_STAGE_CURVATURE);
	err = fit_curvature(f, cov, &npar);
	stage_to(f, FIT_STAGE_TEXTURE);
	if (!err)
		err = fit_texture_directions(f, sigma_t);
	stage_to(f, FIT_STAGE_BLEMISHES);
	if (!err)
		err = fit_estimate_blemishes(f, cos(opt->zone_deg * M_PI / 180), sigma_t > 0,
					     &spots, &zone_area);
	stage_to(f, FIT_STAGE_REST);
	if (!err && spots > 0 && !(tilt_var > 0))
		err = refit_without_spots(f, cov, &npar);
	if (err)
		return err;
	if (spots > 0)
		fit_solve_linear(f); /* the chi-square without the spots' pixels (x held) */

	dof = (double)(f->nval - npar - 1);
	r->reduced_chi2 = dof > 0 ? f->chi2 / dof : NAN;
	chi2_tex = fit_chi2_texture(f);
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
		double k, k_sd, m_lo, m_hi, sys;

		pearl_fit_grain_kappa(opt, luma_scale, &k, &k_sd);
		r->grain_kappa = k;
		r->grain_kappa_sd = k_sd;
		m_lo = roughness_less_grain(m, sigma_t, k + k_sd);
		m_hi = roughness_less_grain(m, sigma_t, fmax(0, k - k_sd));
		sys = 0.5 * log(m_hi / m_lo);

		/* the grain's broadening the whole of the highlight's width (the floor): no
		 * roughness is left to tell, so none is identifiable (κ's spread, floored at
		 * both ends, would otherwise read as no error at all) */
		if (!(m * m - 2 * (k * sigma_t) * (k * sigma_t) > m * m / 16))
			sys = INFINITY;
		m = roughness_less_grain(m, sigma_t, k);
		r->param[FIT_DIAMETER_MM].value = f->g.diameter;
		/* the curvature's and the model's error, independent */
		r->param[FIT_DIAMETER_MM].stderr_ =
			hypot(scale * sqrt(cov[(nl + 4) * npar + nl + 4]),
			      f->g.shape == RENDER_SHAPE_SPHERE ? opt->diameter_model_sd_mm :
								   opt->diameter_model_sd_off_round_mm);
		for (int c = 0; c < 3; c++) {
			r->param[FIT_ALBEDO_R + c].value = f->x[c];
			r->param[FIT_ALBEDO_R + c].stderr_ = scale * sqrt(cov[c * npar + c]);
		}
		r->param[FIT_INTERFERENCE_STRENGTH].value = f->x[3];
		r->param[FIT_INTERFERENCE_STRENGTH].stderr_ = scale * sqrt(cov[3 * npar + 3]);
		r->param[FIT_BLUR_STRENGTH].value = f->x[4];
		r->param[FIT_BLUR_STRENGTH].stderr_ = scale * sqrt(cov[4 * npar + 4]);
		r->param[FIT_ARAGONITE_NM].value = t_nm;
		/* the model's error, the larger on JPEG frames */
		t_model_sd = jpeg ? opt->aragonite_model_sd_jpeg_nm : opt->aragonite_model_sd_nm;
		r->param[FIT_ARAGONITE_NM].stderr_ = hypot(scale * t_sd, t_model_sd);
		/* the curvature's, κ's spread and the model's error, independent */
		ln_m_sd = scale * sqrt(cov[nl * npar + nl]);
		r->ln_roughness_stderr = sqrt(ln_m_sd * ln_m_sd + sys * sys +
					      opt->ln_roughness_model_sd * opt->ln_roughness_model_sd);
		r->roughness_fit_m = exp(f->ln_m);
		r->param[FIT_ROUGHNESS_M].value = m;
		r->param[FIT_ROUGHNESS_M].stderr_ = m * r->ln_roughness_stderr;
		r->param[FIT_BLUR_GROWTH].value = f->growth;
		r->param[FIT_BLUR_GROWTH].stderr_ = scale * sqrt(cov[(nl + 1) * npar + nl + 1]);
		r->highlight_scale = f->x[5];
	}
	{
		double c = fit_noise_gradient_rms();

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

		fit_view_dir(f, f->g.pos, view);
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
	} else if (f->end_on_moved_mm > END_ON_SETTLED_MM) {
		set_status(r, FIT_NOT_IDENTIFIABLE,
			   "seen near end-on: the frames leave the diameter free along the shape "
			   "(ratio, taper, tilt); its last refinement moved it %.3f mm (limit %.3f)",
			   f->end_on_moved_mm, END_ON_SETTLED_MM);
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
 * round outline's spheroid seen along its axis is searched (and on a smooth one less round
 * than end_on_drop_max_roundness its drop too, whatever try_end_on). *again: the fit took a sphere
 * and the verdict refused it for its shape, or without try_end_on took an end-on spheroid or
 * drop (fit_search_end_on_drop) that is not graded: the second fit's end-on spheroid, from
 * the first geometry search on, may be. Returns fit_run's error. */
static int fit_once(const struct pearl_fit_rig *rig, const struct nacre_bank *bank,
		    const struct pearl_fit_options *opt, const struct pearl_fit_input *input,
		    bool try_end_on, struct pearl_fit_result *r, bool *again)
{
	struct fit f;
	int err;

	memset(&f, 0, sizeof(f));
	f.rig = rig;
	f.bank = bank;
	f.opt = opt;
	f.try_end_on = try_end_on;
	f.try_taper = input->measurement.asymmetry >= opt->drop_min_asymmetry;
	f.try_end_on_drop = input->measurement.roundness < opt->end_on_drop_max_roundness &&
			    input->measurement.outline_irregularity <
				    opt->end_on_drop_max_irregularity;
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
	*again = !err && ((f.shape_refused && f.g.shape == RENDER_SHAPE_SPHERE) ||
			  (!try_end_on && f.g.end_on && r->status != FIT_OK));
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
	if (!options_ok(&opt) || !fit_rig_ok(rig) || bank->count < 0 ||
	    bank->count > PEARL_FIT_MAX_BANK || input->frame_count < 0 ||
	    input->frame_count > PEARL_FIT_MAX_PATTERNS)
		return -EINVAL;
	if (input_usable(rig, bank, input, r)) {
		bool again;

		err = fit_once(rig, bank, &opt, input, false, r, &again);
		/* a round outline the sphere does not explain in shape: it may be a spheroid
		 * seen along its axis, searched only then (the search's extra freedom would
		 * otherwise trade a sphere's shape against its roughness early in the fit);
		 * its fit is taken when it is graded (and so where the first fit's end-on
		 * spheroid or drop is not) */
		if (!err && opt.fit_lean && again) {
			struct pearl_fit_result *r2 = malloc(sizeof(*r2));

			if (!r2)
				return -ENOMEM;
			result_init(r2);
			err = fit_once(rig, bank, &opt, input, true, r2, &again);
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
