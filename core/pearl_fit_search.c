/* The fit's nonlinear search of the shading: the body, the roughness and blur (BOBYQA over
 * ln m and growth) and the nacre bank's scan with its thickness parabola. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"
#include "levenberg_marquardt.h"

#include <errno.h>
#include <math.h>
#include <nlopt.h>
#include <stdlib.h>
#include <string.h>

/* The body tint the blur is rendered with (its colour deepens with depth, albedo^(i/N)):
 * the body is the diffuse albedo over the diffuse strength, which the images see only through
 * that tint, so it is parametrised as body = b × chroma, chroma the albedo's colour
 * (albedo / its largest channel, from the last solve) and b the body's brightness, searched
 * in the final polish; until then b = the largest albedo over BODY_DIFFUSE_GUESS. */
void fit_set_body(struct fit *f)
{
	for (int c = 0; c < 3; c++) {
		double b = f->body_max * f->chroma[c];

		f->body[c] = b < 0.02 ? 0.02 : b > 1 ? 1 : b;
	}
}

void fit_body_from_albedo(struct fit *f, int guess_brightness)
{
	double mx = fmax(f->x[0], fmax(f->x[1], f->x[2]));

	if (!(mx > 0))
		return;
	for (int c = 0; c < 3; c++)
		f->chroma[c] = f->x[c] / mx;
	if (guess_brightness)
		f->body_max = fmin(1, fmax(0.02, mx / BODY_DIFFUSE_GUESS));
	fit_set_body(f);
}

/* chi² at (ln m, growth), geometry and entry as they are (the images rendered unless they are
 * this state's already). */
double fit_eval_specular(struct fit *f, double ln_m, double growth)
{
	int err;

	f->ln_m = ln_m;
	f->growth = growth;
	err = fit_spec_current(f) ? 0 : fit_render_specular(f);
	if (err) {
		f->err = err;
		return HUGE_VAL;
	}
	fit_solve_linear(f);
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

/* The specular images and fit_search_specular's best ones trade places. */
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
		fit_set_body(f);
	}
	chi = fit_eval_specular(f, x[0], growth_of_uv(x[0], x[1]));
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

/* lm_minimise's evaluation: nlopt_specular's at (u, v = u + w[, ln body]), with the
 * residuals into z. */
struct lm_specular_ctx {
	struct fit *f;
	unsigned n;
};

static double lm_specular(void *ctx, const double *uw, float *z, size_t *m, size_t *m_huber)
{
	struct lm_specular_ctx *c = ctx;
	double x[3] = { uw[0], uw[0] + uw[1], c->n > 2 ? uw[2] : 0 }, chi;

	c->f->z_out = z;
	chi = nlopt_specular(c->n, x, NULL, c->f);
	c->f->z_out = NULL;
	*m = c->f->z_n;
	*m_huber = c->f->robust ? c->f->z_n_rows : 0;
	return chi;
}

/* Both searches' tolerances: a fall of χ² (absolute) and a move of x (|δ|₁) to stop at */
#define SPECULAR_FTOL 0.5
#define SPECULAR_XTOL 4e-3
/* BOBYQA's first steps of (u, v, ln body), and Levenberg–Marquardt's largest */
static const double specular_step[3] = { 0.2, 0.2, 0.4 };
/* The forward differences' steps of (u, w, ln body) for the Jacobian: small beside ln m's
 * standard errors (0.015 and more with the model's error), well above the float renders'
 * rounding */
static const double lm_step[3] = { 0.004, 0.004, 0.01 };

/* Levenberg–Marquardt (lm_minimise) on (u, w[, ln body]), w = v − u = ln(1 + BLUR_MID
 * growth) the blur's width over the highlight's: the growth's bounds are then the box's (on
 * (u, v) a growth at its bound is flat in v, and a Jacobian's column 0 there), and
 * Gauss–Newton does not need the (u, v) that BOBYQA's steps do. To BOBYQA's tolerances;
 * x in and out as (u, v[, ln body]). */
static int lm_search_specular(struct fit *f, const double *lb_uv, const double *ub_uv, int n,
			      int budget, double *x, double *minf)
{
	struct lm_specular_ctx c = { f, (unsigned)n };
	size_t cap = 3 * f->rows_cap;
	double lb[3] = { lb_uv[0], log(1 + BLUR_MID * GROWTH_MIN), lb_uv[2] };
	double ub[3] = { ub_uv[0], log(1 + BLUR_MID * GROWTH_MAX), ub_uv[2] };
	double uw[3] = { x[0], x[1] - x[0], x[2] };
	struct lm_problem lm = {
		.n = n, .budget = budget, .lb = lb, .ub = ub, .h = lm_step,
		.max_step = specular_step, .ftol = SPECULAR_FTOL, .xtol = SPECULAR_XTOL,
		.huber_k = f->robust ? HUBER_K : 0, .eval = lm_specular, .ctx = &c,
	};
	int err, used;

	if (cap > f->lm_cap) {
		free(f->lm_buf);
		f->lm_buf = malloc(sizeof(float) * LM_BUFFERS * cap);
		f->lm_cap = f->lm_buf ? cap : 0;
		if (!f->lm_buf)
			return -ENOMEM;
	}
	lm.buf = f->lm_buf;
	lm.cap = f->lm_cap;
	uw[1] = fmin(fmax(uw[1], lb[1]), ub[1]);
	err = lm_minimise(&lm, uw, minf, &used);
	x[0] = uw[0];
	x[1] = uw[0] + uw[1];
	if (n > 2)
		x[2] = uw[2];
	return err;
}

