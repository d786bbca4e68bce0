/* The sim camera's sensor model (see sensor_model.h for the equations). */
#include "sensor_model.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>

#include "rng.h"

void sensor_model_default(struct sensor_model *m)
{
	m->bit_depth = 12;
	m->full_well_e = 10000.0;
	m->read_noise_e = 3.0;
	m->dark_current_e_per_s = 5.0;
	m->black_level_dn = 64.0;
	m->vignetting = 0.0;
	m->bayer = false;
	m->e_per_radiance_us = SENSOR_E_PER_RADIANCE_US;
}

double sensor_model_max_dn(const struct sensor_model *m)
{
	return (double)((1u << m->bit_depth) - 1u);
}

double sensor_model_dn_per_e(const struct sensor_model *m, double gain)
{
	return (sensor_model_max_dn(m) - m->black_level_dn) / m->full_well_e * gain;
}

int sensor_model_validate(const struct sensor_model *m, char *err, size_t err_len)
{
	const char *what = NULL;

	if (m->bit_depth < 8 || m->bit_depth > 16)
		what = "bit_depth must be 8..16";
	else if (!(m->full_well_e > 0) || !isfinite(m->full_well_e))
		what = "full_well_e must be > 0";
	else if (!(m->read_noise_e >= 0) || !isfinite(m->read_noise_e))
		what = "read_noise_e must be >= 0";
	else if (!(m->dark_current_e_per_s >= 0) || !isfinite(m->dark_current_e_per_s))
		what = "dark_current_e_per_s must be >= 0";
	else if (!(m->black_level_dn >= 0) || !(m->black_level_dn < sensor_model_max_dn(m)))
		what = "black_level_dn must be >= 0 and below 2^bit_depth - 1";
	else if (!(m->vignetting >= 0) || !(m->vignetting < 1))
		what = "vignetting must be in [0, 1)";
	else if (!(m->e_per_radiance_us > 0) || !isfinite(m->e_per_radiance_us))
		what = "e_per_radiance_us must be > 0";
	if (!what)
		return 0;
	if (err && err_len)
		snprintf(err, err_len, "sensor model: %s", what);
	return -EINVAL;
}

/* k in v(r) = 1 / (1 + k r²)², chosen so v = 1 − vignetting at the corner (cos⁴ law). */
static double vignette_k(const struct sensor_model *m, int width, int height)
{
	double c = 1.0 - m->vignetting;
	double rc2 = 0.25 * ((double)width * width + (double)height * height);

	if (m->vignetting <= 0 || rc2 <= 0)
		return 0;
	return (1.0 / sqrt(c) - 1.0) / rc2;
}

double sensor_model_vignette(const struct sensor_model *m, int width, int height, double x,
			     double y)
{
	double k = vignette_k(m, width, height);
	double dx = x - 0.5 * width, dy = y - 0.5 * height;
	double q = 1.0 + k * (dx * dx + dy * dy);

	return 1.0 / (q * q);
}

/* Standard normal deviates by the ziggurat of G. Marsaglia and W. W. Tsang, "The Ziggurat
 * Method for Generating Random Variables", J. Stat. Softw. 5(8), 2000 (128 layers), fed with
 * xoshiro256**: the layer comes from the low bits and the value from the high 32 bits of one
 * draw, so the two are independent (Doornik 2005 showed the correlation of reusing bits).
 * rng_gaussian (Box–Muller) costs a log, a sqrt and a cosine per value; this costs a table
 * look-up and a compare 99 % of the time, which matters at a million values a frame. */
#define ZIG_N 128
#define ZIG_R 3.442619855899

static uint32_t zig_k[ZIG_N];
static double zig_w[ZIG_N], zig_f[ZIG_N];
static pthread_once_t zig_once = PTHREAD_ONCE_INIT;

