/* Private to core/vision.c: the OpenCV shim (core/vision_cv.cpp). Plain C types only; no
 * exception crosses it. Pixels are row-major, top row first, channels interleaved (1 grey,
 * 3 RGB, 4 RGBA with alpha ignored), linear. */
#ifndef PEARLRIG_VISION_CV_H
#define PEARLRIG_VISION_CV_H

#ifdef __cplusplus
extern "C" {
#endif

/* What the shim finds about the largest pearl-sized blob. Coordinates: x right, y down,
 * pixel centres at +0.5. All zero when blob_count is 0. */
struct vision_cv_blob {
	int blob_count;           /* blobs with an equivalent diameter >= min_diameter_px */
	int touches_edge;         /* the blob reaches the outermost two rows or columns */
	double area_px;           /* soft (partial-coverage) area, px² */
	double centre[2];         /* centroid of the soft mask */
	double major, minor;      /* full axes of the fitted ellipse, scaled to the soft area */
	double orientation_rad;   /* of the major axis, from x toward y, in [0, π) */
	double irregularity;      /* RMS radial deviation from the ellipse / mean radius */
	double asymmetry;         /* largest |skewness| of the soft mask along any direction */
	double asymmetry_rad;     /* the direction of that skewness, from x toward y, [0, π) */
	double mean_rgb[3];       /* mean over the pearl's interior (grey: all three equal) */
	double highlight_fraction; /* share of blob pixels whose largest channel > 0.95 */
	double saturated_fraction; /* ... >= 0.999 */
	double sharpness;         /* variance of the Laplacian of luminance over the blob + 1 px */
};

/* Segment `pixels` (luminance > threshold, or Otsu when threshold <= 0; with dark_on_bright a
 * silhouette: luminance < threshold, the soft coverage measured on 1 − luminance), clean up
 * (open 3×3, close 5×5), find the blobs and measure the largest: its outline (soft mask,
 * area, centre, ellipse, shape) from `pixels`; mean_rgb, the highlight shares and the
 * sharpness from `colour_pixels` (colour_channels 1, 3 or 4; the same width and height: one
 * camera pose) over that blob and its interior. Pass the same frame twice for one frame.
 * Returns 0, -EINVAL (bad arguments), -ENOMEM, -EIO (any other OpenCV failure). */
int vision_cv_measure_pair(const float *pixels, int width, int height, int channels,
			   const float *colour_pixels, int colour_channels, double threshold,
			   int dark_on_bright, double min_diameter_px,
			   struct vision_cv_blob *out);

#ifdef __cplusplus
}
#endif

#endif
