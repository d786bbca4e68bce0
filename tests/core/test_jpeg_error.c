/* JPEG's compression error (core/jpeg_error.c): the DCT basis and the bin moments against
 * their closed forms, the estimate against the measured error of known images encoded at
 * qualities 50, 85 and 95, the memo of a region's windows (jpeg_error_windows) against the
 * window's variance made directly from the model, and unreadable data. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "test_util.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <jpeglib.h>

#include "image_cv.h"
#include "jpeg_error.h"
#include "rng.h"

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;

	return x < y ? -1 : x > y;
}

static void test_basis_orthonormal(void **state)
{
	(void)state;
	for (int u = 0; u < 8; u++)
		for (int x = 0; x < 8; x++)
			assert_true(fabs(jpeg_error_basis(u, x) -
					 (u ? 1 : M_SQRT1_2) * 0.5 *
						 cos((2 * x + 1) * u * M_PI / 16)) < 1e-15);
	for (int u = 0; u < 8; u++)
		for (int v = 0; v < 8; v++) {
			double s = 0;

			for (int x = 0; x < 8; x++)
				s += jpeg_error_basis(u, x) * jpeg_error_basis(v, x);
			assert_true(fabs(s - (u == v)) < 1e-12);
		}
	/* f(x, y) = cos((2x + 1) 3π/16): only the coefficient (u 3, v 0), of value
	 * ½ Σ_x cos² · Σ_y 1/(2√2) = ½ · 4 · 8/(2√2) = 4√2 */
	for (int u = 0; u < 8; u++)
		for (int v = 0; v < 8; v++) {
			double c = 0;

			for (int y = 0; y < 8; y++)
				for (int x = 0; x < 8; x++)
					c += cos((2 * x + 1) * 3 * M_PI / 16) *
					     jpeg_error_basis(u, x) * jpeg_error_basis(v, y);
			assert_true(fabs(c - (u == 3 && v == 0 ? 4 * M_SQRT2 : 0)) < 1e-12);
		}
}

/* the bins' moments against a numerical integral of the density (Simpson, 2000 steps) */
static double numeric_moment(double lo, double hi, double centre, double b)
{
	int n = 2000;
	double h = (hi - lo) / n, num = 0, den = 0;

	for (int i = 0; i <= n; i++) {
		double x = lo + i * h, wgt = i == 0 || i == n ? 1 : i % 2 ? 4 : 2;
		double d = exp(-fabs(x) / b);

		num += wgt * d * (x - centre) * (x - centre);
		den += wgt * d;
	}
	return num / den;
}

static void test_bin_moments(void **state)
{
	(void)state;
	for (double q = 1; q <= 40; q *= 3)
		for (double b = 0.05 * q; b < 100 * q; b *= 2.5) {
			double z = jpeg_error_zero_bin(q, b), nz = jpeg_error_nonzero_bin(q, b);

			assert_true(fabs(z - numeric_moment(-q / 2, q / 2, 0, b)) < 1e-6 * q * q);
			assert_true(fabs(nz - numeric_moment(q / 2, 3 * q / 2, q, b)) <
				    1e-6 * q * q);
			assert_true(z <= q * q / 12 + 1e-12 && nz >= q * q / 12 - 1e-12);
			assert_true(nz <= q * q / 4);
		}
	/* the flat density's q²/12, the steep one's limits 2b² and q²/4 */
	assert_true(fabs(jpeg_error_zero_bin(12, 1e9) - 12.0) < 1e-6);
	assert_true(fabs(jpeg_error_nonzero_bin(12, 1e9) - 12.0) < 1e-6);
	assert_true(fabs(jpeg_error_zero_bin(12, 0.01) - 2e-4) < 1e-9);
	assert_true(fabs(jpeg_error_nonzero_bin(12, 0.01) / 36 - 1) < 0.01);
}

#define W 128
#define H 128

enum scene { GRADIENT, DISC, TEXTURE };