static void zig_init(void)
{
	const double m1 = 2147483648.0, vn = 9.91256303526217e-3;
	double dn = ZIG_R, tn = dn, q = vn / exp(-0.5 * dn * dn);

	zig_k[0] = (uint32_t)(dn / q * m1);
	zig_k[1] = 0;
	zig_w[0] = q / m1;
	zig_w[ZIG_N - 1] = dn / m1;
	zig_f[0] = 1.0;
	zig_f[ZIG_N - 1] = exp(-0.5 * dn * dn);
	for (int i = ZIG_N - 2; i >= 1; i--) {
		dn = sqrt(-2.0 * log(vn / dn + exp(-0.5 * dn * dn)));
		zig_k[i + 1] = (uint32_t)(dn / tn * m1);
		tn = dn;
		zig_f[i] = exp(-0.5 * dn * dn);
		zig_w[i] = dn / m1;
	}
}

static double zig_normal(struct rng *r)
{
	for (;;) {
		uint64_t u = rng_next(r);
		int32_t hz = (int32_t)(uint32_t)(u >> 32);
		int iz = (int)(u & (ZIG_N - 1));
		uint32_t ahz = hz < 0 ? (uint32_t)(-(int64_t)hz) : (uint32_t)hz;
		double x = hz * zig_w[iz];

		if (ahz < zig_k[iz])
			return x;
		if (iz == 0) { /* the tail beyond R (Marsaglia 1964) */
			double xt, y;

			do {
				xt = -log(rng_uniform_pos(r)) / ZIG_R;
				y = -log(rng_uniform_pos(r));
			} while (y + y < xt * xt);
			return hz > 0 ? ZIG_R + xt : -ZIG_R - xt;
		}
		if (zig_f[iz] + rng_uniform(r) * (zig_f[iz - 1] - zig_f[iz]) < exp(-0.5 * x * x))
			return x;
	}
}

/* Photon (and dark) shot noise: exact Poisson by Knuth's product method for small means,
 * Gaussian with variance = mean above SENSOR_POISSON_EXACT_MAX. */
static double shot(struct rng *r, double mean_e)
{
	if (!(mean_e > 0))
		return 0;
	if (mean_e <= SENSOR_POISSON_EXACT_MAX) {
		double limit = exp(-mean_e), p = 1.0;
		int k = -1;

		do {
			k++;
			p *= rng_uniform(r);
		} while (p > limit);
		return k;
	}
	{
		double e = mean_e + sqrt(mean_e) * zig_normal(r);

		return e > 0 ? e : 0;
	}
}

/* Bayer RGGB: the colour channel pixel (x, y) keeps. */
static inline int bayer_channel(int x, int y)
{
	return (y & 1) ? ((x & 1) ? 2 : 1) : ((x & 1) ? 1 : 0);
}

struct expose {
	double k_e;      /* electrons per unit radiance (× vignette) */
	double dark_e;
	double full_well_e, read_e;
	double dn_per_e, black_dn, max_dn, inv_scale;
	double vig_k;
	int width, height;
};

/* One channel of one pixel: radiance → normalised output. */
static inline float expose_one(const struct expose *x, struct rng *r, double radiance, double vig)
{
	double e, dn;

	if (!(radiance > 0))
		radiance = 0; /* NaN and negatives count as dark */
	e = shot(r, radiance * vig * x->k_e + x->dark_e);
	if (e > x->full_well_e)
		e = x->full_well_e;
	if (x->read_e > 0)
		e += x->read_e * zig_normal(r);
	dn = floor(x->black_dn + e * x->dn_per_e + 0.5);
	if (dn < 0)
		dn = 0;
	if (dn > x->max_dn)
		dn = x->max_dn;
	dn = (dn - x->black_dn) * x->inv_scale;
	return (float)(dn < 0 ? 0 : dn > 1 ? 1 : dn);
}

/* Bilinear demosaic of an RGGB mosaic: each missing channel is the mean of the pixels of
 * that colour in the 3 × 3 neighbourhood (the 2 or 4 nearest for the standard pattern). */
