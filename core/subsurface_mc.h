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
 * place of Box–Muller, in single precision; for c = σ tan θ_d < 1/8 the visible slope is drawn
 * without rejection, a normal's magnitude with a sign chosen with probability (1 ± c|u|)/2,
 * whose missing mass is below 10^−17; steeper rays keep the rejection sampler. See
 * subsurface_mc.c.)
 *
 * The outer surface (entry_facets, exit_facets = K): where a path meets the air interface — on
 * entry, and each time it comes back up to it from below — K facets are drawn (independent, of
 * the same distribution) in place of one. The path's fate is decided once with their mean
 * Fresnel factor: it reflects with probability Σ R_k / K (and goes on along the mirror
 * direction of facet k, drawn in proportion to R_k), else it refracts (on entry it goes on along
 * the refraction of facet k, drawn in proportion to T_k = 1 − R_k). The energy that leaves into the air — on entry the surface
 * reflection, on exit the refraction out — is not sent along one direction but spread over the
 * K directions in proportion to their factors (w R_k / Σ R, w T_k / Σ T) and binned there. This
 * is unbiased (every bin's expected tally is the one-facet walk's), keeps each path's balance
 * exact (what it deposits plus what it carries on is its weight), and removes most of the
 * binning noise: the last refraction's spread is what scatters light over the broad part of
 * the BRDF. A direction among the K that refracts (or reflects) but heads back into the surface
 * carries its share on as the path (one of them, drawn by share). K = 1 is the plain one-facet
 * walk; a steep ray (c >= 1/8, trapped past the critical angle at σ = 0.1) exits with one facet,
 * a choice made from the ray alone, so it costs no bias. Defaults: 4 on entry, 32 on exit.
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
 * Standard errors come from each path's own total per bin (its K shares summed first), so they
 * stay the spread of independent per-path values.
 *
 * Arithmetic: a planar stack makes the walk one in depth, of the direction (|cos θ|, sin θ) in
 * the ray's own frame, the azimuth carried only as the unit horizontal direction that binning
 * needs; single precision (energies and tallies double). Four paths run the common event (an
 * interface below the surface) side by side in vector registers (GCC vector extensions: SSE,
 * NEON, or plain C), the surface's events run for their path alone; all draw from four
 * xoshiro128** generators run side by side, seeded per chunk. (Absorption, PAPER facets or equal
 * aragonite and organic indices run every event alone.)
 *
 * Determinism: paths run in chunks of SUBSURFACE_MC_CHUNK, chunk c of θ_in row a seeding its
 * generators from rng_stream(seed, a << 32 | c), its paths taken in order by the four lanes, so
 * the order of all draws is fixed by the chunk; every path's contributions are rounded to 2^−32
 * fixed point and summed as integers, so the table is bit-identical whatever the thread count. */
#ifndef PEARLRIG_SUBSURFACE_MC_H
#define PEARLRIG_SUBSURFACE_MC_H

#include <stdint.h>

#include "nacre.h"
#include "rng.h"

#define SUBSURFACE_MC_MAX_THETA_IN 32
#define SUBSURFACE_MC_MAX_BINS 1024   /* per angle */
#define SUBSURFACE_MC_MAX_SAMPLES 1000000000ull
#define SUBSURFACE_MC_CHUNK 1024
#define SUBSURFACE_MC_MAX_FACETS 256 /* entry_facets, exit_facets */
#define SUBSURFACE_MC_ENTRY_FACETS 4 /* the defaults */
#define SUBSURFACE_MC_EXIT_FACETS 32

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
	int entry_facets;    /* facets drawn for the outer surface on entry, 1 .. MAX_FACETS */
	int exit_facets;     /* ... and for each exit through it; 1 and 1: the plain walk */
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
 * VISIBLE facets, SPLIT polarisation, ENTRY_FACETS / EXIT_FACETS facets at the surface,
 * θ_in = 0, 10, .., 80°, 40 × 24 bins, 10^5 paths, seed 1. */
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
 * meeting an interface whose layer normal is ±z, with slope deviation sigma, by the build's
 * sampler (its generators seeded from eight draws of *rng). Exposed for tests. */
void subsurface_mc_sample_facet(struct rng *rng, double sigma, enum subsurface_mc_facet facet,
				const double d[3], double m[3]);

/* The cells (j * phi_out_bins + k) into which the build's table lookup (no acos / atan2) bins
 * n unit directions d leaving into the air (d_z > 0). Exposed for tests. Returns 0, -EINVAL
 * (bad params or a d_z <= 0), -ENOMEM. */
int subsurface_mc_out_cells(const struct subsurface_mc_params *p, int n, const double (*d)[3],
			    int *cell);

/* Fresnel power reflectances for s and p at one interface, from index n1 into n2 at local
 * incidence cosine cos_i (Born & Wolf §1.5.2); both 1 under total internal reflection. */
void subsurface_mc_fresnel(double n1, double n2, double cos_i, double *rs, double *rp);

#endif