/* the scene's exact values (codes, not rounded) in val, and rounded to 8 bits in rgb */
static void make_scene(enum scene s, unsigned char *rgb, double *val)
{
	struct rng r;

	rng_stream(&r, 5, (uint64_t)s);
	for (int y = 0; y < H; y++)
		for (int x = 0; x < W; x++) {
			unsigned char *p = rgb + ((size_t)y * W + x) * 3;
			double v[3];

			if (s == GRADIENT) {
				/* a smooth ramp in two directions, colour changing slowly */
				v[0] = 30 + 1.2 * x + 0.3 * y;
				v[1] = 60 + 0.8 * y;
				v[2] = 200 - 0.9 * x;
			} else if (s == DISC) {
				/* a shaded pink disc with a highlight, on dark grey */
				double dx = x - 64.3, dy = y - 61.7, rr = sqrt(dx * dx + dy * dy);
				double hx = x - 52, hy = y - 50;
				double spec = 255 * exp(-(hx * hx + hy * hy) / 30.0);

				if (rr < 45) {
					double shade = sqrt(1 - rr * rr / (45.0 * 45.0));

					v[0] = 40 + 170 * shade + spec;
					v[1] = 30 + 140 * shade + spec;
					v[2] = 30 + 135 * shade + spec;
				} else {
					/* dark, a faint ramp: a constant background would make
					 * every block's DC error one value (one draw of the
					 * uniform the model takes) */
					v[0] = v[1] = v[2] = 10 + 0.07 * x + 0.05 * y;
				}
			} else {
				/* a textured patch: grain of ±25 codes on a mid tone */
				double n = 50 * (rng_uniform(&r) - 0.5);

				v[0] = 128 + n + 20 * sin(x * 0.4);
				v[1] = 110 + n;
				v[2] = 90 + n + 20 * cos(y * 0.3);
			}
			for (int c = 0; c < 3; c++) {
				v[c] = v[c] < 0 ? 0 : v[c] > 255 ? 255 : v[c];
				p[c] = (unsigned char)lround(v[c]);
				val[((size_t)y * W + x) * 3 + c] = v[c];
			}
		}
}

/* One scene at one quality: the measured error of the decoded codes against the scene's exact
 * values, as the fit sees a frame (the 8-bit rounding before the JPEG counted by its noise
 * model, 1/12 code², the JPEG's extra variance added, given that noise), against the
 * prediction, 1/12 + jpeg_error_window. ratio[0] and ratio[1]: measured / predicted mean
 * square over the blocks of the lower and of the upper half of the predicted extra (1 for a
 * class measured below 0.1 code² per value: a camera's noise is about a code, so the extra
 * is negligible there and measured so); ratio[2]: over all. */
static void measure(enum scene s, int quality, double ratio[3])
{
	static unsigned char orig[W * H * 3], dec[W * H * 3];
	static double val[W * H * 3];
	static const double quant[3] = { 1.0 / 12, 1.0 / 12, 1.0 / 12 };
	unsigned char *jpeg = NULL;
	size_t len = 0;
	struct jpeg_error e;
	char err[256];
	int nb = (W / 8) * (H / 8);
	static double pred[(W / 8) * (H / 8)], act[(W / 8) * (H / 8)], extra[(W / 8) * (H / 8)];
	static double sorted[(W / 8) * (H / 8)];
	double sp[2] = { 0, 0 }, sa[2] = { 0, 0 };
	long cnt[2] = { 0, 0 };

	make_scene(s, orig, val);
	memcpy(dec, orig, sizeof(orig));
	assert_int_equal(image_cv_jpeg_roundtrip_u8(dec, W, H, quality, &jpeg, &len, err,
						    sizeof(err)), 0);
	assert_int_equal(jpeg_error_from_memory(jpeg, len, &e, err, sizeof(err)), 0);
	assert_int_equal(e.width, W);
	assert_int_equal(e.components, 3);
	assert_int_equal(e.step_x[1], 2); /* 4:2:0 */
	for (int b = 0; b < nb; b++) {
		int bx = b % (W / 8), by = b / (W / 8);

		pred[b] = act[b] = extra[b] = 0;
		for (int y = by * 8; y < by * 8 + 8; y++)
			for (int x = bx * 8; x < bx * 8 + 8; x++) {
				double v[3];

				jpeg_error_window(&e, x, y, 1, quant, 0, v);
				for (int c = 0; c < 3; c++) {
					double d = dec[(y * W + x) * 3 + c] - val[(y * W + x) * 3 + c];

					pred[b] += quant[c] + v[c];
					extra[b] += v[c];
					act[b] += d * d;
				}
			}
		sorted[b] = extra[b];
	}
	qsort(sorted, (size_t)nb, sizeof(double), cmp_double);
	for (int b = 0; b < nb; b++) {
		int cls = extra[b] > sorted[nb / 2] ? 1 : 0;

		sp[cls] += pred[b];
		sa[cls] += act[b];
		cnt[cls]++;
	}
	for (int k = 0; k < 2; k++)
		ratio[k] = cnt[k] && sa[k] > 0.1 * cnt[k] * 192 ? sa[k] / sp[k] : 1;
	ratio[2] = (sa[0] + sa[1]) / (sp[0] + sp[1]);
	print_message("# jpeg error, scene %d, quality %d: measured / predicted %.3f (lower half, "
		      "measured %.3f code^2), %.3f (upper half, %.3f code^2), %.3f (all); "
		      "predicted %.3f code^2 per value\n", (int)s, quality, ratio[0],
		      sa[0] / (cnt[0] * 192.0), ratio[1], sa[1] / (cnt[1] * 192.0), ratio[2],
		      (sp[0] + sp[1]) / (nb * 192.0));
	jpeg_error_free(&e);
	free(jpeg);
}

