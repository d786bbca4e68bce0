/* The libcamera camera backend: camera_ops in C over the C++ shim (camera_libcamera_shim.h),
 * plus the conversion of the shim's packed frames to float RGB.
 *
 * Compile-tested only: the development machine has no camera, so streaming has not run on
 * hardware (see the top of hal/camera_libcamera_shim.cpp). */
#include "camera_libcamera_shim.h"

#include <errno.h>
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "backends.h"
#include "hal.h"
#include "image.h"

#define LCAM_DEFAULT_BUFFERS 4
#define LCAM_MAX_BUFFERS 32

struct lcam_priv {
	struct lcam *h;
	struct lcam_stream_info info;
};

static struct lcam_priv *priv_of(struct camera *cam, const char *what)
{
	struct lcam_priv *p = cam->priv;

	if (!p)
		snprintf(cam->error, sizeof(cam->error), "libcamera: %s on a camera that is not open",
			 what);
	return p;
}

/* ---- conversion ------------------------------------------------------------------------ */

static int bytes_per_pixel(enum lcam_format f)
{
	switch (f) {
	case LCAM_FORMAT_RGB888:
	case LCAM_FORMAT_BGR888:
		return 3;
	case LCAM_FORMAT_XRGB8888:
	case LCAM_FORMAT_XBGR8888:
		return 4;
	case LCAM_FORMAT_YUYV:
		return 2;
	}
	return 0;
}

static size_t row_bytes(const struct lcam_stream_info *info)
{
	if (info->format == LCAM_FORMAT_YUYV)
		return ((size_t)info->width + 1) / 2 * 4;
	return (size_t)info->width * (size_t)bytes_per_pixel(info->format);
}

static float clamp01(float v)
{
	return v < 0.0f ? 0.0f : v > 1.0f ? 1.0f : v;
}

static void packed_row_to_rgb(float *out, const uint8_t *in, int width, enum lcam_format f)
{
	/* DRM fourccs name the bytes from the most significant: RGB888 is B, G, R in memory */
	bool r_first = f == LCAM_FORMAT_BGR888 || f == LCAM_FORMAT_XBGR8888;
	int bpp = bytes_per_pixel(f);
	int ri = r_first ? 0 : 2, bi = r_first ? 2 : 0;

	for (int x = 0; x < width; x++, in += bpp, out += 3) {
		out[0] = in[ri] / 255.0f;
		out[1] = in[1] / 255.0f;
		out[2] = in[bi] / 255.0f;
	}
}

/* Y'CbCr to R'G'B' (ITU-R BT.601 / BT.709 / BT.2020 with their Kr, Kb):
 * R = Y + 2 (1 - Kr) Cr,  B = Y + 2 (1 - Kb) Cb,  G = (Y - Kr R - Kb B) / (1 - Kr - Kb). */
struct ycbcr_coeffs {
	float kr, kb;
	float y_off, y_scale, c_scale; /* y = (Y - y_off) * y_scale, c = (C - 128) * c_scale */
};

static struct ycbcr_coeffs ycbcr_coeffs_of(const struct lcam_stream_info *info)
{
	struct ycbcr_coeffs c = { 0.299f, 0.114f, 0.0f, 1.0f / 255.0f, 1.0f / 255.0f };

	if (info->ycbcr == LCAM_YCBCR_REC709) {
		c.kr = 0.2126f;
		c.kb = 0.0722f;
	} else if (info->ycbcr == LCAM_YCBCR_REC2020) {
		c.kr = 0.2627f;
		c.kb = 0.0593f;
	}
	if (!info->full_range) {
		c.y_off = 16.0f;
		c.y_scale = 1.0f / 219.0f;
		c.c_scale = 1.0f / 224.0f;
	}
	return c;
}

static void ycbcr_to_rgb(float *out, const struct ycbcr_coeffs *c, uint8_t y8, float cb, float cr)
{
	float y = ((float)y8 - c->y_off) * c->y_scale;
	float r = y + 2.0f * (1.0f - c->kr) * cr;
	float b = y + 2.0f * (1.0f - c->kb) * cb;
	float g = (y - c->kr * r - c->kb * b) / (1.0f - c->kr - c->kb);

	out[0] = clamp01(r);
	out[1] = clamp01(g);
	out[2] = clamp01(b);
}

static void yuyv_row_to_rgb(float *out, const uint8_t *in, int width,
			    const struct ycbcr_coeffs *c)
{
	for (int x = 0; x < width; x += 2, in += 4) {
		float cb = ((float)in[1] - 128.0f) * c->c_scale;
		float cr = ((float)in[3] - 128.0f) * c->c_scale;

		ycbcr_to_rgb(out + 3 * x, c, in[0], cb, cr);
		if (x + 1 < width)
			ycbcr_to_rgb(out + 3 * (x + 1), c, in[2], cb, cr);
	}
}

int lcam_frame_to_rgb(float *rgb, const uint8_t *data, size_t bytesused,
		      const struct lcam_stream_info *info)
{
	size_t row = row_bytes(info);
	size_t stride = info->stride ? info->stride : row;
	struct ycbcr_coeffs c;

	if (info->width <= 0 || info->height <= 0 || !row || stride < row)
		return -EIO;
	if (bytesused < stride * (size_t)(info->height - 1) + row)
		return -EIO;
	c = ycbcr_coeffs_of(info);
	for (int y = 0; y < info->height; y++) {
		const uint8_t *in = data + stride * (size_t)y;
		float *out = rgb + (size_t)y * (size_t)info->width * 3;

		if (info->format == LCAM_FORMAT_YUYV)
			yuyv_row_to_rgb(out, in, info->width, &c);
		else
			packed_row_to_rgb(out, in, info->width, info->format);
	}
	return 0;
}

