/* Thin-film optics against closed forms, an independent formulation, and its limits. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <complex.h>
#include <math.h>
#include <stdlib.h>

#include "film.h"
#include "film_abeles.h"
#include "rng.h"
#include "test_util.h"

#define DEG (M_PI / 180.0)

static struct film_rt coherent(const struct film_stack *st, double lambda_nm, double theta_rad,
			       enum film_polarisation pol)
{
	struct film_setup setup;
	struct film_rt rt[2];

	assert_int_equal(film_setup_init(&setup, st, theta_rad), 0);
	film_setup_coherent(&setup, NULL, lambda_nm, rt);
	film_setup_free(&setup);
	if (pol == FILM_POL_UNPOLARISED)
		return (struct film_rt){ 0.5 * (rt[0].R + rt[1].R), 0.5 * (rt[0].T + rt[1].T) };
	return rt[pol];
}

static struct film_rt incoherent(const struct film_stack *st, double lambda_nm,
				 double theta_rad, enum film_polarisation pol)
{
	struct film_setup setup;
	struct film_rt rt[2];

	assert_int_equal(film_setup_init(&setup, st, theta_rad), 0);
	film_setup_incoherent(&setup, lambda_nm, rt);
	film_setup_free(&setup);
	return rt[pol];
}

static void assert_physical(struct film_rt rt)
{
	assert_true(isfinite(rt.R) && isfinite(rt.T));
	assert_true(rt.R >= 0.0 && rt.R <= 1.0 + 1e-12);
	assert_true(rt.T >= 0.0 && rt.T <= 1.0 + 1e-12);
	assert_true(rt.R + rt.T <= 1.0 + 1e-9);
}

/* Textbook Fresnel (Hecht, Optics, eq. 4.42–4.43) for real indices below the critical angle. */
static void hecht_fresnel(double n_i, double n_t, double theta_i, double *r_s, double *r_p)
{
	double theta_t = asin(n_i * sin(theta_i) / n_t);
	double ci = cos(theta_i), ct = cos(theta_t);

	*r_s = (n_i * ci - n_t * ct) / (n_i * ci + n_t * ct);
	*r_p = (n_t * ci - n_i * ct) / (n_i * ct + n_t * ci);
}

static void test_fresnel_normal_incidence(void **state)
{
	(void)state;
	for (double n2 = 1.1; n2 < 4.0; n2 += 0.37) {
		double expect = pow((1.0 - n2) / (1.0 + n2), 2);
		struct film_rt s = fresnel_power(1.0, n2, 0.0, FILM_POL_S);
		struct film_rt p = fresnel_power(1.0, n2, 0.0, FILM_POL_P);

		assert_double_equal(s.R, expect, 1e-14);
		assert_double_equal(p.R, expect, 1e-14);
		assert_double_equal(s.R + s.T, 1.0, 1e-14);
	}
	/* absorbing: R = ((n−1)² + k²) / ((n+1)² + k²) */
	struct film_rt m = fresnel_power(1.0, 0.2 + 3.4 * I, 0.0, FILM_POL_UNPOLARISED);

	assert_double_equal(m.R, (0.64 + 3.4 * 3.4) / (1.44 + 3.4 * 3.4), 1e-14);
}

static void test_fresnel_brewster(void **state)
{
	(void)state;
	double n1 = 1.0, n2 = 1.68;
	double brewster = atan(n2 / n1);

	assert_true(fresnel_power(n1, n2, brewster, FILM_POL_P).R < 1e-28);
	assert_true(fresnel_power(n1, n2, brewster, FILM_POL_S).R > 0.1);
	/* from inside too */
	assert_true(fresnel_power(n2, n1, atan(n1 / n2), FILM_POL_P).R < 1e-28);
}

static void test_fresnel_against_hecht(void **state)
{
	(void)state;
	for (double th = 0.0; th < 89.0 * DEG; th += 7.3 * DEG) {
		double rs, rp;

		hecht_fresnel(1.33, 1.68, th, &rs, &rp);
		assert_double_equal(fresnel_power(1.33, 1.68, th, FILM_POL_S).R, rs * rs, 1e-13);
		assert_double_equal(fresnel_power(1.33, 1.68, th, FILM_POL_P).R, rp * rp, 1e-13);
		assert_double_equal(fresnel_power(1.33, 1.68, th, FILM_POL_P).T, 1.0 - rp * rp, 1e-13);
	}
}

