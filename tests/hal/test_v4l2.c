/* The V4L2 backend against the fake device (tests/fakes/fake_v4l2.h): every format with
 * padded rows, exposure and gain ranges, and each misbehaviour, with every buffer unmapped and
 * the fd closed afterwards. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "../core/test_util.h"

#include <stdio.h>
#include <string.h>
#include <time.h>

#include <linux/videodev2.h>

#include "backends.h"
#include "camera_v4l2.h"
#include "../fakes/fake_v4l2.h"
#include "hal.h"

#define DEVICE "/dev/video7"

static int setup(void **state)
{
	(void)state;
	fake_v4l2_install();
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	fake_v4l2_uninstall();
	return 0;
}

static struct camera_config config(enum camera_pixel_format fmt, int w, int h)
{
	struct camera_config cfg;

	memset(&cfg, 0, sizeof(cfg));
	snprintf(cfg.driver, sizeof(cfg.driver), "v4l2");
	snprintf(cfg.device, sizeof(cfg.device), DEVICE);
	cfg.format = fmt;
	cfg.width = w;
	cfg.height = h;
	cfg.buffer_count = 3;
	return cfg;
}

static int cam_open(struct camera *cam, const struct camera_config *cfg)
{
	memset(cam, 0, sizeof(*cam));
	cam->ops = &camera_v4l2_ops;
	return cam->ops->open(cam, cfg, NULL);
}

/* close, then nothing of the device is left: no mapping, fd closed, not streaming */
static void close_and_check(struct camera *cam)
{
	cam->ops->close(cam);
	assert_null(cam->priv);
	assert_int_equal(fake_v4l2_live_maps(), 0);
	assert_false(fake_v4l2.is_open);
	assert_int_equal(fake_v4l2.opens, fake_v4l2.closes);
	assert_false(fake_v4l2.streaming);
}

static double now_ms(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec / 1e6;
}

static const struct {
	enum camera_pixel_format fmt;
	uint32_t fourcc;
	int margin;  /* pixels from a pattern block's edge that need not match */
	double tolerance;
} formats[] = {
	{ CAMERA_FORMAT_YUYV, V4L2_PIX_FMT_YUYV, 0, 2.5 / 255 },
	{ CAMERA_FORMAT_MJPG, V4L2_PIX_FMT_MJPEG, 3, 4.0 / 255 },
	{ CAMERA_FORMAT_GREY, V4L2_PIX_FMT_GREY, 0, 1e-6 },
	{ CAMERA_FORMAT_RGB24, V4L2_PIX_FMT_RGB24, 0, 1e-6 },
	{ CAMERA_FORMAT_BAYER_RGGB8, V4L2_PIX_FMT_SRGGB8, 1, 1e-6 },
	{ CAMERA_FORMAT_BAYER_BGGR8, V4L2_PIX_FMT_SBGGR8, 1, 1e-6 },
	{ CAMERA_FORMAT_BAYER_GRBG8, V4L2_PIX_FMT_SGRBG8, 1, 1e-6 },
	{ CAMERA_FORMAT_BAYER_GBRG8, V4L2_PIX_FMT_SGBRG8, 1, 1e-6 },
};

/* frame against the fake's pattern, away from block edges by `margin` (frame edges count as
 * inside: the demosaic mirrors them) */
static void check_frame(const struct camera_frame *frame, uint32_t fourcc, int margin,
			double tolerance)
{
	const struct image *img = &frame->rgb;

	assert_int_equal(img->channels, 3);
	for (int y = 0; y < img->height; y++) {
		const int by = y % FAKE_V4L2_BLOCK;

		if ((by < margin && y >= margin) ||
		    (by >= FAKE_V4L2_BLOCK - margin && y < img->height - margin))
			continue;
		for (int x = 0; x < img->width; x++) {
			const int bx = x % FAKE_V4L2_BLOCK;
			float want[3];

			if ((bx < margin && x >= margin) ||
			    (bx >= FAKE_V4L2_BLOCK - margin && x < img->width - margin))
				continue;
			fake_v4l2_expected(fourcc, x, y, frame->sequence, want);
			for (int c = 0; c < 3; c++)
				if (!(fabsf(image_at(img, x, y)[c] - want[c]) <= tolerance))
					fail_msg("frame %u pixel (%d, %d) channel %d: %g, want %g",
						 frame->sequence, x, y, c,
						 (double)image_at(img, x, y)[c], (double)want[c]);
		}
	}
}

