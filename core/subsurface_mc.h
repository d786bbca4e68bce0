/* The accurate blur model: a Monte Carlo subsurface BRDF of the nacre stack (../shared/MODEL.md,
 * "The blur: two algorithms the paper compares", method 1).
 *
 * Geometry: planar media 0 = air (above), 1 .. 2P alternating aragonite, organic (P periods of
 * struct nacre, mean thicknesses; the thickness jitter is ignored), 2P + 1 = nucleus (below). A
 * path enters from the air travelling along d = (sin θ_in, 0, −cos θ_in). At every interface it
 * hits, a microfacet normal is drawn around the layer normal (Gaussian slopes of standard
 * deviation σ per axis, Beckmann m = √2 σ); Snell's law with the two real indices refracts; the
 * Fresnel reflectance R at the local angle decides: reflect with probability R, else refract
 * (weight unchanged); total internal reflection reflects. A reflected or refracted ray that still
 * points at the same interface hits it again (multiple scattering on the rough interface).
 * Interfaces between equal indices are crossed unchanged. Absorption (optional, per layer kind)
 * multiplies the weight by exp(−α d / |cos θ|) per crossing, with Russian roulette below a
 * weight threshold. A path ends leaving into the air (binned by its direction), entering the
 * nucleus (the body colour's share), killed by roulette, or at the event cap (counted as lost).
 *
 * Facets (enum subsurface_mc_facet): VISIBLE (default) draws the facet normal from the
 * distribution of visible normals, D(m) max(0, −d·m) / ∫ (Heitz & d'Eon 2014), exactly, by
 * rejection from Box–Muller slopes: it is the physical choice (a ray meets facets in proportion
 * to their projected area), conserves energy with the weight unchanged, and makes a single
 * interface's BRDF D G1(l) F / (4 cos θ_l cos θ_v), reciprocal wherever G1 ≈ 1. PAPER draws
 * from D(m) cos θ_m (the paper's Box–Muller tilt) and redraws back-facing facets: it also
 * conserves energy, but its BRDF carries cos θ_m / |d·m| in place of 1 / cos θ_l and is not
 * reciprocal (off by ≈ cos θ_in / cos θ_out).
 * (How they are drawn, same distributions: the slope normals come from an exact ziggurat in
 * place of Box–Muller; for c = σ tan θ_d < 1/8 the visible slope is drawn without rejection, a
 * normal's magnitude with a sign chosen with probability (1 ± c|u|)/2, whose missing mass is
 * below 10^−17; steeper rays keep the rejection sampler. See subsurface_mc.c.)
 *
 * Polarisation (enum subsurface_mc_pol): SPLIT (default) gives even-numbered paths the s and
 * odd-numbered paths the p Fresnel reflectance at every event (unpolarised light as the mean of
 * its two polarisations; exact for σ → 0, where it matches film_setup_incoherent, and ignoring
 * the rotation of the s/p basis on tilted facets otherwise); MEAN uses (R_s + R_p)/2 at every
 * event (a depolarising stack); S and P use one polarisation throughout.
 *
 * Bins: θ_out uniform in angle over [0°, 90°]; φ_out is the outgoing azimuth measured from the
 * mirror direction (φ_out = 0 on the specular side of the plane of incidence, 180° back toward
 * the light), folded to [0°, 180°] by the plane-of-incidence symmetry. The BRDF of a bin is its
 * binned weight / (N · ∫_bin cos θ dω) (the projected solid angle of both mirror halves), the
 * cosine-weighted mean of the BRDF over the bin.
 *
 * Determinism: paths run in chunks of SUBSURFACE_MC_CHUNK, chunk c of θ_in row a drawing from
 * rng_stream(seed, a << 32 | c); every path's contributions are rounded to 2^−32 fixed point and
 * summed as integers, so the table is bit-identical whatever the thread count. */
#ifndef PEARLRIG_SUBSURFACE_MC_H
#define PEARLRIG_SUBSURFACE_MC_H

#include <stdint.h>

#include "nacre.h"
#include "rng.h"

#define SUBSURFACE_MC_MAX_THETA_IN 32
#define SUBSURFACE_MC_MAX_BINS 1024   /* per angle */
#define SUBSURFACE_MC_MAX_SAMPLES 1000000000ull
#define SUBSURFACE_MC_CHUNK 1024

enum subsurface_mc_facet { SUBSURFACE_MC_FACET_VISIBLE, SUBSURFACE_MC_FACET_PAPER };
enum subsurface_mc_pol {
	SUBSURFACE_MC_POL_SPLIT,
	SUBSURFACE_MC_POL_MEAN,
	SUBSURFACE_MC_POL_S,
	SUBSURFACE_MC_POL_P,
};

