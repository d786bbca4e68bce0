/* Monte Carlo subsurface BRDF of the nacre stack. See subsurface_mc.h and ../shared/MODEL.md. */
#include "subsurface_mc.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>

#ifdef _OPENMP
#include <omp.h>
#endif
#if defined(__SSE2__)
#include <emmintrin.h>
#elif defined(__SSE__)
#include <xmmintrin.h>
#elif defined(__ARM_NEON) && defined(__aarch64__)
#include <arm_neon.h>
#endif

#include "table_cache.h"

/* 2: ziggurat normals, inlined RNG (another stream); 3: K facets at the surface, a float walk
 * in the ray's frame, interleaved paths (another estimator and stream) */
#define SUBSURFACE_MC_VERSION 3u
#define FIXED_SCALE 4294967296.0 /* 2^32: per-path contributions in fixed point */
#define HOT static inline __attribute__((always_inline))

/* Per-row integer tallies, in fixed point except the counts. */
enum {
	TALLY_REFL1, TALLY_REFL2, TALLY_NUC1, TALLY_NUC2, TALLY_ABS1, TALLY_ABS2,
	TALLY_CAP1, TALLY_TOT1, TALLY_TOT2, TALLY_CAPPED_PATHS, TALLY_TIR, TALLY_EVENTS,
	TALLY_COUNT
};

void subsurface_mc_params_default(struct subsurface_mc_params *p)
{
	memset(p, 0, sizeof(*p));
	nacre_default(&p->nacre);
	p->periods = 10;
	p->sigma = 0.1;
	p->roulette_threshold = 0.01;
	p->max_events = 10000;
	p->facet = SUBSURFACE_MC_FACET_VISIBLE;
	p->pol = SUBSURFACE_MC_POL_SPLIT;
	p->entry_facets = SUBSURFACE_MC_ENTRY_FACETS;
	p->exit_facets = SUBSURFACE_MC_EXIT_FACETS;
	p->theta_in_count = 9;
	for (int a = 0; a < 9; a++)
		p->theta_in_deg[a] = 10.0 * a;
	p->theta_out_bins = 40;
	p->phi_out_bins = 24;
	p->samples = 100000;
	p->seed = 1;
}

static int finite_pos(double x)
{
	return isfinite(x) && x > 0;
}

int subsurface_mc_params_validate(const struct subsurface_mc_params *p)
{
	const struct nacre *n = &p->nacre;

	if (!finite_pos(n->aragonite_index) || !finite_pos(n->organic_index) ||
	    !finite_pos(n->nucleus_index) || !(isfinite(n->aragonite_nm) && n->aragonite_nm >= 0) ||
	    !(isfinite(n->organic_nm) && n->organic_nm >= 0))
		return -EINVAL;
	if (p->periods < 1 || p->periods > n->periods || p->periods > FILM_STACK_MAX_LAYERS / 2)
		return -EINVAL;
	if (!(isfinite(p->sigma) && p->sigma >= 0 && p->sigma <= 1e6))
		return -EINVAL;
	if (!(isfinite(p->absorb_aragonite_per_nm) && p->absorb_aragonite_per_nm >= 0) ||
	    !(isfinite(p->absorb_organic_per_nm) && p->absorb_organic_per_nm >= 0))
		return -EINVAL;
	if (!(p->roulette_threshold > 0 && p->roulette_threshold < 1) || p->max_events < 1)
		return -EINVAL;
	if ((unsigned)p->facet > SUBSURFACE_MC_FACET_PAPER || (unsigned)p->pol > SUBSURFACE_MC_POL_P)
		return -EINVAL;
	if (p->entry_facets < 1 || p->entry_facets > SUBSURFACE_MC_MAX_FACETS ||
	    p->exit_facets < 1 || p->exit_facets > SUBSURFACE_MC_MAX_FACETS)
		return -EINVAL;
	if (p->theta_in_count < 1 || p->theta_in_count > SUBSURFACE_MC_MAX_THETA_IN)
		return -EINVAL;
	for (int a = 0; a < p->theta_in_count; a++)
		if (!(p->theta_in_deg[a] >= 0 && p->theta_in_deg[a] < 90))
			return -EINVAL;
	if (p->theta_out_bins < 1 || p->theta_out_bins > SUBSURFACE_MC_MAX_BINS ||
	    p->phi_out_bins < 1 || p->phi_out_bins > SUBSURFACE_MC_MAX_BINS)
		return -EINVAL;
	if (p->samples < 1 || p->samples > SUBSURFACE_MC_MAX_SAMPLES)
		return -EINVAL;
	return 0;
}

double subsurface_mc_theta_out_deg(const struct subsurface_mc_params *p, int j)
{
	return (j + 0.5) * 90.0 / p->theta_out_bins;
}

double subsurface_mc_phi_out_deg(const struct subsurface_mc_params *p, int k)
{
	return (k + 0.5) * 180.0 / p->phi_out_bins;
}

int subsurface_mc_theta_bin(const struct subsurface_mc_params *p, double theta_deg)
{
	int j = (int)(theta_deg * p->theta_out_bins / 90.0);

	return j < 0 ? 0 : j >= p->theta_out_bins ? p->theta_out_bins - 1 : j;
}

int subsurface_mc_phi_bin(const struct subsurface_mc_params *p, double phi_deg)
{
	int k = (int)(fabs(phi_deg) * p->phi_out_bins / 180.0);

	return k < 0 ? 0 : k >= p->phi_out_bins ? p->phi_out_bins - 1 : k;
}

/* Fresnel equations for real indices (Born & Wolf, Principles of Optics, §1.5.2):
 * r_s = (n1 cos i − n2 cos t)/(n1 cos i + n2 cos t), r_p = (n2 cos i − n1 cos t)/(n2 cos i + n1 cos t). */
void subsurface_mc_fresnel(double n1, double n2, double cos_i, double *rs, double *rp)
{
	double eta = n1 / n2, s2t = eta * eta * (1 - cos_i * cos_i), ct, a, b;

	if (s2t >= 1) {
		*rs = *rp = 1;
		return;
	}
	ct = sqrt(1 - s2t);
	a = (n1 * cos_i - n2 * ct) / (n1 * cos_i + n2 * ct);
	b = (n2 * cos_i - n1 * ct) / (n2 * cos_i + n1 * ct);
	*rs = a * a;
	*rp = b * b;
}

/* ---- Vectors. Four paths run side by side in GCC vector registers (SSE or NEON; portable C
 * elsewhere): the common event, and the K facets of a surface event, four at a time. */
#define NL 4 /* lanes: one SSE / NEON register per value */
typedef float vf __attribute__((vector_size(4 * NL)));
typedef int32_t vi __attribute__((vector_size(4 * NL)));
typedef uint32_t vu __attribute__((vector_size(4 * NL)));

HOT vf v_sel(vi m, vf a, vf b)
{
	return (vf)(((vi)a & m) | ((vi)b & ~m));
}

HOT vf v_abs(vf x)
{
	return (vf)((vi)x & 0x7fffffff);
}

HOT vf v_bcast(float x)
{
	return (vf){ 0 } + x;
}

HOT vi v_iota(void)
{
	vi r;

	for (int l = 0; l < NL; l++)
		r[l] = l;
	return r;
}

/* Square roots and "any lane set" by 128-bit halves where the target has them. */
#if defined(__SSE__)
typedef __m128 v128;
#define V128_SQRT(x) _mm_sqrt_ps(x)
#define V128_ANY(x) (_mm_movemask_ps(x) != 0)
#elif defined(__ARM_NEON) && defined(__aarch64__)
typedef float32x4_t v128;
#define V128_SQRT(x) vsqrtq_f32(x)
#define V128_ANY(x) (vmaxvq_u32(vreinterpretq_u32_f32(x)) != 0)
#endif

HOT vf v_sqrt(vf x)
{
#ifdef V128_SQRT
	union {
		vf v;
		v128 h[NL / 4];
	} u = { .v = x };

	for (int i = 0; i < NL / 4; i++)
		u.h[i] = V128_SQRT(u.h[i]);
	return u.v;
#else
	for (int l = 0; l < NL; l++)
		x[l] = sqrtf(x[l]);
	return x;
#endif
}

HOT int v_any(vi m)
{
#ifdef V128_ANY
	union {
		vi v;
		v128 h[NL / 4];
	} u = { .v = m };
	int any = 0;

	for (int i = 0; i < NL / 4; i++)
		any |= V128_ANY(u.h[i]);
	return any;
#else
	int any = 0;

	for (int l = 0; l < NL; l++)
		any |= m[l] != 0;
	return any;
#endif
}

/* ---- Random numbers. A chunk draws from four xoshiro128** generators (Blackman & Vigna 2018,
 * the 32-bit member of rng.h's family) run side by side, element l of each state word being
 * generator l's, seeded from the chunk's rng_stream: a vector draw gives four 32-bit words,
 * what four normals (below) or four decision uniforms (24 bits) need. Scalar draws take the
 * words of one vector draw in turn. The order of all draws is fixed by the chunk alone. */
struct gen {
	vu s0, s1, s2, s3;
	vu buf;  /* words of the last vector draw not yet taken by scalar draws */
	int nbuf;
};

