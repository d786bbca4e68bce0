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

#include "table_cache.h"

#define SUBSURFACE_MC_VERSION 2u /* 2: ziggurat normals, inlined RNG (another stream) */
#define TWO_PI 6.283185307179586476925286766559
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

/* ---- Random numbers: rng.h's inline xoshiro256** on a local copy of the state, which the
 * compiler keeps in registers for a whole chunk of paths. */

/* Uniform in [0, 1) and in (0, 1] from the top 53 bits of a draw whose low bits serve
 * elsewhere (the ziggurat's block index and sign). */
HOT double u53(uint64_t r)
{
	return (double)(r >> 11) * 0x1.0p-53;
}

HOT double u53_pos(uint64_t r)
{
	return (double)((r >> 11) + 1) * 0x1.0p-53;
}

/* Standard normal by the ziggurat (Marsaglia & Tsang 2000, in the form of Doornik 2005,
 * "An improved ziggurat method to generate normal random samples": 128 blocks of equal area V,
 * the layer index from bits independent of the uniform, an exact wedge test and Marsaglia's
 * exact tail beyond R). An exact method: one draw and one multiply for ≈ 98.8 % of samples,
 * no log / sqrt / sincos. */
#define ZIG_C 128
#define ZIG_R 3.4426198558966514 /* R and V solved so the top block closes (to 5e-15) */
#define ZIG_V 9.9125630353364812e-3

static double zig_x[ZIG_C + 1], zig_ratio[ZIG_C];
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
	for (int i = 0; i < ZIG_C; i++)
		zig_ratio[i] = zig_x[i + 1] / zig_x[i];
}

static __attribute__((noinline, cold)) double zig_slow(struct rng *x, double u, unsigned i)
{
	for (;;) {
		double v, f0, f1;

		if (i == 0) {
			/* Marsaglia (1964) tail beyond R */
			double a, b;

			do {
				a = log(rng_uniform_pos(x)) / ZIG_R;
				b = log(rng_uniform_pos(x));
			} while (-2 * b < a * a);
			return u < 0 ? a - ZIG_R : ZIG_R - a;
		}
		/* wedge between blocks i and i + 1: accept under the density */
		v = u * zig_x[i];
		f0 = exp(-0.5 * (zig_x[i] * zig_x[i] - v * v));
		f1 = exp(-0.5 * (zig_x[i + 1] * zig_x[i + 1] - v * v));
		if (f1 + rng_uniform(x) * (f0 - f1) < 1)
			return v;
		{
			uint64_t r = rng_next(x);

			u = 2 * u53(r) - 1;
			i = (unsigned)r & (ZIG_C - 1);
			if (fabs(u) < zig_ratio[i])
				return u * zig_x[i];
		}
	}
}

HOT double normal_ziggurat(struct rng *x)
{
	uint64_t r = rng_next(x);
	double u = 2 * u53(r) - 1; /* top 53 bits */
	unsigned i = (unsigned)r & (ZIG_C - 1); /* low 7 bits, unused by u */

	if (__builtin_expect(fabs(u) < zig_ratio[i], 1))
		return u * zig_x[i];
	{
		/* the rare path works on a copy, so that *x never has its address taken */
		struct rng t = *x;
		double v = zig_slow(&t, u, i);

		*x = t;
		return v;
	}
}

/* Slope component u (in units of σ) along the ray's horizontal direction, from the visible
 * density φ(u) max(0, 1 + c u) (Heitz & d'Eon 2014 restricted to the Gaussian slope model):
 * rejection from the mixture φ(u) + c |u| φ(u) ≥ φ(u)(1 + c u)^+, whose parts are a normal and a
 * two-sided Rayleigh of masses 1 and c √(2/π). Acceptance ≥ 1/2. The acceptance test
 * U (1 + c|u|) < 1 + c u is written U (1 − c u) < 1 + c u: the same for u < 0, always true for
 * u >= 0, so one branch-free test serves both signs. */