static void test_fresnel_critical_angle(void **state)
{
	(void)state;
	double n1 = 1.68, n2 = 1.0;
	double critical = asin(n2 / n1);

	for (int pol = 0; pol < 2; pol++) {
		struct film_rt below = fresnel_power(n1, n2, critical - 1e-3, pol);
		struct film_rt above = fresnel_power(n1, n2, critical + 1e-6, pol);
		struct film_rt deep = fresnel_power(n1, n2, 70.0 * DEG, pol);

		assert_true(below.R < 1.0 && below.T > 0.0);
		assert_double_equal(above.R, 1.0, 1e-12);
		assert_double_equal(above.T, 0.0, 1e-15);
		assert_double_equal(deep.R, 1.0, 1e-12);
	}
}

/* A single lossless film against the Airy formula (Born & Wolf §7.6.1, eq. 57). */
static void test_single_film_airy(void **state)
{
	(void)state;
	const double n0 = 1.0, n1 = 1.68, n2 = 1.43, d_nm = 360.0;
	struct film_stack st;

	film_stack_init(&st, n0, n2);
	assert_int_equal(film_stack_add_layer(&st, n1, d_nm), 0);
	for (double th = 0.0; th < 80.0 * DEG; th += 11.0 * DEG) {
		double r01s, r01p, r12s, r12p;
		double th1 = asin(n0 * sin(th) / n1);
		double delta = 2.0 * M_PI * n1 * d_nm * cos(th1); /* × 1/λ */

		hecht_fresnel(n0, n1, th, &r01s, &r01p);
		hecht_fresnel(n1, n2, th1, &r12s, &r12p);
		for (double lambda = 380.0; lambda <= 780.0; lambda += 13.0) {
			double c = cos(2.0 * delta / lambda);
			double airy_s = (r01s * r01s + r12s * r12s + 2 * r01s * r12s * c) /
					(1 + r01s * r01s * r12s * r12s + 2 * r01s * r12s * c);
			double airy_p = (r01p * r01p + r12p * r12p + 2 * r01p * r12p * c) /
					(1 + r01p * r01p * r12p * r12p + 2 * r01p * r12p * c);
			struct film_rt s = coherent(&st, lambda, th, FILM_POL_S);
			struct film_rt p = coherent(&st, lambda, th, FILM_POL_P);

			assert_double_equal(s.R, airy_s, 1e-13);
			assert_double_equal(p.R, airy_p, 1e-13);
			assert_double_equal(s.R + s.T, 1.0, 1e-13);
			assert_double_equal(p.R + p.T, 1.0, 1e-13);
		}
	}
	film_stack_free(&st);
}

/* (HL)^N quarter-wave stack at its design wavelength: Y = (nH/nL)^{2N} n_s,
 * R = ((n0 − Y)/(n0 + Y))² (Macleod §5.1). */
static void test_quarter_wave_stack(void **state)
{
	(void)state;
	const double lambda0 = 550.0, nh = 1.68, nl = 1.43, ns = 1.53;
	int periods[] = { 1, 5, 20, 60 };

	for (size_t k = 0; k < sizeof(periods) / sizeof(periods[0]); k++) {
		struct film_stack st;
		int N = periods[k];
		double Y = pow(nh / nl, 2 * N) * ns;
		double expect = pow((1.0 - Y) / (1.0 + Y), 2);

		film_stack_init(&st, 1.0, ns);
		for (int i = 0; i < N; i++) {
			film_stack_add_layer(&st, nh, lambda0 / (4 * nh));
			film_stack_add_layer(&st, nl, lambda0 / (4 * nl));
		}
		assert_double_equal(coherent(&st, lambda0, 0.0, FILM_POL_S).R, expect, 1e-12);
		/* the peak is a maximum: slightly off design reflects less */
		assert_true(coherent(&st, lambda0 * 1.02, 0.0, FILM_POL_S).R < expect);
		film_stack_free(&st);
	}
}

static void random_stack(struct film_stack *st, struct rng *rng, int layers, double k_max,
			 double ambient, double substrate)
{
	film_stack_init(st, ambient, substrate);
	for (int i = 0; i < layers; i++) {
		double n = 1.2 + 1.3 * rng_uniform(rng);
		double k = k_max * rng_uniform(rng);

		assert_int_equal(film_stack_add_layer(st, n + I * k, 400.0 * rng_uniform(rng)), 0);
	}
}