/* Four draws; × 5 and × 9 as shifts and adds. */
HOT vu g_vec(struct gen *g)
{
	const vu s1 = g->s1, x = s1 + (s1 << 2), y = (x << 7) | (x >> 25), t = s1 << 9;

	g->s2 ^= g->s0;
	g->s3 ^= s1;
	g->s1 = s1 ^ g->s2;
	g->s0 ^= g->s3;
	g->s2 ^= t;
	g->s3 = (g->s3 << 11) | (g->s3 >> 21);
	return y + (y << 3);
}

HOT uint32_t g_u32(struct gen *g)
{
	if (g->nbuf == 0) {
		g->buf = g_vec(g);
		g->nbuf = NL;
	}
	return g->buf[--g->nbuf];
}

/* Uniform in [0, 1) with 53 bits (two words), and in (0, 1] (safe under log). */
HOT double g_uniform(struct gen *g)
{
	uint64_t hi = g_u32(g) >> 6, lo = g_u32(g) >> 5;

	return (double)(hi << 27 | lo) * 0x1.0p-53;
}

HOT double g_uniform_pos(struct gen *g)
{
	uint64_t hi = g_u32(g) >> 6, lo = g_u32(g) >> 5;

	return (double)((hi << 27 | lo) + 1) * 0x1.0p-53;
}

/* Uniform in [0, 1) from the top 24 bits of a word: exact in single precision. */
HOT float u24(uint32_t r)
{
	return (float)(r >> 8) * 0x1.0p-24f;
}

HOT vf u24v(vu r)
{
	return __builtin_convertvector((vi)(r >> 8), vf) * 0x1.0p-24f;
}

/* The four generators from eight draws of an rng.h stream (none all-zero). */
static void g_seed(struct gen *g, struct rng *from)
{
	uint32_t w[4][NL];

	for (int i = 0; i < 4; i++)
		for (int l = 0; l < NL; l += 2) {
			uint64_t r = rng_next(from);

			w[i][l] = (uint32_t)r;
			w[i][l + 1] = (uint32_t)(r >> 32);
		}
	for (int l = 0; l < NL; l++)
		if (!(w[0][l] | w[1][l] | w[2][l] | w[3][l]))
			w[0][l] = 1;
	for (int l = 0; l < NL; l++) {
		g->s0[l] = w[0][l];
		g->s1[l] = w[1][l];
		g->s2[l] = w[2][l];
		g->s3[l] = w[3][l];
	}
	g->nbuf = 0;
}

/* Standard normal by the ziggurat (Marsaglia & Tsang 2000, in the form of Doornik 2005,
 * "An improved ziggurat method to generate normal random samples": 256 blocks of equal area V,
 * the block index from bits independent of the uniform, an exact wedge test and Marsaglia's
 * exact tail beyond R). An exact method: one 32-bit word and one multiply for ≈ 98.5 % of
 * samples — 8 bits pick the block, 24 the signed uniform u = j / 2^23 — no log / sqrt / sincos.
 * The rare wedge and tail run in double precision. */
#define ZIG_C 256
#define ZIG_R 3.6541528853610092 /* R and V solved so the top block closes (to 1e-14) */
#define ZIG_V 4.928673233974648e-3

static double zig_x[ZIG_C + 1], zig_f[ZIG_C + 1], zig_ratio[ZIG_C];
/* the fast path's pair per block, side by side so that four lanes fetch theirs in four loads */
static struct zig_kw {
	int32_t k; /* accept |j| < k, i.e. |u| < zig_ratio[i] */
	float w;   /* zig_x[i] / 2^23 */
} zig_kw[ZIG_C];
static pthread_once_t zig_once = PTHREAD_ONCE_INIT;

static void zig_init(void)
{
	double f = exp(-0.5 * ZIG_R * ZIG_R);

	zig_x[0] = ZIG_V / f; /* the base block: rectangle R × f(R) plus the tail, width V / f(R) */
	zig_x[1] = ZIG_R;
	zig_x[ZIG_C] = 0;
	for (int i = 2; i < ZIG_C; i++) {
		zig_x[i] = sqrt(-2 * log(ZIG_V / zig_x[i - 1] + f));
		f = exp(-0.5 * zig_x[i] * zig_x[i]);
	}
	for (int i = 0; i <= ZIG_C; i++)
		zig_f[i] = exp(-0.5 * zig_x[i] * zig_x[i]);
	for (int i = 0; i < ZIG_C; i++) {
		zig_ratio[i] = zig_x[i + 1] / zig_x[i];
		/* |j| < ratio 2^23 for an integer j is |j| < ceil(ratio 2^23) */
		zig_kw[i].k = (int32_t)ceil(zig_ratio[i] * 0x1.0p23);
		zig_kw[i].w = (float)(zig_x[i] * 0x1.0p-23);
	}
}

/* A word's block index (low 8 bits) and signed uniform j (the other 24), in [−2^23, 2^23). */
#define ZIG_INDEX(r) ((r) & (ZIG_C - 1))
#define ZIG_J(r) ((int32_t)((r) >> 8) - (1 << 23))

static __attribute__((noinline)) double zig_slow(struct gen *g, double u, unsigned i)
{
	for (;;) {
		double v;
		uint32_t r;

		if (i == 0) {
			/* Marsaglia (1964) tail beyond R */
			double a, b;

			do {
				a = log(g_uniform_pos(g)) / ZIG_R;
				b = log(g_uniform_pos(g));
			} while (-2 * b < a * a);
			return u < 0 ? a - ZIG_R : ZIG_R - a;
		}
		/* wedge between blocks i and i + 1: accept under the density,
		 * f(x_{i+1}) + U (f(x_i) − f(x_{i+1})) < f(v) */
		v = u * zig_x[i];
		if (zig_f[i + 1] + g_uniform(g) * (zig_f[i] - zig_f[i + 1]) < exp(-0.5 * v * v))
			return v;
		r = g_u32(g);
		u = ZIG_J(r) * 0x1.0p-23;
		i = ZIG_INDEX(r);
		if (fabs(u) < zig_ratio[i])
			return u * zig_x[i];
	}
}

/* A standard normal from the word r (more words only off the fast path). */
HOT float normal32(struct gen *g, uint32_t r)
{
	const int32_t j = ZIG_J(r);
	const unsigned i = ZIG_INDEX(r);

	if (__builtin_expect((j < 0 ? -j : j) < zig_kw[i].k, 1))
		return (float)j * zig_kw[i].w;
	return (float)zig_slow(g, j * 0x1.0p-23, i);
}

/* Four standard normals from the words r; off the fast path lane by lane, for lanes in act. */
HOT vf v_normal(struct gen *g, vu r, vi act)
{
	const vi i = (vi)ZIG_INDEX(r), j = (vi)(r >> 8) - (1 << 23); /* as ZIG_J */
	const vi sg = j >> 31, aj = (j ^ sg) - sg;
	vi k, bad;
	vf w, x;

#if defined(__SSE2__)
	{
		/* lanes' (k, w) pairs as two 64-bit loads per half, then split */
		const __m128 p01 = _mm_castsi128_ps(_mm_unpacklo_epi64(
			_mm_loadl_epi64((const __m128i *)&zig_kw[i[0]]),
			_mm_loadl_epi64((const __m128i *)&zig_kw[i[1]])));
		const __m128 p23 = _mm_castsi128_ps(_mm_unpacklo_epi64(
			_mm_loadl_epi64((const __m128i *)&zig_kw[i[2]]),
			_mm_loadl_epi64((const __m128i *)&zig_kw[i[3]])));

		k = (vi)_mm_castps_si128(_mm_shuffle_ps(p01, p23, _MM_SHUFFLE(2, 0, 2, 0)));
		w = (vf)_mm_shuffle_ps(p01, p23, _MM_SHUFFLE(3, 1, 3, 1));
	}
#else
	for (int l = 0; l < NL; l++) {
		k[l] = zig_kw[i[l]].k;
		w[l] = zig_kw[i[l]].w;
	}
#endif
	bad = ~(aj < k) & act;
	x = __builtin_convertvector(j, vf) * w;

	if (__builtin_expect(v_any(bad), 0))
		for (int l = 0; l < NL; l++)
			if (bad[l])
				x[l] = (float)zig_slow(g, j[l] * 0x1.0p-23, (unsigned)i[l]);
	return x;
}

/* Slope component u (in units of σ) along the ray's horizontal direction, from the visible
 * density φ(u) max(0, 1 + c u) (Heitz & d'Eon 2014 restricted to the Gaussian slope model):
 * rejection from the mixture φ(u) + c |u| φ(u) ≥ φ(u)(1 + c u)^+, whose parts are a normal and a
 * two-sided Rayleigh of masses 1 and c √(2/π) (a Rayleigh variate: the length of two standard
 * normals). Acceptance ≥ 1/2. The acceptance test U (1 + c|u|) < 1 + c u is written
 * U (1 − c u) < 1 + c u: the same for u < 0, always true for u >= 0, so one test serves both
 * signs. Steep rays only (c >= 1/8), in double. */