HOT double visible_slope(struct rng *x, double c)
{
	const double mass2 = c * 0.79788456080286535588; /* c ∫|u| φ(u) du */

	for (;;) {
		double u;

		if (rng_uniform(x) * (1 + mass2) < mass2) {
			uint64_t r = rng_next(x);

			u = sqrt(-2 * log(u53_pos(r))); /* Rayleigh(1); its sign from bit 0 */
			if (r & 1)
				u = -u;
		} else {
			u = normal_ziggurat(x);
		}
		if (__builtin_expect(rng_uniform(x) * (1 - c * u) < 1 + c * u, 1))
			return u;
	}
}

/* A facet for the ray d (unit) on an interface of layer normal ±z: the slopes (p, q) of
 * M = (−p, −q, n_z) (n_z = +1 for a ray going down, −1 going up), with c_m = −d·M =
 * |d_z| + d_x p + d_y q and |M|² = 1 + p² + q².
 *
 * VISIBLE: the slope u (over σ) along e = d_⊥/|d_⊥| has density ∝ φ(u)(1 + c u)^+, c = σ tan θ_d,
 * and the slope across e is an independent normal. For c < 1/8 (8 σ |d_⊥| < |d_z|, the common
 * case) u is drawn without rejection: a = |normal|, then u = +a with probability
 * min(1, (1 + c a)/2), else −a. That density is φ(u)(1 + c u)^+ exactly for u <= 1/c and
 * 2 φ(u) above; the missing mass ∫_{1/c}^∞ φ(u)(c u − 1) du = c φ(1/c) − Q(1/c) is below 10^−17
 * for 1/c >= 8, under the 2^−53 resolution of the uniforms, so this is the same distribution to
 * the precision of the generator. It needs one uniform and no division (the test is made as
 * 2 U |d_z| < |d_z| + σ |d_⊥| a). Steeper rays use the exact rejection sampler visible_slope.
 * In the rotated frame c_m = |d_z| + σ |d_⊥| u and |M|² = 1 + σ² (u² + g²) need no 1/|d_⊥|. */
HOT void facet_slopes(struct rng *x, double sigma, enum subsurface_mc_facet facet, double dx,
		      double dy, double adz, double *pp, double *qq, double *cmp, double *m2p)
{
	double p, q;

	if (sigma == 0) {
		*pp = *qq = 0;
		*cmp = adz;
		*m2p = 1;
		return;
	}
	if (facet == SUBSURFACE_MC_FACET_PAPER) {
		/* D cos θ_m (Box–Muller's pair of normals, here by the ziggurat), redrawn while
		 * −d·m ∝ |d_z| + d_x p + d_y q <= 0 (back-facing) */
		do {
			p = sigma * normal_ziggurat(x);
			q = sigma * normal_ziggurat(x);
		} while (!(adz + dx * p + dy * q > 0));
		*cmp = adz + dx * p + dy * q;
		*m2p = 1 + p * p + q * q;
	} else {
		double g1 = normal_ziggurat(x), dp2 = dx * dx + dy * dy, ex = 1, ey = 0, u, sdp = 0, se, sg;

		if (dp2 > 0) {
			double dp = sqrt(dp2), idp;

			sdp = sigma * dp;
			if (8 * sdp < adz) {
				double a = fabs(normal_ziggurat(x));

				/* ± a without a branch (the sign is a fair-ish coin) */
				u = a * (double)(2 * (2 * rng_uniform(x) * adz < adz + sdp * a) - 1);
			} else {
				double c = adz > 0 ? sdp / adz : 1e12;

				u = visible_slope(x, c > 1e12 ? 1e12 : c);
			}
			idp = 1 / dp;
			ex = dx * idp;
			ey = dy * idp;
		} else {
			u = normal_ziggurat(x);
		}
		se = sigma * u;
		sg = sigma * g1;
		p = se * ex - sg * ey;
		q = se * ey + sg * ex;
		*cmp = adz + sdp * u;
		*m2p = 1 + se * se + sg * sg;
	}
	*pp = p;
	*qq = q;
}