/* BOBYQA on (u, v[, ln body]) from x within [lb, ub]: 0, −ENOMEM or −EIO (NLopt failed). */
static int bobyqa_search_specular(struct fit *f, const double *lb, const double *ub, int n,
				  int budget, double *x, double *minf)
{
	nlopt_opt o = nlopt_create(NLOPT_LN_BOBYQA, (unsigned)n);
	int ret;

	if (!o)
		return -ENOMEM;
	nlopt_set_lower_bounds(o, lb);
	nlopt_set_upper_bounds(o, ub);
	nlopt_set_initial_step(o, specular_step);
	nlopt_set_min_objective(o, nlopt_specular, f);
	nlopt_set_xtol_abs1(o, SPECULAR_XTOL);
	nlopt_set_ftol_abs(o, SPECULAR_FTOL);
	nlopt_set_maxeval(o, budget);
	ret = nlopt_optimize(o, x, minf);
	nlopt_destroy(o);
	return ret < 0 && ret != NLOPT_ROUNDOFF_LIMITED ? -EIO : 0;
}

/* A search of (u, v) from (ln m0, growth0), with the body's brightness too (with_body);
 * leaves the state at the best point. The searches from the coarse scan's starts (fit_smooth,
 * with_body 0) are BOBYQA's: its first steps of 0.2 explore, and a narrow highlight over a
 * wide blur has a basin of its own that Levenberg–Marquardt, going downhill from the start,
 * did not leave (seed 3003's pearl 6: m 0.232 for 0.144). The others start from a fitted
 * state, and are Levenberg–Marquardt's (lm_search_specular) where
 * pearl_fit_options.roughness_gauss_newton is set. */
int fit_search_specular(struct fit *f, double ln_m0, double growth0, int budget,
		    int with_body, double *best)
{
	double lb[3] = { LN_M_MIN, LN_M_MIN, log(0.02) };
	double ub[3] = { LN_M_MAX, LN_M_MAX + log(1 + BLUR_MID * GROWTH_MAX), 0 };
	double x[3] = { ln_m0, ln_m0 + log(1 + BLUR_MID * growth0), log(f->body_max) };
	double minf = HUGE_VAL;
	int n = with_body ? 3 : 2, ret;

	x[2] = fmin(fmax(x[2], lb[2]), ub[2]);
	/* the box-filtered pixels of the start point, kept through the search */
	fit_eval_specular(f, ln_m0, growth0);
	if (!f->err)
		f->err = fit_fine_flag(f);
	if (f->err)
		return f->err;
	if (!f->best_img[0]) {
		size_t g = (size_t)f->L * f->npx * 3, p = (size_t)f->P * f->npx * 3;
		size_t sz[4] = { g, g, p, p };

		for (int k = 0; k < 4; k++)
			f->best_img[k] = malloc(sizeof(float) * sz[k]);
	}
	f->best_on = f->best_img[0] && f->best_img[1] && f->best_img[2] && f->best_img[3];
	f->best_ok = 0;
	f->best_chi = HUGE_VAL;
	if (f->opt->roughness_gauss_newton && with_body)
		ret = lm_search_specular(f, lb, ub, n, budget, x, &minf);
	else
		ret = bobyqa_search_specular(f, lb, ub, n, budget, x, &minf);
	f->best_on = 0;
	if (f->err)
		return f->err;
	if (ret)
		return ret;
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
		fit_set_body(f);
	}
	*best = fit_eval_specular(f, x[0], growth_of_uv(x[0], x[1]));
	return f->err;
}

/* chi² of the bank's entries at the current roughness and geometry; picks the best entry and
 * returns the parabola's vertex and curvature through it and its neighbours. */
/* The images of the best entry so far (the lowest of the smallest chi-square), so that
 * fit_scan_bank need not render it again. */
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


static int bank_chi2(struct fit *f, int e, double *chi, struct bank_keep *keep)
{
	int err;

	f->entry = e;
	err = fit_render_interference(f);
	if (!err)
		err = fit_render_highlight(f);
	if (err)
		return err;
	fit_solve_linear(f);
	*chi = f->bank_by_texture ? fit_chi2_texture(f) : f->chi2;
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
int fit_scan_bank(struct fit *f, int near, double *t_nm, double *t_stderr)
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
		err = fit_render_interference(f);
		if (!err)
			err = fit_render_highlight(f);
	}
	if (!err)
		fit_solve_linear(f);
out:
	free(keep.buf);
	return err;
}
