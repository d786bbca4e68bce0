/* The fit's linear least squares: for fixed nonlinear parameters, equation (1) of pearl_fit.c
 * is linear in the albedo and the strengths, solved by non-negative weighted least squares
 * (variable projection), robust (Huber) while the grain is unknown, clipped values censored. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "cholesky.h"
#include "v4f.h"
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

/* min ½ xᵀAx − bᵀx subject to x >= 0 (Lawson & Hanson's active set on the normal equations).
 * A column with no information (zero diagonal) stays at 0. */
static void nnls_normal(const double *A, const double *b, int n, double *x)
{
	int free_[NPAR_MAX];
	double xs[NPAR_MAX];

	for (int j = 0; j < n; j++) {
		free_[j] = A[j * n + j] > 0;
		x[j] = 0;
	}
	for (int iter = 0; iter < 4 * n + 4; iter++) {
		int worst = -1, add = -1;
		double gmax = 0;

		if (chol_solve_subset(A, b, n, free_, xs)) {
			/* degenerate: drop the free column with the smallest diagonal */
			int k = -1;

			for (int j = 0; j < n; j++)
				if (free_[j] && (k < 0 || A[j * n + j] < A[k * n + k]))
					k = j;
			if (k < 0)
				return;
			free_[k] = 0;
			continue;
		}
		for (int j = 0; j < n; j++)
			if (free_[j] && xs[j] < 0 && (worst < 0 || xs[j] < xs[worst]))
				worst = j;
		if (worst >= 0) {
			free_[worst] = 0;
			continue;
		}
		memcpy(x, xs, sizeof(double) * n);
		/* a fixed variable whose gradient wants it positive is freed */
		for (int j = 0; j < n; j++) {
			double g = b[j];

			if (free_[j] || !(A[j * n + j] > 0))
				continue;
			for (int k = 0; k < n; k++)
				g -= A[j * n + k] * x[k];
			if (g > gmax * (1 + 1e-12) && g > 1e-12 * fabs(b[j]) + 1e-300) {
				gmax = g;
				add = j;
			}
		}
		if (add < 0)
			return;
		free_[add] = 1;
	}
}

/* The least squares' rows are kept by channel (a value's albedo column is its channel's;
 * the other two channels' are 0), each field an array of its own, 4 floats at a time: the
 * albedo column, interference, blur, highlight (when fitted), the target (frame less the
 * known part) and the weight (Huber's factor a block at a time: fit_solve_linear). Every
 * channel's rows are padded to a multiple of 4 with rows of weight 0. */
enum { ROW_A, ROW_I, ROW_B, ROW_H, ROW_T, ROW_W, ROW_FIELDS };
#define ROW_BLOCK 64 /* rows summed in single precision before the double sums */

/* Huber's weights at x: w min(1, k / |z|), z the normalised residual (4 rows at a time),
 * of rows v0 .. v1 − 1 into we[0 .. v1 − v0 − 1]. */
static void rows_huber(const struct fit *f, float *const r[ROW_FIELDS], size_t v0, size_t v1,
		       int c, float *we)
{
	v4f xa = v4f_set1(f->x[c]), xi = v4f_set1(f->x[3]), xb = v4f_set1(f->x[4]);
	v4f xh = v4f_set1(f->nlin > 5 ? f->x[5] : 0), k = v4f_set1(HUBER_K);
	int hl = f->nlin > 5;

	for (size_t v = v0; v < v1; v += 4) {
		v4f w = v4f_load(r[ROW_W] + v), z, e;

		e = v4f_load(r[ROW_T] + v) - v4f_load(r[ROW_A] + v) * xa -
		    v4f_load(r[ROW_I] + v) * xi - v4f_load(r[ROW_B] + v) * xb;
		if (hl) /* else the column is 0, and e − 0 is e */
			e -= v4f_load(r[ROW_H] + v) * xh;
		z = v4f_max(v4f_sqrt(e * e * w), k);
		w = w * (k / z);
		v4f_store(we + (v - v0), w);
	}
}

