/* Image buffers and files: PFM (both byte orders, strict header), PNG/JPEG through OpenCV, .hdr. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "test_util.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "colour.h"
#include "image.h"

static void path_in(char *path, size_t len, const char *dir, const char *name)
{
	int n = snprintf(path, len, "%s/%s", dir, name);

	assert_true(n > 0 && (size_t)n < len);
}

static void write_bytes(const char *path, const void *data, size_t len)
{
	FILE *f = fopen(path, "wb");

	assert_non_null(f);
	assert_int_equal(fwrite(data, 1, len, f), len);
	assert_int_equal(fclose(f), 0);
}

/* A whole file into a malloc'd buffer; *len its size. */
static unsigned char *read_bytes(const char *path, size_t *len)
{
	FILE *f = fopen(path, "rb");
	unsigned char *data = malloc(1 << 16);

	assert_non_null(f);
	assert_non_null(data);
	*len = fread(data, 1, 1 << 16, f);
	assert_int_equal(fclose(f), 0);
	return data;
}

/* A header followed by `count` float32 values in the given byte order. */
static void write_pfm_raw(const char *path, const char *header, const float *values, size_t count,
			  int big_endian)
{
	size_t hlen = strlen(header);
	unsigned char *buf = malloc(hlen + 4 * count + 1);

	assert_non_null(buf);
	memcpy(buf, header, hlen);
	for (size_t i = 0; i < count; i++) {
		uint32_t bits;

		memcpy(&bits, &values[i], 4);
		for (int b = 0; b < 4; b++) {
			int shift = big_endian ? 24 - 8 * b : 8 * b;

			buf[hlen + 4 * i + (size_t)b] = (unsigned char)(bits >> shift);
		}
	}
	write_bytes(path, buf, hlen + 4 * count);
	free(buf);
}

static void assert_mentions(const char *err, const char *what)
{
	if (!strstr(err, what))
		fail_msg("message \"%s\" does not mention \"%s\"", err, what);
}

/* Distinct, exactly representable values: 100 y + 10 x + c. */
static void fill_pattern(struct image *img)
{
	for (int y = 0; y < img->height; y++)
		for (int x = 0; x < img->width; x++)
			for (int c = 0; c < img->channels; c++)
				image_at(img, x, y)[c] = (float)(100 * y + 10 * x + c) - 0.375f;
}

static void test_init_validates(void **state)
{
	struct image img;

	(void)state;
	assert_int_equal(image_init(&img, 0, 4, 3), -EINVAL);
	assert_null(img.pixels);
	assert_int_equal(image_init(&img, 4, -1, 3), -EINVAL);
	assert_int_equal(image_init(&img, IMAGE_MAX_SIZE + 1, 1, 1), -EINVAL);
	assert_int_equal(image_init(&img, 4, 4, 2), -EINVAL);
	assert_int_equal(image_init(&img, 4, 4, 5), -EINVAL);
	assert_int_equal(image_init(&img, 3, 2, 4), 0);
	assert_int_equal(img.width, 3);
	assert_int_equal(img.height, 2);
	assert_int_equal(img.channels, 4);
	for (int i = 0; i < 3 * 2 * 4; i++)
		assert_true(img.pixels[i] == 0.0f);
	assert_ptr_equal(image_at(&img, 2, 1), img.pixels + (1 * 3 + 2) * 4);
	image_free(&img);
	assert_null(img.pixels);
	image_free(&img); /* twice is harmless */
}

static void pfm_round_trip(int channels)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image a, b;

	path_in(path, sizeof(path), dir, "round.pfm");
	assert_int_equal(image_init(&a, 5, 3, channels), 0);
	fill_pattern(&a);
	image_at(&a, 4, 2)[0] = -1.0e-30f;
	image_at(&a, 0, 0)[0] = 3.4e38f;
	assert_int_equal(image_write_pfm(&a, path), 0);
	assert_int_equal(image_read_pfm(&b, path, err, sizeof(err)), 0);
	assert_int_equal(b.width, 5);
	assert_int_equal(b.height, 3);
	assert_int_equal(b.channels, channels);
	assert_memory_equal(a.pixels, b.pixels, 5 * 3 * (size_t)channels * sizeof(float));
	image_free(&a);
	image_free(&b);
	test_remove_temp_dir(dir);
}

