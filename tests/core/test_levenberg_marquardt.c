/* Levenberg–Marquardt (core/levenberg_marquardt.h) against closed forms: a straight line's
 * normal equations, a bound's conditional optimum, Huber's M-estimate of location,
 * an exponential decay and Rosenbrock's valley; its errors. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <errno.h>
#include <math.h>
#include <stdlib.h>

#include "levenberg_marquardt.h"
#include "test_util.h"

#define NPTS 40
#define HUBER_K_TEST 3.0

/* A problem's data: points (t, y) with the noise σ, the residuals' model, and the Huber's
 * count (the rest squared). */
enum model { LINE, DECAY, LOCATION, ROSENBROCK };

struct data {
	enum model model;
	int n_pts;
	double t[NPTS], y[NPTS], sigma;
	size_t m_huber;
	double huber_k;
	int calls;
	int fail_first;
};

static double rho(double z, double k)
{
	return fabs(z) <= k ? z * z : 2 * k * fabs(z) - k * k;
}

/* χ² from the residuals in double (z, the search's, in float) */
static double eval(void *ctx, const double *x, float *z, size_t *m, size_t *m_huber)
{
	struct data *d = ctx;
	double chi2 = 0, r[NPTS];

	d->calls++;
	if (d->fail_first)
		return NAN;
	if (d->model == ROSENBROCK) {
		r[0] = 10 * (x[1] - x[0] * x[0]);
		r[1] = 1 - x[0];
		*m = 2;
	} else {
		for (int i = 0; i < d->n_pts; i++) {
			double model = d->model == LINE ? x[0] + x[1] * d->t[i] :
				       d->model == DECAY ? x[0] * exp(-x[1] * d->t[i]) : x[0];

			r[i] = (d->y[i] - model) / d->sigma;
		}
		*m = (size_t)d->n_pts;
	}
	*m_huber = d->m_huber;
	for (size_t v = 0; v < *m; v++) {
		z[v] = (float)r[v];
		chi2 += v < d->m_huber ? rho(r[v], d->huber_k) : r[v] * r[v];
	}
	return chi2;
}

static float buf[LM_BUFFERS * NPTS];
static const double h_step[LM_MAX_PARAMS] = { 1e-3, 1e-3, 1e-3 };

static struct lm_problem problem(struct data *d, int n, const double *lb, const double *ub)
{
	struct lm_problem lm = {
		.n = n, .budget = 200, .lb = lb, .ub = ub, .h = h_step, .ftol = 1e-6,
		.xtol = 1e-9, .huber_k = d->huber_k, .eval = eval, .ctx = d, .buf = buf,
		.cap = NPTS,
	};

	return lm;
}

/* y = 1.5 + 2 t with a fixed pattern of noise, σ 0.1 */
static void line_data(struct data *d)
{
	*d = (struct data){ .model = LINE, .n_pts = NPTS, .sigma = 0.1 };
	for (int i = 0; i < NPTS; i++) {
		d->t[i] = i / (double)(NPTS - 1);
		d->y[i] = 1.5 + 2 * d->t[i] + 0.1 * sin(7.3 * i);
	}
}

/* The straight line's least squares (normal equations): b = Sty / Stt, a = ȳ − b t̄. */
static void line_closed_form(const struct data *d, double *a, double *b)
{
	double tm = 0, ym = 0, stt = 0, sty = 0;

	for (int i = 0; i < d->n_pts; i++) {
		tm += d->t[i] / d->n_pts;
		ym += d->y[i] / d->n_pts;
	}
	for (int i = 0; i < d->n_pts; i++) {
		stt += (d->t[i] - tm) * (d->t[i] - tm);
		sty += (d->t[i] - tm) * (d->y[i] - ym);
	}
	*b = sty / stt;
	*a = ym - *b * tm;
}

static void test_line_is_the_normal_equations(void **state)
{
	(void)state;
	struct data d;
	double lb[2] = { -10, -10 }, ub[2] = { 10, 10 }, x[2] = { 0, 0 }, a, b, chi2, best = 0;
	int used;
	struct lm_problem lm;

	line_data(&d);
	lm = problem(&d, 2, lb, ub);
	line_closed_form(&d, &a, &b);
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), 0);
	assert_double_equal(x[0], a, 1e-4);
	assert_double_equal(x[1], b, 1e-4);
	for (int i = 0; i < d.n_pts; i++)
		best += pow((d.y[i] - a - b * d.t[i]) / d.sigma, 2);
	assert_double_equal(chi2, best, 1e-4 * best);
	/* linear: the first Gauss–Newton step is the answer, and a second set of differences
	 * finds nothing left (1 + 2 + 1 + a failed Broyden step + 2) */
	if (used > 8) fail_msg("used %d", used);
	assert_int_equal(used, d.calls);
}

