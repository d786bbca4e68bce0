/* Finding and measuring a pearl in a frame (OpenCV behind core/vision_cv.cpp). */
#ifndef PEARLRIG_VISION_H
#define PEARLRIG_VISION_H

#include <stddef.h>

#include "image.h"

/* GIA's shape classes. */
enum pearl_shape_class {
	SHAPE_ROUND,
	SHAPE_NEAR_ROUND,
	SHAPE_OVAL,
	SHAPE_BUTTON,
	SHAPE_DROP,
	SHAPE_SEMI_BAROQUE,
	SHAPE_BAROQUE,
};

const char *vision_shape_name(enum pearl_shape_class shape);

/* How the pearl stands out from the background of the frame its outline is measured in. */
enum vision_polarity {
	VISION_BRIGHT_ON_DARK,     /* front lit against a dark enclosure (the default, 0) */
	VISION_DARK_ON_BRIGHT,     /* a silhouette against a backlight */
};

struct vision_params {
	double mm_per_px;          /* from calibration; 0 = unknown (mm fields then 0) */
	double background_level;   /* the level between background and pearl, 0..1 of full
				    * scale: bright on dark, darker pixels are background; dark
				    * on bright, brighter pixels are; <= 0: Otsu's threshold */
	double min_diameter_px;    /* smaller blobs are dust */
	/* added: VISION_BRIGHT_ON_DARK (0) unless set */
	enum vision_polarity polarity;
};

void vision_params_default(struct vision_params *params);

struct pearl_measurement {
	int pearl_count;           /* blobs of pearl size found (1 = usable) */
	int touches_edge;          /* the pearl is cut by the frame edge */
	double centre_px[2];       /* x right, y down, pixel centres at +0.5 */
	double diameter_px;        /* equivalent diameter from the area */
	double major_px, minor_px; /* fitted ellipse axes */
	double diameter_mm, major_mm, minor_mm;
	double roundness;          /* minor / major, 1 for a circle */
	double outline_irregularity; /* RMS radial deviation from the ellipse / mean radius */
	enum pearl_shape_class shape;
	double mean_lab[3];        /* CIELAB of the pearl's pixels (frame taken as linear sRGB) */
	double highlight_fraction; /* share of pearl pixels above 0.95 of full scale */
	double saturated_fraction; /* share at or above 0.999 */
	double sharpness;          /* variance of the Laplacian inside the pearl */
	double orientation_deg;    /* of the major axis, from x (right) toward y (down), [0, 180) */
	double asymmetry;          /* largest |skewness| of the silhouette along any direction
				    * (0 for an ellipse; drops and domed buttons are skewed) */
};

/* Measure the pearl in a linear RGB frame (1, 3 or 4 channels; alpha ignored), segmented with
 * params->polarity (the colour fields of a silhouette describe the silhouette: take them from
 * a front-lit frame with vision_measure_pair). Returns 0 (see
 * pearl_count: 0 or > 1 means the frame is not usable, and the fields describe the largest
 * blob; all zero when there is none), -EINVAL, -ENOMEM, -EIO (an OpenCV failure). mean_lab is
 * the Lab of the mean linear colour of the interior (edge pixels excluded), relative to
 * colour_d65_white_xyz. Safe from several threads (work buffers are per thread). */
int vision_measure(const struct image *frame, const struct vision_params *params,
		   struct pearl_measurement *m);

/* The outline (pearl_count, touches_edge, centre, diameter, axes, roundness, irregularity,
 * orientation, asymmetry, shape) from outline_frame, segmented with params->polarity, and
 * mean_lab, the highlight and saturated shares and sharpness from colour_frame over that
 * outline: two frames of one camera pose, e.g. a backlit silhouette and a front-lit view.
 * They must have the same width and height (channels 1, 3 or 4 each); else -EINVAL. With
 * one frame for both it is vision_measure. Same returns and thread safety as vision_measure. */
int vision_measure_pair(const struct image *outline_frame, const struct image *colour_frame,
			const struct vision_params *params, struct pearl_measurement *m);

/* The shape class from the silhouette's roundness, irregularity and asymmetry, and the angle
 * (degrees) between the direction of that asymmetry and the major axis; thresholds in
 * core/vision.c. */
enum pearl_shape_class vision_shape_classify(double roundness, double irregularity,
					     double asymmetry, double asymmetry_to_major_deg);

/* mm per pixel from a frame of a reference ball of known diameter (params->mm_per_px is
 * ignored; params->polarity as the pearls will be measured). Returns 0, -EINVAL (bad arguments), -ENOENT (not exactly one ball whole in the
 * frame), -ENOMEM, -EIO. */
int vision_calibrate_scale(const struct image *frame_of_reference_ball, double ball_diameter_mm,
			   const struct vision_params *p, double *mm_per_px);

/* A flat-field gain map from a frame of a uniform white target: per channel, the channel's
 * mean over the frame divided by the target at each pixel (not smoothed, so fixed-pattern
 * pixel response is corrected too; average several white frames to keep noise out), so that
 * multiplying by it makes the target flat at its mean. Pixels darker than 1/1000 of the mean
 * get gain 0 (dead). gain_map is allocated here (the white frame's size and channels; the
 * caller frees it with image_free). Returns 0, -EINVAL (bad frame, a channel with no light),
 * -ENOMEM. */
int vision_flat_field(const struct image *white_frame, struct image *gain_map);
/* Multiply frame by the gain map in place. The map must have the frame's size and either its
 * channel count or 1 channel (alpha is never touched); otherwise frame is left unchanged. */
void vision_apply_flat_field(struct image *frame, const struct image *gain_map);

#endif
