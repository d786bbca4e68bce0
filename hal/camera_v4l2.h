/* The V4L2 camera backend's seam: every device call it makes goes through this table, so tests
 * drive the real backend against a fake device (tests/fakes/fake_v4l2.h). The default entries
 * are libv4l2's (v4l2_open, v4l2_close, v4l2_ioctl, v4l2_mmap, v4l2_munmap) and poll(2).
 *
 * The backend itself is camera_v4l2_ops (hal/backends.h), driver name "v4l2": mmap streaming
 * as the kernel's capture example does. Notes for callers:
 *  - open negotiates cfg->format at cfg->width x cfg->height; the driver may choose another
 *    size (read cam->width/height after open). A driver that offers another pixel format
 *    instead of the one asked for is refused (-EINVAL).
 *  - set_exposure switches auto exposure off and sets V4L2_CID_EXPOSURE_ABSOLUTE (100 us
 *    units) and V4L2_CID_ANALOGUE_GAIN (else V4L2_CID_GAIN), each clamped to the queried range
 *    and step; cam->exposure_us and cam->gain hold what was applied (read back). V4L2 gain
 *    units are driver-defined: the control's default value is taken as unity gain (its
 *    minimum if the default is not positive, else 1 unit). A missing control is not fatal:
 *    the call returns 0, the value is left to the camera (cam->exposure_us or cam->gain 0)
 *    and cam->error says which control was missing.
 *  - grab converts into frame->rgb (pixel_convert.h: values as the camera encodes them, not
 *    linearised), which it allocates on the first grab and reuses; the caller starts with a
 *    zeroed frame and frees frame->rgb with image_free after closing.
 *  - EBUSY from the device (open, S_FMT, REQBUFS) is -EBUSY; ENODEV, ENXIO or EIO is
 *    -ENODEV ("camera vanished"), after which only close is useful. */
#ifndef PEARLRIG_CAMERA_V4L2_H
#define PEARLRIG_CAMERA_V4L2_H

#include <poll.h>
#include <stddef.h>
#include <stdint.h>

struct v4l2_syscalls {
	int (*open)(const char *file, int oflag, ...);
	int (*close)(int fd);
	int (*ioctl)(int fd, unsigned long int request, ...);
	void *(*mmap)(void *start, size_t length, int prot, int flags, int fd, int64_t offset);
	int (*munmap)(void *start, size_t length);
	int (*poll)(struct pollfd *fds, nfds_t nfds, int timeout);
};

/* Use `sys` for the devices opened from now on (each open camera keeps the table it was
 * opened with); NULL restores libv4l2. Not thread-safe: call it before opening cameras. */
void camera_v4l2_set_syscalls(const struct v4l2_syscalls *sys);

#endif
