/* Small symmetric positive definite systems by Cholesky (cholesky.h). */
#include "cholesky.h"

#include <math.h>

int chol_solve_subset(const double *A, const double *b, int n, const int *free_, double *x)
{
	double L[CHOL_MAX * CHOL_MAX], y[CHOL_MAX];
	int idx[CHOL_MAX], m = 0;

	if (n > CHOL_MAX)
		return -1;

	for (int j = 0; j < n; j++) {
		x[j] = 0;
		if (free_[j])
			idx[m++] = j;
	}
	for (int i = 0; i < m; i++)
		for (int j = 0; j <= i; j++) {
			double s = A[idx[i] * n + idx[j]];

			for (int k = 0; k < j; k++)
				s -= L[i * CHOL_MAX + k] * L[j * CHOL_MAX + k];
			if (i == j) {
				if (!(s > 0))
					return -1;
				L[i * CHOL_MAX + i] = sqrt(s);
			} else {
				L[i * CHOL_MAX + j] = s / L[j * CHOL_MAX + j];
			}
		}
	for (int i = 0; i < m; i++) {
		double s = b[idx[i]];

		for (int k = 0; k < i; k++)
			s -= L[i * CHOL_MAX + k] * y[k];
		y[i] = s / L[i * CHOL_MAX + i];
	}
	for (int i = m - 1; i >= 0; i--) {
		double s = y[i];

		for (int k = i + 1; k < m; k++)
			s -= L[k * CHOL_MAX + i] * y[k];
		y[i] = s / L[i * CHOL_MAX + i];
	}
	for (int i = 0; i < m; i++)
		x[idx[i]] = y[i];
	return 0;
}

