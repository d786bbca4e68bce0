/* The textbook characteristic-matrix (Abelès) formulation of a coherent multilayer, kept as an
 * independent cross-check and speed baseline for core/film.c. It multiplies matrices whose
 * entries grow as cosh(Im β): thick absorbing or evanescent stacks overflow to inf/NaN, which is
 * why the renderer and every command use film.h instead. */
#ifndef PEARLRIG_FILM_ABELES_H
#define PEARLRIG_FILM_ABELES_H

#include "film_stack.h"

/* R and T for polarisation pol (0 = s, 1 = p) at one wavelength and incidence angle. */
void film_abeles_rt(const struct film_stack *stack, double lambda_nm, double theta_rad, int pol,
		    double *R, double *T);

#endif
