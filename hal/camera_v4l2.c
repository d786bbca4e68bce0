/* The V4L2 camera backend: mmap streaming as the kernel's capture example does
 * (Documentation/userspace-api/media/v4l/capture.c.rst), every device call through the
 * struct v4l2_syscalls seam (camera_v4l2.h), frames converted by pixel_convert. */
#include "camera_v4l2.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#include <libv4l2.h>
#include <linux/videodev2.h>

#include "backends.h"
#include "hal.h"
#include "pixel_convert.h"

/* an ioctl interrupted this many times in a row is given up on (-EINTR) */
#define V4L2_EINTR_RETRIES 100
/* EIO is not only a vanished device: the kernel also returns it for transient trouble (a USB
 * transfer that failed, a lost signal; the V4L2 spec's VIDIOC_DQBUF and control ioctls), so
 * an ioctl failing with EIO is made again, with its argument as it was, up to this many times
 * V4L2_EIO_PAUSE_MS apart; only then is the camera taken to have vanished. (A buffer a driver
 * keeps after a failed DQBUF comes back when the stream is restarted.) */
#define V4L2_EIO_RETRIES 3
#define V4L2_EIO_PAUSE_MS 2
#define V4L2_EIO_ARG_MAX 256 /* ioctl arguments up to this size are restored for a retry */

static const struct v4l2_syscalls libv4l2_syscalls = {
	.open = v4l2_open,
	.close = v4l2_close,
	.ioctl = v4l2_ioctl,
	.mmap = v4l2_mmap,
	.munmap = v4l2_munmap,
	.poll = poll,
};

static const struct v4l2_syscalls *current_syscalls = &libv4l2_syscalls;

void camera_v4l2_set_syscalls(const struct v4l2_syscalls *sys)
{
	current_syscalls = sys ? sys : &libv4l2_syscalls;
}

struct v4l2_map {
	void *start;
	size_t length;
};

struct v4l2_cam {
	const struct v4l2_syscalls *sys; /* the table the device was opened with */
	char device[HAL_NAME_LEN];
	int fd;
	size_t bytesperline;             /* as the driver set it (0 for MJPG) */
	size_t frame_bytes;              /* the fewest bytes a whole frame takes (0 for MJPG) */
	struct v4l2_map *maps;           /* buffer_count entries, map_count of them mapped */
	unsigned buffer_count, map_count;
	bool streaming;
	bool vanished;
	int eio_tries;                   /* how often the last failed ioctl met EIO */
};

__attribute__((format(printf, 3, 4)))
static int cam_error(struct camera *cam, int ret, const char *fmt, ...)
{
	va_list ap;

	va_start(ap, fmt);
	vsnprintf(cam->error, sizeof(cam->error), fmt, ap);
	va_end(ap);
	return ret;
}

/*
 * A failed device call `what` with errno `err`: a vanished camera (ENODEV, ENXIO, and EIO
 * that outlasted its retries) is -ENODEV from now on, a busy one -EBUSY, anything else its
 * own -errno.
 */
static int device_error(struct camera *cam, struct v4l2_cam *p, const char *what, int err)
{
	switch (err) {
	case ENODEV:
	case ENXIO:
		p->vanished = true;
		return cam_error(cam, -ENODEV, "%s: camera vanished (%s: %s); is it still "
				 "plugged in? (see dmesg)", p->device, what, strerror(err));
	case EIO:
		p->vanished = true;
		if (p->eio_tries < 2)
			return cam_error(cam, -ENODEV, "%s: camera vanished (%s: %s); is it still "
					 "plugged in? (see dmesg)", p->device, what, strerror(err));
		return cam_error(cam, -ENODEV, "%s: camera vanished (%s: %s, %d times in a row); "
				 "is it still plugged in? (see dmesg)", p->device, what,
				 strerror(err), p->eio_tries);
	case EBUSY:
		return cam_error(cam, -EBUSY, "%s: %s: device busy (another program is using "
				 "%s?)", p->device, what, p->device);
	default:
		return cam_error(cam, -err, "%s: %s failed: %s", p->device, what, strerror(err));
	}
}

static void pause_ms(int ms)
{
	struct timespec ts = { .tv_sec = ms / 1000, .tv_nsec = (long)(ms % 1000) * 1000000L };

	while (nanosleep(&ts, &ts) && errno == EINTR)
		;
}

