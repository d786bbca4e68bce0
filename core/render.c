/* The pearl renderer core. The components follow ../shared/MODEL.md and issue 3; each physics
 * piece cites its source where it is computed. Every table a pixel reads is built once in
 * render_prepare; the per-pixel kernel is float arithmetic on lookup tables (no allocation,
 * no trigonometry, one sqrt per light), so each pixel is a pure function of its position and
 * the result is the same whatever the thread count. */
#include "render.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "colour.h"
#include "film.h"
#include "rng.h"

#define COS_LUT_N 256     /* entries uniform in cos θ on [0, 1], linear interpolation */
#define LOBE_STEPS_PER_M 24 /* lobe table samples per narrowest width m, in tan δ */
#define LOBE_SPAN_M 6.0   /* the lobe table ends at tan δ = 6 m_widest: D < 1e-15 D(0) */
#define LOBE_LUT_MAX 16384
#define MAX_BLEMISHES 4096
#define MAX_BLUR_LAYERS 32

struct lobe_lut {
	int count;       /* samples at s = tan δ = i / inv_step */
	float inv_step;
	int channels;
	float *v;        /* [i * channels + c] */
};

struct render_context {
	struct render_scene scene;
	float radius_px;  /* pearl radius in pixels */
	float cx_px, cy_px; /* image centre in pixel coordinates */
	int light_count;
	float l[RENDER_MAX_LIGHTS][3];
	float prgb[RENDER_MAX_LIGHTS][3]; /* P_k × the light's white in linear sRGB */
	float power[RENDER_MAX_LIGHTS];
	float *hl_tint;                   /* [k][COS_LUT_N][3]: highlight table under light k */
	float body[COS_LUT_N][3];         /* interference_strength/π Σ P_k body_k(cos θ_v) */
	float fresnel[COS_LUT_N];         /* air → aragonite, unpolarised, at cos θ_v */
	float g1c_hl[COS_LUT_N];          /* G1(c)/c for the surface m */
	float g1c_blur[COS_LUT_N];        /* G1(c)/c for the widest blur lobe */
	struct lobe_lut d_hl;             /* D_m(tan δ) */
	struct lobe_lut d_blur;           /* Σ_i w_i tint_i D_{m_i}(tan δ), RGB */
	float diffuse_rgb[3];             /* diffuse_strength × albedo / π */
	float hl_strength, mirror_strength;
	float env_bottom[3], env_top[3];
	float grain_strength, grain_freq, sheen; /* sheen already / π */
	uint8_t perm[256];                /* seeded permutation (grain noise) */
	float lattice_value[256];         /* seeded lattice values in [−1, 1] */
	float rot[3][3];                  /* pearl → camera */
	int blemish_count;
	float *blemish;                   /* [i][3] unit centres, pearl frame */
	float blemish_chord2;             /* squared chord of the spot radius */
	float blemish_grey;               /* blemish_albedo / π */
	unsigned mask;
};

static const char *const component_names[RENDER_COMPONENT_COUNT] = {
	"diffuse", "interference", "highlight", "mirror", "blur", "texture",
};

const char *render_component_name(enum render_component c)
{
	return (unsigned)c < RENDER_COMPONENT_COUNT ? component_names[c] : "?";
}

void render_blur_default(struct render_blur *blur)
{
	blur->model = RENDER_BLUR_LAYERED;
	blur->layers = 6;
	blur->growth = 0.75;
	blur->decay = 0.7;
	blur->strength = 0.22;
}

void render_rotation_axis_angle(const double axis[3], double angle_deg, double r[3][3])
{
	double len = sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]);
	double x = 0, y = 0, z = 1, a = angle_deg * M_PI / 180.0;
	double c = cos(a), s = sin(a), t = 1 - c;

	if (len > 0) {
		x = axis[0] / len;
		y = axis[1] / len;
		z = axis[2] / len;
	}
	/* Rodrigues' rotation formula */
	r[0][0] = t * x * x + c;     r[0][1] = t * x * y - s * z; r[0][2] = t * x * z + s * y;
	r[1][0] = t * x * y + s * z; r[1][1] = t * y * y + c;     r[1][2] = t * y * z - s * x;
	r[2][0] = t * x * z - s * y; r[2][1] = t * y * z + s * x; r[2][2] = t * z * z + c;
}

static double clamp01(double x)
{
	return x < 0 ? 0 : x > 1 ? 1 : x;
}

void render_controls_apply(const struct render_controls *controls, struct render_scene *scene)
{
	double d = clamp01(controls->depth), l = clamp01(controls->luster);
	double g = clamp01(controls->grain);

	scene->pearl.interference_strength = 0.1 + 0.9 * d;
	scene->pearl.diffuse_strength = 0.5 - 0.3 * d;
	scene->pearl.roughness_m = 0.35 * pow(0.05 / 0.35, l);
	scene->blur.growth = 1.2 - 0.9 * l;
	scene->blur.strength = 0.3 - 0.15 * l;
	scene->pearl.grain_strength = 0.12 * g;
	scene->pearl.grain_sheen = 0.04 * g;
}