static void test_every_format_with_padding(void **state)
{
	(void)state;
	for (size_t k = 0; k < sizeof(formats) / sizeof(formats[0]); k++) {
		struct camera_config cfg = config(formats[k].fmt, 64, 48);
		struct camera_frame frame;
		struct camera cam;
		const float *pixels = NULL;
		uint64_t last_ns = 0;

		fake_v4l2_install();
		fake_v4l2.cfg.pad = 6;
		memset(&frame, 0, sizeof(frame));
		assert_int_equal(cam_open(&cam, &cfg), 0);
		assert_int_equal(cam.width, 64);
		assert_int_equal(cam.height, 48);
		assert_int_equal(cam.format, formats[k].fmt);
		assert_int_equal(fake_v4l2.fourcc, formats[k].fourcc);
		assert_int_equal(fake_v4l2.reqbufs_count_asked, 3);
		assert_int_equal(fake_v4l2_live_maps(), 3);
		assert_int_equal(cam.ops->start(&cam), 0);
		assert_int_equal(fake_v4l2.queue_len, 3);
		for (uint32_t n = 0; n < 5; n++) {
			assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
			assert_int_equal(frame.sequence, n);
			assert_int_equal(frame.rgb.width, 64);
			assert_int_equal(frame.rgb.height, 48);
			if (pixels)
				assert_ptr_equal(frame.rgb.pixels, pixels); /* reused */
			pixels = frame.rgb.pixels;
			assert_true(frame.timestamp_ns >= last_ns);
			last_ns = frame.timestamp_ns;
			check_frame(&frame, formats[k].fourcc, formats[k].margin,
				    formats[k].tolerance);
			assert_int_equal(fake_v4l2.queue_len, 3); /* requeued */
		}
		close_and_check(&cam); /* stops streaming first */
		assert_int_equal(fake_v4l2.streamoffs, 1);
		image_free(&frame.rgb);
	}
}

static void test_driver_changes_size(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_RGB24, 64, 48);
	struct camera_frame frame = { 0 };
	struct camera cam;

	(void)state;
	fake_v4l2.cfg.force_width = 40;
	fake_v4l2.cfg.force_height = 30;
	fake_v4l2.cfg.pad = 16;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.width, 40);
	assert_int_equal(cam.height, 30);
	assert_int_equal(cam.ops->start(&cam), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(frame.rgb.width, 40);
	assert_int_equal(frame.rgb.height, 30);
	check_frame(&frame, V4L2_PIX_FMT_RGB24, 0, 1e-6);
	close_and_check(&cam);
	image_free(&frame.rgb);
}

static void test_buffers(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_GREY, 32, 32);
	struct camera cam;

	(void)state;
	cfg.buffer_count = 0; /* at least two */
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(fake_v4l2.reqbufs_count_asked, 2);
	assert_int_equal(fake_v4l2_live_maps(), 2);
	close_and_check(&cam);

	fake_v4l2_install();
	fake_v4l2.cfg.max_buffers = 1;
	assert_int_equal(cam_open(&cam, &cfg), -ENOMEM);
	assert_non_null(strstr(cam.error, DEVICE ": insufficient buffer memory"));
	close_and_check(&cam);

	fake_v4l2_install();
	fake_v4l2.cfg.fail_mmap = true; /* the last buffer will not map: the others unmapped */
	cfg.buffer_count = 4;
	assert_int_equal(cam_open(&cam, &cfg), -ENOMEM);
	assert_non_null(strstr(cam.error, "mmap"));
	assert_int_equal(fake_v4l2.mmaps, 3);
	close_and_check(&cam);
}

