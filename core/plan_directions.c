/* The lighting directions a plan spans (plan_directions.h). */
#include "plan_directions.h"

#include <math.h>

/* A ← Pᵀ A P zeroing a_pq (A symmetric 3 × 3, row major). */
static void jacobi_rotate(double *a, int p, int q)
{
	double apq = a[p * 3 + q], theta, t, c, s;

	if (apq == 0)
		return;
	theta = (a[q * 3 + q] - a[p * 3 + p]) / (2 * apq);
	t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1));
	c = 1 / sqrt(t * t + 1);
	s = t * c;
	for (int k = 0; k < 3; k++) { /* A P: columns p and q */
		double akp = a[k * 3 + p], akq = a[k * 3 + q];

		a[k * 3 + p] = c * akp - s * akq;
		a[k * 3 + q] = s * akp + c * akq;
	}
	for (int k = 0; k < 3; k++) { /* Pᵀ (A P): rows p and q */
		double apk = a[p * 3 + k], aqk = a[q * 3 + k];

		a[p * 3 + k] = c * apk - s * aqk;
		a[q * 3 + k] = s * apk + c * aqk;
	}
}

/* The cyclic Jacobi method (Golub & Van Loan, Matrix Computations, §8.5; the rotation as in
 * Numerical Recipes §11.1): rotations Pᵀ A P that each zero one off-diagonal entry, with
 * θ = (a_qq − a_pp) / (2 a_pq), t = sgn θ / (|θ| + √(θ² + 1)), c = 1/√(t² + 1), s = t c,
 * until the off-diagonal part is below rounding; the diagonal is then the eigenvalues, each
 * to about the machine precision of ‖A‖ (also where two coincide, where the trigonometric
 * closed form loses half the digits). A few sweeps converge a 3 × 3 matrix. */
double plan_sym3_min_eigenvalue(const double *A)
{
	double a[9];

	for (int i = 0; i < 9; i++)
		a[i] = A[i];
	for (int sweep = 0; sweep < 50; sweep++) {
		double off = a[1] * a[1] + a[2] * a[2] + a[5] * a[5];
		double diag = a[0] * a[0] + a[4] * a[4] + a[8] * a[8];

		if (!(off > 1e-32 * diag))
			break;
		for (int p = 0; p < 2; p++)
			for (int q = p + 1; q < 3; q++)
				jacobi_rotate(a, p, q);
	}
	return fmin(a[0], fmin(a[4], a[8]));
}

/* M = Σ_k g_k E_k E_kᵀ / |E_k|, E_k = Σ_l d_kl e_l (plan_directions.h) */
static void direction_matrix(const double (*e)[3], int L, const struct plan *pl, double *M)
{
	for (int i = 0; i < 9; i++)
		M[i] = 0;
	for (int k = 0; k < pl->pattern_count; k++) {
		double E[3] = { 0, 0, 0 }, len;

		for (int l = 0; l < L; l++)
			for (int c = 0; c < 3; c++)
				E[c] += pl->drive[k][l] * e[l][c];
		len = sqrt(E[0] * E[0] + E[1] * E[1] + E[2] * E[2]);
		if (!(len > 0))
			continue;
		for (int a = 0; a < 3; a++)
			for (int b = 0; b < 3; b++)
				M[a * 3 + b] += pl->exposure_us[k] * E[a] * E[b] / len;
	}
}

double plan_direction_share(const double (*irradiance)[3], int led_count, const struct plan *pl)
{
	double M[9], tr, lmin;

	direction_matrix(irradiance, led_count, pl, M);
	tr = M[0] + M[4] + M[8];
	if (!(tr > 0))
		return 0;
	lmin = plan_sym3_min_eigenvalue(M);
	/* rounding leaves a rank-deficient M's smallest eigenvalue at ±1e-16 tr */
	return fmin(1.0, fmax(0.0, 3 * lmin / tr));
}