static __attribute__((noinline)) double visible_slope(struct gen *g, double c)
{
	const double mass2 = c * 0.79788456080286535588; /* c ∫|u| φ(u) du */

	for (;;) {
		double u;

		if (u24(g_u32(g)) * (1 + mass2) < mass2) {
			double na = normal32(g, g_u32(g)), nb = normal32(g, g_u32(g));

			u = sqrt(na * na + nb * nb);
			if (g_u32(g) >> 31)
				u = -u;
		} else {
			u = normal32(g, g_u32(g));
		}
		if (u24(g_u32(g)) * (1 - c * u) < 1 + c * u)
			return u;
	}
}

/* Facets for four rays of direction cosines a = |d_z| > 0 and s = |d_⊥| meeting an interface
 * of layer normal ±z, each in its ray's own frame: e = d_⊥ / s horizontal, e⊥ = z × e. A facet
 * has slopes σ (u, g) along (e, e⊥), normal M = (−σu, −σg, n_z) (n_z = +1 for a ray going down,
 * −1 going up), c_m = −d·M = a + σ s u and |M|² = 1 + σ²(u² + g²).
 *
 * VISIBLE: u has density ∝ φ(u)(1 + c u)^+, c = σ tan θ_d, and g is an independent normal. For
 * c < 1/8 (8 σ s < a, the common case) u is drawn without rejection: n = |normal|, then u = +n
 * with probability min(1, (1 + c n)/2), else −n. That density is φ(u)(1 + c u)^+ exactly for
 * u <= 1/c and 2 φ(u) above; the missing mass ∫_{1/c}^∞ φ(u)(c u − 1) du = c φ(1/c) − Q(1/c) is
 * below 10^−17 for 1/c >= 8, under the resolution of the uniforms, so this is the same
 * distribution to the precision of the generator. The test is made as 2 U a < a + σ s n,
 * without a division, and the sign set without a branch. Steeper rays (lanes in act) use the
 * exact rejection sampler visible_slope. */
HOT void v_facets(struct gen *g, vf a, vf s, float sigma, vi act, vf *u, vf *gg)
{
	const vu r1 = g_vec(g), r2 = g_vec(g), r3 = g_vec(g);
	const vf n1 = v_normal(g, r1, act), sdp = sigma * s, n = v_abs(n1);
	const vi neg = ~(2 * u24v(r3) * a < a + sdp * n), steep = (8 * sdp >= a) & act;

	*gg = v_normal(g, r2, act);
	*u = (vf)((vi)n ^ (neg & (int32_t)0x80000000));
	if (__builtin_expect(v_any(steep), 0))
		for (int l = 0; l < NL; l++)
			if (steep[l]) {
				double c = a[l] > 0 ? (double)sdp[l] / a[l] : 1e12;

				(*u)[l] = (float)visible_slope(g, c > 1e12 ? 1e12 : c);
			}
}

/* PAPER: u, g independent normals (D cos θ_m), redrawn while the facet faces away (c_m <= 0). */
static void facet_paper(struct gen *g, float sigma, float a, float s, float *u, float *gg)
{
	do {
		*u = normal32(g, g_u32(g));
		*gg = normal32(g, g_u32(g));
	} while (!(a + sigma * s * *u > 0));
}

/* One facet for one ray, either model (σ = 0: flat, no draws). */
static void facet_one(struct gen *g, float sigma, int paper, float a, float s, float *u,
		      float *gg)
{
	if (sigma == 0) {
		*u = *gg = 0;
	} else if (paper) {
		facet_paper(g, sigma, a, s, u, gg);
	} else {
		vf fu, fg;

		v_facets(g, v_bcast(a), v_bcast(s), sigma, v_iota() == 0, &fu, &fg);
		*u = fu[0];
		*gg = fg[0];
	}
}

void subsurface_mc_sample_facet(struct rng *rng, double sigma, enum subsurface_mc_facet facet,
				const double d[3], double m[3])
{
	const double nz = d[2] < 0 ? 1 : -1, s = hypot(d[0], d[1]);
	const double ex = s > 0 ? d[0] / s : 1, ey = s > 0 ? d[1] / s : 0;
	double p, q, inv;
	float u, g;
	struct gen G;

	pthread_once(&zig_once, zig_init);
	g_seed(&G, rng); /* a fresh generator from the caller's stream for this draw */
	facet_one(&G, (float)sigma, facet == SUBSURFACE_MC_FACET_PAPER, (float)fabs(d[2]),
		  (float)s, &u, &g);
	/* the slope vector σ (u e + g e⊥), e⊥ = (−e_y, e_x); m ∝ (−p, −q, n_z) */
	p = (double)(float)sigma * (u * ex - g * ey);
	q = (double)(float)sigma * (u * ey + g * ex);
	inv = 1 / sqrt(1 + p * p + q * q);
	m[0] = -p * inv;
	m[1] = -q * inv;
	m[2] = nz * inv;
}

/* ---- The walk. Interface i separates media i (above) and i + 1 (below); [0] going down,
 * [1] going up. */
struct iface {
	float eta[2];  /* n_from / n_to */
	float eta2[2];
	int same;      /* equal indices: crossed unchanged */
};

struct stack {
	int media;          /* 2P + 2 */
	double *index;      /* [media] */
	double *alpha;      /* [media] absorption per nm × thickness (optical depth at normal) */
	struct iface *ifc;  /* [media − 1] */
};

/* Bin lookup without acos / atan2. θ_out bin j holds cos θ in (c_{j+1}, c_j], c_j = cos(j Δθ);
 * jtab[i] is the bin of cos θ = (i + 1) / tcells, the cells fine enough that one holds at most
 * one edge on the usual layouts (one branch-free step; a loop catches the rest). φ_out (folded)
 * is ordered by the pseudo-angle π(φ) = y / (|x| + y) for x >= 0, 2 − y / (|x| + y) for x < 0
 * (y = |sin φ|, x = cos φ: monotone over [0, π], its slope within [1/2, 1] of φ's), with edges
 * π_k = π(k Δφ) and ktab over PHI_CELLS_PER_BIN cells per bin. Sentinels past the last edges
 * (c_nj = −1, π_nk = 3) end the steps without a bound check. */
#define PHI_CELLS_PER_BIN 4

struct trace_ctx {
	const struct subsurface_mc_params *p;
	struct stack st;
	float sigma;
	int last, max_events, nj, nk, ke, kx, paper;
	int vec;                   /* the inner interfaces run four lanes at once */
	int last_vec;              /* the first interface they do not run (last, or last − 1) */
	float eta_ao, eta_oa, eta2_ao, eta2_oa; /* aragonite → organic and back */
	float eta_on, eta2_on;     /* organic → nucleus */
	double roulette;
	float cos0, sin0;          /* the incident direction in the stack's air */
	float *cedge;              /* [nj + 1] */
	uint16_t *jtab;            /* [tcells + 1] */
	float *pedge;              /* [nk + 1] */
	uint16_t *ktab;            /* [lp + 1] */
	int tcells, lp;
};

HOT int theta_bin(const struct trace_ctx *cx, float c)
{
	int j;

	c = c < 0 ? 0 : c > 1 ? 1 : c;
	j = cx->jtab[(int)(c * (float)cx->tcells)];
	j += c <= cx->cedge[j + 1];
	while (__builtin_expect(c <= cx->cedge[j + 1], 0))
		j++;
	return j;
}

HOT float pseudo_angle(float hx, float hy)
{
	const float y = fabsf(hy), den = fabsf(hx) + y;
	float t;

	if (!(den > 0))
		return 0; /* straight up: φ 0, as atan2(0, 0) */
	t = y / den;
	return hx >= 0 ? t : 2 - t;
}

HOT int phi_bin(const struct trace_ctx *cx, float pa)
{
	int k = cx->ktab[(int)(pa * (float)cx->lp * 0.5f)]; /* pa in [0, 2] */

	k += pa >= cx->pedge[k + 1];
	while (__builtin_expect(pa >= cx->pedge[k + 1], 0))
		k++;
	return k;
}

/* The bin of a direction leaving into the air: cos θ = c, horizontal (hx, hy). */
HOT int out_cell(const struct trace_ctx *cx, float c, float hx, float hy)
{
	return theta_bin(cx, c) * cx->nk + phi_bin(cx, pseudo_angle(hx, hy));
}

static double pseudo_angle_d(double phi)
{
	double x = cos(phi), y = fabs(sin(phi));

	return x >= 0 ? y / (x + y) : 2 - y / (-x + y);
}

