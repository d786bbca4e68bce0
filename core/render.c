/* The pearl renderer core. The components follow ../shared/MODEL.md and issue 3; each physics
 * piece cites its source where it is computed. Every table a pixel reads is built once in
 * render_prepare; the per-pixel kernel is float arithmetic on lookup tables (no allocation,
 * no trigonometry), so each pixel is a pure function of its position and the result is the
 * same whatever the thread count. Pixels are shaded in blocks of a row (struct block,
 * struct-of-arrays), one light at a time over the block, with what is the same for every
 * pixel of the block (a distant light's half vector and tint under the orthographic camera,
 * the mask, the light's kind) decided once per block; the arithmetic per pixel is the same,
 * in the same order, as shading it alone. */
#include "render.h"

#include "render_controls.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#if defined(__SSE__)
#include <xmmintrin.h>
#endif

#include "render_colours.h"
#include "render_geometry.h"
#include "render_noise.h"
#include "rng.h"
#include "subsurface_mc.h"

#define COS_LUT_N RENDER_COS_LUT_N /* entries uniform in cos θ on [0, 1] (render_colours.h) */
#define LOBE_STEPS_PER_M 24 /* lobe table samples per narrowest width m, in tan δ */
#define LOBE_SPAN_M 6.0   /* the lobe table ends at tan δ = 6 m_widest: D < 1e-15 D(0) */
#define LOBE_LUT_MAX 16384
#define MAX_BLEMISHES 4096
#define MAX_BLUR_LAYERS 32
#define EDGE_BISECTIONS 12  /* the outline's crossing of a pixel to 1/4096 of its diagonal */
#define EDGE_BISECTION_END (1.0 / 8192) /* the closed form's bracket, as the bisection's */
#define MC_NL 19            /* Monte Carlo blur LUT: θ_l 0..90° (5°) */
#define MC_NV 46            /* θ_v 0..90° (2°) */
#define MC_NP 25            /* φ 0..180° (7.5°) */
#define MC_SUB 8            /* sub-samples per bin and axis removing the surface reflection */

struct lobe_lut {
	int count;       /* samples at s = tan δ = i / inv_step */
	float inv_step;
	int channels;
	float *v;        /* [i * channels + c] */
};

