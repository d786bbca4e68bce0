/* Camera pixel formats to float RGB, against hand-computed values. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "../core/test_util.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "colour.h"
#include "image.h"
#include "pixel_convert.h"

static void assert_rgb(const struct image *img, int x, int y, double r, double g, double b,
		       double eps)
{
	const float *px = image_at(img, x, y);

	assert_double_equal(px[0], r, eps);
	assert_double_equal(px[1], g, eps);
	assert_double_equal(px[2], b, eps);
}

/* BT.601 limited range: the standard's 75%/100% bar codes for white, black, red, green, blue
 * and grey, two pixels each, rows padded with 0xff. */
static void test_yuyv_known_colours(void **state)
{
	static const uint8_t pairs[6][4] = {
		{ 235, 128, 235, 128 }, /* white */
		{ 16, 128, 16, 128 },   /* black */
		{ 81, 90, 81, 240 },    /* red: R' = 0.998, G' B' ~ 0 (clamped) */
		{ 145, 54, 145, 34 },   /* green */
		{ 41, 240, 41, 110 },   /* blue */
		{ 16, 128, 235, 128 },  /* black and white sharing chroma */
	};
	static const double want[6][2][3] = {
		{ { 1, 1, 1 }, { 1, 1, 1 } },
		{ { 0, 0, 0 }, { 0, 0, 0 } },
		{ { 0.9978, 0, 0 }, { 0.9978, 0, 0 } },
		{ { 0.0007, 1, 0.0036 }, { 0.0007, 1, 0.0036 } },
		{ { 0.0015, 0, 1 }, { 0.0015, 0, 1 } },
		{ { 0, 0, 0 }, { 1, 1, 1 } },
	};
	const size_t bpl = 6 * 4 + 4;
	uint8_t data[2 * (6 * 4 + 4)];
	struct image rgb;
	char err[256];

	(void)state;
	memset(data, 0xff, sizeof(data));
	for (int row = 0; row < 2; row++)
		for (int i = 0; i < 6; i++)
			memcpy(data + (size_t)row * bpl + 4 * (size_t)i, pairs[i], 4);
	assert_int_equal(image_init(&rgb, 12, 2, 3), 0);
	assert_int_equal(pixel_convert(CAMERA_FORMAT_YUYV, data, sizeof(data), 12, 2, bpl, &rgb,
				       err, sizeof(err)), 0);
	for (int y = 0; y < 2; y++)
		for (int i = 0; i < 12; i++)
			assert_rgb(&rgb, i, y, want[i / 2][i & 1][0], want[i / 2][i & 1][1],
				   want[i / 2][i & 1][2], 0.002);

	/* mid grey: (126 - 16) / 219 on every channel */
	const uint8_t grey[4] = { 126, 128, 126, 128 };
	struct image one;

	assert_int_equal(image_init(&one, 2, 1, 3), 0);
	assert_int_equal(pixel_convert(CAMERA_FORMAT_YUYV, grey, 4, 2, 1, 0, &one, err,
				       sizeof(err)), 0);
	assert_rgb(&one, 1, 0, 110.0 / 219, 110.0 / 219, 110.0 / 219, 1e-6);
	image_free(&one);
	image_free(&rgb);
}

static void test_grey_and_rgb24_stride(void **state)
{
	/* 3x2, rows 5 (grey) and 11 (RGB24) bytes apart, padding 0xee */
	const uint8_t grey[5 + 3] = { 0, 51, 255, 0xee, 0xee, 102, 204, 153 };
	const uint8_t rgb24[11 + 9] = { 255, 0, 0, 0, 255, 0, 0, 0, 255, 0xee, 0xee,
					51, 102, 153, 0, 0, 0, 255, 255, 255 };
	struct image rgb;
	char err[256];

	(void)state;
	assert_int_equal(image_init(&rgb, 3, 2, 3), 0);
	/* the last row need not be padded */
	assert_int_equal(pixel_convert_frame_bytes(CAMERA_FORMAT_GREY, 3, 2, 5), sizeof(grey));
	assert_int_equal(pixel_convert(CAMERA_FORMAT_GREY, grey, sizeof(grey), 3, 2, 5, &rgb,
				       err, sizeof(err)), 0);
	assert_rgb(&rgb, 0, 0, 0, 0, 0, 1e-7);
	assert_rgb(&rgb, 1, 0, 0.2, 0.2, 0.2, 1e-7);
	assert_rgb(&rgb, 2, 0, 1, 1, 1, 1e-7);
	assert_rgb(&rgb, 0, 1, 0.4, 0.4, 0.4, 1e-7);
	assert_rgb(&rgb, 2, 1, 0.6, 0.6, 0.6, 1e-7);

	assert_int_equal(pixel_convert(CAMERA_FORMAT_RGB24, rgb24, sizeof(rgb24), 3, 2, 11, &rgb,
				       err, sizeof(err)), 0);
	assert_rgb(&rgb, 0, 0, 1, 0, 0, 1e-7);
	assert_rgb(&rgb, 1, 0, 0, 1, 0, 1e-7);
	assert_rgb(&rgb, 2, 0, 0, 0, 1, 1e-7);
	assert_rgb(&rgb, 0, 1, 0.2, 0.4, 0.6, 1e-7);
	assert_rgb(&rgb, 1, 1, 0, 0, 0, 1e-7);
	assert_rgb(&rgb, 2, 1, 1, 1, 1, 1e-7);
	image_free(&rgb);
}

