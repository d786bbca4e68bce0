/* Nacre tables (physics limits, Bragg peaks) and the table cache (hits, stale, corrupt). */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "film.h"
#include "nacre.h"
#include "table_cache.h"
#include "test_util.h"

static void small_nacre(struct nacre *n, struct nacre_table_spec *spec)
{
	nacre_default(n);
	n->periods = 40;
	nacre_table_spec_default(spec);
	spec->angle_count = 7;
	spec->samples = 6;
}

static void test_stacks_have_the_described_layers(void **state)
{
	(void)state;
	struct nacre n;
	struct film_stack air, inside;

	nacre_default(&n);
	n.periods = 5;
	assert_int_equal(nacre_stack_from_air(&n, &air), 0);
	assert_int_equal(nacre_stack_from_inside(&n, &inside), 0);
	assert_int_equal(air.layer_count, 10);
	assert_int_equal(inside.layer_count, 9);
	assert_true(creal(air.ambient_index) == 1.0);
	assert_true(creal(inside.ambient_index) == n.aragonite_index);
	assert_true(creal(air.layers[0].index) == n.aragonite_index);
	assert_true(creal(air.layers[1].index) == n.organic_index);
	assert_true(creal(inside.layers[0].index) == n.organic_index);
	assert_true(air.layers[1].thickness_nm == n.organic_nm);
	assert_true(creal(air.substrate_index) == n.nucleus_index);
	film_stack_free(&air);
	film_stack_free(&inside);
}

static void test_validate_names_the_field(void **state)
{
	(void)state;
	struct nacre n;
	char err[128];

	nacre_default(&n);
	assert_int_equal(nacre_validate(&n, err, sizeof(err)), 0);
	n.periods = 0;
	assert_int_equal(nacre_validate(&n, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "periods"));
	nacre_default(&n);
	n.aragonite_nm = -3;
	assert_int_equal(nacre_validate(&n, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "aragonite"));
}

/* Without disorder the highlight table is the coherent film result for the same stack. */
static void test_highlight_without_disorder_is_coherent(void **state)
{
	(void)state;
	struct nacre n;
	struct nacre_table_spec spec;
	struct nacre_tables t;
	struct film_stack st;
	struct film_options coh = { FILM_COHERENT, FILM_POL_UNPOLARISED, 0, 1, 0 };
	double R[81], T[81];

	small_nacre(&n, &spec);
	n.aragonite_jitter_nm = n.organic_jitter_nm = 0.0;
	assert_int_equal(nacre_tables_build(&n, &spec, &t), 0);
	assert_int_equal(nacre_stack_from_air(&n, &st), 0);
	for (int a = 0; a < spec.angle_count; a++) {
		double theta = nacre_table_angle_deg(&spec, a) * M_PI / 180.0;

		assert_int_equal(film_spectrum(&st, &spec.grid, theta, &coh, R, T, NULL), 0);
		for (int i = 0; i < spec.grid.count; i++)
			assert_double_equal(t.highlight[a * spec.grid.count + i], R[i], 1e-13);
	}
	film_stack_free(&st);
	nacre_tables_free(&t);
}

static int peak_index(const double *v, int lo, int hi)
{
	int best = lo;

	for (int i = lo; i <= hi; i++)
		if (v[i] > v[best])
			best = i;
	return best;
}

/* Bragg: a periodic stack peaks at λ_m = 2 Σ n_j d_j cos θ_j / m (here m = 2), and thinner
 * tablets move the peak to the blue (Zhang et al. 2009). */
