/* The grain: the normal's tilt per pixel that best explains the residual, and its split by
 * scale into a shape the model lacks and the grain itself. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"
#include "cholesky.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>

/* The model of every sample's values, [p][ns][3], with the current images and x. */
void fit_model_samples(const struct fit *f, float *m)
{
	for (int p = 0; p < f->P; p++)
		for (int i = 0; i < f->ns; i++)
			for (int c = 0; c < 3; c++)
				m[((size_t)p * f->ns + i) * 3 + c] =
					(float)fit_model_value(f, p, f->spx[i], c);
}

/* The tangent basis at normal n: e1 along the camera's right, e2 = n × e1. */
static void tangent_basis(const struct fit *f, const float n[3], double e1[3], double e2[3])
{
	double nd[3] = { n[0], n[1], n[2] }, r = dot3(f->cam.right, nd);

	for (int k = 0; k < 3; k++)
		e1[k] = f->cam.right[k] - r * nd[k];
	if (normalize3(e1)) {
		for (int k = 0; k < 3; k++)
			e1[k] = f->cam.up[k] - dot3(f->cam.up, nd) * nd[k];
		normalize3(e1);
	}
	cross3(nd, e1, e2);
}

/* Tilt every sample's normal (and its sub-samples') by eps along its basis vector a. */
void fit_tilt_samples(struct fit *f, int a, double eps)
{
	int d2 = f->ds * f->ds;

	for (int i = 0; i < f->ns; i++) {
		double e[2][3];
		struct render_sample *sm = &f->smp[i];

		tangent_basis(f, sm->normal, e[0], e[1]);
		for (int k = 0; k < 3; k++)
			sm->normal[k] += (float)(eps * e[a][k]);
		{
			float len = sqrtf(sm->normal[0] * sm->normal[0] + sm->normal[1] * sm->normal[1] +
					  sm->normal[2] * sm->normal[2]);

			for (int k = 0; k < 3; k++)
				sm->normal[k] /= len;
		}
	}
	for (int q = 0; q < f->nfine * d2; q++) {
		struct render_sample *sm = &f->fine_sub[q];
		double e[2][3];
		float len;

		if (!(sm->coverage > 0))
			continue;
		tangent_basis(f, sm->normal, e[0], e[1]);
		for (int k = 0; k < 3; k++)
			sm->normal[k] += (float)(eps * e[a][k]);
		len = sqrtf(sm->normal[0] * sm->normal[0] + sm->normal[1] * sm->normal[1] +
			    sm->normal[2] * sm->normal[2]);
		for (int k = 0; k < 3; k++)
			sm->normal[k] /= len;
	}
}

/* One Gauss–Newton step of the tilt field: per pixel, the tilt (two tangent components) that
 * best explains the residual of the frames through the model's response to a tilt of the
 * normal, J = ∂model/∂t by a forward difference of eps — linearised photometric stereo about
 * the fitted pearl, every light and component included — with a Gaussian prior of
 * TILT_PRIOR_RAD per axis. A tilt of the lobe's width is far from linear where the highlight
 * or blur is more than TILT_SPEC_SHARE of the model, so there a value's variance gains the
 * linearisation's error, taken as TILT_HIGHLIGHT_REL of its highlight and blur s:
 * σ² → σ² + (TILT_HIGHLIGHT_REL s)². Kept so (with_highlight), the highlight's own values pin
 * down the tilt of the highlight's pixels, where the other frames' diffuse shading sees it
 * poorly (under the shipped plan two of its three independent lights), and the steps converge
 * to a highlight the grain's tilt explains rather than broadens (docs/model.md: the κ the
 * truth implies 0.9 → 0.5 with five steps; left out, the rest of the grain broadened the
 * lobe). Without with_highlight those values are left out: the first step's, which decides
 * whether the pearl has grain at all (fit_run) — a smooth pearl's highlight misfit would pass
 * for a tilt, and the later steps would take up its spots. The tilt goes into f->tilt;
 * *var_mean is the mean over the pixels of the step's variance per axis (the noise in the
 * estimate). */
#define TILT_PRIOR_RAD 0.15
#define TILT_EPS_RAD 0.01
#define TILT_MAX_RAD 0.35
#define TILT_SPEC_SHARE 0.15    /* values whose highlight and blur exceed this share: */
#define TILT_HIGHLIGHT_REL 0.3  /* their model error, relative to the highlight and blur */

/* A value's weight in the tilt step: 1 / σ², σ² raised by the linearisation's error where the
 * highlight and blur s are more than TILT_SPEC_SHARE of the model m (fit_tilt_step). */
static double tilt_value_weight(double w, double spec, double m)
{
	if (!(spec > TILT_SPEC_SHARE * m))
		return w;
	return 1 / (1 / w + (TILT_HIGHLIGHT_REL * spec) * (TILT_HIGHLIGHT_REL * spec));
}

