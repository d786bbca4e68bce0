/* Camera pixel formats to float RGB: YUYV, GREY, RGB24, 8-bit Bayer (bilinear demosaic) and
 * MJPG (decoded through core/image's OpenCV shim), each honouring the row stride
 * (`bytesperline`).
 *
 * The output is 3-channel RGB in [0, 1] of the format's full scale, values as delivered: in
 * the sensor's (or the camera's) encoding, not linearised. YUYV is read as BT.601 limited
 * range (Y 16..235, Cb/Cr 16..240) and clamped to [0, 1]; raw Bayer data is whatever the
 * sensor measured (usually linear, with its black level still in), a webcam's YUYV/MJPG/RGB24
 * is usually gamma-encoded. Used by the V4L2 backend; plain computation, no device calls. */
#ifndef PEARLRIG_PIXEL_CONVERT_H
#define PEARLRIG_PIXEL_CONVERT_H

#include <stddef.h>

#include "hal.h"
#include "image.h"

/* "YUYV", "MJPG", "GREY", "RGB24", "RGGB8", ...; "unknown" for a value out of the enum. */
const char *pixel_convert_format_name(enum camera_pixel_format fmt);

/* Bytes one row of `width` pixels takes with no padding: 2 per pixel for YUYV (rounded up to
 * whole Y0 U Y1 V pairs), 3 for RGB24, 1 for GREY and Bayer; 0 for MJPG (compressed). */
size_t pixel_convert_row_bytes(enum camera_pixel_format fmt, int width);

/* The fewest bytes that hold a whole frame with rows `bytesperline` apart (the last row need
 * not be padded): bytesperline * (height - 1) + the row bytes. 0 for MJPG. */
size_t pixel_convert_frame_bytes(enum camera_pixel_format fmt, int width, int height,
				 size_t bytesperline);

/* Convert one frame of `len` bytes at `data` into `rgb`, which must already be width x height
 * with 3 channels (it is reused from frame to frame). bytesperline = 0 means unpadded rows; it
 * is ignored for MJPG. Bayer needs width and height >= 2 (edges mirrored, so the colour
 * phase is kept). Returns 0; -EINVAL for bad arguments (rgb the wrong size, bytesperline
 * shorter than a row); -EIO for data that cannot make a frame (fewer bytes than
 * pixel_convert_frame_bytes, a JPEG that does not decode or has another size); -ENOMEM.
 * err says what was wrong. */
int pixel_convert(enum camera_pixel_format fmt, const void *data, size_t len, int width,
		  int height, size_t bytesperline, struct image *rgb, char *err, size_t err_len);

#endif