/* The bound: whatever the density of a coefficient, its error's mean square lies in
 * [q²/12, q²/4] in a non-zero bin (flat to steep across the bin) and in [0, q²/12] in the zero
 * bin, so a density model no better than a guess is off by a factor 3 and more on the bins it
 * gets wrong. The estimate must do better than that on every scene and quality, in every
 * class: measured / predicted within a factor 3 (the gradient at quality 95 comes nearest,
 * 2.7 low: its error is mostly the colour conversion's rounding, modelled roughly). */
#define FACTOR 3.0

static void test_estimate_against_measurement(void **state)
{
	static const int qualities[] = { 50, 85, 95 };

	double ratio[3][3][3];

	(void)state;
	for (int s = GRADIENT; s <= TEXTURE; s++)
		for (int k = 0; k < 3; k++)
			measure((enum scene)s, qualities[k], ratio[s][k]);
	for (int s = GRADIENT; s <= TEXTURE; s++)
		for (int k = 0; k < 3; k++)
			for (int i = 0; i < 3; i++)
				assert_true(ratio[s][k][i] > 1 / FACTOR && ratio[s][k][i] < FACTOR);
}

/* A JPEG of the w × h image px (comps 1: grey, 3: RGB) with libjpeg's defaults at quality,
 * the luma's sampling factors hs × vs (the chroma's 1 × 1); malloc'd, *len its size */
static unsigned char *encode_jpeg(const unsigned char *px, int w, int h, int comps, int hs,
				  int vs, int quality, size_t *len)
{
	struct jpeg_compress_struct c;
	struct jpeg_error_mgr jerr;
	unsigned char *out = NULL;
	unsigned long n = 0;

	c.err = jpeg_std_error(&jerr);
	jpeg_create_compress(&c);
	jpeg_mem_dest(&c, &out, &n);
	c.image_width = (JDIMENSION)w;
	c.image_height = (JDIMENSION)h;
	c.input_components = comps;
	c.in_color_space = comps == 1 ? JCS_GRAYSCALE : JCS_RGB;
	jpeg_set_defaults(&c);
	jpeg_set_quality(&c, quality, TRUE);
	if (comps == 3) {
		c.comp_info[0].h_samp_factor = hs;
		c.comp_info[0].v_samp_factor = vs;
		for (int k = 1; k < 3; k++)
			c.comp_info[k].h_samp_factor = c.comp_info[k].v_samp_factor = 1;
	}
	jpeg_start_compress(&c, TRUE);
	while (c.next_scanline < c.image_height) {
		JSAMPROW row = (JSAMPROW)(px + (size_t)c.next_scanline * w * comps);

		jpeg_write_scanlines(&c, &row, 1);
	}
	jpeg_finish_compress(&c);
	jpeg_destroy_compress(&c);
	*len = n;
	return out;
}

/* The window's variance made directly from the model (docs/model.md, "JPEG's compression
 * error"), coefficient by coefficient: each coefficient's weight the mean of its 2-D basis
 * function over the window's pixels. *scale: the magnitude of the terms summed (for the
 * tolerance). */