/* The samples again with f->tilt (apply_tilt) and their images, not solved. */
static int tilt_images(struct fit *f)
{
	int err = fit_sample_geometry(f, &f->g);

	if (!err)
		err = fit_render_static(f);
	if (!err)
		err = fit_render_specular(f);
	return err;
}

/* The samples again with f->tilt, their images, and the linear solve. */
int fit_tilt_render(struct fit *f)
{
	int err = tilt_images(f);

	if (!err)
		fit_solve_linear(f);
	return err;
}

int fit_tilt_step(struct fit *f, bool with_highlight, double *var_mean, long *npix)
{
	int err = fit_tilt_step_unsolved(f, with_highlight, var_mean, npix);

	if (!err)
		fit_solve_linear(f);
	return err;
}

/* fit_tilt_step without the last linear solve: its images rendered, f->x and the chi-square
 * still the step's start's (for a caller whose next evaluation solves these images: the
 * solve depends on the images alone). */
int fit_tilt_step_unsolved(struct fit *f, bool with_highlight, double *var_mean, long *npix)
{
	size_t nv = (size_t)f->P * f->ns * 3;
	float *m0 = malloc(sizeof(float) * nv), *m1 = malloc(sizeof(float) * nv);
	float *m2 = malloc(sizeof(float) * nv), *step;
	double vsum = 0;
	long n = 0;
	int err = 0;

	step = calloc((size_t)f->npx * 4, sizeof(float));
	if (!m0 || !m1 || !m2 || !step) {
		err = -ENOMEM;
		goto out;
	}
	fit_model_samples(f, m0);
	for (int a = 0; a < 2 && !err; a++) {
		fit_tilt_samples(f, a, TILT_EPS_RAD);
		err = fit_render_static(f);
		if (!err)
			err = fit_render_specular(f);
		if (!err)
			fit_model_samples(f, a ? m2 : m1);
		fit_tilt_samples(f, a, -TILT_EPS_RAD);
	}
	if (err)
		goto out;
	for (int i = 0; i < f->ns; i++) {
		int px = f->spx[i], used = 0;
		double A[4], b[2] = { 0, 0 }, t[2], e[2][3], det;

		if (!f->region[px] || f->smp[i].coverage < 1)
			continue;
		A[0] = A[3] = 1 / (TILT_PRIOR_RAD * TILT_PRIOR_RAD);
		A[1] = A[2] = 0;
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c; /* frames: by pixel */
				size_t v = ((size_t)p * f->ns + i) * 3 + c;   /* m0..m2 */
				size_t q = ((size_t)p * f->npx + i) * 3 + c;  /* images: by sample */
				double w = f->w[o], r, j[2], spec;

				j[0] = (m1[v] - m0[v]) / TILT_EPS_RAD;
				j[1] = (m2[v] - m0[v]) / TILT_EPS_RAD;
				if (!(w > 0))
					continue;
				spec = f->F[p] * f->smp[i].coverage *
				       (f->phl[q] * f->x[5] + f->pb[q] * f->x[4]);
				if (!with_highlight && spec > TILT_SPEC_SHARE * m0[v])
					continue;
				w = tilt_value_weight(w, spec, m0[v]);
				r = f->y[o] - m0[v];
				for (int a = 0; a < 2; a++) {
					b[a] += w * j[a] * r;
					for (int k = 0; k < 2; k++)
						A[2 * a + k] += w * j[a] * j[k];
				}
				used++;
			}
		det = A[0] * A[3] - A[1] * A[2];
		if (used < 3 || !(det > 0))
			continue;
		t[0] = (A[3] * b[0] - A[1] * b[1]) / det;
		t[1] = (A[0] * b[1] - A[2] * b[0]) / det;
		if (!isfinite(t[0]) || !isfinite(t[1]))
			continue;
		vsum += 0.5 * (A[0] + A[3]) / det; /* half the trace of the inverse */
		n++;
		tangent_basis(f, f->smp[i].normal, e[0], e[1]);
		for (int k = 0; k < 3; k++)
			step[(size_t)px * 3 + k] = (float)(t[0] * e[0][k] + t[1] * e[1][k]);
		step[(size_t)f->npx * 3 + px] = 1;
	}
	/* the step smoothed by the binomial [1 2 1]² over the pixels that have one: the
	 * grain's features span several pixels (0.4 mm), the estimate's noise one; the
	 * smoothing divides the noise's variance by 4.2 per pixel */
	for (int j = 0; j < f->ch; j++)
		for (int i = 0; i < f->cw; i++) {
			int px = j * f->cw + i;
			double acc[3] = { 0, 0, 0 }, wsum = 0;

			if (!step[(size_t)f->npx * 3 + px])
				continue;
			for (int b = -1; b <= 1; b++)
				for (int a = -1; a <= 1; a++) {
					int x = i + a, y = j + b, q;
					double wk = (2 - abs(a)) * (2 - abs(b));

					if (x < 0 || y < 0 || x >= f->cw || y >= f->ch)
						continue;
					q = y * f->cw + x;
					if (!step[(size_t)f->npx * 3 + q])
						continue;
					for (int k = 0; k < 3; k++)
						acc[k] += wk * step[(size_t)q * 3 + k];
					wsum += wk;
				}
			for (int k = 0; k < 3; k++)
				f->tilt[(size_t)px * 3 + k] += (float)(acc[k] / wsum);
			/* no tilt beyond TILT_MAX_RAD: the grain's bump is gentle, and a larger
			 * step is the linearisation failing */
			{
				float *t = f->tilt + (size_t)px * 3;
				double len = sqrt((double)t[0] * t[0] + (double)t[1] * t[1] +
						  (double)t[2] * t[2]);

				if (!(len <= TILT_MAX_RAD))
					for (int k = 0; k < 3; k++)
						t[k] = isfinite(len) ? (float)(t[k] * TILT_MAX_RAD / len) : 0;
			}
		}
	*var_mean = n ? vsum / n / 4.2 : 0;
	*npix = n;
	err = tilt_images(f); /* the images with the new tilt */
