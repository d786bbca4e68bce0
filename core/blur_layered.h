/* The fast blur model: the paper's layered Beckmann approximation as a pure function, and its
 * least-squares fit to a Monte Carlo table (subsurface_mc.h). ../shared/MODEL.md, method 2:
 *
 *   f(l, v) = Σ_{i=1..N} w_i ρ^{i/N} D_{m_i}(h) G(l, v) / (4 cos θ_l cos θ_v),
 *   m_i = m (1 + growth i),  w_i ∝ decay^i,  Σ w_i = strength,
 *
 * D Beckmann normalised so ∫ D cos δ dω = 1, G = G1(l) G1(v) the Smith–Beckmann shadowing of
 * the widest lobe m_N (Walter et al. 2007 eq. 27, as core/render.c does: it keeps every lobe
 * within the energy it receives), ρ the body albedo (1 for the grey BRDF comparison). */
#ifndef PEARLRIG_BLUR_LAYERED_H
#define PEARLRIG_BLUR_LAYERED_H

#include "render.h"
#include "subsurface_mc.h"

#define BLUR_LAYERED_MAX_LAYERS 32

struct blur_layered_params {
	int layers;      /* N, 1 .. BLUR_LAYERED_MAX_LAYERS */
	double growth;   /* >= 0 */
	double decay;    /* > 0 */
	double strength; /* >= 0 */
	double m;        /* Beckmann width of the surface, > 0 */
};

void blur_layered_from_render(const struct render_blur *blur, double m,
			      struct blur_layered_params *p);

/* Returns 0 or -EINVAL. */
int blur_layered_validate(const struct blur_layered_params *p);

/* f(l, v) in 1/sr for unit l (toward the light) and v (toward the viewer), z the normal; 0
 * below the horizon. rho: the albedo of one channel. */
double blur_layered_brdf(const struct blur_layered_params *p, const double l[3],
			 const double v[3], double rho);

/* The model binned like a Monte Carlo table (same params layout, θ_in rows, bins): the
 * cosine-weighted bin mean from sub × sub samples per bin. out has the table's cell count. */
int blur_layered_fill_table(const struct blur_layered_params *p,
			    const struct subsurface_mc_params *layout, int sub, double *out);

/* Relative L2 residuals ‖f − f_mc‖ / ‖f_mc‖ over the bins in the projected-solid-angle measure
 * (Σ over bins of (f − f_mc)² ∫_bin cos dω), per θ_in row and overall. */
struct blur_layered_fit_result {
	struct blur_layered_params params;
	double residual[SUBSURFACE_MC_MAX_THETA_IN];
	double residual_all;
	int evaluations;
	int nlopt_status;
};

struct blur_layered_fit_options {
	int fit_m;        /* also fit m (else it stays start->m) */
	int theta_in_row; /* fit this row only; −1: every row */
	int sub;          /* sub × sub samples per bin, >= 1 */
	int max_evaluations;
};

void blur_layered_fit_options_default(struct blur_layered_fit_options *o);

/* Residuals of p against table (into r->residual, r->residual_all; r->params = *p). */
int blur_layered_residual(const struct blur_layered_params *p,
			  const struct subsurface_mc_table *table, int sub,
			  struct blur_layered_fit_result *r);

/* Fit growth, decay, strength (and m) by least squares in the same measure with NLopt's
 * derivative-free, bounded LN_BOBYQA (growth [0, 20], decay [0.02, 5], strength [0, 5],
 * m [0.005, 2]), starting from start (layers fixed). Plain (unweighted) least squares: the
 * stderr is not used. Returns 0, -EINVAL, -ENOMEM, -EIO (NLopt failed). */
int blur_layered_fit(const struct subsurface_mc_table *table,
		     const struct blur_layered_params *start,
		     const struct blur_layered_fit_options *opt, struct blur_layered_fit_result *r);

#endif