/* Huber's ρ in place over m squared normalised residuals z² (m even): z² within k, and
 * 2k|z| − k² beyond (Huber 1964). SSE2's square root is IEEE's, as sqrt() is: the same
 * values, two at a time and without sqrt()'s errno branch. */
static void huber_rho(double *z2, size_t m)
{
#if defined(__SSE2__)
	const __m128d k2 = _mm_set1_pd(HUBER_K * HUBER_K), k2x = _mm_set1_pd(2 * HUBER_K);

	for (size_t v = 0; v < m; v += 2) {
		__m128d z = _mm_loadu_pd(z2 + v);
		__m128d lin = _mm_sub_pd(_mm_mul_pd(k2x, _mm_sqrt_pd(z)), k2);
		__m128d beyond = _mm_cmpgt_pd(z, k2);

		_mm_storeu_pd(z2 + v, _mm_or_pd(_mm_and_pd(beyond, lin), _mm_andnot_pd(beyond, z)));
	}
#else
	for (size_t v = 0; v < m; v++) {
		double lin = 2 * HUBER_K * sqrt(z2[v]) - HUBER_K * HUBER_K;

		z2[v] = z2[v] > HUBER_K * HUBER_K ? lin : z2[v];
	}
#endif
}

/* Solve the linear parameters for the current images and set chi2 (and nval): the weighted
 * squares over the region's unclipped values, plus, for clipped ones, the squared shortfall
 * of the model below saturation (censored data). */
/* The rows' parts that the roughness, blur and body leave alone: the albedo and
 * interference columns, the weight, the target when the highlight is fitted (else the frame's
 * value and the known part, which the highlight joins: rows_specular), each row's index into
 * the pattern images and F_p α (as value_row); the clipped values listed for their own term.
 * Every channel's rows padded to a multiple of 4 with rows of weight 0. */
static void rows_static(struct fit *f, float *const rr[3][ROW_FIELDS])
{
	int hl = f->nlin > 5;
	size_t cap = f->rows_cap, nc[3] = { 0, 0, 0 }, ncl = 0;

	for (int p = 0; p < f->P; p++) {
		const float *y = f->y + (size_t)p * f->npx * 3, *w = f->w + (size_t)p * f->npx * 3;
		size_t op = (size_t)p * f->npx * 3; /* component arrays: [pattern][sample][channel] */
		const float *pd = f->pd + op, *pi = f->pi + op;

		for (int i = 0; i < f->ns; i++) {
			int px = f->spx[i];
			double a = f->smp[i].coverage, fa = f->F[p] * a;

			if (!f->region[px] || f->excl[px])
				continue;
			for (int c = 0; c < 3; c++) {
				size_t o = (size_t)i * 3 + c, v, r;
				double wt = w[(size_t)px * 3 + c], bg = f->bg[p][c];

				if (!(wt > 0)) {
					f->clipped[ncl++] = (struct clipped_value){ p, i, c };
					continue;
				}
				v = nc[c]++;
				r = (size_t)c * cap + v;
				rr[c][ROW_A][v] = (float)(fa * pd[o]);
				rr[c][ROW_I][v] = (float)(fa * pi[o]);
				rr[c][ROW_H][v] = 0.0f;
				rr[c][ROW_W][v] = (float)wt;
				f->row_o[r] = (int)(op + o);
				f->row_fa[r] = fa;
				f->row_off[r] = a * f->cm[o] * bg + (1 - a) * bg;
				f->row_y[r] = y[(size_t)px * 3 + c];
				if (hl)
					rr[c][ROW_T][v] = (float)(f->row_y[r] - f->row_off[r]);
			}
		}
	}
	f->rows_nv = nc[0] + nc[1] + nc[2];
	for (int c = 0; c < 3; c++) {
		f->rows_nreal[c] = nc[c];
		for (; nc[c] % 4; nc[c]++)
			for (int k = 0; k < ROW_FIELDS; k++)
				rr[c][k][nc[c]] = 0;
		f->rows_nc[c] = nc[c];
	}
	f->rows_ncl = ncl;
	f->rows_ok = 1;
	f->rows_gen = f->static_gen;
	f->rows_nlin = f->nlin;
}

