/* Film and nacre-table speed: the numbers issue #2 asks for, with a baseline in the same run.
 *  - coherent unpolarised spectrum of a 1000-period nacre stack (2000 layers), 81
 *    wavelengths, one core: the Rouard recursion against an Abelès matrix product;
 *  - the same with partial coherence (32 disorder samples) on every core;
 *  - the default nacre tables built from cold and loaded from the cache. */
#include <complex.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "bench_util.h"
#include "film.h"
#include "film_abeles.h"
#include "nacre.h"

#define RUNS 21

/* Baseline: the textbook characteristic-matrix product, unpolarised. */
static double matrix_method_R(const struct film_stack *st, double lambda_nm, double theta)
{
	double Rs, Rp, T;

	film_abeles_rt(st, lambda_nm, theta, 0, &Rs, &T);
	film_abeles_rt(st, lambda_nm, theta, 1, &Rp, &T);
	return 0.5 * (Rs + Rp);
}

int main(void)
{
	struct nacre nacre;
	struct nacre_table_spec spec;
	struct nacre_tables tables;
	struct film_stack stack;
	struct wavelength_grid grid;
	struct film_options coherent = { FILM_COHERENT, FILM_POL_UNPOLARISED, 0, 1, 0 };
	struct film_options partial = { FILM_PARTIAL, FILM_POL_UNPOLARISED, 30.0, 32, 1 };
	enum nacre_tables_source source;
	double R[81], T[81], t[RUNS], sink = 0.0;
	double rouard_ms, matrix_ms, partial_ms, cold_s, load_ms;
	char cache_dir[] = "/tmp/pearlrig-bench-XXXXXX";
	int threads = omp_get_max_threads(), store_error;

	nacre_default(&nacre);
	nacre_stack_from_air(&nacre, &stack);
	wavelength_grid_init(&grid, 380.0, 780.0, 5.0);

	omp_set_num_threads(1);
	for (int r = 0; r < RUNS; r++) {
		double t0 = bench_now_s();

		film_spectrum(&stack, &grid, 0.0, &coherent, R, T, NULL);
		t[r] = bench_now_s() - t0;
		sink += R[r % 81];
	}
	rouard_ms = 1e3 * bench_median(t, RUNS);
	for (int r = 0; r < RUNS; r++) {
		double t0 = bench_now_s();

		for (int i = 0; i < grid.count; i++)
			sink += matrix_method_R(&stack, wavelength_grid_nm(&grid, i), 0.0);
		t[r] = bench_now_s() - t0;
	}
	matrix_ms = 1e3 * bench_median(t, RUNS);
	omp_set_num_threads(threads);
	for (int r = 0; r < 5; r++) {
		double t0 = bench_now_s();

		film_spectrum(&stack, &grid, 0.0, &partial, R, T, NULL);
		t[r] = bench_now_s() - t0;
		sink += R[0];
	}
	partial_ms = 1e3 * bench_median(t, 5);

	printf("film: 1000-period nacre (2000 layers), 81 wavelengths, unpolarised\n");
	printf("  coherent, Rouard recursion, 1 core     median %8.2f ms\n", rouard_ms);
	printf("  coherent, Abeles matrices (baseline)   median %8.2f ms  (Rouard is %.2fx)\n",
	       matrix_ms, matrix_ms / rouard_ms);
	printf("  partial, 32 samples, %d threads         median %8.2f ms  (%.1f ms/sample)\n",
	       threads, partial_ms, partial_ms / 32);

	nacre_table_spec_default(&spec);
	if (!mkdtemp(cache_dir))
		return 1;
	{
		double t0 = bench_now_s();

		nacre_tables_get(&nacre, &spec, cache_dir, &tables, &source, &store_error);
		cold_s = bench_now_s() - t0;
		nacre_tables_free(&tables);
	}
	for (int r = 0; r < RUNS; r++) {
		double t0 = bench_now_s();

		nacre_tables_get(&nacre, &spec, cache_dir, &tables, &source, &store_error);
		t[r] = bench_now_s() - t0;
		sink += tables.body[0];
		nacre_tables_free(&tables);
	}
	load_ms = 1e3 * bench_median(t, RUNS);
	printf("nacre tables: default nacre, %d angles x %d wavelengths x %d samples, 2 tables\n",
	       spec.angle_count, spec.grid.count, spec.samples);
	printf("  cold build, %d threads                  once   %8.2f s\n", threads, cold_s);
	printf("  load from cache                        median %8.3f ms  (%.0fx faster)\n",
	       load_ms, 1e3 * cold_s / load_ms);
	{
		char cmd[128];

		snprintf(cmd, sizeof(cmd), "rm -rf '%s'", cache_dir);
		if (system(cmd) != 0)
			fprintf(stderr, "bench_film: could not remove %s\n", cache_dir);
	}
	film_stack_free(&stack);
	return sink == 12345.0; /* keep the work observable */
}