/* ioctl, made again when a signal interrupts it and, a bounded number of times, when it
 * fails with EIO (V4L2_EIO_RETRIES). Returns 0 or -errno; p->eio_tries counts the EIOs. */
static int xioctl(struct v4l2_cam *p, unsigned long request, void *arg)
{
	const size_t size = _IOC_SIZE(request);
	unsigned char saved[V4L2_EIO_ARG_MAX];
	int interrupted = 0;

	p->eio_tries = 0;
	if (arg && size <= sizeof(saved))
		memcpy(saved, arg, size);
	while (interrupted < V4L2_EINTR_RETRIES) {
		int err;

		if (p->sys->ioctl(p->fd, request, arg) != -1)
			return 0;
		err = errno ? errno : EIO;
		if (err == EINTR) {
			interrupted++;
			continue;
		}
		if (err != EIO)
			return -err;
		if (++p->eio_tries > V4L2_EIO_RETRIES)
			return -EIO;
		pause_ms(V4L2_EIO_PAUSE_MS);
		if (arg && size <= sizeof(saved))
			memcpy(arg, saved, size); /* the failed call may have written to it */
	}
	return -EINTR;
}

static uint32_t format_fourcc(enum camera_pixel_format fmt)
{
	switch (fmt) {
	case CAMERA_FORMAT_YUYV:
		return V4L2_PIX_FMT_YUYV;
	case CAMERA_FORMAT_MJPG:
		return V4L2_PIX_FMT_MJPEG;
	case CAMERA_FORMAT_GREY:
		return V4L2_PIX_FMT_GREY;
	case CAMERA_FORMAT_RGB24:
		return V4L2_PIX_FMT_RGB24;
	case CAMERA_FORMAT_BAYER_RGGB8:
		return V4L2_PIX_FMT_SRGGB8;
	case CAMERA_FORMAT_BAYER_BGGR8:
		return V4L2_PIX_FMT_SBGGR8;
	case CAMERA_FORMAT_BAYER_GRBG8:
		return V4L2_PIX_FMT_SGRBG8;
	case CAMERA_FORMAT_BAYER_GBRG8:
		return V4L2_PIX_FMT_SGBRG8;
	}
	return 0;
}

static void fourcc_text(uint32_t fourcc, char text[5])
{
	for (int i = 0; i < 4; i++) {
		const char c = (char)((fourcc >> (8 * i)) & 0xff);

		text[i] = c >= 0x20 && c < 0x7f ? c : '?';
	}
	text[4] = '\0';
}