/* With b's bound below its optimum, b sits on the bound and a is the best for that b:
 * a = mean(y − b t). */
static void test_bound_gives_the_conditional_optimum(void **state)
{
	(void)state;
	struct data d;
	double lb[2] = { -10, -10 }, ub[2] = { 10, 1.5 }, x[2] = { 0, 0 }, a = 0, chi2;
	int used;
	struct lm_problem lm;

	line_data(&d);
	lm = problem(&d, 2, lb, ub);
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), 0);
	for (int i = 0; i < d.n_pts; i++)
		a += (d.y[i] - 1.5 * d.t[i]) / d.n_pts;
	assert_double_equal(x[1], 1.5, 1e-12);
	assert_double_equal(x[0], a, 1e-4);
}

/* Huber's M-estimate of location solves Σ ψ((y − θ)/σ) = 0, ψ(z) = z within k and ±k
 * beyond: with four values 0, 0.1, −0.1, 0.2 within and 10 beyond (σ 0.1),
 * θ = (Σ inliers + k σ) / 4 = 0.125, where the mean is 2.04. */
static void test_huber_location(void **state)
{
	(void)state;
	const double y[5] = { 0, 0.1, -0.1, 0.2, 10 };
	struct data d = { .model = LOCATION, .n_pts = 5, .sigma = 0.1, .m_huber = 5,
			  .huber_k = HUBER_K_TEST };
	double lb[1] = { -100 }, ub[1] = { 100 }, x[1] = { 1 }, chi2;
	int used;
	struct lm_problem lm;

	for (int i = 0; i < 5; i++)
		d.y[i] = y[i];
	lm = problem(&d, 1, lb, ub);
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), 0);
	assert_double_equal(x[0], (0 + 0.1 - 0.1 + 0.2 + HUBER_K_TEST * 0.1) / 4, 1e-5);
	/* past m_huber the same values are squared: the plain mean */
	d.m_huber = 0;
	x[0] = 1;
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), 0);
	assert_double_equal(x[0], 2.04, 1e-5);
}

/* y = 2 e^{−0.7 t}, no noise: (2, 0.7) from (1, 0.3). */
static void test_exponential_decay(void **state)
{
	(void)state;
	struct data d = { .model = DECAY, .n_pts = NPTS, .sigma = 0.01 };
	double lb[2] = { 0, 0 }, ub[2] = { 10, 5 }, x[2] = { 1, 0.3 }, chi2;
	int used;
	struct lm_problem lm;

	for (int i = 0; i < NPTS; i++) {
		d.t[i] = 0.1 * i;
		d.y[i] = 2 * exp(-0.7 * d.t[i]);
	}
	lm = problem(&d, 2, lb, ub);
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), 0);
	assert_double_equal(x[0], 2, 1e-4);
	assert_double_equal(x[1], 0.7, 1e-4);
	assert_true(chi2 < 1e-6);
}

/* Rosenbrock's valley as residuals (10 (y − x²), 1 − x), its minimum (1, 1). */
static void test_rosenbrock(void **state)
{
	(void)state;
	struct data d = { .model = ROSENBROCK };
	double lb[2] = { -5, -5 }, ub[2] = { 5, 5 }, x[2] = { -1.2, 1 }, chi2;
	int used;
	struct lm_problem lm;

	lm = problem(&d, 2, lb, ub);
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), 0);
	assert_double_equal(x[0], 1, 1e-3);
	assert_double_equal(x[1], 1, 2e-3);
	assert_true(used <= lm.budget);
}

static void test_errors(void **state)
{
	(void)state;
	struct data d;
	double lb[2] = { -10, -10 }, ub[2] = { 10, 10 }, x[2] = { 0, 0 }, chi2;
	int used;
	struct lm_problem lm;

	line_data(&d);
	lm = problem(&d, 2, lb, ub);
	lm.n = 0;
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), -EINVAL);
	lm.n = LM_MAX_PARAMS + 1;
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), -EINVAL);
	lm.n = 2;
	d.fail_first = 1;
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), -EIO);
	assert_int_equal(used, 1);
	d.fail_first = 0;
	lm.cap = NPTS / 2; /* fewer than the residuals */
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), -EIO);
	/* a budget of one: the start point, unchanged */
	lm.cap = NPTS;
	lm.budget = 1;
	x[0] = x[1] = 0.5;
	assert_int_equal(lm_minimise(&lm, x, &chi2, &used), 0);
	assert_int_equal(used, 1);
	assert_double_equal(x[0], 0.5, 0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_line_is_the_normal_equations),
		cmocka_unit_test(test_bound_gives_the_conditional_optimum),
		cmocka_unit_test(test_huber_location),
		cmocka_unit_test(test_exponential_decay),
		cmocka_unit_test(test_rosenbrock),
		cmocka_unit_test(test_errors),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
