/* Nacre: the aragonite/organic lamellar stack of a pearl, and the two spectral tables the
 * renderer reads from it. See docs/model.md for the physics and the literature values. */
#ifndef PEARLRIG_NACRE_H
#define PEARLRIG_NACRE_H

#include <stdint.h>

#include "colour.h"
#include "film_stack.h"
#include "spectrum.h"

struct nacre {
	double aragonite_index;     /* tablets, c axis normal: ≈1.68 */
	double aragonite_nm;        /* mean tablet thickness */
	double aragonite_jitter_nm; /* tablet thickness standard deviation (disorder) */
	double organic_index;       /* conchiolin films: ≈1.43 */
	double organic_nm;          /* mean organic film thickness */
	double organic_jitter_nm;   /* organic film thickness standard deviation */
	int periods;                /* aragonite + organic pairs */
	double nucleus_index;       /* the bead or core under the nacre */
};

/* Akoya-like defaults (docs/model.md). */
void nacre_default(struct nacre *nacre);

/* Returns 0 or -EINVAL with a message naming the bad field into err. */
int nacre_validate(const struct nacre *nacre, char *err, size_t err_len);

/* The full stack as light from the air meets it: air | (aragonite organic)^periods | nucleus. */
int nacre_stack_from_air(const struct nacre *nacre, struct film_stack *stack);

/* The lamellae as seen from inside the outermost tablet (the luminous-body picture):
 * aragonite | (organic aragonite)^(periods−1) organic | nucleus. */
int nacre_stack_from_inside(const struct nacre *nacre, struct film_stack *stack);

/* How the layers' interference is modelled in the tables. */
enum nacre_table_mode {
	NACRE_TABLE_PARTIAL,    /* the nacre's disorder, `samples` realisations (default) */
	NACRE_TABLE_COHERENT,   /* no disorder: the mean stack, one coherent evaluation */
	NACRE_TABLE_INCOHERENT, /* intensities add (film_setup_incoherent): no interference */
};

/* How the tables are sampled. Angles run 0..90° inclusive in angle_count steps. */
struct nacre_table_spec {
	struct wavelength_grid grid;
	int angle_count;
	int samples;   /* disorder realisations averaged (partial coherence) */
	uint64_t seed;
	enum nacre_table_mode mode; /* default PARTIAL; samples and seed unused otherwise */
};

void nacre_table_spec_default(struct nacre_table_spec *spec);

struct nacre_tables {
	struct nacre nacre;
	struct nacre_table_spec spec;
	/* [angle * grid.count + i]: the luminous-body interference spectrum leaving toward a
	 * viewer at view angle θ_v from the surface normal: the lamellae's partially coherent
	 * reflectance at the internal angle asin(sin θ_v / n_aragonite), times the outer
	 * surface's transmittance at θ_v. Independent of where the light comes from. */
	double *body;
	/* [angle * grid.count + i]: the reflectance of the whole stack for light from the air at
	 * incidence angle θ_in, partially coherent per the nacre's disorder (coherent when the
	 * disorder is 0): the highlight's tint. */
	double *highlight;
};

enum nacre_tables_source { NACRE_TABLES_BUILT, NACRE_TABLES_LOADED, NACRE_TABLES_REBUILT };

/* Compute both tables. Returns 0, -EINVAL, -ENOMEM. */
int nacre_tables_build(const struct nacre *nacre, const struct nacre_table_spec *spec,
		       struct nacre_tables *tables);

/* Load the tables from cache_dir when a valid file for exactly these parameters is there,
 * else build them and store them (a store failure is not an error: *store_error says it).
 * cache_dir NULL: always build. *source says which happened (REBUILT: a stale or corrupt
 * file was found and replaced). */
int nacre_tables_get(const struct nacre *nacre, const struct nacre_table_spec *spec,
		     const char *cache_dir, struct nacre_tables *tables,
		     enum nacre_tables_source *source, int *store_error);

void nacre_tables_free(struct nacre_tables *tables);

/* The angle in degrees of table row a. */
double nacre_table_angle_deg(const struct nacre_table_spec *spec, int angle);

/* Reduce a table to colour for one light and observer: xyz[angle * 3 + c]. */
void nacre_table_to_xyz(const struct nacre_tables *tables, const double *table,
			const struct colour_weights *weights, double *xyz);

#endif