static void demosaic_row(const struct image *raw, struct image *out, int y)
{
	int w = raw->width, h = raw->height;

	for (int x = 0; x < w; x++) {
		float sum[3] = { 0, 0, 0 };
		int n[3] = { 0, 0, 0 }, own = bayer_channel(x, y);
		float *o = image_at(out, x, y);

		for (int yy = y - 1; yy <= y + 1; yy++) {
			if (yy < 0 || yy >= h)
				continue;
			for (int xx = x - 1; xx <= x + 1; xx++) {
				int c;

				if (xx < 0 || xx >= w)
					continue;
				c = bayer_channel(xx, yy);
				sum[c] += raw->pixels[(size_t)yy * w + xx];
				n[c]++;
			}
		}
		for (int c = 0; c < 3; c++)
			o[c] = c == own ? raw->pixels[(size_t)y * w + x] : n[c] ? sum[c] / n[c] : 0;
	}
}

static int ensure_image(struct image *img, int width, int height, int channels)
{
	if (img->pixels && img->width == width && img->height == height &&
	    img->channels == channels)
		return 0;
	image_free(img);
	return image_init(img, width, height, channels);
}

int sensor_model_apply(const struct sensor_model *m, const struct image *radiance,
		       double exposure_us, double gain, uint64_t seed, uint64_t sequence,
		       struct image *out, struct image *raw)
{
	struct expose x;
	struct rng frame_rng;
	uint64_t frame_seed;
	int w, h, ret;

	if (sensor_model_validate(m, NULL, 0) || !radiance || !radiance->pixels ||
	    radiance->channels < 3 || !out || !(exposure_us >= 0) || !isfinite(exposure_us) ||
	    !(gain > 0) || !isfinite(gain) || (m->bayer && !raw))
		return -EINVAL;
	w = radiance->width;
	h = radiance->height;
	ret = ensure_image(out, w, h, 3);
	if (!ret && m->bayer)
		ret = ensure_image(raw, w, h, 1);
	if (ret)
		return ret;

	pthread_once(&zig_once, zig_init);
	x.k_e = m->e_per_radiance_us * exposure_us;
	x.dark_e = m->dark_current_e_per_s * exposure_us * 1e-6;
	x.full_well_e = m->full_well_e;
	x.read_e = m->read_noise_e;
	x.dn_per_e = sensor_model_dn_per_e(m, gain);
	x.black_dn = m->black_level_dn;
	x.max_dn = sensor_model_max_dn(m);
	x.inv_scale = 1.0 / (x.max_dn - x.black_dn);
	x.vig_k = vignette_k(m, w, h);
	x.width = w;
	x.height = h;
	rng_stream(&frame_rng, seed, sequence);
	frame_seed = rng_next(&frame_rng);

#pragma omp parallel for schedule(static)
	for (int y = 0; y < h; y++) {
		struct rng r;
		double dy = y + 0.5 - 0.5 * h;

		rng_stream(&r, frame_seed, (uint64_t)y);
		for (int px = 0; px < w; px++) {
			const float *in = image_at(radiance, px, y);
			double dx = px + 0.5 - 0.5 * w, q = 1.0 + x.vig_k * (dx * dx + dy * dy);
			double vig = 1.0 / (q * q);

			if (m->bayer) {
				int c = bayer_channel(px, y);

				raw->pixels[(size_t)y * w + px] = expose_one(&x, &r, in[c], vig);
			} else {
				float *o = image_at(out, px, y);

				for (int c = 0; c < 3; c++)
					o[c] = expose_one(&x, &r, in[c], vig);
			}
		}
	}
	if (m->bayer) {
#pragma omp parallel for schedule(static)
		for (int y = 0; y < h; y++)
			demosaic_row(raw, out, y);
	}
	return 0;
}
