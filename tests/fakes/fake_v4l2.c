/* A fake V4L2 capture device (see fake_v4l2.h). */
#include "fake_v4l2.h"

#include <errno.h>
#include <poll.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

#include <linux/videodev2.h>

#include "colour.h"
#include "image.h"

#define FAKE_FD 1000
#define FAKE_OFFSET_STRIDE 0x100000u /* buffer i is mapped at offset i * this */

struct fake_v4l2 fake_v4l2;

static void free_buffers(void)
{
	for (unsigned i = 0; i < FAKE_V4L2_MAX_BUFFERS; i++) {
		free(fake_v4l2.buf[i].mem);
		memset(&fake_v4l2.buf[i], 0, sizeof(fake_v4l2.buf[i]));
	}
	fake_v4l2.buffer_count = 0;
	fake_v4l2.queue_len = 0;
}

static void free_all(void)
{
	free_buffers();
	free(fake_v4l2.jpeg);
	fake_v4l2.jpeg = NULL;
	fake_v4l2.jpeg_len = 0;
}

void fake_v4l2_install(void)
{
	struct fake_v4l2_config *c = &fake_v4l2.cfg;

	free_all();
	memset(&fake_v4l2, 0, sizeof(fake_v4l2));
	c->caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
	c->max_buffers = 4;
	c->exposure_auto_menu = 1u << V4L2_EXPOSURE_MANUAL | 1u << V4L2_EXPOSURE_APERTURE_PRIORITY;
	c->ctrl[FAKE_CTRL_EXPOSURE_AUTO] = (struct fake_v4l2_control){
		true, 0, 3, 1, V4L2_EXPOSURE_APERTURE_PRIORITY, V4L2_EXPOSURE_APERTURE_PRIORITY,
		0 };
	c->ctrl[FAKE_CTRL_EXPOSURE_ABSOLUTE] = (struct fake_v4l2_control){
		true, 1, 10000, 1, 100, 100, 0 };
	c->ctrl[FAKE_CTRL_GAIN] = (struct fake_v4l2_control){ true, 0, 255, 1, 32, 32, 0 };
	c->ctrl[FAKE_CTRL_ANALOGUE_GAIN] = (struct fake_v4l2_control){
		true, 16, 1600, 4, 100, 100, 0 };
	c->ctrl[FAKE_CTRL_AUTOGAIN] = (struct fake_v4l2_control){ true, 0, 1, 1, 1, 1, 0 };
	camera_v4l2_set_syscalls(&fake_v4l2_syscalls);
}

void fake_v4l2_uninstall(void)
{
	free_all();
	camera_v4l2_set_syscalls(NULL);
}

int fake_v4l2_live_maps(void)
{
	return fake_v4l2.mmaps - fake_v4l2.munmaps;
}

void fake_v4l2_pattern(int x, int y, uint32_t sequence, uint8_t rgb[3])
{
	const unsigned bx = (unsigned)x / FAKE_V4L2_BLOCK, by = (unsigned)y / FAKE_V4L2_BLOCK;

	rgb[0] = (uint8_t)(20 + (bx * 53 + by * 11 + sequence * 7) % 216);
	rgb[1] = (uint8_t)(30 + (bx * 17 + by * 61 + sequence * 3) % 200);
	rgb[2] = (uint8_t)(10 + (bx * 29 + by * 37 + sequence * 5) % 236);
}

static uint8_t grey_of(const uint8_t rgb[3])
{
	return (uint8_t)((rgb[0] * 77 + rgb[1] * 150 + rgb[2] * 29 + 128) >> 8);
}

void fake_v4l2_expected(uint32_t fourcc, int x, int y, uint32_t sequence, float rgb[3])
{
	uint8_t p[3];

	fake_v4l2_pattern(x, y, fourcc == V4L2_PIX_FMT_MJPEG ? 0 : sequence, p);
	if (fourcc == V4L2_PIX_FMT_GREY)
		p[0] = p[1] = p[2] = grey_of(p);
	for (int c = 0; c < 3; c++)
		rgb[c] = (float)p[c] / 255.0f;
}