static void direct_window(const struct jpeg_error *e, int x, int y, int ds, const double *noise,
			  int linear, double var[3], double *scale)
{
	/* JFIF: R, G, B from Y, Cb, Cr; and Y, Cb, Cr from R, G, B */
	static const double rgb[3][3] = { { 1, 0, 1.402 }, { 1, -0.344136, -0.714136 },
					  { 1, 1.772, 0 } };
	static const double ycc[3][3] = { { 0.299, 0.587, 0.114 },
					  { -0.168736, -0.331264, 0.5 },
					  { 0.5, -0.418688, -0.081312 } };
	double n = (double)ds * ds, slope[3] = { 1, 1, 1 }, pv[3] = { 0 }, nv[3] = { 0 };
	int grey = 1;

	for (int c = 0; linear && c < 3; c++) {
		double s = 0;

		for (int j = y; j < y + ds; j++)
			for (int i = x; i < x + ds; i++) {
				size_t at = (size_t)j * e->width + i;

				s += e->slope[at * 3 + c] *
				     (e->gain ? e->gain[at * e->gain_channels +
							(e->gain_channels == 1 ? 0 : c)] : 1.0);
			}
		slope[c] = s / n;
	}
	*scale = 0;
	for (int ci = 0; ci < e->components; ci++) {
		int sx = e->step_x[ci], sy = e->step_y[ci], flat = 1;
		double v = 0, z = 0, white = 0, sn = 0, r;

		/* the blocks the window touches, each coefficient's weight over its pixels */
		for (int by = y / sy / 8; by <= (y + ds - 1) / sy / 8; by++)
			for (int bx = x / sx / 8; bx <= (x + ds - 1) / sx / 8; bx++) {
				size_t b = (size_t)by * e->blocks_w[ci] + bx;

				flat &= e->zero_mask[ci][b] == ~(uint64_t)0;
				for (int k = 0; k < 64; k++) {
					double wk = 0;

					for (int j = y; j < y + ds; j++)
						for (int i = x; i < x + ds; i++)
							if (i / sx / 8 == bx && j / sy / 8 == by)
								wk += jpeg_error_basis(k % 8, i / sx) *
								      jpeg_error_basis(k / 8, j / sy);
					wk /= n;
					v += e->coef_var[ci][b * 64 + k] * wk * wk;
					if (e->zero_mask[ci][b] >> k & 1)
						z += wk * wk;
				}
			}
		/* white noise of 1 per plane sample: Σ (the sample's share of the window)² */
		for (int sj = y / sy; sj <= (y + ds - 1) / sy; sj++)
			for (int si = x / sx; si <= (x + ds - 1) / sx; si++) {
				int cnt = 0;

				for (int j = y; j < y + ds; j++)
					for (int i = x; i < x + ds; i++)
						cnt += i / sx == si && j / sy == sj;
				white += (cnt / n) * (cnt / n);
			}
		v += (ci == 0 || sx * sy == 1 ? 1.0 : 1.0 + 1.0 / (sx * sy)) / 12 * (white - z);
		r = jpeg_error_rounded(v / white) * white;
		*scale += fabs(v) + fabs(r);
		v = r;
		if (sx * sy > 1 && !flat)
			v += 1 / (12 * n);
		pv[ci] = v;
		grey &= ci == 0 || flat;
		for (int c = 0; noise && c < 3; c++)
			sn += (e->components == 1 ? c == 1 : ycc[ci][c] * ycc[ci][c]) *
			      (slope[c] > 0 ? noise[c] / (slope[c] * slope[c]) : 0);
		nv[ci] = 2 * sn / (sx * sy) * z;
		*scale += fabs(nv[ci]);
	}
	for (int c = 0; c < 3; c++) {
		double v = 0, vn = 0;

		for (int ci = 0; ci < e->components; ci++) {
			double m = e->components == 1 ? 1 : rgb[c][ci] * rgb[c][ci];

			v += m * pv[ci];
			vn += m * nv[ci];
		}
		if (e->components == 3 && !grey)
			v += 1 / (12 * n);
		v = (v - vn) * slope[c] * slope[c];
		var[c] = v > 0 ? v : 0;
	}
	*scale *= 4 * (slope[0] * slope[0] + slope[1] * slope[1] + slope[2] * slope[2]);
}

#define MW 120
#define MH 88

