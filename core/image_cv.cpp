// The OpenCV shim behind core/image_cv.h: the one C++ translation unit of core/image.
// Every OpenCV and standard-library exception is caught here and turned into an error return.
#include "image_cv.h"

#include <cerrno>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <new>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace {

void set_err(char *err, size_t err_len, const char *what, const char *detail = nullptr)
{
	if (!err || !err_len)
		return;
	if (detail)
		std::snprintf(err, err_len, "%s: %s", what, detail);
	else
		std::snprintf(err, err_len, "%s", what);
}

int write_u8(const unsigned char *pixels, int w, int h, int channels, const char *path,
	     int jpeg_quality, char *err, size_t err_len)
{
	if (!pixels || !path || w <= 0 || h <= 0 ||
	    (channels != 1 && channels != 3 && channels != 4) || jpeg_quality < 1 ||
	    jpeg_quality > 100) {
		set_err(err, err_len, "bad image or JPEG quality (1..100) for the encoder");
		return -EINVAL;
	}
	// OpenCV only reads the buffer here; the const_cast does not let it write.
	const cv::Mat src(h, w, CV_8UC(channels), const_cast<unsigned char *>(pixels));
	cv::Mat bgr;
	if (channels == 3)
		cv::cvtColor(src, bgr, cv::COLOR_RGB2BGR);
	else if (channels == 4)
		cv::cvtColor(src, bgr, cv::COLOR_RGBA2BGRA);
	else
		bgr = src;
	// imwrite reads only the parameters of the format it writes: PNG ignores this one.
	const std::vector<int> params = { cv::IMWRITE_JPEG_QUALITY, jpeg_quality };
	if (!cv::imwrite(path, bgr, params)) {
		set_err(err, err_len, "the encoder failed (missing directory, no permission, "
				      "or a full disk?)");
		return -EIO;
	}
	return 0;
}

// A decoded BGR image as malloc'd float RGB (which C can free()), scaled to [0, 1] for
// integer samples. want_float: 1 only floating point, 0 only integer, -1 integer (8/16 bit).
int bgr_to_float_rgb(const cv::Mat &bgr, int want_float, float **pixels_out, int *w, int *h,
		     int *channels, char *err, size_t err_len)
{
	if (bgr.empty()) {
		set_err(err, err_len, "not an image OpenCV can decode (unknown format or "
				      "corrupt data)");
		return -EINVAL;
	}
	double scale;
	switch (bgr.depth()) {
	case CV_8U:
		scale = 1.0 / 255.0;
		break;
	case CV_16U:
		scale = 1.0 / 65535.0;
		break;
	case CV_32F:
		scale = 1.0;
		break;
	default:
		set_err(err, err_len, "unsupported sample type");
		return -EINVAL;
	}
	if (want_float == 1 && bgr.depth() != CV_32F) {
		set_err(err, err_len, "not a floating-point image (read it as 8-bit)");
		return -EINVAL;
	}
	if (want_float == 0 && bgr.depth() == CV_32F) {
		set_err(err, err_len, "a floating-point image (read it as HDR)");
		return -EINVAL;
	}
	if (want_float < 0 && bgr.depth() == CV_32F) {
		set_err(err, err_len, "unsupported sample type (not 8 or 16 bits)");
		return -EINVAL;
	}
	float *pixels = static_cast<float *>(
		std::malloc((size_t)bgr.rows * (size_t)bgr.cols * 3 * sizeof(float)));
	if (!pixels) {
		set_err(err, err_len, "out of memory");
		return -ENOMEM;
	}
	try {
		// BGR to RGB and to float straight into the malloc'd buffer: no copy.
		cv::Mat out(bgr.rows, bgr.cols, CV_32FC3, pixels);
		cv::Mat rgb;
		cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
		rgb.convertTo(out, CV_32F, scale);
		if (out.data != reinterpret_cast<uchar *>(pixels)) { // cannot happen: sizes match
			std::free(pixels);
			set_err(err, err_len, "internal error: OpenCV reallocated the output");
			return -EINVAL;
		}
	} catch (...) {
		std::free(pixels);
		throw;
	}
	*pixels_out = pixels;
	*w = bgr.cols;
	*h = bgr.rows;
	*channels = 3;
	return 0;
}

int read_image(const char *path, int want_float, float **pixels_out, int *w, int *h,
	       int *channels, char *err, size_t err_len)
{
	const cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR | cv::IMREAD_ANYDEPTH);

	return bgr_to_float_rgb(bgr, want_float, pixels_out, w, h, channels, err, err_len);
}

