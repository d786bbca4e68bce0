/* Colour science: spectra to XYZ, sRGB, CIELAB and CIEDE2000 (see colour.h). */
#include <errno.h>
#include <math.h>
#include <stdlib.h>

#include "colour.h"
#include "data_tables.h"

#define PI 3.14159265358979323846

/* Hat functions are cut at the grid's ends; this much slack (in steps) absorbs the rounding in
 * start + step * (count - 1) so a grid ending at 780 nm still takes the 780 nm CMF sample. */
#define GRID_END_SLACK 1e-9

/* Add light × CMF at one 1 nm CMF sample to the weights of the nodes whose hat covers it. */
static void weights_add_sample(struct colour_weights *cw, const struct wavelength_grid *grid,
			       double lambda_nm, const double sc[3])
{
	int n = grid->count;
	double t, f;
	int j, c;

	if (n == 1) {
		/* A single sample stands for the band start ± step/2. */
		if (fabs(lambda_nm - grid->start_nm) <= grid->step_nm / 2.0)
			for (c = 0; c < 3; c++)
				cw->w[c][0] += sc[c];
		return;
	}

	t = (lambda_nm - grid->start_nm) / grid->step_nm;
	if (t < -GRID_END_SLACK || t > (n - 1) + GRID_END_SLACK)
		return;
	j = (int)floor(t);
	if (j < 0)
		j = 0;
	if (j > n - 2)
		j = n - 2;
	f = t - j;
	if (f < 0.0)
		f = 0.0;
	if (f > 1.0)
		f = 1.0;
	for (c = 0; c < 3; c++) {
		cw->w[c][j] += (1.0 - f) * sc[c];
		cw->w[c][j + 1] += f * sc[c];
	}
}

/*
 * CIE 15:2004 §7.1: X = k Σ S(λ) R(λ) x̄(λ) Δλ, k = 1 / Σ S(λ) ȳ(λ) Δλ, summed over the 1 nm CMF
 * table; R is piecewise linear in the grid samples, so each sample's weight is the sum of
 * its hat function times S × CMF.  Δλ (1 nm) cancels in k.
 */
int colour_weights_init(struct colour_weights *cw, const struct wavelength_grid *grid,
			const struct illuminant *light)
{
	const struct data_table *cmf = &data_ciexyz31_1;
	double y_sum = 0.0, k;
	int row, c, i;

	if (!cw)
		return -EINVAL;
	cw->count = 0;
	cw->w[0] = cw->w[1] = cw->w[2] = NULL;
	if (!grid || !light || grid->count < 1 || !isfinite(grid->start_nm) ||
	    !isfinite(grid->step_nm) || !(grid->step_nm > 0.0))
		return -EINVAL;

	for (c = 0; c < 3; c++) {
		cw->w[c] = calloc((size_t)grid->count, sizeof(*cw->w[c]));
		if (!cw->w[c]) {
			colour_weights_free(cw);
			return -ENOMEM;
		}
	}
	cw->count = grid->count;

	for (row = 0; row < cmf->rows; row++) {
		const double *r = &cmf->values[(long)row * cmf->cols];
		double s = illuminant_spd(light, r[0]);
		double sc[3] = { s * r[1], s * r[2], s * r[3] };

		y_sum += sc[1];
		weights_add_sample(cw, grid, r[0], sc);
	}
	/* A light with no power where the eye sees cannot be normalised. */
	if (!(y_sum > 0.0) || !isfinite(y_sum)) {
		colour_weights_free(cw);
		return -EINVAL;
	}

	k = 1.0 / y_sum;
	for (c = 0; c < 3; c++)
		for (i = 0; i < cw->count; i++)
			cw->w[c][i] *= k;
	return 0;
}

void colour_weights_free(struct colour_weights *cw)
{
	int c;

	if (!cw)
		return;
	for (c = 0; c < 3; c++) {
		free(cw->w[c]);
		cw->w[c] = NULL;
	}
	cw->count = 0;
}

void colour_spectrum_to_xyz(const struct colour_weights *cw, const double *values,
			    double xyz[3])
{
	int c, i;

	for (c = 0; c < 3; c++) {
		double sum = 0.0;

		for (i = 0; i < cw->count; i++)
			sum += values[i] * cw->w[c][i];
		xyz[c] = sum;
	}
}

