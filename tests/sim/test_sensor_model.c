/* The sim camera's sensor model: flat-field statistics (shot + read noise), saturation, bit
 * depth, dark current, vignetting, the mosaic, and reproducible noise. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sensor_model.h"
#include "../core/test_util.h"

#define W 256
#define H 192

static void flat(struct image *img, double r, double g, double b)
{
	assert_int_equal(image_init(img, W, H, 3), 0);
	for (size_t i = 0; i < (size_t)W * H; i++) {
		img->pixels[3 * i] = (float)r;
		img->pixels[3 * i + 1] = (float)g;
		img->pixels[3 * i + 2] = (float)b;
	}
}

/* A quiet 16-bit sensor: quantisation (1/12 DN²) is negligible next to the noise tested. */
static void quiet_model(struct sensor_model *m)
{
	sensor_model_default(m);
	m->bit_depth = 16;
	m->full_well_e = 20000;
	m->black_level_dn = 100;
	m->read_noise_e = 0;
	m->dark_current_e_per_s = 0;
}

struct stats {
	double mean, var, beyond_2sigma;
};

/* Mean and variance of one channel of out (in DN above black) over the whole frame. */
static struct stats channel_stats(const struct image *out, int c, double dn_scale)
{
	struct stats s = { 0, 0, 0 };
	size_t n = (size_t)out->width * out->height;
	double sum = 0, sum2 = 0, sd;

	for (size_t i = 0; i < n; i++) {
		double v = out->pixels[3 * i + c] * dn_scale;

		sum += v;
		sum2 += v * v;
	}
	s.mean = sum / n;
	s.var = sum2 / n - s.mean * s.mean;
	sd = sqrt(s.var);
	for (size_t i = 0; i < n; i++) {
		double v = out->pixels[3 * i + c] * dn_scale;

		s.beyond_2sigma += fabs(v - s.mean) > 2 * sd;
	}
	s.beyond_2sigma /= n;
	return s;
}

/* Flat field at signal_e electrons (exposure 1000 µs), analogue gain `gain`: mean and
 * variance in DN against mean = signal g, variance = mean g + (read g)² + 1/12. */
static void check_flat(double signal_e, double read_e, double gain, double tol)
{
	struct sensor_model m;
	struct image in = { 0 }, out = { 0 }, raw = { 0 };
	double exposure_us = 1000, g, scale;

	quiet_model(&m);
	m.read_noise_e = read_e;
	flat(&in, signal_e / (m.e_per_radiance_us * exposure_us),
	     signal_e / (m.e_per_radiance_us * exposure_us), 0);
	assert_int_equal(sensor_model_apply(&m, &in, exposure_us, gain, 7, 0, &out, &raw), 0);
	g = sensor_model_dn_per_e(&m, gain);
	scale = sensor_model_max_dn(&m) - m.black_level_dn;
	for (int c = 0; c < 2; c++) {
		struct stats s = channel_stats(&out, c, scale);
		double mean = signal_e * g, var = mean * g + read_e * g * read_e * g + 1.0 / 12;

		if (fabs(s.mean - mean) > 0.01 * mean + 0.05)
			fail_msg("signal %g e gain %g: mean %g DN, expected %g", signal_e, gain, s.mean,
				 mean);
		if (fabs(s.var - var) > tol * var)
			fail_msg("signal %g e read %g gain %g: variance %g DN², expected %g", signal_e,
				 read_e, gain, s.var, var);
		/* a normal distribution leaves 4.55 % beyond 2σ */
		if (signal_e > 1000 && fabs(s.beyond_2sigma - 0.0455) > 0.004)
			fail_msg("%.4f beyond 2 sigma: not Gaussian", s.beyond_2sigma);
	}
	image_free(&in);
	image_free(&out);
	image_free(&raw);
}

static void test_flat_field_shot_and_read_noise(void **state)
{
	(void)state;
	check_flat(2000, 0, 1, 0.03);   /* Gaussian shot noise */
	check_flat(2000, 20, 1, 0.03);  /* + read noise */
	check_flat(1000, 10, 4, 0.03);  /* analogue gain scales both */
	check_flat(5, 0, 1, 0.03);      /* exact Poisson: variance = mean */
	check_flat(20, 3, 2, 0.03);
}

