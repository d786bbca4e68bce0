/* The simulated camera's sensor: radiance in, a raw-like frame out. Per pixel and colour
 * channel (EMVA 1288's linear camera model):
 *
 *   signal_e = radiance × vignette(x, y) × e_per_radiance_us × exposure_us
 *   dark_e   = dark_current_e_per_s × exposure_us × 10⁻⁶
 *   e        = min(full_well_e, Poisson(signal_e + dark_e)) + N(0, read_noise_e²)
 *   DN       = clamp(round(black_level_dn + e × dn_per_e × gain), 0, 2^bit_depth − 1)
 *   out      = clamp((DN − black_level_dn) / (2^bit_depth − 1 − black_level_dn), 0, 1)
 *
 * Poisson draws are exact below SENSOR_POISSON_EXACT_MAX electrons and Gaussian with
 * variance = mean above. The conversion gain at unity analogue gain maps the full well to
 * full scale: dn_per_e = (2^bit_depth − 1 − black_level_dn) / full_well_e, so in DN a flat
 * field has variance = mean × dn_per_e × gain + (read_noise_e × dn_per_e × gain)². Vignetting
 * is the cos⁴ law of a lens whose field angle at the sensor corner makes the corner respond
 * 1 − vignetting: v(r) = 1 / (1 + (r/f)²)², r the distance from the image centre. With bayer
 * each pixel keeps one channel of an RGGB mosaic and the frame is rebuilt by bilinear
 * demosaicing. The noise is drawn from rng_stream(seed, sequence) then one stream per row, so
 * a frame depends on (seed, sequence) only, whatever the thread count. */
#ifndef PEARLRIG_SENSOR_MODEL_H
#define PEARLRIG_SENSOR_MODEL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "image.h"

#define SENSOR_POISSON_EXACT_MAX 32.0

struct sensor_model {
	int bit_depth;               /* 8..16 */
	double full_well_e;          /* > 0 */
	double read_noise_e;         /* >= 0, rms */
	double dark_current_e_per_s; /* >= 0 */
	double black_level_dn;       /* >= 0, below full scale */
	double vignetting;           /* fall-off at the corner, in [0, 1): corner = 1 − this */
	bool bayer;                  /* RGGB mosaic, then bilinear demosaic */
	double e_per_radiance_us;    /* electrons per unit radiance per µs of exposure, > 0 */
};

/* The sim camera's constant: with the default rig (sim_geometry_default) an 8 mm white pearl
 * under one LED at full drive and 10 ms exposure fills its pixels to about half scale. */
#define SENSOR_E_PER_RADIANCE_US 4.0

/* 12 bits, 10000 e⁻ full well, 3 e⁻ read noise, 5 e⁻/s dark current, black level 64 DN,
 * no vignetting, no mosaic, SENSOR_E_PER_RADIANCE_US. */
void sensor_model_default(struct sensor_model *m);

/* 0 or -EINVAL with a message naming the field. */
int sensor_model_validate(const struct sensor_model *m, char *err, size_t err_len);

/* 2^bit_depth − 1 */
double sensor_model_max_dn(const struct sensor_model *m);
/* The conversion gain in DN per electron at analogue gain `gain`. */
double sensor_model_dn_per_e(const struct sensor_model *m, double gain);
/* The relative response at (x, y) of a width × height frame, in (0, 1]; continuous
 * coordinates: pixel (i, j) is the unit square from (i, j), its centre at (i + 0.5, j + 0.5). */
double sensor_model_vignette(const struct sensor_model *m, int width, int height, double x,
			     double y);

/* Expose: radiance (3 or 4 channels; only RGB is read) → out (3 channels, same size,
 * (re)allocated when it does not match). raw is the caller's scratch for the mosaic (1
 * channel, (re)allocated as needed; unused without bayer; may stay allocated between calls).
 * Returns 0, -EINVAL (bad model or arguments), -ENOMEM. */
int sensor_model_apply(const struct sensor_model *m, const struct image *radiance,
		       double exposure_us, double gain, uint64_t seed, uint64_t sequence,
		       struct image *out, struct image *raw);

#endif