void subsurface_mc_sample_facet(struct rng *rng, double sigma, enum subsurface_mc_facet facet,
				const double d[3], double m[3])
{
	double nz = d[2] < 0 ? 1 : -1, p, q, cm, m2, inv;
	struct rng x;

	pthread_once(&zig_once, zig_init);
	x = *rng;
	facet_slopes(&x, sigma, facet, d[0], d[1], fabs(d[2]), &p, &q, &cm, &m2);
	*rng = x;
	(void)cm;
	/* m ∝ (−p, −q, n_z): the facet of slopes (p, q) on the interface facing the ray */
	inv = 1 / sqrt(m2);
	m[0] = -p * inv;
	m[1] = -q * inv;
	m[2] = nz * inv;
}

/* Interface i separates media i (above) and i + 1 (below); [0] going down, [1] going up. */
struct iface {
	double eta[2];  /* n_from / n_to */
	double eta2[2];
	int same;       /* equal indices: crossed unchanged */
};

struct stack {
	int media;          /* 2P + 2 */
	double *index;      /* [media] */
	double *alpha;      /* [media] absorption per nm × thickness (optical depth at normal) */
	struct iface *ifc;  /* [media − 1] */
};

struct trace_ctx {
	const struct subsurface_mc_params *p;
	struct stack st;
	double dtheta_bin, dphi_bin; /* bins per radian */
};

/* Tally one value into fixed-point sums (x and x²). */
static inline void tally(int64_t *sum1, int64_t *sum2, double x)
{
	*sum1 += (int64_t)llrint(x * FIXED_SCALE);
	if (sum2)
		*sum2 += (int64_t)llrint(x * x * FIXED_SCALE);
}

/* One path; adds to bins[2 * cell] (Σw, Σw²) and row tallies. polarisation: 0 s, 1 p, 2 mean.
 *
 * Per event, with M = (−p, −q, n_z) the unnormalised facet normal, c_m = −d·M = |M| cos i > 0
 * and |M|² = 1 + p² + q²: |M|² cos² t = |M|² − η² (|M|² − c_m²), so the TIR test needs no root;
 * s_t = |M| cos t is the one root; the Fresnel ratios are homogeneous, so
 * r = (A c_m − B s_t)/(A c_m + B s_t) with (A, B) = (η, 1) for s and (1, η) for p (s and p share
 * the cosines), and U < r² is decided as U b² < a² (b > 0), without a division; the refraction
 * η d + (η cos i − cos t) m̂ = η d + (η c_m − s_t) M / |M|² and the mirror d + 2 c_m M / |M|²
 * share the one division 1/|M|². */