static void test_lossless_energy_conservation(void **state)
{
	(void)state;
	struct rng rng;

	rng_seed(&rng, 7);
	for (int trial = 0; trial < 20; trial++) {
		struct film_stack st;

		random_stack(&st, &rng, 1 + trial * 3, 0.0, 1.0 + 0.5 * (trial % 2), 1.53);
		for (double th = 0.0; th <= 89.0 * DEG; th += 9.7 * DEG) {
			for (int pol = 0; pol < 2; pol++) {
				struct film_rt c = coherent(&st, 451.0 + trial, th, pol);
				struct film_rt i = incoherent(&st, 451.0 + trial, th, pol);

				assert_physical(c);
				assert_double_equal(c.R + c.T, 1.0, 1e-11);
				assert_double_equal(i.R + i.T, 1.0, 1e-11);
			}
		}
		film_stack_free(&st);
	}
}

static void test_s_equals_p_at_normal_incidence(void **state)
{
	(void)state;
	struct rng rng;
	struct film_stack st;

	rng_seed(&rng, 11);
	random_stack(&st, &rng, 25, 0.05, 1.0, 1.5 + 0.1 * I);
	for (double lambda = 400.0; lambda < 800.0; lambda += 37.0) {
		struct film_rt s = coherent(&st, lambda, 0.0, FILM_POL_S);
		struct film_rt p = coherent(&st, lambda, 0.0, FILM_POL_P);

		assert_double_equal(s.R, p.R, 1e-13);
		assert_double_equal(s.T, p.T, 1e-13);
	}
	film_stack_free(&st);
}

static void test_against_characteristic_matrix(void **state)
{
	(void)state;
	struct rng rng;
	struct film_stack st;

	rng_seed(&rng, 3);
	random_stack(&st, &rng, 12, 0.3, 1.0, 1.53);
	for (double th = 0.0; th < 85.0 * DEG; th += 17.0 * DEG) {
		for (int pol = 0; pol < 2; pol++) {
			for (double lambda = 390.0; lambda < 780.0; lambda += 61.0) {
				double R, T;
				struct film_rt c = coherent(&st, lambda, th, pol);

				film_abeles_rt(&st, lambda, th, pol, &R, &T);
				assert_double_equal(c.R, R, 1e-11);
				assert_double_equal(c.T, T, 1e-11);
			}
		}
	}
	film_stack_free(&st);
}

/* R + T + A = 1 for an absorbing film, with A from the field inside it:
 * A = k0 Im(N²) ∫|E|² dz / Re q0 (s-polarisation, E along y). */
static void test_absorbing_film_energy(void **state)
{
	(void)state;
	const double complex n0 = 1.0, N = 1.9 + 0.35 * I, n2 = 1.53;
	const double d = 180.0;
	struct film_stack st;

	film_stack_init(&st, n0, n2);
	film_stack_add_layer(&st, N, d);
	for (double th = 0.0; th < 85.0 * DEG; th += 12.0 * DEG) {
		for (double lambda = 400.0; lambda < 800.0; lambda += 50.0) {
			double k0 = 2.0 * M_PI / lambda;
			double beta = sin(th);
			double complex q0 = film_normal_index(n0, beta);
			double complex q1 = film_normal_index(N, beta);
			double complex q2 = film_normal_index(n2, beta);
			double complex phi = k0 * q1 * d;
			double complex a = 0.5 * (1.0 + q2 / q1) * cexp(-I * phi);
			double complex b = 0.5 * (1.0 - q2 / q1) * cexp(I * phi);
			double complex t = 2.0 * q0 / (q0 * (a + b) + q1 * (a - b));
			double complex r = t * (a + b) - 1.0;
			double complex Ep = a * t, Em = b * t;
			double kap = cimag(q1), nre = creal(q1);
			double I_pp = (1.0 - exp(-2 * k0 * kap * d)) / (2 * k0 * kap);
			double I_mm = (exp(2 * k0 * kap * d) - 1.0) / (2 * k0 * kap);
			double complex I_pm = (cexp(2.0 * I * k0 * nre * d) - 1.0) / (2.0 * I * k0 * nre);
			double field = pow(cabs(Ep), 2) * I_pp + pow(cabs(Em), 2) * I_mm +
				       2.0 * creal(Ep * conj(Em) * I_pm);
			double A = k0 * cimag(N * N) * field / creal(q0);
			struct film_rt c = coherent(&st, lambda, th, FILM_POL_S);

			assert_double_equal(c.R, pow(cabs(r), 2), 1e-12);
			assert_double_equal(c.T, creal(q2) / creal(q0) * pow(cabs(t), 2), 1e-12);
			assert_true(A > 0.0);
			assert_double_equal(c.R + c.T + A, 1.0, 1e-10);
		}
	}
	film_stack_free(&st);
}

