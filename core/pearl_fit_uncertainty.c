/* The fit's uncertainties: the Gauss–Newton curvature JᵀWJ at the optimum, inverted for the
 * parameters' covariance. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The model at every region value (index list vi: p, px, c packed), with the current images
 * and linear parameters. */
struct value_index {
	int n;
	int *p, *px, *c;
};

static int value_index_build(const struct fit *f, struct value_index *vi)
{
	int n = 0;

	for (int p = 0; p < f->P; p++)
		for (int px = 0; px < f->npx; px++)
			if (f->region[px])
				for (int c = 0; c < 3; c++)
					n += f->w[((size_t)p * f->npx + px) * 3 + c] > 0;
	vi->p = malloc(sizeof(int) * (size_t)(n ? n : 1));
	vi->px = malloc(sizeof(int) * (size_t)(n ? n : 1));
	vi->c = malloc(sizeof(int) * (size_t)(n ? n : 1));
	if (!vi->p || !vi->px || !vi->c)
		return -ENOMEM;
	vi->n = 0;
	for (int p = 0; p < f->P; p++)
		for (int px = 0; px < f->npx; px++)
			if (f->region[px])
				for (int c = 0; c < 3; c++)
					if (f->w[((size_t)p * f->npx + px) * 3 + c] > 0) {
						vi->p[vi->n] = p;
						vi->px[vi->n] = px;
						vi->c[vi->n] = c;
						vi->n++;
					}
	return 0;
}

static void value_index_free(struct value_index *vi)
{
	free(vi->p);
	free(vi->px);
	free(vi->c);
}

/* The model at value (p, px, c) as fit_model_value, with its columns for the linear
 * parameters into cols (value_row's; all 0 where the pixel has no sample). */
static double model_value_cols(const struct fit *f, int p, int px, int c, double *cols)
{
	int i = f->pix_smp[px];
	double off, m;

	if (i < 0) {
		memset(cols, 0, sizeof(double) * NLIN_MAX);
		return f->bg[p][c];
	}
	value_row(f, p, i, c, cols, &off);
	m = off;
	for (int j = 0; j < f->nlin; j++)
		m += cols[j] * f->x[j];
	return m;
}

/* Render the state (ln m, growth, geometry g) without solving the linear parameters. */
static int render_state(struct fit *f, const struct geom *g, int geometry_changed)
{
	int err = 0;

	if (geometry_changed) {
		err = fit_sample_geometry(f, g);
		if (!err)
			err = fit_render_static(f);
	}
	if (!err)
		err = fit_render_specular(f);
	return err;
}

/* fit_sample_geometry's cache of a geometry's samples, traded with the fit's (cache_swap). */
struct sample_cache {
	struct geom g;
	int ok, n;
	struct render_sample *smp, *sub;
	unsigned char *have;
};

/* x and y swap */
#define TRADE(x, y)                     \
	do {                            \
		__typeof__(x) t_ = (x); \
		(x) = (y);              \
		(y) = t_;               \
	} while (0)

static void cache_swap(struct fit *f, struct sample_cache *c)
{
	TRADE(f->smp_g, c->g);
	TRADE(f->smp_g_ok, c->ok);
	TRADE(f->smp_g_n, c->n);
	TRADE(f->smp_g_smp, c->smp);
	TRADE(f->sub_cache, c->sub);
	TRADE(f->sub_have, c->have);
}

int fit_post_direct;

/* The estimate's samples and images at fit_curvature's start, kept through the steps'
 * geometries and put back where sampling and rendering it again would give the same: the
 * box-filtered pixels the same (the steps' outlines may add theirs), a whole sampling
 * (chi2_bg), the specular images the state's. */
struct estimate {
	int ok, stashed, ns, nfine, spec_ok, spec_at_entry;
	long nval_bg;
	double chi2_bg, spec_at[5];
	struct render_sample *smp, *fine_sub;
	float *fine_cov;
	double *fine_covsum;
	float (*fine_shade)[RENDER_COMPONENT_COUNT][3];
	float (*fine_spec)[2][3];
	int *ints; /* spx, pix_smp, fine_smp: [3][npx] */
	float *ngeo, *img;
	unsigned char *fine_px;
};

static void estimate_free(struct estimate *e)
{
	free(e->ints);
	free(e->ngeo);
	free(e->img);
	free(e->fine_px);
	e->ok = 0;
}

