#include "nacre.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "film.h"
#include "rng.h"
#include "table_cache.h"

#define NACRE_TABLE_VERSION 1

void nacre_default(struct nacre *nacre)
{
	/* Omori 1948 (lamina 0.36 µm), Ozaki et al. 2022 (Akoya matched at 360 nm, organic
	 * 20 nm), Salman et al. 2021 (organic 25 ± 10 nm, n 1.43). */
	*nacre = (struct nacre){
		.aragonite_index = 1.68,
		.aragonite_nm = 360.0,
		.aragonite_jitter_nm = 30.0,
		.organic_index = 1.43,
		.organic_nm = 20.0,
		.organic_jitter_nm = 5.0,
		.periods = 1000,
		.nucleus_index = 1.53,
	};
}

int nacre_validate(const struct nacre *n, char *err, size_t err_len)
{
	const char *bad = NULL;

	if (!(n->aragonite_index >= 1.0 && n->aragonite_index <= 3.0))
		bad = "aragonite index must be in [1, 3]";
	else if (!(n->organic_index >= 1.0 && n->organic_index <= 3.0))
		bad = "organic index must be in [1, 3]";
	else if (!(n->nucleus_index >= 1.0 && n->nucleus_index <= 3.0))
		bad = "nucleus index must be in [1, 3]";
	else if (!(n->aragonite_nm > 0.0 && n->aragonite_nm <= 5000.0))
		bad = "aragonite thickness must be in (0, 5000] nm";
	else if (!(n->organic_nm >= 0.0 && n->organic_nm <= 1000.0))
		bad = "organic thickness must be in [0, 1000] nm";
	else if (!(n->aragonite_jitter_nm >= 0.0 && n->aragonite_jitter_nm <= n->aragonite_nm))
		bad = "aragonite disorder must be in [0, aragonite thickness] nm";
	else if (!(n->organic_jitter_nm >= 0.0 && n->organic_jitter_nm <= 1000.0))
		bad = "organic disorder must be in [0, 1000] nm";
	else if (!(n->periods >= 1 && n->periods <= FILM_STACK_MAX_LAYERS / 2))
		bad = "periods must be in [1, 500000]";
	if (!bad)
		return 0;
	snprintf(err, err_len, "%s", bad);
	return -EINVAL;
}

/* Layers of the nacre stack, ambient side first, and each layer's thickness disorder σ.
 * From the air: (aragonite organic)^periods. From inside the outer tablet:
 * organic (aragonite organic)^(periods−1). */
static int nacre_layers(const struct nacre *n, int from_inside, struct film_stack *stack,
			double **sigma_out)
{
	int count = 2 * n->periods - (from_inside ? 1 : 0);
	double *sigma = NULL;
	int ret = 0;

	if (from_inside)
		film_stack_init(stack, n->aragonite_index, n->nucleus_index);
	else
		film_stack_init(stack, 1.0, n->nucleus_index);
	if (sigma_out) {
		sigma = malloc(sizeof(*sigma) * count);
		if (!sigma)
			return -ENOMEM;
	}
	for (int j = 0; j < count && !ret; j++) {
		int organic = (j % 2 == 0) == from_inside;

		ret = film_stack_add_layer(stack, organic ? n->organic_index : n->aragonite_index,
					   organic ? n->organic_nm : n->aragonite_nm);
		if (sigma)
			sigma[j] = organic ? n->organic_jitter_nm : n->aragonite_jitter_nm;
	}
	if (ret) {
		free(sigma);
		film_stack_free(stack);
		return ret;
	}
	if (sigma_out)
		*sigma_out = sigma;
	return 0;
}

int nacre_stack_from_air(const struct nacre *n, struct film_stack *stack)
{
	return nacre_layers(n, 0, stack, NULL);
}

int nacre_stack_from_inside(const struct nacre *n, struct film_stack *stack)
{
	return nacre_layers(n, 1, stack, NULL);
}

void nacre_table_spec_default(struct nacre_table_spec *spec)
{
	wavelength_grid_init(&spec->grid, 380.0, 780.0, 5.0);
	spec->angle_count = 46;
	spec->samples = 32;
	spec->seed = 1;
	spec->mode = NACRE_TABLE_PARTIAL;
}

double nacre_table_angle_deg(const struct nacre_table_spec *spec, int angle)
{
	return spec->angle_count > 1 ? 90.0 * angle / (spec->angle_count - 1) : 0.0;
}

