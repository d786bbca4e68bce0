/* Levenberg–Marquardt for a few bounded nonlinear parameters of a long residual vector
 * (Marquardt 1963): the Jacobian by forward differences, then by Broyden's rank-one updates
 * (Broyden 1965) until a step fails or the search would stop, Huber's IRLS weights for a
 * robust χ², and a box. The fitter's roughness searches use it (pearl_fit_search.c), whose
 * linear parameters are solved at every point (variable projection, Golub & Pereyra 1973).
 * Written here because the libraries at hand lack a part of it: NLopt has no least-squares
 * method, and MINPACK's and GSL's Levenberg–Marquardt take no bounds (a growth or body
 * brightness at its bound is common here) nor Huber's weights. */
#ifndef PEARLRIG_LEVENBERG_MARQUARDT_H
#define PEARLRIG_LEVENBERG_MARQUARDT_H

#include <stddef.h>

#define LM_MAX_PARAMS 3
#define LM_BUFFERS (LM_MAX_PARAMS + 2) /* residual vectors a problem's buffer holds */

struct lm_problem {
	int n;                     /* parameters, 1 .. LM_MAX_PARAMS */
	int budget;                /* evaluations at most */
	const double *lb, *ub;     /* the box */
	const double *h;           /* the forward differences' steps */
	const double *max_step;    /* a step's largest move per parameter (NULL: none) */
	double ftol;               /* stop: χ² fell by less than this ... */
	double xtol;               /* ... or x moved by less than this (|δ|₁) */
	double huber_k;            /* > 0: χ² = Σ Huber's ρ(z) over the first *m_huber */
	/* χ² at x, with the normalised residuals z[0 .. *m − 1] (*m the same at every x, at most
	 * cap; the first *m_huber of them Huber's when huber_k > 0, the rest squared) */
	double (*eval)(void *ctx, const double *x, float *z, size_t *m, size_t *m_huber);
	void *ctx;
	float *buf;                /* LM_BUFFERS × cap floats */
	size_t cap;
};

/* Minimise from x (inside the box), leaving x and *chi2 at the best point and the
 * evaluations used in *evaluations. It stops after the last step, the undamped step of a
 * Jacobian by differences whose model gains less than ftol (taken if it lowers χ²); after
 * an accepted step of such a Jacobian that lowered χ² by less than ftol or moved x by less
 * than xtol (a Broyden Jacobian's is checked with differences first); at the budget; or when
 * LM_REJECTS_MAX damped steps in a row fail. 0; −EINVAL (n out of range); −EIO where the
 * first evaluation failed or gave more than cap residuals. */
int lm_minimise(const struct lm_problem *lm, double *x, double *chi2, int *evaluations);

#endif
