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

struct vision_params {
	double mm_per_px;          /* from calibration; 0 = unknown (mm fields then 0) */
	double background_level;   /* frames darker than this (0..1 of full scale) are background */
	double min_diameter_px;    /* smaller blobs are dust */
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
};

/* Measure the pearl in a linear RGB frame. Returns 0 (see pearl_count: 0 or > 1 means the
 * frame is not usable, and the fields describe the largest blob), -EINVAL, -ENOMEM. */
int vision_measure(const struct image *frame, const struct vision_params *params,
		   struct pearl_measurement *m);

#endif