static bool known_fourcc(uint32_t f)
{
	return f == V4L2_PIX_FMT_YUYV || f == V4L2_PIX_FMT_MJPEG || f == V4L2_PIX_FMT_GREY ||
	       f == V4L2_PIX_FMT_RGB24 || f == V4L2_PIX_FMT_SRGGB8 || f == V4L2_PIX_FMT_SBGGR8 ||
	       f == V4L2_PIX_FMT_SGRBG8 || f == V4L2_PIX_FMT_SGBRG8;
}

static uint32_t bytes_per_pixel(uint32_t f)
{
	return f == V4L2_PIX_FMT_YUYV ? 2 : f == V4L2_PIX_FMT_RGB24 ? 3 : 1;
}

/* the CFA colour (0 R, 1 G, 2 B) at (x, y) */
static int cfa_colour(uint32_t f, int x, int y)
{
	static const int rggb[4] = { 0, 1, 1, 2 }, bggr[4] = { 2, 1, 1, 0 };
	static const int grbg[4] = { 1, 0, 2, 1 }, gbrg[4] = { 1, 2, 0, 1 };
	const int *cfa = f == V4L2_PIX_FMT_SRGGB8 ? rggb : f == V4L2_PIX_FMT_SBGGR8 ? bggr :
			 f == V4L2_PIX_FMT_SGRBG8 ? grbg : gbrg;

	return cfa[(y & 1) * 2 + (x & 1)];
}

static uint8_t clamp_u8(double v)
{
	return v <= 0.0 ? 0 : v >= 255.0 ? 255 : (uint8_t)(v + 0.5);
}

/* The MJPG frame: the sequence-0 pattern as a JPEG, through core/image (a temporary file). */
static int encode_jpeg(void)
{
	char path[] = "/tmp/fake-v4l2-XXXXXX.jpg";
	struct image img;
	char err[256];
	FILE *f;
	long len;
	int fd, ret;

	free(fake_v4l2.jpeg);
	fake_v4l2.jpeg = NULL;
	fake_v4l2.jpeg_len = 0;
	if (image_init(&img, (int)fake_v4l2.width, (int)fake_v4l2.height, 3))
		return -ENOMEM;
	for (int y = 0; y < img.height; y++) {
		for (int x = 0; x < img.width; x++) {
			uint8_t p[3];

			fake_v4l2_pattern(x, y, 0, p);
			for (int c = 0; c < 3; c++) /* image_write_8bit sRGB-encodes it back */
				image_at(&img, x, y)[c] = (float)colour_srgb_decode(p[c] / 255.0);
		}
	}
	fd = mkstemps(path, 4);
	if (fd < 0) {
		image_free(&img);
		return -errno;
	}
	close(fd);
	ret = image_write_8bit(&img, path, err, sizeof(err));
	image_free(&img);
	if (ret) {
		fprintf(stderr, "fake_v4l2: %s\n", err);
		unlink(path);
		return ret;
	}
	f = fopen(path, "rb");
	unlink(path);
	if (!f)
		return -errno;
	fseek(f, 0, SEEK_END);
	len = ftell(f);
	rewind(f);
	fake_v4l2.jpeg = malloc(len > 0 ? (size_t)len : 1);
	if (!fake_v4l2.jpeg || len <= 0 ||
	    fread(fake_v4l2.jpeg, 1, (size_t)len, f) != (size_t)len) {
		fclose(f);
		return -EIO;
	}
	fclose(f);
	fake_v4l2.jpeg_len = (size_t)len;
	return 0;
}

