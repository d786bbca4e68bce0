/* Basis and derivative images of one pearl per LED, reduced to what plan evaluation reads
 * (light_basis.h). */
#include "light_basis.h"

#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define P PLAN_PARAM_COUNT

#define LN_M_STEP 0.05
#define ALBEDO_STEP 0.02
#define INTERFERENCE_STEP 0.05
#define BLUR_STRENGTH_STEP 0.02
#define BLUR_GROWTH_STEP 0.05
#define BLEMISH_PROBE_SPOTS 40.0
#define BLEMISH_FLOOR_PER_MM2 0.002

/* The renders made per LED. */
enum variant {
	V_BASE,
	V_M_PLUS,
	V_M_MINUS,
	V_RHO_ZERO,
	V_RHO_REF,
	V_ALB_PLUS,
	V_ALB_MINUS,
	V_INT_PLUS,
	V_THICK,
	V_THIN,
	V_BS_PLUS,
	V_BG_PLUS,
	V_BG_MINUS,
	V_COUNT
};

void light_basis_options_default(struct light_basis_options *o)
{
	o->downsample = 2;
	o->keep_images = false;
	o->highlight_share = 0;
	o->exact_count = 0;
	o->exact_plans = NULL;
	o->sensor = NULL;
}

static void sub3(const double a[3], const double b[3], double o[3])
{
	for (int i = 0; i < 3; i++)
		o[i] = a[i] - b[i];
}