static int bins_init(struct trace_ctx *cx)
{
	const int nj = cx->nj, nk = cx->nk;
	/* cells narrower than the narrowest θ bin in cos θ, the first: 1 − cos Δθ */
	const double w0 = 1 - cos(0.5 * M_PI / nj);

	cx->tcells = 1024;
	while (cx->tcells < 65536 && cx->tcells * w0 < 2)
		cx->tcells *= 2;
	cx->lp = PHI_CELLS_PER_BIN * nk;
	cx->cedge = malloc(sizeof(float) * (nj + 1));
	cx->jtab = malloc(sizeof(uint16_t) * (cx->tcells + 1));
	cx->pedge = malloc(sizeof(float) * (nk + 1));
	cx->ktab = malloc(sizeof(uint16_t) * (cx->lp + 1));
	if (!cx->cedge || !cx->jtab || !cx->pedge || !cx->ktab)
		return -ENOMEM;
	for (int j = 0; j <= nj; j++)
		cx->cedge[j] = j == nj ? -1 : (float)cos(j * 0.5 * M_PI / nj);
	for (int k = 0; k <= nk; k++)
		cx->pedge[k] = k == nk ? 3 : (float)pseudo_angle_d(k * M_PI / nk);
	/* both tables in one sweep each: the bin only moves one way as the cell does */
	for (int i = cx->tcells, j = 0; i >= 0; i--) {
		float c = i == cx->tcells ? 1 : (float)(i + 1) / (float)cx->tcells;

		while (c <= cx->cedge[j + 1])
			j++;
		cx->jtab[i] = (uint16_t)j;
	}
	for (int i = 0, k = 0; i <= cx->lp; i++) {
		float pa = (float)(2.0 * i / cx->lp);

		while (pa >= cx->pedge[k + 1])
			k++;
		cx->ktab[i] = (uint16_t)k;
	}
	return 0;
}

/* One path in flight. The direction is (a, s) = (|cos θ|, sin θ) with `down` its vertical
 * sense, and (zr, zi) the unit horizontal direction e. */
struct path {
	float a, s, zr, zi;
	float sel;          /* 1: s polarisation, 0: p */
	int iface, down, ev, tir;
	double w, absorbed, refl, nuc, cap;
	double *acc;        /* [nj × nk] this path's energy per bin */
	int *touched, ntouched;
};

/* Fresnel amplitude ratio at one facet, from the cosines scaled by |M| (c_m = |M| cos i,
 * s_t = |M| cos t; Born & Wolf §1.5.2): r = (A c_m − B s_t)/(A c_m + B s_t) with (A, B) = (η, 1)
 * for s and (1, η) for p. Returns the power reflectance of the path's polarisation, or the mean. */
HOT vf v_fresnel(vf eta, vf cm, vf st, vf sel, int mean)
{
	if (mean) {
		const vf ra = (eta * cm - st) / (eta * cm + st), rb = (cm - eta * st) / (cm + eta * st);

		return 0.5f * (ra * ra + rb * rb);
	} else {
		const vf A = 1 + sel * (eta - 1), B = eta - sel * (eta - 1);
		const vf r = (A * cm - B * st) / (A * cm + B * st);

		return r * r;
	}
}

/* The new direction after an event: vertical component v along the old vertical sense (so
 * |cos θ'| = |v|), horizontal (he, hp) in the old frame (e, e⊥); the frame turns to it. */
HOT void set_direction(struct path *ph, float v, float he, float hp)
{
	const float s2 = he * he + hp * hp;

	ph->a = fabsf(v);
	if (s2 > 0) {
		const float s = sqrtf(s2), is = 1 / s, cr = he * is, ci = hp * is;
		const float zr = ph->zr * cr - ph->zi * ci, zi = ph->zr * ci + ph->zi * cr;

		ph->s = s;
		ph->zr = zr;
		ph->zi = zi;
	} else {
		ph->s = 0; /* straight along the normal: the frame stays */
	}
}

/* w > 0 into the path's bin `cell`; a bin's first deposit lists it (without a branch: the
 * slot past the list is written every time, so the list has room for one more than the bins). */
HOT void deposit(struct path *ph, int cell, double w)
{
	ph->touched[ph->ntouched] = cell;
	ph->ntouched += ph->acc[cell] == 0;
	ph->acc[cell] += w;
}

/* Beer–Lambert over the slanted crossing of medium m: w ← w exp(−α d / |cos θ|), then Russian
 * roulette under the threshold (survive with probability w / threshold). Returns 1 if killed. */
HOT int absorb(const struct trace_ctx *cx, struct path *ph, struct gen *g, int m)
{
	const double al = cx->st.alpha[m];
	double w1;

	if (!(al > 0))
		return 0;
	w1 = ph->w * exp(-al / ph->a);
	ph->absorbed += ph->w - w1;
	ph->w = w1;
	if (w1 < cx->roulette) {
		if (g_uniform(g) * cx->roulette >= w1) {
			ph->w = 0;
			return 1;
		}
		ph->w = cx->roulette;
	}
	return 0;
}

/* After an event the ray is in medium m going `down`: move to the interface it meets next.
 * Returns 1 if the path ended (into the nucleus, or killed by roulette). */
HOT int move_on(const struct trace_ctx *cx, struct path *ph, struct gen *g, int m, int down)
{
	const int next = down ? m : m - 1;

	ph->down = down;
	if (next == ph->iface)
		return 0; /* it still faces the same rough interface */
	if (m == cx->last) {
		ph->nuc = ph->w;
		return 1;
	}
	if (absorb(cx, ph, g, m))
		return 1;
	ph->iface = next;
	return 0;
}

/* The K facets of one surface event, four to a vector: slopes σu, σg, cosines c_m and s_t (0
 * under total internal reflection), 1/|M|², the Fresnel reflectance and transmittance, and the
 * direction (v, he, hp) of the branch that may leave into the air. */
#define SURF_V (SUBSURFACE_MC_MAX_FACETS / NL)

struct surf {
	vf su[SURF_V], sg[SURF_V], cm[SURF_V], st[SURF_V], im2[SURF_V];
	vf R[SURF_V], T[SURF_V], v[SURF_V], he[SURF_V], hp[SURF_V];
};

#define SF(f, x, k) ((f)->x[(k) / NL][(k) % NL])

/* Draw K facets for the path's direction and their Fresnel factors (the walk's formulas, with
 * R itself rather than a decision); R = T = 0 past K. Returns Σ R_k. */
HOT double surf_draw(const struct trace_ctx *cx, const struct path *ph, struct gen *g, float eta,
		     float eta2, int mean, int K, struct surf *f)
{
	const vf a = v_bcast(ph->a), s = v_bcast(ph->s), sel = v_bcast(ph->sel), ve = v_bcast(eta);
	const float sig = cx->sigma;
	double sr = 0;

	for (int q = 0; q < (K + NL - 1) / NL; q++) {
		const vi inK = v_iota() + q * NL < K;
		vf u, gg, cm, m2, sn2, qt, st, R;
		vi tir;

		if (sig == 0) {
			u = gg = v_bcast(0);
		} else if (cx->paper) {
			for (int l = 0; l < NL; l++) {
				float ul, gl;

				facet_paper(g, sig, ph->a, ph->s, &ul, &gl);
				u[l] = ul;
				gg[l] = gl;
			}
		} else {
			v_facets(g, a, s, sig, inK, &u, &gg);
		}
		f->su[q] = sig * u;
		f->sg[q] = sig * gg;
		cm = a + s * f->su[q];
		m2 = 1 + f->su[q] * f->su[q] + f->sg[q] * f->sg[q];
		sn2 = m2 - cm * cm;
		qt = m2 - eta2 * v_sel(sn2 > 0, sn2, v_bcast(0));
		tir = ~(qt > 0);
		st = v_sqrt(v_sel(tir, v_bcast(0), qt));
		R = v_sel(tir, v_bcast(1), v_fresnel(ve, cm, st, sel, mean));
		R = v_sel(inK, R, v_bcast(0));
		f->cm[q] = cm;
		f->st[q] = st;
		f->im2[q] = 1 / m2;
		f->R[q] = R;
		f->T[q] = v_sel(inK, 1 - R, v_bcast(0));
		for (int l = 0; l < NL; l++)
			sr += R[l];
	}
	return sr;
}

/* Mirror directions of the facets, d' = d + 2 (−d·m̂) m̂ = d + 2 c_m M / |M|² (four at a time). */
HOT void surf_mirror(const struct path *ph, struct surf *f, int K)
{
	for (int q = 0; q < (K + NL - 1) / NL; q++) {
		const vf k = 2 * f->cm[q] * f->im2[q];

		f->he[q] = ph->s - k * f->su[q];
		f->hp[q] = -k * f->sg[q];
		f->v[q] = k - ph->a; /* > 0: turned back */
	}
}

/* Their refractions, t = η d + (η cos i − cos t) m̂ = η d + (η c_m − s_t) M / |M|². */
HOT void surf_refract(const struct path *ph, struct surf *f, int K, float eta)
{
	for (int q = 0; q < (K + NL - 1) / NL; q++) {
		const vf k = (eta * f->cm[q] - f->st[q]) * f->im2[q];

		f->he[q] = eta * ph->s - k * f->su[q];
		f->hp[q] = -k * f->sg[q];
		f->v[q] = eta * ph->a - k; /* > 0: onward */
	}
}

/* Facet k alone: its mirror direction and its refraction (as surf_mirror, surf_refract). */
HOT void facet_mirror_k(const struct path *ph, const struct surf *f, int k, float *v,
			float *he, float *hp)
{
	const float kk = 2 * SF(f, cm, k) * SF(f, im2, k);

	*he = ph->s - kk * SF(f, su, k);
	*hp = -kk * SF(f, sg, k);
	*v = kk - ph->a;
}