static void test_pfm_round_trip_colour(void **state)
{
	(void)state;
	pfm_round_trip(3);
}

static void test_pfm_round_trip_grey(void **state)
{
	(void)state;
	pfm_round_trip(1);
}

/* The first stored row is the image's bottom row, little-endian after "Pf\n2 2\n-1.0\n". */
static void test_pfm_rows_stored_bottom_to_top(void **state)
{
	static const char header[] = "Pf\n2 2\n-1.0\n";
	static const float expect[4] = { 3.0f, 4.0f, 1.0f, 2.0f };
	char *dir = test_make_temp_dir();
	char path[512];
	unsigned char *data;
	struct image img;
	size_t len;

	(void)state;
	path_in(path, sizeof(path), dir, "rows.pfm");
	assert_int_equal(image_init(&img, 2, 2, 1), 0);
	image_at(&img, 0, 0)[0] = 1.0f; /* top row */
	image_at(&img, 1, 0)[0] = 2.0f;
	image_at(&img, 0, 1)[0] = 3.0f; /* bottom row */
	image_at(&img, 1, 1)[0] = 4.0f;
	assert_int_equal(image_write_pfm(&img, path), 0);
	data = read_bytes(path, &len);
	assert_int_equal(len, strlen(header) + 16);
	assert_memory_equal(data, header, strlen(header));
	for (int i = 0; i < 4; i++) {
		const unsigned char *p = data + strlen(header) + 4 * i;
		uint32_t bits = (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 |
				(uint32_t)p[3] << 24;
		float v;

		memcpy(&v, &bits, 4);
		assert_true(v == expect[i]);
	}
	free(data);
	image_free(&img);
	test_remove_temp_dir(dir);
}

/* Positive scale: big-endian. 1 wide, 2 high, colour; stored bottom row first. */
static void test_pfm_big_endian_read(void **state)
{
	static const float stored[6] = { 0.5f, -2.0f, 1.0e-3f, 7.25f, 8.0f, 1.0e6f };
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "big.pfm");
	write_pfm_raw(path, "PF\n1 2\n1.0\n", stored, 6, 1);
	assert_int_equal(image_read_pfm(&img, path, err, sizeof(err)), 0);
	assert_int_equal(img.width, 1);
	assert_int_equal(img.height, 2);
	assert_int_equal(img.channels, 3);
	for (int c = 0; c < 3; c++) {
		assert_true(image_at(&img, 0, 1)[c] == stored[c]);     /* bottom */
		assert_true(image_at(&img, 0, 0)[c] == stored[3 + c]); /* top */
	}
	image_free(&img);
	/* The same values little-endian read the same. */
	write_pfm_raw(path, "PF\n1 2\n-4.0\n", stored, 6, 0);
	assert_int_equal(image_read_pfm(&img, path, err, sizeof(err)), 0);
	assert_true(image_at(&img, 0, 0)[2] == 1.0e6f);
	image_free(&img);
	test_remove_temp_dir(dir);
}

static void test_pfm_bad_headers_rejected(void **state)
{
	static const char *const headers[] = {
		"P6\n2 2\n-1.0\n",  "pf\n2 2\n-1.0\n",  "PF\r\n2 2\n-1.0\n", "PF 2 2 -1.0\n",
		"PF\n2\n-1.0\n",    "PF\n2 2 2\n-1.0\n", "PF\n0 2\n-1.0\n",  "PF\n-2 2\n-1.0\n",
		"PF\n2 +2\n-1.0\n", "PF\n2x2\n-1.0\n",   "PF\n2 2\n0\n",     "PF\n2 2\nabc\n",
		"PF\n2 2\nnan\n",   "PF\n2 2\ninf\n",    "PF\n2 2\n-1.0x\n", "PF\n2 2\n",
		"",
	};
	static const float zeros[12];
	char *dir = test_make_temp_dir();
	char path[512], err[256];
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "bad.pfm");
	for (size_t i = 0; i < sizeof(headers) / sizeof(headers[0]); i++) {
		write_pfm_raw(path, headers[i], zeros, 12, 0);
		err[0] = '\0';
		if (image_read_pfm(&img, path, err, sizeof(err)) != -EINVAL)
			fail_msg("header %zu was accepted", i);
		assert_null(img.pixels);
		assert_mentions(err, path);
	}
	test_remove_temp_dir(dir);
}

