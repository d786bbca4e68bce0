/* Multilayer thin-film optics. Conventions and sources:
 *  - fields ~ exp(i(k·r − ωt)), index n + ik with k >= 0;
 *  - tangential-field Fresnel coefficients with tilted admittances η_s = n cos θ,
 *    η_p = n / cos θ (H. A. Macleod, Thin-Film Optical Filters, 4th ed., §2.2), so one
 *    recursion serves both polarisations and T = Re η_sub / Re η_0 · |t|²;
 *  - the coherent stack by the Rouard (Airy) recursion from the substrate up
 *    (Heavens, Optical Properties of Thin Solid Films, 1955, §4.3; Born & Wolf §1.6):
 *        r_j = (ρ_j + r_{j+1} e^{2iβ}) / (1 + ρ_j r_{j+1} e^{2iβ}),  β = k0 q d,
 *    which carries only bounded quantities, unlike a product of characteristic matrices;
 *  - the incoherent stack by the same recursion on intensities
 *    (Katsidis & Siapkas, Appl. Opt. 41, 3978 (2002)). */
#include "film.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "rng.h"

double complex film_normal_index(double complex index, double beta)
{
	double complex q = csqrt(index * index - beta * beta);

	/* Choose the decaying (or forward-propagating) root. */
	if (cimag(q) < 0.0 || (cimag(q) == 0.0 && creal(q) < 0.0))
		q = -q;
	return q;
}

void fresnel_interface(double complex index_a, double complex q_a, double complex index_b,
		       double complex q_b, struct fresnel_coefficients *out)
{
	double complex den_s = q_a + q_b;
	/* η_p = n²/q; multiplied through by q_a q_b so grazing (q = 0) stays finite. */
	double complex pa = index_a * index_a * q_b;
	double complex pb = index_b * index_b * q_a;
	double complex den_p = pa + pb;

	if (den_s == 0.0) {
		out->r_s = 0.0;
		out->t_s = 1.0;
	} else {
		out->r_s = (q_a - q_b) / den_s;
		out->t_s = 2.0 * q_a / den_s;
	}
	if (den_p == 0.0) {
		out->r_p = 0.0;
		out->t_p = 1.0;
	} else {
		out->r_p = (pa - pb) / den_p;
		out->t_p = 2.0 * pa / den_p;
	}
}

/* Re η for power flow: η_s = q, η_p = n²/q; 0 where q = 0 (no flow across the normal). */
static double admittance_re(double complex index, double complex q, int pol)
{
	if (q == 0.0)
		return 0.0;
	return pol == FILM_POL_S ? creal(q) : creal(index * index / q);
}

static double transmit_ratio(double complex index_a, double complex q_a,
			     double complex index_b, double complex q_b, int pol)
{
	double eta_a = admittance_re(index_a, q_a, pol);

	return eta_a > 0.0 ? admittance_re(index_b, q_b, pol) / eta_a : 0.0;
}

static double norm2(double complex z)
{
	return creal(z) * creal(z) + cimag(z) * cimag(z);
}

struct film_rt fresnel_power(double complex index_a, double complex index_b, double theta_a_rad,
			     enum film_polarisation pol)
{
	double beta = creal(index_a) * sin(theta_a_rad);
	double complex q_a = film_normal_index(index_a, beta);
	double complex q_b = film_normal_index(index_b, beta);
	struct fresnel_coefficients c;
	struct film_rt s, p;

	fresnel_interface(index_a, q_a, index_b, q_b, &c);
	s.R = norm2(c.r_s);
	s.T = transmit_ratio(index_a, q_a, index_b, q_b, FILM_POL_S) * norm2(c.t_s);
	p.R = norm2(c.r_p);
	p.T = transmit_ratio(index_a, q_a, index_b, q_b, FILM_POL_P) * norm2(c.t_p);
	if (pol == FILM_POL_S)
		return s;
	if (pol == FILM_POL_P)
		return p;
	return (struct film_rt){ 0.5 * (s.R + p.R), 0.5 * (s.T + p.T) };
}

static double complex medium_index(const struct film_stack *stack, int medium)
{
	if (medium == 0)
		return stack->ambient_index;
	if (medium == stack->layer_count + 1)
		return stack->substrate_index;
	return stack->layers[medium - 1].index;
}

