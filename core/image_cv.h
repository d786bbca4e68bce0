/* Private to core/image.c: the OpenCV shim (core/image_cv.cpp). Plain C types only; no
 * exception crosses it. Pixels are RGB(A) or grey, row-major, top row first. */
#ifndef PEARLRIG_IMAGE_CV_H
#define PEARLRIG_IMAGE_CV_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Encode w x h pixels of `channels` (1, 3 or 4) bytes to `path`, the format chosen by its
 * extension (OpenCV's imwrite). JPEG is written at jpeg_quality (1..100, IMWRITE_JPEG_QUALITY;
 * other formats ignore it). Returns 0, -EINVAL (bad arguments), -EIO (encoder or file
 * failure), -ENOMEM; messages go to err. */
int image_cv_write_u8(const unsigned char *pixels, int w, int h, int channels, const char *path,
		      int jpeg_quality, char *err, size_t err_len);

/* Decode `path` to 3-channel RGB floats in a buffer malloc'd here (the caller frees it).
 * want_float = 0: an 8- or 16-bit image, values scaled to [0, 1] (still encoded).
 * want_float = 1: a floating-point image (e.g. Radiance .hdr), values as stored.
 * Returns 0, -EINVAL (unreadable, corrupt, wrong depth), -ENOMEM; err says why, without
 * naming the file (the caller does). */
int image_cv_read(const char *path, int want_float, float **pixels_out, int *w, int *h,
		  int *channels, char *err, size_t err_len);

/* Decode `len` bytes at `data` (a PNG, JPEG, ... in memory: OpenCV's imdecode) to 3-channel
 * RGB floats in a buffer malloc'd here (the caller frees it): an 8- or 16-bit image, values
 * scaled to [0, 1] (still encoded). Returns 0, -EINVAL (no data, undecodable, wrong depth),
 * -ENOMEM; err says why. */
int image_cv_decode(const void *data, size_t len, float **pixels_out, int *w, int *h,
		    int *channels, char *err, size_t err_len);

/* Encode w x h RGB pixels (3 bytes each) to JPEG at `quality` (1..100, libjpeg's scaling of
 * the IJG tables, 4:2:0 chroma, as OpenCV's imencode sets it) in memory and decode them back
 * over `rgb` (imdecode), in place. jpeg_out (may be NULL) gets the encoded bytes, malloc'd
 * here (the caller frees them), and *jpeg_len their count. Returns 0, -EINVAL (bad
 * arguments), -EIO (the encoder or the decoder failed), -ENOMEM; messages go to err. */
int image_cv_jpeg_roundtrip_u8(unsigned char *rgb, int w, int h, int quality,
			       unsigned char **jpeg_out, size_t *jpeg_len, char *err,
			       size_t err_len);

#ifdef __cplusplus
}
#endif

#endif