/* 40000 x 1 is over the limit: refused from the header, before any allocation. */
static void test_pfm_size_over_limit_rejected(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "huge.pfm");
	write_pfm_raw(path, "Pf\n40000 1\n-1.0\n", NULL, 0, 0);
	assert_int_equal(image_read_pfm(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, path);
	assert_mentions(err, "32768");
	test_remove_temp_dir(dir);
}

static void test_pfm_truncated_or_trailing_rejected(void **state)
{
	static const float values[13];
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "short.pfm");
	write_pfm_raw(path, "PF\n2 2\n-1.0\n", values, 11, 0);
	assert_int_equal(image_read_pfm(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, path);
	assert_mentions(err, "truncated");
	write_pfm_raw(path, "PF\n2 2\n-1.0\n", values, 13, 0);
	assert_int_equal(image_read_pfm(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, path);
	assert_mentions(err, "trailing");
	test_remove_temp_dir(dir);
}

static void test_pfm_nan_and_inf_rejected(void **state)
{
	float values[4] = { 1.0f, 2.0f, 3.0f, 4.0f };
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "nan.pfm");
	values[1] = NAN;
	write_pfm_raw(path, "Pf\n2 2\n-1.0\n", values, 4, 0);
	assert_int_equal(image_read_pfm(&img, path, err, sizeof(err)), -EINVAL);
	assert_null(img.pixels);
	assert_mentions(err, path);
	assert_mentions(err, "NaN");
	assert_mentions(err, "(1, 1)"); /* second value of the bottom row */
	values[1] = 2.0f;
	values[3] = -INFINITY;
	write_pfm_raw(path, "Pf\n2 2\n1.0\n", values, 4, 1);
	assert_int_equal(image_read_pfm(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, "infinite");
	test_remove_temp_dir(dir);
}

/* The writer refuses what the reader would: alpha, NaN. Nothing is left behind. */
static void test_pfm_write_refuses_alpha_and_nan(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512];
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "no.pfm");
	assert_int_equal(image_init(&img, 2, 2, 4), 0);
	assert_int_equal(image_write_pfm(&img, path), -EINVAL);
	image_free(&img);
	assert_int_equal(image_init(&img, 2, 2, 3), 0);
	image_at(&img, 1, 1)[2] = NAN;
	assert_int_equal(image_write_pfm(&img, path), -EINVAL);
	assert_int_equal(access(path, F_OK), -1);
	image_free(&img);
	test_remove_temp_dir(dir);
}

/* Sample k of the PNG pattern, 0..255 in every channel. */
static int png_code(int x, int y, int c)
{
	return (x * (c == 0 ? 1 : c == 1 ? 7 : 31) + 85 * y) % 256;
}

/* Linear values that are exactly 8-bit codes come back as those codes. */
static void test_png_round_trip_8bit_exact(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image a, b;

	(void)state;
	path_in(path, sizeof(path), dir, "codes.png");
	assert_int_equal(image_init(&a, 256, 3, 3), 0);
	for (int y = 0; y < 3; y++)
		for (int x = 0; x < 256; x++)
			for (int c = 0; c < 3; c++)
				image_at(&a, x, y)[c] =
					(float)colour_srgb_decode(png_code(x, y, c) / 255.0);
	assert_int_equal(image_write_8bit(&a, path, err, sizeof(err)), 0);
	assert_int_equal(image_read_8bit(&b, path, err, sizeof(err)), 0);
	assert_int_equal(b.width, 256);
	assert_int_equal(b.height, 3);
	assert_int_equal(b.channels, 3);
	for (int y = 0; y < 3; y++)
		for (int x = 0; x < 256; x++)
			for (int c = 0; c < 3; c++)
				assert_double_equal(colour_srgb_encode(image_at(&b, x, y)[c]),
						    png_code(x, y, c) / 255.0, 1e-6);
	image_free(&a);
	image_free(&b);
	test_remove_temp_dir(dir);
}

