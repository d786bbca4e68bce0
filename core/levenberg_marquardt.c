/* Levenberg–Marquardt with a box, Broyden's updates and Huber's weights
 * (levenberg_marquardt.h): n + 1 evaluations give the whole Gauss–Newton model of χ², where
 * a derivative-free search of χ² alone (BOBYQA) builds its quadratic from one value a
 * point. */
#include "levenberg_marquardt.h"
#include "cholesky.h"

#include <errno.h>
#include <math.h>
#include <string.h>

#include "v4f.h"
#define LM_LAMBDA_FIRST 0.1  /* the damping after the first rejected step, relative */
#define LM_LAMBDA_MIN 1e-6   /* a damping below this is dropped */
#define LM_REJECTS_MAX 8     /* rejected steps in a row (Jacobian by differences) to stop */

/* Solve (H + λ diag H) δ = −g for the parameters free[], the others' δ as given in delta[];
 * 0, or −1 where the system is singular. n ≤ LM_MAX_PARAMS. */
static int damped_step(const double *H, const double *g, int n, const int *free_, double lambda,
		       double *delta)
{
	double A[LM_MAX_PARAMS * LM_MAX_PARAMS], b[LM_MAX_PARAMS], sol[LM_MAX_PARAMS];
	int any = 0;

	for (int a = 0; a < n; a++) {
		any |= free_[a];
		for (int c = 0; c < n; c++)
			A[a * n + c] = H[a * n + c];
		A[a * n + a] *= 1 + lambda;
		b[a] = -g[a];
		for (int j = 0; j < n; j++)
			if (!free_[j])
				b[a] -= H[a * n + j] * delta[j];
	}
	if (!any || chol_solve_subset(A, b, n, free_, sol))
		return -1;
	for (int a = 0; a < n; a++)
		if (free_[a])
			delta[a] = sol[a];
	return 0;
}

/* The Gauss–Newton model at the base point: H = Σ ω J Jᵀ and g = Σ ω z J (χ² ≈ χ²₀ + 2 gᵀδ +
 * δᵀ H δ), ω Huber's IRLS weight min(1, k / |z|) of the base residual (1 without k, and
 * beyond the first m_huber), J's columns jac[j][0 .. m − 1]; four rows at a time, summed in
 * single precision a block of LM_BLOCK rows and then in double. */
#define LM_BLOCK 64

static void normal_equations(const float *z0, float *const jac[LM_MAX_PARAMS], int n, size_t m,
			     size_t m_huber, double huber_k, double *H, double *g)
{
	double h[LM_MAX_PARAMS * LM_MAX_PARAMS] = { 0 }, s[LM_MAX_PARAMS] = { 0 };
	int robust = huber_k > 0;
	/* four at a time over the Huber's (robust) or all (plain) whole blocks of 4 */
	size_t m4 = (robust ? m_huber : m) & ~(size_t)3;
	v4f k = v4f_set1(robust ? huber_k : 1), one = v4f_set1(1);

	for (size_t v0 = 0; v0 < m4; v0 += LM_BLOCK) {
		size_t v1 = v0 + LM_BLOCK < m4 ? v0 + LM_BLOCK : m4;
		v4f hb[LM_MAX_PARAMS * LM_MAX_PARAMS] = { 0 }, sb[LM_MAX_PARAMS] = { 0 };

		for (size_t v = v0; v < v1; v += 4) {
			v4f z = v4f_load(z0 + v), w = robust ? k / v4f_max(v4f_max(z, -z), k) : one;

			for (int a = 0; a < n; a++) {
				v4f wa = w * v4f_load(jac[a] + v);

				sb[a] += wa * z;
				for (int c = 0; c <= a; c++)
					hb[a * n + c] += wa * v4f_load(jac[c] + v);
			}
		}
		for (int a = 0; a < n; a++) {
			s[a] += v4f_sum(sb[a]);
			for (int c = 0; c <= a; c++)
				h[a * n + c] += v4f_sum(hb[a * n + c]);
		}
	}
	for (size_t v = m4; v < m; v++) {
		double z = z0[v], w = 1;

		if (robust && v < m_huber && fabs(z) > huber_k)
			w = huber_k / fabs(z);
		for (int a = 0; a < n; a++) {
			s[a] += w * jac[a][v] * z;
			for (int c = 0; c <= a; c++)
				h[a * n + c] += w * jac[a][v] * jac[c][v];
		}
	}
	for (int a = 0; a < n; a++) {
		g[a] = s[a];
		for (int c = 0; c <= a; c++)
			H[a * n + c] = H[c * n + a] = h[a * n + c];
	}
}

/* J's columns by forward differences at x (inward at an upper bound): 0, or −1 where an
 * evaluation failed. */