struct subsurface_mc_params {
	struct nacre nacre;  /* indices, mean thicknesses and the nucleus index are used */
	int periods;         /* periods simulated, 1 .. nacre.periods */
	double sigma;        /* facet slope standard deviation per axis, >= 0 (0: flat) */
	double absorb_aragonite_per_nm; /* intensity absorption coefficients, >= 0 */
	double absorb_organic_per_nm;
	double roulette_threshold;      /* weight under which roulette plays, in (0, 1) */
	int max_events;                 /* interface hits per path before it counts as lost */
	enum subsurface_mc_facet facet;
	enum subsurface_mc_pol pol;
	int theta_in_count;
	double theta_in_deg[SUBSURFACE_MC_MAX_THETA_IN]; /* each in [0, 90) */
	int theta_out_bins;  /* uniform in angle over [0, 90°] */
	int phi_out_bins;    /* uniform over [0, 180°] */
	uint64_t samples;    /* paths per θ_in, 1 .. SUBSURFACE_MC_MAX_SAMPLES */
	uint64_t seed;
};

/* Energy bookkeeping for one θ_in, as fractions of the incident power (means over paths) with
 * their standard errors. reflected + nucleus + absorbed + capped = 1 within MC error. */
struct subsurface_mc_energy {
	double reflected, reflected_stderr;
	double nucleus, nucleus_stderr;
	double absorbed, absorbed_stderr;
	double capped;          /* weight of the paths stopped by the event cap */
	double total, total_stderr;
	double capped_paths;    /* counts (doubles so the struct caches as one array) */
	double tir_events;
	double mean_events;     /* interface hits per path */
};

struct subsurface_mc_table {
	struct subsurface_mc_params params;
	/* [(a * theta_out_bins + j) * phi_out_bins + k]: θ_in row a, θ_out bin j, φ_out bin k */
	double *brdf;        /* 1/sr */
	double *brdf_stderr; /* 1/sr */
	struct subsurface_mc_energy *energy; /* [a] */
};

enum subsurface_mc_source { SUBSURFACE_MC_BUILT, SUBSURFACE_MC_LOADED, SUBSURFACE_MC_REBUILT };

/* nacre_default with 10 periods, σ = 0.1, no absorption, threshold 0.01, cap 10000 events,
 * VISIBLE facets, SPLIT polarisation, θ_in = 0, 10, .., 80°, 40 × 24 bins, 10^5 paths, seed 1. */
void subsurface_mc_params_default(struct subsurface_mc_params *p);

/* Returns 0 or -EINVAL. */
int subsurface_mc_params_validate(const struct subsurface_mc_params *p);

/* Trace every path (OpenMP). Returns 0, -EINVAL, -ENOMEM. */
int subsurface_mc_build(const struct subsurface_mc_params *p, struct subsurface_mc_table *t);

/* From cache_dir when a valid file for exactly these parameters is there, else build and store
 * (a store failure only sets *store_error). cache_dir NULL: always build. */
int subsurface_mc_table_get(const struct subsurface_mc_params *p, const char *cache_dir,
			    struct subsurface_mc_table *t, enum subsurface_mc_source *source,
			    int *store_error);

void subsurface_mc_table_free(struct subsurface_mc_table *t);

static inline int subsurface_mc_cell(const struct subsurface_mc_params *p, int a, int j, int k)
{
	return (a * p->theta_out_bins + j) * p->phi_out_bins + k;
}

/* Centre of θ_out bin j and of φ_out bin k, degrees. */
double subsurface_mc_theta_out_deg(const struct subsurface_mc_params *p, int j);
double subsurface_mc_phi_out_deg(const struct subsurface_mc_params *p, int k);
/* The bin holding an outgoing direction (θ, φ folded), clamped to the table. */
int subsurface_mc_theta_bin(const struct subsurface_mc_params *p, double theta_deg);
int subsurface_mc_phi_bin(const struct subsurface_mc_params *p, double phi_deg);

/* One facet normal m (unit, facing the incoming ray: m·d < 0) for a ray of unit direction d
 * meeting an interface whose layer normal is ±z, with slope deviation sigma. Exposed for tests. */
void subsurface_mc_sample_facet(struct rng *rng, double sigma, enum subsurface_mc_facet facet,
				const double d[3], double m[3]);

/* Fresnel power reflectances for s and p at one interface, from index n1 into n2 at local
 * incidence cosine cos_i (Born & Wolf §1.5.2); both 1 under total internal reflection. */
void subsurface_mc_fresnel(double n1, double n2, double cos_i, double *rs, double *rp);

#endif