/* Partial coherence with a per-layer disorder: the coherent unpolarised reflectance averaged
 * over realisations whose thicknesses are drawn from N(d_j, σ_j²), clamped at 0. The same
 * realisations (streams 0..samples−1 of the seed) serve every angle and wavelength, so a
 * table is smooth in angle and reproducible whatever the thread count. */
static int disordered_reflectance(const struct film_stack *stack, const double *sigma,
				  const struct nacre_table_spec *spec, int samples,
				  double theta_rad, double *out)
{
	const int count = spec->grid.count;
	struct film_setup setup;
	double *d = malloc(sizeof(*d) * (stack->layer_count + 1));
	int ret;

	if (!d)
		return -ENOMEM;
	ret = film_setup_init(&setup, stack, theta_rad);
	if (ret)
		goto out_free_d;
	for (int i = 0; i < count; i++)
		out[i] = 0.0;
	if (spec->mode == NACRE_TABLE_INCOHERENT) {
		/* Katsidis & Siapkas 2002: the intensity recursion (docs/model.md) */
		for (int i = 0; i < count; i++) {
			struct film_rt rt[2];

			film_setup_incoherent(&setup, wavelength_grid_nm(&spec->grid, i), rt);
			out[i] = 0.5 * (rt[0].R + rt[1].R);
		}
		samples = 0;
	}
	for (int s = 0; s < samples; s++) {
		struct rng rng;

		rng_stream(&rng, spec->seed, (uint64_t)s);
		for (int j = 0; j < stack->layer_count; j++) {
			double sj = spec->mode == NACRE_TABLE_COHERENT ? 0.0 : sigma[j];
			double x = stack->layers[j].thickness_nm + sj * rng_gaussian(&rng);

			d[j] = x > 0.0 ? x : 0.0;
		}
		for (int i = 0; i < count; i++) {
			struct film_rt rt[2];

			film_setup_coherent(&setup, d, wavelength_grid_nm(&spec->grid, i), rt);
			out[i] += 0.5 * (rt[0].R + rt[1].R);
		}
	}
	for (int i = 0; i < count && samples > 0; i++)
		out[i] /= samples;
	film_setup_free(&setup);
out_free_d:
	free(d);
	return ret;
}

static int spec_validate(const struct nacre_table_spec *spec)
{
	return spec->grid.count >= 1 && spec->grid.start_nm > 0.0 && spec->angle_count >= 2 &&
	       spec->angle_count <= 1801 && spec->samples >= 1 &&
	       (unsigned)spec->mode <= NACRE_TABLE_INCOHERENT ? 0 : -EINVAL;
}

int nacre_tables_build(const struct nacre *n, const struct nacre_table_spec *spec,
		       struct nacre_tables *t)
{
	char err[128];
	struct film_stack outside, inside;
	double *sigma_out = NULL, *sigma_in = NULL;
	const double n_arag = n->aragonite_index;
	const int count = spec->grid.count;
	int samples = n->aragonite_jitter_nm > 0.0 || n->organic_jitter_nm > 0.0 ? spec->samples : 1;

	if (spec->mode == NACRE_TABLE_COHERENT)
		samples = 1; /* the mean stack: disordered_reflectance drops σ */
	size_t cells = (size_t)spec->angle_count * count;
	int ret, failed = 0;

	memset(t, 0, sizeof(*t));
	if (nacre_validate(n, err, sizeof(err)) || spec_validate(spec))
		return -EINVAL;
	t->nacre = *n;
	t->spec = *spec;
	t->body = malloc(sizeof(double) * cells);
	t->highlight = malloc(sizeof(double) * cells);
	if (!t->body || !t->highlight) {
		nacre_tables_free(t);
		return -ENOMEM;
	}
	ret = nacre_layers(n, 0, &outside, &sigma_out);
	if (ret)
		goto out_free_tables;
	ret = nacre_layers(n, 1, &inside, &sigma_in);
	if (ret)
		goto out_free_outside;