static void test_exposure_and_gain(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_YUYV, 32, 32);
	struct fake_v4l2_control *ctrl = fake_v4l2.cfg.ctrl;
	struct camera cam;

	(void)state;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	/* 12345 us -> 123 units of 100 us; analogue gain: default 100 is unity, step 4 */
	assert_int_equal(cam.ops->set_exposure(&cam, 12345, 2.0), 0);
	assert_string_equal(cam.error, "");
	assert_int_equal(ctrl[FAKE_CTRL_EXPOSURE_AUTO].value, V4L2_EXPOSURE_MANUAL);
	assert_int_equal(ctrl[FAKE_CTRL_AUTOGAIN].value, 0);
	assert_int_equal(ctrl[FAKE_CTRL_EXPOSURE_ABSOLUTE].value, 123);
	assert_int_equal(ctrl[FAKE_CTRL_ANALOGUE_GAIN].value, 200);
	assert_int_equal(ctrl[FAKE_CTRL_GAIN].sets, 0);
	assert_double_equal(cam.exposure_us, 12300, 1e-9);
	assert_double_equal(cam.gain, 2.0, 1e-12);
	/* clamped to the top */
	assert_int_equal(cam.ops->set_exposure(&cam, 5e6, 100), 0);
	assert_int_equal(ctrl[FAKE_CTRL_EXPOSURE_ABSOLUTE].value, 10000);
	assert_int_equal(ctrl[FAKE_CTRL_ANALOGUE_GAIN].value, 1600);
	assert_double_equal(cam.exposure_us, 1e6, 1e-9);
	assert_double_equal(cam.gain, 16.0, 1e-12);
	/* and the bottom */
	assert_int_equal(cam.ops->set_exposure(&cam, 10, 0.01), 0);
	assert_int_equal(ctrl[FAKE_CTRL_EXPOSURE_ABSOLUTE].value, 1);
	assert_int_equal(ctrl[FAKE_CTRL_ANALOGUE_GAIN].value, 16);
	assert_double_equal(cam.exposure_us, 100, 1e-9);
	assert_double_equal(cam.gain, 0.16, 1e-12);
	/* onto the step: 103 -> 104 (16 + 4 k) */
	assert_int_equal(cam.ops->set_exposure(&cam, 1000, 1.03), 0);
	assert_int_equal(ctrl[FAKE_CTRL_ANALOGUE_GAIN].value, 104);
	assert_double_equal(cam.gain, 1.04, 1e-12);
	/* nonsense */
	assert_int_equal(cam.ops->set_exposure(&cam, -1, 1), -EINVAL);
	assert_int_equal(cam.ops->set_exposure(&cam, 1000, NAN), -EINVAL);
	close_and_check(&cam);
}

static void test_exposure_fallbacks(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_YUYV, 32, 32);
	struct fake_v4l2_control *ctrl = fake_v4l2.cfg.ctrl;
	struct camera cam;

	(void)state;
	/* a camera that offers only auto and shutter priority; plain V4L2_CID_GAIN */
	fake_v4l2.cfg.exposure_auto_menu = 1u << V4L2_EXPOSURE_AUTO |
					   1u << V4L2_EXPOSURE_SHUTTER_PRIORITY;
	ctrl[FAKE_CTRL_EXPOSURE_AUTO].value = V4L2_EXPOSURE_AUTO;
	ctrl[FAKE_CTRL_ANALOGUE_GAIN].present = false;
	ctrl[FAKE_CTRL_AUTOGAIN].present = false;
	ctrl[FAKE_CTRL_EXPOSURE_ABSOLUTE].step = 10;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->set_exposure(&cam, 20000, 2.0), 0);
	assert_string_equal(cam.error, "");
	assert_int_equal(ctrl[FAKE_CTRL_EXPOSURE_AUTO].value, V4L2_EXPOSURE_SHUTTER_PRIORITY);
	assert_int_equal(ctrl[FAKE_CTRL_EXPOSURE_ABSOLUTE].value, 201); /* 1 + 10 k */
	assert_double_equal(cam.exposure_us, 20100, 1e-9);
	assert_int_equal(ctrl[FAKE_CTRL_GAIN].value, 64); /* default 32 is unity */
	assert_double_equal(cam.gain, 2.0, 1e-12);
	close_and_check(&cam);

	/* no exposure control, no gain control: not fatal, said in cam->error */
	fake_v4l2_install();
	ctrl[FAKE_CTRL_EXPOSURE_ABSOLUTE].present = false;
	ctrl[FAKE_CTRL_GAIN].present = false;
	ctrl[FAKE_CTRL_ANALOGUE_GAIN].present = false;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->set_exposure(&cam, 20000, 2.0), 0);
	assert_non_null(strstr(cam.error, DEVICE ": no manual exposure "
				"(V4L2_CID_EXPOSURE_ABSOLUTE) or gain"));
	assert_non_null(strstr(cam.error, "not fatal"));
	assert_int_equal(ctrl[FAKE_CTRL_EXPOSURE_AUTO].sets, 0); /* auto left alone */
	assert_int_equal(ctrl[FAKE_CTRL_AUTOGAIN].sets, 0);
	assert_double_equal(cam.exposure_us, 0, 0);
	assert_double_equal(cam.gain, 0, 0);
	close_and_check(&cam);
}

