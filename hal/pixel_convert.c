/* Camera pixel formats to float RGB (see pixel_convert.h). */
#include "pixel_convert.h"

#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

const char *pixel_convert_format_name(enum camera_pixel_format fmt)
{
	switch (fmt) {
	case CAMERA_FORMAT_YUYV:
		return "YUYV";
	case CAMERA_FORMAT_MJPG:
		return "MJPG";
	case CAMERA_FORMAT_GREY:
		return "GREY";
	case CAMERA_FORMAT_RGB24:
		return "RGB24";
	case CAMERA_FORMAT_BAYER_RGGB8:
		return "RGGB8";
	case CAMERA_FORMAT_BAYER_BGGR8:
		return "BGGR8";
	case CAMERA_FORMAT_BAYER_GRBG8:
		return "GRBG8";
	case CAMERA_FORMAT_BAYER_GBRG8:
		return "GBRG8";
	}
	return "unknown";
}

size_t pixel_convert_row_bytes(enum camera_pixel_format fmt, int width)
{
	if (width <= 0)
		return 0;
	switch (fmt) {
	case CAMERA_FORMAT_YUYV:
		return ((size_t)width + 1) / 2 * 4;
	case CAMERA_FORMAT_RGB24:
		return (size_t)width * 3;
	case CAMERA_FORMAT_GREY:
	case CAMERA_FORMAT_BAYER_RGGB8:
	case CAMERA_FORMAT_BAYER_BGGR8:
	case CAMERA_FORMAT_BAYER_GRBG8:
	case CAMERA_FORMAT_BAYER_GBRG8:
		return (size_t)width;
	case CAMERA_FORMAT_MJPG:
		return 0;
	}
	return 0;
}

size_t pixel_convert_frame_bytes(enum camera_pixel_format fmt, int width, int height,
				 size_t bytesperline)
{
	const size_t row = pixel_convert_row_bytes(fmt, width);

	if (!row || height <= 0)
		return 0;
	if (bytesperline < row)
		bytesperline = row;
	return bytesperline * ((size_t)height - 1) + row;
}

static float clamp01(float v)
{
	return v < 0.0f ? 0.0f : v > 1.0f ? 1.0f : v;
}

/*
 * BT.601 limited range (ITU-R BT.601-7; the V4L2 default colorspace for YUYV):
 *   E'Y = (Y - 16) / 219,  E'Cb = (Cb - 128) / 224,  E'Cr = (Cr - 128) / 224
 *   R' = E'Y + 1.402 E'Cr
 *   G' = E'Y - (1.772 * 0.114 / 0.587) E'Cb - (1.402 * 0.299 / 0.587) E'Cr
 *   B' = E'Y + 1.772 E'Cb
 */
static void yuv601_to_rgb(int y, int cb, int cr, float *rgb)
{
	const float ey = (float)(y - 16) / 219.0f;
	const float ecb = (float)(cb - 128) / 224.0f;
	const float ecr = (float)(cr - 128) / 224.0f;

	rgb[0] = clamp01(ey + 1.402f * ecr);
	rgb[1] = clamp01(ey - (1.772f * 0.114f / 0.587f) * ecb - (1.402f * 0.299f / 0.587f) * ecr);
	rgb[2] = clamp01(ey + 1.772f * ecb);
}

static void convert_yuyv(const uint8_t *data, size_t bpl, struct image *rgb)
{
	for (int y = 0; y < rgb->height; y++) {
		const uint8_t *row = data + (size_t)y * bpl;
		float *out = image_at(rgb, 0, y);

		for (int x = 0; x < rgb->width; x++) {
			const uint8_t *pair = row + (size_t)(x / 2) * 4; /* Y0 U Y1 V */

			yuv601_to_rgb(pair[(x & 1) * 2], pair[1], pair[3], out + 3 * (size_t)x);
		}
	}
}

