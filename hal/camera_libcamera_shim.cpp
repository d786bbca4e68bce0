/* The libcamera shim: the one C++ translation unit of hal/ (libcamera has no C API). It owns
 * every libcamera object behind the opaque struct lcam of camera_libcamera_shim.h; no C++
 * type or exception crosses that header.
 *
 * COMPILE-TESTED ONLY: written against Debian 12's libcamera 0.0.3 on a machine with no
 * camera. tests/hal/test_libcamera.c covers what runs without one (opening with no camera,
 * closing after a failed open, the format conversion); streaming has never run on hardware.
 *
 * libcamera allows one CameraManager per process, so the manager is shared and reference
 * counted across handles. Completed requests arrive on libcamera's thread (requestCompleted,
 * a direct call) and go into a bounded ring (mutex + condition variable, one slot per
 * request); lcam_dequeue pops with a timeout. Camera removal arrives through
 * CameraManager::cameraRemoved on a static slot that finds the handle in a registry under a
 * lock, so a removal racing lcam_close never touches a freed handle. A camera that vanishes
 * mid-stream also shows as queueRequest failing with -ENODEV. */
#include "camera_libcamera_shim.h"

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <exception>
#include <memory>
#include <mutex>
#include <new>
#include <string>
#include <vector>

#include <sys/mman.h>

#include <libcamera/camera.h>
#include <libcamera/camera_manager.h>
#include <libcamera/control_ids.h>
#include <libcamera/controls.h>
#include <libcamera/formats.h>
#include <libcamera/framebuffer.h>
#include <libcamera/framebuffer_allocator.h>
#include <libcamera/request.h>
#include <libcamera/stream.h>

using namespace libcamera;

namespace {

struct mapping {
	void *addr = MAP_FAILED;
	size_t len = 0;
	const uint8_t *data = nullptr; /* plane 0 inside addr */
	size_t plane_len = 0;
};

void set_err(char *err, size_t len, const char *fmt, ...) __attribute__((format(printf, 3, 4)));

void set_err(char *err, size_t len, const char *fmt, ...)
{
	va_list ap;

	if (!err || !len)
		return;
	va_start(ap, fmt);
	vsnprintf(err, len, fmt, ap);
	va_end(ap);
}

/* ---- the process's one CameraManager ---------------------------------------------------- */

std::mutex mgr_lock;          /* creating, starting, stopping the manager */
CameraManager *mgr;
int mgr_refs;

std::mutex registry_lock;     /* open handles, for the removal slot */
std::vector<struct ::lcam *> registry;

void on_camera_removed(std::shared_ptr<Camera> cam);

int manager_get(CameraManager **out, char *err, size_t err_len)
{
	std::lock_guard<std::mutex> g(mgr_lock);

	if (!mgr) {
		std::unique_ptr<CameraManager> m(new CameraManager());
		int ret = m->start();

		if (ret < 0) {
			set_err(err, err_len, "libcamera: cannot start the camera manager: %s",
				strerror(-ret));
			return ret;
		}
		m->cameraRemoved.connect(on_camera_removed);
		mgr = m.release();
	}
	mgr_refs++;
	*out = mgr;
	return 0;
}

void manager_put(void)
{
	std::lock_guard<std::mutex> g(mgr_lock);

	if (--mgr_refs > 0)
		return;
	/* The manager's thread may be in on_camera_removed, which takes registry_lock only. */
	mgr->cameraRemoved.disconnect(on_camera_removed);
	mgr->stop();
	delete mgr;
	mgr = nullptr;
}

bool value_to_double(const ControlValue &v, double *out)
{
	if (v.isArray())
		return false;
	switch (v.type()) {
	case ControlTypeInteger32:
		*out = v.get<int32_t>();
		return true;
	case ControlTypeInteger64:
		*out = (double)v.get<int64_t>();
		return true;
	case ControlTypeFloat:
		*out = v.get<float>();
		return true;
	default:
		return false;
	}
}

/* The [min, max] the camera reports for a control; false when it has none. */
bool control_range(const ControlInfoMap &infos, const ControlId &id, double *lo, double *hi)
{
	auto it = infos.find(id.id());

	if (it == infos.end())
		return false;
	if (!value_to_double(it->second.min(), lo) || !value_to_double(it->second.max(), hi))
		return false;
	if (*lo > *hi)
		std::swap(*lo, *hi);
	return true;
}

/* std::clamp without its lo <= hi precondition: a range the camera got wrong yields hi */
double clamp_range(double v, double lo, double hi)
{
	return std::min(std::max(v, lo), hi);
}

struct candidate {
	PixelFormat pf;
	enum lcam_format fmt;
};

} /* namespace */

