/* The fit's model images (pearl_fit.c's equation (1)): the samples of a geometry, the box
 * filter where the image curves within a pixel, and the components shaded per LED group and
 * combined per pattern. */
#include "pearl_fit.h"
#include "pearl_fit_private.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* A sample's normal tilted by the grain estimate of its pixel: n + t, normalised. */
static void apply_tilt(const struct fit *f, int px, struct render_sample *s)
{
	const float *t = f->tilt + (size_t)px * 3;
	float n[3], len;

	if (t[0] == 0 && t[1] == 0 && t[2] == 0)
		return;
	for (int k = 0; k < 3; k++)
		n[k] = s->normal[k] + t[k];
	len = sqrtf(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
	for (int k = 0; k < 3; k++)
		s->normal[k] = n[k] / len;
}

/* Whether a and b are the same geometry, bit for bit. */
static int geom_same(const struct geom *a, const struct geom *b)
{
	return !memcmp(a->pos, b->pos, sizeof(a->pos)) &&
	       !memcmp(&a->diameter, &b->diameter, sizeof(a->diameter)) && a->shape == b->shape &&
	       !memcmp(&a->axis_ratio, &b->axis_ratio, sizeof(a->axis_ratio)) &&
	       !memcmp(a->orient, b->orient, sizeof(a->orient)) &&
	       !memcmp(&a->taper, &b->taper, sizeof(a->taper));
}

/* The sub-samples of the flagged pixels: their ds² full-resolution pixels as the renderer
 * samples them at full resolution (coverage and shading point), so that a flagged pixel's
 * model is the box average of what the frames' pixels saw: its coverage the mean of theirs,
 * its shading their coverage-weighted mean (shade_leds). */
static int fine_build(struct fit *f)
{
	int d2 = f->ds * f->ds, n = 0, hits = 0, cached, nk = 0;
	int (*px)[2];
	struct render_scene s;
	struct render_context *ctx;

	f->nfine = 0;
	f->static_gen++; /* the flagged samples' coverage */
	fit_terms_free(f);
	if (f->ds < 2)
		return 0;
	for (int i = 0; i < f->ns; i++)
		if (f->fine_px[f->spx[i]])
			f->fine_smp[n++] = i;
	free(f->fine_sub);
	free(f->fine_cov);
	free(f->fine_covsum);
	free(f->fine_shade);
	free(f->fine_spec);
	f->fine_sub = malloc(sizeof(*f->fine_sub) * (size_t)(n ? n : 1) * d2);
	f->fine_cov = malloc(sizeof(float) * (size_t)(n ? n : 1) * d2);
	f->fine_covsum = malloc(sizeof(double) * (size_t)(n ? n : 1));
	f->fine_shade = malloc(sizeof(*f->fine_shade) * (size_t)(n ? n : 1) * d2);
	f->fine_spec = malloc(sizeof(*f->fine_spec) * (size_t)(n ? n : 1) * d2);
	px = malloc(sizeof(*px) * (size_t)(n ? n : 1) * d2);
	if (!f->fine_sub || !f->fine_cov || !f->fine_covsum || !f->fine_shade || !f->fine_spec ||
	    !px) {
		free(px);
		return -ENOMEM;
	}
	/* the pixels of the cached geometry (fit_sample_geometry_in's) from the cache, sampled the
	 * first time they are flagged; others sampled here */
	cached = f->smp_g_ok && geom_same(&f->smp_g, &f->g);
	if (cached && !f->sub_cache) {
		f->sub_cache = malloc(sizeof(*f->sub_cache) * (size_t)f->npx * d2);
		f->sub_have = calloc((size_t)f->npx, 1);
		if (!f->sub_cache || !f->sub_have) {
			free(px);
			return -ENOMEM;
		}
	}
	for (int k = 0; k < n; k++) {
		const struct render_sample *sm = &f->smp[f->fine_smp[k]];

		if (cached && f->sub_have[f->spx[f->fine_smp[k]]])
			continue;
		for (int b = 0; b < f->ds; b++)
			for (int a = 0; a < f->ds; a++) {
				px[nk * d2 + b * f->ds + a][0] = sm->x * f->ds + a;
				px[nk * d2 + b * f->ds + a][1] = sm->y * f->ds + b;
			}
		nk++;
	}
	if (nk > 0) {
		/* the crop at full resolution (the samples do not depend on the lights: none
		 * prepared) */
		fit_scene(f, &f->g, RENDER_MASK(RENDER_DIFFUSE), &s);
		s.light_count = 0;
		s.camera.width = f->cw * f->ds;
		s.camera.height = f->ch * f->ds;
		s.camera.sensor_width_mm = f->cam.pitch_mm * s.camera.width;
		s.camera.principal_offset_px[0] =
			f->cam.pp[0] - f->x0 * f->ds - 0.5 * s.camera.width;
		s.camera.principal_offset_px[1] =
			f->cam.pp[1] - f->y0 * f->ds - 0.5 * s.camera.height;
		hits = render_prepare(&s, &ctx);
		if (!hits) {
			hits = render_samples_pixels(ctx, nk * d2, (const int (*)[2])px,
						     f->fine_sub);
			render_context_free(ctx);
		}
	}
	free(px);
	if (hits < 0)
		return hits;
	if (cached) {
		/* the new ones (at the front of fine_sub, in order) into the cache, then every
		 * flagged pixel's from it */
		int j = 0;

		for (int k = 0; k < n; k++) {
			int p = f->spx[f->fine_smp[k]];

			if (f->sub_have[p])
				continue;
			memcpy(f->sub_cache + (size_t)p * d2, f->fine_sub + (size_t)j++ * d2,
			       sizeof(*f->sub_cache) * d2);
			f->sub_have[p] = 1;
		}
		for (int k = 0; k < n; k++)
			memcpy(f->fine_sub + (size_t)k * d2,
			       f->sub_cache + (size_t)f->spx[f->fine_smp[k]] * d2,
			       sizeof(*f->sub_cache) * d2);

	}
	f->nfine = n;
	for (int k = 0; k < n; k++) {
		double cov = 0;

		for (int q = 0; q < d2; q++) {
			cov += f->fine_sub[k * d2 + q].coverage;
			f->fine_cov[k * d2 + q] = f->fine_sub[k * d2 + q].coverage;
			if (f->fine_sub[k * d2 + q].coverage > 0)
				apply_tilt(f, f->spx[f->fine_smp[k]], &f->fine_sub[k * d2 + q]);
		}
		f->fine_covsum[k] = cov;
		f->smp[f->fine_smp[k]].coverage = (float)(cov / d2);
	}
	return 0;
}

/* fit_sample_geometry's cache freed (it is then empty). */
void fit_sample_cache_free(struct fit *f)
{
	free(f->smp_g_smp);
	free(f->sub_cache);
	free(f->sub_have);
	f->smp_g_smp = f->sub_cache = NULL;
	f->sub_have = NULL;
	f->smp_g_ok = 0;
}

/* Sample the geometry g: the covered pixels of the crop and the background-only residual of
 * the region's other pixels. */

int fit_sample_geometry(struct fit *f, const struct geom *g)
{
	return fit_sample_geometry_in(f, g, NULL);
}

/* The covered pixels among those of `only` ([npx], row order), as render_samples finds
 * them. */
static int samples_only(struct fit *f, const struct render_context *ctx,
			const unsigned char *only)
{
	int n = 0, k = 0, (*px)[2];

	for (int i = 0; i < f->npx; i++)
		n += only[i] != 0;
	px = malloc(sizeof(*px) * (size_t)(n ? n : 1));
	f->smp = malloc(sizeof(*f->smp) * (size_t)(n ? n : 1));
	if (!px || !f->smp) {
		free(px);
		return -ENOMEM;
	}
	for (int i = 0; i < f->npx; i++)
		if (only[i]) {
			px[k][0] = i % f->cw;
			px[k++][1] = i / f->cw;
		}
	n = render_samples_pixels(ctx, n, (const int (*)[2])px, f->smp);
	free(px);
	if (n < 0)
		return n;
	f->ns = 0;
	for (int i = 0; i < k; i++)
		if (f->smp[i].coverage > 0)
			f->smp[f->ns++] = f->smp[i];
	return 0;
}

/* As fit_sample_geometry, the pixels of `only` alone (NULL: all): for a chi-square over them
 * (band_chi2), which is then the same as over every sample. */
int fit_sample_geometry_in(struct fit *f, const struct geom *g, const unsigned char *only)
{
	struct render_scene s;
	struct render_context *ctx;
	int err;

	if (!only && f->smp_g_ok && geom_same(&f->smp_g, g)) {
		/* the geometry sampled last: its samples again */
		fit_terms_drop(f);
		f->static_gen++; /* new samples (the tilt may have changed) */
		free(f->smp);
		f->ns = f->smp_g_n;
		f->smp = malloc(sizeof(*f->smp) * (size_t)(f->ns ? f->ns : 1));
		if (!f->smp) {
			f->ns = 0;
			return -ENOMEM;
		}
		memcpy(f->smp, f->smp_g_smp, sizeof(*f->smp) * (size_t)f->ns);
		ctx = NULL;
		goto sampled;
	}
	fit_scene(f, g, RENDER_MASK(RENDER_DIFFUSE), &s);
	s.light_count = 0; /* the samples do not depend on the lights: none prepared */
	err = render_prepare(&s, &ctx);
	if (err)
		return err;
	fit_terms_drop(f);
	f->static_gen++; /* new samples */
	free(f->smp);
	f->smp = NULL;
	f->ns = 0;
	err = only ? samples_only(f, ctx, only) : render_samples(ctx, &f->smp, &f->ns);
	if (err) {
		render_context_free(ctx);
		return err;
	}
	if (!only) {
		/* kept for this geometry's next sampling; its sub-samples made anew */
		struct render_sample *c = realloc(f->smp_g_smp,
						  sizeof(*c) * (size_t)(f->ns ? f->ns : 1));

		f->smp_g_ok = 0;
		if (!c) {
			render_context_free(ctx);
			return -ENOMEM;
		}
		f->smp_g_smp = c;
		memcpy(c, f->smp, sizeof(*c) * (size_t)f->ns);
		f->smp_g_n = f->ns;
		f->smp_g = *g;
		f->smp_g_ok = 1;
		if (f->sub_have)
			memset(f->sub_have, 0, (size_t)f->npx);
	}
sampled:
	for (int i = 0; i < f->npx; i++)
		f->pix_smp[i] = -1;
	for (int i = 0; i < f->ns; i++) {
		int px = f->smp[i].y * f->cw + f->smp[i].x;

		f->spx[i] = px;
		f->pix_smp[px] = i;
		memcpy(f->ngeo + (size_t)i * 3, f->smp[i].normal, sizeof(float) * 3);
		apply_tilt(f, px, &f->smp[i]);
	}
	render_context_free(ctx);
	f->g = *g;
	/* the outline is always box-filtered (the limb's shading and the coverage are steep) */
	for (int i = 0; i < f->ns; i++)
		if (f->smp[i].coverage < 1)
			f->fine_px[f->spx[i]] = 1;
	err = fine_build(f);
	if (err)
		return err;
	f->chi2_bg = 0;
	f->nval_bg = 0;
	if (only) {
		/* a chi-square over `only` (band_chi2) has no background term: none until the
		 * geometry is sampled whole again */
		f->chi2_bg = NAN;
		return 0;
	}
	for (int px = 0; px < f->npx; px++) {
		if (!f->region[px] || f->pix_smp[px] >= 0)
			continue;
		for (int p = 0; p < f->P; p++)
			for (int c = 0; c < 3; c++) {
				size_t o = ((size_t)p * f->npx + px) * 3 + c;
				double r = f->y[o] - f->bg[p][c];

				if (f->w[o] > 0) {
					f->chi2_bg += f->w[o] * r * r;
					f->nval_bg++;
				} else if (f->bg[p][c] < f->y[o]) {
					/* clipped where the model has background */
					double q = f->y[o] - f->bg[p][c];

					f->chi2_bg += q * q / (f->vg * f->y[o] + f->vf);
				}
			}
	}
	f->g = *g;
	return 0;
}

/* Put the shade of sample i into the asked component arrays (group g). */
static void shade_put(const struct fit *f, int g, int i, const float (*sh)[3], float *d,
		      float *it, float *hl, float *bl, float *mirror)
{
	size_t o = (size_t)g * f->npx * 3 + (size_t)i * 3;

	for (int c = 0; c < 3; c++) {
		if (d)
			d[o + c] = sh[RENDER_DIFFUSE][c];
		if (it)
			it[o + c] = sh[RENDER_INTERFERENCE][c];
		if (hl)
			hl[o + c] = sh[RENDER_HIGHLIGHT][c];
		if (bl)
			bl[o + c] = sh[RENDER_BLUR][c];
		if (mirror && g == 0)
			mirror[(size_t)i * 3 + c] = sh[RENDER_MIRROR][c];
	}
}

/* The coverage-weighted mean (fine_build) of d2 sub-samples' components in mask (0 else). */
static inline __attribute__((always_inline)) void
component_mean(const float *cv, const float (*sh)[RENDER_COMPONENT_COUNT][3], int d2,
	       double cov, unsigned mask, float mean[RENDER_COMPONENT_COUNT][3])
{
	memset(mean, 0, sizeof(float) * RENDER_COMPONENT_COUNT * 3);
	for (int j = 0; j < RENDER_TEXTURE; j++)
		for (int c = 0; c < 3 && (mask & RENDER_MASK(j)); c++) {
			double sum = 0;

			for (int q = 0; q < d2; q++)
				sum += cv[q] * sh[q][j][c];
			mean[j][c] = (float)(sum / cov);
		}
}

/* The static components of LED group g: the np plain samples shaded, and the flagged pixels'
 * coverage-weighted mean over their sub-samples (fine_build); copied to the asked arrays. */
static int shade_group(struct fit *f, const struct render_context *ctx, unsigned mask, int g,
		       int np, float *d, float *it, float *mirror)
{
	int d2 = f->ds * f->ds, err;

	err = render_shade_samples(ctx, f->plain_smp, np, f->gmask[g], f->shade);
	if (err)
		return err;
	for (int k = 0; k < np; k++)
		shade_put(f, g, f->plain_idx[k], (const float(*)[3])f->shade[k], d, it, NULL, NULL,
			  mirror);
	if (f->nfine <= 0)
		return 0;
	err = render_shade_samples(ctx, f->fine_sub, f->nfine * d2, f->gmask[g], f->fine_shade);
	for (int k = 0; k < f->nfine && !err; k++) {
		float mean[RENDER_COMPONENT_COUNT][3];
		const float *cv = f->fine_cov + (size_t)k * d2;
		double cov = f->fine_covsum[k];

		if (!(cov > 0))
			continue;
		/* the fit's downsample 2 with its 4 sub-samples unrolled */
		if (d2 == 4)
			component_mean(cv, f->fine_shade + (size_t)k * d2, 4, cov, mask, mean);
		else
			component_mean(cv, f->fine_shade + (size_t)k * d2, d2, cov, mask, mean);
		shade_put(f, g, f->fine_smp[k], (const float(*)[3])mean, d, it, NULL, NULL, mirror);
	}
	return err;
}

/* Sample i's highlight and blur (sh[0], sh[1]) into group g's arrays (those asked). */
static void specular_put(const struct fit *f, int g, int i, const float sh[2][3], float *hl,
			 float *bl)
{
	size_t o = (size_t)g * f->npx * 3 + (size_t)i * 3;

	for (int c = 0; c < 3; c++) {
		if (hl)
			hl[o + c] = sh[0][c];
		if (bl)
			bl[o + c] = sh[1][c];
	}
}

/* The coverage-weighted mean (fine_build) of d2 sub-samples' highlight and blur. */
static inline __attribute__((always_inline)) void
specular_mean(const float *cv, const float (*sh)[2][3], int d2, double cov, float mean[2][3])
{
	for (int j = 0; j < 2; j++)
		for (int c = 0; c < 3; c++) {
			double sum = 0;

			for (int q = 0; q < d2; q++)
				sum += cv[q] * sh[q][j][c];
			mean[j][c] = (float)(sum / cov);
		}
}

/* As shade_group for the highlight and blur alone, from the samples' terms: the outline's
 * box-filtered pixels by their sub-samples, the others at their centre with the lobes
 * widened by their normals' spread (shade_leds). */
static int shade_group_specular(struct fit *f, const struct render_context *ctx, int g, int np,
				float *hl, float *bl)
{
	int d2 = f->ds * f->ds, err;

	err = render_shade_specular_pair(ctx, f->terms[g][0], f->spec_shade);
	if (err)
		return err;
	for (int k = 0; k < np; k++)
		specular_put(f, g, f->plain_idx[k], (const float(*)[3])f->spec_shade[k], hl, bl);
	if (f->nedge <= 0)
		return 0;
	err = render_shade_specular_pair(ctx, f->terms[g][1], f->fine_spec);
	for (int e = 0; e < f->nedge && !err; e++) {
		int k = f->edge_k[e];
		float mean[2][3];
		const float *cv = f->fine_cov + (size_t)k * d2;
		const float(*sh)[2][3] = f->fine_spec + (size_t)e * d2;
		double cov = f->fine_covsum[k];

		/* the fit's downsample 2 with its 4 sub-samples unrolled */
		if (d2 == 4)
			specular_mean(cv, sh, 4, cov, mean);
		else
			specular_mean(cv, sh, d2, cov, mean);
		specular_put(f, g, f->fine_smp[k], (const float(*)[3])mean, hl, bl);
	}
	return err;
}

/* The variance of sample i's geometric normal over the ds² full-resolution pixel centres
 * its pixel averages (rad², the two tangent axes summed): their offsets from the centre
 * have (ds² − 1)/(12 ds²) reduced px² per axis, and the normal's change per reduced pixel
 * J_x, J_y is the difference of the neighbours' (central where both are whole samples,
 * else one-sided; 0 with neither): var = (ds² − 1)/(12 ds²) (|J_x|² + |J_y|²). */
static float normal_var(const struct fit *f, int i)
{
	const float *n0 = f->ngeo + (size_t)i * 3;
	int px = f->spx[i], x = px % f->cw, y = px / f->cw, d2 = f->ds * f->ds;
	double sum = 0;

	for (int axis = 0; axis < 2; axis++) {
		int step = axis ? f->cw : 1, at = axis ? y : x, len = axis ? f->ch : f->cw;
		int nb[2] = { at > 0 ? f->pix_smp[px - step] : -1,
			      at < len - 1 ? f->pix_smp[px + step] : -1 };
		const float *lo = n0, *hi = n0;
		double h = 0;

		for (int s = 0; s < 2; s++)
			if (nb[s] >= 0 && !(f->smp[nb[s]].coverage >= 1))
				nb[s] = -1; /* an outline sample is shaded off its centre */
		if (nb[0] >= 0) {
			lo = f->ngeo + (size_t)nb[0] * 3;
			h += 1;
		}
		if (nb[1] >= 0) {
			hi = f->ngeo + (size_t)nb[1] * 3;
			h += 1;
		}
		if (h == 0)
			continue;
		for (int k = 0; k < 3; k++) {
			double j = (hi[k] - lo[k]) / h;

			sum += j * j;
		}
	}
	return (float)((d2 - 1) / (12.0 * d2) * sum);
}

/* The scratch lists of shade_leds for ns samples and up to nfine outline pixels. */
static int shade_lists_alloc(struct fit *f)
{
	int d2 = f->ds * f->ds, nedge = f->nfine;

	if (f->ns > f->plain_cap) {
		free(f->plain_idx);
		free(f->plain_smp);
		free(f->plain_var);
		f->plain_idx = malloc(sizeof(int) * (size_t)f->ns);
		f->plain_smp = malloc(sizeof(*f->plain_smp) * (size_t)f->ns);
		f->plain_var = malloc(sizeof(float) * (size_t)f->ns);
		f->plain_cap = f->plain_idx && f->plain_smp && f->plain_var ? f->ns : 0;
		if (!f->plain_cap)
			return -ENOMEM;
	}
	if (nedge > f->edge_cap) {
		free(f->edge_k);
		free(f->edge_sub);
		f->edge_k = malloc(sizeof(int) * (size_t)nedge);
		f->edge_sub = malloc(sizeof(*f->edge_sub) * (size_t)nedge * d2);
		f->edge_cap = f->edge_k && f->edge_sub ? nedge : 0;
		if (!f->edge_cap)
			return -ENOMEM;
	}
	return 0;
}

/* Shade the samples with each LED group alone; copy the asked components per group. A
 * flagged pixel's model is the mean over its sub-samples, so its own sample is not shaded
 * (unless none of its sub-samples is covered). The highlight and blur alone (a new
 * roughness, blur or nacre entry) from the samples' terms (the same values), where the
 * box filter is the outline's sub-samples alone: elsewhere a pixel's sub-samples differ
 * only in their geometric normal (its tilt is one), and the lobes widened by that normal's
 * spread (render_specular_terms_widen, normal_var) are their mean to second order in the
 * spread over the lobe's width, for a quarter of the work. */
static int shade_leds(struct fit *f, const struct render_scene *s, float *d, float *it,
		      float *hl, float *bl, float *mirror)
{
	struct render_context *ctx;
	int err, d2 = f->ds * f->ds, np = 0;
	int specular = !(s->mask & ~(RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK(RENDER_BLUR)));

	err = shade_lists_alloc(f);
	if (err)
		return err;
	/* the samples shaded at their centre: mark the box-filtered ones (for the highlight
	 * and blur the outline's alone) */
	for (int i = 0; i < f->ns; i++)
		f->plain_idx[i] = 1;
	f->nedge = 0;
	for (int k = 0; k < f->nfine; k++) {
		double cov = f->fine_covsum[k];

		if (!(cov > 0) || (specular && !(cov < d2)))
			continue;
		f->plain_idx[f->fine_smp[k]] = 0;
		if (specular)
			f->edge_k[f->nedge++] = k;
	}
	/* (the samples themselves only for a render of their own or new terms) */
	for (int i = 0; i < f->ns; i++)
		if (f->plain_idx[i]) {
			f->plain_idx[np] = i;
			if (!specular || !f->terms_ok)
				f->plain_smp[np] = f->smp[i];
			if (specular && !f->terms_ok)
				f->plain_var[np] = normal_var(f, i);
			np++;
		}
	if (specular && f->spec_ctx && f->spec_entry == f->entry) {
		err = render_context_respecular(f->spec_ctx, s);
	} else if (specular) {
		render_context_free(f->spec_ctx);
		f->spec_ctx = NULL;
		err = render_prepare(s, &f->spec_ctx);
		f->spec_entry = f->entry;
	} else {
		f->static_gen++; /* the static images */
		err = render_prepare(s, &ctx);
	}
	if (err) {
		fit_terms_drop(f);
		return err;
	}
	if (specular)
		ctx = f->spec_ctx;
	if (specular && !f->terms_ok) {
		fit_terms_free(f);
		for (int e = 0; e < f->nedge; e++)
			memcpy(f->edge_sub + (size_t)e * d2, f->fine_sub + (size_t)f->edge_k[e] * d2,
			       sizeof(*f->edge_sub) * d2);
		for (int g = 0; g < f->G && !err; g++) {
			err = render_specular_terms(ctx, f->plain_smp, np, f->gmask[g],
						    &f->terms[g][0]);
			if (!err)
				err = render_specular_terms_widen(f->terms[g][0], f->plain_var);
			if (!err)
				err = render_specular_terms(ctx, f->edge_sub, f->nedge * d2,
							    f->gmask[g], &f->terms[g][1]);
		}
		f->terms_ok = !err;
	}
	for (int g = 0; g < f->G && !err; g++)
		err = specular ? shade_group_specular(f, ctx, g, np, hl, bl) :
				 shade_group(f, ctx, s->mask, g, np, d, it, mirror);
	if (!specular)
		render_context_free(ctx);
	return err;
}

/* The pattern sums of one component: out[p] = Σ_l d_pl comp[l]. */
static void combine(const struct fit *f, const float *comp, float *out)
{
	size_t n3 = (size_t)f->npx * 3, m = (size_t)f->ns * 3;

	for (int p = 0; p < f->P; p++) {
		float *o = out + (size_t)p * n3;
		int first = 1;

		for (int l = 0; l < f->G; l++) {
			const float *a = comp + (size_t)l * n3;
			float dr = (float)f->gdrive[p][l];

			if (dr == 0)
				continue;
			/* the first term onto 0 in the same pass (0 + d a, as after a memset) */
			for (size_t i = 0; i < m && first; i++)
				o[i] = 0.0f + dr * a[i];
			for (size_t i = 0; i < m && !first; i++)
				o[i] += dr * a[i];
			first = 0;
		}
		if (first)
			memset(o, 0, sizeof(float) * m);
	}
}

/* The model of value (p, px, c) without its highlight and blur: what the box filter's
 * sub-samples are for away from the outline (shade_leds widens the lobes instead). */
static double model_static_value(const struct fit *f, int p, int px, int c)
{
	int i = f->pix_smp[px];
	double m = fit_model_value(f, p, px, c), fa;
	size_t o;

	if (i < 0)
		return m;
	o = ((size_t)p * f->npx + i) * 3 + c;
	fa = f->F[p] * f->smp[i].coverage;
	return m - fa * (f->pb[o] * f->x[4] + f->phl[o] * (f->nlin > 5 ? f->x[5] : 1));
}

/* Flag the pixels whose box filter matters: where the model of some frame without its
 * highlight and blur curves enough within a pixel that its box average differs from its
 * centre by FINE_NOISE_SHARE of the noise —
 * f + h²/24 ∇²f for a box of side h, ∇²f by the 5-point Laplacian (h = 1 reduced pixel):
 * the luminous body's rings where they crowd toward the limb — and their neighbours; and
 * the outline. Then their sub-samples, and the components that do not depend on the
 * roughness anew (the caller renders the specular ones). */

/* Whether any pixel's normal carries a tilt (fit_tilt_step's). */
static bool tilt_any(const struct fit *f)
{
	for (size_t q = 0; q < (size_t)f->npx * 3; q++)
		if (f->tilt[q] != 0)
			return true;
	return false;
}

/* The pixels whose static model curves within them (fit_fine_flag's test) into flag. */
static void flag_curved(const struct fit *f, unsigned char *flag)
{
	for (int i = 0; i < f->ns; i++) {
		int px = f->spx[i], x = f->smp[i].x, y = f->smp[i].y, ok = 1;
		const int nb[4] = { px - 1, px + 1, px - f->cw, px + f->cw };

		if (!f->region[px] || f->smp[i].coverage < 1)
			continue;
		if (x < 1 || y < 1 || x >= f->cw - 1 || y >= f->ch - 1)
			continue;
		for (int k = 0; k < 4; k++)
			ok &= f->pix_smp[nb[k]] >= 0;
		if (!ok)
			continue;
		for (int p = 0; p < f->P && !flag[px]; p++)
			for (int c = 0; c < 3 && !flag[px]; c++) {
				double y0 = f->y[((size_t)p * f->npx + px) * 3 + c], sd, lap;

				lap = -4 * model_static_value(f, p, px, c);
				for (int k = 0; k < 4; k++)
					lap += model_static_value(f, p, nb[k], c);
				sd = sqrt(f->vg * fmax(y0, 0) + f->vf);
				if (fabs(lap / 24) > FINE_NOISE_SHARE * sd)
					flag[px] = 1;
			}
	}
}

/* Within a pixel only the geometric normal varies (the tilt is one per pixel), but the tilt
 * makes the static model differ from pixel to pixel, which the Laplacian takes for
 * curvature: so once tilted, a geometry keeps the pixels its untilted model flagged
 * (curved_px, of the geometry curved_g), and only a new geometry is judged on its tilted
 * model. */
int fit_fine_flag(struct fit *f)
{
	unsigned char *flag;
	bool tilted;
	int err;

	if (f->ds < 2)
		return 0;
	flag = calloc((size_t)f->npx, 1);
	if (!flag)
		return -ENOMEM;
	tilted = tilt_any(f);
	if (tilted && f->curved_ok && geom_same(&f->curved_g, &f->g)) {
		memcpy(flag, f->curved_px, (size_t)f->npx);
	} else {
		flag_curved(f, flag);
		if (!tilted) {
			memcpy(f->curved_px, flag, (size_t)f->npx);
			f->curved_g = f->g;
			f->curved_ok = true;
		}
	}
	/* the outline: always (the limb's shading and the coverage are steep) */
	for (int i = 0; i < f->ns; i++)
		if (f->region[f->spx[i]] && f->smp[i].coverage < 1)
			flag[f->spx[i]] = 1;
	memset(f->fine_px, 0, (size_t)f->npx);
	for (int j = 0; j < f->ch; j++)
		for (int i = 0; i < f->cw; i++)
			if (flag[j * f->cw + i])
				for (int b = j - 1; b <= j + 1; b++)
					for (int a = i - 1; a <= i + 1; a++)
						if (a >= 0 && b >= 0 && a < f->cw && b < f->ch)
							f->fine_px[b * f->cw + a] = 1;
	free(flag);
	err = fine_build(f);
	return err ? err : fit_render_static(f);
}

/* The components that do not depend on the roughness or blur: diffuse, mirror, interference
 * (white body, unit strengths). */
int fit_render_static(struct fit *f)
{
	struct render_scene s;
	int err;

	fit_terms_free(f);
	fit_scene(f, &f->g, RENDER_MASK(RENDER_DIFFUSE) | RENDER_MASK(RENDER_INTERFERENCE) |
			    RENDER_MASK(RENDER_MIRROR), &s);
	for (int c = 0; c < 3; c++)
		s.pearl.body_rgb[c] = 1;
	s.pearl.diffuse_strength = 1;
	s.pearl.interference_strength = 1;
	err = shade_leds(f, &s, f->cd, f->ci, NULL, NULL, f->cm);
	if (err)
		return err;
	combine(f, f->cd, f->pd);
	combine(f, f->ci, f->pi);
	return 0;
}

/* The interference alone (a new bank entry). */
int fit_render_interference(struct fit *f)
{
	struct render_scene s;
	int err;

	fit_scene(f, &f->g, RENDER_MASK(RENDER_INTERFERENCE), &s);
	s.pearl.interference_strength = 1;
	err = shade_leds(f, &s, NULL, f->ci, NULL, NULL, NULL);
	if (!err)
		combine(f, f->ci, f->pi);
	return err;
}

/* The highlight alone (its tint is the nacre's; the blur does not depend on the nacre). */
int fit_render_highlight(struct fit *f)
{
	struct render_scene s;
	int err;

	fit_scene(f, &f->g, RENDER_MASK(RENDER_HIGHLIGHT), &s);
	f->spec_ok = 0;
	err = shade_leds(f, &s, NULL, NULL, f->chl, NULL, NULL);
	if (!err)
		combine(f, f->chl, f->phl);
	return err;
}

/* The state the specular images depend on besides the samples and the entry. */
static void spec_state(const struct fit *f, double at[5])
{
	at[0] = f->ln_m;
	at[1] = f->growth;
	for (int c = 0; c < 3; c++)
		at[2 + c] = f->body[c];
}

/* Whether the specular images are those of the current state. */
int fit_spec_current(const struct fit *f)
{
	double at[5];

	spec_state(f, at);
	return f->spec_ok && f->spec_at_entry == f->entry && !memcmp(at, f->spec_at, sizeof(at));
}

/* Highlight and blur at the current roughness, growth and body tint (unit blur strength). */
int fit_render_specular(struct fit *f)
{
	struct render_scene s;
	int err;

	fit_scene(f, &f->g, RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK(RENDER_BLUR), &s);
	for (int c = 0; c < 3; c++)
		s.pearl.body_rgb[c] = f->body[c];
	f->spec_ok = 0;
	err = shade_leds(f, &s, NULL, NULL, f->chl, f->cb, NULL);
	if (err)
		return err;
	combine(f, f->chl, f->phl);
	combine(f, f->cb, f->pb);
	spec_state(f, f->spec_at);
	f->spec_at_entry = f->entry;
	f->spec_ok = 1;
	return 0;
}
