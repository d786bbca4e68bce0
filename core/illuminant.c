/* Light source spectra (see illuminant.h). */
#include <errno.h>
#include <math.h>
#include <stddef.h>

#include "data_tables.h"
#include "illuminant.h"

/* Second radiation constant used by CIE 15:2004 for illuminant A, in m K. */
#define PLANCK_C2_M_K 1.4388e-2
#define ILLUMINANT_A_K 2856.0
/* D65: nominal 6500 K on the old (c2 = 1.4380e-2) scale, restated with c2 = 1.4388e-2. */
#define D65_CCT_K (6500.0 * 1.4388 / 1.4380)

/*
 * CIE 15:2004 §3.1, eqs. 3.3–3.6: chromaticity of daylight (xD polynomial for 4000–7000 K)
 * and the weights of S1, S2.  For D65 this gives M1 = −0.29465, M2 = −0.68913; they are not
 * rounded to three decimals, so values differ from the tabulated D65 by < 0.02.
 */
static void daylight_m1_m2(double cct_k, double *m1, double *m2)
{
	double t = cct_k;
	double xd = -4.6070e9 / (t * t * t) + 2.9678e6 / (t * t) + 0.09911e3 / t + 0.244063;
	double yd = -3.000 * xd * xd + 2.870 * xd - 0.275;
	double m = 0.0241 + 0.2562 * xd - 0.7341 * yd;

	*m1 = (-1.3515 - 1.7703 * xd + 5.9114 * yd) / m;
	*m2 = (0.0300 - 31.4424 * xd + 30.0717 * yd) / m;
}

/* S0 + M1 S1 + M2 S2 with the 10 nm components interpolated linearly; 0 outside 300–830 nm. */
static double daylight_spd(double cct_k, double lambda_nm)
{
	const struct data_table *t = &data_cie_daylight_components_10nm;
	double m1, m2, s;

	daylight_m1_m2(cct_k, &m1, &m2);
	s = data_table_interp(t, 1, lambda_nm) + m1 * data_table_interp(t, 2, lambda_nm) +
	    m2 * data_table_interp(t, 3, lambda_nm);
	return s > 0.0 ? s : 0.0;
}

/*
 * Planck's law relative to its value at 560 nm (CIE 15:2004 eq. 3.1 for illuminant A):
 *   S(λ) / S(560) = (560/λ)^5 (exp(c2/(560 nm T)) − 1) / (exp(c2/(λ T)) − 1).
 * The ratio of the two (e^a − 1) terms is written as e^(a−b) (1 − e^−a) / (1 − e^−b) so it
 * stays finite where both exponentials overflow (low T): finite over 380–780 nm for T > ~11 K.
 */
static double planck_rel_560(double temperature_k, double lambda_nm)
{
	double a, b;

	if (!(temperature_k > 0.0) || !isfinite(temperature_k))
		return 0.0;
	a = PLANCK_C2_M_K / (560e-9 * temperature_k);
	b = PLANCK_C2_M_K / (lambda_nm * 1e-9 * temperature_k);
	return pow(560.0 / lambda_nm, 5.0) * exp(a - b) * (-expm1(-a)) / (-expm1(-b));
}

/* Relative SPD column col of a table, scaled so its largest value is 1. */
static double table_rel_max(const struct data_table *t, int col, double lambda_nm)
{
	double max = 0.0;
	int row;

	for (row = 0; row < t->rows; row++) {
		double v = t->values[(long)row * t->cols + col];

		if (v > max)
			max = v;
	}
	if (max <= 0.0)
		return 0.0;
	return data_table_interp(t, col, lambda_nm) / max;
}

/* Gaussian of unit peak: exp(−4 ln 2 (λ − peak)² / FWHM²), which is 1/2 at peak ± FWHM/2. */
static double gaussian_spd(double peak_nm, double fwhm_nm, double lambda_nm)
{
	double u;

	if (!isfinite(peak_nm) || !(fwhm_nm > 0.0) || !isfinite(fwhm_nm))
		return 0.0;
	u = (lambda_nm - peak_nm) / fwhm_nm;
	return exp(-4.0 * log(2.0) * u * u);
}

double illuminant_spd(const struct illuminant *light, double lambda_nm)
{
	if (!light || !(lambda_nm > 0.0) || !isfinite(lambda_nm))
		return 0.0;

	switch (light->kind) {
	case ILLUMINANT_E:
		return 1.0;
	case ILLUMINANT_D65:
		return daylight_spd(D65_CCT_K, lambda_nm);
	case ILLUMINANT_A:
		return 100.0 * planck_rel_560(ILLUMINANT_A_K, lambda_nm);
	case ILLUMINANT_LED_B3:
		return table_rel_max(&data_cie_led_b3_b5_5nm, 1, lambda_nm);
	case ILLUMINANT_LED_B5:
		return table_rel_max(&data_cie_led_b3_b5_5nm, 2, lambda_nm);
	case ILLUMINANT_BLACKBODY:
		/* Normalised to 1 at 560 nm, so blackbody(2856 K) = A / 100. */
		return planck_rel_560(light->temperature_k, lambda_nm);
	case ILLUMINANT_NARROWBAND:
		return gaussian_spd(light->peak_nm, light->fwhm_nm, lambda_nm);
	}
	return 0.0;
}

static const struct {
	const char *name;
	enum illuminant_kind kind;
} named_illuminants[] = {
	{ "E", ILLUMINANT_E },
	{ "D65", ILLUMINANT_D65 },
	{ "A", ILLUMINANT_A },
	{ "LED-B3", ILLUMINANT_LED_B3 },
	{ "LED-B5", ILLUMINANT_LED_B5 },
};

#define NAMED_COUNT ((int)(sizeof(named_illuminants) / sizeof(named_illuminants[0])))

/* ASCII-only, so the result does not depend on the locale. */
static int ascii_lower(int c)
{
	return (c >= 'A' && c <= 'Z') ? c - 'A' + 'a' : c;
}

static int ascii_equal_nocase(const char *a, const char *b)
{
	while (*a && ascii_lower((unsigned char)*a) == ascii_lower((unsigned char)*b)) {
		a++;
		b++;
	}
	return *a == '\0' && *b == '\0';
}

int illuminant_from_name(struct illuminant *light, const char *name)
{
	int i;

	if (!light || !name)
		return -EINVAL;
	for (i = 0; i < NAMED_COUNT; i++) {
		if (ascii_equal_nocase(name, named_illuminants[i].name)) {
			*light = (struct illuminant){ .kind = named_illuminants[i].kind };
			return 0;
		}
	}
	return -EINVAL;
}

const char *illuminant_name(const struct illuminant *light)
{
	int i;

	if (!light)
		return "unknown";
	if (light->kind == ILLUMINANT_BLACKBODY)
		return "blackbody";
	if (light->kind == ILLUMINANT_NARROWBAND)
		return "narrowband";
	for (i = 0; i < NAMED_COUNT; i++)
		if (named_illuminants[i].kind == light->kind)
			return named_illuminants[i].name;
	return "unknown";
}

struct illuminant illuminant_narrowband(double peak_nm, double fwhm_nm)
{
	return (struct illuminant){
		.kind = ILLUMINANT_NARROWBAND,
		.peak_nm = peak_nm,
		.fwhm_nm = fwhm_nm,
	};
}