static void test_bragg_peak_and_blue_shift(void **state)
{
	(void)state;
	struct nacre n;
	struct nacre_table_spec spec;
	struct nacre_tables t;
	double thickness_nm[] = { 360.0, 330.0 };
	double previous_peak = 1e9;

	for (int k = 0; k < 2; k++) {
		small_nacre(&n, &spec);
		n.aragonite_jitter_nm = n.organic_jitter_nm = 0.0;
		n.aragonite_nm = thickness_nm[k];
		wavelength_grid_init(&spec.grid, 500.0, 780.0, 1.0);
		assert_int_equal(nacre_tables_build(&n, &spec, &t), 0);
		for (int a = 0; a < 4; a++) {
			double theta = nacre_table_angle_deg(&spec, a) * M_PI / 180.0;
			double ca = sqrt(1.0 - pow(sin(theta) / n.aragonite_index, 2));
			double co = sqrt(1.0 - pow(sin(theta) / n.organic_index, 2));
			double opl = n.aragonite_index * n.aragonite_nm * ca +
				     n.organic_index * n.organic_nm * co;
			double bragg_nm = 2.0 * opl / 2.0;
			int p = peak_index(t.highlight + a * spec.grid.count, 0, spec.grid.count - 1);
			double peak_nm = wavelength_grid_nm(&spec.grid, p);

			/* the peak of a finite stack is within a few nm of the Bragg condition */
			assert_true(fabs(peak_nm - bragg_nm) < 0.01 * bragg_nm);
			if (a == 0) {
				assert_true(peak_nm < previous_peak);
				previous_peak = peak_nm;
			}
		}
		nacre_tables_free(&t);
	}
}

static void test_tables_are_physical_and_limits_hold(void **state)
{
	(void)state;
	struct nacre n;
	struct nacre_table_spec spec;
	struct nacre_tables t;
	const int last = 6;

	small_nacre(&n, &spec);
	assert_int_equal(nacre_tables_build(&n, &spec, &t), 0);
	for (int k = 0; k < spec.angle_count * spec.grid.count; k++) {
		assert_true(isfinite(t.body[k]) && t.body[k] >= 0.0 && t.body[k] <= 1.0);
		assert_true(isfinite(t.highlight[k]) && t.highlight[k] >= 0.0 &&
			    t.highlight[k] <= 1.0);
	}
	for (int i = 0; i < spec.grid.count; i++) {
		/* grazing: everything is reflected at the surface, nothing gets out */
		assert_double_equal(t.highlight[last * spec.grid.count + i], 1.0, 1e-12);
		assert_double_equal(t.body[last * spec.grid.count + i], 0.0, 1e-12);
	}
	nacre_tables_free(&t);
}

/* Partial coherence sits between the coherent and incoherent stacks in its mean: large
 * disorder flattens the spectrum towards the incoherent value. */
static void test_disorder_flattens_towards_incoherent(void **state)
{
	(void)state;
	struct nacre n;
	struct nacre_table_spec spec;
	struct nacre_tables coherent, disordered;
	struct film_stack st;
	struct film_options inc = { FILM_INCOHERENT, FILM_POL_UNPOLARISED, 0, 1, 0 };
	double Ri[81], Ti[81];
	double spread_c = 0, spread_d = 0, err_d = 0;

	small_nacre(&n, &spec);
	n.organic_nm = 400.0;
	n.aragonite_jitter_nm = n.organic_jitter_nm = 0.0;
	assert_int_equal(nacre_tables_build(&n, &spec, &coherent), 0);
	/* Every layer must lose its phase: thick organic films too (a 20 nm film stays
	 * coherent whatever the tablets do). Phase disorder 2 k n σ ≈ 3 rad per layer, σ small
	 * enough that clamping at 0 nm leaves the mean structure alone. */
	n.organic_nm = 400.0;
	n.aragonite_jitter_nm = 100.0;
	n.organic_jitter_nm = 100.0;
	spec.samples = 400;
	assert_int_equal(nacre_tables_build(&n, &spec, &disordered), 0);
	assert_int_equal(nacre_stack_from_air(&n, &st), 0);
	assert_int_equal(film_spectrum(&st, &spec.grid, 0.0, &inc, Ri, Ti, NULL), 0);
	for (int i = 0; i < spec.grid.count; i++) {
		spread_c = fmax(spread_c, fabs(coherent.highlight[i] - Ri[0]));
		spread_d = fmax(spread_d, fabs(disordered.highlight[i] - Ri[0]));
		err_d += fabs(disordered.highlight[i] - Ri[i]) / spec.grid.count;
	}
	assert_true(spread_c > 0.3);
	assert_true(spread_d < 0.1);
	assert_true(err_d < 0.03);
	film_stack_free(&st);
	nacre_tables_free(&coherent);
	nacre_tables_free(&disordered);
}