struct render_context {
	struct render_scene scene;
	struct render_geometry geom;
	float radius_px;  /* sphere radius in pixels (orthographic) */
	float cx_px, cy_px; /* the pearl's centre in pixel coordinates (orthographic) */
	float mm_per_px;  /* orthographic */
	float pos_mm[3];  /* the pearl's centre, world frame */
	float margin_mm;  /* a pixel's half diagonal (and some) at the pearl: silhouette band */
	float cam_w[3];   /* pinhole: camera position − pearl centre, world frame */
	float cam_right[3], cam_up[3], cam_back[3]; /* pinhole basis, world frame */
	float pitch_mm, focal_mm;
	float pp_px[2];   /* pinhole: the principal point, pixels from the top-left corner */
	int light_count;
	int light_kind[RENDER_MAX_LIGHTS];
	float l[RENDER_MAX_LIGHTS][3];    /* distant: unit direction toward the light, world */
	float lrel[RENDER_MAX_LIGHTS][3]; /* disc: centre − pearl centre, world, mm */
	float disc_r2[RENDER_MAX_LIGHTS]; /* disc radius², mm² */
	float prgb[RENDER_MAX_LIGHTS][3]; /* P_k × the light's white in linear sRGB */
	float power[RENDER_MAX_LIGHTS];
	float *hl_tint;                   /* [k][COS_LUT_N][3]: highlight table under light k */
	float body[COS_LUT_N][3];         /* interference_strength/π Σ P_k body_k(cos θ_v) */
	float *body_light;                /* [k][COS_LUT_N][3]: light k's term of body (added) */
	float fresnel[COS_LUT_N];         /* air → aragonite, unpolarised, at cos θ_v */
	/* G1(c)/c interleaved: [j][0] for the surface m, [j][1] for the widest blur lobe */
	float g1c[COS_LUT_N * 2];
	struct lobe_lut d_hl;             /* D_m(tan δ) cos⁴δ */
	struct lobe_lut d_blur;           /* Σ_i w_i tint_i D_{m_i}(tan δ) cos⁴δ, RGB */
	float widen_hl, widen_blur;       /* 1/(8 m²) for the surface and the first blur lobe */
	float diffuse_rgb[3];             /* diffuse_strength × albedo / π */
	float hl_strength, mirror_strength;
	float env_bottom[3], env_top[3];
	const struct image *env;          /* lat-long environment, or NULL */
	float grain_strength, grain_freq, sheen; /* sheen already / π */
	struct render_noise grain;        /* seeded grain lattice */
	float rot[3][3];                  /* pearl → world */
	int blemish_count;
	float *blemish;                   /* [i][3] unit centres, pearl frame, sorted by z */
	float blemish_chord2;             /* squared chord of the spot radius */
	float blemish_chord;              /* the chord, a little widened: the z band searched */
	float blemish_grey;               /* blemish_albedo / π */
	int blemish_direction;            /* not the sphere: coverage on p / |p| (shade_block) */
	unsigned mask;
	int hard_edge;                    /* RENDER_FLAG_HARD_EDGE */
	float *mc_lut;                    /* [(il MC_NV + iv) MC_NP + ip]: f_sub, 1/sr, or NULL */
	float mc_tint[3];                 /* √albedo */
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
	p->shape = RENDER_SHAPE_SPHERE;
	p->axis_ratio = 1.0;
	p->relief_seed = 1;
	scene->camera.width = 256;
	scene->camera.height = 256;
	scene->camera.fill = 0.8;
	scene->camera.kind = RENDER_CAMERA_ORTHOGRAPHIC;
	scene->camera.focal_length_mm = 50.0;
	scene->camera.sensor_width_mm = 36.0;
	scene->camera.position_mm[2] = 500.0;
	scene->camera.up[1] = 1.0;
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

/* max/min that compile to one instruction (fmaxf and fminf are libm calls at -O2 without
 * -ffinite-math-only); a NaN in a gives b. */
static inline float maxf(float a, float b)
{
	return a > b ? a : b;
}

static inline float minf(float a, float b)
{
	return a < b ? a : b;
}

static inline float lut_cos(const float *lut, float c)
{
	float f = minf(maxf(c, 0), 1) * (COS_LUT_N - 1);
	int i = (int)f;

	i = i > COS_LUT_N - 2 ? COS_LUT_N - 2 : i;
	f -= (float)i;
	return lut[i] + f * (lut[i + 1] - lut[i]);
}

/* Blemish coverage β at the pearl-frame direction p (unit): 1 within 0.7 of the spot radius, a
 * smooth fall to 0 at the radius (in squared chord), the largest over the spots. The spots are
 * sorted by z (prepare_texture), so only those within a chord of p in z are visited: the
 * result does not depend on the order. A spot is the patch of the surface seen around its
 * centre's direction, whatever the shape: shade_block passes the surface point's direction
 * (on the sphere the point itself, which is unit). */
static float blemish_coverage(const struct render_context *ctx, const float p[3])
{
	const float *bl = ctx->blemish;
	float beta = 0, zlo = p[2] - ctx->blemish_chord, zhi = p[2] + ctx->blemish_chord;
	int lo = 0, hi = ctx->blemish_count;

	/* the first spot with z >= zlo */
	while (lo < hi) {
		int mid = (lo + hi) / 2;

		if (bl[3 * mid + 2] < zlo)
			lo = mid + 1;
		else
			hi = mid;
	}
	for (int i = lo; i < ctx->blemish_count && bl[3 * i + 2] <= zhi; i++) {
		const float *c = bl + 3 * i;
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

/* Bilinear lookup of the lat-long environment in the direction r (unit, world frame); the
 * convention is render.h's (struct render_surroundings). */
static void env_lookup(const struct image *img, const float r[3], float out[3])
{
	float ry = minf(maxf(r[1], -1), 1);
	float u = 0.5f + atan2f(r[0], -r[2]) * (float)(0.5 / M_PI);
	float v = acosf(ry) * (float)(1 / M_PI);
	float fx = u * (float)img->width - 0.5f, fy = v * (float)img->height - 0.5f;
	float x0f = floorf(fx), y0f = floorf(fy), tx = fx - x0f, ty = fy - y0f;
	int x0 = (int)x0f, y0 = (int)y0f, x1, y1, w = img->width, h = img->height;
	const float *a, *b, *c, *d;

	x0 = ((x0 % w) + w) % w;
	x1 = x0 + 1 == w ? 0 : x0 + 1;
	y1 = y0 + 1;
	y0 = y0 < 0 ? 0 : y0 > h - 1 ? h - 1 : y0;
	y1 = y1 < 0 ? 0 : y1 > h - 1 ? h - 1 : y1;
	a = image_at(img, x0, y0);
	b = image_at(img, x1, y0);
	c = image_at(img, x0, y1);
	d = image_at(img, x1, y1);
	for (int k = 0; k < 3; k++)
		out[k] = (1 - ty) * (a[k] + tx * (b[k] - a[k])) + ty * (c[k] + tx * (d[k] - c[k]));
}

/* A block of up to BLK surface points shaded together, struct-of-arrays so that the per-light
 * loops vectorise. pos: the point relative to the pearl's centre (world, mm); p0: geometric
 * normal (world, unit); tex: the pearl-frame texture point (when has_tex; else Rᵀ p0, the
 * sphere's); v: unit view direction (only v[.][0] read when v_const). */
#define BLK 64

struct block {
	int n;
	int has_tex;
	int v_const;
	float pos[3][BLK];
	float p0[3][BLK];
	float tex[3][BLK];
	float v[3][BLK];
};

/* Index and fraction into a uniform cos θ LUT, as lut_cos. */
static inline float cos_index(float c, int *i)
{
	float f = minf(maxf(c, 0), 1) * (COS_LUT_N - 1);
	int j = (int)f;

	j = j > COS_LUT_N - 2 ? COS_LUT_N - 2 : j;
	*i = j;
	return f - (float)j;
}

/* Index and fraction into a lobe table at f = s × inv_step; ok = 0 beyond its end (then the
 * index is 0). */
static inline int lobe_at(const struct lobe_lut *t, float f, float *frac, int *ok)
{
	int in = f < (float)(t->count - 1), i;

	f = in ? f : 0;
	i = (int)f;
	*frac = f - (float)i;
	*ok = in;
	return i;
}

/* The per-block scratch of shade_block. */
struct shade_tmp {
	float n[3][BLK], irr[3][BLK], nv[BLK], g1v[2][BLK], specw[BLK];
	float l[3][BLK], e[BLK], ikh[BLK], ikb[BLK];
	float nl[BLK], nh[BLK], arg[BLK], sq[BLK];
	int ok[BLK];
};

/* d[t] = √s[t] for t < n, s[t] >= 0: a loop of its own so that the loops around it
 * vectorise also where sqrtf keeps errno (the Makefile's -fno-math-errno aside). Correctly
 * rounded either way. */
static inline void sqrt_n(float *restrict d, const float *restrict s, int n)
{
	int t = 0;

#if defined(__SSE__)
	for (; t + 4 <= n; t += 4)
		_mm_storeu_ps(d + t, _mm_sqrt_ps(_mm_loadu_ps(s + t)));
#endif
	for (; t < n; t++)
		d[t] = sqrtf(s[t]);
}

/* Light k over the block, the light's direction and the view the same at every point
 * (a distant light, the orthographic camera): the half vector and the tint are per block. */
static inline __attribute__((always_inline)) void
light_const(const struct render_context *ctx, const struct block *b, struct shade_tmp *s,
	    float (*o)[3][BLK], int k, int spec, int do_hl, int do_blur)
{
	const float *l = ctx->l[k], v[3] = { b->v[0][0], b->v[1][0], b->v[2][0] };
	const float(*g1c)[2] = (const float(*)[2])ctx->g1c;
	const float *dh = ctx->d_hl.v, *db = ctx->d_blur.v;
	float h[3] = { l[0] + v[0], l[1] + v[1], l[2] + v[2] }, hl, lh, tint[3] = { 0, 0, 0 };
	float c_hl = ctx->hl_strength * 1.0f * ctx->power[k] * 0.25f;
	float ish = ctx->d_hl.inv_step, isb = ctx->d_blur.inv_step;
	float lim_h = (float)(ctx->d_hl.count - 1), lim_b = (float)(ctx->d_blur.count - 1);
	float pr0 = ctx->prgb[k][0], pr1 = ctx->prgb[k][1], pr2 = ctx->prgb[k][2];
	int nn = b->n;

	hl = sqrtf(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
	if (!(hl > 1e-6f))
		spec = 0;
	if (spec && do_hl) {
		const float (*lut)[3] = (const float (*)[3])(ctx->hl_tint + (size_t)k * COS_LUT_N * 3);
		int i;
		float f;

		lh = (l[0] * h[0] + l[1] * h[1] + l[2] * h[2]) / hl;
		f = cos_index(lh, &i);
		for (int c = 0; c < 3; c++)
			tint[c] = lut[i][c] + f * (lut[i + 1][c] - lut[i][c]);
	}
	if (!spec) {
#pragma omp simd
		for (int t = 0; t < nn; t++) {
			float nl = s->n[0][t] * l[0] + s->n[1][t] * l[1] + s->n[2][t] * l[2];
			int lit = nl > 0;

			s->irr[0][t] += (lit ? nl : 0.0f) * pr0;
			s->irr[1][t] += (lit ? nl : 0.0f) * pr1;
			s->irr[2][t] += (lit ? nl : 0.0f) * pr2;
		}
		return;
	}
#pragma omp simd
	for (int t = 0; t < nn; t++) {
		float nl = s->n[0][t] * l[0] + s->n[1][t] * l[1] + s->n[2][t] * l[2];
		float nh = (s->n[0][t] * h[0] + s->n[1][t] * h[1] + s->n[2][t] * h[2]) / hl;
		int lit = nl > 0, ok = lit & (s->specw[t] > 0) & (nh > 0);

		s->irr[0][t] += (lit ? nl : 0.0f) * pr0;
		s->irr[1][t] += (lit ? nl : 0.0f) * pr1;
		s->irr[2][t] += (lit ? nl : 0.0f) * pr2;
		s->nl[t] = nl;
		nh = ok ? nh : 1;
		s->ok[t] = ok;
		s->nh[t] = nh;
		s->arg[t] = maxf(1 - nh * nh, 0);
	}
	sqrt_n(s->sq, s->arg, nn);
#pragma omp simd
	for (int t = 0; t < nn; t++) {
		float nl = s->nl[t], sn = s->sq[t] / s->nh[t], s2c, fr, g1h, g1b, f;
		int ok = s->ok[t], ic, i, in;

		s2c = (1 + sn * sn) * (1 + sn * sn);
		fr = cos_index(nl, &ic);
		g1h = g1c[ic][0] + fr * (g1c[ic + 1][0] - g1c[ic][0]);
		g1b = g1c[ic][1] + fr * (g1c[ic + 1][1] - g1c[ic][1]);
		if (do_hl) {
			float d, common;

			f = sn * ish;
			in = ok & (f < lim_h);
			f = in ? f : 0;
			i = (int)f;
			fr = f - (float)i;
			d = dh[i] + fr * (dh[i + 1] - dh[i]);
			d *= s2c;
			common = c_hl * d * g1h * nl * s->g1v[0][t];
			common = in ? common : 0.0f;
			o[RENDER_HIGHLIGHT][0][t] += common * tint[0];
			o[RENDER_HIGHLIGHT][1][t] += common * tint[1];
			o[RENDER_HIGHLIGHT][2][t] += common * tint[2];
		}
		if (do_blur) {
			float common;

			f = sn * isb;
			in = ok & (f < lim_b);
			f = in ? f : 0;
			i = (int)f;
			fr = f - (float)i;
			common = 0.25f * 1.0f * g1b * nl * s->g1v[1][t] * s2c;
			common = in ? common : 0.0f;
			o[RENDER_BLUR][0][t] += common * pr0 * (db[3 * i] + fr * (db[3 * i + 3] - db[3 * i]));
			o[RENDER_BLUR][1][t] +=
				common * pr1 * (db[3 * i + 1] + fr * (db[3 * i + 4] - db[3 * i + 1]));
			o[RENDER_BLUR][2][t] +=
				common * pr2 * (db[3 * i + 2] + fr * (db[3 * i + 5] - db[3 * i + 2]));
		}
	}
}

/* A disc light seen from the point pos (relative to the pearl's centre): the unit direction
 * l toward its centre, the irradiance factor e = 1/d² and t2 = tan²α of its angular radius α
 * (r²/d²), which widens the lobes (light_general). */
static inline __attribute__((always_inline)) void
disc_light_at(const float lr[3], float r2, float px, float py, float pz, float l[3], float *e,
	      float *t2)
{
	float dl[3] = { lr[0] - px, lr[1] - py, lr[2] - pz };
	float d2 = dl[0] * dl[0] + dl[1] * dl[1] + dl[2] * dl[2], id = 1 / sqrtf(d2);

	for (int c = 0; c < 3; c++)
		l[c] = dl[c] * id;
	*e = id * id;
	*t2 = r2 * *e;
}

/* The half vector h = l + v at normal n: sn = tan δ (δ = ∠(n, h)), s2c = (1 + tan²δ)²
 * (= 1/cos⁴δ) and lh = cos θ_d = l·h/|h|. Returns whether the point is specularly lit
 * (lit: n·l > 0 and n·v > 0 already), h not degenerate and n·h > 0. */
static inline __attribute__((always_inline)) int
half_vector_terms(const float n[3], const float l[3], const float v[3], int lit, float *sn,
		  float *s2c, float *lh)
{
	float h[3], hl, nh;
	int ok;

	for (int c = 0; c < 3; c++)
		h[c] = l[c] + v[c];
	hl = sqrtf(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
	ok = lit && hl > 1e-6f;
	hl = ok ? hl : 1;
	nh = (n[0] * h[0] + n[1] * h[1] + n[2] * h[2]) / hl;
	ok = ok && nh > 0;
	nh = ok ? nh : 1;
	*sn = sqrtf(maxf(1 - nh * nh, 0)) / nh;
	*s2c = (1 + *sn * *sn) * (1 + *sn * *sn);
	*lh = (l[0] * h[0] + l[1] * h[1] + l[2] * h[2]) / hl;
	return ok;
}

/* Light k's highlight and blur at one point from the terms above (e, nl = n·l, the G1/cos of
 * the view for the surface and the widest blur lobe, and the lobes' widening by the disc,
 * ikh and ikb), added to hl[c] and blur[c]; nothing where !ok. */
static inline __attribute__((always_inline)) void
specular_lobes_at(const struct render_context *ctx, int k, float e, float nl, int ic, float fr,
		  float sn, float s2c, int it, float ft, const float g1v[2], float ikh, float ikb,
		  int ok, int do_hl, int do_blur, float *hl, float *blur, size_t stride);

/* As specular_lobes_at, the cos LUT indices of n·l (ic, fr) and of lh (it, ft) found here. */
static inline __attribute__((always_inline)) void
specular_lobes(const struct render_context *ctx, int k, float e, float nl, float sn, float s2c,
	       float lh, const float g1v[2], float ikh, float ikb, int ok, int do_hl, int do_blur,
	       float *hl, float *blur, size_t stride)
{
	int ic, it;
	float fr = cos_index(nl, &ic), ft = cos_index(lh, &it);

	specular_lobes_at(ctx, k, e, nl, ic, fr, sn, s2c, it, ft, g1v, ikh, ikb, ok, do_hl, do_blur,
			  hl, blur, stride);
}

static inline __attribute__((always_inline)) void
specular_lobes_at(const struct render_context *ctx, int k, float e, float nl, int ic, float fr,
		  float sn, float s2c, int it, float ft, const float g1v[2], float ikh, float ikb,
		  int ok, int do_hl, int do_blur, float *hl, float *blur, size_t stride)
{
	const float(*g1c)[2] = (const float(*)[2])ctx->g1c;
	const float *dh = ctx->d_hl.v, *db = ctx->d_blur.v;
	float ish = ctx->d_hl.inv_step, isb = ctx->d_blur.inv_step, g1h, g1b;
	int i, in;

	g1h = g1c[ic][0] + fr * (g1c[ic + 1][0] - g1c[ic][0]);
	g1b = g1c[ic][1] + fr * (g1c[ic + 1][1] - g1c[ic][1]);
	if (do_hl) {
		/* Cook–Torrance / Walter 2007: P (n·l) D G F / (4 (n·l)(n·v)), F = the stack's
		 * partially coherent reflectance at θ_d = ∠(l, h) */
		const float (*lut)[3] =
			(const float (*)[3])(ctx->hl_tint + (size_t)k * COS_LUT_N * 3);
		float d, common;

		i = lobe_at(&ctx->d_hl, sn * ikh * ish, &fr, &in);
		d = dh[i] + fr * (dh[i + 1] - dh[i]);
		d *= ikh * ikh * s2c;
		common = ctx->hl_strength * e * ctx->power[k] * 0.25f * d * g1h * nl * g1v[0];
		common = ok && in ? common : 0.0f;
		for (int c = 0; c < 3; c++)
			hl[c * stride] += common * (lut[it][c] + ft * (lut[it + 1][c] - lut[it][c]));
	}
	if (do_blur) {
		/* layered blur: Σ_i w_i tint_i D_{m_i}, shadowed by the widest lobe's G */
		const float *a, *pr = ctx->prgb[k];
		float common;

		i = lobe_at(&ctx->d_blur, sn * ikb * isb, &fr, &in);
		a = db + 3 * i;
		common = 0.25f * e * g1b * nl * g1v[1] * ikb * ikb * s2c;
		common = ok && in ? common : 0.0f;
		for (int c = 0; c < 3; c++)
			blur[c * stride] += common * pr[c] * (a[c] + fr * (a[c + 3] - a[c]));
	}
}

/* Light k over the block in general: a disc light, or a view that varies (pinhole). */
static void light_general(const struct render_context *ctx, const struct block *b,
			  struct shade_tmp *s, float (*o)[3][BLK], int k, int spec, int do_hl,
			  int do_blur)
{
	float pr[3] = { ctx->prgb[k][0], ctx->prgb[k][1], ctx->prgb[k][2] };
	int nn = b->n, vstep = b->v_const ? 0 : 1;

	if (ctx->light_kind[k] == RENDER_LIGHT_DISC) {
		const float *lr = ctx->lrel[k];
		float r2 = ctx->disc_r2[k], wh = ctx->widen_hl, wb = ctx->widen_blur;

#pragma omp simd
		for (int t = 0; t < nn; t++) {
			/* a point light at the disc's centre: E = P cos θ / d² */
			float l[3], e, t2;

			disc_light_at(lr, r2, b->pos[0][t], b->pos[1][t], b->pos[2][t], l, &e, &t2);
			for (int c = 0; c < 3; c++)
				s->l[c][t] = l[c];
			s->e[t] = e;
			/* The disc's size, by widening the lobe (a moment-matching approximation):
			 * Beckmann slopes are Gaussian with variance m²/2 per axis. Light from a
			 * uniform disc of angular radius α spreads the mirror half vector uniformly
			 * over a disc of radius α/2 in slope, variance (α/2)²/4 per axis; convolving
			 * the two Gaussian-like slope distributions adds the variances, so the lobe is
			 * taken as Beckmann with m'² = m² + tan²α/8, tan α = radius/d as seen from
			 * the surface point. It stays normalised: D_{m'}(s) cos⁴δ = k⁻² T(s/k) with
			 * k = m'/m and T the table's D_m cos⁴δ. A point light (radius 0) has k = 1.
			 * The blur's summed table is widened by the k of its first (narrowest)
			 * lobe, an overestimate for its wider lobes, which the disc barely widens. */
			s->ikh[t] = 1 / sqrtf(1 + t2 * wh);
			s->ikb[t] = 1 / sqrtf(1 + t2 * wb);
		}
	} else {
		for (int t = 0; t < nn; t++) {
			for (int c = 0; c < 3; c++)
				s->l[c][t] = ctx->l[k][c];
			s->e[t] = 1;
			s->ikh[t] = 1;
			s->ikb[t] = 1;
		}
	}
#pragma omp simd
	for (int t = 0; t < nn; t++) {
		float l[3] = { s->l[0][t], s->l[1][t], s->l[2][t] }, e = s->e[t];
		float nl = s->n[0][t] * l[0] + s->n[1][t] * l[1] + s->n[2][t] * l[2];
		int lit = nl > 0;

		for (int c = 0; c < 3; c++)
			s->irr[c][t] += lit ? nl * e * pr[c] : 0.0f;
		if (spec) {
			float n[3] = { s->n[0][t], s->n[1][t], s->n[2][t] }, sn, s2c, lh;
			float v[3] = { b->v[0][t * vstep], b->v[1][t * vstep], b->v[2][t * vstep] };
			float g1v[2] = { s->g1v[0][t], s->g1v[1][t] };
			int ok = half_vector_terms(n, l, v, lit && s->specw[t] > 0, &sn, &s2c, &lh);

			specular_lobes(ctx, k, e, nl, sn, s2c, lh, g1v, s->ikh[t], s->ikb[t], ok,
				       do_hl, do_blur, &o[RENDER_HIGHLIGHT][0][t],
				       &o[RENDER_BLUR][0][t], BLK);
		}
	}
}

/* The Monte Carlo blur of every light over the block: Σ_k E_k cos θ_l f_sub(θ_l, θ_v, φ)
 * × light colour × tint, f_sub read trilinearly from ctx->mc_lut (prepare_mc); φ is the
 * azimuth between v and l's mirror direction about the (bumped) normal n:
 * cos φ = −(l·v − (n·l)(n·v)) / (sin θ_l sin θ_v). Disc lights as point lights (their size
 * does not widen this lobe: it is far wider than a disc's spread). */
static void mc_blur(const struct render_context *ctx, const struct block *b,
		    const struct shade_tmp *s, float (*o)[3][BLK])
{
	const float *lut = ctx->mc_lut;
	int nn = b->n, vstep = b->v_const ? 0 : 1;

	for (int k = 0; k < ctx->light_count; k++) {
		const float *pr = ctx->prgb[k];

		for (int t = 0; t < nn; t++) {
			float l[3], e = 1, v[3], nl, nv, lv, den, cphi, fl, fv, fp, f, w[2][2][2];
			int il, iv, ip;

			for (int c = 0; c < 3; c++)
				v[c] = b->v[c][t * vstep];
			if (ctx->light_kind[k] == RENDER_LIGHT_DISC) {
				float d2 = 0;

				for (int c = 0; c < 3; c++) {
					l[c] = ctx->lrel[k][c] - b->pos[c][t];
					d2 += l[c] * l[c];
				}
				for (int c = 0; c < 3; c++)
					l[c] /= sqrtf(d2);
				e = 1 / d2;
			} else {
				for (int c = 0; c < 3; c++)
					l[c] = ctx->l[k][c];
			}
			nl = s->n[0][t] * l[0] + s->n[1][t] * l[1] + s->n[2][t] * l[2];
			nv = s->nv[t];
			if (!(nl > 0 && nv > 0))
				continue;
			nl = minf(nl, 1);
			nv = minf(nv, 1);
			lv = l[0] * v[0] + l[1] * v[1] + l[2] * v[2];
			den = sqrtf(maxf((1 - nl * nl) * (1 - nv * nv), 0));
			cphi = den > 1e-6f ? -(lv - nl * nv) / den : 1.0f;
			cphi = minf(maxf(cphi, -1), 1);
			fl = acosf(nl) * (float)((MC_NL - 1) / (M_PI / 2));
			fv = acosf(nv) * (float)((MC_NV - 1) / (M_PI / 2));
			fp = acosf(cphi) * (float)((MC_NP - 1) / M_PI);
			il = (int)fl;
			iv = (int)fv;
			ip = (int)fp;
			il = il > MC_NL - 2 ? MC_NL - 2 : il;
			iv = iv > MC_NV - 2 ? MC_NV - 2 : iv;
			ip = ip > MC_NP - 2 ? MC_NP - 2 : ip;
			fl -= (float)il;
			fv -= (float)iv;
			fp -= (float)ip;
			for (int a = 0; a < 2; a++)
				for (int c = 0; c < 2; c++)
					for (int d = 0; d < 2; d++)
						w[a][c][d] = lut[((il + a) * MC_NV + iv + c) * MC_NP + ip + d];
			f = 0;
			{
				float x00 = w[0][0][0] + fp * (w[0][0][1] - w[0][0][0]);
				float x01 = w[0][1][0] + fp * (w[0][1][1] - w[0][1][0]);
				float x10 = w[1][0][0] + fp * (w[1][0][1] - w[1][0][0]);
				float x11 = w[1][1][0] + fp * (w[1][1][1] - w[1][1][0]);
				float y0 = x00 + fv * (x01 - x00), y1 = x10 + fv * (x11 - x10);

				f = y0 + fl * (y1 - y0);
			}
			f *= e * nl;
			for (int c = 0; c < 3; c++)
				o[RENDER_BLUR][c][t] += f * pr[c] * ctx->mc_tint[c];
		}
	}
}

/* Shade a block: o[component][channel][point], radiance of each masked component (the others
 * 0). */
static void shade_block(const struct render_context *ctx, const struct block *b,
			float (*o)[3][BLK])
{
	unsigned mask = ctx->mask;
	struct shade_tmp s;
	float pp[3][BLK], noise[BLK], beta[BLK], g[3][BLK];
	int nn = b->n, grain = ctx->grain_strength > 0 ||
			       (ctx->sheen > 0 && !(ctx->scene.flags & RENDER_FLAG_MEAN_TEXTURE));
	int need_tex = grain || ctx->blemish_count > 0;
	int do_hl = (mask & RENDER_MASK(RENDER_HIGHLIGHT)) != 0;
	int do_blur = (mask & RENDER_MASK(RENDER_BLUR)) != 0, spec = do_hl || do_blur;
	int vstep = b->v_const ? 0 : 1;

	memset(o, 0, sizeof(float) * RENDER_COMPONENT_COUNT * 3 * BLK);
	for (int c = 0; c < 3; c++)
		for (int t = 0; t < nn; t++) {
			s.n[c][t] = b->p0[c][t];
			s.irr[c][t] = 0;
		}
	for (int t = 0; t < nn; t++) {
		noise[t] = 0;
		beta[t] = 0;
	}
	if (need_tex) {
		if (b->has_tex) {
			memcpy(pp, b->tex, sizeof(pp));
		} else {
			/* the point in the pearl's frame: x_pearl = Rᵀ x_world */
			for (int k = 0; k < 3; k++)
#pragma omp simd
				for (int t = 0; t < nn; t++)
					pp[k][t] = ctx->rot[0][k] * b->p0[0][t] +
						   ctx->rot[1][k] * b->p0[1][t] +
						   ctx->rot[2][k] * b->p0[2][t];
		}
		if (grain) {
			float fq = ctx->grain_freq, gs = ctx->grain_strength;

			for (int t = 0; t < nn; t++) {
				float q[3] = { pp[0][t] * fq, pp[1][t] * fq, pp[2][t] * fq }, gg[3];

				noise[t] = render_noise_eval(&ctx->grain, q, gg);
				g[0][t] = gg[0];
				g[1][t] = gg[1];
				g[2][t] = gg[2];
			}
			if (gs > 0) {
				/* bump: tilt the normal against the tangential noise gradient */
#pragma omp simd
				for (int t = 0; t < nn; t++) {
					float gc[3], gn, len, p0[3] = { b->p0[0][t], b->p0[1][t],
									b->p0[2][t] }, n[3];

					for (int k = 0; k < 3; k++)
						gc[k] = ctx->rot[k][0] * g[0][t] +
							ctx->rot[k][1] * g[1][t] +
							ctx->rot[k][2] * g[2][t];
					gn = gc[0] * p0[0] + gc[1] * p0[1] + gc[2] * p0[2];
					for (int k = 0; k < 3; k++)
						n[k] = p0[k] - gs * (gc[k] - gn * p0[k]);
					len = sqrtf(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
					for (int k = 0; k < 3; k++)
						s.n[k][t] = n[k] / len;
				}
			}
		}
		/* the spots on the surface point's direction; the sphere's point is its direction
		 * already (left as it is, bit for bit) */
		if (ctx->blemish_count > 0 && ctx->blemish_direction)
			for (int t = 0; t < nn; t++) {
				float s2 = pp[0][t] * pp[0][t] + pp[1][t] * pp[1][t] +
					   pp[2][t] * pp[2][t], il = 1 / sqrtf(s2);
				float p[3] = { pp[0][t] * il, pp[1][t] * il, pp[2][t] * il };

				beta[t] = blemish_coverage(ctx, p);
			}
		else if (ctx->blemish_count > 0)
			for (int t = 0; t < nn; t++) {
				float p[3] = { pp[0][t], pp[1][t], pp[2][t] };

				beta[t] = blemish_coverage(ctx, p);
			}
	}
	{
		const float(*g1c)[2] = (const float(*)[2])ctx->g1c;

#pragma omp simd
		for (int t = 0; t < nn; t++) {
			float nv = s.n[0][t] * b->v[0][t * vstep] + s.n[1][t] * b->v[1][t * vstep] +
				   s.n[2][t] * b->v[2][t * vstep], f;
			int i;

			s.nv[t] = nv;
			s.specw[t] = nv > 0 && spec ? 1.0f : 0.0f;
			f = cos_index(nv, &i);
			s.g1v[0][t] = g1c[i][0] + f * (g1c[i + 1][0] - g1c[i][0]);
			s.g1v[1][t] = g1c[i][1] + f * (g1c[i + 1][1] - g1c[i][1]);
		}
	}
	if (ctx->mc_lut) {
		/* the light loops do the highlight; mc_blur the blur */
		do_blur = 0;
		spec = do_hl;
	}
	for (int k = 0; k < ctx->light_count; k++) {
		if (b->v_const && ctx->light_kind[k] != RENDER_LIGHT_DISC) {
			if (do_hl && do_blur)
				light_const(ctx, b, &s, o, k, 1, 1, 1);
			else
				light_const(ctx, b, &s, o, k, spec, do_hl, do_blur);
		} else {
			light_general(ctx, b, &s, o, k, spec, do_hl, do_blur);
		}
	}
	if (ctx->mc_lut && (mask & RENDER_MASK(RENDER_BLUR)))
		mc_blur(ctx, b, &s, o);
	if (mask & RENDER_MASK(RENDER_DIFFUSE))
		for (int c = 0; c < 3; c++)
#pragma omp simd
			for (int t = 0; t < nn; t++)
				o[RENDER_DIFFUSE][c][t] = ctx->diffuse_rgb[c] * s.irr[c][t];
	if (mask & RENDER_MASK(RENDER_INTERFERENCE)) {
#pragma omp simd
		for (int t = 0; t < nn; t++) {
			int i;
			float f = cos_index(s.nv[t], &i);

			for (int c = 0; c < 3; c++) {
				float x = ctx->body[i][c] + f * (ctx->body[i + 1][c] - ctx->body[i][c]);

				o[RENDER_INTERFERENCE][c][t] = s.nv[t] > 0 ? 0.0f + 1.0f * x : 0.0f;
			}
		}
	}
	if (mask & RENDER_MASK(RENDER_MIRROR)) {
		/* Fresnel(θ_v) × L_env(r), r = 2 (n·v) n − v */
		if (ctx->env) {
			for (int t = 0; t < nn; t++) {
				float nv = s.nv[t], f, r[3], L[3];

				if (!(nv >= 0))
					continue;
				f = ctx->mirror_strength * lut_cos(ctx->fresnel, nv);
				for (int k = 0; k < 3; k++)
					r[k] = 2 * nv * s.n[k][t] - b->v[k][t * vstep];
				env_lookup(ctx->env, r, L);
				for (int c = 0; c < 3; c++)
					o[RENDER_MIRROR][c][t] = f * maxf(L[c], 0);
			}
		} else {
#pragma omp simd
			for (int t = 0; t < nn; t++) {
				float nv = s.nv[t], ry = 2 * nv * s.n[1][t] - b->v[1][t * vstep], f, fr;
				float tt = 0.5f * (ry + 1);
				int i;

				fr = cos_index(nv, &i);
				f = ctx->mirror_strength *
				    (ctx->fresnel[i] + fr * (ctx->fresnel[i + 1] - ctx->fresnel[i]));
				tt = tt < 0 ? 0 : tt > 1 ? 1 : tt;
				for (int c = 0; c < 3; c++)
					o[RENDER_MIRROR][c][t] =
						nv >= 0 ? f * (ctx->env_bottom[c] +
							       tt * (ctx->env_top[c] - ctx->env_bottom[c])) :
							  0.0f;
			}
		}
	}
	if (ctx->blemish_count > 0)
		for (int j = 0; j < RENDER_TEXTURE; j++)
			for (int c = 0; c < 3; c++)
#pragma omp simd
				for (int t = 0; t < nn; t++)
					o[j][c][t] = beta[t] > 0 ? o[j][c][t] * (1 - beta[t]) :
								   o[j][c][t];
	if (mask & RENDER_MASK(RENDER_TEXTURE)) {
#pragma omp simd
		for (int t = 0; t < nn; t++) {
			float keep = 1 - beta[t];
			float w = keep * ctx->sheen * (0.5f + 0.5f * noise[t]) +
				  beta[t] * ctx->blemish_grey;

			for (int c = 0; c < 3; c++)
				o[RENDER_TEXTURE][c][t] = w * s.irr[c][t];
		}
	}
}

void render_shade(const struct render_context *ctx, const double point[3], const double view[3],
		  double out[RENDER_COMPONENT_COUNT][3])
{
	struct block b;
	float o[RENDER_COMPONENT_COUNT][3][BLK];

	b.n = 1;
	b.has_tex = 0;
	b.v_const = 1;
	for (int k = 0; k < 3; k++) {
		b.p0[k][0] = (float)point[k];
		b.v[k][0] = (float)view[k];
		b.pos[k][0] = ctx->geom.a_mm * b.p0[k][0];
	}
	shade_block(ctx, &b, o);
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		for (int c = 0; c < 3; c++)
			out[j][c] = o[j][c][0];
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
	if (render_geometry_check(p))
		return -EINVAL;
	if (s->camera.width < 1 || s->camera.height < 1 || s->camera.width > IMAGE_MAX_SIZE ||
	    s->camera.height > IMAGE_MAX_SIZE || !(s->camera.fill > 0 && s->camera.fill <= 1))
		return -EINVAL;
	if (s->camera.kind == RENDER_CAMERA_PINHOLE) {
		const struct render_camera *c = &s->camera;

		if (!(isfinite(c->focal_length_mm) && c->focal_length_mm > 0) ||
		    !(isfinite(c->sensor_width_mm) && c->sensor_width_mm > 0))
			return -EINVAL;
		for (int k = 0; k < 3; k++)
			if (!isfinite(c->position_mm[k]) || !isfinite(c->target_mm[k]) ||
			    !isfinite(c->up[k]))
				return -EINVAL;
		if (!(fabs(c->principal_offset_px[0]) <= IMAGE_MAX_SIZE) ||
		    !(fabs(c->principal_offset_px[1]) <= IMAGE_MAX_SIZE))
			return -EINVAL;
	} else if (s->camera.kind != RENDER_CAMERA_ORTHOGRAPHIC) {
		return -EINVAL;
	}
	if (s->light_count < 0 || s->light_count > RENDER_MAX_LIGHTS)
		return -EINVAL;
	for (int k = 0; k < s->light_count; k++) {
		const struct render_light *l = &s->lights[k];

		if (!finite_nonneg(l->power) || !isfinite(l->az_deg) || !isfinite(l->el_deg))
			return -EINVAL;
		if (l->kind == RENDER_LIGHT_DISC) {
			if (!finite_nonneg(l->radius_mm))
				return -EINVAL;
			for (int c = 0; c < 3; c++)
				if (!isfinite(l->position_mm[c]))
					return -EINVAL;
		} else if (l->kind != RENDER_LIGHT_DISTANT) {
			return -EINVAL;
		}
	}
	if (s->surroundings.kind == RENDER_SURROUNDINGS_IMAGE) {
		const struct image *img = s->surroundings.image;

		if (!img || !img->pixels || img->channels != 3 || img->width < 1 ||
		    img->height < 1)
			return -EINVAL;
	} else if (s->surroundings.kind != RENDER_SURROUNDINGS_UNIFORM &&
		   s->surroundings.kind != RENDER_SURROUNDINGS_GRADIENT) {
		return -EINVAL;
	}
	for (int c = 0; c < 3; c++)
		if (!finite_nonneg(s->surroundings.top_rgb[c]) ||
		    !finite_nonneg(s->surroundings.bottom_rgb[c]))
			return -EINVAL;
	if (s->blur.model == RENDER_BLUR_MONTE_CARLO_TABLE) {
		const struct subsurface_mc_table *mt = s->blur.mc_table;

		if (!mt) /* as before the model existed: callers probe with a NULL table */
			return -EOPNOTSUPP;
		if (!mt->brdf || subsurface_mc_params_validate(&mt->params) ||
		    !(M_SQRT2 * mt->params.sigma >= 0.005))
			return -EINVAL;
	} else if (s->blur.model != RENDER_BLUR_LAYERED || s->blur.layers < 1 ||
	    s->blur.layers > MAX_BLUR_LAYERS || !finite_nonneg(s->blur.growth) ||
	    !(isfinite(s->blur.decay) && s->blur.decay > 0) || !finite_nonneg(s->blur.strength))
		return -EINVAL;
	if (s->mask & ~RENDER_MASK_ALL)
		return -EINVAL;
	if (s->flags & ~(RENDER_FLAG_HARD_EDGE | RENDER_FLAG_UNTINTED_HIGHLIGHT |
			 RENDER_FLAG_MEAN_TEXTURE))
		return -EINVAL;
	return 0;
}

/* lut[j] += w × values[j] (render_colours.h's resampled, clamped tables). */
static void add_to_lut(const double (*values)[3], double w, float (*lut)[3])
{
	for (int j = 0; j < COS_LUT_N; j++)
		for (int k = 0; k < 3; k++)
			lut[j][k] += (float)(w * values[j][k]);
}

/* Light k's direction, power and colours (its LUTs), the colours from the scene's cache
 * when it has one (else computed into scratch). */
static int prepare_light(struct render_context *ctx, int k, struct render_light_colours *scratch)
{
	const struct render_light *light = &ctx->scene.lights[k];
	const struct nacre_tables *t = ctx->scene.pearl.tables;
	const struct render_light_colours *lc;
	double el = light->el_deg * M_PI / 180.0;
	double az = light->az_deg * M_PI / 180.0, lc_dir[3], body_power = light->power;
	int err = render_light_colours_get(ctx->scene.colour_cache, &light->spectrum, t,
					   (ctx->scene.flags & RENDER_FLAG_UNTINTED_HIGHLIGHT) != 0,
					   scratch, &lc);

	if (err)
		return err;
	ctx->light_kind[k] = light->kind;
	lc_dir[0] = sin(el) * cos(az);
	lc_dir[1] = sin(el) * sin(az);
	lc_dir[2] = cos(el);
	/* camera frame → world: the identity for the orthographic camera */
	for (int c = 0; c < 3; c++)
		ctx->l[k][c] = (float)(lc_dir[0] * ctx->cam_right[c] + lc_dir[1] * ctx->cam_up[c] +
				       lc_dir[2] * ctx->cam_back[c]);
	if (light->kind == RENDER_LIGHT_DISC) {
		double d2 = 0;

		for (int c = 0; c < 3; c++) {
			double dc = light->position_mm[c] - ctx->scene.pearl.position_mm[c];

			ctx->lrel[k][c] = (float)dc;
			d2 += dc * dc;
		}
		ctx->disc_r2[k] = (float)(light->radius_mm * light->radius_mm);
		/* the luminous body sees the irradiance at the centre, P / d_centre² */
		body_power = light->power / d2;
	}
	ctx->power[k] = (float)light->power;
	for (int c = 0; c < 3; c++)
		ctx->prgb[k][c] = (float)(light->power * (lc->white[c] > 0 ? lc->white[c] : 0));
	add_to_lut(lc->body, body_power * ctx->scene.pearl.interference_strength / M_PI,
		   ctx->body);
	add_to_lut(lc->body, body_power * ctx->scene.pearl.interference_strength / M_PI,
		   (float (*)[3])(ctx->body_light + (size_t)k * COS_LUT_N * 3));
	add_to_lut(lc->highlight, 1.0, (float (*)[3])(ctx->hl_tint + (size_t)k * COS_LUT_N * 3));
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

/* D cos⁴δ at s = tan δ (D = this × (1 + s²)²): the tables hold it, so that a lobe widened
 * by k is k⁻² T(s/k) (1 + s²)². */
static double beckmann_d_tan(double s, double m)
{
	return exp(-s * s / (m * m)) / (M_PI * m * m);
}

static int prepare_lobes(struct render_context *ctx)
{
	const struct render_scene *s = &ctx->scene;
	double m = s->pearl.roughness_m, w[MAX_BLUR_LAYERS], mi[MAX_BLUR_LAYERS], wsum = 0;
	double tint[MAX_BLUR_LAYERS][3];
	struct render_blur blur = s->blur;
	int nl, err;

	if (blur.model == RENDER_BLUR_MONTE_CARLO_TABLE) {
		/* unused by the pixels; a valid one-lobe table keeps the code paths uniform */
		blur.layers = 1;
		blur.growth = 0;
		blur.decay = 1;
		blur.strength = 0;
	}
	nl = blur.layers;
	if (nl < 1 || nl > MAX_BLUR_LAYERS)
		return -EINVAL; /* validate's */

	err = lobe_init(&ctx->d_hl, m, m, 1);
	if (err)
		return err;
	for (int i = 0; i < ctx->d_hl.count - 1; i++)
		ctx->d_hl.v[i] = (float)beckmann_d_tan(i / ctx->d_hl.inv_step, m);

	/* w_i ∝ decay^i, Σ w_i = strength; m_i = m (1 + growth i) */
	for (int i = 0; i < nl; i++) {
		w[i] = pow(blur.decay, i + 1);
		wsum += w[i];
		mi[i] = m * (1 + blur.growth * (i + 1));
	}
	err = lobe_init(&ctx->d_blur, mi[0], mi[nl - 1], 3);
	if (err)
		return err;
	for (int i = 0; i < nl; i++)
		for (int c = 0; c < 3; c++) /* tint_i = albedo^(i/N) */
			tint[i][c] = pow(s->pearl.body_rgb[c], (double)(i + 1) / nl);
	for (int j = 0; j < ctx->d_blur.count - 1; j++) {
		double tan_d = j / ctx->d_blur.inv_step;

		for (int i = 0; i < nl; i++) {
			double d = blur.strength * w[i] / wsum * beckmann_d_tan(tan_d, mi[i]);

			for (int c = 0; c < 3; c++)
				ctx->d_blur.v[3 * j + c] += (float)(d * tint[i][c]);
		}
	}
	ctx->widen_hl = (float)(1 / (8 * m * m));
	ctx->widen_blur = (float)(1 / (8 * mi[0] * mi[0]));
	for (int j = 0; j < COS_LUT_N; j++) {
		double c = (double)j / (COS_LUT_N - 1);

		ctx->g1c[2 * j] = (float)g1_over_cos(c, m);
		ctx->g1c[2 * j + 1] = (float)g1_over_cos(c, mi[nl - 1]);
	}
	return 0;
}

int render_mc_subsurface_brdf(const struct subsurface_mc_table *t, int sub, double *out)
{
	const struct subsurface_mc_params *p = &t->params;
	double m = M_SQRT2 * p->sigma, n2 = p->nacre.aragonite_index;
	double dth = 90.0 / p->theta_out_bins * M_PI / 180, dph = M_PI / p->phi_out_bins;

	if (!t->brdf || sub < 1 || !(m >= 0.005))
		return -EINVAL;
	for (int a = 0; a < p->theta_in_count; a++) {
		double ti = p->theta_in_deg[a] * M_PI / 180, ci = cos(ti);
		double l[3] = { -sin(ti), 0, ci }, g1l = render_beckmann_g1(ci, m);

		for (int j = 0; j < p->theta_out_bins; j++)
			for (int k = 0; k < p->phi_out_bins; k++) {
				double num = 0, den = 0;
				int cell = subsurface_mc_cell(p, a, j, k);

				/* the bin's cosine-weighted mean of the single-interface BRDF
				 * F D G1(l) / (4 cos θ_l cos θ_v) (VISIBLE facets, subsurface_mc.h) */
				for (int u = 0; u < sub; u++)
					for (int q = 0; q < sub; q++) {
						double th = (j + (u + 0.5) / sub) * dth;
						double ph = (k + (q + 0.5) / sub) * dph;
						double v[3] = { sin(th) * cos(ph), sin(th) * sin(ph), cos(th) };
						double h[3], hl, ch, lh, rs, rp, f, wgt = cos(th) * sin(th);

						for (int c = 0; c < 3; c++)
							h[c] = l[c] + v[c];
						hl = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
						f = 0;
						if (hl > 1e-12 && v[2] > 1e-9) {
							ch = h[2] / hl;
							lh = (l[0] * h[0] + l[1] * h[1] + l[2] * h[2]) / hl;
							subsurface_mc_fresnel(1.0, n2, lh, &rs, &rp);
							f = 0.5 * (rs + rp) * render_beckmann_d(ch, m) * g1l /
							    (4 * ci * v[2]);
						}
						num += wgt * f;
						den += wgt;
					}
				out[cell] = t->brdf[cell] - (den > 0 ? num / den : 0);
				if (!(out[cell] > 0))
					out[cell] = 0;
			}
	}
	return 0;
}

/* Row a of the table at (θ_out, φ) in degrees, bilinear between bin centres (clamped). */
static double mc_row_at(const struct subsurface_mc_params *p, const double *f, int a,
			double th_deg, double ph_deg)
{
	double pj = th_deg * p->theta_out_bins / 90.0 - 0.5, pk = ph_deg * p->phi_out_bins / 180.0 - 0.5;
	int j, k, j1, k1;
	double fj, fk;

	pj = fmin(fmax(pj, 0), p->theta_out_bins - 1);
	pk = fmin(fmax(pk, 0), p->phi_out_bins - 1);
	j = (int)pj;
	k = (int)pk;
	j1 = j + 1 < p->theta_out_bins ? j + 1 : j;
	k1 = k + 1 < p->phi_out_bins ? k + 1 : k;
	fj = pj - j;
	fk = pk - k;
	return (1 - fj) * ((1 - fk) * f[subsurface_mc_cell(p, a, j, k)] +
			   fk * f[subsurface_mc_cell(p, a, j, k1)]) +
	       fj * ((1 - fk) * f[subsurface_mc_cell(p, a, j1, k)] +
		     fk * f[subsurface_mc_cell(p, a, j1, k1)]);
}

/* The Monte Carlo blur LUT over (θ_l, θ_v, φ). Between two θ_in rows the table is
 * interpolated at the same offset from each row's mirror direction (θ_out − θ_in), so a lobe
 * centred on the mirror stays one lobe rather than two; beyond the rows it is clamped. */
static int prepare_mc(struct render_context *ctx)
{
	const struct subsurface_mc_table *t = ctx->scene.blur.mc_table;
	const struct subsurface_mc_params *p = &t->params;
	size_t cells = (size_t)p->theta_in_count * p->theta_out_bins * p->phi_out_bins;
	double *f = malloc(sizeof(double) * cells);
	int order[SUBSURFACE_MC_MAX_THETA_IN], na = p->theta_in_count, err;

	ctx->mc_lut = calloc((size_t)MC_NL * MC_NV * MC_NP, sizeof(float));
	if (!f || !ctx->mc_lut) {
		free(f);
		return -ENOMEM;
	}
	err = render_mc_subsurface_brdf(t, MC_SUB, f);
	if (err) {
		free(f);
		return err;
	}
	/* rows by increasing θ_in */
	for (int a = 0; a < na; a++)
		order[a] = a;
	for (int a = 1; a < na; a++)
		for (int b = a; b > 0 && p->theta_in_deg[order[b]] < p->theta_in_deg[order[b - 1]]; b--) {
			int x = order[b];

			order[b] = order[b - 1];
			order[b - 1] = x;
		}
	for (int il = 0; il < MC_NL; il++) {
		double tl = 90.0 * il / (MC_NL - 1), tt = 0;
		int a0 = 0, a1 = 0;

		while (a1 < na - 1 && p->theta_in_deg[order[a1]] < tl)
			a1++;
		a0 = a1 > 0 && p->theta_in_deg[order[a1]] > tl ? a1 - 1 : a1;
		if (a1 != a0)
			tt = (tl - p->theta_in_deg[order[a0]]) /
			     (p->theta_in_deg[order[a1]] - p->theta_in_deg[order[a0]]);
		for (int iv = 0; iv < MC_NV; iv++) {
			double tv = 90.0 * iv / (MC_NV - 1);

			for (int ip = 0; ip < MC_NP; ip++) {
				double ph = 180.0 * ip / (MC_NP - 1);
				double x0 = mc_row_at(p, f, order[a0], tv - tl + p->theta_in_deg[order[a0]], ph);
				double x1 = mc_row_at(p, f, order[a1], tv - tl + p->theta_in_deg[order[a1]], ph);

				ctx->mc_lut[((size_t)il * MC_NV + iv) * MC_NP + ip] =
					(float)((1 - tt) * x0 + tt * x1);
			}
		}
	}
	for (int c = 0; c < 3; c++)
		ctx->mc_tint[c] = (float)sqrt(ctx->scene.pearl.body_rgb[c]);
	free(f);
	return 0;
}

/* Order of spot centres (x, y, z) by z. */
static int compare_z(const void *a, const void *b)
{
	float za = ((const float *)a)[2], zb = ((const float *)b)[2];

	return (za > zb) - (za < zb);
}

/* The next spot centre: uniform on the unit sphere, z uniform in [−1, 1], φ uniform. */
static void blemish_next(struct rng *rng, double c[3])
{
	double z = 2 * rng_uniform(rng) - 1, phi = 2 * M_PI * rng_uniform(rng);
	double rho = sqrt(fmax(0, 1 - z * z));

	c[0] = rho * cos(phi);
	c[1] = rho * sin(phi);
	c[2] = z;
}

int render_blemish_count(const struct render_pearl *p)
{
	double n = p->blemish_density_per_mm2 * M_PI * p->diameter_mm * p->diameter_mm;

	if (!(isfinite(n) && n >= 0 && n <= MAX_BLEMISHES))
		return -EINVAL;
	return (int)lround(n);
}

int render_blemish_centres(const struct render_pearl *p, int max, double (*centres)[3])
{
	int n = render_blemish_count(p);
	struct rng rng;

	if (n < 0 || max < 0 || (max > 0 && !centres))
		return -EINVAL;
	rng_stream(&rng, p->seed, 1);
	for (int i = 0; i < n && i < max; i++)
		blemish_next(&rng, centres[i]);
	return n;
}

static void prepare_texture(struct render_context *ctx)
{
	const struct render_pearl *p = &ctx->scene.pearl;
	double r_mm = p->diameter_mm / 2, alpha = p->blemish_radius_mm / r_mm, chord;
	struct rng rng;

	/* the mean texture: no bump, and no noise (shade_block), so the sheen is its mean */
	ctx->grain_strength = ctx->scene.flags & RENDER_FLAG_MEAN_TEXTURE ? 0.0f :
			      (float)p->grain_strength;
	ctx->grain_freq = (float)(r_mm / p->grain_size_mm);
	ctx->sheen = (float)(p->grain_sheen / M_PI);
	/* grain lattice from stream 2 of the seed */
	render_noise_init(&ctx->grain, p->seed, 2);
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			ctx->rot[i][j] = (float)p->orientation[i][j];
	rng_stream(&rng, p->seed, 1);
	for (int i = 0; i < ctx->blemish_count; i++) {
		double c[3];

		blemish_next(&rng, c);
		for (int k = 0; k < 3; k++)
			ctx->blemish[3 * i + k] = (float)c[k];
	}
	qsort(ctx->blemish, (size_t)ctx->blemish_count, 3 * sizeof(float), compare_z);
	chord = alpha >= M_PI ? 2 : 2 * sin(alpha / 2);
	ctx->blemish_chord2 = (float)(chord * chord);
	/* widened past any rounding of t = |p − c|²/chord² at the band's edge: the spots left
	 * out have t > 1 */
	ctx->blemish_chord = (float)(chord * 1.001 + 1e-6);
	ctx->blemish_grey = (float)(p->blemish_albedo / M_PI);
	ctx->blemish_direction = ctx->geom.shape != RENDER_SHAPE_SPHERE;
}

static void normalize3(double v[3])
{
	double len = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);

	for (int k = 0; k < 3; k++)
		v[k] /= len;
}

static void cross3(const double a[3], const double b[3], double c[3])
{
	c[0] = a[1] * b[2] - a[2] * b[1];
	c[1] = a[2] * b[0] - a[0] * b[2];
	c[2] = a[0] * b[1] - a[1] * b[0];
}

/* The camera's framing and basis; the lights outside the pearl. 0 or -EINVAL. */
static int prepare_camera(struct render_context *ctx)
{
	const struct render_scene *s = &ctx->scene;
	const struct render_camera *cam = &s->camera;
	double rmax = ctx->geom.r_max_mm, half_px;

	for (int k = 0; k < 3; k++)
		ctx->pos_mm[k] = (float)s->pearl.position_mm[k];
	for (int k = 0; k < s->light_count; k++) {
		double d2 = 0;

		if (s->lights[k].kind != RENDER_LIGHT_DISC)
			continue;
		for (int c = 0; c < 3; c++)
			d2 += pow(s->lights[k].position_mm[c] - s->pearl.position_mm[c], 2);
		if (!(sqrt(d2) > rmax * 1.001))
			return -EINVAL;
	}
	if (cam->kind == RENDER_CAMERA_ORTHOGRAPHIC) {
		/* the bounding diameter spans fill × min(width, height) pixels */
		half_px = 0.5 * cam->fill * (cam->width < cam->height ? cam->width : cam->height);
		ctx->mm_per_px = (float)(rmax / half_px);
		ctx->radius_px = (float)(ctx->geom.a_mm / ctx->mm_per_px);
		ctx->cx_px = (float)(0.5 * cam->width + s->pearl.position_mm[0] / ctx->mm_per_px);
		ctx->cy_px = (float)(0.5 * cam->height - s->pearl.position_mm[1] / ctx->mm_per_px);
		ctx->margin_mm = 0.75f * ctx->mm_per_px;
		for (int k = 0; k < 3; k++) {
			ctx->cam_right[k] = k == 0;
			ctx->cam_up[k] = k == 1;
			ctx->cam_back[k] = k == 2;
		}
	} else {
		double back[3], right[3], up[3], w[3], dist;

		for (int k = 0; k < 3; k++) {
			back[k] = cam->position_mm[k] - cam->target_mm[k];
			w[k] = cam->position_mm[k] - s->pearl.position_mm[k];
		}
		dist = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
		if (!(sqrt(back[0] * back[0] + back[1] * back[1] + back[2] * back[2]) > 0) ||
		    !(dist > rmax * 1.001))
			return -EINVAL;
		normalize3(back);
		cross3(cam->up, back, right);
		if (!(sqrt(right[0] * right[0] + right[1] * right[1] + right[2] * right[2]) > 1e-9))
			return -EINVAL;
		normalize3(right);
		cross3(back, right, up);
		ctx->pitch_mm = (float)(cam->sensor_width_mm / cam->width);
		ctx->pp_px[0] = (float)(0.5 * cam->width + cam->principal_offset_px[0]);
		ctx->pp_px[1] = (float)(0.5 * cam->height + cam->principal_offset_px[1]);
		ctx->focal_mm = (float)cam->focal_length_mm;
		for (int k = 0; k < 3; k++) {
			ctx->cam_back[k] = (float)back[k];
			ctx->cam_right[k] = (float)right[k];
			ctx->cam_up[k] = (float)up[k];
			ctx->cam_w[k] = (float)w[k];
		}
		/* a pixel's half diagonal at the far side of the pearl, doubled for the longer
		 * off-axis rays */
		ctx->margin_mm = (float)(2 * 0.75 * ctx->pitch_mm * (dist + rmax) /
					 cam->focal_length_mm);
	}
	return 0;
}

int render_prepare(const struct render_scene *scene, struct render_context **out)
{
	struct render_context *ctx;
	struct render_light_colours *scratch = NULL;
	double d;
	int err = validate(scene);

	*out = NULL;
	if (err)
		return err;
	ctx = calloc(1, sizeof(*ctx));
	if (!ctx)
		return -ENOMEM;
	ctx->scene = *scene;
	ctx->mask = scene->mask;
	d = scene->pearl.diameter_mm;
	render_geometry_init(&ctx->geom, &scene->pearl);
	err = prepare_camera(ctx);
	if (err) {
		free(ctx);
		return err;
	}
	ctx->light_count = scene->light_count;
	ctx->blemish_count = (int)lround(scene->pearl.blemish_density_per_mm2 * M_PI * d * d);
	if (scene->flags & RENDER_FLAG_MEAN_TEXTURE)
		ctx->blemish_count = 0;
	ctx->hl_tint = calloc((size_t)(scene->light_count ? scene->light_count : 1) * COS_LUT_N * 3,
			      sizeof(float));
	ctx->blemish = calloc((size_t)(ctx->blemish_count ? ctx->blemish_count : 1) * 3,
			      sizeof(float));
	ctx->body_light = calloc((size_t)(scene->light_count ? scene->light_count : 1) *
				 COS_LUT_N * 3, sizeof(float));
	if (!scene->colour_cache && scene->light_count > 0)
		scratch = malloc(sizeof(*scratch));
	if (!ctx->hl_tint || !ctx->blemish || !ctx->body_light ||
	    (!scene->colour_cache && scene->light_count > 0 && !scratch)) {
		err = -ENOMEM;
		goto fail;
	}
	for (int k = 0; k < scene->light_count; k++) {
		err = prepare_light(ctx, k, scratch);
		if (err)
			goto fail;
	}
	/* the lobes for the highlight and blur alone (render_context_respecular makes a
	 * context's that has none) */
	if (scene->mask & (RENDER_MASK(RENDER_HIGHLIGHT) | RENDER_MASK(RENDER_BLUR))) {
		err = prepare_lobes(ctx);
		if (err)
			goto fail;
	}
	if (scene->blur.model == RENDER_BLUR_MONTE_CARLO_TABLE) {
		err = prepare_mc(ctx);
		if (err)
			goto fail;
	}
	ctx->hard_edge = (scene->flags & RENDER_FLAG_HARD_EDGE) != 0;
	render_fresnel_lut_get(scene->colour_cache, scene->pearl.tables->nacre.aragonite_index,
			       ctx->fresnel);
	if (scene->surroundings.kind == RENDER_SURROUNDINGS_IMAGE)
		ctx->env = scene->surroundings.image;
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
	free(scratch);
	*out = ctx;
	return 0;
fail:
	free(scratch);
	render_context_free(ctx);
	return err;
}

int render_context_respecular(struct render_context *ctx, const struct render_scene *scene)
{
	int err = validate(scene);

	if (err)
		return err;
	if (ctx->mc_lut || scene->blur.model != RENDER_BLUR_LAYERED)
		return -EOPNOTSUPP;
	ctx->scene.pearl.roughness_m = scene->pearl.roughness_m;
	memcpy(ctx->scene.pearl.body_rgb, scene->pearl.body_rgb, sizeof(scene->pearl.body_rgb));
	ctx->scene.blur = scene->blur;
	ctx->scene.mask = ctx->mask = scene->mask;
	free(ctx->d_hl.v);
	free(ctx->d_blur.v);
	memset(&ctx->d_hl, 0, sizeof(ctx->d_hl));
	memset(&ctx->d_blur, 0, sizeof(ctx->d_blur));
	for (int c = 0; c < 3; c++)
		ctx->diffuse_rgb[c] = (float)(ctx->scene.pearl.diffuse_strength *
					      ctx->scene.pearl.body_rgb[c] / M_PI);
	return prepare_lobes(ctx);
}

void render_context_free(struct render_context *ctx)
{
	if (!ctx)
		return;
	free(ctx->hl_tint);
	free(ctx->blemish);
	free(ctx->body_light);
	free(ctx->d_hl.v);
	free(ctx->d_blur.v);
	free(ctx->mc_lut);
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

int render_output_init_composite(struct render_output *out, const struct render_scene *scene)
{
	memset(out, 0, sizeof(*out));
	return image_init(&out->composite, scene->camera.width, scene->camera.height, 4);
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

/* The output planes of one render. */
struct frame {
	float *comp[RENDER_COMPONENT_COUNT]; /* NULL: not stored */
	float *composite;
	unsigned summed;                     /* RENDER_MASK bits of the components computed */
	int width;
};

/* Store one pixel that was not shaded: colour 0, coverage cov. */
static inline void store_zero(const struct frame *f, size_t i, float cov)
{
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		if (f->comp[j])
			for (int c = 0; c < 3; c++)
				f->comp[j][3 * i + c] = 0;
	if (f->composite) {
		f->composite[4 * i] = 0;
		f->composite[4 * i + 1] = 0;
		f->composite[4 * i + 2] = 0;
		f->composite[4 * i + 3] = cov;
	}
}

/* Store a shaded block of row y at columns xs[t] (or x0 + t when xs is NULL): every
 * component, and the composite (the sum, 0 where the coverage is 0). */
static void store_block(const struct frame *f, int y, int x0, const int *xs, int nn,
			float (*o)[3][BLK], const float *cov)
{
	for (int t = 0; t < nn; t++) {
		size_t i = (size_t)y * f->width + (xs ? xs[t] : x0 + t);
		float sum[3] = { 0, 0, 0 };

		if (!(cov[t] > 0)) {
			store_zero(f, i, cov[t]);
			continue;
		}
		for (int j = 0; j < RENDER_COMPONENT_COUNT; j++) {
			if (!(f->summed & RENDER_MASK(j)))
				continue;
			for (int c = 0; c < 3; c++)
				sum[c] += o[j][c][t];
			if (f->comp[j])
				for (int c = 0; c < 3; c++)
					f->comp[j][3 * i + c] = o[j][c][t];
		}
		if (f->composite) {
			f->composite[4 * i] = sum[0];
			f->composite[4 * i + 1] = sum[1];
			f->composite[4 * i + 2] = sum[2];
			f->composite[4 * i + 3] = cov[t];
		}
	}
}

/* Zero pixels [x0, x1) of row y. */
static void clear_span(const struct frame *f, int y, int x0, int x1)
{
	size_t i = (size_t)y * f->width + x0, n;

	if (x1 <= x0)
		return;
	n = (size_t)(x1 - x0);
	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		if (f->comp[j])
			memset(f->comp[j] + 3 * i, 0, sizeof(float) * 3 * n);
	if (f->composite)
		memset(f->composite + 4 * i, 0, sizeof(float) * 4 * n);
}

/* Orthographic sphere: exact coverage from the signed distance to the outline, in pixels,
 * and shading at the nearest point inside the disc. */
static void row_ortho_sphere(const struct render_context *ctx, const struct frame *f, int y)
{
	float radius = ctx->radius_px, py = ctx->cy_px - (y + 0.5f), a = ctx->geom.a_mm;
	float reach = radius + 0.5f, half, cx = ctx->cx_px;
	int x0, x1, w = f->width, hard = ctx->hard_edge;

	if (fabsf(py) >= reach) {
		clear_span(f, y, 0, w);
		return;
	}
	/* the pixels whose centre is within radius + 0.5 of the centre, and one more */
	half = sqrtf(reach * reach - py * py);
	x0 = (int)floorf(ctx->cx_px - half - 0.5f) - 1;
	x1 = (int)ceilf(ctx->cx_px + half - 0.5f) + 2;
	x0 = x0 < 0 ? 0 : x0 > w ? w : x0;
	x1 = x1 < x0 ? x0 : x1 > w ? w : x1;
	clear_span(f, y, 0, x0);
	clear_span(f, y, x1, w);
	for (int xb = x0; xb < x1; xb += BLK) {
		struct block b;
		float cov[BLK], o[RENDER_COMPONENT_COUNT][3][BLK];
		int nn = x1 - xb < BLK ? x1 - xb : BLK;

		b.n = nn;
		b.has_tex = 0;
		b.v_const = 1;
		b.v[0][0] = 0;
		b.v[1][0] = 0;
		b.v[2][0] = 1;
#pragma omp simd
		for (int t = 0; t < nn; t++) {
			float px = ((xb + t) + 0.5f) - cx;
			float r = sqrtf(px * px + py * py);
			float u = px / radius, v = py / radius, rho2 = u * u + v * v;

			cov[t] = hard ? (r <= radius ? 1.0f : 0.0f) :
				 minf(maxf(0.5f + (radius - r), 0), 1);
			if (rho2 > 1) {
				float sc = 1 / sqrtf(rho2);

				u *= sc;
				v *= sc;
				rho2 = 1;
			}
			b.p0[0][t] = u;
			b.p0[1][t] = v;
			b.p0[2][t] = sqrtf(maxf(1 - rho2, 0));
			b.pos[0][t] = a * b.p0[0][t];
			b.pos[1][t] = a * b.p0[1][t];
			b.pos[2][t] = a * b.p0[2][t];
		}
		shade_block(ctx, &b, o);
		store_block(f, y, xb, NULL, nn, o, cov);
	}
}

/* The ray through image point (fx, fy) (pixel units, top-left origin): q the point closest to
 * the pearl's centre (relative to it), d the unit direction. 0 when the pearl is behind. */
static inline int ray_ortho(const struct render_context *ctx, float fx, float fy, float q[3],
			    float d[3])
{
	q[0] = (fx - 0.5f * ctx->scene.camera.width) * ctx->mm_per_px - ctx->pos_mm[0];
	q[1] = (0.5f * ctx->scene.camera.height - fy) * ctx->mm_per_px - ctx->pos_mm[1];
	q[2] = 0;
	d[0] = 0;
	d[1] = 0;
	d[2] = -1;
	return 1;
}

/* The pinhole's ray direction at pixel point (fx, fy), not normalised. */
static inline void pinhole_direction(const struct render_context *ctx, float fx, float fy,
				     float d[3])
{
	float xs = (fx - ctx->pp_px[0]) * ctx->pitch_mm;
	float ys = (ctx->pp_px[1] - fy) * ctx->pitch_mm;

	for (int k = 0; k < 3; k++)
		d[k] = xs * ctx->cam_right[k] + ys * ctx->cam_up[k] - ctx->focal_mm * ctx->cam_back[k];
}

static inline int ray_pinhole(const struct render_context *ctx, float fx, float fy, float q[3],
			      float d[3])
{
	float len, c[3], tc;
	const float *w = ctx->cam_w;

	pinhole_direction(ctx, fx, fy, d);
	len = sqrtf(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
	for (int k = 0; k < 3; k++)
		d[k] /= len;
	tc = -(w[0] * d[0] + w[1] * d[1] + w[2] * d[2]);
	if (!(tc > 0))
		return 0;
	/* q = w + t_c d = d × (w × d), without the cancellation of a far camera */
	c[0] = w[1] * d[2] - w[2] * d[1];
	c[1] = w[2] * d[0] - w[0] * d[2];
	c[2] = w[0] * d[1] - w[1] * d[0];
	q[0] = d[1] * c[2] - d[2] * c[1];
	q[1] = d[2] * c[0] - d[0] * c[2];
	q[2] = d[0] * c[1] - d[1] * c[0];
	return 1;
}

/* The share of the unit pixel square on the inner side of a straight edge through its centre
 * offset s along the edge's outward unit normal (nx, ny) (the centre inside for s > 0): 0
 * below −(a + b)/2 and 1 above, a = |nx|, b = |ny|, between them the area of a corner's
 * triangle, t² / (2ab) at t = s + (a + b)/2 from the corner, then a strip growing 1 / max(a, b)
 * per unit of t. Continuous in s and the normal. */
static float square_inside(float s, float nx, float ny)
{
	float a = fabsf(nx), b = fabsf(ny), lo = a < b ? a : b, hi = a < b ? b : a;
	float t = s + 0.5f * (a + b);

	if (t <= 0)
		return 0;
	if (t >= a + b)
		return 1;
	if (lo < 1e-6f)
		return minf(maxf(s + 0.5f, 0), 1);
	if (t <= lo)
		return t * t / (2 * a * b);
	if (t <= hi)
		return (t - 0.5f * lo) / hi;
	return 1 - (a + b - t) * (a + b - t) / (2 * a * b);
}

static inline int ray_at(const struct render_context *ctx, int pinhole, float fx, float fy,
			 float q[3], float d[3])
{
	return pinhole ? ray_pinhole(ctx, fx, fy, q, d) : ray_ortho(ctx, fx, fy, q, d);
}

static inline int covered_at(const struct render_context *ctx, int pinhole, float fx, float fy)
{
	float q[3], d[3];

	return ray_at(ctx, pinhole, fx, fy, q, d) && render_geometry_covers(&ctx->geom, q, d);
}

/* Where the outline crosses the segment of pixel points from in (covered) to out (not), as a
 * share t of it: in closed form for the spheroids (render_geometry_outline_crossing; the
 * pinhole's rays share the eye and their direction is linear in the pixel point, the
 * orthographic's share the direction and their point is linear). 1 and *t, or 0. */
static int outline_crossing(const struct render_context *ctx, int pinhole, const float in[2],
			    const float out[2], double *t)
{
	double o0[3], o1[3] = { 0, 0, 0 }, d0[3], d1[3] = { 0, 0, 0 };

	if (pinhole) {
		float a[3], b[3];

		pinhole_direction(ctx, in[0], in[1], a);
		pinhole_direction(ctx, out[0], out[1], b);
		for (int k = 0; k < 3; k++) {
			o0[k] = ctx->cam_w[k];
			d0[k] = a[k];
			d1[k] = (double)b[k] - a[k];
		}
	} else {
		float q0[3], q1[3], d[3];

		ray_ortho(ctx, in[0], in[1], q0, d);
		ray_ortho(ctx, out[0], out[1], q1, d);
		for (int k = 0; k < 3; k++) {
			o0[k] = q0[k];
			o1[k] = (double)q1[k] - q0[k];
			d0[k] = d[k];
		}
	}
	return render_geometry_outline_crossing(&ctx->geom, o0, o1, d0, d1, t);
}

/* The coverage of pixel (x, y) in the band where the outline may cross it, *have whether the
 * centre ray hit (then *hit and v are its). Where the pixel's four corners and centre agree the
 * outline does not cross it (a convex outline's sagitta over a pixel is 1/(8R) px at a radius
 * of R px): 0 or 1. Else the outline is found between a covered and an uncovered one of those
 * points (in closed form on a spheroid, outline_crossing, else by EDGE_BISECTIONS bisections),
 * its normal there is the surface's seen across the view (the plane through the eye tangent
 * to the surface at the silhouette has the normal N, so the outline's image normal is
 * (N·right, −N·up) in pixels), and the coverage is the pixel's share inside that straight
 * edge (square_inside): continuous as the outline moves, which a count of covered sub-rays is
 * not (steps of 1/16 that an outline search sees as χ² steps). An uncovered centre takes the
 * shading of the inner end of the bracket, the bisection's last or EDGE_BISECTION_END of the
 * segment inside the closed form's crossing. */
static float edge_coverage(const struct render_context *ctx, int x, int y, int pinhole,
			   int *have, struct render_hit *hit, float v[3])
{
	const float corner[4][2] = { { 0, 0 }, { 1, 0 }, { 0, 1 }, { 1, 1 } };
	float in[2] = { x + 0.5f, y + 0.5f }, out[2] = { x + 0.5f, y + 0.5f }, q[3], d[3];
	float in0[2], out0[2];
	const float *right = ctx->cam_right, *up = ctx->cam_up; /* the orthographic's: x, y */
	float nx, ny, nl, s;
	int ncov = 0, pick = -1, found = 0;
	struct render_hit h;

	for (int c = 0; c < 4; c++) {
		int k = covered_at(ctx, pinhole, x + corner[c][0], y + corner[c][1]);

		ncov += k;
		if (k != *have && pick < 0)
			pick = c;
	}
	if (pick < 0)
		return (float)*have;
	if (*have) {
		out[0] = x + corner[pick][0];
		out[1] = y + corner[pick][1];
	} else {
		in[0] = x + corner[pick][0];
		in[1] = y + corner[pick][1];
	}
	memcpy(in0, in, sizeof(in0));
	memcpy(out0, out, sizeof(out0));
	{
		double t;

		if (outline_crossing(ctx, pinhole, in0, out0, &t)) {
			float ti = (float)fmax(t - EDGE_BISECTION_END, 0);
			float to = (float)fmin(t + EDGE_BISECTION_END, 1);

			for (int k = 0; k < 2; k++) {
				in[k] = in0[k] + ti * (out0[k] - in0[k]);
				out[k] = in0[k] + to * (out0[k] - in0[k]);
			}
			found = ray_at(ctx, pinhole, in[0], in[1], q, d) &&
				render_geometry_hit(&ctx->geom, q, d, &h);
		}
	}
	if (!found) {
		memcpy(in, in0, sizeof(in));
		memcpy(out, out0, sizeof(out));
		for (int it = 0; it < EDGE_BISECTIONS; it++) {
			float m[2] = { 0.5f * (in[0] + out[0]), 0.5f * (in[1] + out[1]) };
			int k = covered_at(ctx, pinhole, m[0], m[1]);

			in[0] = k ? m[0] : in[0];
			in[1] = k ? m[1] : in[1];
			out[0] = k ? out[0] : m[0];
			out[1] = k ? out[1] : m[1];
		}
		if (!ray_at(ctx, pinhole, in[0], in[1], q, d) ||
		    !render_geometry_hit(&ctx->geom, q, d, &h))
			return (float)ncov / 4; /* the bracketing disagrees: not seen, the corners' share */
	}
	if (!*have) {
		*have = 1;
		*hit = h;
		for (int k = 0; k < 3; k++)
			v[k] = -d[k];
	}
	nx = h.normal[0] * right[0] + h.normal[1] * right[1] + h.normal[2] * right[2];
	ny = -(h.normal[0] * up[0] + h.normal[1] * up[1] + h.normal[2] * up[2]);
	nl = sqrtf(nx * nx + ny * ny);
	if (!(nl > 1e-6f))
		return (float)ncov / 4;
	nx /= nl;
	ny /= nl;
	s = (0.5f * (in[0] + out[0]) - (x + 0.5f)) * nx + (0.5f * (in[1] + out[1]) - (y + 0.5f)) * ny;
	return square_inside(s, nx, ny);
}

/* Any shape, any camera: one ray per pixel inside the shape's inner bound; in the band where
 * the pixel may straddle the outline its coverage by edge_coverage (shaded once, at the centre
 * ray's hit or else at the inner end of the outline's bisection). The camera is chosen once
 * per frame (template by inlining). Covered pixels are gathered into blocks and shaded together. */
static inline void row_generic(const struct render_context *ctx, const struct frame *f, int y,
			       int pinhole)
{
	const struct render_geometry *g = &ctx->geom;
	float lo = g->r_min_mm - ctx->margin_mm, hi = g->r_max_mm + ctx->margin_mm;
	float lo2 = lo > 0 ? lo * lo : -1, hi2 = hi * hi;
	int w = f->width, xs[BLK];
	struct block b;
	float bcov[BLK], o[RENDER_COMPONENT_COUNT][3][BLK];

	b.n = 0;
	b.has_tex = 1;
	b.v_const = !pinhole;
	for (int x = 0; x < w; x++) {
		float q[3], d[3], v[3], b2, cov = 0;
		struct render_hit hit;
		int have = 0, ok;

		ok = ray_at(ctx, pinhole, x + 0.5f, y + 0.5f, q, d);
		b2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2];
		if (!ok || b2 >= hi2) {
			store_zero(f, (size_t)y * w + x, 0);
			continue;
		}
		if (render_geometry_hit(g, q, d, &hit)) {
			have = 1;
			for (int k = 0; k < 3; k++)
				v[k] = -d[k];
		}
		if (b2 < lo2 || ctx->hard_edge)
			cov = have ? 1 : 0;
		else
			cov = edge_coverage(ctx, x, y, pinhole, &have, &hit, v);
		if (!(have && cov > 0)) {
			store_zero(f, (size_t)y * w + x, cov);
			continue;
		}
		{
			int t = b.n++;

			xs[t] = x;
			bcov[t] = cov;
			for (int k = 0; k < 3; k++) {
				b.pos[k][t] = hit.pos_mm[k];
				b.p0[k][t] = hit.normal[k];
				b.tex[k][t] = hit.tex[k];
				b.v[k][t] = v[k];
			}
		}
		if (b.n == BLK) {
			shade_block(ctx, &b, o);
			store_block(f, y, 0, xs, b.n, o, bcov);
			b.n = 0;
		}
	}
	if (b.n > 0) {
		shade_block(ctx, &b, o);
		store_block(f, y, 0, xs, b.n, o, bcov);
	}
}

static void row_ortho_generic(const struct render_context *ctx, const struct frame *f, int y)
{
	row_generic(ctx, f, y, 0);
}

static void row_pinhole(const struct render_context *ctx, const struct frame *f, int y)
{
	row_generic(ctx, f, y, 1);
}

int render_components(const struct render_context *ctx, struct render_output *out)
{
	int w = ctx->scene.camera.width, h = ctx->scene.camera.height;
	void (*row)(const struct render_context *, const struct frame *, int);
	struct frame f = { .width = w, .summed = ctx->mask };

	for (int j = 0; j < RENDER_COMPONENT_COUNT; j++)
		if ((ctx->mask & RENDER_MASK(j)) && out->component[j].pixels) {
			if (!image_matches(&out->component[j], w, h, 3))
				return -EINVAL;
			f.comp[j] = out->component[j].pixels;
		}
	if (ctx->mask & RENDER_MASK_COMPOSITE) {
		if (!image_matches(&out->composite, w, h, 4))
			return -EINVAL;
		f.composite = out->composite.pixels;
	}
	if (ctx->scene.camera.kind == RENDER_CAMERA_PINHOLE)
		row = row_pinhole;
	else if (ctx->geom.shape == RENDER_SHAPE_SPHERE) /* also baroque of amplitude 0 */
		row = row_ortho_sphere;
	else
		row = row_ortho_generic;

#pragma omp parallel for schedule(dynamic, 4)
	for (int y = 0; y < h; y++)
		row(ctx, &f, y);
	return 0;
}

/* --- surface samples (added, issue 6) --- */

/* Pixel (x, y) as row_generic (pinhole) shades it: the same rays, in the same order, with the
 * same decisions. 1 and *s when it is shaded (covered), else 0. */
static int sample_pixel(const struct render_context *ctx, int x, int y, struct render_sample *s)
{
	const struct render_geometry *g = &ctx->geom;
	float lo = g->r_min_mm - ctx->margin_mm, hi = g->r_max_mm + ctx->margin_mm;
	float lo2 = lo > 0 ? lo * lo : -1, hi2 = hi * hi;
	float q[3], d[3], v[3] = { 0, 0, 0 }, b2, cov = 0;
	struct render_hit hit;
	int have = 0, ok;

	ok = ray_pinhole(ctx, x + 0.5f, y + 0.5f, q, d);
	b2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2];
	if (!ok || b2 >= hi2)
		return 0;
	if (render_geometry_hit(g, q, d, &hit)) {
		have = 1;
		for (int k = 0; k < 3; k++)
			v[k] = -d[k];
	}
	if (b2 < lo2 || ctx->hard_edge)
		cov = have ? 1 : 0;
	else
		cov = edge_coverage(ctx, x, y, 1, &have, &hit, v);
	if (!(have && cov > 0))
		return 0;
	s->x = x;
	s->y = y;
	s->coverage = cov;
	for (int k = 0; k < 3; k++) {
		s->pos_mm[k] = hit.pos_mm[k];
		s->normal[k] = hit.normal[k];
		s->tex[k] = hit.tex[k];
		s->view[k] = v[k];
	}
	return 1;
}

/* The shaded pixels of row y, appended to the array (doubled as needed). */
static int samples_row(const struct render_context *ctx, int y, struct render_sample **arr,
		       int *n, int *cap)
{
	for (int x = 0; x < ctx->scene.camera.width; x++) {
		struct render_sample s;

		if (!sample_pixel(ctx, x, y, &s))
			continue;
		if (*n == *cap) {
			int nc = *cap ? 2 * *cap : 1024;
			struct render_sample *a = realloc(*arr, (size_t)nc * sizeof(**arr));

			if (!a)
				return -ENOMEM;
			*arr = a;
			*cap = nc;
		}
		(*arr)[(*n)++] = s;
	}
	return 0;
}

int render_samples_pixels(const struct render_context *ctx, int count, const int (*px)[2],
			  struct render_sample *out)
{
	int n = 0, w = ctx->scene.camera.width, h = ctx->scene.camera.height;

	if (ctx->scene.camera.kind != RENDER_CAMERA_PINHOLE)
		return -EOPNOTSUPP;
	if (count < 0 || (count > 0 && (!px || !out)))
		return -EINVAL;
	for (int i = 0; i < count; i++) {
		memset(&out[i], 0, sizeof(out[i]));
		out[i].x = px[i][0];
		out[i].y = px[i][1];
		if (px[i][0] < 0 || px[i][1] < 0 || px[i][0] >= w || px[i][1] >= h)
			continue;
		n += sample_pixel(ctx, px[i][0], px[i][1], &out[i]);
	}
	return n;
}

int render_samples(const struct render_context *ctx, struct render_sample **samples, int *count)
{
	struct render_sample *arr = NULL;
	int n = 0, cap = 0;

	*samples = NULL;
	*count = 0;
	if (ctx->scene.camera.kind != RENDER_CAMERA_PINHOLE)
		return -EOPNOTSUPP;
	for (int y = 0; y < ctx->scene.camera.height; y++)
		if (samples_row(ctx, y, &arr, &n, &cap)) {
			free(arr);
			return -ENOMEM;
		}
	*samples = arr;
	*count = n;
	return 0;
}

int render_shade_samples(const struct render_context *ctx, const struct render_sample *samples,
			 int count, unsigned light_mask, float (*out)[RENDER_COMPONENT_COUNT][3])
{
	struct render_context *sub;
	int nl = 0;

	if (count < 0 || (count > 0 && (!samples || !out)))
		return -EINVAL;
	sub = malloc(sizeof(*sub));
	if (!sub)
		return -ENOMEM;
	/* a shallow copy holding the chosen lights alone, compacted to 0..nl−1: the same
	 * per-light tables, so a light shades as it would in a context of its own */
	*sub = *ctx;
	memset(sub->body, 0, sizeof(sub->body));
	for (int k = 0; k < ctx->light_count; k++) {
		const float *bl = ctx->body_light + (size_t)k * COS_LUT_N * 3;

		if (!(light_mask & (1u << k)))
			continue;
		if (nl != k) {
			sub->light_kind[nl] = ctx->light_kind[k];
			memcpy(sub->l[nl], ctx->l[k], sizeof(sub->l[nl]));
			memcpy(sub->lrel[nl], ctx->lrel[k], sizeof(sub->lrel[nl]));
			sub->disc_r2[nl] = ctx->disc_r2[k];
			memcpy(sub->prgb[nl], ctx->prgb[k], sizeof(sub->prgb[nl]));
			sub->power[nl] = ctx->power[k];
		}
		for (int j = 0; j < COS_LUT_N; j++)
			for (int c = 0; c < 3; c++)
				sub->body[j][c] += bl[3 * j + c];
		nl++;
	}
	sub->light_count = nl;
	if (nl < ctx->light_count) {
		/* the highlight tints of the chosen lights, in their new order */
		float *tint = malloc(sizeof(float) * (size_t)(nl ? nl : 1) * COS_LUT_N * 3);

		if (!tint) {
			free(sub);
			return -ENOMEM;
		}
		for (int k = 0, j = 0; k < ctx->light_count; k++)
			if (light_mask & (1u << k))
				memcpy(tint + (size_t)j++ * COS_LUT_N * 3,
				       ctx->hl_tint + (size_t)k * COS_LUT_N * 3,
				       sizeof(float) * COS_LUT_N * 3);
		sub->hl_tint = tint;
	}
	for (int i0 = 0; i0 < count; i0 += BLK) {
		struct block b;
		float o[RENDER_COMPONENT_COUNT][3][BLK];
		int nn = count - i0 < BLK ? count - i0 : BLK;

		b.n = nn;
		b.has_tex = 1;
		b.v_const = 0;
		for (int t = 0; t < nn; t++) {
			const struct render_sample *s = &samples[i0 + t];

			for (int k = 0; k < 3; k++) {
				b.pos[k][t] = s->pos_mm[k];
				b.p0[k][t] = s->normal[k];
				b.tex[k][t] = s->tex[k];
				b.v[k][t] = s->view[k];
			}
		}
		shade_block(sub, &b, o);
		for (int j = 0; j < RENDER_COMPONENT_COUNT; j++) {
			if (!(sub->mask & RENDER_MASK(j)))
				continue;
			for (int t = 0; t < nn; t++)
				for (int c = 0; c < 3; c++)
					out[i0 + t][j][c] = o[j][c][t];
		}
	}
	if (sub->hl_tint != ctx->hl_tint)
		free(sub->hl_tint);
	free(sub);
	return 0;
}

/* The terms of render_shade_specular: per light (scene index) the pairs (sample, light) that
 * are specularly lit, and per sample the view's G1 index. */
struct render_specular_terms {
	int count;                        /* samples */
	int light_count, light[RENDER_MAX_LIGHTS];
	int *iv;                          /* [count] cos_index(n·v) */
	float *fv;
	int *pairs;                       /* [light_count + 1]: light j's pairs from pairs[j] */
	int *smp;                         /* [pair] the sample */
	float *e, *t2, *nl, *sn, *s2c;
	int *inl, *ilh;                   /* [pair] cos_index of n·l and of lh = cos θ_d */
	float *fnl, *flh;                 /* [pair] and their fractions */
};

void render_specular_terms_free(struct render_specular_terms *t)
{
	if (!t)
		return;
	free(t->iv);
	free(t->fv);
	free(t->pairs);
	free(t->smp);
	free(t->e);
	free(t->t2);
	free(t->nl);
	free(t->sn);
	free(t->s2c);
	free(t->inl);
	free(t->ilh);
	free(t->fnl);
	free(t->flh);
	free(t);
}

/* What shade_block would do to the samples' normals or values besides the lobes: a grain
 * bump, spots, or the Monte Carlo blur. */
static int specular_terms_apply(const struct render_context *ctx)
{
	return !(ctx->grain_strength > 0) && ctx->blemish_count == 0 &&
	       !(ctx->mc_lut && (ctx->mask & RENDER_MASK(RENDER_BLUR)));
}

int render_specular_terms(const struct render_context *ctx, const struct render_sample *samples,
			  int count, unsigned light_mask, struct render_specular_terms **out)
{
	struct render_specular_terms *t;
	size_t cap;
	int np = 0;

	*out = NULL;
	if (count < 0 || (count > 0 && !samples))
		return -EINVAL;
	if (!specular_terms_apply(ctx))
		return -EOPNOTSUPP;
	t = calloc(1, sizeof(*t));
	if (!t)
		return -ENOMEM;
	t->count = count;
	for (int k = 0; k < ctx->light_count; k++)
		if (light_mask & (1u << k))
			t->light[t->light_count++] = k;
	cap = (size_t)(count ? count : 1) * (t->light_count ? t->light_count : 1);
	t->iv = malloc(sizeof(int) * (size_t)(count ? count : 1));
	t->fv = malloc(sizeof(float) * (size_t)(count ? count : 1));
	t->pairs = malloc(sizeof(int) * (size_t)(t->light_count + 1));
	t->smp = malloc(sizeof(int) * cap);
	t->e = malloc(sizeof(float) * cap);
	t->t2 = malloc(sizeof(float) * cap);
	t->nl = malloc(sizeof(float) * cap);
	t->sn = malloc(sizeof(float) * cap);
	t->s2c = malloc(sizeof(float) * cap);
	t->inl = malloc(sizeof(int) * cap);
	t->ilh = malloc(sizeof(int) * cap);
	t->fnl = malloc(sizeof(float) * cap);
	t->flh = malloc(sizeof(float) * cap);
	if (!t->iv || !t->fv || !t->pairs || !t->smp || !t->e || !t->t2 || !t->nl || !t->sn ||
	    !t->s2c || !t->inl || !t->ilh || !t->fnl || !t->flh) {
		render_specular_terms_free(t);
		return -ENOMEM;
	}
	/* as shade_block: n·v, and G1/cos at it */
	for (int i = 0; i < count; i++) {
		const float *n = samples[i].normal, *v = samples[i].view;
		float nv = n[0] * v[0] + n[1] * v[1] + n[2] * v[2];

		t->fv[i] = cos_index(nv, &t->iv[i]);
	}
	for (int j = 0; j < t->light_count; j++) {
		int k = t->light[j];

		t->pairs[j] = np;
		for (int i = 0; i < count; i++) {
			const struct render_sample *sm = &samples[i];
			const float *n = sm->normal, *v = sm->view;
			float l[3], e = 1, t2 = 0, nl, sn, s2c, lh;
			int lit;

			/* as light_general (a distant light: e = 1 and no widening, k = 1) */
			if (ctx->light_kind[k] == RENDER_LIGHT_DISC)
				disc_light_at(ctx->lrel[k], ctx->disc_r2[k], sm->pos_mm[0],
					      sm->pos_mm[1], sm->pos_mm[2], l, &e, &t2);
			else
				memcpy(l, ctx->l[k], sizeof(l));
			nl = n[0] * l[0] + n[1] * l[1] + n[2] * l[2];
			lit = nl > 0 && n[0] * v[0] + n[1] * v[1] + n[2] * v[2] > 0;
			if (!half_vector_terms(n, l, v, lit, &sn, &s2c, &lh))
				continue; /* adds nothing */
			t->smp[np] = i;
			t->e[np] = e;
			t->t2[np] = t2;
			t->nl[np] = nl;
			t->sn[np] = sn;
			t->s2c[np] = s2c;
			t->fnl[np] = cos_index(nl, &t->inl[np]);
			t->flh[np] = cos_index(lh, &t->ilh[np]);
			np++;
		}
	}
	t->pairs[t->light_count] = np;
	*out = t;
	return 0;
}

/* The lobes of each sample widened by the spread of its normal over its footprint (var[i]:
 * the normal's variance, rad², the two tangent axes summed). Beckmann's slopes are Gaussian,
 * m²/2 per axis; a Gaussian spread of the normal shifts the half vector's slope by as much,
 * and the variances add: m'² = m² + var (Toksvig 2005's filtering of a normal map, the disc's
 * moment matching of light_general). The disc's term is m'² = m² + tan²α/8, so var joins
 * its tan²α as 8 var. */
int render_specular_terms_widen(struct render_specular_terms *t, const float *var_rad2)
{
	if (!t || (t->count > 0 && !var_rad2))
		return -EINVAL;
	for (int q = 0; q < t->pairs[t->light_count]; q++)
		t->t2[q] += 8 * var_rad2[t->smp[q]];
	return 0;
}

/* A disc's narrowing of the lobes, 1/k = 1/√(1 + tan²α w) (light_general), for n values of
 * tan²α: four at a time (SSE's square root and division are IEEE's, as sqrtf's). */
static void lobe_narrowing(const float *t2, int n, float w, float *ik)
{
	int q = 0;
#if defined(__SSE__)
	const __m128 one = _mm_set1_ps(1), wv = _mm_set1_ps(w);

	for (; q + 4 <= n; q += 4) {
		__m128 x = _mm_add_ps(one, _mm_mul_ps(_mm_loadu_ps(t2 + q), wv));

		_mm_storeu_ps(ik + q, _mm_div_ps(one, _mm_sqrt_ps(x)));
	}
#endif
	for (; q < n; q++)
		ik[q] = 1 / sqrtf(1 + t2[q] * w);
}

/* render_shade_specular's work into sample i's highlight at out + i stride + hl_at (its
 * three channels in a row) and its blur at out + i stride + blur_at. out aliases nothing
 * else here (restrict: the context's values need not be read again after each store). */
static inline __attribute__((always_inline)) int
shade_specular_into(const struct render_context *ctx, const struct render_specular_terms *t,
		    float *restrict out, size_t stride, size_t hl_at, size_t blur_at)
{
	const float(*g1c)[2] = (const float(*)[2])ctx->g1c;
	int do_hl = (ctx->mask & RENDER_MASK(RENDER_HIGHLIGHT)) != 0;
	int do_blur = (ctx->mask & RENDER_MASK(RENDER_BLUR)) != 0;
	float wh = ctx->widen_hl, wb = ctx->widen_blur;
	float ish = ctx->d_hl.inv_step, lim_h = (float)(ctx->d_hl.count - 1);

	if (!specular_terms_apply(ctx))
		return -EOPNOTSUPP;
	for (int i = 0; i < t->count; i++)
		for (int c = 0; c < 3; c++) {
			out[(size_t)i * stride + hl_at + c] = 0;
			out[(size_t)i * stride + blur_at + c] = 0;
		}
	if (!do_hl && !do_blur)
		return 0;
	for (int j = 0; j < t->light_count; j++) {
		int k = t->light[j];

		for (int q0 = t->pairs[j]; q0 < t->pairs[j + 1]; q0 += BLK) {
			int nq = t->pairs[j + 1] - q0 < BLK ? t->pairs[j + 1] - q0 : BLK;
			float ikh[BLK], ikb[BLK];

			/* as light_general */
			lobe_narrowing(t->t2 + q0, nq, wh, ikh);
			lobe_narrowing(t->t2 + q0, nq, wb, ikb);
			for (int u = 0; u < nq; u++) {
				int q = q0 + u, i = t->smp[q], iv = t->iv[i];
				float fv = t->fv[i], *o = out + (size_t)i * stride;
				/* as shade_block */
				float g1v[2] = { g1c[iv][0] + fv * (g1c[iv + 1][0] - g1c[iv][0]),
						 g1c[iv][1] + fv * (g1c[iv + 1][1] - g1c[iv][1]) };
				/* the highlight only where its lobe's table reaches (beyond it adds
				 * +0: lobe_at's ok) */
				int hl_here = do_hl && t->sn[q] * ikh[u] * ish < lim_h;

				specular_lobes_at(ctx, k, t->e[q], t->nl[q], t->inl[q], t->fnl[q],
						  t->sn[q], t->s2c[q], t->ilh[q], t->flh[q], g1v,
						  ikh[u], ikb[u], 1, hl_here, do_blur, o + hl_at,
						  o + blur_at, 1);
			}
		}
	}
	return 0;
}

int render_shade_specular(const struct render_context *ctx, const struct render_specular_terms *t,
			  float (*out)[RENDER_COMPONENT_COUNT][3])
{
	return shade_specular_into(ctx, t, (float *)out, RENDER_COMPONENT_COUNT * 3,
				   RENDER_HIGHLIGHT * 3, RENDER_BLUR * 3);
}

int render_shade_specular_pair(const struct render_context *ctx,
			       const struct render_specular_terms *t, float (*out)[2][3])
{
	return shade_specular_into(ctx, t, (float *)out, 6, 0, 3);
}