static void convert_grey(const uint8_t *data, size_t bpl, struct image *rgb)
{
	for (int y = 0; y < rgb->height; y++) {
		const uint8_t *row = data + (size_t)y * bpl;
		float *out = image_at(rgb, 0, y);

		for (int x = 0; x < rgb->width; x++) {
			const float v = (float)row[x] / 255.0f;

			out[3 * x] = out[3 * x + 1] = out[3 * x + 2] = v;
		}
	}
}

static void convert_rgb24(const uint8_t *data, size_t bpl, struct image *rgb)
{
	for (int y = 0; y < rgb->height; y++) {
		const uint8_t *row = data + (size_t)y * bpl;
		float *out = image_at(rgb, 0, y);

		for (size_t i = 0; i < (size_t)rgb->width * 3; i++)
			out[i] = (float)row[i] / 255.0f;
	}
}

/* Mirror an index about the edges without repeating the edge (reflect-101): keeps the CFA
 * phase, since -1 -> 1 and n -> n - 2. Needs n >= 2. */
static int mirror(int i, int n)
{
	return i < 0 ? -i : i >= n ? 2 * n - 2 - i : i;
}

/*
 * Bilinear demosaic. cfa[] gives the colour (0 R, 1 G, 2 B) of the 2x2 tile's pixels in the
 * order (0,0), (1,0), (0,1), (1,1). At a red or blue site green is the mean of the four edge
 * neighbours and the opposite colour the mean of the four diagonals; at a green site each
 * other colour is the mean of the two neighbours (left/right or up/down) that carry it.
 */
static void convert_bayer(const uint8_t *data, size_t bpl, const int cfa[4], struct image *rgb)
{
	const int w = rgb->width, h = rgb->height;

	for (int y = 0; y < h; y++) {
		const uint8_t *up = data + (size_t)mirror(y - 1, h) * bpl;
		const uint8_t *mid = data + (size_t)y * bpl;
		const uint8_t *down = data + (size_t)mirror(y + 1, h) * bpl;
		float *out = image_at(rgb, 0, y);

		for (int x = 0; x < w; x++) {
			const int l = mirror(x - 1, w), r = mirror(x + 1, w);
			const int here = cfa[(y & 1) * 2 + (x & 1)];
			float *px = out + 3 * (size_t)x;

			px[here] = (float)mid[x];
			if (here == 1) {
				const int beside = cfa[(y & 1) * 2 + ((x + 1) & 1)];
				const int above = cfa[((y + 1) & 1) * 2 + (x & 1)];

				px[beside] = (float)(mid[l] + mid[r]) * 0.5f;
				px[above] = (float)(up[x] + down[x]) * 0.5f;
			} else {
				px[1] = (float)(up[x] + down[x] + mid[l] + mid[r]) * 0.25f;
				px[2 - here] = (float)(up[l] + up[r] + down[l] + down[r]) * 0.25f;
			}
			px[0] /= 255.0f;
			px[1] /= 255.0f;
			px[2] /= 255.0f;
		}
	}
}

static int convert_mjpg(const void *data, size_t len, struct image *rgb, char *err,
			size_t err_len)
{
	const uint8_t *bytes = data;
	struct image decoded;
	char why[HAL_ERROR_LEN];
	int ret;

	if (len < 4 || bytes[0] != 0xff || bytes[1] != 0xd8) {
		snprintf(err, err_len, "not a JPEG frame (%zu bytes, no start-of-image marker)",
			 len);
		return -EIO;
	}
	/* libjpeg decodes a truncated frame with a warning and grey fill: refuse it here. The
	 * end-of-image marker cannot occur in entropy-coded data (0xff is stuffed there), and
	 * some cameras pad the frame after it. */
	size_t end = len;

	while (end >= 2 && !(bytes[end - 2] == 0xff && bytes[end - 1] == 0xd9))
		end--;
	if (end < 4) {
		snprintf(err, err_len, "truncated MJPG frame (%zu bytes, no end-of-image marker)",
			 len);
		return -EIO;
	}
	ret = image_decode_8bit(data, end, &decoded, why, sizeof(why));
	if (ret == -ENOMEM) {
		snprintf(err, err_len, "%s", why);
		return ret;
	}
	if (ret) {
		snprintf(err, err_len, "corrupt MJPG frame: %s", why);
		return -EIO;
	}
	if (decoded.width != rgb->width || decoded.height != rgb->height) {
		snprintf(err, err_len, "MJPG frame is %dx%d, not the negotiated %dx%d",
			 decoded.width, decoded.height, rgb->width, rgb->height);
		image_free(&decoded);
		return -EIO;
	}
	memcpy(rgb->pixels, decoded.pixels,
	       (size_t)rgb->width * (size_t)rgb->height * 3 * sizeof(float));
	image_free(&decoded);
	return 0;
}