/* Frustrated TIR: a thin low-index gap between two glasses tunnels; R + T = 1. */
static void test_frustrated_tir(void **state)
{
	(void)state;
	struct film_stack st;

	film_stack_init(&st, 1.5, 1.5);
	film_stack_add_layer(&st, 1.0, 100.0);
	for (int pol = 0; pol < 2; pol++) {
		struct film_rt c = coherent(&st, 550.0, 60.0 * DEG, pol);

		assert_physical(c);
		assert_true(c.T > 0.05 && c.T < 0.95);
		assert_double_equal(c.R + c.T, 1.0, 1e-12);
	}
	/* a thick gap does not tunnel */
	st.layers[0].thickness_nm = 5000.0;
	assert_true(coherent(&st, 550.0, 60.0 * DEG, FILM_POL_S).T < 1e-12);
	film_stack_free(&st);
}

static void nacre_stack(struct film_stack *st, double ambient, int periods)
{
	film_stack_init(st, ambient, 1.53);
	for (int i = 0; i < periods; i++) {
		film_stack_add_layer(st, 1.68, 360.0);
		film_stack_add_layer(st, 1.43, 20.0);
	}
}

/* Where a product of characteristic matrices overflows, the recursion stays finite:
 * 10,000 evanescent layers under total internal reflection. */
static void test_stability_evanescent_thick_stack(void **state)
{
	(void)state;
	struct film_stack st;
	double R, T;

	film_stack_init(&st, 1.68, 1.68);
	for (int i = 0; i < 5000; i++) {
		film_stack_add_layer(&st, 1.43, 20.0);
		film_stack_add_layer(&st, 1.33, 20.0);
	}
	for (int pol = 0; pol < 2; pol++) {
		struct film_rt c = coherent(&st, 500.0, 80.0 * DEG, pol);

		assert_physical(c);
		assert_double_equal(c.R, 1.0, 1e-12);
		film_abeles_rt(&st, 500.0, 80.0 * DEG, pol, &R, &T);
		assert_false(isfinite(R) && isfinite(T));
	}
	/* the same stack seen from inside nacre: propagating and evanescent layers alternate */
	film_stack_free(&st);
	nacre_stack(&st, 1.68, 5000);
	for (int pol = 0; pol < 2; pol++) {
		struct film_rt c = coherent(&st, 500.0, 80.0 * DEG, pol);

		assert_physical(c);
		assert_double_equal(c.R + c.T, 1.0, 1e-9);
	}
	film_stack_free(&st);
}

static void test_stability_many_layers_grazing_absorbing(void **state)
{
	(void)state;
	struct film_stack st;
	double angles[] = { 0.0, 45.0 * DEG, 89.0 * DEG, 89.999 * DEG, 90.0 * DEG };

	nacre_stack(&st, 1.0, 5000); /* 10,000 layers */
	for (size_t a = 0; a < sizeof(angles) / sizeof(angles[0]); a++) {
		for (int pol = 0; pol < 2; pol++) {
			struct film_rt c = coherent(&st, 633.0, angles[a], pol);
			struct film_rt i = incoherent(&st, 633.0, angles[a], pol);

			assert_physical(c);
			assert_physical(i);
			assert_double_equal(c.R + c.T, 1.0, 1e-9);
		}
	}
	assert_double_equal(coherent(&st, 633.0, 90.0 * DEG, FILM_POL_S).R, 1.0, 1e-12);
	assert_double_equal(coherent(&st, 633.0, 90.0 * DEG, FILM_POL_P).R, 1.0, 1e-12);
	/* strong absorption: a metal-like layer every period, micrometres of it */
	for (int j = 0; j < st.layer_count; j += 2)
		st.layers[j].index = 0.2 + 6.0 * I;
	for (size_t a = 0; a < sizeof(angles) / sizeof(angles[0]); a++) {
		struct film_rt c = coherent(&st, 450.0, angles[a], FILM_POL_UNPOLARISED);

		assert_physical(c);
		assert_true(c.T < 1e-100);
	}
	film_stack_free(&st);
}