static uint64_t monotonic_ns(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

/* ---- open ------------------------------------------------------------------------------ */

static int open_device(struct camera *cam, struct v4l2_cam *p)
{
	int err;

	p->fd = p->sys->open(p->device, O_RDWR | O_NONBLOCK | O_CLOEXEC);
	if (p->fd >= 0)
		return 0;
	err = errno ? errno : EIO;
	p->fd = -1;
	switch (err) {
	case ENOENT:
		return cam_error(cam, -ENOENT, "%s: no such device (is the camera plugged in? "
				 "v4l2-ctl --list-devices lists them)", p->device);
	case EACCES:
		return cam_error(cam, -EACCES, "%s: permission denied (is the user in the "
				 "'video' group?)", p->device);
	case EBUSY:
		return cam_error(cam, -EBUSY, "%s: cannot open: device busy (another program is "
				 "using %s?)", p->device, p->device);
	default:
		return cam_error(cam, -err, "%s: cannot open: %s", p->device, strerror(err));
	}
}

static int query_caps(struct camera *cam, struct v4l2_cam *p)
{
	struct v4l2_capability cap;
	uint32_t caps;
	int ret;

	memset(&cap, 0, sizeof(cap));
	ret = xioctl(p, VIDIOC_QUERYCAP, &cap);
	if (ret == -EINVAL || ret == -ENOTTY)
		return cam_error(cam, -EINVAL, "%s is not a V4L2 device (VIDIOC_QUERYCAP "
				 "refused)", p->device);
	if (ret)
		return device_error(cam, p, "VIDIOC_QUERYCAP", -ret);
	caps = cap.capabilities & V4L2_CAP_DEVICE_CAPS ? cap.device_caps : cap.capabilities;
	if (!(caps & V4L2_CAP_VIDEO_CAPTURE)) {
		if (caps & V4L2_CAP_VIDEO_CAPTURE_MPLANE)
			return cam_error(cam, -EINVAL, "%s (%.32s) is a multi-planar capture "
					 "device, which the v4l2 driver does not support",
					 p->device, (const char *)cap.card);
		return cam_error(cam, -EINVAL, "%s (%.32s) is not a video capture device (a "
				 "metadata node? try the camera's other /dev/video* nodes)",
				 p->device, (const char *)cap.card);
	}
	if (!(caps & V4L2_CAP_STREAMING))
		return cam_error(cam, -EINVAL, "%s (%.32s) does not support streaming I/O",
				 p->device, (const char *)cap.card);
	return 0;
}

static int set_format(struct camera *cam, struct v4l2_cam *p, const struct camera_config *cfg)
{
	const uint32_t fourcc = format_fourcc(cfg->format);
	const char *name = pixel_convert_format_name(cfg->format);
	struct v4l2_format fmt;
	char got[5];
	size_t row;
	int ret;

	memset(&fmt, 0, sizeof(fmt));
	fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	fmt.fmt.pix.width = (uint32_t)cfg->width;
	fmt.fmt.pix.height = (uint32_t)cfg->height;
	fmt.fmt.pix.pixelformat = fourcc;
	fmt.fmt.pix.field = V4L2_FIELD_NONE;
	ret = xioctl(p, VIDIOC_S_FMT, &fmt);
	if (ret == -EINVAL)
		return cam_error(cam, -EINVAL, "%s: cannot set %s %dx%d (VIDIOC_S_FMT: %s; "
				 "v4l2-ctl -d %s --list-formats-ext lists what it offers)",
				 p->device, name, cfg->width, cfg->height, strerror(EINVAL),
				 p->device);
	if (ret)
		return device_error(cam, p, "VIDIOC_S_FMT", -ret);
	if (fmt.fmt.pix.pixelformat != fourcc) {
		fourcc_text(fmt.fmt.pix.pixelformat, got);
		return cam_error(cam, -EINVAL, "%s does not offer %s: the driver chose %s "
				 "(v4l2-ctl -d %s --list-formats-ext lists what it offers)",
				 p->device, name, got, p->device);
	}
	if (fmt.fmt.pix.width == 0 || fmt.fmt.pix.height == 0 ||
	    fmt.fmt.pix.width > IMAGE_MAX_SIZE || fmt.fmt.pix.height > IMAGE_MAX_SIZE)
		return cam_error(cam, -EINVAL, "%s: the driver chose an unusable size %ux%u",
				 p->device, fmt.fmt.pix.width, fmt.fmt.pix.height);

	cam->width = (int)fmt.fmt.pix.width;
	cam->height = (int)fmt.fmt.pix.height;
	cam->format = cfg->format;
	/* as the capture example: do not trust a driver's bytesperline below a row's size */
	row = pixel_convert_row_bytes(cfg->format, cam->width);
	p->bytesperline = fmt.fmt.pix.bytesperline < row ? row : fmt.fmt.pix.bytesperline;
	p->frame_bytes = pixel_convert_frame_bytes(cfg->format, cam->width, cam->height,
						   p->bytesperline);
	return 0;
}

static int request_buffers(struct camera *cam, struct v4l2_cam *p, int want)
{
	struct v4l2_requestbuffers req;
	int ret;

	memset(&req, 0, sizeof(req));
	req.count = want < 2 ? 2 : want > VIDEO_MAX_FRAME ? VIDEO_MAX_FRAME : (uint32_t)want;
	req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	req.memory = V4L2_MEMORY_MMAP;
	ret = xioctl(p, VIDIOC_REQBUFS, &req);
	if (ret == -EINVAL)
		return cam_error(cam, -EINVAL, "%s does not support memory-mapped streaming "
				 "(VIDIOC_REQBUFS refused V4L2_MEMORY_MMAP)", p->device);
	if (ret)
		return device_error(cam, p, "VIDIOC_REQBUFS", -ret);
	if (req.count < 2)
		return cam_error(cam, -ENOMEM, "%s: insufficient buffer memory (the driver gave "
				 "%u buffers, 2 are needed)", p->device, req.count);
	p->maps = calloc(req.count, sizeof(*p->maps));
	if (!p->maps)
		return cam_error(cam, -ENOMEM, "%s: out of memory for %u buffers", p->device,
				 req.count);
	p->buffer_count = req.count;
	return 0;
}

static int map_buffers(struct camera *cam, struct v4l2_cam *p)
{
	for (unsigned i = 0; i < p->buffer_count; i++) {
		struct v4l2_buffer buf;
		void *start;
		int ret;

		memset(&buf, 0, sizeof(buf));
		buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
		buf.memory = V4L2_MEMORY_MMAP;
		buf.index = i;
		ret = xioctl(p, VIDIOC_QUERYBUF, &buf);
		if (ret)
			return device_error(cam, p, "VIDIOC_QUERYBUF", -ret);
		if (buf.length < p->frame_bytes || buf.length == 0)
			return cam_error(cam, -EIO, "%s: buffer %u is %u bytes, a frame takes %zu",
					 p->device, i, buf.length, p->frame_bytes);
		start = p->sys->mmap(NULL, buf.length, PROT_READ | PROT_WRITE, MAP_SHARED, p->fd,
				     buf.m.offset);
		if (start == MAP_FAILED)
			return device_error(cam, p, "mmap", errno ? errno : ENOMEM);
		p->maps[i].start = start;
		p->maps[i].length = buf.length;
		p->map_count = i + 1;
	}
	return 0;
}

static void unmap_buffers(struct v4l2_cam *p)
{
	for (unsigned i = 0; i < p->map_count; i++)
		p->sys->munmap(p->maps[i].start, p->maps[i].length);
	p->map_count = 0;
}

static int v4l2_cam_open(struct camera *cam, const struct camera_config *cfg,
			 struct sim_world *world)
{
	struct v4l2_cam *p;
	int ret;

	(void)world;
	cam->priv = NULL;
	cam->error[0] = '\0';
	cam->exposure_us = cam->gain = 0.0;
	if (!cfg->device[0])
		return cam_error(cam, -EINVAL, "no V4L2 device given (device = /dev/videoN in "
				 "the [camera] section)");
	if (!format_fourcc(cfg->format))
		return cam_error(cam, -EINVAL, "%s: unknown pixel format %d", cfg->device,
				 (int)cfg->format);
	if (cfg->width <= 0 || cfg->height <= 0 || cfg->width > IMAGE_MAX_SIZE ||
	    cfg->height > IMAGE_MAX_SIZE)
		return cam_error(cam, -EINVAL, "%s: bad size %dx%d (1..%d each)", cfg->device,
				 cfg->width, cfg->height, IMAGE_MAX_SIZE);
	p = calloc(1, sizeof(*p));
	if (!p)
		return cam_error(cam, -ENOMEM, "%s: out of memory", cfg->device);
	p->sys = current_syscalls;
	p->fd = -1;
	snprintf(p->device, sizeof(p->device), "%s", cfg->device);

	ret = open_device(cam, p);
	if (ret)
		goto out_free_priv;
	ret = query_caps(cam, p);
	if (ret)
		goto out_close_fd;
	ret = set_format(cam, p, cfg);
	if (ret)
		goto out_close_fd;
	ret = request_buffers(cam, p, cfg->buffer_count);
	if (ret)
		goto out_close_fd;
	ret = map_buffers(cam, p);
	if (ret)
		goto out_unmap;
	cam->priv = p;
	return 0;

out_unmap:
	unmap_buffers(p);
	free(p->maps);
out_close_fd:
	p->sys->close(p->fd);
out_free_priv:
	free(p);
	return ret;
}

/* ---- exposure and gain ------------------------------------------------------------------ */

/* 1 when the control exists and can be set, 0 when it is missing, or a negative errno. */
static int query_control(struct camera *cam, struct v4l2_cam *p, uint32_t id,
			 struct v4l2_queryctrl *q)
{
	int ret;

	memset(q, 0, sizeof(*q));
	q->id = id;
	ret = xioctl(p, VIDIOC_QUERYCTRL, q);
	if (ret == -EINVAL || ret == -ENOTTY)
		return 0;
	if (ret)
		return device_error(cam, p, "VIDIOC_QUERYCTRL", -ret);
	if (q->flags & (V4L2_CTRL_FLAG_DISABLED | V4L2_CTRL_FLAG_READ_ONLY))
		return 0;
	return 1;
}

/* The control value nearest `want` that its range and step allow. */
static int32_t control_clamp(const struct v4l2_queryctrl *q, double want)
{
	const long long min = q->minimum, max = q->maximum < q->minimum ? q->minimum : q->maximum;
	const long long step = q->step > 0 ? q->step : 1;
	long long v;

	if (!(want >= (double)min)) /* also NaN */
		return (int32_t)min;
	if (want >= (double)max)
		want = (double)max;
	v = min + llround((want - (double)min) / (double)step) * step;
	while (v > max)
		v -= step;
	return (int32_t)(v < min ? min : v);
}

/* Set control `name` and read back what the driver applied into *applied. */
static int set_control(struct camera *cam, struct v4l2_cam *p, uint32_t id, const char *name,
		       int32_t value, int32_t *applied)
{
	struct v4l2_control ctrl = { .id = id, .value = value };
	int ret;

	ret = xioctl(p, VIDIOC_S_CTRL, &ctrl);
	if (ret == -ENODEV || ret == -ENXIO || ret == -EIO)
		return device_error(cam, p, "VIDIOC_S_CTRL", -ret);
	if (ret)
		return cam_error(cam, ret, "%s: cannot set %s to %d: %s", p->device, name,
				 (int)value, strerror(-ret));
	if (applied) {
		ctrl.value = value;
		if (xioctl(p, VIDIOC_G_CTRL, &ctrl) == 0)
			value = ctrl.value;
		*applied = value;
	}
	return 0;
}

/* Manual exposure: auto exposure off (manual, or shutter priority where that is all the
 * camera offers besides auto), then the exposure time in 100 us units. *exposure_us 0 when
 * the camera has no exposure control. */
static int apply_exposure(struct camera *cam, struct v4l2_cam *p, double want_us,
			  double *exposure_us)
{
	struct v4l2_queryctrl q;
	int32_t applied;
	int ret;

	*exposure_us = 0.0;
	ret = query_control(cam, p, V4L2_CID_EXPOSURE_ABSOLUTE, &q);
	if (ret <= 0)
		return ret;
	ret = query_control(cam, p, V4L2_CID_EXPOSURE_AUTO, &(struct v4l2_queryctrl){ 0 });
	if (ret < 0)
		return ret;
	if (ret) {
		ret = set_control(cam, p, V4L2_CID_EXPOSURE_AUTO, "auto exposure",
				  V4L2_EXPOSURE_MANUAL, NULL);
		if (ret == -EINVAL || ret == -ERANGE)
			ret = set_control(cam, p, V4L2_CID_EXPOSURE_AUTO, "auto exposure",
					  V4L2_EXPOSURE_SHUTTER_PRIORITY, NULL);
		if (ret)
			return ret;
	}
	ret = set_control(cam, p, V4L2_CID_EXPOSURE_ABSOLUTE, "exposure (100 us units)",
			  control_clamp(&q, want_us / 100.0), &applied);
	if (ret)
		return ret;
	*exposure_us = (double)applied * 100.0;
	return 1;
}

/* Manual gain through V4L2_CID_ANALOGUE_GAIN, else V4L2_CID_GAIN, with the control's default
 * as unity (camera_v4l2.h). *gain 0 when the camera has no gain control. */
static int apply_gain(struct camera *cam, struct v4l2_cam *p, double want, double *gain)
{
	struct v4l2_queryctrl q;
	const char *name = "analogue gain";
	uint32_t id = V4L2_CID_ANALOGUE_GAIN;
	double unity;
	int32_t applied;
	int ret;

	*gain = 0.0;
	ret = query_control(cam, p, id, &q);
	if (ret == 0) {
		id = V4L2_CID_GAIN;
		name = "gain";
		ret = query_control(cam, p, id, &q);
	}
	if (ret <= 0)
		return ret;
	ret = query_control(cam, p, V4L2_CID_AUTOGAIN, &(struct v4l2_queryctrl){ 0 });
	if (ret < 0)
		return ret;
	if (ret) {
		ret = set_control(cam, p, V4L2_CID_AUTOGAIN, "auto gain", 0, NULL);
		if (ret)
			return ret;
	}
	unity = q.default_value > 0 ? q.default_value : q.minimum > 0 ? q.minimum : 1;
	ret = set_control(cam, p, id, name, control_clamp(&q, want * unity), &applied);
	if (ret)
		return ret;
	*gain = (double)applied / unity;
	return 1;
}

static int v4l2_cam_set_exposure(struct camera *cam, double exposure_us, double gain)
{
	struct v4l2_cam *p = cam->priv;
	int have_exposure, have_gain;

	if (!p)
		return cam_error(cam, -EINVAL, "set_exposure on a camera that is not open");
	if (p->vanished)
		return cam_error(cam, -ENODEV, "%s: camera vanished", p->device);
	if (!(exposure_us > 0.0) || !(gain > 0.0) || !isfinite(exposure_us) || !isfinite(gain))
		return cam_error(cam, -EINVAL, "%s: exposure %g us and gain %g must be positive",
				 p->device, exposure_us, gain);
	have_exposure = apply_exposure(cam, p, exposure_us, &cam->exposure_us);
	if (have_exposure < 0)
		return have_exposure;
	have_gain = apply_gain(cam, p, gain, &cam->gain);
	if (have_gain < 0)
		return have_gain;
	if (!have_exposure || !have_gain)
		cam_error(cam, 0, "%s: no %s%s%s control; left to the camera (not fatal)",
			  p->device,
			  have_exposure ? "" : "manual exposure (V4L2_CID_EXPOSURE_ABSOLUTE)",
			  !have_exposure && !have_gain ? " or " : "",
			  have_gain ? "" : "gain (V4L2_CID_ANALOGUE_GAIN or V4L2_CID_GAIN)");
	else
		cam->error[0] = '\0';
	return 0;
}

/* ---- streaming ---------------------------------------------------------------------------- */

static int v4l2_cam_start(struct camera *cam)
{
	struct v4l2_cam *p = cam->priv;
	enum v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	int ret;

	if (!p)
		return cam_error(cam, -EINVAL, "start on a camera that is not open");
	if (p->vanished)
		return cam_error(cam, -ENODEV, "%s: camera vanished", p->device);
	if (p->streaming)
		return 0;
	for (unsigned i = 0; i < p->buffer_count; i++) {
		struct v4l2_buffer buf;

		memset(&buf, 0, sizeof(buf));
		buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
		buf.memory = V4L2_MEMORY_MMAP;
		buf.index = i;
		ret = xioctl(p, VIDIOC_QBUF, &buf);
		if (ret) {
			ret = device_error(cam, p, "VIDIOC_QBUF", -ret);
			goto out_dequeue;
		}
	}
	ret = xioctl(p, VIDIOC_STREAMON, &type);
	if (ret) {
		ret = device_error(cam, p, "VIDIOC_STREAMON", -ret);
		goto out_dequeue;
	}
	p->streaming = true;
	return 0;

out_dequeue:
	xioctl(p, VIDIOC_STREAMOFF, &type); /* takes back every queued buffer */
	return ret;
}

static int v4l2_cam_stop(struct camera *cam)
{
	struct v4l2_cam *p = cam->priv;
	enum v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	int ret;

	if (!p || !p->streaming)
		return 0;
	p->streaming = false;
	ret = xioctl(p, VIDIOC_STREAMOFF, &type);
	if (ret)
		return device_error(cam, p, "VIDIOC_STREAMOFF", -ret);
	return 0;
}

/* Wait up to the deadline for a filled buffer and dequeue it into *buf. EINTR from poll and
 * EAGAIN from DQBUF (a spurious wake-up) wait again for the time left, never past it. */
static int dequeue(struct camera *cam, struct v4l2_cam *p, struct v4l2_buffer *buf,
		   int timeout_ms)
{
	const uint64_t deadline = monotonic_ns() + (uint64_t)timeout_ms * 1000000u;

	for (;;) {
		struct pollfd pfd = { .fd = p->fd, .events = POLLIN };
		const uint64_t now = monotonic_ns();
		const int left_ms = now >= deadline ? 0 :
				    (int)((deadline - now + 999999u) / 1000000u);
		int ready, ret;

		ready = p->sys->poll(&pfd, 1, left_ms);
		if (ready < 0) {
			if (errno != EINTR)
				return device_error(cam, p, "poll", errno ? errno : EIO);
			if (monotonic_ns() >= deadline)
				break;
			continue;
		}
		if (ready == 0)
			break;
		/* ready, or POLLERR/POLLHUP: DQBUF says which */
		memset(buf, 0, sizeof(*buf));
		buf->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
		buf->memory = V4L2_MEMORY_MMAP;
		ret = xioctl(p, VIDIOC_DQBUF, buf);
		if (ret == 0)
			return 0;
		if (ret != -EAGAIN)
			return device_error(cam, p, "VIDIOC_DQBUF", -ret);
		if (monotonic_ns() >= deadline)
			break;
	}
	return cam_error(cam, -ETIMEDOUT, "%s: no frame in %d ms (a stalled stream: is the "
			 "camera still delivering?)", p->device, timeout_ms);
}

/* frame->rgb the negotiated size, allocated once and then reused */
static int frame_image(struct camera *cam, struct camera_frame *frame)
{
	struct image *rgb = &frame->rgb;
	int ret;

	if (rgb->pixels && rgb->width == cam->width && rgb->height == cam->height &&
	    rgb->channels == 3)
		return 0;
	image_free(rgb);
	ret = image_init(rgb, cam->width, cam->height, 3);
	if (ret)
		return cam_error(cam, ret, "out of memory for a %dx%d frame", cam->width,
				 cam->height);
	return 0;
}

static int v4l2_cam_grab(struct camera *cam, struct camera_frame *frame, int timeout_ms)
{
	struct v4l2_cam *p = cam->priv;
	struct v4l2_buffer buf;
	char why[HAL_ERROR_LEN];
	int ret, qret;

	if (!p)
		return cam_error(cam, -EINVAL, "grab on a camera that is not open");
	if (p->vanished)
		return cam_error(cam, -ENODEV, "%s: camera vanished", p->device);
	if (!p->streaming)
		return cam_error(cam, -EINVAL, "%s: grab before start", p->device);
	if (timeout_ms < 0)
		return cam_error(cam, -EINVAL, "%s: negative grab timeout %d ms", p->device,
				 timeout_ms);
	ret = frame_image(cam, frame);
	if (ret)
		return ret;
	ret = dequeue(cam, p, &buf, timeout_ms);
	if (ret)
		return ret;
	if (buf.index >= p->map_count) /* not one of ours: nothing to convert or requeue */
		return cam_error(cam, -EIO, "%s: the driver returned buffer %u of %u (a driver "
				 "bug?)", p->device, buf.index, p->map_count);

	const struct v4l2_map *map = &p->maps[buf.index];
	const size_t used = buf.bytesused > map->length ? map->length : buf.bytesused;

	if (buf.flags & V4L2_BUF_FLAG_ERROR) {
		ret = cam_error(cam, -EIO, "%s: frame %u is corrupt (the driver flagged an error; "
				"dropped)", p->device, buf.sequence);
	} else if (used == 0 || used < p->frame_bytes) {
		ret = cam_error(cam, -EIO, "%s: short frame %u: %zu of %zu bytes (dropped)",
				p->device, buf.sequence, used, p->frame_bytes);
	} else {
		ret = pixel_convert(cam->format, map->start, used, cam->width, cam->height,
				    p->bytesperline, &frame->rgb, why, sizeof(why));
		if (ret)
			cam_error(cam, ret, "%s: frame %u: %s (dropped)", p->device, buf.sequence,
				  why);
	}
	if (!ret) {
		frame->sequence = buf.sequence;
		if ((buf.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC)
			frame->timestamp_ns = (uint64_t)buf.timestamp.tv_sec * 1000000000u +
					      (uint64_t)buf.timestamp.tv_usec * 1000u;
		else
			frame->timestamp_ns = monotonic_ns();
	}

	qret = xioctl(p, VIDIOC_QBUF, &buf);
	if (qret)
		return device_error(cam, p, "VIDIOC_QBUF", -qret);
	return ret;
}

static void v4l2_cam_close(struct camera *cam)
{
	struct v4l2_cam *p = cam->priv;
	enum v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;

	if (!p)
		return;
	if (p->streaming)
		xioctl(p, VIDIOC_STREAMOFF, &type); /* a vanished device may refuse; go on */
	unmap_buffers(p);
	free(p->maps);
	if (p->fd >= 0)
		p->sys->close(p->fd);
	free(p);
	cam->priv = NULL;
}

const struct camera_ops camera_v4l2_ops = {
	.name = "v4l2",
	.open = v4l2_cam_open,
	.set_exposure = v4l2_cam_set_exposure,
	.start = v4l2_cam_start,
	.grab = v4l2_cam_grab,
	.stop = v4l2_cam_stop,
	.close = v4l2_cam_close,
};