HOT void trace_path(const struct trace_ctx *cx, struct rng *x, double theta_in_rad,
			      int polarisation, int64_t *bins, int64_t *row)
{
	const struct subsurface_mc_params *p = cx->p;
	const struct iface *ifc = cx->st.ifc;
	const double *alpha = cx->st.alpha;
	const double sigma = p->sigma;
	const enum subsurface_mc_facet facet = p->facet;
	const int last = cx->st.media - 1, max_events = p->max_events, mean = polarisation == 2;
	const double sel = polarisation == 0 ? 1 : 0; /* s: A = η, B = 1; p: A = 1, B = η */
	double dx = sin(theta_in_rad), dy = 0, dz = -cos(theta_in_rad);
	double w = 1, absorbed = 0, refl = 0, nuc = 0, cap = 0;
	int medium = 0, iface = 0, ev, tir = 0;

	for (ev = 0;; ev++) {
		const int up = medium != iface; /* medium == iface: above the interface, going down */
		const struct iface *f = &ifc[iface];
		int next;

		if (ev >= max_events) {
			cap = w;
			break;
		}
		if (f->same) {
			medium = up ? iface : iface + 1;
		} else {
			const double eta = f->eta[up], eta2 = f->eta2[up];
			const double nz = dz < 0 ? 1 : -1, adz = fabs(dz);
			double pp, qq, cm, m2, im2, sn2, qt, k;

			facet_slopes(x, sigma, facet, dx, dy, adz, &pp, &qq, &cm, &m2);
			im2 = 1 / m2;
			sn2 = m2 - cm * cm; /* |M|² sin² i */
			if (sn2 < 0)
				sn2 = 0; /* cos i <= 1 */
			qt = m2 - eta2 * sn2; /* |M|² cos² t */
			if (qt <= 0) {
				tir++;
				goto reflect;
			} else {
				const double st = sqrt(qt); /* |M| cos t; c_m = |M| cos i */
				double u = rng_uniform(x);
				int refl_now;

				if (mean) {
					double na = eta * cm - st, da = eta * cm + st;
					double nb = cm - eta * st, db = cm + eta * st;
					double da2 = da * da, db2 = db * db;

					refl_now = 2 * u * da2 * db2 < na * na * db2 + nb * nb * da2;
				} else {
					double A = 1 + sel * (eta - 1), B = eta - sel * (eta - 1);
					double na = A * cm - B * st, da = A * cm + B * st;

					refl_now = u * da * da < na * na;
				}
				if (refl_now)
					goto reflect;
				/* Snell in vector form: t = η d + (η cos i − cos t) m̂, m̂ = M / |M| */
				k = (eta * cm - st) * im2;
				dx = eta * dx - k * pp;
				dy = eta * dy - k * qq;
				dz = eta * dz + k * nz;
				medium = up ? iface : iface + 1;
				goto renorm;
			}
reflect:
			/* mirror about m̂: d' = d + 2 (−d·m̂) m̂ = d + 2 c_m M / |M|² */
			k = 2 * cm * im2;
			dx -= k * pp;
			dy -= k * qq;
			dz += k * nz;
renorm:
			/* Both maps keep |d| = 1 up to rounding (a refraction scales |d|² − 1 by η², and
			 * the η² telescope along a path), so one Newton step of 1/√|d|² every 8th
			 * event keeps it there, off the chain of the other events. */
			if ((ev & 7) == 7) {
				double r2 = dx * dx + dy * dy + dz * dz;

				k = 1.5 - 0.5 * r2;
				dx *= k;
				dy *= k;
				dz *= k;
			}
		}
		/* the interface the ray meets next: the medium's lower one going down, else upper */
		next = dz < 0 ? medium : medium - 1;
		if (next == iface)
			continue; /* it still faces the same rough interface */
		if (next < 0) {
			refl = w;
			break;
		}
		if (medium == last) {
			nuc = w;
			break;
		}
		if (alpha[medium] > 0) {
			/* Beer–Lambert over the slanted crossing: w ← w exp(−α d / |cos θ|) */
			double w1 = w * exp(-alpha[medium] / fabs(dz));

			absorbed += w - w1;
			w = w1;
			if (w < p->roulette_threshold) {
				/* Russian roulette: survive with probability w / threshold */
				if (rng_uniform(x) * p->roulette_threshold >= w) {
					w = 0;
					break;
				}
				w = p->roulette_threshold;
			}
		}
		iface = next;
	}
	if (refl > 0) {
		double th = acos(dz > 1 ? 1 : dz), ph = fabs(atan2(dy, dx));
		int j = (int)(th * cx->dtheta_bin), k = (int)(ph * cx->dphi_bin), cell;

		j = j >= p->theta_out_bins ? p->theta_out_bins - 1 : j;
		k = k >= p->phi_out_bins ? p->phi_out_bins - 1 : k;
		cell = j * p->phi_out_bins + k;
		tally(&bins[2 * cell], &bins[2 * cell + 1], refl);
	}
	tally(&row[TALLY_REFL1], &row[TALLY_REFL2], refl);
	tally(&row[TALLY_NUC1], &row[TALLY_NUC2], nuc);
	tally(&row[TALLY_ABS1], &row[TALLY_ABS2], absorbed);
	tally(&row[TALLY_CAP1], NULL, cap);
	tally(&row[TALLY_TOT1], &row[TALLY_TOT2], refl + nuc + absorbed + cap);
	row[TALLY_CAPPED_PATHS] += cap > 0 || ev >= max_events;
	row[TALLY_TIR] += tir;
	row[TALLY_EVENTS] += ev;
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

		st->ifc[i].eta[0] = a / b;
		st->ifc[i].eta[1] = b / a;
		st->ifc[i].eta2[0] = st->ifc[i].eta[0] * st->ifc[i].eta[0];
		st->ifc[i].eta2[1] = st->ifc[i].eta[1] * st->ifc[i].eta[1];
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
	ret = table_alloc(p, t);
	if (ret)
		goto out;
	bins = malloc(sizeof(int64_t) * 2 * slice);
	if (!bins) {
		ret = -ENOMEM;
		goto out;
	}
	cx.dtheta_bin = nj / (0.5 * M_PI);
	cx.dphi_bin = nk / M_PI;
	chunks = (p->samples + SUBSURFACE_MC_CHUNK - 1) / SUBSURFACE_MC_CHUNK;

	for (int a = 0; a < p->theta_in_count && !fail; a++) {
		const double th_rad = p->theta_in_deg[a] * M_PI / 180;

		memset(bins, 0, sizeof(int64_t) * 2 * slice);
		memset(row, 0, sizeof(row));
#pragma omp parallel
		{
			int64_t *my_bins = calloc(2 * slice, sizeof(int64_t));
			int64_t my_row[TALLY_COUNT] = { 0 };

			if (!my_bins) {
#pragma omp atomic write
				fail = 1;
			}
#pragma omp for schedule(dynamic, 1)
			for (uint64_t c = 0; c < chunks; c++) {
				struct rng rng;
				struct rng x;
				uint64_t first = c * SUBSURFACE_MC_CHUNK, end = first + SUBSURFACE_MC_CHUNK;

				if (!my_bins)
					continue;
				if (end > p->samples)
					end = p->samples;
				rng_stream(&rng, p->seed, (uint64_t)a << 32 | c);
				x = rng; /* the state lives in registers for the chunk */
				for (uint64_t i = first; i < end; i++) {
					int pol = p->pol == SUBSURFACE_MC_POL_SPLIT ? (int)(i & 1)
						  : p->pol == SUBSURFACE_MC_POL_S   ? 0
						  : p->pol == SUBSURFACE_MC_POL_P   ? 1
										    : 2;

					trace_path(&cx, &x, th_rad, pol, my_bins, my_row);
				}
			}
			/* integer sums: the same whatever the order the threads arrive in */
#pragma omp critical
			{
				if (my_bins)
					for (size_t i = 0; i < 2 * slice; i++)
						bins[i] += my_bins[i];
				for (int i = 0; i < TALLY_COUNT; i++)
					row[i] += my_row[i];
			}
			free(my_bins);
		}
		if (fail)
			break;

		{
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
			mean_stderr(row[TALLY_REFL1], row[TALLY_REFL2], n, &e->reflected,
				    &e->reflected_stderr);
			mean_stderr(row[TALLY_NUC1], row[TALLY_NUC2], n, &e->nucleus,
				    &e->nucleus_stderr);
			mean_stderr(row[TALLY_ABS1], row[TALLY_ABS2], n, &e->absorbed,
				    &e->absorbed_stderr);
			mean_stderr(row[TALLY_TOT1], row[TALLY_TOT2], n, &e->total, &e->total_stderr);
			e->capped = row[TALLY_CAP1] / FIXED_SCALE / n;
			e->capped_paths = (double)row[TALLY_CAPPED_PATHS];
			e->tir_events = (double)row[TALLY_TIR];
			e->mean_events = row[TALLY_EVENTS] / n;
		}
	}
	if (fail)
		ret = -ENOMEM;
out:
	free(bins);
	free(cx.st.index);
	free(cx.st.alpha);
	free(cx.st.ifc);
	if (ret)
		table_free_arrays(t);
	return ret;
}

void subsurface_mc_table_free(struct subsurface_mc_table *t)
{
	table_free_arrays(t);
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