int film_setup_init(struct film_setup *setup, const struct film_stack *stack, double theta_rad)
{
	int media = stack->layer_count + 2;
	double complex n0 = stack->ambient_index;
	double complex n_sub = stack->substrate_index;
	double beta;

	memset(setup, 0, sizeof(*setup));
	if (!(theta_rad >= 0.0 && theta_rad <= M_PI / 2 + 1e-12) || cimag(n0) != 0.0 ||
	    !(creal(n0) > 0.0))
		return -EINVAL;
	if (theta_rad > M_PI / 2)
		theta_rad = M_PI / 2;

	setup->q = malloc(sizeof(*setup->q) * media);
	setup->iface = malloc(sizeof(*setup->iface) * (media - 1));
	if (!setup->q || !setup->iface) {
		film_setup_free(setup);
		return -ENOMEM;
	}
	setup->layer_count = stack->layer_count;
	beta = creal(n0) * sin(theta_rad); /* Snell invariant n sin θ */
	for (int m = 0; m < media; m++)
		setup->q[m] = film_normal_index(medium_index(stack, m), beta);
	for (int j = 0; j < media - 1; j++)
		fresnel_interface(medium_index(stack, j), setup->q[j], medium_index(stack, j + 1),
				  setup->q[j + 1], &setup->iface[j]);

	for (int pol = 0; pol < 2; pol++)
		setup->eta_ratio[pol] =
			transmit_ratio(n0, setup->q[0], n_sub, setup->q[media - 1], pol);
	setup->thickness_nm = NULL;
	if (stack->layer_count > 0) {
		/* film_layer is {index, thickness}: keep a flat copy of thicknesses. */
		double *d = malloc(sizeof(*d) * stack->layer_count);

		if (!d) {
			film_setup_free(setup);
			return -ENOMEM;
		}
		for (int j = 0; j < stack->layer_count; j++)
			d[j] = stack->layers[j].thickness_nm;
		setup->thickness_nm = d;
	}
	return 0;
}

void film_setup_free(struct film_setup *setup)
{
	free(setup->q);
	free(setup->iface);
	free(setup->thickness_nm);
	memset(setup, 0, sizeof(*setup));
}

/* e^{iβ} with β = k0 q d: |e^{iβ}| = exp(−k0 Im(q) d) <= 1. */
static double complex layer_phase(double complex q, double k0_d)
{
	double mag = exp(-k0_d * cimag(q));
	double arg = k0_d * creal(q);

	return mag * cos(arg) + I * (mag * sin(arg));
}

void film_setup_coherent(const struct film_setup *setup, const double *thickness_nm,
			 double lambda_nm, struct film_rt out[2])
{
	const int L = setup->layer_count;
	const double k0 = 2.0 * M_PI / lambda_nm;
	const double *d = thickness_nm ? thickness_nm : setup->thickness_nm;
	double complex r_s = setup->iface[L].r_s, t_s = setup->iface[L].t_s;
	double complex r_p = setup->iface[L].r_p, t_p = setup->iface[L].t_p;

	for (int j = L; j >= 1; j--) {
		const struct fresnel_coefficients *c = &setup->iface[j - 1];
		double complex e1 = layer_phase(setup->q[j], k0 * d[j - 1]);
		double complex e2 = e1 * e1;
		double complex den_s = 1.0 + c->r_s * r_s * e2;
		double complex den_p = 1.0 + c->r_p * r_p * e2;

		r_s = (c->r_s + r_s * e2) / den_s;
		t_s = c->t_s * t_s * e1 / den_s;
		r_p = (c->r_p + r_p * e2) / den_p;
		t_p = c->t_p * t_p * e1 / den_p;
	}
	out[0].R = norm2(r_s);
	out[0].T = setup->eta_ratio[0] * norm2(t_s);
	out[1].R = norm2(r_p);
	out[1].T = setup->eta_ratio[1] * norm2(t_p);
}

void film_setup_incoherent(const struct film_setup *setup, double lambda_nm,
			   struct film_rt out[2])
{
	const int L = setup->layer_count;
	const double k0 = 2.0 * M_PI / lambda_nm;