/* The rows' parts that change with the roughness, blur and body: the blur column, and the
 * highlight's column (fitted) or the target (the highlight in the known part); of channel
 * c's rows v0 .. v1 − 1 (the real ones among them). */
static void rows_specular(struct fit *f, float *const rr[3][ROW_FIELDS], int c, size_t v0,
			  size_t v1)
{
	int hl = f->nlin > 5;
	size_t o0 = (size_t)c * f->rows_cap;
	const int *ro = f->row_o + o0;
	const double *fa = f->row_fa + o0, *off = f->row_off + o0;
	const float *y = f->row_y + o0;
	float *rb = rr[c][ROW_B], *rh = rr[c][ROW_H], *rt = rr[c][ROW_T];

	v1 = v1 < f->rows_nreal[c] ? v1 : f->rows_nreal[c];
	for (size_t v = v0; v < v1; v++) {
		rb[v] = (float)(fa[v] * f->pb[ro[v]]);
		if (hl)
			rh[v] = (float)(fa[v] * f->phl[ro[v]]);
		else
			rt[v] = (float)(y[v] - (off[v] + fa[v] * f->phl[ro[v]]));
	}
}

/* The rows' arrays for `need` rows a channel (fit_solve_linear's, and rows_static's). */
static int rows_alloc(struct fit *f, size_t need)
{
	if (need <= f->rows_cap)
		return 0;
	free(f->rows);
	free(f->clipped);
	fit_rows_static_free(f);
	f->rows = malloc(sizeof(float) * ROW_FIELDS * 3 * need);
	f->clipped = malloc(sizeof(*f->clipped) * 3 * need);
	f->row_o = malloc(sizeof(int) * 3 * need);
	f->row_fa = malloc(sizeof(double) * 3 * need);
	f->row_off = malloc(sizeof(double) * 3 * need);
	f->row_y = malloc(sizeof(float) * 3 * need);
	f->rows_cap = f->rows && f->clipped && f->row_o && f->row_fa && f->row_off && f->row_y ?
		      need : 0;
	return f->rows_cap ? 0 : -ENOMEM;
}

/* The normalised residuals z = (t − A x) √w of rows v0 .. v0 + m − 1 (m a multiple of 4) into
 * z (fit_solve_linear's z_out). */
static void rows_z(float *const r[ROW_FIELDS], size_t v0, size_t m, double xa, double xi,
		   double xb, double xh, float *z)
{
	v4f a = v4f_set1(xa), i = v4f_set1(xi), b = v4f_set1(xb), h = v4f_set1(xh);

	for (size_t v = v0; v < v0 + m; v += 4) {
		v4f e = v4f_load(r[ROW_T] + v) - v4f_load(r[ROW_A] + v) * a -
			v4f_load(r[ROW_I] + v) * i - v4f_load(r[ROW_B] + v) * b -
			v4f_load(r[ROW_H] + v) * h;

		v4f_store(z + (v - v0), e * v4f_sqrt(v4f_load(r[ROW_W] + v)));
	}
}