static void test_short_and_corrupt_frames(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_YUYV, 32, 32);
	struct camera_frame frame = { 0 };
	struct camera cam;

	(void)state;
	fake_v4l2.cfg.short_frames = 1;
	fake_v4l2.cfg.error_frames = 0;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->start(&cam), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), -EIO);
	assert_non_null(strstr(cam.error, DEVICE ": short frame 0: 1024 of 2048 bytes"));
	assert_int_equal(fake_v4l2.queue_len, 3); /* the buffer went back */
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(frame.sequence, 1);
	fake_v4l2.cfg.error_frames = 1;
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), -EIO);
	assert_non_null(strstr(cam.error, "corrupt"));
	assert_int_equal(fake_v4l2.queue_len, 3);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(frame.sequence, 3);
	close_and_check(&cam);

	/* a truncated MJPG frame */
	fake_v4l2_install();
	fake_v4l2.cfg.short_frames = 1;
	cfg.format = CAMERA_FORMAT_MJPG;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->start(&cam), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), -EIO);
	assert_non_null(strstr(cam.error, "truncated MJPG frame"));
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	close_and_check(&cam);
	image_free(&frame.rgb);
}

static void test_eagain_storm_times_out(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_GREY, 32, 32);
	struct camera_frame frame = { 0 };
	struct camera cam;
	double t0, elapsed;

	(void)state;
	fake_v4l2.cfg.eagain_storm = true;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->start(&cam), 0);
	t0 = now_ms();
	assert_int_equal(cam.ops->grab(&cam, &frame, 100), -ETIMEDOUT);
	elapsed = now_ms() - t0;
	assert_true(elapsed >= 99 && elapsed < 1000);
	assert_true(fake_v4l2.dqbufs > 1);
	assert_non_null(strstr(cam.error, DEVICE ": no frame in 100 ms"));
	/* and a zero timeout tries once */
	fake_v4l2.dqbufs = 0;
	assert_int_equal(cam.ops->grab(&cam, &frame, 0), -ETIMEDOUT);
	assert_int_equal(fake_v4l2.dqbufs, 1);
	close_and_check(&cam);
	image_free(&frame.rgb);
}

static void test_stalled_stream_times_out(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_GREY, 32, 32);
	struct camera_frame frame = { 0 };
	struct camera cam;
	double t0, elapsed;

	(void)state;
	fake_v4l2.cfg.stalled = true;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->start(&cam), 0);
	t0 = now_ms();
	assert_int_equal(cam.ops->grab(&cam, &frame, 80), -ETIMEDOUT);
	elapsed = now_ms() - t0;
	assert_true(elapsed >= 79 && elapsed < 1000);
	assert_int_equal(fake_v4l2.dqbufs, 0);
	assert_non_null(strstr(cam.error, "no frame in 80 ms"));
	/* the stream comes back */
	fake_v4l2.cfg.stalled = false;
	assert_int_equal(cam.ops->grab(&cam, &frame, 80), 0);
	close_and_check(&cam);
	image_free(&frame.rgb);
}

static void test_poll_interrupted(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_GREY, 32, 32);
	struct camera_frame frame = { 0 };
	struct camera cam;

	(void)state;
	fake_v4l2.cfg.poll_eintr = 3;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->start(&cam), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(fake_v4l2.polls, 4);
	close_and_check(&cam);
	image_free(&frame.rgb);
}

static void test_busy(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_YUYV, 32, 32);
	struct camera cam;

	(void)state;
	fake_v4l2.cfg.busy_open = true;
	assert_int_equal(cam_open(&cam, &cfg), -EBUSY);
	assert_non_null(strstr(cam.error, DEVICE ": cannot open: device busy (another program "
				"is using " DEVICE "?)"));
	assert_null(cam.priv);
	close_and_check(&cam); /* close after a failed open is safe */
	assert_int_equal(fake_v4l2.opens, 0);

	fake_v4l2_install();
	fake_v4l2.cfg.busy_s_fmt = true;
	assert_int_equal(cam_open(&cam, &cfg), -EBUSY);
	assert_non_null(strstr(cam.error, "VIDIOC_S_FMT: device busy (another program is "
				"using " DEVICE "?)"));
	close_and_check(&cam);
	assert_int_equal(fake_v4l2.closes, 1);

	fake_v4l2_install();
	fake_v4l2.cfg.busy_reqbufs = true;
	assert_int_equal(cam_open(&cam, &cfg), -EBUSY);
	assert_non_null(strstr(cam.error, "VIDIOC_REQBUFS: device busy (another program is "
				"using " DEVICE "?)"));
	close_and_check(&cam);
	assert_int_equal(fake_v4l2.mmaps, 0);
}