struct lcam {
	CameraManager *manager = nullptr;
	std::shared_ptr<Camera> camera;
	bool acquired = false;
	bool configured = false;
	bool started = false;
	bool registered = false;
	bool stop_failed = false;  /* a vanished camera refuses stop(): requests may be in flight */
	std::unique_ptr<CameraConfiguration> config;
	Stream *stream = nullptr;
	std::unique_ptr<FrameBufferAllocator> allocator;
	std::vector<std::unique_ptr<Request>> requests;
	std::vector<mapping> maps; /* by request cookie = buffer index */
	bool signal_connected = false;
	struct lcam_stream_info info {};

	/* controls applied to every request once set */
	bool have_controls = false;
	bool have_gain = false, have_ae_enable = false;
	int32_t exposure_us = 0;
	float gain = 1.0f;

	/* the bounded queue: at most one slot per request */
	std::mutex lock;
	std::condition_variable ready;
	std::vector<Request *> ring;
	size_t head = 0, count = 0;
	bool gone = false;

	void request_completed(Request *req);
	void apply_controls(Request *req);
};

namespace {

void on_camera_removed(std::shared_ptr<Camera> cam)
{
	std::lock_guard<std::mutex> g(registry_lock);

	for (struct lcam *h : registry) {
		if (h->camera != cam)
			continue;
		std::lock_guard<std::mutex> q(h->lock);
		h->gone = true;
		h->ready.notify_all();
	}
}

void registry_add(struct lcam *h)
{
	std::lock_guard<std::mutex> g(registry_lock);

	registry.push_back(h);
}

void registry_remove(struct lcam *h)
{
	std::lock_guard<std::mutex> g(registry_lock);

	registry.erase(std::remove(registry.begin(), registry.end(), h), registry.end());
}

} /* namespace */

/* libcamera's thread: push, never block for long, never throw into libcamera. */
void lcam::request_completed(Request *req)
{
	try {
		std::lock_guard<std::mutex> g(lock);

		if (count < ring.size()) {
			ring[(head + count) % ring.size()] = req;
			count++;
		}
		/* a full ring cannot happen (one slot per request); the request would be lost */
		ready.notify_one();
	} catch (...) {
	}
}

void lcam::apply_controls(Request *req)
{
	if (!have_controls)
		return;
	ControlList &c = req->controls();
	if (have_ae_enable)
		c.set(controls::AeEnable, false);
	c.set(controls::ExposureTime, exposure_us);
	if (have_gain)
		c.set(controls::AnalogueGain, gain);
}