/* Frame `seq` into buffer memory in the negotiated format; returns bytesused. */
static size_t render(unsigned char *mem, uint32_t seq)
{
	const struct fake_v4l2 *d = &fake_v4l2;
	const uint32_t f = d->fourcc;

	if (f == V4L2_PIX_FMT_MJPEG) {
		memcpy(mem, d->jpeg, d->jpeg_len);
		return d->jpeg_len;
	}
	memset(mem, 0xee, d->sizeimage); /* poison: padding must never be read as pixels */
	for (uint32_t y = 0; y < d->height; y++) {
		unsigned char *row = mem + (size_t)y * d->bytesperline;

		for (uint32_t x = 0; x < d->width; x++) {
			uint8_t p[3];

			fake_v4l2_pattern((int)x, (int)y, seq, p);
			switch (f) {
			case V4L2_PIX_FMT_YUYV: {
				/* BT.601 limited range, chroma of the pair's first pixel */
				const double ey =
					(0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]) / 255;

				row[2 * x] = clamp_u8(16 + 219 * ey);
				if (x & 1)
					break;
				row[2 * x + 1] = clamp_u8(128 + 224 * (p[2] / 255.0 - ey) / 1.772);
				row[2 * x + 3] = clamp_u8(128 + 224 * (p[0] / 255.0 - ey) / 1.402);
				break;
			}
			case V4L2_PIX_FMT_GREY:
				row[x] = grey_of(p);
				break;
			case V4L2_PIX_FMT_RGB24:
				memcpy(row + 3 * x, p, 3);
				break;
			default:
				row[x] = p[cfa_colour(f, (int)x, (int)y)];
				break;
			}
		}
	}
	return d->sizeimage;
}

static struct fake_v4l2_control *control(uint32_t id, int *type)
{
	struct fake_v4l2_control *c = fake_v4l2.cfg.ctrl;
	int t = V4L2_CTRL_TYPE_INTEGER;
	struct fake_v4l2_control *ctrl;

	switch (id) {
	case V4L2_CID_EXPOSURE_AUTO:
		ctrl = &c[FAKE_CTRL_EXPOSURE_AUTO];
		t = V4L2_CTRL_TYPE_MENU;
		break;
	case V4L2_CID_EXPOSURE_ABSOLUTE:
		ctrl = &c[FAKE_CTRL_EXPOSURE_ABSOLUTE];
		break;
	case V4L2_CID_GAIN:
		ctrl = &c[FAKE_CTRL_GAIN];
		break;
	case V4L2_CID_ANALOGUE_GAIN:
		ctrl = &c[FAKE_CTRL_ANALOGUE_GAIN];
		break;
	case V4L2_CID_AUTOGAIN:
		ctrl = &c[FAKE_CTRL_AUTOGAIN];
		t = V4L2_CTRL_TYPE_BOOLEAN;
		break;
	default:
		return NULL;
	}
	if (type)
		*type = t;
	return ctrl->present ? ctrl : NULL;
}

static int fail(int err)
{
	errno = err;
	return -1;
}

static int do_s_fmt(struct v4l2_format *fmt)
{
	struct fake_v4l2 *d = &fake_v4l2;
	struct v4l2_pix_format *pix = &fmt->fmt.pix;
	uint32_t row;

	if (d->cfg.busy_s_fmt || d->buffer_count)
		return fail(EBUSY);
	if (fmt->type != V4L2_BUF_TYPE_VIDEO_CAPTURE)
		return fail(EINVAL);
	if (d->cfg.only_fourcc && pix->pixelformat != d->cfg.only_fourcc)
		pix->pixelformat = d->cfg.only_fourcc;
	if (!known_fourcc(pix->pixelformat))
		pix->pixelformat = V4L2_PIX_FMT_YUYV;
	if (d->cfg.force_width)
		pix->width = (uint32_t)d->cfg.force_width;
	if (d->cfg.force_height)
		pix->height = (uint32_t)d->cfg.force_height;
	pix->width = pix->width < 2 ? 2 : pix->width > 4096 ? 4096 : pix->width & ~1u;
	pix->height = pix->height < 2 ? 2 : pix->height > 4096 ? 4096 : pix->height;
	pix->field = V4L2_FIELD_NONE;
	pix->colorspace = V4L2_COLORSPACE_SRGB;
	if (pix->pixelformat == V4L2_PIX_FMT_MJPEG) {
		pix->bytesperline = 0;
		pix->sizeimage = pix->width * pix->height * 3 + 4096;
	} else {
		row = pix->width * bytes_per_pixel(pix->pixelformat);
		pix->bytesperline = row + d->cfg.pad;
		pix->sizeimage = pix->bytesperline * pix->height;
	}
	d->fourcc = pix->pixelformat;
	d->width = pix->width;
	d->height = pix->height;
	d->bytesperline = pix->bytesperline;
	d->sizeimage = pix->sizeimage;
	if (d->fourcc == V4L2_PIX_FMT_MJPEG && encode_jpeg())
		return fail(EIO);
	return 0;
}