static const struct {
	enum camera_pixel_format fmt;
	int cfa[4]; /* colour of (0,0), (1,0), (0,1), (1,1) */
} bayers[] = {
	{ CAMERA_FORMAT_BAYER_RGGB8, { 0, 1, 1, 2 } },
	{ CAMERA_FORMAT_BAYER_BGGR8, { 2, 1, 1, 0 } },
	{ CAMERA_FORMAT_BAYER_GRBG8, { 1, 0, 2, 1 } },
	{ CAMERA_FORMAT_BAYER_GBRG8, { 1, 2, 0, 1 } },
};

/* A flat colour mosaicked in each CFA order comes back as that colour at every pixel,
 * edges included. */
static void test_bayer_flat_colour(void **state)
{
	const uint8_t colour[3] = { 200, 100, 50 };
	enum { W = 6, H = 4, BPL = 9 };
	uint8_t data[BPL * H];
	struct image rgb;
	char err[256];

	(void)state;
	assert_int_equal(image_init(&rgb, W, H, 3), 0);
	for (size_t k = 0; k < sizeof(bayers) / sizeof(bayers[0]); k++) {
		memset(data, 0xee, sizeof(data));
		for (int y = 0; y < H; y++)
			for (int x = 0; x < W; x++)
				data[y * BPL + x] = colour[bayers[k].cfa[(y & 1) * 2 + (x & 1)]];
		assert_int_equal(pixel_convert(bayers[k].fmt, data, sizeof(data), W, H, BPL, &rgb,
					       err, sizeof(err)), 0);
		for (int y = 0; y < H; y++)
			for (int x = 0; x < W; x++)
				assert_rgb(&rgb, x, y, 200.0 / 255, 100.0 / 255, 50.0 / 255, 1e-6);
	}
	image_free(&rgb);
}

/* RGGB with v(x, y) = 7 x^2 + 5 y^2: bilinear values by hand at a blue site and at the
 * mirrored corner. */
static void test_bayer_bilinear_by_hand(void **state)
{
	uint8_t data[16];
	struct image rgb;
	char err[256];

	(void)state;
	for (int y = 0; y < 4; y++)
		for (int x = 0; x < 4; x++)
			data[y * 4 + x] = (uint8_t)(7 * x * x + 5 * y * y);
	assert_int_equal(image_init(&rgb, 4, 4, 3), 0);
	assert_int_equal(pixel_convert(CAMERA_FORMAT_BAYER_RGGB8, data, 16, 4, 4, 4, &rgb, err,
				       sizeof(err)), 0);
	/* (1,1) blue 12; green (7 + 27 + 5 + 33) / 4; red (0 + 28 + 20 + 48) / 4 */
	assert_rgb(&rgb, 1, 1, 24 / 255.0, 18 / 255.0, 12 / 255.0, 1e-6);
	/* (0,0) red 0; neighbours mirrored: green (5 + 5 + 7 + 7) / 4, blue v(1,1) */
	assert_rgb(&rgb, 0, 0, 0, 6 / 255.0, 12 / 255.0, 1e-6);
	/* (2,1) green 33 in a blue row: blue (12 + 68) / 2 from (1,1), (3,1); red from
	 * (2,0), (2,2): (28 + 48) / 2 */
	assert_rgb(&rgb, 2, 1, 38 / 255.0, 33 / 255.0, 40 / 255.0, 1e-6);
	image_free(&rgb);
}

/* A JPEG of `colour` (8-bit codes) in memory, through core/image's encoder. */
static unsigned char *jpeg_of(const uint8_t colour[3], int w, int h, size_t *len)
{
	char path[] = "/tmp/pearlrig-test-XXXXXX.jpg";
	struct image img;
	char err[256];
	unsigned char *data;
	FILE *f;
	int fd;

	assert_int_equal(image_init(&img, w, h, 3), 0);
	for (int y = 0; y < h; y++)
		for (int x = 0; x < w; x++)
			for (int c = 0; c < 3; c++)
				image_at(&img, x, y)[c] =
					(float)colour_srgb_decode(colour[c] / 255.0);
	fd = mkstemps(path, 4);
	assert_true(fd >= 0);
	close(fd);
	assert_int_equal(image_write_8bit(&img, path, err, sizeof(err)), 0);
	image_free(&img);
	f = fopen(path, "rb");
	assert_non_null(f);
	data = malloc(1 << 20);
	assert_non_null(data);
	*len = fread(data, 1, 1 << 20, f);
	fclose(f);
	unlink(path);
	return data;
}

