/* The grain's texture in the residual test: the model's response to the grain the estimate
 * leaves unknown (sigma points of its tilt and sheen) and the chi-square that allows for it. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"
#include "cholesky.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>

#include "render_noise.h"
#include "rng.h"

/* The grain strength (render.h's grain_strength, the bump's tilt scale) from the rms tilt per
 * axis: the renderer tilts the normal by grain_strength × the tangential gradient of its
 * value noise (∂n/∂q, q the noise coordinate), whose rms per axis c is a property of the
 * noise alone: √(E|∇n|² / 3), sampled here at 4096 points of a fixed lattice. The per-pixel
 * estimate at 1/downsample resolution averages the tilt over a pixel (and is smoothed over
 * 3 × 3): measured on the sim's pearls it recovers the true rms tilt to about 10 % (see
 * tests/core/test_pearl_fit.c), so grain_strength = σ_t / c. */
static struct {
	pthread_once_t once;
	double value_rms, gradient_rms;
} noise_stats = { PTHREAD_ONCE_INIT, 0, 0 };

/* The noise's rms value and rms gradient per axis: properties of the noise alone, sampled
 * once (every fit takes them). */
static void noise_stats_init(void)
{
	struct render_noise nz;
	struct rng r;
	double s = 0, v = 0;

	render_noise_init(&nz, 12345, 2);
	rng_stream(&r, 54321, 0);
	for (int i = 0; i < 4096; i++) {
		float q[3], g[3], n;

		for (int k = 0; k < 3; k++)
			q[k] = (float)(256 * rng_uniform(&r));
		n = render_noise_eval(&nz, q, g);
		v += (double)n * n;
		s += (double)g[0] * g[0] + (double)g[1] * g[1] + (double)g[2] * g[2];
	}
	noise_stats.value_rms = sqrt(v / 4096);
	noise_stats.gradient_rms = sqrt(s / 4096 / 3);
}

double fit_noise_gradient_rms(void)
{
	pthread_once(&noise_stats.once, noise_stats_init);
	return noise_stats.gradient_rms;
}

static double noise_value_rms(void)
{
	pthread_once(&noise_stats.once, noise_stats_init);
	return noise_stats.value_rms;
}

/* The model's response to the grain's tilt the estimate leaves unknown: of rms k σ_t per
 * axis, k = TILT_ERROR_SHARE where the pixel has a tilt estimate (measured: the per-pixel
 * estimate misses the true tilt by about half its rms) and 1 where it has none (the
 * outline's partly covered pixels, pixels with too few diffuse values). Taken by sigma
 * points at ±σ_t along both tangent axes (the unscented transform): for a model
 * f(t) ≈ f₀ + g t + ½ h t² and t ~ N(0, (kσ_t)²) per axis, a pixel's values vary along
 *
 *   l_a = k (f₊ − f₋) / 2   and   q_a = k² (f₊ + f₋ − 2 f₀) / √2       (a = 1, 2)
 *
 * with unit variance each (Var f = Σ_a l_a² + q_a²): the texture's covariance over the
 * pixel's frames and channels is Σ_a l_a l_aᵀ + q_a q_aᵀ, of rank 4. Unlike the linearised
 * |∂f/∂t|² this holds across a highlight narrower than the tilt. Four renders; the images
 * and normals are as they were on return. */
#define TILT_ERROR_SHARE 0.5
/* render_control_grain's sheen per grain strength (0.04 / 0.12): the grain control sets both */
#define SHEEN_PER_GRAIN_STRENGTH (1.0 / 3)

/* The grain's sheen (render.c: albedo grain_sheen (1 + n) / 2 added, n the grain's value
 * noise) varies the albedo by σ_a = grain_sheen × rms(n) / 2 about its mean, which the
 * fitted albedo takes; grain_sheen from the grain strength σ_t / c (fit_noise_gradient_rms)
 * as the grain control sets them. A fifth direction per value, grey albedo times the diffuse
 * shading: d₅ = σ_a F α D. The noise's value and gradient at a point are uncorrelated, so it is
 * independent of the tilt's four. */
static void sheen_direction(struct fit *f, double sigma_t)
{
	double sigma_a = SHEEN_PER_GRAIN_STRENGTH * (sigma_t / fit_noise_gradient_rms()) *
			 noise_value_rms() / 2;

	for (int i = 0; i < f->ns; i++)
		for (int p = 0; p < f->P; p++)
			for (int ch = 0; ch < 3; ch++) {
				size_t q = ((size_t)p * f->npx + i) * 3 + ch;

				f->tex_dir[q * TEX_DIRS + 4] =
					(float)(sigma_a * f->F[p] * f->smp[i].coverage * f->pd[q]);
			}
}

