/* The fit's geometry: the outline (centre and diameter on a band of pixels about it) and the
 * spheroid's lean out of the image plane, or a round outline's spheroid seen end-on, and a
 * drop's taper along the spheroid's axis. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"

#include <errno.h>
#include <math.h>
#include <nlopt.h>
#include <stdlib.h>
#include <string.h>

/* The geometry at offset (u, v) mm along the camera's right and up from base, diameter d. */
void fit_geom_at(const struct fit *f, const struct geom *base, double u, double v, double d,
	     struct geom *g)
{
	*g = *base;
	for (int k = 0; k < 3; k++)
		g->pos[k] = base->pos[k] + u * f->cam.right[k] + v * f->cam.up[k];
	g->diameter = d;
}

/* chi² with every image rendered anew for geometry g (the linear parameters solved). */
double fit_eval_geometry(struct fit *f, const struct geom *g)
{
	int err = fit_sample_geometry(f, g);

	if (!err)
		err = fit_render_static(f);
	if (!err)
		err = fit_render_specular(f);
	if (err) {
		f->err = err;
		return HUGE_VAL;
	}
	fit_solve_linear(f);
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
	int err = fit_sample_geometry_in(f, g, gs->band);
	double chi2 = 0;

	if (!err)
		err = fit_render_static(f);
	if (!err)
		err = fit_render_specular(f);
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
				double m = fit_model_value(f, p, px, c), r = f->y[o] - m;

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
	fit_geom_at(gs->f, &gs->base, x[0], x[1], x[2], &g);
	return band_chi2(gs, &g);
}

/* BOBYQA on the centre (in the seat plane) and the diameter over the outline's band; then
 * every image is rendered at the result and the linear parameters solved again. */
int fit_search_geometry(struct fit *f, int budget, double *best)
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
	fit_geom_at(f, &gs.base, x[0], x[1], x[2], &g);
	*best = fit_eval_geometry(f, &g);
	ret = f->err;
out:
	if (o)
		nlopt_destroy(o);
	free(gs.band);
	return ret;
}

/* the drop's taper (fit_search_taper, fit_search_end_on_drop) */
#define TAPER_PROBE 0.12      /* the sign's probes' |taper| (the sim's drops: 0.1–0.3) */
#define TAPER_MAX 0.3         /* render.h's bound */
#define TAPER_GAIN 25.0       /* reduced chi-squares a drop must gain over its spheroid */
#define TAPER_TRIES 4         /* the parabola's steps after the first two tapers */
#define TAPER_TOL 0.01        /* a vertex this near a taper tried ends them */
#define TAPER_SPECULAR_EVALUATIONS 12

/* The unit vector from a point (rig frame, mm) to the camera. */
void fit_view_dir(const struct fit *f, const double pos_mm[3], double v[3])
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
	fit_view_dir(f, base->pos, view);
	d = dot3(base->outline_axis, view);
	for (int k = 0; k < 3; k++)
		u[k] = base->outline_axis[k] - d * view[k];
	normalize3(u);
	for (int k = 0; k < 3; k++)
		u[k] = c * u[k] + s * view[k];
	g->axis_ratio = sqrt(a2);
	g->lean_rad = lean_rad;
	fit_frame_from_axis(u, g->orient);
	return true;
}

/* The other spheroid of an elliptical silhouette: a prolate spheroid along the outline's major
 * axis and an oblate one whose axis is along its minor axis both draw it, the equator the
 * outline's minor or major extent (so the diameter scales by the outline's ratio). */
static void geom_other_spheroid(const struct fit *f, const struct geom *base, struct geom *g)
{
	double view[3], across[3], rho = base->outline_ratio;

	*g = *base;
	fit_view_dir(f, base->pos, view);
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
	fit_frame_from_axis(g->outline_axis, g->orient);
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
	return fit_eval_geometry(ls->f, &g);
}


/* The meridian of r(u) = r_s(u) (1 + τ u_z) over its equatorial radius (k the spheroid's
 * ratio), x(θ) = r_s(θ) (sin θ, cos θ) (1 + τ cos θ), r_s(θ) = (sin²θ + cos²θ / k²)^(-1/2), θ
 * from the axis: its largest extent along the direction (sin ψ, cos ψ) given by s_psi, c_psi,
 * max over θ in [lo, hi] of x(θ)·(sin ψ, cos ψ) (golden section: a convex meridian's extent is
 * unimodal along it), and in *z_at (NULL: none) the axial coordinate where it is taken. */
