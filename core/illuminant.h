/* Light source spectra: CIE illuminants and LEDs, as relative spectral power. */
#ifndef PEARLRIG_ILLUMINANT_H
#define PEARLRIG_ILLUMINANT_H

enum illuminant_kind {
	ILLUMINANT_E,          /* equal energy */
	ILLUMINANT_D65,        /* CIE daylight from S0 + M1 S1 + M2 S2 (CIE 15:2004 §3.1) */
	ILLUMINANT_A,          /* Planck at 2856 K (CIE 15:2004, c2 = 1.4388e-2 m K) */
	ILLUMINANT_LED_B3,     /* CIE 015:2018 phosphor white, ≈4100 K */
	ILLUMINANT_LED_B5,     /* CIE 015:2018 phosphor white, ≈6600 K */
	ILLUMINANT_BLACKBODY,  /* Planck at temperature_k */
	ILLUMINANT_NARROWBAND, /* Gaussian LED: peak_nm, fwhm_nm */
};

struct illuminant {
	enum illuminant_kind kind;
	double temperature_k; /* ILLUMINANT_BLACKBODY */
	double peak_nm;       /* ILLUMINANT_NARROWBAND */
	double fwhm_nm;       /* ILLUMINANT_NARROWBAND */
};

/* Relative spectral power at lambda_nm (arbitrary scale, >= 0; 0 outside a table's range).
 * E is 1; D65 and A are normalised to 100 at 560 nm as CIE does; LEDs peak near 1. */
double illuminant_spd(const struct illuminant *light, double lambda_nm);

/* Parse "E", "D65", "A", "LED-B3", "LED-B5" (case-insensitive). Returns 0 or -EINVAL. */
int illuminant_from_name(struct illuminant *light, const char *name);

/* The canonical name of a named illuminant ("D65"), or "blackbody"/"narrowband". */
const char *illuminant_name(const struct illuminant *light);

/* A narrow-band LED with a Gaussian spectrum. */
struct illuminant illuminant_narrowband(double peak_nm, double fwhm_nm);

#endif