void render_scene_default(struct render_scene *scene)
{
	static const struct render_controls mid = { 0.5, 0.5, 0.5 };
	struct render_pearl *p = &scene->pearl;

	memset(scene, 0, sizeof(*scene));
	p->diameter_mm = 8.0;
	p->tables = NULL;
	p->body_rgb[0] = 0.9;
	p->body_rgb[1] = 0.88;
	p->body_rgb[2] = 0.84;
	p->highlight_strength = 1.0;
	p->mirror_strength = 1.0;
	p->grain_size_mm = 0.4;
	p->blemish_density_per_mm2 = 0.01;
	p->blemish_radius_mm = 0.15;
	p->blemish_albedo = 0.35;
	p->seed = 1;
	for (int i = 0; i < 3; i++)
		p->orientation[i][i] = 1.0;
	scene->camera.width = 256;
	scene->camera.height = 256;
	scene->camera.fill = 0.8;
	scene->light_count = 1;
	scene->lights[0].az_deg = 45.0;
	scene->lights[0].el_deg = 30.0;
	scene->lights[0].power = 1.0;
	scene->lights[0].spectrum.kind = ILLUMINANT_D65;
	scene->surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	for (int c = 0; c < 3; c++) {
		scene->surroundings.top_rgb[c] = 0.05;
		scene->surroundings.bottom_rgb[c] = 0.05;
	}
	render_blur_default(&scene->blur);
	scene->mask = RENDER_MASK_ALL;
	render_controls_apply(&mid, scene);
}

/* Beckmann distribution, normalised so ∫ D cos δ dω = 1 (MODEL.md; Walter et al. 2007 eq. 25). */
double render_beckmann_d(double cos_delta, double m)
{
	double c2, tan2;

	if (cos_delta <= 0)
		return 0;
	c2 = cos_delta * cos_delta;
	tan2 = (1 - c2) / c2;
	return exp(-tan2 / (m * m)) / (M_PI * m * m * c2 * c2);
}

/* Smith G1 for Beckmann, the rational approximation of Walter, Marschner, Li, Torrance,
 * "Microfacet models for refraction through rough surfaces", EGSR 2007, eq. 27:
 * a = 1/(m tan θ); G1 = (3.535a + 2.181a²)/(1 + 2.276a + 2.577a²) for a < 1.6, else 1. */
double render_beckmann_g1(double cos_theta, double m)
{
	double s, a;

	if (cos_theta <= 0)
		return 0;
	if (cos_theta >= 1)
		return 1;
	s = sqrt(1 - cos_theta * cos_theta);
	a = cos_theta / (m * s);
	if (a >= 1.6)
		return 1;
	return (3.535 * a + 2.181 * a * a) / (1 + 2.276 * a + 2.577 * a * a);
}

/* G1(c)/c, finite at c → 0 where G1 ≈ 3.535 c/(m sin θ). */
static double g1_over_cos(double c, double m)
{
	if (c <= 1e-9)
		return 3.535 / m;
	return render_beckmann_g1(c, m) / c;
}

static inline float lut_cos(const float *lut, float c)
{
	float f;
	int i;

	if (!(c > 0))
		return lut[0];
	if (c >= 1)
		return lut[COS_LUT_N - 1];
	f = c * (COS_LUT_N - 1);
	i = (int)f;
	if (i > COS_LUT_N - 2)
		i = COS_LUT_N - 2;
	f -= (float)i;
	return lut[i] + f * (lut[i + 1] - lut[i]);
}

static inline void lut_cos3(const float (*lut)[3], float c, float w, float acc[3])
{
	float f;
	int i;

	if (!(c > 0))
		c = 0;
	if (c > 1)
		c = 1;
	f = c * (COS_LUT_N - 1);
	i = (int)f;
	if (i > COS_LUT_N - 2)
		i = COS_LUT_N - 2;
	f -= (float)i;
	for (int k = 0; k < 3; k++)
		acc[k] += w * (lut[i][k] + f * (lut[i + 1][k] - lut[i][k]));
}

/* Linear interpolation in a lobe table at s = tan δ; 0 beyond its end. Returns the sample
 * index and fraction through *frac, or -1. */
static inline int lobe_index(const struct lobe_lut *t, float s, float *frac)
{
	float f = s * t->inv_step;
	int i;

	if (!(f < (float)(t->count - 1)))
		return -1;
	i = (int)f;
	*frac = f - (float)i;
	return i;
}

/* --- texture: seeded value noise (Perlin 1985 "value" variant, quintic fade) --- */

