/* Reflectance and transmittance of planar multilayers: coherent (thin-film interference),
 * incoherent (intensities), and partially coherent (averaged over thickness disorder).
 *
 * Coherent stacks use the Rouard / Airy recursion on reflection coefficients from the substrate
 * up: every quantity it carries is a reflection or transmission coefficient of a passive
 * sub-stack (|r| <= 1) and every phase factor decays (Im(n cos θ) >= 0), so thousands of
 * layers, evanescent layers (TIR) and strong absorption cannot overflow. See docs/model.md. */
#ifndef PEARLRIG_FILM_H
#define PEARLRIG_FILM_H

#include <complex.h>
#include <stdint.h>

#include "film_stack.h"
#include "spectrum.h"

enum film_polarisation { FILM_POL_S, FILM_POL_P, FILM_POL_UNPOLARISED };
enum film_mode { FILM_COHERENT, FILM_INCOHERENT, FILM_PARTIAL };

/* Power reflectance and transmittance (into the substrate, just past its interface). */
struct film_rt {
	double R;
	double T;
};

/* Fresnel amplitude coefficients at one interface between media a and b, for the tangential
 * field components (Macleod's tilted admittances η_s = n cos θ, η_p = n / cos θ), given
 * q = n cos θ in each medium. r_p has the sign of (η_a − η_b)/(η_a + η_b). */
struct fresnel_coefficients {
	double complex r_s, t_s, r_p, t_p;
};
void fresnel_interface(double complex index_a, double complex q_a, double complex index_b,
		       double complex q_b, struct fresnel_coefficients *out);

/* q = n cos θ in a medium of index n for light with invariant n0 sin θ0 = beta:
 * sqrt(n² − β²), on the branch with Im q >= 0 (decaying), Re q >= 0 when Im q = 0. */
double complex film_normal_index(double complex index, double beta);

/* Power reflectance and transmittance of a single interface from the ambient side. */
struct film_rt fresnel_power(double complex index_a, double complex index_b, double theta_a_rad,
			     enum film_polarisation pol);

/* Angle-dependent, wavelength-independent part of a stack (indices do not disperse):
 * q in every medium and the Fresnel coefficients of every interface. Reused across
 * wavelengths and disorder samples; nothing is allocated after film_setup_init. */
struct film_setup {
	int layer_count;
	double complex *q;                   /* media 0 (ambient) .. layer_count + 1 (substrate) */
	struct fresnel_coefficients *iface;  /* interface j: between medium j and j + 1 */
	double q_ambient_re;                 /* Re η of the ambient, s and p */
	double eta_ratio[2];                 /* Re η_substrate / Re η_ambient for s and p */
	double *thickness_nm;                /* the stack's own thicknesses */
};

/* Returns 0, -EINVAL (theta outside [0, 90°], absorbing ambient), -ENOMEM. */
int film_setup_init(struct film_setup *setup, const struct film_stack *stack, double theta_rad);
void film_setup_free(struct film_setup *setup);

/* Coherent R, T for s (out[0]) and p (out[1]) at one wavelength. thickness_nm overrides the
 * stack's thicknesses (layer_count values) or is NULL. */
void film_setup_coherent(const struct film_setup *setup, const double *thickness_nm,
			 double lambda_nm, struct film_rt out[2]);

/* Incoherent R, T for s and p: intensities add, each pass attenuated by exp(−2 k0 Im(q) d). */
void film_setup_incoherent(const struct film_setup *setup, double lambda_nm,
			   struct film_rt out[2]);

struct film_options {
	enum film_mode mode;
	enum film_polarisation pol;
	double jitter_nm; /* FILM_PARTIAL: Gaussian thickness standard deviation, every layer */
	int samples;      /* FILM_PARTIAL: disorder realisations averaged */
	uint64_t seed;    /* FILM_PARTIAL */
};

/* Spectra R[i], T[i] on the grid at incidence theta_rad in the ambient. Partial coherence
 * averages the coherent result over `samples` stacks whose thicknesses are drawn independently
 * per layer from N(d, jitter²) (clamped at 0); the same draws serve every wavelength, and the
 * result does not depend on the thread count. R_stderr (may be NULL) receives the standard
 * error of the partial mean (0 otherwise). Returns 0, -EINVAL, -ENOMEM. */
int film_spectrum(const struct film_stack *stack, const struct wavelength_grid *grid,
		  double theta_rad, const struct film_options *opt, double *R, double *T,
		  double *R_stderr);

#endif
