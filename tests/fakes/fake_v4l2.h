/* A fake V4L2 capture device behind the V4L2 backend's syscall table (hal/camera_v4l2.h).
 * One device at a time, whatever path it is opened by. Buffers are malloc'd memory handed out
 * by the fake mmap; frames are a test pattern (fake_v4l2_pattern) encoded in the negotiated
 * format, with the padding bytes of each row poisoned. Tests set fake_v4l2.cfg, call
 * fake_v4l2_install, and read the counters afterwards. */
#ifndef PEARLRIG_FAKE_V4L2_H
#define PEARLRIG_FAKE_V4L2_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "camera_v4l2.h"

#define FAKE_V4L2_MAX_BUFFERS 8
#define FAKE_V4L2_BLOCK 16 /* the pattern is flat over FAKE_V4L2_BLOCK-pixel squares */

struct fake_v4l2_control {
	bool present;
	int32_t minimum, maximum, step, default_value, value;
	int sets; /* S_CTRL calls that succeeded */
};

enum fake_v4l2_ctrl {
	FAKE_CTRL_EXPOSURE_AUTO, /* a menu: bit n of exposure_auto_menu says value n is offered */
	FAKE_CTRL_EXPOSURE_ABSOLUTE,
	FAKE_CTRL_GAIN,
	FAKE_CTRL_ANALOGUE_GAIN,
	FAKE_CTRL_AUTOGAIN,
	FAKE_CTRL_COUNT,
};

struct fake_v4l2_config {
	uint32_t caps;             /* device_caps (default capture + streaming) */
	uint32_t only_fourcc;      /* nonzero: the one format the driver offers */
	int force_width, force_height; /* nonzero: the size the driver chooses whatever is asked */
	uint32_t pad;              /* bytes of padding at the end of each row */
	unsigned max_buffers;      /* REQBUFS gives at most this many (default 4) */
	/* misbehaviours */
	int short_frames;          /* the next N frames have bytesused = sizeimage / 2 */
	int error_frames;          /* the next N frames carry V4L2_BUF_FLAG_ERROR */
	bool eagain_storm;         /* poll says ready, DQBUF always fails with EAGAIN */
	bool stalled;              /* poll is never ready (it sleeps out its timeout) */
	int poll_eintr;            /* the next N polls fail with EINTR */
	bool busy_open, busy_s_fmt, busy_reqbufs; /* EBUSY there */
	int vanish_after;          /* after N frames every call fails with ENODEV (0 = never) */
	int eio_count;             /* the next N ioctls (of eio_request, 0 = any) fail with EIO,
				    * a transient error: they do nothing else */
	unsigned long eio_request;
	bool fail_mmap;            /* mmap of the last buffer fails (ENOMEM) */
	uint32_t exposure_auto_menu; /* offered V4L2_EXPOSURE_* values as bits */
	struct fake_v4l2_control ctrl[FAKE_CTRL_COUNT];
};

struct fake_v4l2_buffer {
	unsigned char *mem;
	size_t length;
	bool queued;
	int maps;                  /* live mappings */
};

struct fake_v4l2 {
	struct fake_v4l2_config cfg;
	/* device state */
	bool is_open, streaming, vanished;
	uint32_t fourcc, width, height, bytesperline, sizeimage;
	unsigned buffer_count;
	struct fake_v4l2_buffer buf[FAKE_V4L2_MAX_BUFFERS];
	unsigned queue[FAKE_V4L2_MAX_BUFFERS], queue_len; /* FIFO of queued buffer indices */
	uint32_t sequence;         /* frames delivered */
	unsigned char *jpeg;       /* the MJPG frame, encoded once per S_FMT */
	size_t jpeg_len;
	/* counters */
	int opens, closes, mmaps, munmaps, streamons, streamoffs, dqbufs, qbufs, polls;
	int eios;                  /* ioctls failed with EIO (eio_count) */
	int reqbufs_count_asked;
};

extern struct fake_v4l2 fake_v4l2;
extern const struct v4l2_syscalls fake_v4l2_syscalls;

/* Free everything, reset the device and its counters to defaults (all eight formats, no
 * padding, 4 buffers, every control present with exposure 1..10000 step 1 default 100,
 * gain 0..255 step 1 default 32, analogue gain 16..1600 step 4 default 100), and point the
 * backend at the fake. */
void fake_v4l2_install(void);
/* Free the fake's memory and restore libv4l2 in the backend. */
void fake_v4l2_uninstall(void);
/* Live mappings (mmaps - munmaps) and queued buffers. */
int fake_v4l2_live_maps(void);

/* The pattern's colour at (x, y) in frame `sequence`, 8-bit RGB: flat over
 * FAKE_V4L2_BLOCK-pixel squares. */
void fake_v4l2_pattern(int x, int y, uint32_t sequence, uint8_t rgb[3]);
/* What the fake encodes the pattern as in `fourcc` (V4L2_PIX_FMT_*), as RGB in [0, 1]: the
 * pattern itself, or its grey level for GREY, or for a Bayer format the pattern's values
 * (the demosaic is exact where the 3x3 neighbourhood is one colour). MJPG frames do not depend
 * on the sequence (sequence 0's pattern). */
void fake_v4l2_expected(uint32_t fourcc, int x, int y, uint32_t sequence, float rgb[3]);

#endif
