/* Monte Carlo subsurface BRDF of the nacre stack. See subsurface_mc.h and ../shared/MODEL.md. */
#include "subsurface_mc.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "table_cache.h"

#define SUBSURFACE_MC_VERSION 1u
#define TWO_PI 6.283185307179586476925286766559
#define FIXED_SCALE 4294967296.0 /* 2^32: per-path contributions in fixed point */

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

/* Slope component u (in units of σ) along the ray's horizontal direction, from the visible
 * density φ(u) max(0, 1 + c u) (Heitz & d'Eon 2014 restricted to the Gaussian slope model):
 * rejection from the mixture φ(u) + c |u| φ(u) ≥ φ(u)(1 + c u)^+, whose parts are a normal and a
 * two-sided Rayleigh of masses 1 and c √(2/π). Acceptance ≥ 1/2. g0 is a first normal draw. */
static double visible_slope(struct rng *rng, double c, double g0)
{
	const double mass2 = c * 0.79788456080286535588; /* c ∫|u| φ(u) du */
	double u;

	for (;;) {
		if (rng_uniform(rng) * (1 + mass2) < mass2) {
			u = sqrt(-2 * log(rng_uniform_pos(rng))); /* Rayleigh(1), either sign */
			if (rng_uniform(rng) < 0.5)
				u = -u;
		} else if (isfinite(g0)) {
			u = g0; /* the caller's Box–Muller normal serves the first normal draw */
			g0 = NAN;
		} else {
			u = rng_gaussian(rng);
		}
		if (u >= 0 || rng_uniform(rng) * (1 - c * u) < 1 + c * u)
			return u;
	}
}

/* Box–Muller (MODEL.md): tan θ_m = σ √(−2 ln R1), φ_m = 2π R2 → slopes (σ g0, σ g1). */
static inline void box_muller(struct rng *rng, double *g0, double *g1)
{
	double r = sqrt(-2 * log(rng_uniform_pos(rng))), ph = TWO_PI * rng_uniform(rng);

	*g0 = r * cos(ph);
	*g1 = r * sin(ph);
}

void subsurface_mc_sample_facet(struct rng *rng, double sigma, enum subsurface_mc_facet facet,
				const double d[3], double m[3])
{
	double nz = d[2] < 0 ? 1 : -1, adz = fabs(d[2]), dp = hypot(d[0], d[1]);
	double p, q, g0, g1, inv;

	if (sigma == 0) {
		m[0] = m[1] = 0;
		m[2] = nz;
		return;
	}
	if (facet == SUBSURFACE_MC_FACET_PAPER) {
		/* D cos θ_m, redrawn while −d·m ∝ |d_z| + d_x p + d_y q <= 0 (back-facing) */
		do {
			box_muller(rng, &g0, &g1);
			p = sigma * g0;
			q = sigma * g1;
		} while (!(adz + d[0] * p + d[1] * q > 0));
	} else {
		/* −d·m ∝ |d_z| (1 + c u), u the slope along e = d_⊥/|d_⊥| over σ, c = σ tan θ_d */
		double ex = 1, ey = 0, c, se;

		box_muller(rng, &g0, &g1);
		if (dp > 0) {
			ex = d[0] / dp;
			ey = d[1] / dp;
			c = adz > 0 ? sigma * dp / adz : 1e300;
			if (c > 1e12)
				c = 1e12;
			g0 = visible_slope(rng, c, g0);
		}
		se = sigma * g0;
		p = se * ex - sigma * g1 * ey;
		q = se * ey + sigma * g1 * ex;
	}
	/* m ∝ (−p, −q, n_z): the facet of slopes (p, q) on the interface facing the ray */
	inv = 1 / sqrt(1 + p * p + q * q);
	m[0] = -p * inv;
	m[1] = -q * inv;
	m[2] = nz * inv;
}

