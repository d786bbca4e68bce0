/* Tests for the libcamera backend (hal/camera_libcamera.c + .cpp shim) on a machine with no
 * camera: opening fails cleanly with a message, every op on a closed or failed device is
 * rejected, close is safe after a failed open, and the frame conversion (byte orders, YUYV,
 * stride, short frames). Streaming itself is compile-tested only. Calls camera_libcamera_ops
 * directly, not hal_camera_open. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "backends.h"
#include "camera_libcamera_shim.h"
#include "hal.h"

static void config_init(struct camera_config *cfg, const char *device)
{
	memset(cfg, 0, sizeof(*cfg));
	strcpy(cfg->driver, "libcamera");
	snprintf(cfg->device, sizeof(cfg->device), "%s", device);
	cfg->format = CAMERA_FORMAT_RGB24;
	cfg->width = 640;
	cfg->height = 480;
	cfg->buffer_count = 4;
}

static int open_camera(struct camera *cam, const char *device)
{
	struct camera_config cfg;

	config_init(&cfg, device);
	memset(cam, 0, sizeof(*cam));
	cam->ops = &camera_libcamera_ops;
	return cam->ops->open(cam, &cfg, NULL);
}

static void test_ops_table(void **state)
{
	const struct camera_ops *o = &camera_libcamera_ops;

	(void)state;
	assert_string_equal(o->name, "libcamera");
	assert_non_null(o->open);
	assert_non_null(o->set_exposure);
	assert_non_null(o->start);
	assert_non_null(o->grab);
	assert_non_null(o->stop);
	assert_non_null(o->close);
}

/* No camera here: the first camera is not found, with a message, and nothing is held. */
static void test_open_no_camera(void **state)
{
	struct camera cam;
	int ret;

	(void)state;
	ret = open_camera(&cam, "");
	assert_true(ret == -ENODEV || ret == -ENOENT);
	assert_null(cam.priv);
	assert_non_null(strstr(cam.error, "libcamera"));
	assert_non_null(strstr(cam.error, "camera"));
	cam.ops->close(&cam);
	cam.ops->close(&cam);
	assert_null(cam.priv);
}

static void test_open_unknown_id(void **state)
{
	struct camera cam;
	int ret;

	(void)state;
	ret = open_camera(&cam, "/base/soc/i2c0mux/i2c@1/imx999@10");
	assert_true(ret == -ENODEV || ret == -ENOENT);
	assert_null(cam.priv);
	assert_non_null(strstr(cam.error, "imx999"));
	cam.ops->close(&cam);
}

/* The process-wide CameraManager is created and destroyed on every failed open. */
static void test_open_repeatedly(void **state)
{
	struct camera cam;

	(void)state;
	for (int i = 0; i < 5; i++) {
		int ret = open_camera(&cam, "");

		assert_true(ret == -ENODEV || ret == -ENOENT);
		cam.ops->close(&cam);
	}
}

static void test_open_bad_config(void **state)
{
	struct camera_config cfg;
	struct camera cam = { .ops = &camera_libcamera_ops };

	(void)state;
	config_init(&cfg, "");
	cfg.width = 0;
	assert_int_equal(cam.ops->open(&cam, &cfg, NULL), -EINVAL);
	assert_non_null(strstr(cam.error, "size"));
	config_init(&cfg, "");
	cfg.buffer_count = 1000;
	assert_int_equal(cam.ops->open(&cam, &cfg, NULL), -EINVAL);
	assert_non_null(strstr(cam.error, "buffer_count"));
	assert_null(cam.priv);
	cam.ops->close(&cam);
}

static void check_rejected(struct camera *cam)
{
	struct camera_frame frame = { 0 };

	cam->error[0] = '\0';
	assert_int_equal(cam->ops->set_exposure(cam, 1000.0, 2.0), -ENODEV);
	assert_non_null(strstr(cam->error, "not open"));
	assert_true(cam->exposure_us == 0.0 && cam->gain == 0.0);
	assert_int_equal(cam->ops->start(cam), -ENODEV);
	assert_int_equal(cam->ops->grab(cam, &frame, 10), -ENODEV);
	assert_null(frame.rgb.pixels);
	assert_int_equal(cam->ops->stop(cam), -ENODEV);
	cam->ops->close(cam);
}

static void test_ops_on_closed_device(void **state)
{
	struct camera cam = { .ops = &camera_libcamera_ops };

	(void)state;
	check_rejected(&cam);
}

static void test_ops_after_failed_open(void **state)
{
	struct camera cam;

	(void)state;
	assert_true(open_camera(&cam, "") < 0);
	check_rejected(&cam);
}

/* ---- conversion ------------------------------------------------------------------------- */

#define EPS (0.5f / 255.0f)

static struct lcam_stream_info info_of(enum lcam_format f, int w, int h, unsigned stride)
{
	struct lcam_stream_info info = { 0 };

	info.format = f;
	info.width = w;
	info.height = h;
	info.stride = stride;
	info.ycbcr = LCAM_YCBCR_REC601;
	info.full_range = 1;
	return info;
}

static void assert_rgb(const float *px, float r, float g, float b)
{
	assert_true(fabsf(px[0] - r) < EPS);
	assert_true(fabsf(px[1] - g) < EPS);
	assert_true(fabsf(px[2] - b) < EPS);
}