void colour_xyz_to_xy(const double xyz[3], double xy[2])
{
	double sum = xyz[0] + xyz[1] + xyz[2];

	if (sum == 0.0) {
		xy[0] = xy[1] = 0.0;
		return;
	}
	xy[0] = xyz[0] / sum;
	xy[1] = xyz[1] / sum;
}

/* IEC 61966-2-1 XYZ → linear sRGB, to the precision B. Lindbloom gives (sRGB, D65). */
static const double xyz_to_srgb[3][3] = {
	{ 3.2404542, -1.5371385, -0.4985314 },
	{ -0.9692660, 1.8760108, 0.0415560 },
	{ 0.0556434, -0.2040259, 1.0572252 },
};

/* The exact inverse of xyz_to_srgb (computed in rational arithmetic, rounded to double);
 * it agrees with Lindbloom's published RGB → XYZ matrix to its 7 decimals. */
static const double srgb_to_xyz[3][3] = {
	{ 0.41245643226823603, 0.35757607628002747, 0.18043748029445009 },
	{ 0.212672846318362, 0.71515216715488084, 0.07217499957321262 },
	{ 0.019333904103299021, 0.11919202824322096, 0.95030407367740399 },
};

static void mat3_apply(const double m[3][3], const double in[3], double out[3])
{
	double r[3];
	int i;

	for (i = 0; i < 3; i++)
		r[i] = m[i][0] * in[0] + m[i][1] * in[1] + m[i][2] * in[2];
	for (i = 0; i < 3; i++)
		out[i] = r[i];
}

void colour_xyz_to_srgb_linear(const double xyz[3], double rgb[3])
{
	mat3_apply(xyz_to_srgb, xyz, rgb);
}

void colour_srgb_linear_to_xyz(const double rgb[3], double xyz[3])
{
	mat3_apply(srgb_to_xyz, rgb, xyz);
}

/* IEC 61966-2-1 transfer function; NaN passes through unchanged. */
double colour_srgb_encode(double linear)
{
	if (isnan(linear))
		return linear;
	if (linear <= 0.0)
		return 0.0;
	if (linear >= 1.0)
		return 1.0;
	if (linear <= 0.0031308)
		return 12.92 * linear;
	return 1.055 * pow(linear, 1.0 / 2.4) - 0.055;
}

double colour_srgb_decode(double encoded)
{
	if (isnan(encoded))
		return encoded;
	if (encoded <= 0.0)
		return 0.0;
	if (encoded >= 1.0)
		return 1.0;
	if (encoded <= 0.04045)
		return encoded / 12.92;
	return pow((encoded + 0.055) / 1.055, 2.4);
}

/* CIE 15:2004 §8.2.1, with ε = 216/24389 and κ = 24389/27 (the exact form of 0.008856, 903.3). */
static double lab_f(double t)
{
	const double epsilon = 216.0 / 24389.0;
	const double kappa = 24389.0 / 27.0;

	return t > epsilon ? cbrt(t) : (kappa * t + 16.0) / 116.0;
}

void colour_xyz_to_lab(const double xyz[3], const double white_xyz[3], double lab[3])
{
	double fx = lab_f(xyz[0] / white_xyz[0]);
	double fy = lab_f(xyz[1] / white_xyz[1]);
	double fz = lab_f(xyz[2] / white_xyz[2]);

	lab[0] = 116.0 * fy - 16.0;
	lab[1] = 500.0 * (fx - fy);
	lab[2] = 200.0 * (fy - fz);
}

/* CIE 15:2004 §7.1 with R = 1: the white of D65 under the 1931 observer, at the CMFs' 1 nm. */
void colour_d65_white_xyz(double white_xyz[3])
{
	const struct data_table *cmf = &data_ciexyz31_1;
	const struct illuminant d65 = { .kind = ILLUMINANT_D65 };
	double sum[3] = { 0.0, 0.0, 0.0 };
	int row, c;

	for (row = 0; row < cmf->rows; row++) {
		const double *r = &cmf->values[(long)row * cmf->cols];
		double s = illuminant_spd(&d65, r[0]);

		for (c = 0; c < 3; c++)
			sum[c] += s * r[c + 1];
	}
	for (c = 0; c < 3; c++)
		white_xyz[c] = sum[c] / sum[1];
}