static double dot3(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void cross3(const double a[3], const double b[3], double o[3])
{
	o[0] = a[1] * b[2] - a[2] * b[1];
	o[1] = a[2] * b[0] - a[0] * b[2];
	o[2] = a[0] * b[1] - a[1] * b[0];
}

static int normalise3(double v[3])
{
	double n = sqrt(dot3(v, v));

	if (!(n > 0))
		return -EINVAL;
	for (int i = 0; i < 3; i++)
		v[i] /= n;
	return 0;
}

/* The radius of a sphere about the centre that holds the pearl, mm. */
static double bounding_radius_mm(const struct render_pearl *p)
{
	double r = p->diameter_mm / 2, k = 1;

	if (p->shape != RENDER_SHAPE_SPHERE && p->shape != RENDER_SHAPE_BAROQUE)
		k = p->axis_ratio > 1 ? p->axis_ratio : 1;
	if (p->shape == RENDER_SHAPE_DROP)
		k *= 1 + fabs(p->taper);
	if (p->shape == RENDER_SHAPE_BAROQUE)
		k *= 1 + p->relief_amplitude;
	return r * k;
}

int light_basis_crop_camera(const struct light_basis_scene *s, int downsample,
			    struct render_camera *crop)
{
	const struct render_camera *c = &s->camera;
	double fwd[3], right[3], d[3], dist, theta, alpha, half_mm, pitch;
	int half_px, w, h;

	if (c->kind != RENDER_CAMERA_PINHOLE || downsample < 1 || c->width < 1 ||
	    c->height < 1 || !(c->focal_length_mm > 0) || !(c->sensor_width_mm > 0))
		return -EINVAL;
	sub3(c->target_mm, c->position_mm, fwd);
	if (normalise3(fwd))
		return -EINVAL;
	cross3(fwd, c->up, right);
	if (normalise3(right))
		return -EINVAL;
	sub3(s->pearl.position_mm, c->position_mm, d);
	dist = sqrt(dot3(d, d));
	alpha = bounding_radius_mm(&s->pearl) / dist;
	if (!(alpha < 0.9))
		return -EINVAL;
	/* the pearl's bounding sphere subtends θ ± asin(R/d) from the optical axis */
	theta = acos(fmin(1.0, fmax(-1.0, dot3(d, fwd) / dist)));
	alpha = asin(alpha);
	if (!(theta + alpha < 1.5))
		return -EINVAL;
	pitch = c->sensor_width_mm / c->width * downsample;
	half_mm = c->focal_length_mm * tan(theta + alpha) * 1.04 + 2 * pitch;
	half_px = (int)ceil(half_mm / pitch);
	w = 2 * half_px;
	h = 2 * half_px;
	if (w > c->width / downsample)
		w = c->width / downsample;
	if (h > c->height / downsample)
		h = c->height / downsample;
	if (w < 2 || h < 2)
		return -EINVAL;
	*crop = *c;
	crop->width = w;
	crop->height = h;
	crop->sensor_width_mm = pitch * w;
	if (!(crop->fill > 0 && crop->fill <= 1))
		crop->fill = 1; /* unused by the pinhole, but validated */
	return 0;
}

int light_basis_render(const struct light_basis_scene *s, const struct render_pearl *pearl,
		       const struct render_blur *blur, const struct render_camera *cam, int led,
		       struct image *radiance, struct image *alpha)
{
	struct render_scene sc;
	struct render_context *ctx;
	struct render_output out;
	float bg[3];
	int ret;

	if (led < 0 || led >= s->led_count)
		return -EINVAL;
	render_scene_default(&sc);
	sc.pearl = *pearl;
	sc.camera = *cam;
	sc.blur = *blur;
	sc.light_count = 1;
	sc.lights[0] = s->leds[led];
	sc.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	for (int c = 0; c < 3; c++) {
		sc.surroundings.top_rgb[c] = s->enclosure_rgb[led][c];
		sc.surroundings.bottom_rgb[c] = s->enclosure_rgb[led][c];
		bg[c] = (float)s->enclosure_rgb[led][c];
	}
	sc.mask = RENDER_MASK_ALL;
	ret = render_prepare(&sc, &ctx);
	if (ret)
		return ret;
	ret = render_output_init_composite(&out, &sc);
	if (ret) {
		render_context_free(ctx);
		return ret;
	}
	ret = render_components(ctx, &out);
	render_context_free(ctx);
	if (!ret && (radiance->width != cam->width || radiance->height != cam->height ||
		     radiance->channels != 3)) {
		image_free(radiance);
		ret = image_init(radiance, cam->width, cam->height, 3);
	}
	if (!ret && alpha && (alpha->width != cam->width || alpha->height != cam->height ||
			      alpha->channels != 1)) {
		image_free(alpha);
		ret = image_init(alpha, cam->width, cam->height, 1);
	}
	if (!ret) {
		size_t n = (size_t)cam->width * cam->height;

		/* the sim camera's composition: pearl over the enclosure by coverage */
		for (size_t i = 0; i < n; i++) {
			const float *in = out.composite.pixels + 4 * i;
			float a = in[3], *o = radiance->pixels + 3 * i;

			for (int c = 0; c < 3; c++)
				o[c] = in[c] * a + bg[c] * (1 - a);
			if (alpha)
				alpha->pixels[i] = a;
		}
	}
	render_output_free(&out);
	return ret;
}

/* The pearl and blur of one variant; *ok false when the variant is not rendered. */
static void variant_scene(const struct light_basis_scene *s, enum variant v, double rho_ref,
			  const double alb_lo[3], const double alb_hi[3], double bg_lo,
			  double bg_hi, struct render_pearl *pearl, struct render_blur *blur)
{
	*pearl = s->pearl;
	*blur = s->blur;
	switch (v) {
	case V_BASE:
	case V_COUNT:
		break;
	case V_M_PLUS:
		pearl->roughness_m *= exp(LN_M_STEP);
		break;
	case V_M_MINUS:
		pearl->roughness_m *= exp(-LN_M_STEP);
		break;
	case V_RHO_ZERO:
		pearl->blemish_density_per_mm2 = 0;
		break;
	case V_RHO_REF:
		pearl->blemish_density_per_mm2 = rho_ref;
		break;
	case V_ALB_PLUS:
		memcpy(pearl->body_rgb, alb_hi, sizeof(pearl->body_rgb));
		break;
	case V_ALB_MINUS:
		memcpy(pearl->body_rgb, alb_lo, sizeof(pearl->body_rgb));
		break;
	case V_INT_PLUS:
		pearl->interference_strength += INTERFERENCE_STEP;
		break;
	case V_THICK:
		pearl->tables = s->tables_thick;
		break;
	case V_THIN:
		pearl->tables = s->tables_thin;
		break;
	case V_BS_PLUS:
		blur->strength += BLUR_STRENGTH_STEP;
		break;
	case V_BG_PLUS:
		blur->growth = bg_hi;
		break;
	case V_BG_MINUS:
		blur->growth = bg_lo;
		break;
	}
}

/* Σ a_i b_i in double over floats, four partial sums in a fixed order (deterministic). */
static double dot_f(const float *a, const float *b, size_t n)
{
	double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
	size_t i = 0;

	for (; i + 4 <= n; i += 4) {
		s0 += (double)a[i] * b[i];
		s1 += (double)a[i + 1] * b[i + 1];
		s2 += (double)a[i + 2] * b[i + 2];
		s3 += (double)a[i + 3] * b[i + 3];
	}
	for (; i < n; i++)
		s0 += (double)a[i] * b[i];
	return (s0 + s1) + (s2 + s3);
}

struct sky_candidate {
	double key;
	size_t index;
};

static int compare_candidates(const void *a, const void *b)
{
	const struct sky_candidate *x = a, *y = b;

	if (x->key != y->key)
		return x->key > y->key ? -1 : 1;
	return x->index < y->index ? -1 : x->index > y->index;
}

/* The entries no other entry dominates under every LED, among those that can be the
 * brightest at all: an entry below peak_l / L under every LED l sums, for any drive d >= 0,
 * to less than max_l d_l peak_l, which the peak entry of the best LED reaches. */
static int skyline(const float *basis, const unsigned char *core, size_t n, int L,
		   const double *peak, struct plan_pearl *out)
{
	struct sky_candidate *cand = malloc((n ? n : 1) * sizeof(*cand));
	size_t nc = 0, cap = 64, count = 0;
	float *sky;

	if (!cand)
		return -ENOMEM;
	for (size_t i = 0; i < n; i++) {
		double key = 0;
		bool keep = false;

		if (core && core[i])
			continue;
		for (int l = 0; l < L; l++) {
			double r = peak[l] > 0 ? basis[(size_t)l * n + i] / peak[l] : 0;

			key += r;
			keep |= r * L >= 1.0;
		}
		if (keep) {
			cand[nc].key = key;
			cand[nc].index = i;
			nc++;
		}
	}
	qsort(cand, nc, sizeof(*cand), compare_candidates);
	sky = malloc(cap * (size_t)L * sizeof(float));
	if (!sky) {
		free(cand);
		return -ENOMEM;
	}
	/* sorted by decreasing normalised sum, a later entry cannot dominate an earlier one */
	for (size_t c = 0; c < nc; c++) {
		size_t i = cand[c].index;
		bool dominated = false;

		for (size_t k = 0; k < count && !dominated; k++) {
			const float *e = sky + k * L;
			bool all = true;

			for (int l = 0; l < L && all; l++)
				all = basis[(size_t)l * n + i] <= e[l];
			dominated = all;
		}
		if (dominated)
			continue;
		if (count == cap) {
			float *ns = realloc(sky, 2 * cap * (size_t)L * sizeof(float));

			if (!ns) {
				free(sky);
				free(cand);
				return -ENOMEM;
			}
			sky = ns;
			cap *= 2;
		}
		for (int l = 0; l < L; l++)
			sky[count * L + l] = basis[(size_t)l * n + i];
		count++;
	}
	free(cand);
	out->sky = sky;
	out->sky_count = (int)count;
	return 0;
}

/* The k-th smallest of a[0..n) (k < n), a reordered: quickselect (Hoare's partition about
 * the middle element), the value a full sort would put at k. */
static float select_float(float *a, size_t n, size_t k)
{
	size_t lo = 0, hi = n - 1;

	while (lo < hi) {
		float pivot = a[lo + (hi - lo) / 2];
		size_t i = lo, j = hi;

		while (i <= j) {
			while (a[i] < pivot)
				i++;
			while (a[j] > pivot)
				j--;
			if (i <= j) {
				float t = a[i];

				a[i] = a[j];
				a[j] = t;
				i++;
				if (j == 0)
					break;
				j--;
			}
		}
		/* a[lo..j] <= pivot <= a[i..hi], a[j+1..i-1] = pivot (j may end at lo - 1) */
		if (j >= lo && k <= j)
			hi = j;
		else if (k >= i)
			lo = i;
		else
			return a[k];
	}
	return a[k];
}

/* core[j] = 1 for the entries at or above the (1 − share) quantile of some LED's basis image;
 * *core NULL when share is 0. */
static int highlight_cores(double share, int L, size_t n, const float *basis,
			   unsigned char **core)
{
	float *sorted;
	size_t skip;

	*core = NULL;
	if (!(share > 0) || !n)
		return 0;
	skip = (size_t)floor(share * (double)n);
	if (!skip)
		return 0;
	*core = calloc(n, 1);
	sorted = malloc(n * sizeof(float));
	if (!*core || !sorted) {
		free(*core);
		*core = NULL;
		free(sorted);
		return -ENOMEM;
	}
	for (int l = 0; l < L; l++) {
		const float *b = basis + (size_t)l * n;
		float t;

		memcpy(sorted, b, n * sizeof(float));
		t = select_float(sorted, n, n - skip);
		for (size_t j = 0; j < n; j++)
			if (b[j] >= t)
				(*core)[j] = 1;
	}
	free(sorted);
	return 0;
}

int light_basis_compute(const struct light_basis_scene *s, const struct light_basis_options *o,
			struct plan_pearl *out)
{
	const struct render_pearl *pr = &s->pearl;
	int L = s->led_count, ds = o->downsample, ret, err = 0;
	struct render_camera cam;
	double rho_ref, rho_scale, alb_lo[3], alb_hi[3], bg_lo, bg_hi, weight;
	size_t npx, N, n = 0, *idx = NULL;
	float *img = NULL, *basis = NULL, *deriv = NULL;
	struct image alpha = { 0 };
	unsigned char *core = NULL;
	float *dsum = NULL;
	const float *dg;

	memset(out, 0, sizeof(*out));
	if (L < 1 || L > PLAN_MAX_LEDS || !pr->tables || !s->tables_thin || !s->tables_thick ||
	    !(s->aragonite_step_nm > 0) || ds < 1)
		return -EINVAL;
	ret = light_basis_crop_camera(s, ds, &cam);
	if (ret)
		return ret;
	npx = (size_t)cam.width * cam.height;
	N = npx * 3;
	weight = (double)ds * ds;

	/* steps that stay inside each parameter's domain */
	rho_ref = BLEMISH_PROBE_SPOTS / (M_PI * pr->diameter_mm * pr->diameter_mm);
	/* Poisson-like: the information about ρ from N ∝ ρ spots of SNR s each is A s² / ρ, so
	 * the probe's secant (at ρ_ref, many spots: s² averaged over the visible surface) is
	 * scaled by √(ρ_ref / ρ_eff), ρ_eff = max(ρ, floor) */
	rho_scale = sqrt(rho_ref / fmax(pr->blemish_density_per_mm2, BLEMISH_FLOOR_PER_MM2));
	for (int c = 0; c < 3; c++) {
		alb_lo[c] = fmax(0.0, pr->body_rgb[c] - ALBEDO_STEP);
		alb_hi[c] = fmin(1.0, pr->body_rgb[c] + ALBEDO_STEP);
	}
	bg_lo = fmax(0.0, s->blur.growth - BLUR_GROWTH_STEP);
	bg_hi = s->blur.growth + BLUR_GROWTH_STEP;

	img = malloc((size_t)L * V_COUNT * N * sizeof(float));
	if (!img)
		return -ENOMEM;
	ret = image_init(&alpha, cam.width, cam.height, 1);
	if (ret)
		goto out;

	/* every (LED, variant) render; render_components' own parallel loop runs nested, that
	 * is on one thread, inside this one */
#pragma omp parallel for schedule(dynamic, 1)
	for (int job = 0; job < L * V_COUNT; job++) {
		int l = job / V_COUNT;
		enum variant v = (enum variant)(job % V_COUNT);
		struct render_pearl pearl;
		struct render_blur blur;
		struct image rad = { 0 };
		int r;

		variant_scene(s, v, rho_ref, alb_lo, alb_hi, bg_lo, bg_hi, &pearl, &blur);
		r = light_basis_render(s, &pearl, &blur, &cam, l, &rad,
				       v == V_BASE && l == 0 ? &alpha : NULL);
		if (!r)
			memcpy(img + ((size_t)l * V_COUNT + v) * N, rad.pixels, N * sizeof(float));
		image_free(&rad);
		if (r) {
#pragma omp critical(light_basis_error)
			if (!err)
				err = r;
		}
	}
	if (err) {
		ret = err;
		goto out;
	}

	/* the pearl's entries: every channel of a pixel the pearl covers */
	idx = malloc(N * sizeof(*idx));
	if (!idx) {
		ret = -ENOMEM;
		goto out;
	}
	for (size_t i = 0; i < npx; i++)
		if (alpha.pixels[i] > 0)
			for (int c = 0; c < 3; c++)
				idx[n++] = 3 * i + (size_t)c;
	basis = malloc((size_t)L * (n ? n : 1) * sizeof(float));
	deriv = calloc((size_t)L * P * (n ? n : 1), sizeof(float));
	out->gram = calloc((size_t)L * L * P * P, sizeof(double));
	out->beta = calloc((size_t)L * L * P, sizeof(double));
	if (!basis || !deriv || !out->gram || !out->beta) {
		ret = -ENOMEM;
		goto out;
	}
	out->led_count = L;
	for (int l = 0; l < L; l++) {
		const float *im = img + (size_t)l * V_COUNT * N;
		const float *base = im + V_BASE * N;
		const float *ref = im + V_RHO_REF * N;
		float *Dl = deriv + (size_t)l * P * n;
		double peak = 0;

		for (size_t i = 0; i < N; i++)
			if (base[i] > peak)
				peak = base[i];
		out->peak[l] = peak;
		for (size_t j = 0; j < n; j++) {
			size_t i = idx[j];
			int c = (int)(i % 3);
			double d_alb;

			basis[(size_t)l * n + j] = base[i];
			/* central and forward differences, steps as in light_basis.h */
			Dl[PLAN_LN_ROUGHNESS * n + j] =
				(float)((im[V_M_PLUS * N + i] - im[V_M_MINUS * N + i]) /
					(2 * LN_M_STEP));
			Dl[PLAN_BLEMISH_DENSITY * n + j] =
				(float)((ref[i] - im[V_RHO_ZERO * N + i]) / rho_ref * rho_scale);
			d_alb = alb_hi[c] - alb_lo[c];
			if (d_alb > 0)
				Dl[(PLAN_ALBEDO_R + c) * n + j] =
					(float)((im[V_ALB_PLUS * N + i] - im[V_ALB_MINUS * N + i]) /
						d_alb);
			Dl[PLAN_INTERFERENCE_STRENGTH * n + j] =
				(float)((im[V_INT_PLUS * N + i] - base[i]) / INTERFERENCE_STEP);
			Dl[PLAN_ARAGONITE_NM * n + j] =
				(float)((im[V_THICK * N + i] - im[V_THIN * N + i]) /
					(2 * s->aragonite_step_nm));
			Dl[PLAN_BLUR_STRENGTH * n + j] =
				(float)((im[V_BS_PLUS * N + i] - base[i]) / BLUR_STRENGTH_STEP);
			Dl[PLAN_BLUR_GROWTH * n + j] =
				(float)((im[V_BG_PLUS * N + i] - im[V_BG_MINUS * N + i]) /
					(bg_hi - bg_lo));
		}
	}
	free(img);
	img = NULL;
	ret = highlight_cores(o->highlight_share, L, n, basis, &core);
	if (ret)
		goto out;
	if (core) {
		/* the information, brightness and saturation of the rest of the pearl only: a
		 * copy of D without the cores (the kept images stay whole, for exact checks) */
		dsum = malloc((size_t)L * P * (n ? n : 1) * sizeof(float));
		if (!dsum) {
			ret = -ENOMEM;
			goto out;
		}
		for (size_t r = 0; r < (size_t)L * P; r++)
			for (size_t j = 0; j < n; j++)
				dsum[r * n + j] = core[j] ? 0.0f : deriv[r * n + j];
		for (int l = 0; l < L; l++) {
			double peak = 0;

			for (size_t j = 0; j < n; j++)
				if (!core[j] && basis[(size_t)l * n + j] > peak)
					peak = basis[(size_t)l * n + j];
			out->peak[l] = peak;
		}
	}

	dg = dsum ? dsum : deriv;
	/* Gram blocks G[l][l'][p][q] = w Σ_i D_lpi D_l'qi over the rows r = l P + p, each dot
	 * product whole on one thread */
	{
		int R = L * P;
		long pairs = (long)R * (R + 1) / 2;

#pragma omp parallel for schedule(dynamic, 16)
		for (long k = 0; k < pairs; k++) {
			/* k → (r1 <= r2) */
			int r1 = (int)((sqrt(8.0 * (double)k + 1) - 1) / 2), r2;
			double v;

			while ((long)(r1 + 1) * (r1 + 2) / 2 <= k)
				r1++;
			while ((long)r1 * (r1 + 1) / 2 > k)
				r1--;
			r2 = (int)(k - (long)r1 * (r1 + 1) / 2); /* r2 <= r1 */
			v = weight * dot_f(dg + (size_t)r1 * n, dg + (size_t)r2 * n, n);
			{
				int l1 = r1 / P, p1 = r1 % P, l2 = r2 / P, p2 = r2 % P;

				out->gram[(((size_t)l1 * L + l2) * P + p1) * P + p2] = v;
				out->gram[(((size_t)l2 * L + l1) * P + p2) * P + p1] = v;
			}
		}
	}
	/* β[l][m][p] = Σ_i D_lpi² B_mi / Σ_i D_lpi² */
#pragma omp parallel for schedule(dynamic, 1)
	for (int r = 0; r < L * P; r++) {
		const float *D = dg + (size_t)r * n;
		double s2 = 0;
		float *sq = malloc((n ? n : 1) * sizeof(float));

		if (!sq) {
#pragma omp critical(light_basis_error)
			err = -ENOMEM;
			continue;
		}
		for (size_t j = 0; j < n; j++) {
			sq[j] = D[j] * D[j];
			s2 += sq[j];
		}
		for (int m = 0; m < L; m++)
			out->beta[((size_t)(r / P) * L + m) * P + r % P] =
				s2 > 0 ? dot_f(sq, basis + (size_t)m * n, n) / s2 : 0;
		free(sq);
	}
	if (err) {
		ret = err;
		goto out;
	}
	if (o->sensor) {
		/* q_l(t_k) = (t_k + b) Σ_i w D_li D_liᵀ / (t_k x_li + b), x = B / peak */
		double b = o->sensor->read_var;

		out->hvar = calloc(plan_hvar_len(L), sizeof(double));
		if (!out->hvar) {
			ret = -ENOMEM;
			goto out;
		}
		out->hv_b = b;
		/* one pass over the entries per LED for every level (the entry's derivatives read
		 * once, the levels' sums in a vector loop): each sum over the entries in entry
		 * order, as one level at a time would make it */
#pragma omp parallel for schedule(dynamic, 1)
		for (int l = 0; l < L; l++) {
			enum { K = PLAN_HV_COUNT };
			const float *D = dg + (size_t)l * P * n, *B = basis + (size_t)l * n;
			const double *G = out->gram + ((size_t)l * L + l) * P * P;
			double pk = out->peak[l], tk[K], acc[P * P][K];

			memset(acc, 0, sizeof(acc));
			for (int k = 0; k < K; k++)
				tk[k] = plan_hv_level(k);
			for (size_t j = 0; j < n; j++) {
				double x = pk > 0 ? B[j] / pk : 0, wv[K], dp[P];

#pragma omp simd
				for (int k = 0; k < K; k++)
					wv[k] = 1.0 / (tk[k] * x + b);
				for (int p = 0; p < P; p++)
					dp[p] = D[(size_t)p * n + j];
				for (int p = 0; p < P; p++) {
					double a[K];

#pragma omp simd
					for (int k = 0; k < K; k++)
						a[k] = dp[p] * wv[k];
					for (int q = p; q < P; q++) {
						double dq = dp[q], *ac = acc[p * P + q];

#pragma omp simd
						for (int k = 0; k < K; k++)
							ac[k] += a[k] * dq;
					}
				}
			}
			/* row p at level k: [l][p][k][PLAN_HV_ROW], the pair weight q_pp / G_pp last */
			for (int p = 0; p < P; p++)
				for (int k = 0; k < K; k++) {
					double *dst = out->hvar + (((size_t)l * P + p) * K + k) * PLAN_HV_ROW;

					for (int q = 0; q < P; q++)
						dst[q] = (tk[k] + b) * weight *
							 acc[p < q ? p * P + q : q * P + p][k];
					dst[P] = G[p * P + p] > 0 ? dst[p] / G[p * P + p] : 0;
				}
		}
	}
	ret = skyline(basis, core, n, L, out->peak, out);
	if (ret)
		goto out;
	out->graded_value[0] = log(pr->roughness_m);
	out->graded_value[1] = pr->blemish_density_per_mm2;
	out->entry_count = (int)n;
	out->weight = weight;
	if (o->exact_count > 0) {
		if (!o->exact_plans || !o->sensor || o->exact_count > PLAN_MAX_PATTERNS) {
			ret = -EINVAL;
			goto out;
		}
		out->exact_fisher = calloc((size_t)o->exact_count * P * P, sizeof(double));
		if (!out->exact_fisher) {
			ret = -ENOMEM;
			goto out;
		}
		out->exact_count = o->exact_count;
		for (int c = 0; c < o->exact_count; c++)
			for (int k = 0; k < o->exact_plans[c].pattern_count; k++)
				plan_fisher_exact_images(o->sensor, L, n, weight, basis, deriv,
							 o->exact_plans[c].drive[k],
							 o->exact_plans[c].exposure_us[k],
							 out->exact_fisher + (size_t)c * P * P);
	}
	if (o->keep_images) {
		out->basis = basis;
		out->deriv = deriv;
		basis = deriv = NULL;
	}
out:
	free(img);
	free(idx);
	free(core);
	free(dsum);
	free(basis);
	free(deriv);
	image_free(&alpha);
	if (ret)
		plan_pearl_free(out);
	return ret;
}
