/* Finding and measuring a pearl: the C side (validation, colour, shape class, calibration,
 * flat field). The image work is in the OpenCV shim, core/vision_cv.cpp. */
#include "vision.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "colour.h"
#include "vision_cv.h"

const char *vision_shape_name(enum pearl_shape_class shape)
{
	switch (shape) {
	case SHAPE_ROUND:
		return "round";
	case SHAPE_NEAR_ROUND:
		return "near-round";
	case SHAPE_OVAL:
		return "oval";
	case SHAPE_BUTTON:
		return "button";
	case SHAPE_DROP:
		return "drop";
	case SHAPE_SEMI_BAROQUE:
		return "semi-baroque";
	case SHAPE_BAROQUE:
		return "baroque";
	}
	return "unknown";
}

void vision_params_default(struct vision_params *params)
{
	params->mm_per_px = 0;
	params->background_level = 0.05;
	params->min_diameter_px = 20;
	params->polarity = VISION_BRIGHT_ON_DARK;
}

static int image_ok(const struct image *img)
{
	return img && img->pixels && img->width > 0 && img->height > 0 &&
	       img->width <= IMAGE_MAX_SIZE && img->height <= IMAGE_MAX_SIZE &&
	       (img->channels == 1 || img->channels == 3 || img->channels == 4);
}

static int params_ok(const struct vision_params *p)
{
	return p && isfinite(p->mm_per_px) && p->mm_per_px >= 0 &&
	       isfinite(p->background_level) && p->background_level < 1 &&
	       isfinite(p->min_diameter_px) && p->min_diameter_px >= 0 &&
	       (p->polarity == VISION_BRIGHT_ON_DARK || p->polarity == VISION_DARK_ON_BRIGHT);
}

/*
 * GIA's shape classes from one silhouette. Thresholds (roundness = minor/major; irregularity =
 * RMS outline deviation from the fitted ellipse / mean radius; asymmetry = largest |skewness|
 * of the silhouette), checked in this order:
 *   irregularity >= 0.04                       baroque (noticeably irregular)
 *   asymmetry >= 0.015 within 20 deg of the    drop (elongated and skewed along its length)
 *   major axis, roundness < 0.94
 *   irregularity >= 0.012                      semi-baroque (slightly irregular)
 *   asymmetry >= 0.015                         drop, or button when the skew lies across the
 *                                              short axis (>= 45 deg from the major axis) of an
 *                                              outline with roundness < 0.94 (a dome seen from
 *                                              the side: one flat face)
 *   roundness >= 0.98                          round (axes within 2 %, the trade's tolerance)
 *   roundness >= 0.94                          near-round
 *   otherwise                                  oval (a symmetric elongated outline; a symmetric
 *                                              flattened button seen edge-on looks the same in
 *                                              one view, so it is reported as oval too)
 * Calibrated on core/render silhouettes at 120 px: clean ellipses and spheres measure
 * irregularity <= 0.005 and asymmetry <= 0.003; a drop of axis ratio 1.3 and taper 0.3 has
 * asymmetry 0.019 (irregularity 0.010); baroque relief 0.1 gives irregularity 0.014, relief
 * 0.25 gives 0.047. Tapers on a near-sphere mostly shift it (second-order asymmetry): a drop
 * of ratio 1 and taper 0.3 reads near-round.
 */
#define SHAPE_BAROQUE_IRREGULARITY 0.04
#define SHAPE_SEMI_BAROQUE_IRREGULARITY 0.012
#define SHAPE_DROP_ASYMMETRY 0.015
#define SHAPE_ROUND_ROUNDNESS 0.98
#define SHAPE_NEAR_ROUND_ROUNDNESS 0.94

enum pearl_shape_class vision_shape_classify(double roundness, double irregularity,
					     double asymmetry, double asymmetry_to_major_deg)
{
	double across = fabs(fmod(asymmetry_to_major_deg, 180.0));

	if (across > 90)
		across = 180 - across;
	if (irregularity >= SHAPE_BAROQUE_IRREGULARITY)
		return SHAPE_BAROQUE;
	/* an elongated outline skewed along its length: a drop, whose taper the ellipse fit
	 * does not follow (so its irregularity alone could read semi-baroque) */
	if (asymmetry >= SHAPE_DROP_ASYMMETRY && across <= 20 &&
	    roundness < SHAPE_NEAR_ROUND_ROUNDNESS)
		return SHAPE_DROP;
	if (irregularity >= SHAPE_SEMI_BAROQUE_IRREGULARITY)
		return SHAPE_SEMI_BAROQUE;
	if (asymmetry >= SHAPE_DROP_ASYMMETRY) {
		if (roundness < SHAPE_NEAR_ROUND_ROUNDNESS && across >= 45)
			return SHAPE_BUTTON;
		return SHAPE_DROP;
	}
	if (roundness >= SHAPE_ROUND_ROUNDNESS)
		return SHAPE_ROUND;
	if (roundness >= SHAPE_NEAR_ROUND_ROUNDNESS)
		return SHAPE_NEAR_ROUND;
	return SHAPE_OVAL;
}