static void test_vanished_device(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_RGB24, 32, 32);
	struct camera_frame frame = { 0 };
	struct camera cam;

	(void)state;
	fake_v4l2.cfg.vanish_after = 2;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->set_exposure(&cam, 1000, 1), 0);
	assert_int_equal(cam.ops->start(&cam), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), -ENODEV);
	assert_non_null(strstr(cam.error, DEVICE ": camera vanished (VIDIOC_DQBUF: No such "
				"device)"));
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), -ENODEV);
	assert_int_equal(cam.ops->set_exposure(&cam, 1000, 1), -ENODEV);
	assert_int_equal(cam.ops->start(&cam), -ENODEV);
	assert_int_equal(cam.ops->stop(&cam), -ENODEV);
	assert_non_null(strstr(cam.error, "camera vanished"));
	close_and_check(&cam);
	image_free(&frame.rgb);
}

/* EIO is transient until it persists: a persistent one is a vanished camera after a bounded
 * number of tries, fewer are retried (the argument restored) and the frame comes through. */
static void test_eio_retried_then_vanished(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_RGB24, 32, 32);
	struct camera_frame frame = { 0 };
	struct camera cam;
	int bound;
	double t0;

	(void)state;
	/* persistent: DQBUF fails with EIO however often it is asked */
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->start(&cam), 0);
	fake_v4l2.cfg.eio_request = VIDIOC_DQBUF;
	fake_v4l2.cfg.eio_count = 1000;
	t0 = now_ms();
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), -ENODEV);
	assert_true(now_ms() - t0 < 500); /* bounded in time too, far below the timeout */
	bound = fake_v4l2.eios;
	assert_true(bound >= 2 && bound <= 10);
	assert_int_equal(fake_v4l2.dqbufs, bound);
	assert_non_null(strstr(cam.error, DEVICE ": camera vanished (VIDIOC_DQBUF: "
				"Input/output error"));
	assert_non_null(strstr(cam.error, "times in a row"));
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), -ENODEV);
	assert_int_equal(fake_v4l2.eios, bound); /* gone: the device is not asked again */
	close_and_check(&cam);

	/* transient: one EIO fewer than the bound, then the frame */
	fake_v4l2_install();
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->start(&cam), 0);
	fake_v4l2.cfg.eio_request = VIDIOC_DQBUF;
	fake_v4l2.cfg.eio_count = bound - 1;
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(fake_v4l2.eios, bound - 1);
	assert_int_equal(frame.sequence, 0);
	check_frame(&frame, V4L2_PIX_FMT_RGB24, 0, 1e-6);
	assert_int_equal(fake_v4l2.queue_len, 3); /* the buffer went back */
	/* and again on the next grab: the count is per call, not per stream */
	fake_v4l2.cfg.eio_count = bound - 1;
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(frame.sequence, 1);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(frame.sequence, 2);
	close_and_check(&cam);

	/* transient EIO anywhere: opening (QUERYCAP, S_FMT, ...), the controls, STREAMON */
	fake_v4l2_install();
	fake_v4l2.cfg.eio_request = 0;
	fake_v4l2.cfg.eio_count = bound - 1;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	fake_v4l2.cfg.eio_request = VIDIOC_S_CTRL;
	fake_v4l2.cfg.eio_count = bound - 1;
	assert_int_equal(cam.ops->set_exposure(&cam, 2000, 1), 0);
	assert_double_equal(cam.exposure_us, 2000, 0);
	fake_v4l2.cfg.eio_request = VIDIOC_STREAMON;
	fake_v4l2.cfg.eio_count = bound - 1;
	assert_int_equal(cam.ops->start(&cam), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(fake_v4l2.eios, 3 * (bound - 1));
	/* a control that keeps failing is a vanished camera too */
	fake_v4l2.cfg.eio_request = VIDIOC_S_CTRL;
	fake_v4l2.cfg.eio_count = 1000;
	assert_int_equal(cam.ops->set_exposure(&cam, 3000, 1), -ENODEV);
	assert_non_null(strstr(cam.error, "camera vanished (VIDIOC_S_CTRL"));
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), -ENODEV);
	close_and_check(&cam);
	image_free(&frame.rgb);
}