static void estimate_keep(struct fit *f, struct estimate *e)
{
	size_t npx = (size_t)f->npx;

	memset(e, 0, sizeof(*e));
	if (fit_post_direct || !fit_spec_current(f) || isnan(f->chi2_bg))
		return;
	e->ints = malloc(sizeof(int) * 3 * npx);
	e->ngeo = malloc(sizeof(float) * 3 * npx);
	e->img = malloc(sizeof(float) * fit_images_size(f));
	e->fine_px = malloc(npx);
	if (!e->ints || !e->ngeo || !e->img || !e->fine_px) {
		estimate_free(e); /* rendered again instead */
		return;
	}
	memcpy(e->ints, f->spx, sizeof(int) * npx);
	memcpy(e->ints + npx, f->pix_smp, sizeof(int) * npx);
	memcpy(e->ints + 2 * npx, f->fine_smp, sizeof(int) * npx);
	memcpy(e->ngeo, f->ngeo, sizeof(float) * 3 * (size_t)f->ns);
	memcpy(e->fine_px, f->fine_px, npx);
	fit_images_keep(f, e->img, 1);
	e->ns = f->ns;
	e->nfine = f->nfine;
	e->chi2_bg = f->chi2_bg;
	e->nval_bg = f->nval_bg;
	e->spec_ok = f->spec_ok;
	e->spec_at_entry = f->spec_at_entry;
	memcpy(e->spec_at, f->spec_at, sizeof(e->spec_at));
	e->ok = 1;
}

/* The samples' arrays of f and e trade places. */
static void estimate_trade(struct fit *f, struct estimate *e)
{
	TRADE(f->smp, e->smp);
	TRADE(f->fine_sub, e->fine_sub);
	TRADE(f->fine_cov, e->fine_cov);
	TRADE(f->fine_covsum, e->fine_covsum);
	TRADE(f->fine_shade, e->fine_shade);
	TRADE(f->fine_spec, e->fine_spec);
}

/* The estimate's samples taken from f (which then has none) before a new geometry frees
 * them. */
static void estimate_stash(struct fit *f, struct estimate *e)
{
	if (!e->ok || e->stashed)
		return;
	estimate_trade(f, e);
	e->stashed = 1;
}

/* The estimate back into f at geometry g0 (1), or not (0: to be sampled and rendered again,
 * the stash freed). */
static int estimate_put_back(struct fit *f, struct estimate *e, const struct geom *g0, int use)
{
	size_t npx = (size_t)f->npx;

	use = use && e->ok && e->stashed && !memcmp(e->fine_px, f->fine_px, npx);
	if (use) {
		estimate_trade(f, e); /* e then holds the last step's, freed below */
		f->ns = e->ns;
		f->nfine = e->nfine;
		memcpy(f->spx, e->ints, sizeof(int) * npx);
		memcpy(f->pix_smp, e->ints + npx, sizeof(int) * npx);
		memcpy(f->fine_smp, e->ints + 2 * npx, sizeof(int) * npx);
		memcpy(f->ngeo, e->ngeo, sizeof(float) * 3 * (size_t)f->ns);
		f->chi2_bg = e->chi2_bg;
		f->nval_bg = e->nval_bg;
		f->g = *g0;
		fit_terms_drop(f); /* the steps' terms and specular context */
		f->static_gen++;
		fit_images_keep(f, e->img, 0);
		f->spec_ok = e->spec_ok;
		f->spec_at_entry = e->spec_at_entry;
		memcpy(f->spec_at, e->spec_at, sizeof(f->spec_at));
	}
	free(e->smp);
	free(e->fine_sub);
	free(e->fine_cov);
	free(e->fine_covsum);
	free(e->fine_shade);
	free(e->fine_spec);
	estimate_free(e);
	return use;
}

/* Invert a symmetric positive definite n × n matrix in place (Cholesky). 0 or -1. */
int fit_spd_invert(double *a, int n)
{
	double L[NPAR_MAX * NPAR_MAX], inv[NPAR_MAX * NPAR_MAX];

	memset(L, 0, sizeof(double) * n * n); /* L[i * n + j]: the first n² */
	for (int i = 0; i < n; i++)
		for (int j = 0; j <= i; j++) {
			double s = a[i * n + j];

			for (int k = 0; k < j; k++)
				s -= L[i * n + k] * L[j * n + k];
			if (i == j) {
				if (!(s > 0))
					return -1;
				L[i * n + i] = sqrt(s);
			} else {
				L[i * n + j] = s / L[j * n + j];
			}
		}
	/* columns of L⁻¹, then inv = L⁻ᵀ L⁻¹ */
	for (int col = 0; col < n; col++) {
		double y[NPAR_MAX];

		for (int i = 0; i < n; i++) {
			double s = i == col;

			for (int k = 0; k < i; k++)
				s -= L[i * n + k] * y[k];
			y[i] = s / L[i * n + i];
		}
		for (int i = n - 1; i >= 0; i--) {
			double s = y[i];

			for (int k = i + 1; k < n; k++)
				s -= L[k * n + i] * y[k];
			y[i] = s / L[i * n + i];
		}
		for (int i = 0; i < n; i++)
			inv[i * n + col] = y[i];
	}
	memcpy(a, inv, sizeof(double) * n * n);
	return 0;
}

/* The covariance of (x_0..x_{nlin−1}, ln m, growth, u, v, D) from JᵀWJ at the optimum; the
 * nonlinear columns by central differences with the linear parameters held. A column with
 * no information gets an infinite variance. */
