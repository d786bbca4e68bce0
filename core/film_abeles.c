/* Macleod, Thin-Film Optical Filters, §2.2.3: [B C]ᵀ = Π_j M_j [1 η_sub]ᵀ with
 * M_j = [[cos β, −i sin β / η_j], [−i η_j sin β, cos β]],
 * r = (η0 B − C)/(η0 B + C), T = 4 Re η0 Re η_sub / |η0 B + C|². */
#include "film_abeles.h"

#include <complex.h>
#include <math.h>

#include "film.h"

static double complex admittance(double complex index, double complex q, int pol)
{
	return pol ? index * index / q : q;
}

void film_abeles_rt(const struct film_stack *st, double lambda_nm, double theta_rad, int pol,
		    double *R, double *T)
{
	double beta = creal(st->ambient_index) * sin(theta_rad);
	double complex q0 = film_normal_index(st->ambient_index, beta);
	double complex qs = film_normal_index(st->substrate_index, beta);
	double complex eta0 = admittance(st->ambient_index, q0, pol);
	double complex etas = admittance(st->substrate_index, qs, pol);
	double complex B = 1.0, C = etas;

	for (int j = st->layer_count - 1; j >= 0; j--) {
		double complex n = st->layers[j].index;
		double complex q = film_normal_index(n, beta);
		double complex eta = admittance(n, q, pol);
		double complex b = 2.0 * M_PI / lambda_nm * q * st->layers[j].thickness_nm;
		double complex cb = ccos(b), sb = csin(b);
		double complex B2 = cb * B - I * sb / eta * C;

		C = -I * eta * sb * B + cb * C;
		B = B2;
	}
	*R = pow(cabs((eta0 * B - C) / (eta0 * B + C)), 2);
	*T = 4.0 * creal(eta0) * creal(etas) / pow(cabs(eta0 * B + C), 2);
}