/* Lattice values: Perlin's permutation hashing (Perlin 1985/2002) of a seeded permutation of
 * 0..255 into seeded values in [−1, 1]; the lattice repeats every 256 cells. */
static inline float lattice(const struct render_context *ctx, int32_t x, int32_t y, int32_t z)
{
	const uint8_t *p = ctx->perm;

	return ctx->lattice_value[p[(p[(p[x & 255] + y) & 255] + z) & 255]];
}

/* Value noise in [−1, 1] at q and its gradient (C2: fade 6t⁵ − 15t⁴ + 10t³). */
static float value_noise(const struct render_context *ctx, const float q[3], float grad[3])
{
	float fl[3], t[3], w[3], dw[3], v[8];
	int32_t i0[3];

	for (int k = 0; k < 3; k++) {
		fl[k] = floorf(q[k]);
		i0[k] = (int32_t)fl[k];
		t[k] = q[k] - fl[k];
		w[k] = t[k] * t[k] * t[k] * (t[k] * (t[k] * 6 - 15) + 10);
		dw[k] = 30 * t[k] * t[k] * (t[k] * (t[k] - 2) + 1);
	}
	for (int c = 0; c < 8; c++)
		v[c] = lattice(ctx, i0[0] + (c & 1), i0[1] + ((c >> 1) & 1), i0[2] + (c >> 2));
	{
		float x00 = v[0] + w[0] * (v[1] - v[0]), x10 = v[2] + w[0] * (v[3] - v[2]);
		float x01 = v[4] + w[0] * (v[5] - v[4]), x11 = v[6] + w[0] * (v[7] - v[6]);
		float y0 = x00 + w[1] * (x10 - x00), y1 = x01 + w[1] * (x11 - x01);
		float dx00 = v[1] - v[0], dx10 = v[3] - v[2], dx01 = v[5] - v[4], dx11 = v[7] - v[6];
		float dxy0 = dx00 + w[1] * (dx10 - dx00), dxy1 = dx01 + w[1] * (dx11 - dx01);

		grad[0] = dw[0] * (dxy0 + w[2] * (dxy1 - dxy0));
		grad[1] = dw[1] * ((x10 - x00) + w[2] * ((x11 - x01) - (x10 - x00)));
		grad[2] = dw[2] * (y1 - y0);
		return y0 + w[2] * (y1 - y0);
	}
}

/* Blemish coverage β at the pearl-frame point p: 1 within 0.7 of the spot radius, a smooth
 * fall to 0 at the radius (in squared chord), the largest over the spots. */
static float blemish_coverage(const struct render_context *ctx, const float p[3])
{
	float beta = 0;

	for (int i = 0; i < ctx->blemish_count; i++) {
		const float *c = ctx->blemish + 3 * i;
		float dx = p[0] - c[0], dy = p[1] - c[1], dz = p[2] - c[2];
		float t = (dx * dx + dy * dy + dz * dz) / ctx->blemish_chord2, b, u;

		if (t >= 1)
			continue;
		if (t <= 0.49f)
			return 1;
		u = (1 - t) / 0.51f;
		b = u * u * (3 - 2 * u);
		if (b > beta)
			beta = b;
	}
	return beta;
}

/* Shade one point. p0: geometric normal (camera frame, unit); v: unit view direction.
 * out[c][3]: radiance of each component. Only masked components are computed. */