static double meridian_extent(double k, double taper, double s_psi, double c_psi, double lo,
			      double hi, double *z_at)
{
	const double gr = 0.5 * (sqrt(5.0) - 1);
	double best = -HUGE_VAL, z_best = 0;

	for (int it = 0; it < 48; it++) {
		double t1 = hi - gr * (hi - lo), t2 = lo + gr * (hi - lo), x[2], z[2];
		double th[2] = { t1, t2 };

		for (int q = 0; q < 2; q++) {
			double sn = sin(th[q]), cs = cos(th[q]), rs = sqrt(sn * sn + cs * cs / (k * k));

			/* in this order: taper_width's values as they were, bit for bit */
			x[q] = (sn * s_psi + cs * c_psi) * (1 + taper * cs) / rs;
			z[q] = cs * (1 + taper * cs) / rs;
		}
		if (x[0] > x[1])
			hi = t2;
		else
			lo = t1;
		for (int q = 0; q < 2; q++)
			if (x[q] > best) {
				best = x[q];
				z_best = z[q];
			}
	}
	if (z_at)
		*z_at = z_best;
	return best;
}

/* A drop of ratio a and taper τ seen near end-on, its axis u at β from the view v (cos β =
 * u·v) and e the unit image direction of u's projection: a body of revolution's silhouette
 * extent along an image direction at ψ from its axis is its meridian's support, r_eq h(ψ) with
 * h(ψ) = max_θ ρ(θ) cos(θ − ψ) (orthographic; ρ = r / r_eq), so the outline is r_eq h(π/2)
 * (taper_width) either side across e and r_eq h(π/2 ∓ β) along ±e. base's round outline is
 * kept across e: the equator's diameter is the outline's over h(π/2), and the centre moves back
 * along e by r_eq (h(π/2 − β) − h(π/2 + β)) / 2. The widest parallel, z_w r_eq along the axis,
 * is z_w r_eq cos β nearer the camera than the centre, so the pinhole at distance D draws it
 * larger by 1 / (1 − z_w r_eq cos β / D) (to first order): the diameter is smaller by that. */
static void end_on_taper_outline(const struct fit *f, const struct geom *base, double a,
				 double taper, const double u[3], const double view[3],
				 struct geom *g)
{
	double cb = fmin(1, dot3(u, view)), sb = sqrt(fmax(0, 1 - cb * cb)), e[3], z_w, h_across;
	double h_plus, h_minus, r_eq, dist_mm = 0;

	h_across = meridian_extent(a, taper, 1, 0, 0, M_PI, &z_w);
	h_plus = meridian_extent(a, taper, cb, sb, 0, M_PI, NULL);
	h_minus = meridian_extent(a, taper, cb, -sb, 0, M_PI, NULL);
	for (int k = 0; k < 3; k++) {
		e[k] = u[k] - cb * view[k];
		dist_mm += (f->cam.pos[k] - base->pos[k]) * (f->cam.pos[k] - base->pos[k]);
	}
	if (normalize3(e))
		memset(e, 0, sizeof(e));
	r_eq = 0.5 * base->diameter / h_across;
	r_eq *= 1 - z_w * r_eq * cb / sqrt(dist_mm);
	g->diameter = 2 * r_eq;
	g->taper = taper;
	for (int k = 0; k < 3; k++)
		g->pos[k] = base->pos[k] - 0.5 * r_eq * (h_plus - h_minus) * e[k];
}

/* A spheroid of ratio a (polar over equatorial) whose axis points at the camera, tilted off the
 * view by (tx, ty) along the image's right and up: its silhouette is the equator's circle
 * (exactly so end-on, ρ = √(a² sin²θ + cos²θ) at a tilt θ), so a round outline may hide an
 * oval or a button seen along its axis. a = 1 is the sphere. With a taper, the drop of that
 * spheroid seen so (end_on_taper_outline: its outline base's across the axis). */