/* DRM fourcc order: RGB888 is B, G, R in memory; BGR888 is R, G, B; X variants add a pad. */
static void test_convert_byte_orders(void **state)
{
	static const struct {
		enum lcam_format f;
		uint8_t px[4];
	} cases[] = {
		{ LCAM_FORMAT_RGB888, { 51, 102, 204, 0 } },
		{ LCAM_FORMAT_BGR888, { 204, 102, 51, 0 } },
		{ LCAM_FORMAT_XRGB8888, { 51, 102, 204, 255 } },
		{ LCAM_FORMAT_XBGR8888, { 204, 102, 51, 255 } },
	};
	float rgb[3];

	(void)state;
	for (size_t i = 0; i < sizeof(cases) / sizeof(cases[0]); i++) {
		struct lcam_stream_info info = info_of(cases[i].f, 1, 1, 0);

		assert_int_equal(lcam_frame_to_rgb(rgb, cases[i].px, 4, &info), 0);
		assert_rgb(rgb, 204 / 255.0f, 102 / 255.0f, 51 / 255.0f);
	}
}

/* Two rows of two BGR888 pixels in rows of 8 bytes: the padding is never read as a pixel. */
static void test_convert_stride(void **state)
{
	static const uint8_t data[16] = {
		10, 20, 30, 40, 50, 60, 0xee, 0xee,
		70, 80, 90, 100, 110, 120, /* last row need not be padded */
	};
	struct lcam_stream_info info = info_of(LCAM_FORMAT_BGR888, 2, 2, 8);
	float rgb[12];

	(void)state;
	assert_int_equal(lcam_frame_to_rgb(rgb, data, 14, &info), 0);
	assert_rgb(rgb + 0, 10 / 255.0f, 20 / 255.0f, 30 / 255.0f);
	assert_rgb(rgb + 3, 40 / 255.0f, 50 / 255.0f, 60 / 255.0f);
	assert_rgb(rgb + 6, 70 / 255.0f, 80 / 255.0f, 90 / 255.0f);
	assert_rgb(rgb + 9, 100 / 255.0f, 110 / 255.0f, 120 / 255.0f);
}

static void test_convert_short_frame(void **state)
{
	static const uint8_t data[16];
	struct lcam_stream_info info = info_of(LCAM_FORMAT_BGR888, 2, 2, 8);
	float rgb[12];

	(void)state;
	assert_int_equal(lcam_frame_to_rgb(rgb, data, 13, &info), -EIO);
	info.stride = 4; /* narrower than a row */
	assert_int_equal(lcam_frame_to_rgb(rgb, data, 16, &info), -EIO);
}

/* Neutral chroma gives grey Y in both ranges; pure Cr pushes red up and blue stays at Y. */
static void test_convert_yuyv(void **state)
{
	static const uint8_t grey[4] = { 128, 128, 64, 128 };
	static const uint8_t limited[4] = { 16, 128, 235, 128 };
	static const uint8_t reddish[4] = { 100, 128, 100, 178 };
	struct lcam_stream_info info = info_of(LCAM_FORMAT_YUYV, 2, 1, 0);
	float rgb[6];
	float y, cr;

	(void)state;
	assert_int_equal(lcam_frame_to_rgb(rgb, grey, 4, &info), 0);
	assert_rgb(rgb, 128 / 255.0f, 128 / 255.0f, 128 / 255.0f);
	assert_rgb(rgb + 3, 64 / 255.0f, 64 / 255.0f, 64 / 255.0f);

	info.full_range = 0;
	assert_int_equal(lcam_frame_to_rgb(rgb, limited, 4, &info), 0);
	assert_rgb(rgb, 0.0f, 0.0f, 0.0f);
	assert_rgb(rgb + 3, 1.0f, 1.0f, 1.0f);

	/* BT.601 full range: R = Y + 1.402 Cr, B = Y */
	info.full_range = 1;
	assert_int_equal(lcam_frame_to_rgb(rgb, reddish, 4, &info), 0);
	y = 100 / 255.0f;
	cr = 50 / 255.0f;
	assert_rgb(rgb, y + 1.402f * cr, y - 0.714136f * cr, y);

	/* an odd width uses the last pair's chroma for the last pixel */
	info.width = 1;
	assert_int_equal(lcam_frame_to_rgb(rgb, grey, 4, &info), 0);
	assert_rgb(rgb, 128 / 255.0f, 128 / 255.0f, 128 / 255.0f);
	assert_int_equal(lcam_frame_to_rgb(rgb, grey, 3, &info), -EIO);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_ops_table),
		cmocka_unit_test(test_open_no_camera),
		cmocka_unit_test(test_open_unknown_id),
		cmocka_unit_test(test_open_repeatedly),
		cmocka_unit_test(test_open_bad_config),
		cmocka_unit_test(test_ops_on_closed_device),
		cmocka_unit_test(test_ops_after_failed_open),
		cmocka_unit_test(test_convert_byte_orders),
		cmocka_unit_test(test_convert_stride),
		cmocka_unit_test(test_convert_short_frame),
		cmocka_unit_test(test_convert_yuyv),
	};

	/* libcamera's INFO/WARN lines (no IPA modules, version) would bury the TAP output */
	setenv("LIBCAMERA_LOG_LEVELS", "*:ERROR", 0);
	return cmocka_run_group_tests(tests, NULL, NULL);
}