/* Grey is written as grey and read back as three equal channels. */
static void test_png_grey_expanded(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image a, b;

	(void)state;
	path_in(path, sizeof(path), dir, "grey.PNG");
	assert_int_equal(image_init(&a, 4, 2, 1), 0);
	for (int i = 0; i < 8; i++)
		a.pixels[i] = (float)colour_srgb_decode(i * 30 / 255.0);
	assert_int_equal(image_write_8bit(&a, path, err, sizeof(err)), 0);
	assert_int_equal(image_read_8bit(&b, path, err, sizeof(err)), 0);
	assert_int_equal(b.channels, 3);
	for (int i = 0; i < 8; i++)
		for (int c = 0; c < 3; c++)
			assert_double_equal(colour_srgb_encode(b.pixels[3 * i + c]), i * 30 / 255.0,
					    1e-6);
	image_free(&a);
	image_free(&b);
	test_remove_temp_dir(dir);
}

/* Straight alpha: colour is stored as given, not multiplied by alpha (which is dropped on read). */
static void test_png_alpha_is_straight(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image a, b;
	double want = colour_srgb_decode(200 / 255.0);

	(void)state;
	path_in(path, sizeof(path), dir, "alpha.png");
	assert_int_equal(image_init(&a, 2, 2, 4), 0);
	for (int i = 0; i < 4; i++) {
		a.pixels[4 * i + 0] = a.pixels[4 * i + 1] = a.pixels[4 * i + 2] = (float)want;
		a.pixels[4 * i + 3] = 0.25f * (float)i;
	}
	assert_int_equal(image_write_8bit(&a, path, err, sizeof(err)), 0);
	assert_int_equal(image_read_8bit(&b, path, err, sizeof(err)), 0);
	assert_int_equal(b.channels, 3);
	for (int i = 0; i < 12; i++)
		assert_double_equal(b.pixels[i], want, 1e-6);
	image_free(&a);
	image_free(&b);
	test_remove_temp_dir(dir);
}

/* A flat colour survives JPEG (with its alpha dropped) within 2 codes. */
static void test_jpeg_flat_colour(void **state)
{
	static const float linear[3] = { 0.2f, 0.5f, 0.8f };
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image a, b;

	(void)state;
	path_in(path, sizeof(path), dir, "flat.jpeg");
	assert_int_equal(image_init(&a, 16, 16, 4), 0);
	for (int y = 0; y < 16; y++)
		for (int x = 0; x < 16; x++) {
			memcpy(image_at(&a, x, y), linear, sizeof(linear));
			image_at(&a, x, y)[3] = 0.5f;
		}
	assert_int_equal(image_write_8bit(&a, path, err, sizeof(err)), 0);
	assert_int_equal(image_read_8bit(&b, path, err, sizeof(err)), 0);
	assert_int_equal(b.width, 16);
	assert_int_equal(b.height, 16);
	assert_int_equal(b.channels, 3);
	for (int y = 0; y < 16; y++)
		for (int x = 0; x < 16; x++)
			for (int c = 0; c < 3; c++)
				assert_double_equal(colour_srgb_encode(image_at(&b, x, y)[c]),
						    colour_srgb_encode(linear[c]), 2.0 / 255.0);
	image_free(&a);
	image_free(&b);
	test_remove_temp_dir(dir);
}

/* In memory at quality 95, JPEG gives what a .jpg file (written at 95) read back gives: the
 * same 8-bit codes, encoder and decoder. Grey images and qualities outside 1..100 are
 * refused, saying so. */