static double deg_to_rad(double deg)
{
	return deg * (PI / 180.0);
}

/* Hue angle in degrees, [0, 360); 0 when a = b = 0 (Sharma et al. 2005, eq. 4 note). */
static double hue_deg(double b, double a)
{
	double h;

	if (a == 0.0 && b == 0.0)
		return 0.0;
	h = atan2(b, a) * (180.0 / PI);
	return h < 0.0 ? h + 360.0 : h;
}

/*
 * CIEDE2000, following Sharma, Wu & Dalal, "The CIEDE2000 color-difference formula:
 * implementation notes, supplementary test data, and mathematical observations",
 * Color Res. Appl. 30(1), 2005, eqs. 1–22, kL = kC = kH = 1.
 */
double colour_delta_e2000(const double lab1[3], const double lab2[3])
{
	const double pow25_7 = 6103515625.0; /* 25^7 */
	double c1 = hypot(lab1[1], lab1[2]);
	double c2 = hypot(lab2[1], lab2[2]);
	double c_mean = (c1 + c2) / 2.0;
	double c_mean7 = pow(c_mean, 7.0);
	double g = 0.5 * (1.0 - sqrt(c_mean7 / (c_mean7 + pow25_7)));
	double a1p = (1.0 + g) * lab1[1];
	double a2p = (1.0 + g) * lab2[1];
	double c1p = hypot(a1p, lab1[2]);
	double c2p = hypot(a2p, lab2[2]);
	double h1p = hue_deg(lab1[2], a1p);
	double h2p = hue_deg(lab2[2], a2p);
	double dlp = lab2[0] - lab1[0];
	double dcp = c2p - c1p;
	double dhp, dhp_big, lp_mean, cp_mean, hp_mean, cp_mean7, t, dtheta, rc, sl, sc, sh, rt;
	double lm50sq, tl, tc, th;

	/* eq. 10: Δh' is 0 when either chroma is 0, else the short way round. */
	if (c1p * c2p == 0.0) {
		dhp = 0.0;
	} else {
		dhp = h2p - h1p;
		if (dhp > 180.0)
			dhp -= 360.0;
		else if (dhp < -180.0)
			dhp += 360.0;
	}
	dhp_big = 2.0 * sqrt(c1p * c2p) * sin(deg_to_rad(dhp / 2.0));

	lp_mean = (lab1[0] + lab2[0]) / 2.0;
	cp_mean = (c1p + c2p) / 2.0;

	/* eq. 14: the mean hue is the sum when either chroma is 0, else the short-arc mean. */
	if (c1p * c2p == 0.0)
		hp_mean = h1p + h2p;
	else if (fabs(h1p - h2p) <= 180.0)
		hp_mean = (h1p + h2p) / 2.0;
	else if (h1p + h2p < 360.0)
		hp_mean = (h1p + h2p + 360.0) / 2.0;
	else
		hp_mean = (h1p + h2p - 360.0) / 2.0;

	t = 1.0 - 0.17 * cos(deg_to_rad(hp_mean - 30.0)) +
	    0.24 * cos(deg_to_rad(2.0 * hp_mean)) +
	    0.32 * cos(deg_to_rad(3.0 * hp_mean + 6.0)) -
	    0.20 * cos(deg_to_rad(4.0 * hp_mean - 63.0));
	dtheta = 30.0 * exp(-pow((hp_mean - 275.0) / 25.0, 2.0));
	cp_mean7 = pow(cp_mean, 7.0);
	rc = 2.0 * sqrt(cp_mean7 / (cp_mean7 + pow25_7));
	lm50sq = (lp_mean - 50.0) * (lp_mean - 50.0);
	sl = 1.0 + 0.015 * lm50sq / sqrt(20.0 + lm50sq);
	sc = 1.0 + 0.045 * cp_mean;
	sh = 1.0 + 0.015 * cp_mean * t;
	rt = -sin(deg_to_rad(2.0 * dtheta)) * rc;

	tl = dlp / sl;
	tc = dcp / sc;
	th = dhp_big / sh;
	return sqrt(tl * tl + tc * tc + th * th + rt * tc * th);
}