static int do_reqbufs(struct v4l2_requestbuffers *req)
{
	struct fake_v4l2 *d = &fake_v4l2;
	unsigned count;

	d->reqbufs_count_asked = (int)req->count;
	if (d->cfg.busy_reqbufs || d->streaming)
		return fail(EBUSY);
	if (req->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || req->memory != V4L2_MEMORY_MMAP ||
	    !d->sizeimage)
		return fail(EINVAL);
	for (unsigned i = 0; i < d->buffer_count; i++)
		if (d->buf[i].maps)
			return fail(EBUSY);
	free_buffers();
	count = req->count > d->cfg.max_buffers ? d->cfg.max_buffers : req->count;
	if (count > FAKE_V4L2_MAX_BUFFERS)
		count = FAKE_V4L2_MAX_BUFFERS;
	for (unsigned i = 0; i < count; i++) {
		d->buf[i].mem = calloc(1, d->sizeimage);
		if (!d->buf[i].mem) {
			free_buffers();
			return fail(ENOMEM);
		}
		d->buf[i].length = d->sizeimage;
	}
	d->buffer_count = count;
	req->count = count;
	return 0;
}

static int check_buffer(const struct v4l2_buffer *b)
{
	if (b->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || b->memory != V4L2_MEMORY_MMAP ||
	    b->index >= fake_v4l2.buffer_count)
		return -1;
	return 0;
}

static void describe_buffer(unsigned i, struct v4l2_buffer *b)
{
	b->index = i;
	b->length = (uint32_t)fake_v4l2.buf[i].length;
	b->m.offset = i * FAKE_OFFSET_STRIDE;
	b->flags = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
	if (fake_v4l2.buf[i].maps)
		b->flags |= V4L2_BUF_FLAG_MAPPED;
	if (fake_v4l2.buf[i].queued)
		b->flags |= V4L2_BUF_FLAG_QUEUED;
}

static int do_dqbuf(struct v4l2_buffer *b)
{
	struct fake_v4l2 *d = &fake_v4l2;
	struct timespec ts;
	unsigned i;

	if (b->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || b->memory != V4L2_MEMORY_MMAP ||
	    !d->streaming)
		return fail(EINVAL);
	if (d->cfg.eagain_storm || !d->queue_len)
		return fail(EAGAIN);
	if (d->cfg.vanish_after && d->sequence >= (uint32_t)d->cfg.vanish_after) {
		d->vanished = true;
		return fail(ENODEV);
	}
	i = d->queue[0];
	memmove(d->queue, d->queue + 1, --d->queue_len * sizeof(d->queue[0]));
	d->buf[i].queued = false;
	memset(b, 0, sizeof(*b));
	b->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
	b->memory = V4L2_MEMORY_MMAP;
	describe_buffer(i, b);
	b->flags |= V4L2_BUF_FLAG_DONE;
	b->field = V4L2_FIELD_NONE;
	b->bytesused = (uint32_t)render(d->buf[i].mem, d->sequence);
	if (d->cfg.short_frames > 0) {
		d->cfg.short_frames--;
		b->bytesused /= 2;
	}
	if (d->cfg.error_frames > 0) {
		d->cfg.error_frames--;
		b->flags |= V4L2_BUF_FLAG_ERROR;
	}
	b->sequence = d->sequence++;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	b->timestamp.tv_sec = ts.tv_sec;
	b->timestamp.tv_usec = ts.tv_nsec / 1000;
	return 0;
}