static int fd_jacobian(const struct lm_problem *lm, const double *x, const float *z0, size_t m,
		       float *const jac[LM_MAX_PARAMS], int *used)
{
	for (int j = 0; j < lm->n; j++) {
		double h = x[j] + lm->h[j] > lm->ub[j] ? -lm->h[j] : lm->h[j], xj[LM_MAX_PARAMS];
		size_t mj = 0, mh = 0;

		memcpy(xj, x, sizeof(double) * (size_t)lm->n);
		xj[j] += h;
		++*used;
		if (!isfinite(lm->eval(lm->ctx, xj, jac[j], &mj, &mh)) || mj != m)
			return -1;
		float inv_h = (float)(1 / h);
		v4f inv_h4 = v4f_set1(inv_h);
		size_t v = 0;

		for (; v + 4 <= m; v += 4)
			v4f_store(jac[j] + v, (v4f_load(jac[j] + v) - v4f_load(z0 + v)) * inv_h4);
		for (; v < m; v++)
			jac[j][v] = (jac[j][v] - z0[v]) * inv_h;
	}
	return 0;
}

/* Broyden's rank-one update of J after the step δ that changed the residuals by z1 − z0:
 * J += (z1 − z0 − J δ) δᵀ / δᵀδ (Broyden 1965), so that the next step needs no new
 * differences. */
static void broyden_update(float *const jac[LM_MAX_PARAMS], int n, size_t m, const float *z0,
			   const float *z1, const double *delta)
{
	double dd = 0;
	float scale[LM_MAX_PARAMS], step[LM_MAX_PARAMS];

	for (int j = 0; j < n; j++)
		dd += delta[j] * delta[j];
	if (!(dd > 0))
		return;
	for (int j = 0; j < n; j++) {
		scale[j] = (float)(delta[j] / dd);
		step[j] = (float)delta[j];
	}
	for (size_t v = 0; v + 4 <= m; v += 4) {
		v4f miss = v4f_load(z1 + v) - v4f_load(z0 + v);

		for (int j = 0; j < n; j++)
			miss -= v4f_load(jac[j] + v) * v4f_set1(step[j]);
		for (int j = 0; j < n; j++)
			v4f_store(jac[j] + v, v4f_load(jac[j] + v) + miss * v4f_set1(scale[j]));
	}
	for (size_t v = m & ~(size_t)3; v < m; v++) {
		float miss = z1[v] - z0[v];

		for (int j = 0; j < n; j++)
			miss -= jac[j][v] * step[j];
		for (int j = 0; j < n; j++)
			jac[j][v] += miss * scale[j];
	}
}

/* The model's fall of χ² for the step δ: −2 gᵀδ − δᵀHδ. */
static double model_fall(const double *H, const double *g, int n, const double *delta)
{
	double fall = 0;

	for (int a = 0; a < n; a++) {
		fall -= 2 * g[a] * delta[a];
		for (int c = 0; c < n; c++)
			fall -= delta[a] * H[a * n + c] * delta[c];
	}
	return fall;
}

/* The damped step from x within the box: (H + λ diag H) δ = −g over the free parameters,
 * shortened as a whole to lm->max_step (a trust region: a weakly held parameter's full step
 * leaves the quadratic model far behind); a parameter whose step then leaves the box set at
 * its bound and the rest solved again, or, where that would not lower the model, held where
 * it is. Into x1, with the model's fall (≥ 0) in *fall. 0, or −1 (singular). */
static int bounded_step(const struct lm_problem *lm, const double *x, const double *H,
			const double *g, const int *free_, double lambda, double *x1, double *fall)
{
	int n = lm->n, fixed[LM_MAX_PARAMS], clamped = 0;
	double delta[LM_MAX_PARAMS], shrink = 1;

	for (int j = 0; j < n; j++) {
		fixed[j] = !free_[j];
		delta[j] = 0;
	}
	if (damped_step(H, g, n, free_, lambda, delta))
		return -1;
	for (int j = 0; j < n && lm->max_step; j++)
		if (fabs(delta[j]) * shrink > lm->max_step[j])
			shrink = lm->max_step[j] / fabs(delta[j]);
	for (int j = 0; j < n; j++)
		delta[j] *= shrink;
	for (int j = 0; j < n; j++) {
		double to = x[j] + delta[j];

		if (fixed[j] || (to >= lm->lb[j] && to <= lm->ub[j]))
			continue;
		delta[j] = (to < lm->lb[j] ? lm->lb[j] : lm->ub[j]) - x[j];
		fixed[j] = clamped = 2;
	}
	for (int pass = 0; clamped && pass < 2; pass++) {
		int rest[LM_MAX_PARAMS], any = 0;

		for (int j = 0; j < n; j++) {
			rest[j] = !fixed[j];
			any |= rest[j];
			if (pass == 1 && fixed[j] == 2)
				delta[j] = 0; /* held where it is */
		}
		if (any && damped_step(H, g, n, rest, lambda, delta))
			return -1;
		if (model_fall(H, g, n, delta) > 0)
			break;
	}
	for (int a = 0; a < n; a++) {
		x1[a] = fmin(fmax(x[a] + delta[a], lm->lb[a]), lm->ub[a]);
		delta[a] = x1[a] - x[a];
	}
	*fall = model_fall(H, g, n, delta);
	return 0;
}