namespace {

/* Tear down whatever exists, in the reverse order of building it. Safe at every stage. */
void teardown(struct lcam *h)
{
	if (h->started) {
		/* cancels and completes every queued request, synchronously */
		if (h->camera->stop() < 0)
			h->stop_failed = true;
		h->started = false;
	}
	if (h->signal_connected) {
		h->camera->requestCompleted.disconnect(h);
		h->signal_connected = false;
	}
	{
		std::lock_guard<std::mutex> g(h->lock);
		h->count = 0;
	}
	for (mapping &m : h->maps)
		if (m.addr != MAP_FAILED)
			munmap(m.addr, m.len);
	h->maps.clear();
	if (h->stop_failed) {
		/* libcamera 0.0.3 will not stop a disconnected camera, so its pipeline may still
		 * hold our requests and buffers: leak them rather than free them under it */
		for (std::unique_ptr<Request> &r : h->requests)
			(void)r.release();
		(void)h->allocator.release();
	}
	h->requests.clear();
	if (h->allocator) {
		if (h->stream)
			h->allocator->free(h->stream);
		h->allocator.reset();
	}
	h->stream = nullptr;
	h->config.reset();
	if (h->acquired) {
		h->camera->release();
		h->acquired = false;
	}
	if (h->registered) {
		registry_remove(h); /* before h->camera changes: the removal slot reads it */
		h->registered = false;
	}
	if (h->manager) {
		h->camera.reset();
		manager_put();
		h->manager = nullptr;
	}
	h->camera.reset();
}

std::string camera_list(CameraManager *m)
{
	std::string s;

	for (const std::shared_ptr<Camera> &c : m->cameras()) {
		if (!s.empty())
			s += ", ";
		s += c->id();
	}
	return s.empty() ? std::string("none") : s;
}

int find_camera(struct lcam *h, const char *id, char *err, size_t err_len)
{
	if (id && *id) {
		h->camera = h->manager->get(id);
		if (!h->camera) {
			set_err(err, err_len, "libcamera: no camera '%s' (cameras present: %s)", id,
				camera_list(h->manager).c_str());
			return -ENODEV;
		}
	} else {
		std::vector<std::shared_ptr<Camera>> all = h->manager->cameras();

		if (all.empty()) {
			set_err(err, err_len,
				"libcamera: no camera found (is one connected, and its driver loaded?)");
			return -ENODEV;
		}
		h->camera = all.front();
	}
	return 0;
}

/* Pick a role's configuration with a convertible format at (about) the size asked for. */
int choose_config(struct lcam *h, const struct lcam_params *p, char *err, size_t err_len)
{
	static const candidate rgb_first[] = {
		{ formats::RGB888, LCAM_FORMAT_RGB888 },     { formats::BGR888, LCAM_FORMAT_BGR888 },
		{ formats::XRGB8888, LCAM_FORMAT_XRGB8888 }, { formats::XBGR8888, LCAM_FORMAT_XBGR8888 },
		{ formats::YUYV, LCAM_FORMAT_YUYV },
	};
	static const candidate yuyv_first[] = {
		{ formats::YUYV, LCAM_FORMAT_YUYV },         { formats::RGB888, LCAM_FORMAT_RGB888 },
		{ formats::BGR888, LCAM_FORMAT_BGR888 },     { formats::XRGB8888, LCAM_FORMAT_XRGB8888 },
		{ formats::XBGR8888, LCAM_FORMAT_XBGR8888 },
	};
	const candidate *cands = p->prefer_yuyv ? yuyv_first : rgb_first;
	const StreamRole roles[] = { StreamRole::Viewfinder, StreamRole::StillCapture };
	std::string offered;

	for (StreamRole role : roles) {
		for (size_t i = 0; i < 5; i++) {
			std::unique_ptr<CameraConfiguration> cfg =
				h->camera->generateConfiguration({ role });

			if (!cfg || cfg->empty())
				break;
			StreamConfiguration &sc = cfg->at(0);
			std::vector<PixelFormat> pfs = sc.formats().pixelformats();

			if (offered.empty())
				for (const PixelFormat &pf : pfs)
					offered += (offered.empty() ? "" : " ") + pf.toString();
			if (std::find(pfs.begin(), pfs.end(), cands[i].pf) == pfs.end())
				continue;
			sc.pixelFormat = cands[i].pf;
			sc.size = Size((unsigned)p->width, (unsigned)p->height);
			sc.bufferCount = (unsigned)p->buffer_count;
			if (cfg->validate() == CameraConfiguration::Invalid)
				continue;
			if (sc.pixelFormat != cands[i].pf || !sc.size.width || !sc.size.height)
				continue;
			h->info.format = cands[i].fmt;
			h->config = std::move(cfg);
			return 0;
		}
	}
	set_err(err, err_len,
		"libcamera: camera '%s' offers no format this backend converts (offered: %s; "
		"wanted RGB888, BGR888, XRGB8888, XBGR8888 or YUYV)",
		h->camera->id().c_str(), offered.empty() ? "none" : offered.c_str());
	return -EINVAL;
}

void fill_colour(struct lcam *h, const StreamConfiguration &sc)
{
	/* libcamera's default for YUYV from a UVC camera is sYCC (Rec601, full range) */
	h->info.ycbcr = LCAM_YCBCR_REC601;
	h->info.full_range = 1;
	if (!sc.colorSpace)
		return;
	switch (sc.colorSpace->ycbcrEncoding) {
	case ColorSpace::YcbcrEncoding::Rec709:
		h->info.ycbcr = LCAM_YCBCR_REC709;
		break;
	case ColorSpace::YcbcrEncoding::Rec2020:
		h->info.ycbcr = LCAM_YCBCR_REC2020;
		break;
	default:
		break;
	}
	h->info.full_range = sc.colorSpace->range == ColorSpace::Range::Full;
}

int map_buffers(struct lcam *h, char *err, size_t err_len)
{
	const std::vector<std::unique_ptr<FrameBuffer>> &bufs = h->allocator->buffers(h->stream);
	size_t n = std::min(bufs.size(), (size_t)h->info.buffer_count);

	h->maps.resize(n);
	for (size_t i = 0; i < n; i++) {
		FrameBuffer *fb = bufs[i].get();
		const std::vector<FrameBuffer::Plane> &planes = fb->planes();
		mapping &m = h->maps[i];

		if (planes.empty()) {
			set_err(err, err_len, "libcamera: buffer %zu has no planes", i);
			return -EIO;
		}
		int fd = planes[0].fd.get();
		size_t off0 = planes[0].offset == FrameBuffer::Plane::kInvalidOffset ?
			0 : planes[0].offset;
		size_t len = 0;

		for (const FrameBuffer::Plane &pl : planes) {
			size_t off = pl.offset == FrameBuffer::Plane::kInvalidOffset ? 0 : pl.offset;

			if (pl.fd.get() == fd)
				len = std::max(len, off + pl.length);
		}
		m.addr = mmap(nullptr, len, PROT_READ, MAP_SHARED, fd, 0);
		if (m.addr == MAP_FAILED) {
			int e = errno;

			set_err(err, err_len, "libcamera: cannot map buffer %zu: %s", i, strerror(e));
			return -e;
		}
		m.len = len;
		m.data = (const uint8_t *)m.addr + off0;
		m.plane_len = planes[0].length;
		fb->setCookie(i);

		std::unique_ptr<Request> req = h->camera->createRequest(i);
		if (!req) {
			set_err(err, err_len, "libcamera: cannot create request %zu", i);
			return -ENOMEM;
		}
		int ret = req->addBuffer(h->stream, fb);
		if (ret < 0) {
			set_err(err, err_len, "libcamera: cannot add buffer %zu to its request: %s", i,
				strerror(-ret));
			return ret;
		}
		h->requests.push_back(std::move(req));
	}
	h->ring.assign(n, nullptr);
	h->info.buffer_count = (int)n;
	return 0;
}

int do_open(struct lcam *h, const struct lcam_params *p, char *err, size_t err_len)
{
	int ret;

	ret = manager_get(&h->manager, err, err_len);
	if (ret < 0) {
		h->manager = nullptr;
		return ret;
	}
	ret = find_camera(h, p->camera_id, err, err_len);
	if (ret < 0)
		return ret;
	registry_add(h);
	h->registered = true;
	snprintf(h->info.camera_id, sizeof(h->info.camera_id), "%s", h->camera->id().c_str());

	ret = h->camera->acquire();
	if (ret < 0) {
		set_err(err, err_len, "libcamera: cannot acquire camera '%s': %s%s",
			h->info.camera_id, strerror(-ret),
			ret == -EBUSY ? " (another program is using it)" : "");
		return ret;
	}
	h->acquired = true;

	ret = choose_config(h, p, err, err_len);
	if (ret < 0)
		return ret;
	ret = h->camera->configure(h->config.get());
	if (ret < 0) {
		set_err(err, err_len, "libcamera: cannot configure camera '%s' for %s %ux%u: %s",
			h->info.camera_id, h->config->at(0).pixelFormat.toString().c_str(),
			h->config->at(0).size.width, h->config->at(0).size.height,
			strerror(-ret));
		return ret;
	}
	h->configured = true;

	const StreamConfiguration &sc = h->config->at(0);
	h->stream = sc.stream();
	h->info.width = (int)sc.size.width;
	h->info.height = (int)sc.size.height;
	h->info.stride = sc.stride;
	snprintf(h->info.format_name, sizeof(h->info.format_name), "%s",
		 sc.pixelFormat.toString().c_str());
	fill_colour(h, sc);
	if (!h->stream) {
		set_err(err, err_len, "libcamera: camera '%s' configured without a stream",
			h->info.camera_id);
		return -EIO;
	}

	h->allocator.reset(new FrameBufferAllocator(h->camera));
	ret = h->allocator->allocate(h->stream);
	if (ret <= 0) {
		set_err(err, err_len, "libcamera: cannot allocate buffers for camera '%s': %s",
			h->info.camera_id, ret ? strerror(-ret) : "none allocated");
		return ret ? ret : -ENOMEM;
	}
	h->info.buffer_count = std::min(ret, p->buffer_count);
	ret = map_buffers(h, err, err_len);
	if (ret < 0)
		return ret;

	h->camera->requestCompleted.connect(h, &lcam::request_completed);
	h->signal_connected = true;
	return 0;
}

} /* namespace */