out:
	free(m0);
	free(m1);
	free(m2);
	free(step);
	return err;
}

/* The rms tilt per axis over the pixels the estimate covers, less its noise. */
double fit_tilt_rms(const struct fit *f, double var_noise)
{
	double s = 0;
	long n = 0;

	for (int i = 0; i < f->ns; i++) {
		const float *t = f->tilt + (size_t)f->spx[i] * 3;

		if (t[0] == 0 && t[1] == 0 && t[2] == 0)
			continue;
		s += t[0] * t[0] + t[1] * t[1] + t[2] * t[2];
		n++;
	}
	if (!n)
		return 0;
	s = s / (2.0 * n) - var_noise;
	return s > 0 ? sqrt(s) : 0;
}

/* The tilt field split by scale: its part a quadratic in the image coordinates explains (per
 * component of the tilt, over the pixels with an estimate) — the signature of a shape the
 * model does not have, smooth over the whole pearl — and the rest, the grain's, whose
 * features (render.h grain_size_mm, 0.4 mm by default) are a few pixels across. Both as rms
 * per axis; the fine part less the estimate's noise var_noise. */
void fit_tilt_split(const struct fit *f, double var_noise, double *fine_rad, double *broad_rad)
{
	double A[36] = { 0 }, b[3][6] = { { 0 } }, coef[3][6], sxx = 0, sbb = 0, cx = 0, cy = 0;
	double cs = 0, rad;
	const int all[6] = { 0, 1, 2, 3, 4, 5 };
	long n = 0;

	*fine_rad = *broad_rad = 0;
	for (int i = 0; i < f->ns; i++) {
		double a = f->smp[i].coverage;

		cx += a * (f->spx[i] % f->cw);
		cy += a * (f->spx[i] / f->cw);
		cs += a;
	}
	if (!(cs > 0))
		return;
	cx /= cs;
	cy /= cs;
	rad = sqrt(cs / M_PI);
	for (int pass = 0; pass < 2; pass++) {
		for (int i = 0; i < f->ns; i++) {
			const float *t = f->tilt + (size_t)f->spx[i] * 3;
			double u = (f->spx[i] % f->cw - cx) / rad, v = (f->spx[i] / f->cw - cy) / rad;
			double phi[6] = { 1, u, v, u * u, u * v, v * v };

			if (t[0] == 0 && t[1] == 0 && t[2] == 0)
				continue;
			for (int k = 0; k < 3; k++) {
				if (pass == 0) {
					for (int a = 0; a < 6; a++)
						b[k][a] += phi[a] * t[k];
				} else {
					double lo = 0;

					for (int a = 0; a < 6; a++)
						lo += coef[k][a] * phi[a];
					sbb += lo * lo;
					sxx += (t[k] - lo) * (t[k] - lo);
				}
			}
			if (pass == 0) {
				for (int a = 0; a < 6; a++)
					for (int c = 0; c < 6; c++)
						A[a * 6 + c] += phi[a] * phi[c];
				n++;
			}
		}
		if (pass == 0) {
			if (n < 12)
				return;
			for (int k = 0; k < 3; k++)
				if (chol_solve_subset(A, b[k], 6, all, coef[k]))
					return;
		}
	}
	*broad_rad = sqrt(sbb / (2.0 * n));
	*fine_rad = sqrt(fmax(0, sxx / (2.0 * n) - var_noise));
}
