// The OpenCV shim behind core/vision_cv.h: the one C++ translation unit of core/vision.
// Every OpenCV and standard-library exception is caught here and turned into an error return.
// Work images are thread_local and reused from call to call (fresh page-faulted buffers cost
// more than the arithmetic), so measure one frame at a time per thread.
//
// Subpixel measurement: the binary blob only seeds a soft mask S, the pixel coverage
// estimated from the antialiased (or blurred) edge: 1 more than 4 px inside the half-way
// level between background and pearl, 0 more than 4 px outside the blob, and in between
// (Y - background) / (foreground - background) clamped to [0, 1]. Background: the mean
// luminance of a ring just outside that band. Foreground: the local mean of the wholly-inside
// pixels (25 x 25 window: right for blurred edges) and, on the edge of the half-way mask, at
// least the brightest pixel of that mask within 2 px (right for a bright Fresnel rim). A limb
// darker than the interior (a sphere lit only from the camera over a dark ground) still reads
// small; calibration on a reference ball under the same light takes most of that bias out,
// but not for pearls far darker than the ball: their limb sinks into the ground. A silhouette
// (the pearl dark against a backlight, dark_on_bright) has no such limb: it is measured on
// 1 − luminance, where the pearl is again the bright side and the coverage, linear in the
// luminance, is the same, and its colour is taken from a second, front-lit frame.
// Area and centroid are the moments of S; the ellipse is cv::fitEllipse on the 0.5 iso-line of
// S (S upsampled bilinearly to about 400 px across, at most 4x), its axes then scaled to S's area.
#include "vision_cv.h"

#include <algorithm>
#include <cerrno>
#include <climits>
#include <cmath>
#include <cstring>
#include <exception>
#include <new>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace {

const double pi = 3.14159265358979323846;
const int band_px = 4;       // the soft band reaches this far either side of the edge
const int fg_window_px = 12; // half-width of the window for the local foreground level

cv::Mat disc_kernel(int radius)
{
	return cv::getStructuringElement(cv::MORPH_ELLIPSE,
					 cv::Size(2 * radius + 1, 2 * radius + 1));
}

// Luminance into lum (reused between calls: each caller keeps its own thread_local).
void luminance(const float *pixels, int w, int h, int channels, cv::Mat &lum)
{
	lum.create(h, w, CV_32F);

	for (int y = 0; y < h; y++) {
		const float *p = pixels + (size_t)y * w * channels;
		float *o = lum.ptr<float>(y);

		if (channels == 1) {
			std::memcpy(o, p, sizeof(float) * w);
			continue;
		}
		for (int x = 0; x < w; x++, p += channels)
			o[x] = 0.2126f * p[0] + 0.7152f * p[1] + 0.0722f * p[2];
	}
}