	for (int pol = 0; pol < 2; pol++) {
		const struct fresnel_coefficients *last = &setup->iface[L];
		double R = norm2(pol ? last->r_p : last->r_s);
		double tau = norm2(pol ? last->t_p : last->t_s); /* |t|², admittances at the end */

		for (int j = L; j >= 1; j--) {
			const struct fresnel_coefficients *c = &setup->iface[j - 1];
			double complex r = pol ? c->r_p : c->r_s;
			double complex t = pol ? c->t_p : c->t_s;

			if (!(creal(setup->q[j]) > 0.0)) {
				/* evanescent layer: no phase to average and no power carried across;
				 * the incoherent picture ends here (tunnelling is coherent) */
				R = norm2(r);
				tau = 0.0;
				continue;
			}
			/* one pass through layer j: |e^{iβ}|² */
			double pass = exp(-2.0 * k0 * setup->thickness_nm[j - 1] *
					  cimag(setup->q[j]));
			double rho = norm2(r);
			double den = 1.0 - rho * R * pass * pass;

			/* t01 t10 = 1 − r01² for tangential-field coefficients */
			R = rho + norm2(1.0 - r * r) * pass * pass * R / den;
			tau = norm2(t) * pass * tau / den;
		}
		out[pol].R = R;
		out[pol].T = setup->eta_ratio[pol] * tau;
	}
}

static struct film_rt combine(const struct film_rt rt[2], enum film_polarisation pol)
{
	if (pol == FILM_POL_S)
		return rt[0];
	if (pol == FILM_POL_P)
		return rt[1];
	return (struct film_rt){ 0.5 * (rt[0].R + rt[1].R), 0.5 * (rt[0].T + rt[1].T) };
}

static void draw_thicknesses(const struct film_stack *stack, double jitter_nm, uint64_t seed,
			     uint64_t sample, double *d)
{
	struct rng rng;

	rng_stream(&rng, seed, sample);
	for (int j = 0; j < stack->layer_count; j++) {
		double x = stack->layers[j].thickness_nm + jitter_nm * rng_gaussian(&rng);

		d[j] = x > 0.0 ? x : 0.0;
	}
}

static int partial_spectrum(const struct film_stack *stack, const struct film_setup *setup,
			    const struct wavelength_grid *grid, const struct film_options *opt,
			    double *R, double *T, double *R_stderr)
{
	const int n = grid->count;
	double *d = malloc(sizeof(*d) * (stack->layer_count > 0 ? stack->layer_count : 1));
	double *m2 = calloc(n, sizeof(*m2));

	if (!d || !m2) {
		free(d);
		free(m2);
		return -ENOMEM;
	}
	for (int i = 0; i < n; i++)
		R[i] = T[i] = 0.0;
	/* Samples in sequence, wavelengths in parallel: each sum is in a fixed order.
	 * Running mean and M2 by Welford's update, exact when every sample agrees. */
	for (int s = 0; s < opt->samples; s++) {
		draw_thicknesses(stack, opt->jitter_nm, opt->seed, (uint64_t)s, d);
#pragma omp parallel for schedule(static)
		for (int i = 0; i < n; i++) {
			struct film_rt rt[2], c;
			double delta;

			film_setup_coherent(setup, d, wavelength_grid_nm(grid, i), rt);
			c = combine(rt, opt->pol);
			delta = c.R - R[i];
			R[i] += delta / (s + 1);
			m2[i] += delta * (c.R - R[i]);
			T[i] += (c.T - T[i]) / (s + 1);
		}
	}
	if (R_stderr) {
		for (int i = 0; i < n; i++)
			R_stderr[i] = opt->samples > 1 ?
				sqrt(m2[i] / (opt->samples - 1) / opt->samples) : 0.0;
	}
	free(d);
	free(m2);
	return 0;
}

int film_spectrum(const struct film_stack *stack, const struct wavelength_grid *grid,
		  double theta_rad, const struct film_options *opt, double *R, double *T,
		  double *R_stderr)
{
	struct film_setup setup;
	int ret;

	if (grid->count <= 0 || !(grid->start_nm > 0.0) ||
	    (opt->mode == FILM_PARTIAL && (opt->samples < 1 || !(opt->jitter_nm >= 0.0))))
		return -EINVAL;
	ret = film_setup_init(&setup, stack, theta_rad);
	if (ret)
		return ret;

	if (opt->mode == FILM_PARTIAL) {
		ret = partial_spectrum(stack, &setup, grid, opt, R, T, R_stderr);
		goto out_free_setup;
	}
#pragma omp parallel for schedule(static)
	for (int i = 0; i < grid->count; i++) {
		struct film_rt rt[2], c;

		if (opt->mode == FILM_INCOHERENT)
			film_setup_incoherent(&setup, wavelength_grid_nm(grid, i), rt);
		else
			film_setup_coherent(&setup, NULL, wavelength_grid_nm(grid, i), rt);
		c = combine(rt, opt->pol);
		R[i] = c.R;
		T[i] = c.T;
		if (R_stderr)
			R_stderr[i] = 0.0;
	}
out_free_setup:
	film_setup_free(&setup);
	return ret;
}