/* The loop: J by differences at the start and wherever Broyden's is in doubt (a step it
 * proposed failed, or the search would stop on it), else by Broyden's update; a step is
 * taken when it lowers χ², else damped (λ × ν, ν doubling, LM_REJECTS_MAX times in a row at
 * most), λ lowered after a success by Nielsen's rule. Where the undamped step of a Jacobian
 * by differences would gain less than ftol, that step is the last; the search also stops
 * where an accepted step of such a Jacobian lowered χ² by less than ftol or moved x by less
 * than xtol. */
int lm_minimise(const struct lm_problem *lm, double *x, double *chi2, int *evaluations)
{
	int n = lm->n, used = 0, rejects = 0;
	enum { JAC_NONE, JAC_DIFFERENCES, JAC_BROYDEN } jac_kind = JAC_NONE;
	size_t m = 0, m_huber = 0;
	double lambda = 0, nu = 2, chi0;
	float *z0 = lm->buf, *z1 = lm->buf + lm->cap, *jac[LM_MAX_PARAMS];

	*evaluations = 0;
	if (n < 1 || n > LM_MAX_PARAMS)
		return -EINVAL;
	for (int j = 0; j < n; j++)
		jac[j] = lm->buf + (size_t)(2 + j) * lm->cap;
	chi0 = lm->eval(lm->ctx, x, z0, &m, &m_huber);
	used++;
	if (!isfinite(chi0) || m > lm->cap) {
		*evaluations = used;
		return -EIO;
	}
	while (used < lm->budget && rejects < LM_REJECTS_MAX) {
		double H[LM_MAX_PARAMS * LM_MAX_PARAMS], g[LM_MAX_PARAMS], x1[LM_MAX_PARAMS];
		double delta[LM_MAX_PARAMS], fall, chi1, fell, moved = 0;
		int free_[LM_MAX_PARAMS], last;
		size_t m1 = 0, mh = 0;

		if (jac_kind == JAC_NONE) {
			if (used + n >= lm->budget || fd_jacobian(lm, x, z0, m, jac, &used))
				break;
			jac_kind = JAC_DIFFERENCES;
		}
		normal_equations(z0, jac, n, m, m_huber, lm->huber_k, H, g);
		/* a parameter at a bound that the gradient pushes out of the box stays there */
		for (int j = 0; j < n; j++)
			free_[j] = !((x[j] <= lm->lb[j] && g[j] > 0) ||
				     (x[j] >= lm->ub[j] && g[j] < 0)) && H[j * n + j] > 0;
		/* converged where the undamped step gains less than ftol: with a Jacobian by
		 * differences that step is the last (taken if it lowers χ²), with Broyden's it is
		 * checked with differences first */
		if (bounded_step(lm, x, H, g, free_, 0, x1, &fall))
			break;
		last = fall >= 0 && fall < lm->ftol;
		if (last && jac_kind == JAC_BROYDEN) {
			jac_kind = JAC_NONE;
			continue;
		}
		/* (undamped, the step is the one just made) */
		if (!last && lambda > 0 && bounded_step(lm, x, H, g, free_, lambda, x1, &fall))
			break;
		chi1 = lm->eval(lm->ctx, x1, z1, &m1, &mh);
		used++;
		if (last) {
			if (isfinite(chi1) && m1 == m && chi1 < chi0) {
				memcpy(x, x1, sizeof(double) * (size_t)n);
				chi0 = chi1;
			}
			break;
		}
		if (!(isfinite(chi1) && m1 == m && chi1 < chi0)) {
			/* a Broyden J's step failed: differences first, then damping (Nielsen's
			 * ν, doubling with every failure in a row) */
			if (jac_kind == JAC_BROYDEN) {
				jac_kind = JAC_NONE;
			} else {
				lambda = lambda > 0 ? nu * lambda : LM_LAMBDA_FIRST;
				nu *= 2;
				rejects++;
			}
			continue;
		}
		for (int j = 0; j < n; j++) {
			delta[j] = x1[j] - x[j];
			moved += fabs(delta[j]);
		}
		broyden_update(jac, n, m, z0, z1, delta);
		fell = chi0 - chi1;
		{
			float *t = z0;

			z0 = z1;
			z1 = t;
		}
		memcpy(x, x1, sizeof(double) * (size_t)n);
		chi0 = chi1;
		rejects = 0;
		/* Nielsen's damping after a success: less the better the model foretold the fall
		 * (gain ratio r = fell / fall; Madsen, Nielsen & Tingleff 2004) */
		{
			double gain = fall > 0 ? fell / fall : 0, c = 2 * gain - 1;

			lambda *= fmax(1.0 / 3, 1 - c * c * c);
			if (lambda < LM_LAMBDA_MIN)
				lambda = 0;
			nu = 2;
		}
		/* a step of Broyden's J that would stop the search: checked with differences */
		if (fell < lm->ftol || moved < lm->xtol) {
			if (jac_kind == JAC_DIFFERENCES)
				break;
			jac_kind = JAC_NONE;
		} else {
			jac_kind = JAC_BROYDEN;
		}
	}
	*chi2 = chi0;
	*evaluations = used;
	return 0;
}