HOT void facet_refract_k(const struct path *ph, const struct surf *f, int k, float eta,
			 float *v, float *he, float *hp)
{
	const float kk = (eta * SF(f, cm, k) - SF(f, st, k)) * SF(f, im2, k);

	*he = eta * ph->s - kk * SF(f, su, k);
	*hp = -kk * SF(f, sg, k);
	*v = eta * ph->a - kk;
}

/* The index whose cumulative weight first exceeds t (t in [0, Σ w)); the last with w > 0 if
 * rounding leaves t past the sum. */
static int pick(vf *w, int n, double t)
{
	double acc = 0;
	int last = -1;

	for (int k = 0; k < n; k++) {
		const float wk = w[k / NL][k % NL];

		if (wk > 0) {
			acc += wk;
			last = k;
			if (t < acc)
				return k;
		}
	}
	return last;
}

/* Spread w f_k / Σ f over the facets' directions (v, he, hp) that leave (v > 0); zero their
 * f_k and return the share Σ f of those that do not (they head back into the surface). */
HOT double surf_deposit(const struct trace_ctx *cx, struct path *ph, struct surf *f, vf *fk,
			double sum, int K)
{
	const double wn = ph->w / sum;
	double stay = 0, out = 0;

	for (int q = 0; q < (K + NL - 1) / NL; q++) {
		/* the horizontal directions in the stack's frame: e he + e⊥ hp */
		const vf hx = ph->zr * f->he[q] - ph->zi * f->hp[q];
		const vf hy = ph->zi * f->he[q] + ph->zr * f->hp[q];

		for (int l = 0; l < NL; l++) {
			if (!(fk[q][l] > 0))
				continue;
			if (__builtin_expect(f->v[q][l] > 0, 1)) {
				const double wk = wn * fk[q][l];

				deposit(ph, out_cell(cx, f->v[q][l], hx[l], hy[l]), wk);
				out += wk;
				fk[q][l] = 0;
			} else {
				stay += fk[q][l];
			}
		}
	}
	ph->refl += out;
	return stay;
}

/* The path meets the air interface from below (medium 1): K facets decide and share out the
 * exit (see subsurface_mc.h). Returns 1 if the path ended. Not inlined: about one path in four
 * comes here. */
static __attribute__((noinline)) int exit_event(const struct trace_ctx *cx, struct path *ph,
						 struct gen *g, int mean)
{
	const struct iface *f0 = &cx->st.ifc[0];
	const float eta = f0->eta[1], eta2 = f0->eta2[1];
	/* a steep ray (c = σ tan θ >= 1/8, past the critical angle at σ = 0.1) is all but
	 * trapped, and its facets need the rejection sampler: one facet (the choice of K depends
	 * on the ray alone, so the estimate stays unbiased) */
	const int K = 8 * cx->sigma * ph->s >= ph->a ? 1 : cx->kx;
	struct surf f;
	float v, he, hp;
	double sr, t;
	int k;

	sr = surf_draw(cx, ph, g, eta, eta2, mean, K, &f);
	t = g_uniform(g) * K;
	if (t < sr) {
		/* reflect back into the stack along facet k (k in proportion to R_k) */
		k = pick(f.R, K, t);
		ph->tir += SF(&f, st, k) == 0;
		facet_mirror_k(ph, &f, k, &v, &he, &hp);
		set_direction(ph, v, he, hp);
		return move_on(cx, ph, g, 1, v > 0);
	} else {
		/* refract out: w T_k / Σ T along every facet that leaves; those heading back into
		 * the surface carry their share on as one path */
		double stot = 0, stay;

		for (int q = 0; q < (K + NL - 1) / NL; q++)
			for (int l = 0; l < NL; l++)
				stot += f.T[q][l];
		surf_refract(ph, &f, K, eta);
		stay = surf_deposit(cx, ph, &f, f.T, stot, K);
		if (!(stay > 0))
			return 1;
		k = pick(f.T, K, g_uniform(g) * stay);
		ph->w *= stay / stot;
		facet_refract_k(ph, &f, k, eta, &v, &he, &hp);
		set_direction(ph, v, he, hp);
		ph->down = 1; /* in the air, heading down onto interface 0 again */
		return 0;
	}
}

/* The first event: the path meets the air interface from above; K facets decide and share out
 * the surface reflection. Returns 1 if the path ended. */
static __attribute__((noinline)) int entry_event(const struct trace_ctx *cx, struct path *ph,
						  struct gen *g, int mean)
{
	const struct iface *f0 = &cx->st.ifc[0];
	const float eta = f0->eta[0], eta2 = f0->eta2[0];
	const int K = cx->ke;
	struct surf f;
	float v, he, hp;
	double sr, t;
	int k;

	sr = surf_draw(cx, ph, g, eta, eta2, mean, K, &f);
	t = g_uniform(g) * K;
	if (t < sr) {
		/* reflect: w R_k / Σ R along every mirror direction that leaves */
		double stay;

		surf_mirror(ph, &f, K);
		stay = surf_deposit(cx, ph, &f, f.R, sr, K);
		if (!(stay > 0))
			return 1;
		k = pick(f.R, K, g_uniform(g) * stay);
		ph->w *= stay / sr;
		/* still in the air, heading down onto the surface (v <= 0: not turned back) */
		facet_mirror_k(ph, &f, k, &v, &he, &hp);
		set_direction(ph, v, he, hp);
		return 0;
	} else {
		/* refract in along facet k (k in proportion to T_k) */
		k = pick(f.T, K, t - sr);
		facet_refract_k(ph, &f, k, eta, &v, &he, &hp);
		set_direction(ph, v, he, hp);
		return move_on(cx, ph, g, 1, v > 0);
	}
}

/* One interface event of a path, the scalar walk: draw a facet, reflect with the Fresnel
 * probability, else refract, then move on. Returns 1 when the path has ended (its tallies are
 * in *ph). The surface is exit_event's; the inner interfaces usually run in lanes_event, which
 * has the same arithmetic in vectors.
 *
 * With M = (−σu, −σg, n_z) the unnormalised facet normal, c_m = −d·M = |M| cos i > 0 and
 * |M|² = 1 + σ²(u² + g²): |M|² cos² t = |M|² − η² (|M|² − c_m²), so the TIR test needs no root;
 * s_t = |M| cos t is the one root; the Fresnel ratios are homogeneous in (c_m, s_t), and U < r²
 * is decided as U b² < a² (b > 0), without a division; the refraction
 * η d + (η cos i − cos t) m̂ = η d + (η c_m − s_t) M / |M|² and the mirror d + 2 c_m M / |M|²
 * share the one division 1/|M|². In the ray's frame d = (s, 0, ∓a), so the new direction is
 * (s − k σu, −k σg) horizontally and a ∓ k vertically. */
HOT int walk_event(const struct trace_ctx *cx, struct path *ph, struct gen *g, const int paper,
		   const int mean)
{
	const struct iface *f = &cx->st.ifc[ph->iface];
	int m, down;

	if (ph->ev >= cx->max_events) {
		ph->cap = ph->w;
		return 1;
	}
	ph->ev++;
	if (f->same) {
		m = ph->down ? ph->iface + 1 : ph->iface;
		down = ph->down;
	} else if (ph->iface == 0 && !ph->down) {
		return exit_event(cx, ph, g, mean);
	} else {
		const int up = !ph->down;
		const float eta = f->eta[up], eta2 = f->eta2[up], a = ph->a, s = ph->s;
		float u, gg, su, sg, cm, m2, im2, sn2, qt, k, v, he, hp;
		int refl;

		facet_one(g, cx->sigma, paper, a, s, &u, &gg);
		su = cx->sigma * u;
		sg = cx->sigma * gg;
		cm = a + s * su;
		m2 = 1 + su * su + sg * sg;
		im2 = 1 / m2;
		sn2 = m2 - cm * cm; /* |M|² sin² i */
		if (sn2 < 0)
			sn2 = 0;        /* cos i <= 1 */
		qt = m2 - eta2 * sn2; /* |M|² cos² t */
		if (qt <= 0) {
			ph->tir++;
			refl = 1;
		} else {
			const float st = sqrtf(qt), U = u24(g_u32(g));

			if (mean) {
				float na = eta * cm - st, da = eta * cm + st;
				float nb = cm - eta * st, db = cm + eta * st;
				float da2 = da * da, db2 = db * db;

				refl = 2 * U * da2 * db2 < na * na * db2 + nb * nb * da2;
			} else {
				float A = 1 + ph->sel * (eta - 1), B = eta - ph->sel * (eta - 1);
				float na = A * cm - B * st, da = A * cm + B * st;

				refl = U * da * da < na * na;
			}
			if (!refl) {
				k = (eta * cm - st) * im2;
				he = eta * s - k * su;
				v = eta * a - k;
				m = ph->down ? ph->iface + 1 : ph->iface;
				down = v > 0 ? ph->down : !ph->down;
			}
		}
		if (refl) {
			k = 2 * cm * im2;
			he = s - k * su;
			v = k - a;
			m = ph->down ? ph->iface : ph->iface + 1;
			down = v > 0 ? !ph->down : ph->down;
		}
		hp = -k * sg;
		set_direction(ph, v, he, hp);
		/* Both maps keep |d| = 1 up to rounding (a refraction scales |d|² − 1 by η², and the
		 * η² telescope along a path), so one Newton step of 1/√|d|² every 8th event keeps
		 * it there. */
		if ((ph->ev & 7) == 0) {
			float r = 1.5f - 0.5f * (ph->a * ph->a + ph->s * ph->s);
			float z = 1.5f - 0.5f * (ph->zr * ph->zr + ph->zi * ph->zi);

			ph->a *= r;
			ph->s *= r;
			ph->zr *= z;
			ph->zi *= z;
		}
	}
	if (m == 0 && !down) {
		/* leaving into the air from above the surface (a re-entry that reflected) */
		deposit(ph, out_cell(cx, ph->a, ph->s * ph->zr, ph->s * ph->zi), ph->w);
		ph->refl += ph->w;
		return 1;
	}
	return move_on(cx, ph, g, m, down);
}