int pixel_convert(enum camera_pixel_format fmt, const void *data, size_t len, int width,
		  int height, size_t bytesperline, struct image *rgb, char *err, size_t err_len)
{
	static const int rggb[4] = { 0, 1, 1, 2 }, bggr[4] = { 2, 1, 1, 0 };
	static const int grbg[4] = { 1, 0, 2, 1 }, gbrg[4] = { 1, 2, 0, 1 };
	const size_t row = pixel_convert_row_bytes(fmt, width);
	char dummy[1];
	size_t need;

	if (!err || !err_len) {
		err = dummy;
		err_len = sizeof(dummy);
	}
	if (!data || !rgb || !rgb->pixels || rgb->channels != 3 || rgb->width != width ||
	    rgb->height != height || width <= 0 || height <= 0) {
		snprintf(err, err_len, "bad arguments for a %dx%d %s frame", width, height,
			 pixel_convert_format_name(fmt));
		return -EINVAL;
	}
	if (fmt == CAMERA_FORMAT_MJPG)
		return convert_mjpg(data, len, rgb, err, err_len);
	if (!row) {
		snprintf(err, err_len, "unknown pixel format %d", (int)fmt);
		return -EINVAL;
	}
	if (!bytesperline)
		bytesperline = row;
	if (bytesperline < row) {
		snprintf(err, err_len, "bytesperline %zu is shorter than a %d-pixel %s row (%zu)",
			 bytesperline, width, pixel_convert_format_name(fmt), row);
		return -EINVAL;
	}
	need = pixel_convert_frame_bytes(fmt, width, height, bytesperline);
	if (len < need) {
		snprintf(err, err_len, "short frame: %zu bytes, a %dx%d %s frame needs %zu", len,
			 width, height, pixel_convert_format_name(fmt), need);
		return -EIO;
	}
	switch (fmt) {
	case CAMERA_FORMAT_YUYV:
		convert_yuyv(data, bytesperline, rgb);
		break;
	case CAMERA_FORMAT_GREY:
		convert_grey(data, bytesperline, rgb);
		break;
	case CAMERA_FORMAT_RGB24:
		convert_rgb24(data, bytesperline, rgb);
		break;
	case CAMERA_FORMAT_BAYER_RGGB8:
	case CAMERA_FORMAT_BAYER_BGGR8:
	case CAMERA_FORMAT_BAYER_GRBG8:
	case CAMERA_FORMAT_BAYER_GBRG8:
		if (width < 2 || height < 2) {
			snprintf(err, err_len, "a Bayer frame must be at least 2x2, not %dx%d",
				 width, height);
			return -EINVAL;
		}
		convert_bayer(data, bytesperline,
			      fmt == CAMERA_FORMAT_BAYER_RGGB8 ? rggb :
			      fmt == CAMERA_FORMAT_BAYER_BGGR8 ? bggr :
			      fmt == CAMERA_FORMAT_BAYER_GRBG8 ? grbg : gbrg, rgb);
		break;
	case CAMERA_FORMAT_MJPG:
		break;
	}
	return 0;
}