static void test_saturation_clips(void **state)
{
	struct sensor_model m;
	struct image in = { 0 }, out = { 0 }, raw = { 0 };

	(void)state;
	quiet_model(&m);
	m.read_noise_e = 5;
	/* 10× the full well at unity gain: the well clips at full scale */
	flat(&in, 10 * m.full_well_e / (m.e_per_radiance_us * 1000), 0, 0);
	assert_int_equal(sensor_model_apply(&m, &in, 1000, 1, 1, 0, &out, &raw), 0);
	for (size_t i = 0; i < (size_t)W * H; i++) {
		assert_true(out.pixels[3 * i] <= 1.0f);
		assert_true(out.pixels[3 * i] > 0.998f);
		assert_true(out.pixels[3 * i + 1] < 0.01f);
	}
	/* half the full well at gain 4: the converter clips at 1 exactly */
	image_free(&in);
	flat(&in, 0.5 * m.full_well_e / (m.e_per_radiance_us * 1000), 0, 0);
	assert_int_equal(sensor_model_apply(&m, &in, 1000, 4, 1, 0, &out, &raw), 0);
	for (size_t i = 0; i < (size_t)W * H; i++)
		assert_true(out.pixels[3 * i] == 1.0f);
	image_free(&in);
	image_free(&out);
	image_free(&raw);
}

static void test_bit_depth_quantises(void **state)
{
	struct sensor_model m;
	struct image in = { 0 }, out = { 0 }, raw = { 0 };
	int bits[] = { 8, 10, 12 };

	(void)state;
	for (int b = 0; b < 3; b++) {
		double scale;
		int levels = 0;
		static char seen[4096];

		sensor_model_default(&m);
		m.bit_depth = bits[b];
		m.black_level_dn = 16;
		m.read_noise_e = 30;
		scale = sensor_model_max_dn(&m) - m.black_level_dn;
		flat(&in, 0.3 * m.full_well_e / (m.e_per_radiance_us * 1000), 0.5, 0.01);
		assert_int_equal(sensor_model_apply(&m, &in, 1000, 1, 3, 0, &out, &raw), 0);
		memset(seen, 0, sizeof(seen));
		for (size_t i = 0; i < (size_t)W * H * 3; i++) {
			double dn = out.pixels[i] * scale;
			long k = lround(dn);

			if (fabs(dn - k) > 1e-3 * (1 << (bits[b] - 8)))
				fail_msg("%d bits: %g DN is not a level", bits[b], dn);
			if (k >= 0 && k < 4096 && !seen[k]) {
				seen[k] = 1;
				levels++;
			}
		}
		assert_true(levels > 10);
		image_free(&in);
	}
	image_free(&out);
	image_free(&raw);
}

static void test_dark_current_scales_with_exposure(void **state)
{
	struct sensor_model m;
	struct image in = { 0 }, out = { 0 }, raw = { 0 };
	double means[2];

	(void)state;
	quiet_model(&m);
	m.dark_current_e_per_s = 1000;
	flat(&in, 0, 0, 0);
	for (int k = 0; k < 2; k++) {
		struct stats s;

		assert_int_equal(sensor_model_apply(&m, &in, 1e6 * (k + 1), 1, 5, 0, &out, &raw), 0);
		s = channel_stats(&out, 1, sensor_model_max_dn(&m) - m.black_level_dn);
		means[k] = s.mean / sensor_model_dn_per_e(&m, 1);
	}
	assert_double_equal(means[0], 1000, 10);
	assert_double_equal(means[1], 2000, 20);
	image_free(&in);
	image_free(&out);
	image_free(&raw);
}

/* Mean of channel 0 over a size × size patch at (x0, y0). */
static double patch_mean(const struct image *img, int x0, int y0, int size)
{
	double s = 0;

	for (int y = y0; y < y0 + size; y++)
		for (int x = x0; x < x0 + size; x++)
			s += image_at(img, x, y)[0];
	return s / (size * size);
}

static void test_vignetting_falls_to_corner(void **state)
{
	struct sensor_model m;
	struct image in = { 0 }, out = { 0 }, raw = { 0 };
	double centre, corner, expect;

	(void)state;
	quiet_model(&m);
	m.vignetting = 0.4;
	assert_double_equal(sensor_model_vignette(&m, W, H, 0, 0), 0.6, 1e-12);
	assert_double_equal(sensor_model_vignette(&m, W, H, W, H), 0.6, 1e-12);
	assert_double_equal(sensor_model_vignette(&m, W, H, W / 2.0, H / 2.0), 1.0, 1e-12);
	/* monotonic from the centre out */
	for (int x = W / 2; x < W; x += 8)
		assert_true(sensor_model_vignette(&m, W, H, x + 8, H / 2.0) <
			    sensor_model_vignette(&m, W, H, x, H / 2.0));
	flat(&in, 10000 / (m.e_per_radiance_us * 1000), 0, 0);
	assert_int_equal(sensor_model_apply(&m, &in, 1000, 1, 9, 0, &out, &raw), 0);
	centre = patch_mean(&out, W / 2 - 4, H / 2 - 4, 8);
	corner = patch_mean(&out, 0, 0, 4);
	expect = sensor_model_vignette(&m, W, H, 2, 2);
	assert_double_equal(corner / centre, expect, 0.01);
	assert_true(expect < 0.62);
	/* no vignetting: flat */
	m.vignetting = 0;
	assert_int_equal(sensor_model_apply(&m, &in, 1000, 1, 9, 0, &out, &raw), 0);
	assert_double_equal(patch_mean(&out, 0, 0, 8) / patch_mean(&out, W / 2, H / 2, 8), 1, 0.01);
	image_free(&in);
	image_free(&out);
	image_free(&raw);
}