/* Start path number i (within its row): the entry event. Returns 1 if it already ended. */
HOT int path_start(const struct trace_ctx *cx, struct path *ph, struct gen *g, uint64_t i,
		   const int paper, const int mean)
{
	const enum subsurface_mc_pol pol = cx->p->pol;

	ph->a = cx->cos0;
	ph->s = cx->sin0;
	ph->zr = 1;
	ph->zi = 0;
	ph->sel = pol == SUBSURFACE_MC_POL_SPLIT ? (float)((i & 1) == 0)
		  : pol == SUBSURFACE_MC_POL_S  ? 1.0f
						 : 0.0f;
	ph->iface = 0;
	ph->down = 1;
	ph->ev = 0;
	ph->tir = 0;
	ph->w = 1;
	ph->absorbed = ph->refl = ph->nuc = ph->cap = 0;
	if (cx->st.ifc[0].same)
		return walk_event(cx, ph, g, paper, mean);
	ph->ev = 1;
	return entry_event(cx, ph, g, mean);
}

/* Tally one value x >= 0 into fixed-point sums (x and x²). */
static inline void tally(int64_t *sum1, int64_t *sum2, double x)
{
	/* x >= 0: round half up by truncation */
	*sum1 += (int64_t)(x * FIXED_SCALE + 0.5);
	if (sum2)
		*sum2 += (int64_t)(x * x * FIXED_SCALE + 0.5);
}

/* A finished path: its per-bin totals and row tallies, in fixed point. */
static void path_finish(struct path *ph, int max_events, int64_t *bins, int64_t *row)
{
	for (int i = 0; i < ph->ntouched; i++) {
		const int c = ph->touched[i];

		tally(&bins[2 * c], &bins[2 * c + 1], ph->acc[c]);
		ph->acc[c] = 0;
	}
	ph->ntouched = 0;
	tally(&row[TALLY_REFL1], &row[TALLY_REFL2], ph->refl);
	tally(&row[TALLY_NUC1], &row[TALLY_NUC2], ph->nuc);
	tally(&row[TALLY_ABS1], &row[TALLY_ABS2], ph->absorbed);
	tally(&row[TALLY_CAP1], NULL, ph->cap);
	tally(&row[TALLY_TOT1], &row[TALLY_TOT2], ph->refl + ph->nuc + ph->absorbed + ph->cap);
	row[TALLY_CAPPED_PATHS] += ph->cap > 0 || ph->ev >= max_events;
	row[TALLY_TIR] += ph->tir;
	row[TALLY_EVENTS] += ph->ev;
}

/* ---- Four paths at once. The common event — a path at an inner interface (aragonite ↔
 * organic, and organic → nucleus) — is the same arithmetic for every path, so four paths run it
 * side by side; a lane whose next step is anything else (the air surface, ending a path gone
 * into the nucleus, the event cap) steps out to the scalar walk for it. */
struct lanes {
	vf a, s, zr, zi, sel;  /* the hot part of struct path, lane l in element l */
	vi iface, down, ev, tir, live;
	struct path ph[NL];     /* the rest; the hot part too while a lane runs scalar */
};

HOT void lane_get(struct lanes *L, int l)
{
	struct path *ph = &L->ph[l];

	ph->a = L->a[l];
	ph->s = L->s[l];
	ph->zr = L->zr[l];
	ph->zi = L->zi[l];
	ph->sel = L->sel[l];
	ph->iface = L->iface[l];
	ph->down = L->down[l];
	ph->ev = L->ev[l];
	ph->tir = L->tir[l];
}

HOT void lane_put(struct lanes *L, int l, int live)
{
	const struct path *ph = &L->ph[l];

	L->a[l] = ph->a;
	L->s[l] = ph->s;
	L->zr[l] = ph->zr;
	L->zi[l] = ph->zi;
	L->sel[l] = ph->sel;
	L->iface[l] = ph->iface;
	L->down[l] = ph->down;
	L->ev[l] = ph->ev;
	L->tir[l] = ph->tir;
	L->live[l] = -live;
}

/* The lanes that need the scalar walk for their next event (as a mask). */
HOT vi lanes_special(const struct trace_ctx *cx, const struct lanes *L)
{
	if (!cx->vec)
		return L->live;
	return (L->iface == 0) | (L->iface == cx->last_vec) | (L->ev >= cx->max_events);
}

/* walk_event's inner-interface event for all four lanes (the same formulas, in vectors; what
 * it leaves in lanes not in act is discarded): odd interfaces have aragonite above, even ones
 * organic, so η = n_a / n_o exactly when the interface's parity equals `down`; the last one
 * has the nucleus below (a path sent into it is left at interface "last", ended by the scalar
 * step). No absorption here (vector mode is off with it). */
HOT void lanes_event(const struct trace_ctx *cx, struct lanes *L, struct gen *G, vi act,
		     int renorm, const int mean)
{
	const vf a = L->a, s = L->s, zr = L->zr, zi = L->zi, zero = v_bcast(0);
	const float sig = cx->sigma;
	const vi ao = (L->iface & 1) == L->down, on = L->iface == cx->last - 1;
	const vf eta = v_sel(on, v_bcast(cx->eta_on),
			     v_sel(ao, v_bcast(cx->eta_ao), v_bcast(cx->eta_oa)));
	const vf eta2 = v_sel(on, v_bcast(cx->eta2_on),
			      v_sel(ao, v_bcast(cx->eta2_ao), v_bcast(cx->eta2_oa)));
	vf u, gg, su, sg, cm, m2, im2, sn2, qt, st, U, kt, kr, k, he, hp, v, s2, sn, is, na, ns;
	vf nzr, nzi;
	vi tir, refl, turn, r01, m, down;
	struct gen g = *G; /* in registers for the event */

	v_facets(&g, a, s, sig, act, &u, &gg);
	U = u24v(g_vec(&g));
	*G = g;
	su = sig * u;
	sg = sig * gg;
	cm = a + s * su;
	m2 = 1 + su * su + sg * sg;
	im2 = 1 / m2;
	sn2 = m2 - cm * cm;
	qt = m2 - eta2 * v_sel(sn2 < 0, zero, sn2);
	tir = qt <= 0;
	st = v_sqrt(v_sel(tir, zero, qt));
	if (mean) {
		const vf fa = eta * cm - st, da = eta * cm + st, fb = cm - eta * st, db = cm + eta * st;
		const vf da2 = da * da, db2 = db * db;

		refl = tir | (2 * U * da2 * db2 < fa * fa * db2 + fb * fb * da2);
	} else {
		const vf A = 1 + L->sel * (eta - 1), B = eta - L->sel * (eta - 1);
		const vf fa = A * cm - B * st, da = A * cm + B * st;

		refl = tir | (U * da * da < fa * fa);
	}
	kt = (eta * cm - st) * im2;
	kr = 2 * cm * im2;
	k = v_sel(refl, kr, kt);
	he = v_sel(refl, s, eta * s) - k * su;
	hp = -k * sg;
	v = v_sel(refl, kr - a, eta * a - kt);
	s2 = he * he + hp * hp;
	sn = v_sqrt(s2);
	is = 1 / sn;
	turn = s2 > 0;
	nzr = v_sel(turn, zr * (he * is) - zi * (hp * is), zr);
	nzi = v_sel(turn, zr * (hp * is) + zi * (he * is), zi);
	na = v_abs(v);
	ns = sn;
	if (renorm) {
		const vf rr = 1.5f - 0.5f * (na * na + ns * ns);
		const vf rz = 1.5f - 0.5f * (nzr * nzr + nzi * nzi);

		na *= rr;
		ns *= rr;
		nzr *= rz;
		nzi *= rz;
	}
	r01 = refl & 1;
	m = L->iface + (L->down ^ r01);
	down = L->down ^ r01 ^ ((v <= 0) & 1);
	L->a = na;
	L->s = ns;
	L->zr = nzr;
	L->zi = nzi;
	L->down = down;
	L->iface = m - 1 + down; /* the medium's lower or upper interface */
	L->ev += 1;
	L->tir += tir & 1;
}

/* A lane's scalar step: end a path the lanes sent into the nucleus, else walk_event. */
HOT int lane_step(const struct trace_ctx *cx, struct path *ph, struct gen *g, const int paper,
		  const int mean)
{
	if (ph->iface == cx->last) {
		ph->nuc = ph->w;
		return 1;
	}
	return walk_event(cx, ph, g, paper, mean);
}