void fit_solve_linear(struct fit *f)
{
	int n = f->nlin, hl = n > 5;
	size_t need = (size_t)f->P * f->ns + 4, *nc = f->rows_nc, nv, ncl, zo = 0;
	double A[NLIN_MAX * NLIN_MAX], b[NLIN_MAX], chi2 = 0;
	float *rr[3][ROW_FIELDS];

	if (rows_alloc(f, need)) {
		f->err = -ENOMEM;
		f->chi2 = HUGE_VAL;
		return;
	}
	for (int c = 0; c < 3; c++)
		for (int k = 0; k < ROW_FIELDS; k++)
			rr[c][k] = f->rows + ((size_t)c * ROW_FIELDS + k) * f->rows_cap;
	/* the rows: the columns, the target (frame less the known part), the weight (as
	 * value_row); what the roughness, blur and body leave alone kept from the last solve
	 * unless it changed */
	if (!f->rows_ok || f->rows_gen != f->static_gen || f->rows_nlin != f->nlin)
		rows_static(f, rr);
	/* (with the solve, the first pass's blocks make their own, while they are in cache) */
	if (f->hold_x)
		for (int c = 0; c < 3; c++)
			rows_specular(f, rr, c, 0, nc[c]);
	nv = f->rows_nv;
	ncl = f->rows_ncl;
	/* weighted least squares; robust: iteratively reweighted with Huber's weights,
	 * min(1, k / |z|) for a normalised residual z (Huber 1964), k = HUBER_K */
	for (int iter = 0; iter < (f->hold_x ? 0 : f->robust ? 3 : 1); iter++) {
		/* per channel: its albedo against itself, interference, blur, highlight and the
		 * target; shared: the products of interference, blur and highlight */
		double saa[3] = { 0 }, sai[3] = { 0 }, sab[3] = { 0 }, sah[3] = { 0 }, sat[3] = { 0 };
		double sii = 0, sib = 0, sih = 0, sbb = 0, sbh = 0, shh = 0, sit = 0, sbt = 0, sht = 0;

		for (int c = 0; c < 3; c++) {
			const float *ra = rr[c][ROW_A], *ri = rr[c][ROW_I], *rb = rr[c][ROW_B];
			const float *rh = rr[c][ROW_H], *rt = rr[c][ROW_T];

			for (size_t v0 = 0; v0 < nc[c]; v0 += ROW_BLOCK) {
				size_t v1 = v0 + ROW_BLOCK < nc[c] ? v0 + ROW_BLOCK : nc[c];
				v4f caa = { 0 }, cai = { 0 }, cab = { 0 }, cat = { 0 }, cii = { 0 };
				v4f cib = { 0 }, cit = { 0 }, cbb = { 0 }, cbt = { 0 };
				float we[ROW_BLOCK];
				const float *rw = rr[c][ROW_W];
				size_t wo = 0; /* row v's weight at rw[v − wo] */

				/* the block's specular parts (first pass), or its Huber weights */
				if (iter == 0) {
					rows_specular(f, rr, c, v0, v1);
				} else {
					rows_huber(f, rr[c], v0, v1, c, we);
					rw = we;
					wo = v0;
				}

				for (size_t v = v0; v < v1; v += 4) {
					v4f a = v4f_load(ra + v), ii = v4f_load(ri + v);
					v4f bb = v4f_load(rb + v), t = v4f_load(rt + v);
					v4f wt = v4f_load(rw + (v - wo)), wa = wt * a, wi = wt * ii;
					v4f wb = wt * bb;

					caa += wa * a;
					cai += wa * ii;
					cab += wa * bb;
					cat += wa * t;
					cii += wi * ii;
					cib += wi * bb;
					cit += wi * t;
					cbb += wb * bb;
					cbt += wb * t;
				}
				saa[c] += v4f_sum(caa);
				sai[c] += v4f_sum(cai);
				sab[c] += v4f_sum(cab);
				sat[c] += v4f_sum(cat);
				sii += v4f_sum(cii);
				sib += v4f_sum(cib);
				sit += v4f_sum(cit);
				sbb += v4f_sum(cbb);
				sbt += v4f_sum(cbt);
				if (!hl)
					continue;
				{
					v4f cah = { 0 }, cih = { 0 }, cbh = { 0 }, chh = { 0 }, cht = { 0 };

					for (size_t v = v0; v < v1; v += 4) {
						v4f h = v4f_load(rh + v);
						v4f wh = v4f_load(rw + (v - wo)) * h;

						cah += wh * v4f_load(ra + v);
						cih += wh * v4f_load(ri + v);
						cbh += wh * v4f_load(rb + v);
						chh += wh * h;
						cht += wh * v4f_load(rt + v);
					}
					sah[c] += v4f_sum(cah);
					sih += v4f_sum(cih);
					sbh += v4f_sum(cbh);
					shh += v4f_sum(chh);
					sht += v4f_sum(cht);
				}
			}
		}
		memset(A, 0, sizeof(A));
		for (int c = 0; c < 3; c++) {
			A[c * n + c] = saa[c];
			A[c * n + 3] = A[3 * n + c] = sai[c];
			A[c * n + 4] = A[4 * n + c] = sab[c];
			b[c] = sat[c];
			if (hl)
				A[c * n + 5] = A[5 * n + c] = sah[c];
		}
		A[3 * n + 3] = sii;
		A[3 * n + 4] = A[4 * n + 3] = sib;
		A[4 * n + 4] = sbb;
		b[3] = sit;
		b[4] = sbt;
		if (hl) {
			A[3 * n + 5] = A[5 * n + 3] = sih;
			A[4 * n + 5] = A[5 * n + 4] = sbh;
			A[5 * n + 5] = shh;
			b[5] = sht;
		}
		nnls_normal(A, b, n, f->x);
		if (f->nlin == 5)
			f->x[5] = 1;
	}
	/* chi² (robust: Huber's ρ, z² within k and 2k|z| − k² beyond) */
	for (int c = 0; c < 3; c++) {
		const float *ra = rr[c][ROW_A], *ri = rr[c][ROW_I], *rb = rr[c][ROW_B];
		const float *rh = rr[c][ROW_H], *rt = rr[c][ROW_T], *rw = rr[c][ROW_W];
		double xa = f->x[c], xi = f->x[3], xb = f->x[4], xh = hl ? f->x[5] : 0;

		/* a block's terms apart (they vectorise), then summed in order */
		for (size_t v0 = 0; v0 < nc[c]; v0 += ROW_BLOCK) {
			size_t m = nc[c] - v0 < ROW_BLOCK ? nc[c] - v0 : ROW_BLOCK;
			double z2[ROW_BLOCK];

			/* (the highlight's column is 0 unless fitted, and e − 0 is e) */
			for (size_t v = 0; v < m && hl; v++) {
				size_t q = v0 + v;
				double e = rt[q] - ra[q] * xa - ri[q] * xi - rb[q] * xb - rh[q] * xh;

				z2[v] = e * e * rw[q];
			}
			for (size_t v = 0; v < m && !hl; v++) {
				size_t q = v0 + v;
				double e = rt[q] - ra[q] * xa - ri[q] * xi - rb[q] * xb;

				z2[v] = e * e * rw[q];
			}
			if (f->z_out)
				rows_z(rr[c], v0, m, xa, xi, xb, xh, f->z_out + zo + v0);
			if (f->robust)
				huber_rho(z2, m);
			for (size_t v = 0; v < m; v++)
				chi2 += z2[v];
		}
		zo += nc[c];
	}
	/* clipped values: the model must reach their lower bound */
	for (size_t k = 0; k < ncl; k++) {
		int p = f->clipped[k].p, i = f->clipped[k].i, c = f->clipped[k].c;
		double cols[NLIN_MAX], off, m, lb = f->y[((size_t)p * f->npx + f->spx[i]) * 3 + c];

		value_row(f, p, i, c, cols, &off);
		m = off;
		for (int j = 0; j < n; j++)
			m += cols[j] * f->x[j];
		/* the mean of the readings, clipped ones at their clip, is a lower bound of the
		 * true value */
		if (m < lb)
			chi2 += (lb - m) * (lb - m) / (f->vg * lb + f->vf);
		if (f->z_out)
			f->z_out[zo + k] = m < lb ? (float)((lb - m) / sqrt(f->vg * lb + f->vf)) : 0.0f;
	}
	f->z_n = zo + ncl;
	f->z_n_rows = zo;
	f->chi2 = chi2 + f->chi2_bg;
	f->nval = (long)nv + f->nval_bg;
	f->evals++;
}
