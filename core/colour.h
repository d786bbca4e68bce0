/* Colour science: spectra to CIE XYZ, sRGB and CIELAB, and colour differences (ΔE2000). */
#ifndef PEARLRIG_COLOUR_H
#define PEARLRIG_COLOUR_H

#include "illuminant.h"
#include "spectrum.h"

/* Integration weights that turn a spectrum sampled on a grid into XYZ under one light and the
 * CIE 1931 2° observer:  XYZ[c] = sum_i value[i] * w[c][i].
 * The spectrum is taken as piecewise linear between grid samples (0 outside the grid) and
 * integrated against light × CMF at the CMFs' native 1 nm, so coarse grids lose little.
 * Scaled so that value[i] = 1 everywhere (a perfect reflector) gives Y = 1 when the grid
 * covers 380–780 nm. */
struct colour_weights {
	int count;
	double *w[3];
};

/* Returns 0, -EINVAL for an empty grid, -ENOMEM. */
int colour_weights_init(struct colour_weights *cw, const struct wavelength_grid *grid,
			const struct illuminant *light);
void colour_weights_free(struct colour_weights *cw);

/* XYZ of a spectrum on the grid the weights were made for. */
void colour_spectrum_to_xyz(const struct colour_weights *cw, const double *values,
			    double xyz[3]);

/* Chromaticity x, y (0, 0 for black). */
void colour_xyz_to_xy(const double xyz[3], double xy[2]);

/* XYZ (D65-relative, Y = 1 white) to linear sRGB: IEC 61966-2-1 matrix. */
void colour_xyz_to_srgb_linear(const double xyz[3], double rgb[3]);
void colour_srgb_linear_to_xyz(const double rgb[3], double xyz[3]);

/* sRGB transfer function: 12.92 x for x <= 0.0031308, else 1.055 x^(1/2.4) − 0.055.
 * Inputs outside [0, 1] are clamped. */
double colour_srgb_encode(double linear);
double colour_srgb_decode(double encoded);

/* CIELAB (CIE 15:2004) relative to a white point (XYZ, Y = 1). */
void colour_xyz_to_lab(const double xyz[3], const double white_xyz[3], double lab[3]);

/* The D65 white point, Y = 1, from the 1 nm CMFs and the daylight components. */
void colour_d65_white_xyz(double white_xyz[3]);

/* CIEDE2000 colour difference (Sharma, Wu, Dalal 2005), kL = kC = kH = 1. */
double colour_delta_e2000(const double lab1[3], const double lab2[3]);

#endif