static void test_jpeg_roundtrip_matches_file(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image a, file, grey;

	(void)state;
	path_in(path, sizeof(path), dir, "ramp.jpg");
	assert_int_equal(image_init(&a, 45, 30, 3), 0);
	for (int y = 0; y < 30; y++)
		for (int x = 0; x < 45; x++) {
			float *p = image_at(&a, x, y);

			p[0] = (float)x / 44;
			p[1] = (float)y / 29;
			p[2] = (float)((x * 7 + y * 13) % 11) / 10; /* detail the DCT must drop */
		}
	assert_int_equal(image_write_8bit(&a, path, err, sizeof(err)), 0);
	assert_int_equal(image_read_8bit(&file, path, err, sizeof(err)), 0);
	assert_int_equal(image_jpeg_roundtrip(&a, 95, err, sizeof(err)), 0);
	for (size_t i = 0; i < (size_t)45 * 30 * 3; i++)
		assert_double_equal(a.pixels[i], file.pixels[i], 1e-6);
	assert_int_equal(image_jpeg_roundtrip(&a, 0, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "quality"));
	assert_int_equal(image_init(&grey, 8, 8, 1), 0);
	assert_int_equal(image_jpeg_roundtrip(&grey, 90, err, sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "grey"));
	image_free(&a);
	image_free(&file);
	image_free(&grey);
	test_remove_temp_dir(dir);
}

/* A photo-like frame for the quality tests: smooth colour ramps under a fixed pseudo-random
 * grey texture (a 32-bit LCG, so every run is the same; grey, so that it is detail in the
 * luma JPEG keeps at full resolution), in linear values within [0, 1]. */
static void fill_textured(struct image *img)
{
	uint32_t lcg = 12345;

	for (int y = 0; y < img->height; y++)
		for (int x = 0; x < img->width; x++) {
			double grain;

			lcg = lcg * 1664525u + 1013904223u;
			grain = (lcg >> 8) / 16777216.0;
			for (int c = 0; c < 3; c++) {
				double ramp = (double)(x + y + 20 * c) / (img->width + img->height + 40);

				image_at(img, x, y)[c] = (float)(0.8 * ramp + 0.2 * grain);
			}
		}
}

/* Root-mean-square difference of two RGB images in 8-bit sRGB codes (what JPEG stores). */
static double rms_error_codes(const struct image *a, const struct image *b)
{
	const size_t samples = (size_t)a->width * (size_t)a->height * 3;
	double sum_sq = 0;

	assert_int_equal(b->width, a->width);
	assert_int_equal(b->height, a->height);
	assert_int_equal(b->channels, 3);
	for (size_t i = 0; i < samples; i++) {
		double d = 255.0 * (colour_srgb_encode(a->pixels[i]) -
				    colour_srgb_encode(b->pixels[i]));

		sum_sq += d * d;
	}
	return sqrt(sum_sq / (double)samples);
}

/* Write `img` to dir/name at `quality`, read it back: *bytes the file's size, the result its
 * RMS error against img in sRGB codes. */
static double jpeg_at_quality(const struct image *img, const char *dir, const char *name,
			      int quality, long *bytes)
{
	char path[512], err[256] = "";
	struct image back;
	struct stat st;
	double rms;

	path_in(path, sizeof(path), dir, name);
	assert_int_equal(image_write_8bit_quality(img, path, quality, err, sizeof(err)), 0);
	assert_int_equal(stat(path, &st), 0);
	*bytes = (long)st.st_size;
	assert_int_equal(image_read_8bit(&back, path, err, sizeof(err)), 0);
	rms = rms_error_codes(img, &back);
	image_free(&back);
	return rms;
}

/* A lower JPEG quality gives a smaller file that decodes further from the original; quality 95
 * is image_write_8bit's own file, byte for byte. */