int fit_curvature(struct fit *f, double *cov, int *npar)
{
	const double h[NNL] = { 0.03, 0.08, 0.15 * f->mm_per_px_r, 0.15 * f->mm_per_px_r,
				0.3 * f->mm_per_px_r };
	struct value_index vi = { 0 };
	struct sample_cache kept = { 0 };
	struct estimate est;
	struct geom g0 = f->g;
	double ln_m0 = f->ln_m, gr0 = f->growth, A[NPAR_MAX * NPAR_MAX];
	int n = f->nlin + NNL, err, keep[NPAR_MAX], nk = 0;
	float *d = NULL;

	err = value_index_build(f, &vi);
	if (!err) {
		d = malloc(sizeof(float) * (size_t)(vi.n ? vi.n : 1) * NNL);
		if (!d)
			err = -ENOMEM;
	}
	/* the estimate kept through the steps' geometries, and its cached samples (each step's
	 * cached apart) for its sampling at the end where it is not put back */
	estimate_keep(f, &est);
	if (!fit_post_direct)
		cache_swap(f, &kept);
	for (int q = 0; q < NNL && !err; q++)
		for (int sgn = -1; sgn <= 1 && !err; sgn += 2) {
			struct geom g = g0;
			/* a one-sided difference where the step would leave the bounds (growth
			 * at 0, ln m at its ends): the lower point is then the optimum itself */
			double lo = q == 0 ? ln_m0 - h[0] < LN_M_MIN : q == 1 ? gr0 - h[1] < GROWTH_MIN : 0;
			double hi = q == 0 ? ln_m0 + h[0] > LN_M_MAX : q == 1 ? gr0 + h[1] > GROWTH_MAX : 0;
			double step = sgn < 0 ? (lo ? 0 : -h[q]) : (hi ? 0 : h[q]);
			double span = (lo ? 0 : h[q]) + (hi ? 0 : h[q]);

			f->ln_m = ln_m0 + (q == 0 ? step : 0);
			f->growth = gr0 + (q == 1 ? step : 0);
			if (q >= 2) {
				fit_geom_at(f, &g0, q == 2 ? step : 0, q == 3 ? step : 0,
					g0.diameter + (q == 4 ? step : 0), &g);
				estimate_stash(f, &est);
			}
			err = render_state(f, &g, q >= 2);
			for (int v = 0; v < vi.n && !err; v++) {
				double m = fit_model_value(f, vi.p[v], vi.px[v], vi.c[v]);
				float *dv = &d[(size_t)v * NNL + q];

				*dv = sgn < 0 ? (float)m : (float)((m - *dv) / span);
			}
		}
	f->ln_m = ln_m0;
	f->growth = gr0;
	if (!fit_post_direct) {
		fit_sample_cache_free(f); /* the steps' */
		cache_swap(f, &kept);
	}
	if (!estimate_put_back(f, &est, &g0, !err) && !err)
		err = render_state(f, &g0, 1);
	if (err) {
		value_index_free(&vi);
		free(d);
		return err;
	}
	memset(A, 0, sizeof(A));
	for (int v = 0; v < vi.n; v++) {
		double row[NPAR_MAX], wt = f->w[((size_t)vi.p[v] * f->npx + vi.px[v]) * 3 + vi.c[v]];
		int nz[NPAR_MAX], nn = 0;

		model_value_cols(f, vi.p[v], vi.px[v], vi.c[v], row);
		for (int q = 0; q < NNL; q++)
			row[f->nlin + q] = d[(size_t)v * NNL + q];
		/* the other channels' albedo columns are 0 (value_row): their terms add +0 to A,
		 * which is never −0 */
		for (int j = 0; j < n; j++)
			if (j >= 3 || j == vi.c[v])
				nz[nn++] = j;
		for (int a = 0; a < nn; a++)
			for (int b = 0; b <= a; b++)
				A[nz[a] * n + nz[b]] += wt * row[nz[a]] * row[nz[b]];
	}
	value_index_free(&vi);
	free(d);
	for (int j = 0; j < n; j++)
		for (int k = 0; k < j; k++)
			A[k * n + j] = A[j * n + k];
	/* invert over the columns that carry information */
	for (int j = 0; j < n; j++)
		if (A[j * n + j] > 0)
			keep[nk++] = j;
	{
		double S[NPAR_MAX * NPAR_MAX];

		for (int a = 0; a < nk; a++)
			for (int b = 0; b < nk; b++)
				S[a * nk + b] = A[keep[a] * n + keep[b]];
		for (int j = 0; j < n * n; j++)
			cov[j] = 0;
		for (int j = 0; j < n; j++)
			cov[j * n + j] = INFINITY;
		if (nk > 0 && !fit_spd_invert(S, nk))
			for (int a = 0; a < nk; a++)
				for (int b = 0; b < nk; b++)
					cov[keep[a] * n + keep[b]] = S[a * nk + b];
	}
	*npar = n;
	return 0;
}