/* A lossless slab between two media adds intensities: R = R1 + (1−R1)² R2 / (1 − R1 R2). */
static void test_incoherent_slab_closed_form(void **state)
{
	(void)state;
	struct film_stack st;

	film_stack_init(&st, 1.0, 1.0);
	film_stack_add_layer(&st, 1.68, 1e6);
	for (double th = 0.0; th < 89.0 * DEG; th += 10.0 * DEG) {
		for (int pol = 0; pol < 2; pol++) {
			double R1 = fresnel_power(1.0, 1.68, th, pol).R;
			double expect = R1 + (1 - R1) * (1 - R1) * R1 / (1 - R1 * R1);

			assert_double_equal(incoherent(&st, 500.0, th, pol).R, expect, 1e-13);
		}
	}
	/* absorption per pass: a = exp(−4π k d / λ) at normal incidence (k small) */
	st.layers[0].index = 1.68 + 1e-5 * I;
	st.layers[0].thickness_nm = 5000.0;
	{
		double a = exp(-4.0 * M_PI * 1e-5 * 5000.0 / 500.0);
		double R1 = pow(0.68 / 2.68, 2);
		double expect_T = (1 - R1) * (1 - R1) * a / (1 - R1 * R1 * a * a);
		struct film_rt i = incoherent(&st, 500.0, 0.0, FILM_POL_S);

		assert_double_equal(i.T, expect_T, 1e-8);
	}
	film_stack_free(&st);
}

static void spectra(const struct film_stack *st, const struct wavelength_grid *g, double th,
		    struct film_options *o, double *R, double *T, double *se)
{
	assert_int_equal(film_spectrum(st, g, th, o, R, T, se), 0);
}

static void test_partial_coherent_limit(void **state)
{
	(void)state;
	struct film_stack st;
	struct wavelength_grid g;
	double Rc[81], Tc[81], Rp[81], Tp[81], se[81];
	struct film_options coh = { FILM_COHERENT, FILM_POL_UNPOLARISED, 0, 1, 0 };
	struct film_options zero = { FILM_PARTIAL, FILM_POL_UNPOLARISED, 0.0, 8, 5 };
	struct film_options tiny = { FILM_PARTIAL, FILM_POL_UNPOLARISED, 0.01, 8, 5 };

	wavelength_grid_init(&g, 380, 780, 5);
	nacre_stack(&st, 1.0, 30);
	spectra(&st, &g, 20 * DEG, &coh, Rc, Tc, NULL);
	spectra(&st, &g, 20 * DEG, &zero, Rp, Tp, se);
	for (int i = 0; i < g.count; i++) {
		assert_double_equal(Rp[i], Rc[i], 1e-15);
		assert_double_equal(se[i], 0.0, 1e-12);
	}
	spectra(&st, &g, 20 * DEG, &tiny, Rp, Tp, se);
	for (int i = 0; i < g.count; i++)
		assert_double_equal(Rp[i], Rc[i], 2e-3);
	film_stack_free(&st);
}

static void test_partial_incoherent_limit(void **state)
{
	(void)state;
	struct film_stack st;
	struct wavelength_grid g;
	double Rp[41], Tp[41], se[41], Ri[41], Ti[41];
	struct film_options inc = { FILM_INCOHERENT, FILM_POL_UNPOLARISED, 0, 1, 0 };
	struct film_options wide = { FILM_PARTIAL, FILM_POL_UNPOLARISED, 3000.0, 4000, 9 };

	wavelength_grid_init(&g, 380, 780, 10);
	/* one thick film: phase averaging is exactly the incoherent sum */
	film_stack_init(&st, 1.0, 1.43);
	film_stack_add_layer(&st, 2.3, 20000.0);
	spectra(&st, &g, 30 * DEG, &inc, Ri, Ti, NULL);
	spectra(&st, &g, 30 * DEG, &wide, Rp, Tp, se);
	for (int i = 0; i < g.count; i++) {
		assert_true(se[i] > 0.0);
		assert_true(fabs(Rp[i] - Ri[i]) < 4.5 * se[i] + 1e-6);
	}
	/* a few-layer stack: the incoherent method neglects interference between paths with
	 * the same passes in another order, a second-order effect in the interface
	 * reflectances; with nacre's weak interfaces it is far below 1e-3 */
	film_stack_free(&st);
	film_stack_init(&st, 1.0, 1.53);
	for (int i = 0; i < 3; i++) {
		film_stack_add_layer(&st, 1.68, 20000.0);
		film_stack_add_layer(&st, 1.43, 20000.0);
	}
	spectra(&st, &g, 30 * DEG, &inc, Ri, Ti, NULL);
	spectra(&st, &g, 30 * DEG, &wide, Rp, Tp, se);
	for (int i = 0; i < g.count; i++)
		assert_true(fabs(Rp[i] - Ri[i]) < 4.5 * se[i] + 1e-3);
	film_stack_free(&st);
}