static void test_wrong_device(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_RGB24, 32, 32);
	struct camera cam;

	(void)state;
	fake_v4l2.cfg.caps = V4L2_CAP_STREAMING | V4L2_CAP_META_CAPTURE;
	assert_int_equal(cam_open(&cam, &cfg), -EINVAL);
	assert_non_null(strstr(cam.error, DEVICE " (Fake camera) is not a video capture device"));
	close_and_check(&cam);

	fake_v4l2_install();
	fake_v4l2.cfg.caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_READWRITE;
	assert_int_equal(cam_open(&cam, &cfg), -EINVAL);
	assert_non_null(strstr(cam.error, "does not support streaming I/O"));
	close_and_check(&cam);

	fake_v4l2_install();
	fake_v4l2.cfg.only_fourcc = V4L2_PIX_FMT_YUYV;
	assert_int_equal(cam_open(&cam, &cfg), -EINVAL);
	assert_non_null(strstr(cam.error, DEVICE " does not offer RGB24: the driver chose YUYV"));
	close_and_check(&cam);

	fake_v4l2_install();
	cfg.device[0] = '\0';
	assert_int_equal(cam_open(&cam, &cfg), -EINVAL);
	assert_non_null(strstr(cam.error, "no V4L2 device given"));
	close_and_check(&cam);
	assert_int_equal(fake_v4l2.opens, 0);
}

static void test_start_stop_restart(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_BAYER_GRBG8, 32, 32);
	struct camera_frame frame = { 0 };
	struct camera cam;

	(void)state;
	assert_int_equal(cam_open(&cam, &cfg), 0);
	assert_int_equal(cam.ops->grab(&cam, &frame, 100), -EINVAL); /* not started */
	assert_non_null(strstr(cam.error, "grab before start"));
	assert_int_equal(cam.ops->stop(&cam), 0); /* not started: nothing to do */
	assert_int_equal(cam.ops->start(&cam), 0);
	assert_int_equal(cam.ops->start(&cam), 0); /* already streaming */
	assert_int_equal(fake_v4l2.streamons, 1);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(cam.ops->stop(&cam), 0);
	assert_false(fake_v4l2.streaming);
	assert_int_equal(cam.ops->start(&cam), 0); /* every buffer queued again */
	assert_int_equal(fake_v4l2.queue_len, 3);
	assert_int_equal(cam.ops->grab(&cam, &frame, 1000), 0);
	assert_int_equal(frame.sequence, 1);
	assert_int_equal(cam.ops->stop(&cam), 0);
	close_and_check(&cam);
	assert_int_equal(fake_v4l2.streamoffs, 2); /* close did not stop again */
	cam.ops->close(&cam); /* twice is safe */
	image_free(&frame.rgb);
}

/* the default table is libv4l2's: a missing device says so */
static void test_real_libv4l2_missing_device(void **state)
{
	struct camera_config cfg = config(CAMERA_FORMAT_YUYV, 32, 32);
	struct camera cam;

	(void)state;
	camera_v4l2_set_syscalls(NULL);
	snprintf(cfg.device, sizeof(cfg.device), "/nonexistent/video0");
	assert_int_equal(cam_open(&cam, &cfg), -ENOENT);
	assert_non_null(strstr(cam.error, "/nonexistent/video0: no such device"));
	cam.ops->close(&cam);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_every_format_with_padding, setup, teardown),
		cmocka_unit_test_setup_teardown(test_driver_changes_size, setup, teardown),
		cmocka_unit_test_setup_teardown(test_buffers, setup, teardown),
		cmocka_unit_test_setup_teardown(test_exposure_and_gain, setup, teardown),
		cmocka_unit_test_setup_teardown(test_exposure_fallbacks, setup, teardown),
		cmocka_unit_test_setup_teardown(test_short_and_corrupt_frames, setup, teardown),
		cmocka_unit_test_setup_teardown(test_eagain_storm_times_out, setup, teardown),
		cmocka_unit_test_setup_teardown(test_stalled_stream_times_out, setup, teardown),
		cmocka_unit_test_setup_teardown(test_poll_interrupted, setup, teardown),
		cmocka_unit_test_setup_teardown(test_busy, setup, teardown),
		cmocka_unit_test_setup_teardown(test_vanished_device, setup, teardown),
		cmocka_unit_test_setup_teardown(test_eio_retried_then_vanished, setup, teardown),
		cmocka_unit_test_setup_teardown(test_wrong_device, setup, teardown),
		cmocka_unit_test_setup_teardown(test_start_stop_restart, setup, teardown),
		cmocka_unit_test_setup_teardown(test_real_libv4l2_missing_device, setup, teardown),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