static void geom_end_on(const struct fit *f, const struct geom *base, double a, double taper,
			double tx, double ty, struct geom *g)
{
	double view[3], u[3], right[3], up[3], d;

	*g = *base;
	g->end_on = true;
	g->end_on_tilt[0] = tx;
	g->end_on_tilt[1] = ty;
	g->lean_rad = 0;
	g->axis_ratio = a;
	g->shape = a > 1 ? RENDER_SHAPE_OVAL : a < 1 ? RENDER_SHAPE_BUTTON : RENDER_SHAPE_SPHERE;
	fit_view_dir(f, base->pos, view);
	d = dot3(f->cam.right, view);
	for (int k = 0; k < 3; k++)
		right[k] = f->cam.right[k] - d * view[k];
	normalize3(right);
	cross3(view, right, up);
	for (int k = 0; k < 3; k++)
		u[k] = view[k] + tx * right[k] + ty * up[k];
	normalize3(u);
	fit_frame_from_axis(u, g->orient);
	if (taper != 0)
		end_on_taper_outline(f, base, a, taper, u, view, g);
}

static double nlopt_end_on(unsigned n, const double *x, double *grad, void *data)
{
	struct shape_search *es = data;
	struct geom g;

	(void)grad;
	geom_end_on(es->f, &es->base, exp(x[0]), n > 3 ? x[3] : 0, x[1], x[2], &g);
	return fit_eval_geometry(es->f, &g);
}

/* COBYLA on ln a and the axis's tilt off the view from x (budget evaluations, first steps
 * `step`), and with n = 4 the drop's taper x[3] too; f->g and the images end at the best of it
 * and chi_now's state (*chi). */
static int end_on_optimize(struct fit *f, const struct geom *base, unsigned n, double x[4],
			   const double step[4], int budget, double chi_now, double *chi)
{
	struct shape_search es = { .f = f, .base = *base };
	double lb[4] = { log(LEAN_RATIO_MIN), -END_ON_TILT_MAX, -END_ON_TILT_MAX, -TAPER_MAX };
	double ub[4] = { log(LEAN_RATIO_MAX), END_ON_TILT_MAX, END_ON_TILT_MAX, TAPER_MAX };
	double x0[4], minf;
	struct geom g;
	int err;

	memcpy(x0, x, n * sizeof(x[0]));
	err = cobyla(f, n, x, lb, ub, step, END_ON_XTOL, budget, nlopt_end_on, &es, &minf);
	if (err)
		return err;
	if (!(minf < chi_now))
		memcpy(x, x0, n * sizeof(x[0]));
	geom_end_on(f, base, exp(x[0]), n > 3 ? x[3] : 0, x[1], x[2], &g);
	*chi = fit_eval_geometry(f, &g);
	return f->err;
}

/* A round silhouette's spheroid seen along its axis (geom_end_on): the sphere's chi-square
 * against an oblate and a prolate one end-on; where either explains the frames better, COBYLA
 * on the ratio and the axis's tilt from the better. A sphere's frames keep the sphere. */
int fit_search_end_on(struct fit *f, double chi_sphere, double *best)
{
	const double probe[2] = { END_ON_PROBE_OBLATE, END_ON_PROBE_PROLATE };
	double x[4] = { 0, 0, 0 }, step[4] = { 0.1, 0.15, 0.15 }, chi_best = chi_sphere;
	struct geom base = f->g, g;
	bool spheroid = false;
	int err;

	*best = chi_sphere;
	if (f->g.shape != RENDER_SHAPE_SPHERE)
		return 0;
	for (int k = 0; k < 2; k++) {
		double chi;

		geom_end_on(f, &base, probe[k], 0, 0, 0, &g);
		chi = fit_eval_geometry(f, &g);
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
		*best = fit_eval_geometry(f, &base);
		return f->err;
	}
	err = end_on_optimize(f, &base, 3, x, step, END_ON_EVALUATIONS, chi_best, best);
	if (!err && !(*best < chi_sphere))
		*best = fit_eval_geometry(f, &base);
	return err ? err : f->err;
}

/* The spheroid's lean out of the image plane, which the outline cannot tell (a silhouette of
 * ratio ρ is a spheroid of ratio ρ in the plane or a longer one leaning; ±θ alike; and an
 * oblate one as well as a prolate one, geom_other_spheroid) but the shading can: every image
 * is rendered at each lean of a LEAN_STEP_RAD grid both ways for both spheroids (the linear
 * parameters solved, the roughness held), then COBYLA refines the best within a step of it.
 * f->g and the images end at the best. A sphere has none. */
int fit_search_lean(struct fit *f, double *best)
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
			chi = fit_eval_geometry(f, &g);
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
	return fit_refine_lean(f, chi_best, best);
}

/* COBYLA on the lean within a grid step of the current one, the spheroid kept; f->g and the
 * images end at the best (chi_now: the chi-square at the current lean). */