extern "C" int lcam_open(struct lcam **out, const struct lcam_params *p,
			 struct lcam_stream_info *info, char *err, size_t err_len)
{
	struct lcam *h = nullptr;
	int ret;

	*out = nullptr;
	if (p->width <= 0 || p->height <= 0 || p->buffer_count < 1) {
		set_err(err, err_len, "libcamera: bad size %dx%d or buffer count %d", p->width,
			p->height, p->buffer_count);
		return -EINVAL;
	}
	try {
		h = new struct lcam;
		ret = do_open(h, p, err, err_len);
		if (ret < 0) {
			teardown(h);
			delete h;
			return ret;
		}
		*info = h->info;
		*out = h;
		return 0;
	} catch (const std::bad_alloc &) {
		set_err(err, err_len, "libcamera: out of memory");
		ret = -ENOMEM;
	} catch (const std::exception &e) {
		set_err(err, err_len, "libcamera: %s", e.what());
		ret = -EIO;
	} catch (...) {
		set_err(err, err_len, "libcamera: unknown error while opening");
		ret = -EIO;
	}
	if (h) {
		try {
			teardown(h);
		} catch (...) {
		}
		delete h;
	}
	return ret;
}

extern "C" int lcam_set_controls(struct lcam *h, double exposure_us, double gain,
				 double *applied_exposure_us, double *applied_gain, char *err,
				 size_t err_len)
{
	try {
		const ControlInfoMap &infos = h->camera->controls();
		double lo, hi;

		if (!control_range(infos, controls::ExposureTime, &lo, &hi)) {
			set_err(err, err_len, "libcamera: camera '%s' has no manual ExposureTime",
				h->info.camera_id);
			return -EOPNOTSUPP;
		}
		double e = clamp_range(std::round(exposure_us), std::max(lo, 1.0),
				       std::min(hi, (double)INT32_MAX));
		double g = 1.0;

		h->have_gain = control_range(infos, controls::AnalogueGain, &lo, &hi);
		if (h->have_gain)
			g = clamp_range(gain, lo, hi);
		h->have_ae_enable = infos.find(controls::AeEnable.id()) != infos.end();
		h->exposure_us = (int32_t)e;
		h->gain = (float)g;
		h->have_controls = true;
		*applied_exposure_us = h->exposure_us;
		*applied_gain = h->gain;
		return 0;
	} catch (...) {
		set_err(err, err_len, "libcamera: cannot set exposure and gain");
		return -EIO;
	}
}