static void shade(const struct render_context *ctx, const float p0[3], const float v[3],
		  float out[RENDER_COMPONENT_COUNT][3])
{
	unsigned mask = ctx->mask;
	float n[3] = { p0[0], p0[1], p0[2] }, pp[3], beta = 0, noise = 0, keep, nv;
	float irr[3] = { 0, 0, 0 };  /* Σ P_k max(0, n·l_k) rgb_k */
	int need_tex = ctx->grain_strength > 0 || ctx->sheen > 0 || ctx->blemish_count > 0;

	memset(out, 0, sizeof(float) * RENDER_COMPONENT_COUNT * 3);
	if (need_tex) {
		/* the point in the pearl's frame: x_pearl = Rᵀ x_camera */
		for (int k = 0; k < 3; k++)
			pp[k] = ctx->rot[0][k] * p0[0] + ctx->rot[1][k] * p0[1] + ctx->rot[2][k] * p0[2];
		if (ctx->grain_strength > 0 || ctx->sheen > 0) {
			float q[3] = { pp[0] * ctx->grain_freq, pp[1] * ctx->grain_freq,
				       pp[2] * ctx->grain_freq };
			float g[3], gc[3], gn, len;

			noise = value_noise(ctx, q, g);
			if (ctx->grain_strength > 0) {
				/* bump: tilt the normal against the tangential noise gradient */
				for (int k = 0; k < 3; k++)
					gc[k] = ctx->rot[k][0] * g[0] + ctx->rot[k][1] * g[1] +
						ctx->rot[k][2] * g[2];
				gn = gc[0] * p0[0] + gc[1] * p0[1] + gc[2] * p0[2];
				for (int k = 0; k < 3; k++)
					n[k] = p0[k] - ctx->grain_strength * (gc[k] - gn * p0[k]);
				len = sqrtf(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
				for (int k = 0; k < 3; k++)
					n[k] /= len;
			}
		}
		if (ctx->blemish_count > 0)
			beta = blemish_coverage(ctx, pp);
	}
	keep = 1 - beta;
	nv = n[0] * v[0] + n[1] * v[1] + n[2] * v[2];

	for (int k = 0; k < ctx->light_count; k++) {
		const float *l = ctx->l[k];
		float nl = n[0] * l[0] + n[1] * l[1] + n[2] * l[2];
		float h[3], hl, nh, s, fr, g1l, common;
		int i;

		if (nl <= 0)
			continue;
		for (int c = 0; c < 3; c++)
			irr[c] += nl * ctx->prgb[k][c];
		if (nv <= 0 || !(mask & (RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK(RENDER_BLUR))))
			continue;
		h[0] = l[0] + v[0];
		h[1] = l[1] + v[1];
		h[2] = l[2] + v[2];
		hl = sqrtf(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
		if (!(hl > 1e-6f))
			continue;
		nh = (n[0] * h[0] + n[1] * h[1] + n[2] * h[2]) / hl;
		if (nh <= 0)
			continue;
		/* s = tan δ, δ the angle between n and h */
		s = sqrtf(fmaxf(1 - nh * nh, 0)) / nh;
		if (mask & RENDER_MASK(RENDER_HIGHLIGHT)) {
			/* Cook–Torrance / Walter 2007: P (n·l) D G F / (4 (n·l)(n·v)), F = the
			 * stack's partially coherent reflectance at θ_d = ∠(l, h) */
			i = lobe_index(&ctx->d_hl, s, &fr);
			if (i >= 0) {
				float d = ctx->d_hl.v[i] + fr * (ctx->d_hl.v[i + 1] - ctx->d_hl.v[i]);
				float lh = (l[0] * h[0] + l[1] * h[1] + l[2] * h[2]) / hl;

				g1l = lut_cos(ctx->g1c_hl, nl) * nl;
				common = ctx->hl_strength * ctx->power[k] * 0.25f * d * g1l *
					 lut_cos(ctx->g1c_hl, nv);
				lut_cos3((const float (*)[3])(ctx->hl_tint + (size_t)k * COS_LUT_N * 3),
					 lh, common, out[RENDER_HIGHLIGHT]);
			}
		}
		if (mask & RENDER_MASK(RENDER_BLUR)) {
			/* layered blur: Σ_i w_i tint_i D_{m_i}, shadowed by the widest lobe's G */
			i = lobe_index(&ctx->d_blur, s, &fr);
			if (i >= 0) {
				const float *a = ctx->d_blur.v + 3 * i;

				g1l = lut_cos(ctx->g1c_blur, nl) * nl;
				common = 0.25f * g1l * lut_cos(ctx->g1c_blur, nv);
				for (int c = 0; c < 3; c++)
					out[RENDER_BLUR][c] += common * ctx->prgb[k][c] *
							       (a[c] + fr * (a[c + 3] - a[c]));
			}
		}
	}
	if (mask & RENDER_MASK(RENDER_DIFFUSE))
		for (int c = 0; c < 3; c++)
			out[RENDER_DIFFUSE][c] = ctx->diffuse_rgb[c] * irr[c];
	if ((mask & RENDER_MASK(RENDER_INTERFERENCE)) && nv > 0)
		lut_cos3(ctx->body, nv, 1.0f, out[RENDER_INTERFERENCE]);
	if ((mask & RENDER_MASK(RENDER_MIRROR)) && nv >= 0) {
		/* Fresnel(θ_v) × L_env(r), r = 2 (n·v) n − v */
		float ry = 2 * nv * n[1] - v[1], t = 0.5f * (ry + 1), f;

		t = t < 0 ? 0 : t > 1 ? 1 : t;
		f = ctx->mirror_strength * lut_cos(ctx->fresnel, nv);
		for (int c = 0; c < 3; c++)
			out[RENDER_MIRROR][c] = f * (ctx->env_bottom[c] +
						     t * (ctx->env_top[c] - ctx->env_bottom[c]));
	}
	if (beta > 0)
		for (int j = 0; j < RENDER_TEXTURE; j++)
			for (int c = 0; c < 3; c++)
				out[j][c] *= keep;
	if (mask & RENDER_MASK(RENDER_TEXTURE)) {
		float w = keep * ctx->sheen * (0.5f + 0.5f * noise) + beta * ctx->blemish_grey;

		for (int c = 0; c < 3; c++)
			out[RENDER_TEXTURE][c] = w * irr[c];
	}
}

void render_shade(const struct render_context *ctx, const double point[3], const double view[3],
		  double out[RENDER_COMPONENT_COUNT][3])
{
	float p[3], v[3], o[RENDER_COMPONENT_COUNT][3];

	for (int k = 0; k < 3; k++) {
		p[k] = (float)point[k];
		v[k] = (float)view[k];
	}
	shade(ctx, p, v, o);
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		for (int c = 0; c < 3; c++)
			out[j][c] = o[j][c];
}

/* --- preparation --- */

static int finite_nonneg(double x)
{
	return isfinite(x) && x >= 0;
}

static int validate(const struct render_scene *s)
{
	const struct render_pearl *p = &s->pearl;
	const struct nacre_tables *t = p->tables;

	if (!t || !t->body || !t->highlight || t->spec.angle_count < 2 || t->spec.grid.count < 1)
		return -EINVAL;
	if (!(isfinite(p->diameter_mm) && p->diameter_mm > 0))
		return -EINVAL;
	for (int c = 0; c < 3; c++)
		if (!(p->body_rgb[c] >= 0 && p->body_rgb[c] <= 1))
			return -EINVAL;
	if (!(isfinite(p->roughness_m) && p->roughness_m >= 0.005 && p->roughness_m <= 2))
		return -EINVAL;
	if (!finite_nonneg(p->diffuse_strength) || !finite_nonneg(p->interference_strength) ||
	    !finite_nonneg(p->highlight_strength) || !finite_nonneg(p->mirror_strength) ||
	    !finite_nonneg(p->grain_strength) || !finite_nonneg(p->grain_sheen) ||
	    !finite_nonneg(p->blemish_density_per_mm2))
		return -EINVAL;
	if (p->grain_strength > 1 || !(isfinite(p->grain_size_mm) && p->grain_size_mm > 0) ||
	    !(isfinite(p->blemish_radius_mm) && p->blemish_radius_mm > 0) ||
	    !(p->blemish_albedo >= 0 && p->blemish_albedo <= 1))
		return -EINVAL;
	if (p->blemish_density_per_mm2 * M_PI * p->diameter_mm * p->diameter_mm > MAX_BLEMISHES)
		return -EINVAL;
	if (p->diameter_mm / (2 * p->grain_size_mm) > 1e6)
		return -EINVAL;
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++) {
			double d = 0;

			for (int k = 0; k < 3; k++)
				d += p->orientation[k][i] * p->orientation[k][j];
			if (!(fabs(d - (i == j)) < 1e-6))
				return -EINVAL;
		}
	if (s->camera.width < 1 || s->camera.height < 1 || s->camera.width > IMAGE_MAX_SIZE ||
	    s->camera.height > IMAGE_MAX_SIZE || !(s->camera.fill > 0 && s->camera.fill <= 1))
		return -EINVAL;
	if (s->light_count < 0 || s->light_count > RENDER_MAX_LIGHTS)
		return -EINVAL;
	for (int k = 0; k < s->light_count; k++)
		if (!finite_nonneg(s->lights[k].power) || !isfinite(s->lights[k].az_deg) ||
		    !isfinite(s->lights[k].el_deg))
			return -EINVAL;
	if (s->surroundings.kind != RENDER_SURROUNDINGS_UNIFORM &&
	    s->surroundings.kind != RENDER_SURROUNDINGS_GRADIENT)
		return -EINVAL;
	for (int c = 0; c < 3; c++)
		if (!finite_nonneg(s->surroundings.top_rgb[c]) ||
		    !finite_nonneg(s->surroundings.bottom_rgb[c]))
			return -EINVAL;
	if (s->blur.model == RENDER_BLUR_MONTE_CARLO_TABLE)
		return -EOPNOTSUPP;
	if (s->blur.model != RENDER_BLUR_LAYERED || s->blur.layers < 1 ||
	    s->blur.layers > MAX_BLUR_LAYERS || !finite_nonneg(s->blur.growth) ||
	    !(isfinite(s->blur.decay) && s->blur.decay > 0) || !finite_nonneg(s->blur.strength))
		return -EINVAL;
	if (s->mask & ~RENDER_MASK_ALL)
		return -EINVAL;
	return 0;
}

/* Resample a per-angle RGB table (rows at 0..90° uniformly) onto the uniform cos θ LUT,
 * scaled by w and added to lut; negative (out-of-gamut) channels are clamped to 0. */
static void resample_to_cos(const double *rgb, int angle_count, double w, float (*lut)[3])
{
	for (int j = 0; j < COS_LUT_N; j++) {
		double c = (double)j / (COS_LUT_N - 1);
		double pos = acos(c) * (180.0 / M_PI) / 90.0 * (angle_count - 1);
		int a = (int)pos;
		double f;

		if (a > angle_count - 2)
			a = angle_count - 2;
		if (a < 0)
			a = 0;
		f = pos - a;
		for (int k = 0; k < 3; k++) {
			double x = rgb[3 * a + k] + f * (rgb[3 * (a + 1) + k] - rgb[3 * a + k]);

			lut[j][k] += (float)(w * (x > 0 ? x : 0));
		}
	}
}

/* Reduce light k's tables to linear sRGB and fill its LUTs. */
static int prepare_light(struct render_context *ctx, int k, double *xyz, double *rgb,
			 double *ones)
{
	const struct render_light *light = &ctx->scene.lights[k];
	const struct nacre_tables *t = ctx->scene.pearl.tables;
	int n = t->spec.angle_count;
	struct colour_weights cw;
	double white_xyz[3], white[3], el = light->el_deg * M_PI / 180.0;
	double az = light->az_deg * M_PI / 180.0;
	int err = colour_weights_init(&cw, &t->spec.grid, &light->spectrum);

	if (err)
		return err;
	ctx->l[k][0] = (float)(sin(el) * cos(az));
	ctx->l[k][1] = (float)(sin(el) * sin(az));
	ctx->l[k][2] = (float)cos(el);
	ctx->power[k] = (float)light->power;
	colour_spectrum_to_xyz(&cw, ones, white_xyz);
	colour_xyz_to_srgb_linear(white_xyz, white);
	for (int c = 0; c < 3; c++)
		ctx->prgb[k][c] = (float)(light->power * (white[c] > 0 ? white[c] : 0));

	nacre_table_to_xyz(t, t->body, &cw, xyz);
	for (int a = 0; a < n; a++)
		colour_xyz_to_srgb_linear(xyz + 3 * a, rgb + 3 * a);
	resample_to_cos(rgb, n, light->power * ctx->scene.pearl.interference_strength / M_PI,
			ctx->body);

	nacre_table_to_xyz(t, t->highlight, &cw, xyz);
	for (int a = 0; a < n; a++)
		colour_xyz_to_srgb_linear(xyz + 3 * a, rgb + 3 * a);
	resample_to_cos(rgb, n, 1.0, (float (*)[3])(ctx->hl_tint + (size_t)k * COS_LUT_N * 3));
	colour_weights_free(&cw);
	return 0;
}

static int lobe_init(struct lobe_lut *t, double m_narrow, double m_wide, int channels)
{
	double step = m_narrow / LOBE_STEPS_PER_M;
	double count = ceil(LOBE_SPAN_M * m_wide / step) + 2;

	if (count > LOBE_LUT_MAX) {
		count = LOBE_LUT_MAX;
		step = LOBE_SPAN_M * m_wide / (count - 2);
	}
	t->count = (int)count;
	t->inv_step = (float)(1.0 / step);
	t->channels = channels;
	t->v = calloc((size_t)t->count * channels, sizeof(float));
	return t->v ? 0 : -ENOMEM;
}

/* D at s = tan δ: cos⁴δ = 1/(1 + s²)². */
static double beckmann_d_tan(double s, double m)
{
	return exp(-s * s / (m * m)) * (1 + s * s) * (1 + s * s) / (M_PI * m * m);
}

static int prepare_lobes(struct render_context *ctx)
{
	const struct render_scene *s = &ctx->scene;
	double m = s->pearl.roughness_m, w[MAX_BLUR_LAYERS], mi[MAX_BLUR_LAYERS], wsum = 0;
	int nl = s->blur.layers, err;

	err = lobe_init(&ctx->d_hl, m, m, 1);
	if (err)
		return err;
	for (int i = 0; i < ctx->d_hl.count - 1; i++)
		ctx->d_hl.v[i] = (float)beckmann_d_tan(i / ctx->d_hl.inv_step, m);

	/* w_i ∝ decay^i, Σ w_i = strength; m_i = m (1 + growth i) */
	for (int i = 0; i < nl; i++) {
		w[i] = pow(s->blur.decay, i + 1);
		wsum += w[i];
		mi[i] = m * (1 + s->blur.growth * (i + 1));
	}
	err = lobe_init(&ctx->d_blur, mi[0], mi[nl - 1], 3);
	if (err)
		return err;
	for (int j = 0; j < ctx->d_blur.count - 1; j++) {
		double tan_d = j / ctx->d_blur.inv_step;

		for (int i = 0; i < nl; i++) {
			double d = s->blur.strength * w[i] / wsum * beckmann_d_tan(tan_d, mi[i]);

			for (int c = 0; c < 3; c++) /* tint_i = albedo^(i/N) */
				ctx->d_blur.v[3 * j + c] +=
					(float)(d * pow(s->pearl.body_rgb[c], (double)(i + 1) / nl));
		}
	}
	for (int j = 0; j < COS_LUT_N; j++) {
		double c = (double)j / (COS_LUT_N - 1);

		ctx->g1c_hl[j] = (float)g1_over_cos(c, m);
		ctx->g1c_blur[j] = (float)g1_over_cos(c, mi[nl - 1]);
	}
	return 0;
}

static void prepare_texture(struct render_context *ctx)
{
	const struct render_pearl *p = &ctx->scene.pearl;
	double r_mm = p->diameter_mm / 2, alpha = p->blemish_radius_mm / r_mm, chord;
	struct rng rng;

	ctx->grain_strength = (float)p->grain_strength;
	ctx->grain_freq = (float)(r_mm / p->grain_size_mm);
	ctx->sheen = (float)(p->grain_sheen / M_PI);
	/* grain lattice: Fisher–Yates shuffle and values from stream 2 of the seed */
	rng_stream(&rng, p->seed, 2);
	for (int i = 0; i < 256; i++) {
		ctx->perm[i] = (uint8_t)i;
		ctx->lattice_value[i] = (float)(2 * rng_uniform(&rng) - 1);
	}
	for (int i = 255; i > 0; i--) {
		int j = (int)(rng_uniform(&rng) * (i + 1));
		uint8_t t = ctx->perm[i];

		ctx->perm[i] = ctx->perm[j];
		ctx->perm[j] = t;
	}
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			ctx->rot[i][j] = (float)p->orientation[i][j];
	/* spots uniform on the unit sphere: z uniform in [−1, 1], φ uniform */
	rng_stream(&rng, p->seed, 1);
	for (int i = 0; i < ctx->blemish_count; i++) {
		double z = 2 * rng_uniform(&rng) - 1, phi = 2 * M_PI * rng_uniform(&rng);
		double rho = sqrt(fmax(0, 1 - z * z));

		ctx->blemish[3 * i] = (float)(rho * cos(phi));
		ctx->blemish[3 * i + 1] = (float)(rho * sin(phi));
		ctx->blemish[3 * i + 2] = (float)z;
	}
	chord = alpha >= M_PI ? 2 : 2 * sin(alpha / 2);
	ctx->blemish_chord2 = (float)(chord * chord);
	ctx->blemish_grey = (float)(p->blemish_albedo / M_PI);
}

int render_prepare(const struct render_scene *scene, struct render_context **out)
{
	struct render_context *ctx;
	const struct nacre_tables *t;
	double *xyz = NULL, *rgb = NULL, *ones = NULL, d;
	int err = validate(scene), n;

	*out = NULL;
	if (err)
		return err;
	ctx = calloc(1, sizeof(*ctx));
	if (!ctx)
		return -ENOMEM;
	ctx->scene = *scene;
	ctx->mask = scene->mask;
	t = scene->pearl.tables;
	n = t->spec.angle_count;
	d = scene->pearl.diameter_mm;
	ctx->radius_px = (float)(0.5 * scene->camera.fill *
				 (scene->camera.width < scene->camera.height ?
				  scene->camera.width : scene->camera.height));
	ctx->cx_px = 0.5f * scene->camera.width;
	ctx->cy_px = 0.5f * scene->camera.height;
	ctx->light_count = scene->light_count;
	ctx->blemish_count = (int)lround(scene->pearl.blemish_density_per_mm2 * M_PI * d * d);
	ctx->hl_tint = calloc((size_t)(scene->light_count ? scene->light_count : 1) * COS_LUT_N * 3,
			      sizeof(float));
	ctx->blemish = calloc((size_t)(ctx->blemish_count ? ctx->blemish_count : 1) * 3,
			      sizeof(float));
	xyz = malloc(sizeof(double) * 3 * n);
	rgb = malloc(sizeof(double) * 3 * n);
	ones = malloc(sizeof(double) * t->spec.grid.count);
	if (!ctx->hl_tint || !ctx->blemish || !xyz || !rgb || !ones) {
		err = -ENOMEM;
		goto fail;
	}
	for (int i = 0; i < t->spec.grid.count; i++)
		ones[i] = 1.0;
	for (int k = 0; k < scene->light_count; k++) {
		err = prepare_light(ctx, k, xyz, rgb, ones);
		if (err)
			goto fail;
	}
	err = prepare_lobes(ctx);
	if (err)
		goto fail;
	for (int j = 0; j < COS_LUT_N; j++) {
		/* unpolarised Fresnel reflectance air → aragonite (Macleod §2.2, film.h) */
		double c = (double)j / (COS_LUT_N - 1);
		struct film_rt rt = fresnel_power(1.0, scene->pearl.tables->nacre.aragonite_index,
						  acos(c), FILM_POL_UNPOLARISED);

		ctx->fresnel[j] = (float)(isfinite(rt.R) ? fmin(fmax(rt.R, 0), 1) : 1);
	}
	ctx->fresnel[0] = 1.0f; /* grazing limit */
	for (int c = 0; c < 3; c++) {
		ctx->diffuse_rgb[c] = (float)(scene->pearl.diffuse_strength *
					      scene->pearl.body_rgb[c] / M_PI);
		ctx->env_top[c] = (float)scene->surroundings.top_rgb[c];
		ctx->env_bottom[c] = (float)(scene->surroundings.kind == RENDER_SURROUNDINGS_GRADIENT ?
					     scene->surroundings.bottom_rgb[c] :
					     scene->surroundings.top_rgb[c]);
	}
	ctx->hl_strength = (float)scene->pearl.highlight_strength;
	ctx->mirror_strength = (float)scene->pearl.mirror_strength;
	prepare_texture(ctx);
	free(xyz);
	free(rgb);
	free(ones);
	*out = ctx;
	return 0;
fail:
	free(xyz);
	free(rgb);
	free(ones);
	render_context_free(ctx);
	return err;
}

void render_context_free(struct render_context *ctx)
{
	if (!ctx)
		return;
	free(ctx->hl_tint);
	free(ctx->blemish);
	free(ctx->d_hl.v);
	free(ctx->d_blur.v);
	free(ctx);
}

/* --- output --- */

int render_output_init(struct render_output *out, const struct render_scene *scene)
{
	int w = scene->camera.width, h = scene->camera.height, err = 0;

	memset(out, 0, sizeof(*out));
	for (int j = 0; j < RENDER_COMPONENT_COUNT && !err; j++)
		if (scene->mask & RENDER_MASK(j))
			err = image_init(&out->component[j], w, h, 3);
	if (!err && (scene->mask & RENDER_MASK_COMPOSITE))
		err = image_init(&out->composite, w, h, 4);
	if (err)
		render_output_free(out);
	return err;
}

void render_output_free(struct render_output *out)
{
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		image_free(&out->component[j]);
	image_free(&out->composite);
}

static int image_matches(const struct image *img, int w, int h, int channels)
{
	return img->pixels && img->width == w && img->height == h && img->channels == channels;
}

int render_components(const struct render_context *ctx, struct render_output *out)
{
	int w = ctx->scene.camera.width, h = ctx->scene.camera.height;
	float *comp[RENDER_COMPONENT_COUNT] = { NULL }, *composite = NULL;
	const float view[3] = { 0, 0, 1 };
	float radius = ctx->radius_px;

	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		if (ctx->mask & RENDER_MASK(j)) {
			if (!image_matches(&out->component[j], w, h, 3))
				return -EINVAL;
			comp[j] = out->component[j].pixels;
		}
	if (ctx->mask & RENDER_MASK_COMPOSITE) {
		if (!image_matches(&out->composite, w, h, 4))
			return -EINVAL;
		composite = out->composite.pixels;
	}

#pragma omp parallel for schedule(static)
	for (int y = 0; y < h; y++) {
		float py = ctx->cy_px - (y + 0.5f); /* image y up */

		for (int x = 0; x < w; x++) {
			float px = (x + 0.5f) - ctx->cx_px;
			float r = sqrtf(px * px + py * py);
			/* coverage from the signed distance to the outline, in pixels */
			float cov = fminf(fmaxf(0.5f + (radius - r), 0), 1);
			float o[RENDER_COMPONENT_COUNT][3], sum[3] = { 0, 0, 0 };
			size_t i = (size_t)y * w + x;

			if (cov > 0) {
				/* shade at the nearest point inside the disc */
				float u = px / radius, v = py / radius, rho2 = u * u + v * v, p[3];

				if (rho2 > 1) {
					float sc = 1 / sqrtf(rho2);

					u *= sc;
					v *= sc;
					rho2 = 1;
				}
				p[0] = u;
				p[1] = v;
				p[2] = sqrtf(fmaxf(1 - rho2, 0));
				shade(ctx, p, view, o);
			} else {
				memset(o, 0, sizeof(o));
			}
			for (int j = 0; j < RENDER_COMPONENT_COUNT; j++) {
				if (!comp[j])
					continue;
				for (int c = 0; c < 3; c++) {
					comp[j][3 * i + c] = o[j][c];
					sum[c] += o[j][c];
				}
			}
			if (composite) {
				if (cov <= 0)
					sum[0] = sum[1] = sum[2] = 0;
				composite[4 * i] = sum[0];
				composite[4 * i + 1] = sum[1];
				composite[4 * i + 2] = sum[2];
				composite[4 * i + 3] = cov;
			}
		}
	}
	return 0;
}