/* Per-thread scratch: each lane's per-bin accumulator. */
struct lane_buf {
	double *acc[NL];
	int *touched[NL];
};

/* Start the next paths in lane l until one is still running (finishing those that end at
 * once); the lane dies when the chunk has none left. */
HOT void lane_refill(const struct trace_ctx *cx, struct lanes *L, int l, struct gen *g,
		     uint64_t *next, uint64_t end, int64_t *bins, int64_t *row, const int paper,
		     const int mean)
{
	while (*next < end) {
		if (!path_start(cx, &L->ph[l], g, (*next)++, paper, mean)) {
			lane_put(L, l, 1);
			return;
		}
		path_finish(&L->ph[l], cx->max_events, bins, row);
	}
	lane_put(L, l, 0);
}

/* Paths [first, end) of one chunk, four at a time: lanes take the next path in order as
 * theirs end, all drawing from the chunk's generator, so the order of draws is fixed by the
 * chunk alone. */
HOT void run_chunk(const struct trace_ctx *cx, struct rng *xs, uint64_t first, uint64_t end,
		   struct lane_buf *lb, int64_t *bins, int64_t *row, const int paper, const int mean)
{
	struct lanes L;
	struct gen G;
	uint64_t next = first;

	memset(&L, 0, sizeof(L));
	g_seed(&G, xs);
	for (int l = 0; l < NL; l++) {
		L.ph[l].acc = lb->acc[l];
		L.ph[l].touched = lb->touched[l];
		L.ph[l].ntouched = 0;
		lane_refill(cx, &L, l, &G, &next, end, bins, row, paper, mean);
	}
	for (unsigned it = 0; v_any(L.live); it++) {
		const vi spec = lanes_special(cx, &L), scal = spec & L.live;
		const int any_scal = v_any(scal);

		/* the lanes for the scalar walk step out first; the vector event then runs on all
		 * four (what it leaves in those lanes is overwritten as they step back in) */
		if (any_scal)
			for (int l = 0; l < NL; l++)
				if (scal[l])
					lane_get(&L, l);
		if (cx->vec)
			lanes_event(cx, &L, &G, L.live & ~spec, (it & 7) == 7, mean);
		if (any_scal) {
			for (int l = 0; l < NL; l++) {
				if (!scal[l])
					continue;
				if (lane_step(cx, &L.ph[l], &G, paper, mean)) {
					path_finish(&L.ph[l], cx->max_events, bins, row);
					lane_refill(cx, &L, l, &G, &next, end, bins, row, paper, mean);
				} else {
					lane_put(&L, l, 1);
				}
			}
		}
	}
}

/* The chunk runner specialised on the facet model and the polarisation mode. */
static void run_chunk_any(const struct trace_ctx *cx, struct rng *xs, uint64_t first,
			  uint64_t end, struct lane_buf *lb, int64_t *bins, int64_t *row)
{
	const int mean = cx->p->pol == SUBSURFACE_MC_POL_MEAN;

	if (cx->paper) {
		if (mean)
			run_chunk(cx, xs, first, end, lb, bins, row, 1, 1);
		else
			run_chunk(cx, xs, first, end, lb, bins, row, 1, 0);
	} else {
		if (mean)
			run_chunk(cx, xs, first, end, lb, bins, row, 0, 1);
		else
			run_chunk(cx, xs, first, end, lb, bins, row, 0, 0);
	}
}

static int stack_init(const struct subsurface_mc_params *p, struct stack *st)
{
	const struct nacre *n = &p->nacre;

	st->media = 2 * p->periods + 2;
	st->index = malloc(sizeof(double) * st->media);
	st->alpha = malloc(sizeof(double) * st->media);
	st->ifc = malloc(sizeof(*st->ifc) * (st->media - 1));
	if (!st->index || !st->alpha || !st->ifc) {
		free(st->index);
		free(st->alpha);
		free(st->ifc);
		return -ENOMEM;
	}
	st->index[0] = 1;
	st->alpha[0] = 0;
	for (int i = 1; i < st->media - 1; i++) {
		int arag = i % 2;

		st->index[i] = arag ? n->aragonite_index : n->organic_index;
		st->alpha[i] = arag ? p->absorb_aragonite_per_nm * n->aragonite_nm
				    : p->absorb_organic_per_nm * n->organic_nm;
	}
	st->index[st->media - 1] = n->nucleus_index;
	st->alpha[st->media - 1] = 0;
	/* per-interface constants, once per build rather than per event */
	for (int i = 0; i < st->media - 1; i++) {
		double a = st->index[i], b = st->index[i + 1];

		st->ifc[i].eta[0] = (float)(a / b);
		st->ifc[i].eta[1] = (float)(b / a);
		st->ifc[i].eta2[0] = (float)(a / b * (a / b));
		st->ifc[i].eta2[1] = (float)(b / a * (b / a));
		st->ifc[i].same = a == b;
	}
	return 0;
}

/* Mean and its standard error from fixed-point Σx and Σx² over n paths. For n = 1 the spread is
 * unknown: the conservative √(Σx²)/n (the error if the true mean were 0) is reported. */
static void mean_stderr(int64_t s1, int64_t s2, double n, double *mean, double *se)
{
	double m1 = s1 / FIXED_SCALE / n, m2 = s2 / FIXED_SCALE / n, var;

	*mean = m1;
	if (n < 2) {
		*se = sqrt(fabs(m2) / n);
		return;
	}
	var = m2 - m1 * m1;
	*se = sqrt((var > 0 ? var : 0) / (n - 1));
}

static void table_free_arrays(struct subsurface_mc_table *t)
{
	free(t->brdf);
	free(t->brdf_stderr);
	free(t->energy);
	t->brdf = t->brdf_stderr = NULL;
	t->energy = NULL;
}

static int table_alloc(const struct subsurface_mc_params *p, struct subsurface_mc_table *t)
{
	size_t cells = (size_t)p->theta_in_count * p->theta_out_bins * p->phi_out_bins;

	memset(t, 0, sizeof(*t));
	t->params = *p;
	t->brdf = calloc(cells, sizeof(double));
	t->brdf_stderr = calloc(cells, sizeof(double));
	t->energy = calloc(p->theta_in_count, sizeof(*t->energy));
	if (!t->brdf || !t->brdf_stderr || !t->energy) {
		table_free_arrays(t);
		return -ENOMEM;
	}
	return 0;
}

static void ctx_free(struct trace_ctx *cx)
{
	free(cx->st.index);
	free(cx->st.alpha);
	free(cx->st.ifc);
	free(cx->cedge);
	free(cx->jtab);
	free(cx->pedge);
	free(cx->ktab);
}

static void lane_buf_free(struct lane_buf *lb)
{
	for (int l = 0; l < NL; l++) {
		free(lb->acc[l]);
		free(lb->touched[l]);
	}
}

static int lane_buf_alloc(struct lane_buf *lb, size_t slice)
{
	int ok = 1;

	for (int l = 0; l < NL; l++) {
		lb->acc[l] = calloc(slice, sizeof(double));
		lb->touched[l] = malloc(sizeof(int) * (slice + 1)); /* deposit writes one past */
		ok = ok && lb->acc[l] && lb->touched[l];
	}
	return ok ? 0 : -ENOMEM;
}

/* The bins of one θ_in row from its integer sums. */
static void row_finish(const struct subsurface_mc_params *p, int a, const int64_t *bins,
		       const int64_t *row, struct subsurface_mc_table *t)
{
	const int nj = p->theta_out_bins, nk = p->phi_out_bins;
	const double n = (double)p->samples, dphi = M_PI / nk;
	struct subsurface_mc_energy *e = &t->energy[a];

	for (int j = 0; j < nj; j++) {
		double lo = j * 0.5 * M_PI / nj, hi = (j + 1) * 0.5 * M_PI / nj;
		/* ∫ cos θ dω over the bin and its mirror half: Δφ (sin² hi − sin² lo) */
		double proj = dphi * (sin(hi) * sin(hi) - sin(lo) * sin(lo));

		for (int k = 0; k < nk; k++) {
			size_t b = (size_t)j * nk + k;
			int cell = subsurface_mc_cell(p, a, j, k);
			double mean, se;

			mean_stderr(bins[2 * b], bins[2 * b + 1], n, &mean, &se);
			t->brdf[cell] = mean / proj;
			t->brdf_stderr[cell] = se / proj;
		}
	}
	mean_stderr(row[TALLY_REFL1], row[TALLY_REFL2], n, &e->reflected, &e->reflected_stderr);
	mean_stderr(row[TALLY_NUC1], row[TALLY_NUC2], n, &e->nucleus, &e->nucleus_stderr);
	mean_stderr(row[TALLY_ABS1], row[TALLY_ABS2], n, &e->absorbed, &e->absorbed_stderr);
	mean_stderr(row[TALLY_TOT1], row[TALLY_TOT2], n, &e->total, &e->total_stderr);
	e->capped = row[TALLY_CAP1] / FIXED_SCALE / n;
	e->capped_paths = (double)row[TALLY_CAPPED_PATHS];
	e->tir_events = (double)row[TALLY_TIR];
	e->mean_events = row[TALLY_EVENTS] / n;
}