static void test_partial_deterministic_and_seeded(void **state)
{
	(void)state;
	struct film_stack st;
	struct wavelength_grid g;
	double a[81], b[81], c[81], T[81];
	struct film_options o = { FILM_PARTIAL, FILM_POL_UNPOLARISED, 20.0, 16, 42 };

	wavelength_grid_init(&g, 380, 780, 5);
	nacre_stack(&st, 1.0, 50);
	spectra(&st, &g, 0.0, &o, a, T, NULL);
	spectra(&st, &g, 0.0, &o, b, T, NULL);
	o.seed = 43;
	spectra(&st, &g, 0.0, &o, c, T, NULL);
	int differ = 0;

	for (int i = 0; i < g.count; i++) {
		assert_true(a[i] == b[i]);
		differ |= a[i] != c[i];
	}
	assert_true(differ);
	film_stack_free(&st);
}

static void test_identical_neighbours_and_empty_stack(void **state)
{
	(void)state;
	struct film_stack st, bare;

	/* a layer of the substrate's own index is no interface at all */
	film_stack_init(&st, 1.0, 1.53);
	film_stack_add_layer(&st, 1.53, 250.0);
	film_stack_add_layer(&st, 1.53, 250.0);
	film_stack_init(&bare, 1.0, 1.53);
	for (int pol = 0; pol < 2; pol++) {
		assert_double_equal(coherent(&st, 500, 0.6, pol).R,
				    fresnel_power(1.0, 1.53, 0.6, pol).R, 1e-14);
		assert_double_equal(coherent(&bare, 500, 0.6, pol).R,
				    fresnel_power(1.0, 1.53, 0.6, pol).R, 1e-14);
	}
	film_stack_free(&st);
	film_stack_free(&bare);
}

static void test_rejects_bad_setup(void **state)
{
	(void)state;
	struct film_stack st;
	struct film_setup setup;
	struct wavelength_grid g = { 380, 5, 81 };
	double R[81], T[81];
	struct film_options o = { FILM_PARTIAL, FILM_POL_S, 1.0, 0, 0 };

	film_stack_init(&st, 1.0 + 0.1 * I, 1.5);
	assert_int_equal(film_setup_init(&setup, &st, 0.1), -EINVAL);
	st.ambient_index = 1.0;
	assert_int_equal(film_setup_init(&setup, &st, -0.1), -EINVAL);
	assert_int_equal(film_setup_init(&setup, &st, 1.7), -EINVAL);
	assert_int_equal(film_spectrum(&st, &g, 0.0, &o, R, T, NULL), -EINVAL);
	film_stack_free(&st);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_fresnel_normal_incidence),
		cmocka_unit_test(test_fresnel_brewster),
		cmocka_unit_test(test_fresnel_against_hecht),
		cmocka_unit_test(test_fresnel_critical_angle),
		cmocka_unit_test(test_single_film_airy),
		cmocka_unit_test(test_quarter_wave_stack),
		cmocka_unit_test(test_lossless_energy_conservation),
		cmocka_unit_test(test_s_equals_p_at_normal_incidence),
		cmocka_unit_test(test_against_characteristic_matrix),
		cmocka_unit_test(test_absorbing_film_energy),
		cmocka_unit_test(test_frustrated_tir),
		cmocka_unit_test(test_stability_evanescent_thick_stack),
		cmocka_unit_test(test_stability_many_layers_grazing_absorbing),
		cmocka_unit_test(test_incoherent_slab_closed_form),
		cmocka_unit_test(test_partial_coherent_limit),
		cmocka_unit_test(test_partial_incoherent_limit),
		cmocka_unit_test(test_partial_deterministic_and_seeded),
		cmocka_unit_test(test_identical_neighbours_and_empty_stack),
		cmocka_unit_test(test_rejects_bad_setup),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