int fit_texture_directions(struct fit *f, double sigma_t)
{
	size_t nv = (size_t)f->P * f->ns * 3, nsub = (size_t)f->nfine * f->ds * f->ds;
	float *m0 = NULL, *mp = NULL, *mm = NULL, (*keep)[3] = NULL, *img = NULL;
	int err = 0, spec_ok = fit_spec_current(f) && !fit_post_direct;

	memset(f->tex_dir, 0, sizeof(float) * (size_t)f->P * f->npx * 3 * TEX_DIRS);
	if (!(sigma_t > 0))
		return 0;
	m0 = malloc(sizeof(float) * nv);
	mp = malloc(sizeof(float) * nv);
	mm = malloc(sizeof(float) * nv);
	keep = malloc(sizeof(*keep) * ((size_t)f->ns + nsub));
	/* the images at the estimate kept, for its render at the end (only where the specular
	 * ones are the state's; the static ones always are) */
	if (spec_ok)
		img = malloc(sizeof(float) * fit_images_size(f));
	if (!m0 || !mp || !mm || !keep || (spec_ok && !img)) {
		err = -ENOMEM;
		goto out;
	}
	if (img)
		fit_images_keep(f, img, 1);
	for (int i = 0; i < f->ns; i++)
		memcpy(keep[i], f->smp[i].normal, sizeof(keep[i]));
	for (size_t q = 0; q < nsub; q++)
		memcpy(keep[f->ns + q], f->fine_sub[q].normal, sizeof(keep[0]));
	fit_model_samples(f, m0);
	for (int a = 0; a < 2 && !err; a++) {
		for (int sgn = 0; sgn < 2 && !err; sgn++) {
			fit_tilt_samples(f, a, sgn ? -sigma_t : sigma_t);
			err = fit_render_static(f);
			if (!err)
				err = fit_render_specular(f);
			if (!err)
				fit_model_samples(f, sgn ? mm : mp);
			for (int i = 0; i < f->ns; i++)
				memcpy(f->smp[i].normal, keep[i], sizeof(keep[i]));
			for (size_t q = 0; q < nsub; q++)
				memcpy(f->fine_sub[q].normal, keep[f->ns + q], sizeof(keep[0]));
		}
		if (err)
			break;
		for (int i = 0; i < f->ns; i++) {
			const float *t = f->tilt + (size_t)f->spx[i] * 3;
			double k = t[0] != 0 || t[1] != 0 || t[2] != 0 ? TILT_ERROR_SHARE : 1;

			for (int p = 0; p < f->P; p++)
				for (int c = 0; c < 3; c++) {
					size_t v = ((size_t)p * f->ns + i) * 3 + c;
					float *d = f->tex_dir + (((size_t)p * f->npx + i) * 3 + c) * TEX_DIRS;

					d[a] = (float)(k * 0.5 * (mp[v] - mm[v]));
					d[2 + a] = (float)(k * k * (mp[v] + mm[v] - 2 * m0[v]) / M_SQRT2);
				}
		}
	}
	/* the images at the estimate again: the kept ones (the tilted terms dropped) */
	if (!err && img) {
		fit_images_keep(f, img, 0);
		fit_terms_free(f);
		f->spec_ok = 1;
	} else if (!err) {
		err = fit_render_static(f);
		if (!err)
			err = fit_render_specular(f);
	}
	if (!err)
		sheen_direction(f, sigma_t);
out:
	free(img);
	free(m0);
	free(mp);
	free(mm);
	free(keep);
	return err;
}

/* chi² with the grain's unknown tilt allowed for: per pixel, the Mahalanobis distance of its
 * residuals r (every frame and channel not clipped) under the noise N plus the texture's
 * covariance D Dᵀ (fit_texture_directions), by Woodbury
 *
 *   d² = rᵀ N⁻¹ r − bᵀ (I + Dᵀ N⁻¹ D)⁻¹ b,   b = Dᵀ N⁻¹ r
 *
 * so a residual the grain's tilt could make (a glint's shift, a ring's wobble) is forgiven
 * and one it could not (a colour the highlight does not have) is not. Robust: with n values
 * in the pixel, Huber's ρ (k = RESIDUAL_HUBER_K) of d²/n counts n times — a few pixels no
 * smooth model has (a spot the blemish search missed: tens of σ) count linearly, a misfit of
 * the whole pearl (colour, focus: a few σ everywhere) in full. */
double fit_chi2_texture(const struct fit *f)
{
	const int all[TEX_DIRS] = { 0, 1, 2, 3, 4 };
	double floor2 = f->opt->model_error_rel * f->opt->model_error_rel;
	double chi2 = f->chi2_bg;

	for (int i = 0; i < f->ns; i++) {
		int px = f->spx[i], n = 0;
		double rr = 0, b[TEX_DIRS] = { 0 }, M[TEX_DIRS * TEX_DIRS] = { 0 }, u[TEX_DIRS], d2, z2;

		if (!f->region[px] || f->excl[px])
			continue;
		for (int j = 0; j < TEX_DIRS; j++)
			M[j * TEX_DIRS + j] = 1;
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c;
				const float *d = f->tex_dir + (((size_t)p * f->npx + i) * 3 + c) * TEX_DIRS;
				double w = f->w[o], r, m;

				if (!(w > 0))
					continue;
				m = fit_model_value(f, p, px, c);
				r = f->y[o] - m;
				w = 1 / (1 / w + floor2 * m * m);
				rr += w * r * r;
				for (int j = 0; j < TEX_DIRS; j++) {
					b[j] += w * d[j] * r;
					for (int k = 0; k < TEX_DIRS; k++)
						M[j * TEX_DIRS + k] += w * d[j] * d[k];
				}
				n++;
			}
		if (!n)
			continue;
		d2 = rr;
		if (!chol_solve_subset(M, b, TEX_DIRS, all, u))
			for (int j = 0; j < TEX_DIRS; j++)
				d2 -= b[j] * u[j];
		z2 = fmax(d2, 0) / n;
		chi2 += n * (z2 <= RESIDUAL_HUBER_K * RESIDUAL_HUBER_K ?
				     z2 :
				     2 * RESIDUAL_HUBER_K * sqrt(z2) - RESIDUAL_HUBER_K * RESIDUAL_HUBER_K);
	}
	return chi2;
}

/* One value's variance under the grain's texture: the diagonal of D Dᵀ (fit_texture_directions),
 * q the value's index ([p][npx][3] by sample). */
double fit_texture_variance(const struct fit *f, size_t q)
{
	const float *d = f->tex_dir + q * TEX_DIRS;
	double v = 0;

	for (int j = 0; j < TEX_DIRS; j++)
		v += (double)d[j] * d[j];
	return v;
}