static void test_mjpg_flat_colour(void **state)
{
	const uint8_t colour[3] = { 180, 90, 40 };
	struct image rgb, small;
	char err[256];
	size_t len;
	unsigned char *jpeg = jpeg_of(colour, 32, 16, &len);

	(void)state;
	assert_int_equal(image_init(&rgb, 32, 16, 3), 0);
	assert_int_equal(pixel_convert(CAMERA_FORMAT_MJPG, jpeg, len, 32, 16, 0, &rgb, err,
				       sizeof(err)), 0);
	for (int y = 0; y < 16; y++)
		for (int x = 0; x < 32; x++)
			assert_rgb(&rgb, x, y, 180 / 255.0, 90 / 255.0, 40 / 255.0, 3 / 255.0);

	/* trailing padding after the end-of-image marker is fine */
	unsigned char *padded = calloc(1, len + 100);

	assert_non_null(padded);
	memcpy(padded, jpeg, len);
	assert_int_equal(pixel_convert(CAMERA_FORMAT_MJPG, padded, len + 100, 32, 16, 0, &rgb,
				       err, sizeof(err)), 0);
	free(padded);

	/* truncated, garbage, another size */
	assert_int_equal(pixel_convert(CAMERA_FORMAT_MJPG, jpeg, len / 2, 32, 16, 0, &rgb, err,
				       sizeof(err)), -EIO);
	assert_non_null(strstr(err, "truncated"));
	assert_int_equal(pixel_convert(CAMERA_FORMAT_MJPG, "garbage!", 8, 32, 16, 0, &rgb, err,
				       sizeof(err)), -EIO);
	assert_non_null(strstr(err, "not a JPEG"));
	assert_int_equal(image_init(&small, 16, 16, 3), 0);
	assert_int_equal(pixel_convert(CAMERA_FORMAT_MJPG, jpeg, len, 16, 16, 0, &small, err,
				       sizeof(err)), -EIO);
	assert_non_null(strstr(err, "32x16"));

	/* image_decode_8bit itself: code values, not linearised */
	struct image decoded;

	assert_int_equal(image_decode_8bit(jpeg, len, &decoded, err, sizeof(err)), 0);
	assert_int_equal(decoded.width, 32);
	assert_int_equal(decoded.height, 16);
	assert_double_equal(image_at(&decoded, 5, 5)[0], 180 / 255.0, 3 / 255.0);
	image_free(&decoded);
	assert_int_equal(image_decode_8bit("\xff\xd8\xff\xd9", 4, &decoded, err, sizeof(err)),
			 -EINVAL);
	assert_null(decoded.pixels);
	assert_non_null(strstr(err, "cannot decode image (4 bytes in memory)"));

	image_free(&small);
	image_free(&rgb);
	free(jpeg);
}

static void test_bad_arguments(void **state)
{
	uint8_t data[64] = { 0 };
	struct image rgb;
	char err[256];

	(void)state;
	assert_int_equal(image_init(&rgb, 4, 4, 3), 0);
	/* short data */
	assert_int_equal(pixel_convert(CAMERA_FORMAT_RGB24, data, 47, 4, 4, 12, &rgb, err,
				       sizeof(err)), -EIO);
	assert_non_null(strstr(err, "short frame"));
	/* stride shorter than a row */
	assert_int_equal(pixel_convert(CAMERA_FORMAT_YUYV, data, 64, 4, 4, 7, &rgb, err,
				       sizeof(err)), -EINVAL);
	assert_non_null(strstr(err, "bytesperline"));
	/* output the wrong size */
	assert_int_equal(pixel_convert(CAMERA_FORMAT_GREY, data, 64, 4, 3, 4, &rgb, err,
				       sizeof(err)), -EINVAL);
	/* sizes */
	assert_int_equal(pixel_convert_row_bytes(CAMERA_FORMAT_YUYV, 5), 12);
	assert_int_equal(pixel_convert_row_bytes(CAMERA_FORMAT_MJPG, 5), 0);
	assert_int_equal(pixel_convert_frame_bytes(CAMERA_FORMAT_RGB24, 4, 4, 16), 16 * 3 + 12);
	assert_string_equal(pixel_convert_format_name(CAMERA_FORMAT_BAYER_GBRG8), "GBRG8");
	image_free(&rgb);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_yuyv_known_colours),
		cmocka_unit_test(test_grey_and_rgb24_stride),
		cmocka_unit_test(test_bayer_flat_colour),
		cmocka_unit_test(test_bayer_bilinear_by_hand),
		cmocka_unit_test(test_mjpg_flat_colour),
		cmocka_unit_test(test_bad_arguments),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
