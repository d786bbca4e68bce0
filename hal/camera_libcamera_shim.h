/* The C face of the libcamera shim (hal/camera_libcamera_shim.cpp): an opaque handle and plain C
 * types only, so hal/camera_libcamera.c never sees C++. Every function catches everything on
 * the C++ side; failures return a negative errno and write a message into err.
 *
 * Threading: one thread drives a handle (open, set_controls, start, dequeue/requeue, stop,
 * close); libcamera's own thread only pushes completed requests into the handle's bounded
 * queue. Compile-tested only on the development machine (no camera there). */
#ifndef PEARLRIG_CAMERA_LIBCAMERA_SHIM_H
#define PEARLRIG_CAMERA_LIBCAMERA_SHIM_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Packed formats the C side converts. Names are libcamera's (DRM fourccs), whose byte order
 * in memory is the reverse of the name: RGB888 is B, G, R; XRGB8888 is B, G, R, X. */
enum lcam_format {
	LCAM_FORMAT_RGB888,   /* bytes B G R */
	LCAM_FORMAT_BGR888,   /* bytes R G B */
	LCAM_FORMAT_XRGB8888, /* bytes B G R X */
	LCAM_FORMAT_XBGR8888, /* bytes R G B X */
	LCAM_FORMAT_YUYV,     /* bytes Y0 U Y1 V */
};

/* Y'CbCr matrix and range of a YUYV stream (from the stream's colour space). */
enum lcam_ycbcr {
	LCAM_YCBCR_REC601,
	LCAM_YCBCR_REC709,
	LCAM_YCBCR_REC2020,
};

struct lcam_params {
	const char *camera_id; /* "" or NULL = the first camera */
	int width, height;     /* requested */
	int buffer_count;      /* requests and buffers, >= 1 */
	int prefer_yuyv;       /* try YUYV before the RGB formats */
};

/* What the camera agreed to. */
struct lcam_stream_info {
	int width, height;
	unsigned int stride;   /* bytes per row */
	enum lcam_format format;
	enum lcam_ycbcr ycbcr;
	int full_range;        /* YUYV: 1 for full-range, 0 for limited (16..235) */
	int buffer_count;      /* requests actually allocated */
	char format_name[16];  /* libcamera's name, e.g. "RGB888" */
	char camera_id[128];
};

/* A completed request's frame, valid until lcam_requeue. */
struct lcam_frame {
	const uint8_t *data;
	size_t bytesused;
	uint32_t sequence;
	uint64_t timestamp_ns; /* CLOCK_MONOTONIC (the sensor's, as libcamera reports it) */
	void *request;         /* the shim's; hand back to lcam_requeue */
};

struct lcam;

/* Start (or share) the process's CameraManager, find the camera, acquire and configure it,
 * allocate and map buffer_count buffers and create one request per buffer. Returns 0,
 * -ENODEV (no such camera: the message lists the ones present), -EBUSY (in use), -EINVAL
 * (no convertible format or size), -ENOMEM, -EIO. On failure *out is NULL. */
int lcam_open(struct lcam **out, const struct lcam_params *p, struct lcam_stream_info *info,
	      char *err, size_t err_len);

/* Manual exposure (µs) and analogue gain, clamped to the ranges the camera reports, set on
 * every request from now on (with AeEnable false where the camera has it). The values
 * applied are returned. -EOPNOTSUPP when the camera has no ExposureTime control; a camera
 * with no AnalogueGain runs at unity (*applied_gain = 1). */
int lcam_set_controls(struct lcam *h, double exposure_us, double gain,
		      double *applied_exposure_us, double *applied_gain, char *err, size_t err_len);

/* Start streaming and queue every request. */
int lcam_start(struct lcam *h, char *err, size_t err_len);

/* Wait up to timeout_ms (< 0: forever) for a completed request. Returns 0 with *f filled (then
 * call lcam_requeue), -ETIMEDOUT, -ENODEV (the camera was removed), -EIO (the request
 * completed with an error or was short: it has been requeued already), -EINVAL (not
 * started). */
int lcam_dequeue(struct lcam *h, int timeout_ms, struct lcam_frame *f, char *err,
		 size_t err_len);

/* Give a dequeued request back to the camera with the current controls. */
int lcam_requeue(struct lcam *h, struct lcam_frame *f, char *err, size_t err_len);

/* Stop streaming (every queued request is cancelled and dropped); 0 if not started. */
int lcam_stop(struct lcam *h, char *err, size_t err_len);

/* Stop, then free requests, unmap and free buffers, release the camera and drop the
 * CameraManager reference. NULL is a no-op. */
void lcam_close(struct lcam *h);

/* ---- implemented in C (hal/camera_libcamera.c), declared here for the tests ---------- */

/* Convert one frame to float RGB in [0, 1] (value / 255, no gamma decode), rows `stride`
 * bytes apart. rgb must be width x height x 3. Returns 0 or -EIO when bytesused is short. */
int lcam_frame_to_rgb(float *rgb, const uint8_t *data, size_t bytesused,
		      const struct lcam_stream_info *info);

#ifdef __cplusplus
}
#endif

#endif