/* jpeg_error_windows against jpeg_error_window (bit for bit) and against direct_window
 * (within rounding) on random windows of a random region, at ds 1, 2 and 4, random sensor
 * noise (none too), code² and linear (with a gain), for grey, 4:4:4, 4:2:2 and 4:2:0 JPEGs
 * of a disc on a dark ramp with grain (blocks alike in the background, unlike on the disc).
 * Windows outside the region, or not at a multiple of ds, are made afresh. */
static void test_windows_memo(void **state)
{
	static const int kinds[4][3] = { { 1, 1, 1 }, { 3, 1, 1 }, { 3, 2, 1 }, { 3, 2, 2 } };
	static unsigned char px[MW * MH * 3];
	static float gain[MW * MH];
	struct rng r;
	long same = 0, close = 0;

	(void)state;
	rng_stream(&r, 41, 0);
	for (int i = 0; i < MW * MH; i++)
		gain[i] = (float)(0.8 + 0.4 * rng_uniform(&r));
	for (int k = 0; k < 4; k++) {
		int comps = kinds[k][0];
		unsigned char *jpeg;
		size_t len;
		struct jpeg_error e;
		char err[256];

		for (int y = 0; y < MH; y++)
			for (int x = 0; x < MW; x++) {
				double dx = x - 70.5, dy = y - 40.2, rr = dx * dx + dy * dy;
				double v = rr < 900 ? 60 + 150 * sqrt(1 - rr / 900) +
							      12 * (rng_uniform(&r) - 0.5) :
						      12 + 0.05 * x;

				for (int c = 0; c < comps; c++)
					px[((size_t)y * MW + x) * comps + c] =
						(unsigned char)lround(fmin(255, v * (1 - 0.2 * c)));
			}
		jpeg = encode_jpeg(px, MW, MH, comps, kinds[k][1], kinds[k][2], 75, &len);
		assert_non_null(jpeg);
		assert_int_equal(jpeg_error_from_memory(jpeg, len, &e, err, sizeof(err)), 0);
		assert_int_equal(e.components, comps);
		assert_int_equal(e.step_x[comps - 1], kinds[k][1]);
		assert_int_equal(e.step_y[comps - 1], kinds[k][2]);
		for (int ds = 1; ds <= 4; ds *= 2)
			for (int trial = 0; trial < 3; trial++) {
				struct jpeg_error_windows w;
				int rw = ds * (4 + (int)(rng_uniform(&r) * (MW / ds - 4)));
				int rh = ds * (4 + (int)(rng_uniform(&r) * (MH / ds - 4)));
				int rx = ds * (int)(rng_uniform(&r) * ((MW - rw) / ds + 1));
				int ry = ds * (int)(rng_uniform(&r) * ((MH - rh) / ds + 1));
				int classes = 0, blocks = 0;

				e.gain = trial == 2 ? gain : NULL;
				e.gain_channels = 1;
				jpeg_error_windows_init(&w, &e, ds, rx, ry, rw, rh);
				assert_true(w.ready);
				for (int i = 0; i < 1500; i++) {
					/* most in the region, at multiples of ds; some anywhere */
					int any = i % 10 == 9;
					int x = any ? (int)(rng_uniform(&r) * (MW - ds + 1)) :
						      rx + ds * (int)(rng_uniform(&r) * (rw / ds));
					int y = any ? (int)(rng_uniform(&r) * (MH - ds + 1)) :
						      ry + ds * (int)(rng_uniform(&r) * (rh / ds));
					double sn[3], a[3], b[3], d[3], scale;
					int linear = trial > 0;
					const double *noise = i % 7 == 3 ? NULL : sn;

					for (int c = 0; c < 3; c++)
						sn[c] = rng_uniform(&r) *
							(linear ? 4e-5 : 4.0) * (i % 2 ? 1 : 0.01);
					jpeg_error_windows_get(&w, x, y, noise, linear, a);
					jpeg_error_window(&e, x, y, ds, noise, linear, b);
					direct_window(&e, x, y, ds, noise, linear, d, &scale);
					assert_memory_equal(a, b, sizeof(a));
					for (int c = 0; c < 3; c++) {
						if (!(fabs(a[c] - d[c]) <= 1e-12 * scale))
							fail_msg("kind %d ds %d (%d, %d) channel %d: "
								 "%.17g, directly %.17g", k, ds, x, y,
								 c, a[c], d[c]);
						same += a[c] == d[c];
						close++;
					}
				}
				for (int ci = 0; ci < comps; ci++) {
					classes += w.plane[ci].classes;
					blocks += w.plane[ci].bw * w.plane[ci].bh;
				}
				assert_true(classes > 0 && classes <= blocks);
				jpeg_error_windows_free(&w);
				assert_false(w.ready);
			}
		/* a ds the memo does not take: every window made afresh, the same */
		{
			struct jpeg_error_windows w;
			double a[3], b[3];
			const double sn[3] = { 0.5, 0.7, 0.2 };

			jpeg_error_windows_init(&w, &e, 3, 0, 0, MW, MH);
			assert_false(w.ready);
			jpeg_error_windows_get(&w, 9, 6, sn, 0, a);
			jpeg_error_window(&e, 9, 6, 3, sn, 0, b);
			assert_memory_equal(a, b, sizeof(a));
			jpeg_error_windows_free(&w);
		}
		jpeg_error_free(&e);
		free(jpeg);
	}
	print_message("# jpeg_error_windows: %ld values, %ld equal to the direct sum's\n", close,
		      same);
}

