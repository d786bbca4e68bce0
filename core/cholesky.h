/* Small symmetric positive definite systems by Cholesky, over a chosen subset of their
 * unknowns (the fitter's linear solves, Levenberg–Marquardt's damped steps). */
#ifndef PEARLRIG_CHOLESKY_H
#define PEARLRIG_CHOLESKY_H

#define CHOL_MAX 16 /* the largest n */

/* Solve A x = b (n × n symmetric positive definite, row-major) by Cholesky on the index set
 * `free_` (others 0). Returns 0, or -1 (not positive definite, or n above CHOL_MAX). */
int chol_solve_subset(const double *A, const double *b, int n, const int *free_, double *x);

#endif