int fit_refine_lean(struct fit *f, double chi_now, double *best)
{
	struct shape_search ls = { .f = f, .base = f->g };
	double x[1], lb[1], ub[1], step[1] = { 0.5 * LEAN_STEP_RAD }, minf;
	double lean_now = f->g.lean_rad;
	struct geom g;
	int err;

	if (f->g.end_on) {
		double xe[4] = { log(f->g.axis_ratio), f->g.end_on_tilt[0], f->g.end_on_tilt[1] };
		double se[4] = { 0.03, 0.05, 0.05 };

		if (f->g.taper != 0)
			return 0; /* fit_search_end_on_drop's: its outline is fitted */
		return end_on_optimize(f, &f->g, 3, xe, se, END_ON_EVALUATIONS / 2, chi_now, best);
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
	*best = fit_eval_geometry(f, &g);
	return f->err;
}

/* ---- the drop's taper ------------------------------------------------------------------- */

/* The half-width of the meridian of r(u) = r_s(u) (1 + τ u_z) over its equatorial radius (k the
 * spheroid's ratio): the largest x(θ) = r_s(θ) sin θ (1 + τ cos θ) (meridian_extent across the
 * axis, θ within 0.2 of the poles; x is unimodal there for |τ| ≤ 0.3; 1 + τ² k² / 2 to second
 * order, which at k 1.1, τ 0.25 is 0.3 % wide: a twentieth of a pixel). */
static double taper_width(double k, double taper)
{
	return fmax(1, meridian_extent(k, taper, 1, 0, 0.2, M_PI - 0.2, NULL));
}

/* The drop of taper τ along the spheroid's axis that draws base's silhouette (base a spheroid,
 * geom_lean's at lean_rad). r(u) = r_s(u) (1 + τ u_z) is a body of revolution: its widest
 * parallel, near u_z = τ k² (k the spheroid's ratio), has the radius a (1 + τ² k² / 2) to
 * second order in τ, and its tips, c (1 ± τ) along the axis, are its extremes along it for
 * |τ| < 0.5. So its outline is the spheroid's c τ further along the axis's projection, as long,
 * and w = taper_width(k, τ) ≈ 1 + τ² k² / 2 as wide (in the image plane; leaning,
 * approximately): the equator's diameter is the outline's width over w, the spheroid the one of
 * the outline's ratio times w, and the centre moves c τ back along the axis's projection
 * (taper_outline then fits the outline). False where geom_lean has no spheroid. */
static bool geom_taper(const struct fit *f, const struct geom *base, double taper,
		       double lean_rad, struct geom *g)
{
	struct geom s = *base;
	double w = 1, view[3], axis[3], d, c_mm;

	s.taper = 0;
	for (int it = 0; it < 3; it++) {
		s.outline_ratio = base->outline_ratio * w;
		if (!geom_lean(f, &s, lean_rad, g))
			return false;
		w = taper_width(g->axis_ratio, taper);
	}
	g->outline_ratio = base->outline_ratio;
	g->diameter = base->diameter / w;
	g->taper = taper;
	fit_view_dir(f, g->pos, view);
	for (int k = 0; k < 3; k++)
		axis[k] = g->orient[k][2];
	d = dot3(axis, view);
	c_mm = 0.5 * g->diameter * g->axis_ratio;
	for (int k = 0; k < 3; k++)
		g->pos[k] -= c_mm * taper * (axis[k] - d * view[k]);
	return true;
}

/* The roughness, blur growth and body brightness fit_search_taper starts from and finds each
 * taper */
struct taper_shading {
	double ln_m, growth, body_max;
};

static void taper_shading_set(struct fit *f, const struct taper_shading *sh)
{
	f->ln_m = sh->ln_m;
	f->growth = sh->growth;
	f->body_max = sh->body_max;
	fit_set_body(f);
}

/* The geometry t (a drop, geom_taper's or geom_end_on's, or an end-on spheroid) with its
 * outline fitted, and with `shade` its shading, as taper_outline's. */
static int drop_outline(struct fit *f, const struct geom *t, const struct taper_shading *sh0,
			bool shade, double *chi, struct geom *g, struct taper_shading *sh)
{
	int err;

	*sh = *sh0;
	taper_shading_set(f, sh0);
	fit_eval_geometry(f, t);
	if (f->err)
		return f->err;
	err = fit_search_geometry(f, GEOMETRY_EVALUATIONS, chi);
	if (!err && shade) {
		err = fit_search_specular(f, f->ln_m, f->growth, TAPER_SPECULAR_EVALUATIONS, 1,
					  chi);
		sh->ln_m = f->ln_m;
		sh->growth = f->growth;
		sh->body_max = f->body_max;
	}
	*g = f->g;
	return err;
}

/* The drop of taper τ on the lean lean_rad (geom_taper of the spheroid base) with its outline
 * fitted (fit_search_geometry: the centre and the diameter over the outline's band, then every
 * image), from the shading sh0; with `shade`, then the roughness, growth and body brightness
 * too (fit_search_specular, TAPER_SPECULAR_EVALUATIONS), into *sh: a taper moves the highlight,
 * and weighed in the spheroid's roughness it came out small (a drop of 0.25, 0.14). *chi its
 * chi-square, *g it. The outline pins the geometry to a hundredth of a pixel, so a taper is
 * weighed with its own outline, not the spheroid's moved by geom_taper's approximation. */
static int taper_outline(struct fit *f, const struct geom *base, double taper, double lean_rad,
			 const struct taper_shading *sh0, bool shade, double *chi, struct geom *g,
			 struct taper_shading *sh)
{
	struct geom t;

	*chi = HUGE_VAL;
	*sh = *sh0;
	if (!geom_taper(f, base, taper, lean_rad, &t))
		return 0;
	return drop_outline(f, &t, sh0, shade, chi, g, sh);
}

/* How many reduced chi-squares (chi0's over the values fitted) chi lowers chi0 by. */
static double reduced_chi2_gain(const struct fit *f, double chi0, double chi)
{
	return (chi0 - chi) / (chi0 / (double)(f->nval > 0 ? f->nval : 1));
}

/* The drop: an elongated outline's prolate spheroid tapered along its axis (geom_taper), each
 * taper tried with its outline fitted (taper_outline): ±TAPER_PROBE for the sign, in the
 * spheroid's shading; on the better side, each in its own shading, twice that, then the vertex
 * of the parabola through the best tried and its neighbours (the spheroid's 0 among them), up
 * to TAPER_TRIES times; then the lean's opposite at the best (a drop mirrored through the image
 * plane draws the same outline: only the shading tells which end leans towards the camera).
 * Taken where it lowers the chi-square by more than TAPER_GAIN reduced chi-squares (the
 * noise's and what the model lacks alike: a free parameter that fits only those takes about
 * one). An oval costs the two probes, and none unless the station's outline is skewed
 * (f->try_taper). f->g and the images end at the spheroid or the drop with its shading;
 * *best: the chi-square at f->g on entry, then at the result. */
int fit_search_taper(struct fit *f, double *best)
{
	struct geom base, g, won;
	struct taper_shading sh0 = { f->ln_m, f->growth, f->body_max }, sh, sh_won = sh0;
	double chi0 = *best, chi_won = HUGE_VAL, t_won = 0, t1 = TAPER_PROBE, c[2], s;
	int err;

	if (!f->try_taper || f->g.shape != RENDER_SHAPE_OVAL || f->g.end_on || f->g.taper != 0)
		return 0;
	base = won = f->g;
	for (int k = 0; k < 2; k++) {
		err = taper_outline(f, &base, k ? -t1 : t1, base.lean_rad, &sh0, false, &c[k], &g,
				    &sh);
		if (err)
			return err;
		if (c[k] < chi_won) {
			chi_won = c[k];
			t_won = k ? -t1 : t1;
		}
	}
	if (chi_won < chi0) {
		/* along the better side: |taper| and chi-square of each tried, the spheroid's 0 */
		double tt[TAPER_TRIES + 3] = { 0, t1 }, cc[TAPER_TRIES + 3];
		int n;

		s = t_won > 0 ? 1 : -1;
		cc[0] = chi0;
		chi_won = HUGE_VAL;
		tt[2] = fmin(2 * t1, TAPER_MAX);
		for (int k = 1; k < 3; k++) {
			err = taper_outline(f, &base, s * tt[k], base.lean_rad, &sh0, true, &cc[k],
					    &g, &sh);
			if (err)
				return err;
			if (cc[k] < chi_won) {
				chi_won = cc[k];
				t_won = s * tt[k];
				won = g;
				sh_won = sh;
			}
		}
		n = 3;
		for (int it = 0; it < TAPER_TRIES; it++) {
			/* the vertex of the parabola through the best tried and its neighbours */
			int b = 0, lo, hi;
			double d1, d2, curv, tv, cv;
			bool near = false;

			for (int a = 1; a < n; a++)
				for (int q = a; q > 0 && tt[q] < tt[q - 1]; q--) {
					double t = tt[q], cq = cc[q];

					tt[q] = tt[q - 1];
					cc[q] = cc[q - 1];
					tt[q - 1] = t;
					cc[q - 1] = cq;
				}
			for (int a = 1; a < n; a++)
				if (cc[a] < cc[b])
					b = a;
			lo = b == 0 ? 0 : b == n - 1 ? n - 3 : b - 1;
			hi = lo + 2;
			d1 = (cc[lo + 1] - cc[lo]) / (tt[lo + 1] - tt[lo]);
			d2 = (cc[hi] - cc[lo + 1]) / (tt[hi] - tt[lo + 1]);
			curv = (d2 - d1) / (tt[hi] - tt[lo]);
			if (!(curv > 0))
				break;
			tv = 0.5 * (tt[lo] + tt[lo + 1] - d1 / curv);
			tv = fmin(fmax(tv, 0.02), TAPER_MAX);
			for (int a = 0; a < n; a++)
				near |= fabs(tv - tt[a]) < TAPER_TOL;
			if (near)
				break;
			err = taper_outline(f, &base, s * tv, base.lean_rad, &sh0, true, &cv, &g,
					    &sh);
			if (err)
				return err;
			tt[n] = tv;
			cc[n++] = cv;
			if (cv < chi_won) {
				chi_won = cv;
				t_won = s * tv;
				won = g;
				sh_won = sh;
			}
		}
		if (fabs(base.lean_rad) > 0.5 * LEAN_STEP_RAD) {
			double cl;

			err = taper_outline(f, &base, t_won, -base.lean_rad, &sh0, true, &cl, &g,
					    &sh);
			if (err)
				return err;
			if (cl < chi_won) {
				chi_won = cl;
				won = g;
				sh_won = sh;
			}
		}
	}
	if (reduced_chi2_gain(f, chi0, chi_won) > TAPER_GAIN) {
		taper_shading_set(f, &sh_won);
		*best = fit_eval_geometry(f, &won);
	} else {
		taper_shading_set(f, &sh0);
		*best = fit_eval_geometry(f, &base);
	}
	return f->err;
}

/* ---- a round outline's spheroid or drop seen near end-on -------------------------------- */

/* the probes (ratio, taper): the end-on spheroids' of fit_search_end_on, and the drops' at the
 * middle of the sim feeder's ratios 1.05–1.3 and within its tapers 0.1–0.3 (the fat end
 * towards the camera; the thin: the tapers negated); each with the axis tilted either way */
#define END_ON_PROBES 2
static const double end_on_spheroid_probe[END_ON_PROBES][2] = {
	{ END_ON_PROBE_OBLATE, 0 }, { END_ON_PROBE_PROLATE, 0 } };
static const double end_on_drop_probe[END_ON_PROBES][2] = { { 1.15, 0.12 }, { 1.15, 0.25 } };
/* COBYLA's budget from the best probe, as fit_search_end_on's (END_ON_EVALUATIONS): it ends
 * in the shape's valley (on bench_grade's pearl 31, from the untilted probes first tried, 80
 * ended where 30 did) */
#define END_ON_SHAPE_EVALUATIONS END_ON_EVALUATIONS
/* then rounds of the outline and shading (drop_outline), each after the first from COBYLA
 * again with steps this share of the last's (the probes' spacing the first's); the diameter
 * a round moves is what the frames leave free along the shape's valley (ratio, taper, tilt):
 * test_drop_end_on's first drop read +0.129, +0.076, +0.131 mm after two, three and four */
#define END_ON_SHAPE_ROUNDS 3
#define END_ON_SHAPE_STEP_SHARE 0.3
/* a result whose tilt is within this of END_ON_TILT_MAX lies outside the end-on family (a
 * drop leaning further draws a round outline too): not taken (COBYLA's xtol, END_ON_XTOL,
 * ten times) */
#define END_ON_TILT_EDGE (10 * END_ON_XTOL)

/* The outline's extent along the axis's projection over across it for the drop of ratio a and
 * taper τ seen with its axis β from the view: (h(π/2 − β) + h(π/2 + β)) / (2 h(π/2))
 * (end_on_taper_outline's meridian extents). */
static double end_on_outline_ratio(double a, double taper, double beta)
{
	double cb = cos(beta), sb = sin(beta);

	return 0.5 * (meridian_extent(a, taper, cb, sb, 0, M_PI, NULL) +
		      meridian_extent(a, taper, cb, -sb, 0, M_PI, NULL)) /
	       meridian_extent(a, taper, 1, 0, 0, M_PI, NULL);
}

/* The tilt (along the image's right and up, as geom_end_on's) of the axis of the spheroid or
 * drop of ratio a and taper τ whose outline has base's ratio ρ (outline_ratio, major over
 * minor): the outline's ratio along the axis's projection (end_on_outline_ratio) runs from 1
 * end-on away from 1 with the tilt β, above it for a prolate body (the axis along the
 * outline's major axis, outline_axis), below for an oblate one (along its minor axis), so
 * bisection on β in [0, atan END_ON_TILT_MAX] for ρ or 1/ρ; `sign` picks which way. */
static void end_on_tilt(const struct fit *f, const struct geom *base, double a, double taper,
			double sign, double tilt[2])
{
	double hi = atan(END_ON_TILT_MAX), lo = 0, view[3], dir[3], t;
	bool prolate = end_on_outline_ratio(a, taper, hi) >= 1;
	double target = prolate ? base->outline_ratio : 1 / base->outline_ratio;

	for (int it = 0; it < 30; it++) {
		double mid = 0.5 * (lo + hi), q = end_on_outline_ratio(a, taper, mid);

		if (prolate ? q < target : q > target)
			lo = mid;
		else
			hi = mid;
	}
	memcpy(dir, base->outline_axis, sizeof(dir));
	if (!prolate) {
		fit_view_dir(f, base->pos, view);
		cross3(view, base->outline_axis, dir);
	}
	t = sign * tan(0.5 * (lo + hi));
	tilt[0] = t * dot3(dir, f->cam.right);
	tilt[1] = t * dot3(dir, f->cam.up);
}

/* The best of probes (ratio, taper; the tapers times taper_sign) seen near end-on from base,
 * each with the axis tilted either way by the tilt that draws the outline's ratio
 * (end_on_tilt), in the current shading: x = (ln ratio, tilt right, tilt up, taper) and *chi. */
static int end_on_probes(struct fit *f, const struct geom *base, const double probe[][2],
			 double taper_sign, double x[4], double *chi)
{
	struct geom g;

	*chi = HUGE_VAL;
	for (int k = 0; k < 2 * END_ON_PROBES; k++) {
		double a = probe[k / 2][0], taper = taper_sign * probe[k / 2][1], tilt[2], c;

		end_on_tilt(f, base, a, taper, k % 2 ? -1 : 1, tilt);
		geom_end_on(f, base, a, taper, tilt[0], tilt[1], &g);
		c = fit_eval_geometry(f, &g);
		if (f->err)
			return f->err;
		if (c < *chi) {
			*chi = c;
			x[0] = log(a);
			x[1] = tilt[0];
			x[2] = tilt[1];
			x[3] = taper;
		}
	}
	return 0;
}

/* The end-on spheroid or drop at x (n = 3 or 4 parameters, as end_on_optimize's) refined
 * END_ON_SHAPE_ROUNDS times: its outline and shading fitted from sh0 (drop_outline), each
 * round after the first from COBYLA again in the last round's shading with steps `step` times
 * END_ON_SHAPE_STEP_SHARE each round; into *won, *sh and *chi, *chi HUGE_VAL where the
 * result's tilt is at the family's edge (END_ON_TILT_EDGE); *moved_mm the diameter's change
 * in the last round. */
static int end_on_refine(struct fit *f, const struct geom *base, unsigned n,
			 const struct taper_shading *sh0, double x[4], double step[4],
			 double *chi, struct geom *won, struct taper_shading *sh, double *moved_mm)
{
	double d_last = NAN;
	struct geom g;
	int err = 0;

	*sh = *sh0;
	*moved_mm = 0;
	for (int round = 0; !err && round < END_ON_SHAPE_ROUNDS; round++) {
		struct taper_shading sh_in = *sh;

		for (unsigned q = 0; q < n; q++)
			step[q] *= END_ON_SHAPE_STEP_SHARE;
		taper_shading_set(f, &sh_in);
		if (round) {
			err = end_on_optimize(f, base, n, x, step, END_ON_SHAPE_EVALUATIONS, HUGE_VAL,
					      chi);
		} else {
			geom_end_on(f, base, exp(x[0]), n > 3 ? x[3] : 0, x[1], x[2], &g);
			fit_eval_geometry(f, &g);
			err = f->err;
		}
		g = f->g;
		if (!err)
			err = drop_outline(f, &g, &sh_in, true, chi, won, sh);
		if (round)
			*moved_mm = fabs(won->diameter - d_last);
		d_last = won->diameter;
	}
	if (!(fmax(fabs(x[1]), fabs(x[2])) < END_ON_TILT_MAX - END_ON_TILT_EDGE))
		*chi = HUGE_VAL;
	return err;
}

/* The end-on spheroid (n = 3, the spheroid probes) or drop (n = 4: the drop probes with either
 * end towards the camera, each end's refined apart, as from one COBYLA does not reach the
 * other) from the sphere base (chi0): COBYLA from the probes' best in the sphere's shading
 * sh0, then the better refined (end_on_refine, *moved_mm as its); *chi HUGE_VAL where none
 * beats the sphere. */
static int end_on_shape(struct fit *f, const struct geom *base, unsigned n,
			const struct taper_shading *sh0, double chi0, double *chi,
			struct geom *won, struct taper_shading *sh, double *moved_mm)
{
	double step[4] = { 0.05, 0.15, 0.15, 0.08 }, x[4] = { 0 }, chi_best = HUGE_VAL;
	int err;

	*chi = HUGE_VAL;
	for (int end = 0; end < (n > 3 ? 2 : 1); end++) {
		double xe[4], c;

		taper_shading_set(f, sh0);
		err = end_on_probes(f, base, n > 3 ? end_on_drop_probe : end_on_spheroid_probe,
				    end ? -1 : 1, xe, &c);
		if (!err)
			err = end_on_optimize(f, base, n, xe, step, END_ON_SHAPE_EVALUATIONS, c, &c);
		if (err)
			return err;
		if (c < chi_best) {
			chi_best = c;
			memcpy(x, xe, sizeof(xe));
		}
	}
	if (!(chi_best < chi0))
		return 0;
	return end_on_refine(f, base, n, sh0, x, step, chi, won, sh, moved_mm);
}

/* A round outline's spheroid or drop seen near end-on (geom_end_on; a drop's outline is its
 * widest parallel's circle, up to 5 % wider than the equator at the sim feeder's ratio 1.3 and
 * taper 0.3, which a sphere takes for its diameter and its shading's misfit for roughness):
 * the end-on spheroid and drop (end_on_shape), each with its own outline and shading; the
 * spheroid taken where it gains more than TAPER_GAIN reduced chi-squares over the sphere, the
 * drop where it gains that over the better of the two (fit_search_taper's rule). Both, as the
 * end-on spheroid of the second fit (pearl_fit) would otherwise be shut out by a drop in the
 * first: a button seen near end-on fitted as a drop and refused. Only where
 * f->try_end_on_drop. f->g and the images end at the sphere, the spheroid or the drop with its
 * shading, f->end_on_moved_mm at the diameter's change in its last round (end_on_refine);
 * *best: the chi-square at f->g on entry, then at the result. */
int fit_search_end_on_drop(struct fit *f, double *best)
{
	struct taper_shading sh0 = { f->ln_m, f->growth, f->body_max }, sh_s, sh_d;
	double chi0 = *best, chi_ref = chi0, chi_s, chi_d, moved_s = 0, moved_d = 0;
	struct geom base = f->g, won_s, won_d;
	const struct geom *take = &base;
	const struct taper_shading *sh = &sh0;
	int err;

	if (!f->try_end_on_drop || f->g.shape != RENDER_SHAPE_SPHERE || f->g.end_on)
		return 0;
	err = end_on_shape(f, &base, 3, &sh0, chi0, &chi_s, &won_s, &sh_s, &moved_s);
	if (!err && reduced_chi2_gain(f, chi0, chi_s) > TAPER_GAIN) {
		chi_ref = chi_s;
		take = &won_s;
		sh = &sh_s;
		f->end_on_moved_mm = moved_s;
	}
	if (!err)
		err = end_on_shape(f, &base, 4, &sh0, chi0, &chi_d, &won_d, &sh_d, &moved_d);
	if (err)
		return err;
	if (reduced_chi2_gain(f, chi_ref, chi_d) > TAPER_GAIN) {
		take = &won_d;
		sh = &sh_d;
		f->end_on_moved_mm = moved_d;
	}
	taper_shading_set(f, sh);
	*best = fit_eval_geometry(f, take);
	return f->err;
}