static void test_cache_roundtrip_stale_and_corrupt(void **state)
{
	(void)state;
	char *dir = test_make_temp_dir();
	struct table_cache_key a, b;
	double payload[64], back[64];
	char path_a[4096], path_b[4096];

	for (int i = 0; i < 64; i++)
		payload[i] = i * 0.25;
	table_cache_key_init(&a, "demo", 1);
	table_cache_key_add_double(&a, 360.0);
	table_cache_key_init(&b, "demo", 1);
	table_cache_key_add_double(&b, 361.0);

	assert_int_equal(table_cache_load(dir, "demo", &a, back, sizeof(back)), -ENOENT);
	assert_int_equal(table_cache_store(dir, "demo", &a, payload, sizeof(payload)), 0);
	assert_int_equal(table_cache_load(dir, "demo", &a, back, sizeof(back)), 0);
	assert_memory_equal(back, payload, sizeof(payload));
	assert_int_equal(table_cache_load(dir, "demo", &b, back, sizeof(back)), -ENOENT);
	/* wrong payload size */
	assert_int_equal(table_cache_load(dir, "demo", &a, back, sizeof(back) - 8), -EBADMSG);

	/* a file for other parameters under this key's name is stale, not a hit */
	table_cache_path(dir, "demo", &a, path_a, sizeof(path_a));
	table_cache_path(dir, "demo", &b, path_b, sizeof(path_b));
	assert_string_not_equal(path_a, path_b);
	assert_int_equal(rename(path_a, path_b), 0);
	assert_int_equal(table_cache_load(dir, "demo", &b, back, sizeof(back)), -ESTALE);

	/* one flipped byte in the payload */
	assert_int_equal(table_cache_store(dir, "demo", &a, payload, sizeof(payload)), 0);
	{
		FILE *f = fopen(path_a, "r+b");
		long size;
		int c;

		assert_non_null(f);
		fseek(f, 0, SEEK_END);
		size = ftell(f);
		fseek(f, size - 40, SEEK_SET);
		c = fgetc(f);
		fseek(f, size - 40, SEEK_SET);
		fputc(c ^ 0x10, f);
		fclose(f);
		assert_int_equal(table_cache_load(dir, "demo", &a, back, sizeof(back)), -EBADMSG);
		/* truncated */
		assert_int_equal(table_cache_store(dir, "demo", &a, payload, sizeof(payload)), 0);
		assert_int_equal(truncate(path_a, size - 1), 0);
		assert_int_equal(table_cache_load(dir, "demo", &a, back, sizeof(back)), -EBADMSG);
		/* trailing junk */
		assert_int_equal(table_cache_store(dir, "demo", &a, payload, sizeof(payload)), 0);
		f = fopen(path_a, "ab");
		fputc('x', f);
		fclose(f);
		assert_int_equal(table_cache_load(dir, "demo", &a, back, sizeof(back)), -EBADMSG);
	}
	test_remove_temp_dir(dir);
}

static void test_cache_keys_differ_by_every_parameter(void **state)
{
	(void)state;
	struct table_cache_key k1, k2;

	table_cache_key_init(&k1, "nacre", 1);
	table_cache_key_init(&k2, "nacre", 2);
	assert_false(k1.len == k2.len && !memcmp(k1.bytes, k2.bytes, k1.len));
	table_cache_key_init(&k2, "brdf", 1);
	assert_false(k1.len == k2.len && !memcmp(k1.bytes, k2.bytes, k1.len));
	/* −0 and +0 are one key */
	table_cache_key_init(&k1, "x", 1);
	table_cache_key_init(&k2, "x", 1);
	table_cache_key_add_double(&k1, 0.0);
	table_cache_key_add_double(&k2, -0.0);
	assert_memory_equal(k1.bytes, k2.bytes, k1.len);
}

