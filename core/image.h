/* Float image buffers and image files: PFM (plain C), PNG/JPEG and Radiance .hdr (OpenCV). */
#ifndef PEARLRIG_IMAGE_H
#define PEARLRIG_IMAGE_H

#include <stddef.h>

/* Largest width or height accepted anywhere (buffers and every reader). */
#define IMAGE_MAX_SIZE 32768

/* Row-major, top row first, channels interleaved (1 grey, 3 RGB, 4 RGBA), linear values.
 * RGBA alpha is straight (colour not premultiplied by alpha). `pixels` comes from malloc. */
struct image {
	int width, height, channels;
	float *pixels;
};

/* Allocate zeroed pixels. Returns 0, -EINVAL (width or height <= 0 or > IMAGE_MAX_SIZE,
 * channels not 1, 3 or 4), -ENOMEM. On failure *img is empty (pixels NULL). */
int image_init(struct image *img, int width, int height, int channels);
/* Free the pixels and empty *img; safe on an empty image. */
void image_free(struct image *img);

/* The first channel of pixel (x, y); no bounds check. */
static inline float *image_at(const struct image *img, int x, int y)
{
	return img->pixels + ((size_t)y * (size_t)img->width + (size_t)x) * (size_t)img->channels;
}

/* An image file's kind by its name's extension, in any case (".png"; ".jpg" or ".jpeg";
 * ".pfm"); IMAGE_FILE_UNKNOWN for any other or none. */
enum image_file_kind { IMAGE_FILE_UNKNOWN, IMAGE_FILE_PNG, IMAGE_FILE_JPEG, IMAGE_FILE_PFM };
enum image_file_kind image_file_kind(const char *path);

/* Write a Portable FloatMap: "PF" (3 channels) or "Pf" (1 channel), little-endian (scale -1),
 * rows bottom to top. Returns 0, -EINVAL (4 channels: PFM has no alpha; a NaN or infinite
 * value, which image_read_pfm would refuse), or -errno from creating or writing the file (a
 * partly written file is removed). */
int image_write_pfm(const struct image *img, const char *path);

/* Read a Portable FloatMap of either byte order into a new image (1 or 3 channels). The header
 * is exactly three '\n'-terminated lines: "PF" or "Pf"; "W H"; a finite non-zero scale whose
 * sign gives the byte order (its magnitude is ignored). Then exactly W*H*channels float32
 * values, rows bottom to top. Returns 0; -EINVAL for a missing or unreadable file, a bad
 * header, a size over IMAGE_MAX_SIZE, truncated or trailing data, NaN or infinite values;
 * -EIO for a read error; -ENOMEM. *img is empty on failure.
 * Every reader's and writer's message names the file: "cannot read image FILE: what". */
int image_read_pfm(struct image *img, const char *path, char *err, size_t err_len);

/* JPEG quality (libjpeg's scaling of the IJG tables): the range accepted, and the one
 * image_write_8bit writes at. */
#define IMAGE_JPEG_QUALITY_MIN 1
#define IMAGE_JPEG_QUALITY_MAX 100
#define IMAGE_JPEG_QUALITY_DEFAULT 95

/* Write 8-bit sRGB PNG (".png") or JPEG (".jpg", ".jpeg"; any case) by the file's extension.
 * Colour channels are sRGB-encoded (colour_srgb_encode: clamped to [0, 1], NaN as 0); alpha
 * is written linearly and straight to PNG, and dropped for JPEG (quality
 * IMAGE_JPEG_QUALITY_DEFAULT, 95). Returns 0, -EINVAL (unknown extension, bad image), -EIO
 * (the encoder or the file failed), -ENOMEM. */
int image_write_8bit(const struct image *img, const char *path, char *err, size_t err_len);
/* The same with the JPEG quality chosen: jpeg_quality in IMAGE_JPEG_QUALITY_MIN..MAX (1..100;
 * checked for PNG too, where it has no effect). -EINVAL, writing nothing, for a quality out of
 * range; otherwise as image_write_8bit, which is this at IMAGE_JPEG_QUALITY_DEFAULT. */
int image_write_8bit_quality(const struct image *img, const char *path, int jpeg_quality,
			     char *err, size_t err_len);

/* Put an RGB or RGBA image through JPEG at `quality` (1..100; libjpeg's scaling of the IJG
 * tables, 4:2:0 chroma) and back, in memory, in place: colour to 8-bit sRGB codes as
 * image_write_8bit does, OpenCV's encoder and decoder, back to linear as image_read_8bit
 * does. Alpha is left as it was. The result is what image_write_8bit_quality's .jpg at the
 * same quality (image_write_8bit's at 95) gives read back with image_read_8bit. Returns 0, -EINVAL (bad image, grey, quality out of
 * range), -EIO (the encoder or decoder failed), -ENOMEM; err (may be NULL) says why. */
int image_jpeg_roundtrip(struct image *img, int quality, char *err, size_t err_len);
/* The same, and *jpeg (when not NULL) gets the encoded file, malloc'd here (the caller frees
 * it; NULL on failure), *jpeg_len its size: for jpeg_error_from_memory. */
int image_jpeg_roundtrip_keep(struct image *img, int quality, void **jpeg, size_t *jpeg_len,
			      char *err, size_t err_len);

/* Read an 8-bit (or 16-bit) image in any format OpenCV decodes (PNG, JPEG, ...) and decode
 * sRGB to linear RGB: always 3 channels (grey is expanded, alpha dropped). Returns 0, -EINVAL
 * for a missing, unreadable or corrupt file or a floating-point one (use image_read_hdr),
 * -ENOMEM. */
int image_read_8bit(struct image *img, const char *path, char *err, size_t err_len);

/* Read a floating-point image (Radiance .hdr, ...) as linear RGB, 3 channels, values as
 * stored. Returns 0, -EINVAL (missing, unreadable, not floating point, non-finite values),
 * -ENOMEM. */
int image_read_hdr(struct image *img, const char *path, char *err, size_t err_len);

/* Decode an 8-bit (or 16-bit) image held in memory (a camera's MJPG frame, ...) in any format
 * OpenCV decodes, into a new 3-channel image (grey expanded, alpha dropped). Unlike
 * image_read_8bit the values are NOT linearised: they are the stored code values scaled to
 * [0, 1], in whatever encoding the producer used. Returns 0, -EINVAL (no data, corrupt or
 * undecodable data, a floating-point image, a size over IMAGE_MAX_SIZE), -ENOMEM; *img is
 * empty on failure and err says "cannot decode image (N bytes in memory): what". */
int image_decode_8bit(const void *data, size_t len, struct image *img, char *err,
		      size_t err_len);

#endif