	/* Angles in parallel; each row is computed whole by one thread. */
#pragma omp parallel for schedule(dynamic) reduction(| : failed)
	for (int a = 0; a < spec->angle_count; a++) {
		double theta_rad = nacre_table_angle_deg(spec, a) * M_PI / 180.0;
		/* luminous body: internal angle by Snell, then out through the surface */
		double theta_in_rad = asin(sin(theta_rad) / n_arag);
		double surface_T = fresnel_power(1.0, n_arag, theta_rad, FILM_POL_UNPOLARISED).T;
		double *body = t->body + (size_t)a * count;

		failed |= disordered_reflectance(&outside, sigma_out, spec, samples, theta_rad,
						 t->highlight + (size_t)a * count) != 0;
		failed |= disordered_reflectance(&inside, sigma_in, spec, samples, theta_in_rad,
						 body) != 0;
		for (int i = 0; i < count; i++)
			body[i] *= surface_T;
	}
	ret = failed ? -ENOMEM : 0;

	free(sigma_in);
	film_stack_free(&inside);
out_free_outside:
	free(sigma_out);
	film_stack_free(&outside);
out_free_tables:
	if (ret)
		nacre_tables_free(t);
	return ret;
}

void nacre_tables_free(struct nacre_tables *t)
{
	free(t->body);
	free(t->highlight);
	t->body = t->highlight = NULL;
}

static void nacre_cache_key(const struct nacre *n, const struct nacre_table_spec *spec,
			    struct table_cache_key *key)
{
	table_cache_key_init(key, "nacre", NACRE_TABLE_VERSION);
	table_cache_key_add_double(key, n->aragonite_index);
	table_cache_key_add_double(key, n->aragonite_nm);
	table_cache_key_add_double(key, n->aragonite_jitter_nm);
	table_cache_key_add_double(key, n->organic_index);
	table_cache_key_add_double(key, n->organic_nm);
	table_cache_key_add_double(key, n->organic_jitter_nm);
	table_cache_key_add_u64(key, (uint64_t)n->periods);
	table_cache_key_add_double(key, n->nucleus_index);
	table_cache_key_add_double(key, spec->grid.start_nm);
	table_cache_key_add_double(key, spec->grid.step_nm);
	table_cache_key_add_u64(key, (uint64_t)spec->grid.count);
	table_cache_key_add_u64(key, (uint64_t)spec->angle_count);
	table_cache_key_add_u64(key, (uint64_t)spec->samples);
	table_cache_key_add_u64(key, spec->seed);
	/* the payload is unchanged: the default (partial) keeps the key, and cached files, of
	 * version 1; the other modes extend it */
	if (spec->mode != NACRE_TABLE_PARTIAL)
		table_cache_key_add_u64(key, 100 + (uint64_t)spec->mode);
}

int nacre_tables_get(const struct nacre *n, const struct nacre_table_spec *spec,
		     const char *cache_dir, struct nacre_tables *t,
		     enum nacre_tables_source *source, int *store_error)
{
	struct table_cache_key key;
	size_t cells, bytes;
	double *payload;
	int ret;

	*store_error = 0;
	*source = NACRE_TABLES_BUILT;
	if (!cache_dir)
		return nacre_tables_build(n, spec, t);
	if (spec_validate(spec))
		return -EINVAL;
	cells = (size_t)spec->angle_count * spec->grid.count;
	bytes = 2 * cells * sizeof(double);
	nacre_cache_key(n, spec, &key);

	/* body and highlight travel as one payload */
	payload = malloc(bytes);
	if (!payload)
		return -ENOMEM;
	ret = table_cache_load(cache_dir, "nacre", &key, payload, bytes);
	if (ret == 0) {
		memset(t, 0, sizeof(*t));
		t->nacre = *n;
		t->spec = *spec;
		t->body = payload;
		t->highlight = malloc(sizeof(double) * cells);
		if (!t->highlight) {
			nacre_tables_free(t);
			return -ENOMEM;
		}
		memcpy(t->highlight, payload + cells, sizeof(double) * cells);
		*source = NACRE_TABLES_LOADED;
		return 0;
	}
	if (ret == -ESTALE || ret == -EBADMSG)
		*source = NACRE_TABLES_REBUILT;
	ret = nacre_tables_build(n, spec, t);
	if (ret) {
		free(payload);
		return ret;
	}
	memcpy(payload, t->body, sizeof(double) * cells);
	memcpy(payload + cells, t->highlight, sizeof(double) * cells);
	*store_error = table_cache_store(cache_dir, "nacre", &key, payload, bytes);
	free(payload);
	return 0;
}

void nacre_table_to_xyz(const struct nacre_tables *t, const double *table,
			const struct colour_weights *weights, double *xyz)
{
	for (int a = 0; a < t->spec.angle_count; a++)
		colour_spectrum_to_xyz(weights, table + (size_t)a * t->spec.grid.count, xyz + 3 * a);
}