static void test_jpeg_quality_trades_size_for_error(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	unsigned char *plain, *at95;
	size_t plain_len, at95_len;
	long bytes_q50, bytes_q95;
	double rms_q50, rms_q95;
	struct image a;

	(void)state;
	assert_int_equal(image_init(&a, 64, 48, 3), 0);
	fill_textured(&a);
	rms_q95 = jpeg_at_quality(&a, dir, "q95.jpg", 95, &bytes_q95);
	rms_q50 = jpeg_at_quality(&a, dir, "q50.jpg", 50, &bytes_q50);
	print_message("# quality 95: %ld bytes, RMS error %.3f codes; quality 50: %ld bytes, "
		      "%.3f codes\n", bytes_q95, rms_q95, bytes_q50, rms_q50);
	assert_true(bytes_q50 < bytes_q95);
	assert_true(rms_q50 > rms_q95);
	assert_true(rms_q95 > 0); /* the texture is not stored losslessly at 95 either */

	path_in(path, sizeof(path), dir, "plain.jpg");
	assert_int_equal(image_write_8bit(&a, path, err, sizeof(err)), 0);
	plain = read_bytes(path, &plain_len);
	path_in(path, sizeof(path), dir, "q95.jpg");
	at95 = read_bytes(path, &at95_len);
	assert_int_equal(plain_len, at95_len);
	assert_memory_equal(plain, at95, plain_len);
	free(plain);
	free(at95);
	image_free(&a);
	test_remove_temp_dir(dir);
}

/* A quality outside 1..100 is refused with a message naming the file and the quality, and
 * nothing is written, whatever the extension. */
static void test_jpeg_quality_out_of_range_refused(void **state)
{
	static const int bad[] = { 0, -5, 101, 1000 };
	static const char *const names[] = { "out.jpg", "out.png" };
	char *dir = test_make_temp_dir();
	char path[512], err[256], want[32];
	struct image img;

	(void)state;
	assert_int_equal(image_init(&img, 8, 8, 3), 0);
	for (size_t n = 0; n < sizeof(names) / sizeof(names[0]); n++) {
		path_in(path, sizeof(path), dir, names[n]);
		for (size_t i = 0; i < sizeof(bad) / sizeof(bad[0]); i++) {
			err[0] = '\0';
			assert_int_equal(image_write_8bit_quality(&img, path, bad[i], err,
								  sizeof(err)),
					 -EINVAL);
			assert_mentions(err, path);
			snprintf(want, sizeof(want), "JPEG quality %d not in 1..100", bad[i]);
			assert_mentions(err, want);
			assert_int_equal(access(path, F_OK), -1);
		}
		assert_int_equal(image_write_8bit_quality(&img, path, 1, err, sizeof(err)), 0);
		assert_int_equal(image_write_8bit_quality(&img, path, 100, err, sizeof(err)), 0);
	}
	image_free(&img);
	test_remove_temp_dir(dir);
}