static int do_ctrl(unsigned long request, void *arg)
{
	int type;

	if (request == VIDIOC_QUERYCTRL) {
		struct v4l2_queryctrl *q = arg;
		const struct fake_v4l2_control *c = control(q->id, &type);

		if (!c)
			return fail(EINVAL);
		memset(q->name, 0, sizeof(q->name));
		snprintf((char *)q->name, sizeof(q->name), "control %#x", q->id);
		q->type = (uint32_t)type;
		q->minimum = c->minimum;
		q->maximum = c->maximum;
		q->step = (uint32_t)c->step;
		q->default_value = c->default_value;
		q->flags = 0;
		return 0;
	}

	struct v4l2_control *ctrl = arg;
	struct fake_v4l2_control *c = control(ctrl->id, &type);
	const struct fake_v4l2_control *ae = control(V4L2_CID_EXPOSURE_AUTO, NULL);
	const struct fake_v4l2_control *ag = control(V4L2_CID_AUTOGAIN, NULL);

	if (!c)
		return fail(EINVAL);
	if (request == VIDIOC_G_CTRL) {
		ctrl->value = c->value;
		return 0;
	}
	if (type == V4L2_CTRL_TYPE_MENU) {
		if (ctrl->value < 0 || ctrl->value > 31 ||
		    !(fake_v4l2.cfg.exposure_auto_menu & 1u << ctrl->value))
			return fail(EINVAL);
	} else if (ctrl->value < c->minimum || ctrl->value > c->maximum ||
		   (ctrl->value - c->minimum) % (c->step ? c->step : 1)) {
		return fail(ERANGE);
	}
	/* as UVC: the manual value cannot be set while the automatic control owns it */
	if (ctrl->id == V4L2_CID_EXPOSURE_ABSOLUTE && ae &&
	    (ae->value == V4L2_EXPOSURE_AUTO || ae->value == V4L2_EXPOSURE_APERTURE_PRIORITY))
		return fail(EACCES);
	if ((ctrl->id == V4L2_CID_GAIN || ctrl->id == V4L2_CID_ANALOGUE_GAIN) && ag && ag->value)
		return fail(EACCES);
	c->value = ctrl->value;
	c->sets++;
	return 0;
}

static int fake_open(const char *file, int oflag, ...)
{
	(void)file;
	(void)oflag;
	if (fake_v4l2.cfg.busy_open)
		return fail(EBUSY);
	if (fake_v4l2.is_open)
		return fail(EBUSY);
	fake_v4l2.is_open = true;
	fake_v4l2.opens++;
	return FAKE_FD;
}

static int fake_close(int fd)
{
	if (fd != FAKE_FD || !fake_v4l2.is_open)
		return fail(EBADF);
	fake_v4l2.is_open = false;
	fake_v4l2.streaming = false;
	fake_v4l2.queue_len = 0;
	for (unsigned i = 0; i < fake_v4l2.buffer_count; i++)
		fake_v4l2.buf[i].queued = false;
	fake_v4l2.closes++;
	return 0;
}

static int fake_ioctl(int fd, unsigned long request, ...)
{
	struct fake_v4l2 *d = &fake_v4l2;
	va_list ap;
	void *arg;

	va_start(ap, request);
	arg = va_arg(ap, void *);
	va_end(ap);
	if (fd != FAKE_FD || !d->is_open)
		return fail(EBADF);
	if (d->vanished)
		return fail(ENODEV);
	if (d->cfg.eio_count > 0 && (!d->cfg.eio_request || d->cfg.eio_request == request)) {
		d->cfg.eio_count--;
		d->eios++;
		if (request == VIDIOC_DQBUF)
			d->dqbufs++;
		memset(arg, 0xa5, _IOC_SIZE(request)); /* what a failed call leaves is undefined */
		return fail(EIO);
	}

	switch (request) {
	case VIDIOC_QUERYCAP: {
		struct v4l2_capability *cap = arg;

		memset(cap, 0, sizeof(*cap));
		snprintf((char *)cap->driver, sizeof(cap->driver), "fake");
		snprintf((char *)cap->card, sizeof(cap->card), "Fake camera");
		snprintf((char *)cap->bus_info, sizeof(cap->bus_info), "platform:fake");
		cap->capabilities = d->cfg.caps | V4L2_CAP_DEVICE_CAPS;
		cap->device_caps = d->cfg.caps;
		return 0;
	}
	case VIDIOC_S_FMT:
		return do_s_fmt(arg);
	case VIDIOC_G_FMT: {
		struct v4l2_format *fmt = arg;

		if (fmt->type != V4L2_BUF_TYPE_VIDEO_CAPTURE)
			return fail(EINVAL);
		fmt->fmt.pix.width = d->width;
		fmt->fmt.pix.height = d->height;
		fmt->fmt.pix.pixelformat = d->fourcc;
		fmt->fmt.pix.bytesperline = d->bytesperline;
		fmt->fmt.pix.sizeimage = d->sizeimage;
		fmt->fmt.pix.field = V4L2_FIELD_NONE;
		return 0;
	}
	case VIDIOC_REQBUFS:
		return do_reqbufs(arg);
	case VIDIOC_QUERYBUF: {
		struct v4l2_buffer *b = arg;

		if (check_buffer(b))
			return fail(EINVAL);
		describe_buffer(b->index, b);
		return 0;
	}
	case VIDIOC_QBUF: {
		struct v4l2_buffer *b = arg;

		d->qbufs++;
		if (check_buffer(b) || d->buf[b->index].queued)
			return fail(EINVAL);
		d->buf[b->index].queued = true;
		d->queue[d->queue_len++] = b->index;
		return 0;
	}
	case VIDIOC_DQBUF:
		d->dqbufs++;
		return do_dqbuf(arg);
	case VIDIOC_STREAMON:
		if (*(int *)arg != V4L2_BUF_TYPE_VIDEO_CAPTURE || !d->buffer_count)
			return fail(EINVAL);
		d->streaming = true;
		d->streamons++;
		return 0;
	case VIDIOC_STREAMOFF:
		if (*(int *)arg != V4L2_BUF_TYPE_VIDEO_CAPTURE)
			return fail(EINVAL);
		d->streaming = false;
		d->queue_len = 0;
		for (unsigned i = 0; i < d->buffer_count; i++)
			d->buf[i].queued = false;
		d->streamoffs++;
		return 0;
	case VIDIOC_QUERYCTRL:
	case VIDIOC_G_CTRL:
	case VIDIOC_S_CTRL:
		return do_ctrl(request, arg);
	default:
		return fail(ENOTTY);
	}
}