int subsurface_mc_build(const struct subsurface_mc_params *p, struct subsurface_mc_table *t)
{
	struct trace_ctx cx = { .p = p };
	const int nj = p->theta_out_bins, nk = p->phi_out_bins;
	const size_t slice = (size_t)nj * nk;
	int64_t *bins = NULL, row[TALLY_COUNT];
	uint64_t chunks;
	int ret, fail = 0;

	if (subsurface_mc_params_validate(p))
		return -EINVAL;
	pthread_once(&zig_once, zig_init);
	ret = stack_init(p, &cx.st);
	if (ret)
		return ret;
	cx.sigma = (float)p->sigma;
	cx.last = cx.st.media - 1;
	cx.max_events = p->max_events;
	cx.nj = nj;
	cx.nk = nk;
	/* with flat facets the K facets are one: the plain walk */
	cx.ke = cx.sigma > 0 ? p->entry_facets : 1;
	cx.kx = cx.sigma > 0 ? p->exit_facets : 1;
	cx.paper = p->facet == SUBSURFACE_MC_FACET_PAPER;
	cx.roulette = p->roulette_threshold;
	{
		const double na = p->nacre.aragonite_index, no = p->nacre.organic_index;

		cx.eta_ao = (float)(na / no);
		cx.eta_oa = (float)(no / na);
		cx.eta2_ao = (float)(na / no * (na / no));
		cx.eta2_oa = (float)(no / na * (no / na));
		const double nn = p->nacre.nucleus_index;

		/* the vector lanes: visible facets, no absorption, distinct inner indices; the
		 * nucleus interface too when its indices differ (its "index" past the last
		 * interface marks a path gone into the nucleus, which the scalar step ends) */
		cx.vec = !cx.paper && !(p->absorb_aragonite_per_nm > 0) &&
			 !(p->absorb_organic_per_nm > 0) && na != no;
		cx.last_vec = nn != no ? cx.last : cx.last - 1;
		cx.eta_on = (float)(no / nn);
		cx.eta2_on = (float)(no / nn * (no / nn));
	}
	ret = bins_init(&cx);
	if (ret)
		goto out;
	ret = table_alloc(p, t);
	if (ret)
		goto out;
	bins = malloc(sizeof(int64_t) * 2 * slice);
	if (!bins) {
		ret = -ENOMEM;
		goto out;
	}
	chunks = (p->samples + SUBSURFACE_MC_CHUNK - 1) / SUBSURFACE_MC_CHUNK;

	for (int a = 0; a < p->theta_in_count && !fail; a++) {
		const double th_rad = p->theta_in_deg[a] * M_PI / 180;

		cx.cos0 = (float)cos(th_rad);
		cx.sin0 = (float)sin(th_rad);
		memset(bins, 0, sizeof(int64_t) * 2 * slice);
		memset(row, 0, sizeof(row));
#pragma omp parallel
		{
			int64_t *my_bins = calloc(2 * slice, sizeof(int64_t));
			int64_t my_row[TALLY_COUNT] = { 0 };
			struct lane_buf lb;
			int ok = lane_buf_alloc(&lb, slice) == 0 && my_bins;

			if (!ok) {
#pragma omp atomic write
				fail = 1;
			}
#pragma omp for schedule(dynamic, 1)
			for (uint64_t c = 0; c < chunks; c++) {
				struct rng rng;
				uint64_t first = c * SUBSURFACE_MC_CHUNK, end = first + SUBSURFACE_MC_CHUNK;

				if (!ok)
					continue;
				if (end > p->samples)
					end = p->samples;
				rng_stream(&rng, p->seed, (uint64_t)a << 32 | c);
				run_chunk_any(&cx, &rng, first, end, &lb, my_bins, my_row);
			}
			/* integer sums: the same whatever the order the threads arrive in */
#pragma omp critical
			{
				if (ok) {
					for (size_t i = 0; i < 2 * slice; i++)
						bins[i] += my_bins[i];
					for (int i = 0; i < TALLY_COUNT; i++)
						row[i] += my_row[i];
				}
			}
			free(my_bins);
			lane_buf_free(&lb);
		}
		if (fail)
			break;
		row_finish(p, a, bins, row, t);
	}
	if (fail)
		ret = -ENOMEM;
out:
	free(bins);
	ctx_free(&cx);
	if (ret)
		table_free_arrays(t);
	return ret;
}

void subsurface_mc_table_free(struct subsurface_mc_table *t)
{
	table_free_arrays(t);
}

int subsurface_mc_out_cells(const struct subsurface_mc_params *p, int n, const double (*d)[3],
			    int *cell)
{
	struct trace_ctx cx = { .p = p, .nj = p->theta_out_bins, .nk = p->phi_out_bins };
	int ret;

	if (subsurface_mc_params_validate(p) || n < 0)
		return -EINVAL;
	for (int i = 0; i < n; i++)
		if (!(d[i][2] > 0))
			return -EINVAL;
	ret = bins_init(&cx);
	for (int i = 0; i < n && !ret; i++)
		cell[i] = out_cell(&cx, (float)d[i][2], (float)d[i][0], (float)d[i][1]);
	ctx_free(&cx);
	return ret;
}

static void mc_cache_key(const struct subsurface_mc_params *p, struct table_cache_key *key)
{
	table_cache_key_init(key, "ssmc", SUBSURFACE_MC_VERSION);
	table_cache_key_add_double(key, p->nacre.aragonite_index);
	table_cache_key_add_double(key, p->nacre.aragonite_nm);
	table_cache_key_add_double(key, p->nacre.organic_index);
	table_cache_key_add_double(key, p->nacre.organic_nm);
	table_cache_key_add_double(key, p->nacre.nucleus_index);
	table_cache_key_add_u64(key, (uint64_t)p->periods);
	table_cache_key_add_double(key, p->sigma);
	table_cache_key_add_double(key, p->absorb_aragonite_per_nm);
	table_cache_key_add_double(key, p->absorb_organic_per_nm);
	table_cache_key_add_double(key, p->roulette_threshold);
	table_cache_key_add_u64(key, (uint64_t)p->max_events);
	table_cache_key_add_u64(key, (uint64_t)p->facet);
	table_cache_key_add_u64(key, (uint64_t)p->pol);
	table_cache_key_add_u64(key, (uint64_t)p->entry_facets);
	table_cache_key_add_u64(key, (uint64_t)p->exit_facets);
	table_cache_key_add_u64(key, (uint64_t)p->theta_in_count);
	for (int a = 0; a < p->theta_in_count; a++)
		table_cache_key_add_double(key, p->theta_in_deg[a]);
	table_cache_key_add_u64(key, (uint64_t)p->theta_out_bins);
	table_cache_key_add_u64(key, (uint64_t)p->phi_out_bins);
	table_cache_key_add_u64(key, p->samples);
	table_cache_key_add_u64(key, p->seed);
	table_cache_key_add_u64(key, SUBSURFACE_MC_CHUNK);
}

int subsurface_mc_table_get(const struct subsurface_mc_params *p, const char *cache_dir,
			    struct subsurface_mc_table *t, enum subsurface_mc_source *source,
			    int *store_error)
{
	struct table_cache_key key;
	size_t cells, ebytes, bytes;
	unsigned char *payload;
	int ret;

	*store_error = 0;
	*source = SUBSURFACE_MC_BUILT;
	if (!cache_dir)
		return subsurface_mc_build(p, t);
	if (subsurface_mc_params_validate(p))
		return -EINVAL;
	cells = (size_t)p->theta_in_count * p->theta_out_bins * p->phi_out_bins;
	ebytes = (size_t)p->theta_in_count * sizeof(struct subsurface_mc_energy);
	bytes = 2 * cells * sizeof(double) + ebytes;
	mc_cache_key(p, &key);
	payload = malloc(bytes);
	if (!payload)
		return -ENOMEM;
	ret = table_cache_load(cache_dir, "ssmc", &key, payload, bytes);
	if (ret == 0) {
		ret = table_alloc(p, t);
		if (!ret) {
			memcpy(t->brdf, payload, cells * sizeof(double));
			memcpy(t->brdf_stderr, payload + cells * sizeof(double),
			       cells * sizeof(double));
			memcpy(t->energy, payload + 2 * cells * sizeof(double), ebytes);
			*source = SUBSURFACE_MC_LOADED;
		}
		free(payload);
		return ret;
	}
	if (ret == -ESTALE || ret == -EBADMSG)
		*source = SUBSURFACE_MC_REBUILT;
	ret = subsurface_mc_build(p, t);
	if (ret) {
		free(payload);
		return ret;
	}
	memcpy(payload, t->brdf, cells * sizeof(double));
	memcpy(payload + cells * sizeof(double), t->brdf_stderr, cells * sizeof(double));
	memcpy(payload + 2 * cells * sizeof(double), t->energy, ebytes);
	*store_error = table_cache_store(cache_dir, "ssmc", &key, payload, bytes);
	free(payload);
	return 0;
}