/* CIELAB of a linear sRGB colour, relative to the project's D65 white (as firmware does). */
static void rgb_to_lab(const double rgb[3], double lab[3])
{
	double xyz[3], white[3];

	colour_srgb_linear_to_xyz(rgb, xyz);
	colour_d65_white_xyz(white);
	colour_xyz_to_lab(xyz, white, lab);
}

int vision_measure(const struct image *frame, const struct vision_params *params,
		   struct pearl_measurement *m)
{
	return vision_measure_pair(frame, frame, params, m);
}

int vision_measure_pair(const struct image *frame, const struct image *colour_frame,
			const struct vision_params *params, struct pearl_measurement *m)
{
	struct vision_cv_blob b;
	double to_mm;
	int err;

	if (!m)
		return -EINVAL;
	memset(m, 0, sizeof(*m));
	if (!image_ok(frame) || !image_ok(colour_frame) || !params_ok(params) ||
	    colour_frame->width != frame->width || colour_frame->height != frame->height)
		return -EINVAL;
	err = vision_cv_measure_pair(frame->pixels, frame->width, frame->height,
				     frame->channels, colour_frame->pixels,
				     colour_frame->channels, params->background_level,
				     params->polarity == VISION_DARK_ON_BRIGHT,
				     params->min_diameter_px, &b);
	if (err)
		return err;
	m->pearl_count = b.blob_count;
	if (!(b.area_px > 0))
		return 0;

	m->touches_edge = b.touches_edge;
	m->centre_px[0] = b.centre[0];
	m->centre_px[1] = b.centre[1];
	m->diameter_px = 2 * sqrt(b.area_px / M_PI);
	m->major_px = b.major;
	m->minor_px = b.minor;
	to_mm = params->mm_per_px;
	m->diameter_mm = m->diameter_px * to_mm;
	m->major_mm = m->major_px * to_mm;
	m->minor_mm = m->minor_px * to_mm;
	m->roundness = b.major > 0 ? b.minor / b.major : 0;
	m->outline_irregularity = b.irregularity;
	m->orientation_deg = b.orientation_rad * 180 / M_PI;
	m->asymmetry = b.asymmetry;
	m->shape = vision_shape_classify(m->roundness, m->outline_irregularity, m->asymmetry,
					 (b.asymmetry_rad - b.orientation_rad) * 180 / M_PI);
	rgb_to_lab(b.mean_rgb, m->mean_lab);
	m->highlight_fraction = b.highlight_fraction;
	m->saturated_fraction = b.saturated_fraction;
	m->sharpness = b.sharpness;
	return 0;
}

int vision_calibrate_scale(const struct image *frame_of_reference_ball, double ball_diameter_mm,
			   const struct vision_params *p, double *mm_per_px)
{
	struct vision_params q;
	struct pearl_measurement m;
	int err;

	if (!mm_per_px || !p || !isfinite(ball_diameter_mm) || !(ball_diameter_mm > 0))
		return -EINVAL;
	*mm_per_px = 0;
	q = *p;
	q.mm_per_px = 0;
	err = vision_measure(frame_of_reference_ball, &q, &m);
	if (err)
		return err;
	if (m.pearl_count != 1 || m.touches_edge || !(m.diameter_px > 0))
		return -ENOENT;
	*mm_per_px = ball_diameter_mm / m.diameter_px;
	return 0;
}

int vision_flat_field(const struct image *white_frame, struct image *gain_map)
{
	const struct image *w = white_frame;
	size_t n, i;
	int err, c;

	if (!gain_map)
		return -EINVAL;
	memset(gain_map, 0, sizeof(*gain_map));
	if (!image_ok(w))
		return -EINVAL;
	err = image_init(gain_map, w->width, w->height, w->channels);
	if (err)
		return err;
	n = (size_t)w->width * (size_t)w->height;
	memcpy(gain_map->pixels, w->pixels, n * (size_t)w->channels * sizeof(float));

	for (c = 0; c < w->channels; c++) {
		double sum = 0, mean;

		for (i = 0; i < n; i++)
			sum += w->pixels[i * w->channels + c];
		mean = sum / (double)n;
		if (!isfinite(mean) || !(mean > 0)) {
			err = -EINVAL;
			goto out_free_map;
		}
		for (i = 0; i < n; i++) {
			float *g = &gain_map->pixels[i * w->channels + c];

			*g = *g > mean * 1e-3 ? (float)(mean / *g) : 0.0f;
		}
	}
	return 0;

out_free_map:
	image_free(gain_map);
	return err;
}

void vision_apply_flat_field(struct image *frame, const struct image *gain_map)
{
	size_t n, i;
	int c, colours;

	if (!image_ok(frame) || !image_ok(gain_map) || frame->width != gain_map->width ||
	    frame->height != gain_map->height ||
	    (gain_map->channels != 1 && gain_map->channels != frame->channels))
		return;
	n = (size_t)frame->width * (size_t)frame->height;
	colours = frame->channels == 4 ? 3 : frame->channels;
	for (i = 0; i < n; i++) {
		float *p = &frame->pixels[i * frame->channels];
		const float *g = &gain_map->pixels[i * gain_map->channels];

		for (c = 0; c < colours; c++)
			p[c] *= g[gain_map->channels == 1 ? 0 : c];
	}
}