static void *fake_mmap(void *start, size_t length, int prot, int flags, int fd, int64_t offset)
{
	struct fake_v4l2 *d = &fake_v4l2;
	const uint64_t i = (uint64_t)offset / FAKE_OFFSET_STRIDE;

	(void)start;
	(void)prot;
	if (fd != FAKE_FD || !d->is_open || !(flags & MAP_SHARED)) {
		errno = EBADF;
		return MAP_FAILED;
	}
	if (d->vanished) {
		errno = ENODEV;
		return MAP_FAILED;
	}
	if (offset < 0 || (uint64_t)offset % FAKE_OFFSET_STRIDE || i >= d->buffer_count ||
	    length != d->buf[i].length) {
		errno = EINVAL;
		return MAP_FAILED;
	}
	if (d->cfg.fail_mmap && i == d->buffer_count - 1) {
		errno = ENOMEM;
		return MAP_FAILED;
	}
	d->buf[i].maps++;
	d->mmaps++;
	return d->buf[i].mem;
}

static int fake_munmap(void *start, size_t length)
{
	for (unsigned i = 0; i < fake_v4l2.buffer_count; i++) {
		struct fake_v4l2_buffer *b = &fake_v4l2.buf[i];

		if (b->mem == start && b->maps > 0 && b->length == length) {
			b->maps--;
			fake_v4l2.munmaps++;
			return 0;
		}
	}
	return fail(EINVAL);
}

static int fake_poll(struct pollfd *fds, nfds_t nfds, int timeout)
{
	struct fake_v4l2 *d = &fake_v4l2;

	d->polls++;
	if (nfds != 1 || fds[0].fd != FAKE_FD || !d->is_open)
		return fail(EINVAL);
	fds[0].revents = 0;
	if (d->cfg.poll_eintr > 0) {
		d->cfg.poll_eintr--;
		return fail(EINTR);
	}
	if (d->vanished || !d->streaming) {
		fds[0].revents = POLLERR | (d->vanished ? POLLHUP : 0);
		return 1;
	}
	if (d->cfg.eagain_storm || (!d->cfg.stalled && d->queue_len)) {
		fds[0].revents = POLLIN | POLLRDNORM;
		return 1;
	}
	poll(NULL, 0, timeout < 0 ? 0 : timeout); /* a stalled stream: sleep out the timeout */
	return 0;
}

const struct v4l2_syscalls fake_v4l2_syscalls = {
	.open = fake_open,
	.close = fake_close,
	.ioctl = fake_ioctl,
	.mmap = fake_mmap,
	.munmap = fake_munmap,
	.poll = fake_poll,
};