cv::Mat segment(const cv::Mat &lum, double threshold)
{
	thread_local cv::Mat bin, lum8;

	if (threshold > 0) {
		cv::compare(lum, threshold, bin, cv::CMP_GT); // NaN compares false
	} else {
		lum.convertTo(lum8, CV_8U, 255.0);
		cv::threshold(lum8, bin, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
	}
	cv::morphologyEx(bin, bin, cv::MORPH_OPEN, disc_kernel(1));
	cv::morphologyEx(bin, bin, cv::MORPH_CLOSE, disc_kernel(2));
	return bin;
}

// Area of the pixels a contour of boundary-pixel centres encloses, about the pixel count.
double blob_area(const std::vector<cv::Point> &c)
{
	return cv::contourArea(c) + cv::arcLength(c, true) / 2 + 1;
}

// Largest |skewness| of the mass distribution over directions α, from third central moments.
void asymmetry(const cv::Moments &m, double *skew_out, double *angle_out)
{
	double best = 0, best_a = 0;

	for (int i = 0; i < 180; i++) {
		const double a = pi * i / 180, c = std::cos(a), s = std::sin(a);
		const double m2 = m.mu20 * c * c + 2 * m.mu11 * c * s + m.mu02 * s * s;
		const double m3 = m.mu30 * c * c * c + 3 * m.mu21 * c * c * s +
				  3 * m.mu12 * c * s * s + m.mu03 * s * s * s;
		if (!(m2 > 0))
			continue;
		const double skew = (m3 / m.m00) / std::pow(m2 / m.m00, 1.5);
		if (std::fabs(skew) > best) {
			best = std::fabs(skew);
			best_a = a;
		}
	}
	*skew_out = best;
	*angle_out = best_a;
}

// The largest blob of mask, filled (holes such as dark spots count as inside), into out
// (not mask's buffer).
void largest_filled(const cv::Mat &mask, cv::Mat &out)
{
	std::vector<std::vector<cv::Point>> contours;
	thread_local cv::Mat work;

	mask.copyTo(work);
	out.create(mask.size(), CV_8U);
	out.setTo(0);

	cv::findContours(work, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
	size_t best = SIZE_MAX;
	double best_area = -1;
	for (size_t i = 0; i < contours.size(); i++) {
		const double a = blob_area(contours[i]);
		if (a > best_area) {
			best_area = a;
			best = i;
		}
	}
	if (best != SIZE_MAX)
		cv::drawContours(out, contours, (int)best, cv::Scalar(255), cv::FILLED);
}

// The soft coverage mask over roi, from the blob and its neighbours in bin. inner gets the
// pixels taken as wholly inside.
cv::Mat soft_mask(const cv::Mat &lum, const cv::Mat &bin, const cv::Mat &blob, cv::Rect roi,
		  cv::Mat &inner)
{
	thread_local cv::Mat others, outer, ring, near_any, inner_f, num, den, core, near_max,
		core_lum, core_in, core_filled, prod, s;
	const cv::Mat l = lum(roi);

	cv::bitwise_not(blob, others);
	cv::bitwise_and(bin(roi), others, others);

	cv::dilate(blob, outer, disc_kernel(band_px));
	cv::dilate(bin(roi), near_any, disc_kernel(band_px + 1));
	cv::dilate(blob, ring, disc_kernel(band_px + 6));
	ring &= ~near_any;

	double bg = 0;
	if (cv::countNonZero(ring) > 0)
		bg = cv::mean(l, ring)[0];
	const double fg_all = cv::mean(l, blob)[0];

	// wholly inside: the half-way level (the edge, however blurred), band_px deeper
	cv::compare(l, 0.5 * (bg + fg_all), core, cv::CMP_GT);
	core &= blob;
	largest_filled(core, core_filled);
	cv::erode(core_filled, inner, disc_kernel(band_px));
	// at the edge of the core, also the brightest core pixel within 2 px: the level of a
	// bright (Fresnel) rim; deeper pixels are measured against the interior alone
	core_lum.create(roi.size(), CV_32F);
	core_lum.setTo(0);
	l.copyTo(core_lum, core_filled);
	cv::dilate(core_lum, near_max, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(5, 5)));
	cv::erode(core_filled, core_in, disc_kernel(1));

	const cv::Size win(2 * fg_window_px + 1, 2 * fg_window_px + 1);
	inner.convertTo(inner_f, CV_32F, 1.0 / 255);
	cv::multiply(l, inner_f, prod);
	cv::boxFilter(prod, num, CV_32F, win, cv::Point(-1, -1), false);
	cv::boxFilter(inner_f, den, CV_32F, win, cv::Point(-1, -1), false);

	s.create(roi.size(), CV_32F);
	s.setTo(0);
	for (int y = 0; y < roi.height; y++) {
		const float *ly = l.ptr<float>(y), *ny = num.ptr<float>(y), *dy = den.ptr<float>(y);
		const float *my = near_max.ptr<float>(y);
		const uchar *cy = core_in.ptr<uchar>(y);
		const uchar *iy = inner.ptr<uchar>(y), *oy = outer.ptr<uchar>(y);
		const uchar *xy = others.ptr<uchar>(y), *by = blob.ptr<uchar>(y);
		float *sy = s.ptr<float>(y);

		for (int x = 0; x < roi.width; x++) {
			if (iy[x]) {
				sy[x] = 1;
				continue;
			}
			if (!oy[x] || xy[x])
				continue;
			double fg = dy[x] > 0.5f ? ny[x] / dy[x] : fg_all;
			if (!cy[x])
				fg = std::max(fg, (double)my[x]);
			double cov;
			if (fg - bg > 1e-6)
				cov = (ly[x] - bg) / (fg - bg);
			else
				cov = by[x] ? 1 : 0;
			if (!(cov > 0)) // NaN too
				cov = 0;
			sy[x] = (float)std::min(cov, 1.0);
		}
	}
	return s;
}

// cv::fitEllipse on the 0.5 iso-line of the soft mask; irregularity against that ellipse.
bool fit_outline(const cv::Mat &s, cv::Rect roi, cv::RotatedRect *e, double *irregularity)
{
	const int big = std::max(roi.width, roi.height);
	// about 400 contour pixels across whatever the size: 4x for small pearls, 1x for huge
	const int f = std::max(1, std::min(4, (400 + big - 1) / big));
	thread_local cv::Mat up, bin;
	std::vector<std::vector<cv::Point>> contours;

	if (f > 1)
		cv::resize(s, up, cv::Size(), f, f, cv::INTER_LINEAR);
	else
		up = s;
	cv::compare(up, 0.5, bin, cv::CMP_GE);
	cv::findContours(bin, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
	size_t best = SIZE_MAX;
	double best_area = -1;
	for (size_t i = 0; i < contours.size(); i++) {
		const double a = cv::contourArea(contours[i]);
		if (a > best_area) {
			best_area = a;
			best = i;
		}
	}
	if (best == SIZE_MAX || contours[best].size() < 5)
		return false;

	// an upsampled pixel j has its centre at (j + 0.5) / f in frame pixels
	std::vector<cv::Point2f> pts;
	pts.reserve(contours[best].size());
	for (const cv::Point &p : contours[best])
		pts.emplace_back((float)(roi.x + (p.x + 0.5) / f), (float)(roi.y + (p.y + 0.5) / f));
	*e = cv::fitEllipse(pts);

	// RotatedRect: size.width lies along angle (degrees, x toward y)
	const double th = e->angle * pi / 180, c = std::cos(th), sn = std::sin(th);
	const double a = e->size.width / 2.0, b = e->size.height / 2.0;
	double sum_sq = 0, sum_r = 0;
	for (const cv::Point2f &p : pts) {
		const double dx = p.x - e->center.x, dy = p.y - e->center.y;
		const double u = dx * c + dy * sn, v = -dx * sn + dy * c;
		const double r = std::hypot(u, v), phi = std::atan2(v, u);
		const double re = a * b / std::hypot(b * std::cos(phi), a * std::sin(phi));
		sum_sq += (r - re) * (r - re);
		sum_r += r;
	}
	const double n = (double)pts.size();
	*irregularity = sum_r > 0 ? std::sqrt(sum_sq / n) / (sum_r / n) : 0;
	return true;
}

void colour_stats(const float *pixels, int w, int channels, cv::Rect roi, const cv::Mat &blob,
		  const cv::Mat &inner, vision_cv_blob *r)
{
	const cv::Mat &interior = cv::countNonZero(inner) > 0 ? inner : blob;
	double sum[3] = { 0, 0, 0 };
	long n_interior = 0, n_blob = 0, n_high = 0, n_sat = 0;
	const int colours = channels == 1 ? 1 : 3;

	for (int y = 0; y < roi.height; y++) {
		const uchar *by = blob.ptr<uchar>(y), *iy = interior.ptr<uchar>(y);
		const float *p = pixels + ((size_t)(roi.y + y) * w + roi.x) * channels;

		for (int x = 0; x < roi.width; x++, p += channels) {
			if (iy[x]) {
				for (int c = 0; c < colours; c++)
					sum[c] += p[c];
				n_interior++;
			}
			if (!by[x])
				continue;
			float hi = p[0];
			for (int c = 1; c < colours; c++)
				hi = std::max(hi, p[c]);
			n_blob++;
			n_high += hi > 0.95f;
			n_sat += hi >= 0.999f;
		}
	}
	for (int c = 0; c < 3; c++)
		r->mean_rgb[c] = n_interior ? sum[colours == 1 ? 0 : c] / n_interior : 0;
	r->highlight_fraction = n_blob ? (double)n_high / n_blob : 0;
	r->saturated_fraction = n_blob ? (double)n_sat / n_blob : 0;
}

// The outline from pixels (a silhouette when dark_on_bright: measured on 1 − luminance, so
// that the pearl is again the bright side and the soft mask's coverage, linear in the
// luminance, is unchanged); colour, highlights and sharpness from colour_pixels.
int measure(const float *pixels, int w, int h, int channels, const float *colour_pixels,
	    int colour_channels, double threshold, bool dark_on_bright, double min_d,
	    vision_cv_blob *r)
{
	thread_local cv::Mat lum, colour_lum;

	luminance(pixels, w, h, channels, lum);
	if (dark_on_bright) {
		cv::subtract(cv::Scalar(1.0), lum, lum);
		threshold = threshold > 0 ? 1 - threshold : 0;
	}
	const cv::Mat bin = segment(lum, threshold);
	std::vector<std::vector<cv::Point>> contours;

	cv::findContours(bin, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
	const double min_area = pi / 4 * min_d * min_d;
	size_t best = SIZE_MAX;
	double best_area = 0;
	for (size_t i = 0; i < contours.size(); i++) {
		const double a = blob_area(contours[i]);
		if (a < min_area)
			continue;
		r->blob_count++;
		if (a > best_area) {
			best_area = a;
			best = i;
		}
	}
	if (best == SIZE_MAX)
		return 0;

	const cv::Rect box = cv::boundingRect(contours[best]);
	r->touches_edge = box.x <= 1 || box.y <= 1 || box.x + box.width >= w - 1 ||
			  box.y + box.height >= h - 1;
	const int margin = band_px + 8;
	const cv::Rect roi = cv::Rect(box.x - margin, box.y - margin, box.width + 2 * margin,
				      box.height + 2 * margin) & cv::Rect(0, 0, w, h);
	thread_local cv::Mat blob, inner, lap, edge;
	blob.create(roi.size(), CV_8U);
	blob.setTo(0);
	cv::drawContours(blob, contours, (int)best, cv::Scalar(255), cv::FILLED, cv::LINE_8,
			 cv::noArray(), INT_MAX, -roi.tl());

	const cv::Mat s = soft_mask(lum, bin, blob, roi, inner);
	const cv::Moments m = cv::moments(s, false);
	if (!(m.m00 > 0))
		return 0;
	r->area_px = m.m00;
	r->centre[0] = roi.x + m.m10 / m.m00 + 0.5;
	r->centre[1] = roi.y + m.m01 / m.m00 + 0.5;
	asymmetry(m, &r->asymmetry, &r->asymmetry_rad);

	cv::RotatedRect e;
	double a, b, th;
	if (fit_outline(s, roi, &e, &r->irregularity)) {
		a = e.size.width / 2.0;
		b = e.size.height / 2.0;
		th = e.angle * pi / 180;
	} else { // too small to fit: the ellipse of equal second moments
		const double tr = (m.mu20 + m.mu02) / m.m00;
		const double dt = std::hypot(m.mu20 - m.mu02, 2 * m.mu11) / m.m00;
		a = 2 * std::sqrt(std::max((tr + dt) / 2, 0.0));
		b = 2 * std::sqrt(std::max((tr - dt) / 2, 0.0));
		th = 0.5 * std::atan2(2 * m.mu11, m.mu20 - m.mu02);
	}
	if (b > a) {
		std::swap(a, b);
		th += pi / 2;
	}
	th = std::fmod(th, pi);
	if (th < 0)
		th += pi;
	if (a > 0 && b > 0) {
		const double k = std::sqrt(m.m00 / (pi * a * b));
		a *= k;
		b *= k;
	}
	r->major = 2 * a;
	r->minor = 2 * b;
	r->orientation_rad = th;

	colour_stats(colour_pixels, w, colour_channels, roi, blob, inner, r);

	// sharpness in the colour frame (1 − luminance has the same Laplacian variance)
	const cv::Mat *sharp_lum = &lum;
	if (colour_pixels != pixels) {
		luminance(colour_pixels, w, h, colour_channels, colour_lum);
		sharp_lum = &colour_lum;
	}
	cv::Laplacian((*sharp_lum)(roi), lap, CV_32F, 1);
	cv::dilate(blob, edge, disc_kernel(1));
	cv::Scalar mean, sd;
	cv::meanStdDev(lap, mean, sd, edge);
	r->sharpness = sd[0] * sd[0];
	return 0;
}

bool bad_image(const float *pixels, int w, int h, int channels)
{
	return !pixels || w <= 0 || h <= 0 || (channels != 1 && channels != 3 && channels != 4);
}

} // namespace

extern "C" int vision_cv_measure_pair(const float *pixels, int width, int height, int channels,
				      const float *colour_pixels, int colour_channels,
				      double threshold, int dark_on_bright,
				      double min_diameter_px, struct vision_cv_blob *out)
{
	if (!out)
		return -EINVAL;
	std::memset(out, 0, sizeof(*out));
	if (bad_image(pixels, width, height, channels) ||
	    bad_image(colour_pixels, width, height, colour_channels) ||
	    !std::isfinite(threshold) || !std::isfinite(min_diameter_px))
		return -EINVAL;
	try {
		return measure(pixels, width, height, channels, colour_pixels, colour_channels,
			       threshold, dark_on_bright != 0, min_diameter_px, out);
	} catch (const std::bad_alloc &) {
		std::memset(out, 0, sizeof(*out));
		return -ENOMEM;
	} catch (const cv::Exception &e) {
		std::memset(out, 0, sizeof(*out));
		return e.code == cv::Error::StsNoMem ? -ENOMEM : -EIO;
	} catch (...) {
		std::memset(out, 0, sizeof(*out));
		return -EIO;
	}
}