static void test_nacre_tables_get_uses_and_repairs_the_cache(void **state)
{
	(void)state;
	char *dir = test_make_temp_dir();
	struct nacre n;
	struct nacre_table_spec spec;
	struct nacre_tables built, loaded, rebuilt, other;
	enum nacre_tables_source source;
	int store_error;
	size_t bytes;
	char cmd[600];

	small_nacre(&n, &spec);
	bytes = sizeof(double) * spec.angle_count * spec.grid.count;
	assert_int_equal(nacre_tables_get(&n, &spec, dir, &built, &source, &store_error), 0);
	assert_int_equal(source, NACRE_TABLES_BUILT);
	assert_int_equal(store_error, 0);
	assert_int_equal(nacre_tables_get(&n, &spec, dir, &loaded, &source, &store_error), 0);
	assert_int_equal(source, NACRE_TABLES_LOADED);
	assert_memory_equal(built.body, loaded.body, bytes);
	assert_memory_equal(built.highlight, loaded.highlight, bytes);

	/* scribble over the middle of every cache file */
	snprintf(cmd, sizeof(cmd),
		 "for f in '%s'/nacre-*.bin; do printf 'XXXXXXXX' | "
		 "dd of=\"$f\" bs=1 seek=300 conv=notrunc 2>/dev/null; done", dir);
	assert_int_equal(system(cmd), 0);
	assert_int_equal(nacre_tables_get(&n, &spec, dir, &rebuilt, &source, &store_error), 0);
	assert_int_equal(source, NACRE_TABLES_REBUILT);
	assert_memory_equal(built.body, rebuilt.body, bytes);
	assert_memory_equal(built.highlight, rebuilt.highlight, bytes);

	/* another parameter is another table */
	n.organic_nm += 1.0;
	assert_int_equal(nacre_tables_get(&n, &spec, dir, &other, &source, &store_error), 0);
	assert_int_equal(source, NACRE_TABLES_BUILT);
	assert_true(memcmp(built.highlight, other.highlight, bytes) != 0);

	nacre_tables_free(&built);
	nacre_tables_free(&loaded);
	nacre_tables_free(&rebuilt);
	nacre_tables_free(&other);
	test_remove_temp_dir(dir);
}

static void test_tables_reduce_to_colour(void **state)
{
	(void)state;
	struct nacre n;
	struct nacre_table_spec spec;
	struct nacre_tables t;
	struct colour_weights w;
	struct illuminant d65;
	double xyz[7 * 3];

	small_nacre(&n, &spec);
	assert_int_equal(nacre_tables_build(&n, &spec, &t), 0);
	illuminant_from_name(&d65, "D65");
	assert_int_equal(colour_weights_init(&w, &spec.grid, &d65), 0);
	nacre_table_to_xyz(&t, t.highlight, &w, xyz);
	/* grazing: a perfect reflector, so the D65 white */
	assert_double_equal(xyz[6 * 3 + 1], 1.0, 1e-9);
	for (int a = 0; a < spec.angle_count; a++)
		assert_true(xyz[3 * a + 1] > 0.0 && xyz[3 * a + 1] <= 1.0 + 1e-12);
	colour_weights_free(&w);
	nacre_tables_free(&t);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_stacks_have_the_described_layers),
		cmocka_unit_test(test_validate_names_the_field),
		cmocka_unit_test(test_highlight_without_disorder_is_coherent),
		cmocka_unit_test(test_bragg_peak_and_blue_shift),
		cmocka_unit_test(test_tables_are_physical_and_limits_hold),
		cmocka_unit_test(test_disorder_flattens_towards_incoherent),
		cmocka_unit_test(test_cache_roundtrip_stale_and_corrupt),
		cmocka_unit_test(test_cache_keys_differ_by_every_parameter),
		cmocka_unit_test(test_nacre_tables_get_uses_and_repairs_the_cache),
		cmocka_unit_test(test_tables_reduce_to_colour),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
