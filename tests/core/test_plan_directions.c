/* The lighting directions a plan spans (core/plan_directions.c) against closed forms (the
 * search's constraint on them is in test_plan_search.c). */
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "plan_directions.h"
#include "plan_fisher.h"
#include "test_util.h"

/* unit irradiance vectors of LEDs on a ring at elevation el_deg from the camera axis */
static void ring(double (*e)[3], int L, double el_deg)
{
	double el = el_deg * M_PI / 180;

	for (int l = 0; l < L; l++) {
		double az = 2 * M_PI * l / L;

		e[l][0] = sin(el) * cos(az);
		e[l][1] = sin(el) * sin(az);
		e[l][2] = cos(el);
	}
}

/* one LED a pattern, every exposure 1 */
static void one_led_each(struct plan *pl, const int *leds, int count)
{
	memset(pl, 0, sizeof(*pl));
	pl->pattern_count = count;
	for (int k = 0; k < count; k++) {
		pl->drive[k][leds[k]] = 1;
		pl->exposure_us[k] = 1;
	}
}

/* R diag(lam) Rᵀ, R the rotation by 0.7 rad about (1, 1, 1)/√3 (Rodrigues: R = c I +
 * s [a]× + (1 − c) a aᵀ). */
static void rotated_diagonal(const double *lam, double *A)
{
	double R[9], c = cos(0.7), s = sin(0.7), u = 1 / sqrt(3.0);
	const double ax[3] = { u, u, u };

	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			R[i * 3 + j] = (i == j ? c : 0) + (1 - c) * ax[i] * ax[j];
	R[1] -= s * ax[2];
	R[2] += s * ax[1];
	R[3] += s * ax[2];
	R[5] -= s * ax[0];
	R[6] -= s * ax[1];
	R[7] += s * ax[0];
	for (int i = 0; i < 9; i++)
		A[i] = 0;
	for (int i = 0; i < 3; i++)
		for (int j = 0; j < 3; j++)
			for (int k = 0; k < 3; k++)
				A[i * 3 + j] += R[i * 3 + k] * lam[k] * R[j * 3 + k];
}

/* The Jacobi iteration against matrices whose eigenvalues are known: a diagonal one, and
 * rotated diagonals with distinct eigenvalues, a double smallest one, and rank one. */
static void test_min_eigenvalue(void **state)
{
	const double D[9] = { 3, 0, 0, 0, 0.5, 0, 0, 0, 2 };
	const double distinct[3] = { 2, 1, 5 }, twice[3] = { 1, 1, 5 }, rank1[3] = { 0, 0, 4 };
	double A[9];

	(void)state;
	assert_double_equal(plan_sym3_min_eigenvalue(D), 0.5, 1e-15);
	rotated_diagonal(distinct, A);
	assert_double_equal(plan_sym3_min_eigenvalue(A), 1.0, 1e-13);
	rotated_diagonal(twice, A);
	assert_double_equal(plan_sym3_min_eigenvalue(A), 1.0, 1e-13);
	rotated_diagonal(rank1, A);
	assert_double_equal(plan_sym3_min_eigenvalue(A), 0.0, 1e-14);
}

/* s = 3 λ_min(M) / tr(M), M = Σ_k g_k E_k E_kᵀ / |E_k| (plan_directions.h), worked by hand:
 * four LEDs of a 45° ring one at a time: M = Σ ê êᵀ = diag(1, 1, 2), s = 3 · 1 / 4;
 * three of them (azimuths 0, 90, 180°): M = [[1, 0, 0], [0, ½, ½], [0, ½, 3/2]], λ_min =
 * 1 − 1/√2, tr 3, s = 1 − 1/√2; three orthogonal LEDs: M = I, s = 1. */
static void test_share_closed_form(void **state)
{
	double e[4][3], ortho[3][3] = { { 1, 0, 0 }, { 0, 1, 0 }, { 0, 0, 1 } };
	const int four[4] = { 0, 1, 2, 3 };
	struct plan pl;

	(void)state;
	ring(e, 4, 45);
	one_led_each(&pl, four, 4);
	assert_double_equal(plan_direction_share((const double(*)[3])e, 4, &pl), 0.75, 1e-12);
	one_led_each(&pl, four, 3);
	assert_double_equal(plan_direction_share((const double(*)[3])e, 4, &pl),
			    1 - 1 / sqrt(2.0), 1e-12);
	one_led_each(&pl, four, 3);
	assert_double_equal(plan_direction_share((const double(*)[3])ortho, 3, &pl), 1.0, 1e-12);
}

/* Fewer than three directions give 0: one LED mix repeated at any drives' scale and exposure
 * (the plan the unconstrained search found for config/sim.ini: every LED on, four times), or
 * two single-LED patterns. The share ignores the exposures' and the LEDs' common scale. */
static void test_share_degenerate_and_scale_free(void **state)
{
	double e[4][3], e3[4][3];
	const int two[2] = { 0, 1 }, four[4] = { 0, 1, 2, 3 };
	struct plan pl = { .pattern_count = 4 };
	double s;

	(void)state;
	ring(e, 4, 45);
	for (int k = 0; k < 4; k++) {
		for (int l = 0; l < 4; l++)
			pl.drive[k][l] = (0.9 + 0.1 * (l % 2)) * (1 - 0.2 * k);
		pl.exposure_us[k] = 1000 + 100 * k;
	}
	assert_true(plan_direction_share((const double(*)[3])e, 4, &pl) < 1e-12);
	one_led_each(&pl, two, 2);
	assert_true(plan_direction_share((const double(*)[3])e, 4, &pl) < 1e-12);

	one_led_each(&pl, four, 3);
	s = plan_direction_share((const double(*)[3])e, 4, &pl);
	for (int l = 0; l < 4; l++)
		for (int c = 0; c < 3; c++)
			e3[l][c] = 3 * e[l][c];
	for (int k = 0; k < 3; k++)
		pl.exposure_us[k] *= 7;
	assert_double_equal(plan_direction_share((const double(*)[3])e3, 4, &pl), s, 1e-12);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_min_eigenvalue),
		cmocka_unit_test(test_share_closed_form),
		cmocka_unit_test(test_share_degenerate_and_scale_free),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