struct stack {
	int media;          /* 2P + 2 */
	double *index;      /* [media] */
	double *alpha;      /* [media] absorption per nm × thickness (optical depth at normal) */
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

/* One path; adds to bins[2 * cell] (Σw, Σw²) and row tallies. */
static void trace_path(const struct trace_ctx *cx, struct rng *rng, double theta_in_rad,
		       int polarisation, int64_t *bins, int64_t *row)
{
	const struct subsurface_mc_params *p = cx->p;
	const double *idx = cx->st.index, *alpha = cx->st.alpha;
	const int last = cx->st.media - 1;
	double d[3] = { sin(theta_in_rad), 0, -cos(theta_in_rad) }, m[3];
	double w = 1, absorbed = 0, refl = 0, nuc = 0, cap = 0;
	int medium = 0, iface = 0, ev, tir = 0;

	for (ev = 0;; ev++) {
		int other = medium == iface ? iface + 1 : iface, next;
		double n1 = idx[medium], n2 = idx[other];

		if (ev >= p->max_events) {
			cap = w;
			break;
		}
		if (n1 == n2) {
			medium = other;
		} else {
			double ci, rs, rp, R, eta, s2t, len;

			subsurface_mc_sample_facet(rng, p->sigma, p->facet, d, m);
			ci = -(d[0] * m[0] + d[1] * m[1] + d[2] * m[2]);
			if (ci > 1)
				ci = 1;
			eta = n1 / n2;
			s2t = eta * eta * (1 - ci * ci);
			if (s2t >= 1) {
				R = 1;
				tir++;
			} else {
				subsurface_mc_fresnel(n1, n2, ci, &rs, &rp);
				R = polarisation == 0 ? rs : polarisation == 1 ? rp : 0.5 * (rs + rp);
			}
			if (R >= 1 || rng_uniform(rng) < R) {
				/* mirror about m: d' = d + 2 (−d·m) m */
				for (int c = 0; c < 3; c++)
					d[c] += 2 * ci * m[c];
			} else {
				/* Snell in vector form: t = η d + (η cos i − cos t) m */
				double f = eta * ci - sqrt(1 - s2t);

				for (int c = 0; c < 3; c++)
					d[c] = eta * d[c] + f * m[c];
				medium = other;
			}
			len = 1 / sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
			for (int c = 0; c < 3; c++)
				d[c] *= len;
		}
		/* the interface the ray meets next: the medium's lower one going down, else upper */
		next = d[2] < 0 ? medium : medium - 1;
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
			double w1 = w * exp(-alpha[medium] / fabs(d[2]));

			absorbed += w - w1;
			w = w1;
			if (w < p->roulette_threshold) {
				/* Russian roulette: survive with probability w / threshold */
				if (rng_uniform(rng) * p->roulette_threshold >= w) {
					w = 0;
					break;
				}
				w = p->roulette_threshold;
			}
		}
		iface = next;
	}
	if (refl > 0) {
		double th = acos(d[2] > 1 ? 1 : d[2]), ph = fabs(atan2(d[1], d[0]));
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
	row[TALLY_CAPPED_PATHS] += cap > 0 || ev >= p->max_events;
	row[TALLY_TIR] += tir;
	row[TALLY_EVENTS] += ev;
}

static int stack_init(const struct subsurface_mc_params *p, struct stack *st)
{
	const struct nacre *n = &p->nacre;

	st->media = 2 * p->periods + 2;
	st->index = malloc(sizeof(double) * st->media);
	st->alpha = malloc(sizeof(double) * st->media);
	if (!st->index || !st->alpha) {
		free(st->index);
		free(st->alpha);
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
				uint64_t first = c * SUBSURFACE_MC_CHUNK, end = first + SUBSURFACE_MC_CHUNK;

				if (!my_bins)
					continue;
				if (end > p->samples)
					end = p->samples;
				rng_stream(&rng, p->seed, (uint64_t)a << 32 | c);
				for (uint64_t i = first; i < end; i++) {
					int pol = p->pol == SUBSURFACE_MC_POL_SPLIT ? (int)(i & 1)
						  : p->pol == SUBSURFACE_MC_POL_S   ? 0
						  : p->pol == SUBSURFACE_MC_POL_P   ? 1
										    : 2;

					trace_path(&cx, &rng, th_rad, pol, my_bins, my_row);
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