static void test_unreadable_data(void **state)
{
	unsigned char rgb[16 * 16 * 3], *jpeg = NULL;
	size_t len = 0;
	struct jpeg_error e;
	char err[256] = "";

	(void)state;
	memset(rgb, 100, sizeof(rgb));
	assert_int_equal(jpeg_error_from_memory("not a jpeg at all", 17, &e, err, sizeof(err)),
			 -EINVAL);
	assert_non_null(strstr(err, "libjpeg"));
	assert_null(e.slope);
	assert_int_equal(jpeg_error_from_memory(NULL, 0, &e, err, sizeof(err)), -EINVAL);
	/* a JPEG cut in half */
	assert_int_equal(image_cv_jpeg_roundtrip_u8(rgb, 16, 16, 85, &jpeg, &len, err,
						    sizeof(err)), 0);
	err[0] = 0;
	assert_int_equal(jpeg_error_from_memory(jpeg, len / 2, &e, err, sizeof(err)), -EINVAL);
	assert_true(err[0] != 0);
	assert_null(e.coef_var[0]);
	assert_int_equal(jpeg_error_from_memory(jpeg, len, &e, NULL, 0), 0);
	jpeg_error_free(&e);
	free(jpeg);
}

/* The luma table's coarseness against IJG's quality scaling of Annex K's table (5000 / Q %
 * below 50, 200 − 2 Q % from 50, each step rounded and at least 1): the median ratio is the
 * scale within the rounding's half step over the median step (about 1 / 50 of the scale's
 * unit, and under a tenth of the scale). */
static void test_luma_scale(void **state)
{
	const int quality[5] = { 30, 50, 60, 85, 95 };
	unsigned char rgb[16 * 16 * 3];

	(void)state;
	for (int i = 0; i < 16 * 16 * 3; i++)
		rgb[i] = (unsigned char)(i * 37 % 251);
	assert_double_equal(jpeg_error_ijg_scale(25), 2, 1e-12);
	assert_double_equal(jpeg_error_ijg_scale(85), 0.3, 1e-12);
	assert_double_equal(jpeg_error_ijg_scale(95), 0.1, 1e-12);
	for (int k = 0; k < 5; k++) {
		int q = quality[k];
		double want = jpeg_error_ijg_scale(q);
		unsigned char *jpeg = NULL;
		size_t len = 0;
		struct jpeg_error e;

		assert_int_equal(image_cv_jpeg_roundtrip_u8(rgb, 16, 16, q, &jpeg, &len, NULL, 0), 0);
		assert_int_equal(jpeg_error_from_memory(jpeg, len, &e, NULL, 0), 0);
		if (!(fabs(e.luma_scale - want) <= 0.02 + 0.05 * want))
			fail_msg("quality %d: luma scale %.4f, IJG's %.4f", q, e.luma_scale, want);
		jpeg_error_free(&e);
		free(jpeg);
	}
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_basis_orthonormal),
		cmocka_unit_test(test_bin_moments),
		cmocka_unit_test(test_estimate_against_measurement),
		cmocka_unit_test(test_windows_memo),
		cmocka_unit_test(test_unreadable_data),
		cmocka_unit_test(test_luma_scale),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