static void test_seeded_noise(void **state)
{
	struct sensor_model m;
	struct image in = { 0 }, a = { 0 }, b = { 0 }, raw = { 0 };
	size_t bytes = (size_t)W * H * 3 * sizeof(float);

	(void)state;
	sensor_model_default(&m);
	flat(&in, 0.1, 0.2, 0.05);
	for (int bayer = 0; bayer < 2; bayer++) {
		m.bayer = bayer;
		assert_int_equal(sensor_model_apply(&m, &in, 10000, 1, 42, 3, &a, &raw), 0);
		assert_int_equal(sensor_model_apply(&m, &in, 10000, 1, 42, 3, &b, &raw), 0);
		assert_memory_equal(a.pixels, b.pixels, bytes);
		assert_int_equal(sensor_model_apply(&m, &in, 10000, 1, 42, 4, &b, &raw), 0);
		assert_memory_not_equal(a.pixels, b.pixels, bytes);
		assert_int_equal(sensor_model_apply(&m, &in, 10000, 1, 43, 3, &b, &raw), 0);
		assert_memory_not_equal(a.pixels, b.pixels, bytes);
	}
	image_free(&in);
	image_free(&a);
	image_free(&b);
	image_free(&raw);
}

static void test_bayer_demosaic(void **state)
{
	struct sensor_model m;
	struct image in = { 0 }, out = { 0 }, raw = { 0 };
	double scale;

	(void)state;
	quiet_model(&m);
	m.bayer = true;
	scale = sensor_model_max_dn(&m) - m.black_level_dn;
	/* a pure red field: green and blue come out dark, red at its level everywhere */
	flat(&in, 5000 / (m.e_per_radiance_us * 1000), 0, 0);
	assert_int_equal(sensor_model_apply(&m, &in, 1000, 1, 2, 0, &out, &raw), 0);
	assert_int_equal(out.channels, 3);
	for (int c = 0; c < 3; c++) {
		struct stats s = channel_stats(&out, c, scale);
		double expect = c == 0 ? 5000 * sensor_model_dn_per_e(&m, 1) : 0;

		assert_double_equal(s.mean, expect, 0.01 * expect + 0.5);
	}
	/* interpolated red is smoother than measured red (it averages 2 or 4 pixels) */
	{
		double var_own = 0, var_interp = 0, mean = 5000 * sensor_model_dn_per_e(&m, 1);
		int n_own = 0, n_interp = 0;

		for (int y = 1; y < H - 1; y++)
			for (int x = 1; x < W - 1; x++) {
				double d = image_at(&out, x, y)[0] * scale - mean;

				if (!(x & 1) && !(y & 1)) {
					var_own += d * d;
					n_own++;
				} else if ((x & 1) && (y & 1)) {
					var_interp += d * d;
					n_interp++;
				}
			}
		assert_double_equal(var_interp / n_interp, var_own / n_own / 4, 0.1 * var_own / n_own);
	}
	image_free(&in);
	image_free(&out);
	image_free(&raw);
}

static void test_validate(void **state)
{
	struct sensor_model m;
	struct image in = { 0 }, out = { 0 };
	char err[128];

	(void)state;
	sensor_model_default(&m);
	assert_int_equal(sensor_model_validate(&m, err, sizeof(err)), 0);
	m.bit_depth = 7;
	assert_int_equal(sensor_model_validate(&m, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "bit_depth"));
	sensor_model_default(&m);
	m.black_level_dn = 5000;
	assert_int_equal(sensor_model_validate(&m, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "black_level"));
	sensor_model_default(&m);
	m.vignetting = 1;
	assert_int_equal(sensor_model_validate(&m, err, sizeof(err)), -EINVAL);
	sensor_model_default(&m);
	flat(&in, 0.1, 0.1, 0.1);
	assert_int_equal(sensor_model_apply(&m, &in, -1, 1, 1, 0, &out, NULL), -EINVAL);
	assert_int_equal(sensor_model_apply(&m, &in, 1, 0, 1, 0, &out, NULL), -EINVAL);
	m.bayer = true;
	assert_int_equal(sensor_model_apply(&m, &in, 1, 1, 1, 0, &out, NULL), -EINVAL);
	image_free(&in);
	image_free(&out);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_flat_field_shot_and_read_noise),
		cmocka_unit_test(test_saturation_clips),
		cmocka_unit_test(test_bit_depth_quantises),
		cmocka_unit_test(test_dark_current_scales_with_exposure),
		cmocka_unit_test(test_vignetting_falls_to_corner),
		cmocka_unit_test(test_seeded_noise),
		cmocka_unit_test(test_bayer_demosaic),
		cmocka_unit_test(test_validate),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