extern "C" int lcam_start(struct lcam *h, char *err, size_t err_len)
{
	try {
		int ret;

		if (h->started)
			return 0;
		{
			std::lock_guard<std::mutex> g(h->lock);
			if (h->gone) {
				set_err(err, err_len, "libcamera: camera '%s' has gone",
					h->info.camera_id);
				return -ENODEV;
			}
			h->count = 0;
		}
		ControlList start_controls(controls::controls);
		if (h->have_controls) {
			if (h->have_ae_enable)
				start_controls.set(controls::AeEnable, false);
			start_controls.set(controls::ExposureTime, h->exposure_us);
			if (h->have_gain)
				start_controls.set(controls::AnalogueGain, h->gain);
		}
		ret = h->camera->start(&start_controls);
		if (ret < 0) {
			set_err(err, err_len, "libcamera: cannot start camera '%s': %s",
				h->info.camera_id, strerror(-ret));
			return ret;
		}
		h->started = true;
		for (std::unique_ptr<Request> &req : h->requests) {
			req->reuse(Request::ReuseBuffers);
			h->apply_controls(req.get());
			ret = h->camera->queueRequest(req.get());
			if (ret < 0) {
				set_err(err, err_len, "libcamera: cannot queue a request on '%s': %s",
					h->info.camera_id, strerror(-ret));
				if (h->camera->stop() < 0)
					h->stop_failed = true;
				h->started = false;
				std::lock_guard<std::mutex> g(h->lock);
				h->count = 0;
				h->head = 0;
				return ret;
			}
		}
		return 0;
	} catch (...) {
		set_err(err, err_len, "libcamera: cannot start streaming");
		return -EIO;
	}
}