/* ---- camera_ops ------------------------------------------------------------------------ */

static int lcam_ops_open(struct camera *cam, const struct camera_config *cfg,
			 struct sim_world *world)
{
	struct lcam_params params = { 0 };
	struct lcam_priv *p;
	int ret;

	(void)world;
	cam->priv = NULL;
	cam->error[0] = '\0';
	if (cfg->width <= 0 || cfg->height <= 0 || cfg->width > IMAGE_MAX_SIZE ||
	    cfg->height > IMAGE_MAX_SIZE) {
		snprintf(cam->error, sizeof(cam->error), "libcamera: bad size %dx%d", cfg->width,
			 cfg->height);
		return -EINVAL;
	}
	if (cfg->buffer_count > LCAM_MAX_BUFFERS) {
		snprintf(cam->error, sizeof(cam->error),
			 "libcamera: buffer_count %d is over %d", cfg->buffer_count,
			 LCAM_MAX_BUFFERS);
		return -EINVAL;
	}
	p = calloc(1, sizeof(*p));
	if (!p) {
		snprintf(cam->error, sizeof(cam->error), "libcamera: out of memory");
		return -ENOMEM;
	}
	params.camera_id = cfg->device;
	params.width = cfg->width;
	params.height = cfg->height;
	params.buffer_count = cfg->buffer_count > 0 ? cfg->buffer_count : LCAM_DEFAULT_BUFFERS;
	params.prefer_yuyv = cfg->format == CAMERA_FORMAT_YUYV;

	ret = lcam_open(&p->h, &params, &p->info, cam->error, sizeof(cam->error));
	if (ret < 0)
		goto out_free_priv;

	cam->priv = p;
	cam->width = p->info.width;
	cam->height = p->info.height;
	cam->format = p->info.format == LCAM_FORMAT_YUYV ? CAMERA_FORMAT_YUYV : CAMERA_FORMAT_RGB24;
	cam->exposure_us = 0.0;
	cam->gain = 0.0;
	return 0;

out_free_priv:
	free(p);
	return ret;
}

static int lcam_ops_set_exposure(struct camera *cam, double exposure_us, double gain)
{
	struct lcam_priv *p = priv_of(cam, "set_exposure");
	double applied_us, applied_gain;
	int ret;

	if (!p)
		return -ENODEV;
	if (!isfinite(exposure_us) || exposure_us <= 0.0 || !isfinite(gain) || gain <= 0.0) {
		snprintf(cam->error, sizeof(cam->error),
			 "libcamera: bad exposure %g us or gain %g (both must be > 0)",
			 exposure_us, gain);
		return -EINVAL;
	}
	ret = lcam_set_controls(p->h, exposure_us, gain, &applied_us, &applied_gain, cam->error,
				sizeof(cam->error));
	if (ret < 0)
		return ret;
	cam->exposure_us = applied_us;
	cam->gain = applied_gain;
	return 0;
}

static int lcam_ops_start(struct camera *cam)
{
	struct lcam_priv *p = priv_of(cam, "start");

	if (!p)
		return -ENODEV;
	return lcam_start(p->h, cam->error, sizeof(cam->error));
}

static int frame_alloc(struct camera_frame *frame, int width, int height)
{
	struct image *img = &frame->rgb;

	if (img->pixels && img->width == width && img->height == height && img->channels == 3)
		return 0;
	image_free(img);
	return image_init(img, width, height, 3);
}

static int lcam_ops_grab(struct camera *cam, struct camera_frame *frame, int timeout_ms)
{
	struct lcam_priv *p = priv_of(cam, "grab");
	struct lcam_frame f;
	int ret, requeue_ret;

	if (!p)
		return -ENODEV;
	ret = lcam_dequeue(p->h, timeout_ms, &f, cam->error, sizeof(cam->error));
	if (ret < 0)
		return ret;

	ret = frame_alloc(frame, p->info.width, p->info.height);
	if (ret < 0) {
		snprintf(cam->error, sizeof(cam->error), "libcamera: no memory for a %dx%d frame",
			 p->info.width, p->info.height);
		goto out_requeue;
	}
	ret = lcam_frame_to_rgb(frame->rgb.pixels, f.data, f.bytesused, &p->info);
	if (ret < 0) {
		snprintf(cam->error, sizeof(cam->error),
			 "libcamera: short frame %u from '%s' (%zu bytes for %dx%d %s)", f.sequence,
			 p->info.camera_id, f.bytesused, p->info.width, p->info.height,
			 p->info.format_name);
		goto out_requeue;
	}
	frame->sequence = f.sequence;
	frame->timestamp_ns = f.timestamp_ns;

out_requeue:
	requeue_ret = lcam_requeue(p->h, &f, ret < 0 ? NULL : cam->error,
				   ret < 0 ? 0 : sizeof(cam->error));
	/* a vanished camera is reported by the next grab; this frame is good */
	if (!ret && requeue_ret < 0 && requeue_ret != -ENODEV)
		ret = requeue_ret;
	return ret;
}

static int lcam_ops_stop(struct camera *cam)
{
	struct lcam_priv *p = priv_of(cam, "stop");

	if (!p)
		return -ENODEV;
	return lcam_stop(p->h, cam->error, sizeof(cam->error));
}

static void lcam_ops_close(struct camera *cam)
{
	struct lcam_priv *p = cam->priv;

	if (!p)
		return;
	lcam_close(p->h); /* stops streaming first */
	free(p);
	cam->priv = NULL;
}

const struct camera_ops camera_libcamera_ops = {
	.name = "libcamera",
	.open = lcam_ops_open,
	.set_exposure = lcam_ops_set_exposure,
	.start = lcam_ops_start,
	.grab = lcam_ops_grab,
	.stop = lcam_ops_stop,
	.close = lcam_ops_close,
};