static void test_missing_file_rejected(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "absent.png");
	assert_int_equal(image_read_8bit(&img, path, err, sizeof(err)), -EINVAL);
	assert_null(img.pixels);
	assert_mentions(err, "cannot read image");
	assert_mentions(err, path);
	assert_mentions(err, "No such file");
	path_in(path, sizeof(path), dir, "absent.pfm");
	assert_int_equal(image_read_pfm(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, path);
	path_in(path, sizeof(path), dir, "absent.hdr");
	assert_int_equal(image_read_hdr(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, path);
	test_remove_temp_dir(dir);
}

static void test_text_file_rejected(void **state)
{
	static const char text[] = "this is not an image\n";
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "notes.png");
	write_bytes(path, text, sizeof(text) - 1);
	assert_int_equal(image_read_8bit(&img, path, err, sizeof(err)), -EINVAL);
	assert_null(img.pixels);
	assert_mentions(err, "cannot read image");
	assert_mentions(err, path);
	path_in(path, sizeof(path), dir, "notes.jpg");
	write_bytes(path, text, sizeof(text) - 1);
	assert_int_equal(image_read_8bit(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, path);
	assert_int_equal(image_read_hdr(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, path);
	test_remove_temp_dir(dir);
}

static void test_unknown_extension_rejected(void **state)
{
	static const char *const names[] = { "out.bmp", "out", "png", "out.png.txt", "x.jpg/" };
	char *dir = test_make_temp_dir();
	char path[512], err[256];
	struct image img;

	(void)state;
	assert_int_equal(image_init(&img, 2, 2, 3), 0);
	for (size_t i = 0; i < sizeof(names) / sizeof(names[0]); i++) {
		path_in(path, sizeof(path), dir, names[i]);
		err[0] = '\0';
		assert_int_equal(image_write_8bit(&img, path, err, sizeof(err)), -EINVAL);
		assert_mentions(err, path);
		assert_mentions(err, ".png");
		assert_int_equal(access(path, F_OK), -1);
	}
	image_free(&img);
	test_remove_temp_dir(dir);
}

/* The encoder's failure (here: no such directory) is an error with the file's name, not a crash. */
static void test_write_into_missing_directory_fails(void **state)
{
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image img;

	(void)state;
	path_in(path, sizeof(path), dir, "no/such/dir/out.png");
	assert_int_equal(image_init(&img, 2, 2, 3), 0);
	assert_int_equal(image_write_8bit(&img, path, err, sizeof(err)), -EIO);
	assert_mentions(err, "cannot write image");
	assert_mentions(err, path);
	assert_true(image_write_pfm(&img, path) < 0);
	image_free(&img);
	test_remove_temp_dir(dir);
}

/* A hand-made flat (non-RLE) Radiance file, 2 x 1: RGBE (128, 64, 32, 129) is (1, 0.5, 0.25). */
static void test_hdr_read_hand_made(void **state)
{
	static const char header[] = "#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 1 +X 2\n";
	static const unsigned char pixels[8] = { 128, 64, 32, 129, 64, 128, 0, 130 };
	unsigned char file[sizeof(header) - 1 + sizeof(pixels)];
	char *dir = test_make_temp_dir();
	char path[512], err[256] = "";
	struct image img;

	(void)state;
	memcpy(file, header, sizeof(header) - 1);
	memcpy(file + sizeof(header) - 1, pixels, sizeof(pixels));
	path_in(path, sizeof(path), dir, "tiny.hdr");
	write_bytes(path, file, sizeof(file));
	assert_int_equal(image_read_hdr(&img, path, err, sizeof(err)), 0);
	assert_int_equal(img.width, 2);
	assert_int_equal(img.height, 1);
	assert_int_equal(img.channels, 3);
	assert_double_equal(image_at(&img, 0, 0)[0], 1.0, 1e-6);
	assert_double_equal(image_at(&img, 0, 0)[1], 0.5, 1e-6);
	assert_double_equal(image_at(&img, 0, 0)[2], 0.25, 1e-6);
	assert_double_equal(image_at(&img, 1, 0)[0], 1.0, 1e-6);
	assert_double_equal(image_at(&img, 1, 0)[1], 2.0, 1e-6);
	assert_double_equal(image_at(&img, 1, 0)[2], 0.0, 1e-6);
	image_free(&img);
	/* An 8-bit file is not HDR, and HDR is not 8-bit. */
	assert_int_equal(image_read_8bit(&img, path, err, sizeof(err)), -EINVAL);
	assert_mentions(err, path);
	test_remove_temp_dir(dir);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_init_validates),
		cmocka_unit_test(test_pfm_round_trip_colour),
		cmocka_unit_test(test_pfm_round_trip_grey),
		cmocka_unit_test(test_pfm_rows_stored_bottom_to_top),
		cmocka_unit_test(test_pfm_big_endian_read),
		cmocka_unit_test(test_pfm_bad_headers_rejected),
		cmocka_unit_test(test_pfm_size_over_limit_rejected),
		cmocka_unit_test(test_pfm_truncated_or_trailing_rejected),
		cmocka_unit_test(test_pfm_nan_and_inf_rejected),
		cmocka_unit_test(test_pfm_write_refuses_alpha_and_nan),
		cmocka_unit_test(test_png_round_trip_8bit_exact),
		cmocka_unit_test(test_png_grey_expanded),
		cmocka_unit_test(test_png_alpha_is_straight),
		cmocka_unit_test(test_jpeg_flat_colour),
		cmocka_unit_test(test_jpeg_roundtrip_matches_file),
		cmocka_unit_test(test_jpeg_quality_trades_size_for_error),
		cmocka_unit_test(test_jpeg_quality_out_of_range_refused),
		cmocka_unit_test(test_missing_file_rejected),
		cmocka_unit_test(test_text_file_rejected),
		cmocka_unit_test(test_unknown_extension_rejected),
		cmocka_unit_test(test_write_into_missing_directory_fails),
		cmocka_unit_test(test_hdr_read_hand_made),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