namespace {

int requeue(struct lcam *h, Request *req, char *err, size_t err_len)
{
	int ret;

	req->reuse(Request::ReuseBuffers);
	h->apply_controls(req);
	ret = h->camera->queueRequest(req);
	if (ret == -ENODEV) {
		std::lock_guard<std::mutex> g(h->lock);
		h->gone = true;
	}
	if (ret < 0)
		set_err(err, err_len, "libcamera: cannot requeue a request on '%s': %s",
			h->info.camera_id, strerror(-ret));
	return ret;
}

} /* namespace */

extern "C" int lcam_dequeue(struct lcam *h, int timeout_ms, struct lcam_frame *f, char *err,
			    size_t err_len)
{
	try {
		Request *req;

		if (!h->started) {
			set_err(err, err_len, "libcamera: grab before start");
			return -EINVAL;
		}
		{
			std::unique_lock<std::mutex> g(h->lock);
			auto have = [h] { return h->count > 0 || h->gone; };

			if (timeout_ms < 0) {
				h->ready.wait(g, have);
			} else if (!h->ready.wait_for(g, std::chrono::milliseconds(timeout_ms),
						      have)) {
				set_err(err, err_len, "libcamera: no frame from '%s' in %d ms",
					h->info.camera_id, timeout_ms);
				return -ETIMEDOUT;
			}
			if (h->gone) {
				set_err(err, err_len, "libcamera: camera '%s' has gone",
					h->info.camera_id);
				return -ENODEV;
			}
			req = h->ring[h->head];
			h->head = (h->head + 1) % h->ring.size();
			h->count--;
		}

		uint64_t idx = req->cookie();
		FrameBuffer *fb = req->findBuffer(h->stream);
		if (req->status() != Request::RequestComplete || !fb || idx >= h->maps.size() ||
		    fb->metadata().status != FrameMetadata::FrameSuccess) {
			int ret = requeue(h, req, nullptr, 0);

			if (ret == -ENODEV) {
				set_err(err, err_len, "libcamera: camera '%s' has gone",
					h->info.camera_id);
				return -ENODEV;
			}
			set_err(err, err_len, "libcamera: camera '%s' returned a failed frame",
				h->info.camera_id);
			return -EIO;
		}
		const FrameMetadata &md = fb->metadata();
		const mapping &m = h->maps[idx];

		f->data = m.data;
		f->bytesused = md.planes().empty() ? m.plane_len :
			std::min((size_t)md.planes()[0].bytesused, m.plane_len);
		f->sequence = md.sequence;
		f->timestamp_ns = md.timestamp;
		f->request = req;
		return 0;
	} catch (...) {
		set_err(err, err_len, "libcamera: cannot dequeue a frame");
		return -EIO;
	}
}

extern "C" int lcam_requeue(struct lcam *h, struct lcam_frame *f, char *err, size_t err_len)
{
	try {
		Request *req = (Request *)f->request;

		f->request = nullptr;
		if (!req || !h->started)
			return 0;
		return requeue(h, req, err, err_len);
	} catch (...) {
		set_err(err, err_len, "libcamera: cannot requeue a request");
		return -EIO;
	}
}

extern "C" int lcam_stop(struct lcam *h, char *err, size_t err_len)
{
	try {
		int ret = 0;

		if (!h->started)
			return 0;
		ret = h->camera->stop();
		if (ret < 0)
			h->stop_failed = true;
		h->started = false;
		{
			std::lock_guard<std::mutex> g(h->lock);
			h->count = 0;
			h->head = 0;
		}
		if (ret < 0)
			set_err(err, err_len, "libcamera: cannot stop camera '%s': %s",
				h->info.camera_id, strerror(-ret));
		return ret;
	} catch (...) {
		set_err(err, err_len, "libcamera: cannot stop streaming");
		return -EIO;
	}
}

extern "C" void lcam_close(struct lcam *h)
{
	if (!h)
		return;
	try {
		teardown(h);
	} catch (...) {
	}
	delete h;
}