int decode_image(const void *data, size_t len, float **pixels_out, int *w, int *h,
		 int *channels, char *err, size_t err_len)
{
	if (!data || !len || len > (size_t)INT_MAX) {
		set_err(err, err_len, "no data, or more than the decoder takes");
		return -EINVAL;
	}
	// imdecode only reads the buffer; the const_cast does not let it write.
	const cv::Mat encoded(1, (int)len, CV_8U, const_cast<void *>(data));
	const cv::Mat bgr = cv::imdecode(encoded, cv::IMREAD_COLOR | cv::IMREAD_ANYDEPTH);

	return bgr_to_float_rgb(bgr, -1, pixels_out, w, h, channels, err, err_len);
}

// JPEG at `quality` and back, in memory, over the caller's RGB bytes.
int jpeg_roundtrip_u8(unsigned char *rgb, int w, int h, int quality, unsigned char **jpeg_out,
		      size_t *jpeg_len, char *err, size_t err_len)
{
	if (!rgb || w <= 0 || h <= 0 || quality < 1 || quality > 100) {
		set_err(err, err_len, "bad image or quality (1..100) for the JPEG round trip");
		return -EINVAL;
	}
	cv::Mat pixels(h, w, CV_8UC3, rgb);
	cv::Mat bgr;
	cv::cvtColor(pixels, bgr, cv::COLOR_RGB2BGR);
	std::vector<uchar> jpeg;
	const std::vector<int> params = { cv::IMWRITE_JPEG_QUALITY, quality };
	if (!cv::imencode(".jpg", bgr, jpeg, params)) {
		set_err(err, err_len, "the JPEG encoder failed");
		return -EIO;
	}
	bgr = cv::imdecode(jpeg, cv::IMREAD_COLOR);
	if (bgr.rows != h || bgr.cols != w || bgr.type() != CV_8UC3) {
		set_err(err, err_len, "the JPEG decoder failed or changed the image's size");
		return -EIO;
	}
	// BGR to RGB straight into the caller's buffer: sizes and type match, no reallocation.
	cv::cvtColor(bgr, pixels, cv::COLOR_BGR2RGB);
	if (pixels.data != rgb) { // cannot happen
		set_err(err, err_len, "internal error: OpenCV reallocated the output");
		return -EIO;
	}
	if (jpeg_out) {
		unsigned char *copy = static_cast<unsigned char *>(std::malloc(jpeg.size()));
		if (!copy) {
			set_err(err, err_len, "out of memory");
			return -ENOMEM;
		}
		std::memcpy(copy, jpeg.data(), jpeg.size());
		*jpeg_out = copy;
		*jpeg_len = jpeg.size();
	}
	return 0;
}

// Run body, turning every exception into an error return: -ENOMEM for bad_alloc, else
// failure (-EIO for the encoders, -EINVAL for the decoders) with a message naming the stage.
template <typename Body>
int without_exceptions(Body body, int failure, const char *stage, char *err, size_t err_len)
{
	try {
		return body();
	} catch (const std::bad_alloc &) {
		set_err(err, err_len, "out of memory");
		return -ENOMEM;
	} catch (const cv::Exception &e) {
		set_err(err, err_len, "OpenCV error", e.err.c_str());
		return failure;
	} catch (const std::exception &e) {
		set_err(err, err_len, "error", e.what());
		return failure;
	} catch (...) {
		set_err(err, err_len, stage);
		return failure;
	}
}

} // namespace

extern "C" int image_cv_write_u8(const unsigned char *pixels, int w, int h, int channels,
				 const char *path, int jpeg_quality, char *err, size_t err_len)
{
	return without_exceptions(
		[&] { return write_u8(pixels, w, h, channels, path, jpeg_quality, err, err_len); },
		-EIO, "unknown exception in the encoder", err, err_len);
}

extern "C" int image_cv_read(const char *path, int want_float, float **pixels_out, int *w,
			     int *h, int *channels, char *err, size_t err_len)
{
	*pixels_out = nullptr;
	*w = *h = *channels = 0;
	return without_exceptions(
		[&] {
			return read_image(path, want_float, pixels_out, w, h, channels, err,
					  err_len);
		},
		-EINVAL, "unknown exception in the decoder", err, err_len);
}

extern "C" int image_cv_decode(const void *data, size_t len, float **pixels_out, int *w, int *h,
			       int *channels, char *err, size_t err_len)
{
	*pixels_out = nullptr;
	*w = *h = *channels = 0;
	return without_exceptions(
		[&] { return decode_image(data, len, pixels_out, w, h, channels, err, err_len); },
		-EINVAL, "unknown exception in the decoder", err, err_len);
}

extern "C" int image_cv_jpeg_roundtrip_u8(unsigned char *rgb, int w, int h, int quality,
					  unsigned char **jpeg_out, size_t *jpeg_len, char *err,
					  size_t err_len)
{
	if (jpeg_out) {
		*jpeg_out = nullptr;
		*jpeg_len = 0;
	}
	return without_exceptions(
		[&] {
			return jpeg_roundtrip_u8(rgb, w, h, quality, jpeg_out, jpeg_len, err,
						 err_len);
		},
		-EIO,
		"unknown exception in the JPEG round trip", err, err_len);
}
