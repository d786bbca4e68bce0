/* Lookup in the tables embedded from the data/ CSV files (see data_tables.h). */
#include "data_tables.h"

static double row_nm(const struct data_table *t, int row)
{
	return t->values[(long)row * t->cols];
}

static double cell(const struct data_table *t, int row, int col)
{
	return t->values[(long)row * t->cols + col];
}

double data_table_interp(const struct data_table *t, int col, double lambda_nm)
{
	int lo, hi;
	double x0, x1, y0, y1;

	if (!t || !t->values || t->rows < 1 || col < 0 || col >= t->cols)
		return 0.0;
	/* Written so that NaN falls outside too. */
	if (!(lambda_nm >= row_nm(t, 0) && lambda_nm <= row_nm(t, t->rows - 1)))
		return 0.0;

	/* Bisect for row_nm(lo) <= lambda_nm < row_nm(hi). */
	lo = 0;
	hi = t->rows - 1;
	while (hi - lo > 1) {
		int mid = lo + (hi - lo) / 2;

		if (row_nm(t, mid) <= lambda_nm)
			lo = mid;
		else
			hi = mid;
	}

	x0 = row_nm(t, lo);
	x1 = row_nm(t, hi);
	y0 = cell(t, lo, col);
	y1 = cell(t, hi, col);
	if (lambda_nm == x0)
		return y0;
	if (lambda_nm == x1)
		return y1;
	return y0 + (y1 - y0) * ((lambda_nm - x0) / (x1 - x0));
}
