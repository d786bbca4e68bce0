/* The compression error of a baseline JPEG, estimated from the file itself (libjpeg): its
 * quantisation tables, its chroma sampling and its decoded DCT coefficients give, per 8 × 8
 * block of each YCbCr plane, the error variance of every coefficient; the orthonormal DCT
 * carries it to the pixels, the YCbCr → RGB matrix to the RGB codes and the sRGB curve's
 * slope at the decoded code to the linear frame values the fit reads (docs/model.md,
 * "JPEG's compression error"). */
#ifndef PEARLRIG_JPEG_ERROR_H
#define PEARLRIG_JPEG_ERROR_H

#include <stddef.h>
#include <stdint.h>

struct jpeg_error {
	int width, height;   /* the decoded image's */
	int components;      /* 1 (grey) or 3 (YCbCr) */
	int step_x[3], step_y[3]; /* full-resolution pixels per sample of each plane (1 or 2) */
	int blocks_w[3], blocks_h[3];
	float *coef_var[3];  /* per block (row-major) the 64 coefficients' error variances,
			      * natural order, in code² (8-bit code units) */
	uint64_t *zero_mask[3]; /* per block, bit k: coefficient k was decoded as zero */
	float *slope;        /* per pixel and RGB channel: d(linear value) / d(code) */
	/* an optional gain the caller's frames were multiplied by after decoding (a flat
	 * field: 1 or 3 channels, the image's size; not owned; NULL = none) */
	const float *gain;
	int gain_channels;
	/* how coarse the compression is: the luma table's steps over the JPEG standard's example
	 * table (ITU-T T.81, Annex K.1), their median; IJG's quality Q scales that table by
	 * 5000 / Q % below 50 and (200 − 2 Q) % from 50, so 1 at Q 50, 0.3 at 85, 0.1 at 95 */
	double luma_scale;
};

/* Estimate the error of the JPEG of `len` bytes at `data`. Returns 0, -EINVAL (not a JPEG
 * libjpeg reads, or not baseline-coded YCbCr/grey; err says why, without a file name: the
 * caller names the file), -ENOMEM. On success free with jpeg_error_free. */
int jpeg_error_from_memory(const void *data, size_t len, struct jpeg_error *e, char *err,
			   size_t err_len);
void jpeg_error_free(struct jpeg_error *e);

/* The luma_scale IJG's libjpeg (and so OpenCV's encoder) gives quality q in 1..100: 50 / q
 * below 50, 2 − q / 50 from 50 (before its steps are rounded). */
double jpeg_error_ijg_scale(int quality);

/* The variance of the compression error of the mean over the ds × ds full-resolution pixels
 * from (x, y), per RGB channel, in linear frame units² (times the gain²) when `linear`, else
 * in 8-bit code² of the decoded RGB. Errors within a block are summed as the correlated sums
 * they are (each coefficient's basis function averaged over the window), those of different
 * blocks and coefficients as independent. noise (may be NULL: none) is the sensor noise
 * variance of one full-resolution pixel per channel, in the same units, which the fit's noise
 * model counts already: a coefficient decoded as zero lost that noise with the signal, so its
 * share is E[c²|0] − 2σ² (the result is never below 0: the noise model alone). The window
 * must lie in the image. */
void jpeg_error_window(const struct jpeg_error *e, int x, int y, int ds,
		       const double noise[3], int linear, double var[3]);

/* jpeg_error_window for the many windows of one region at one ds, each plane's part the
 * sensor noise does not change (its coefficient sums and roundings) made once per block of
 * like content (the same zero mask and coefficient variances) and window position in it,
 * the rest per window: the same results, bit for bit. For ds 1, 2, 4 or 8 and windows at
 * multiples of ds; any other window is made afresh. The caller's own (one thread; e must
 * outlive it). */
struct jpeg_error_plane_memo {
	int bx0, by0, bw, bh;  /* the region's blocks of the plane */
	int gx, gy, nx, npos;  /* pixels a window position, positions a row, a block */
	int classes, hash_mask;
	int *block_class;      /* per region block its class, −1 not yet seen */
	int *hash;             /* the classes by zero mask (open addressing), −1 empty */
	int *class_block;      /* a block of each class (its index in the plane) */
	double *terms;         /* per class and position: the plane's variance, zero weight */
	unsigned char *state;  /* per class and position: 0 the sums alone, else 1 + flat */
	double a2[8][8], bv[8][8]; /* per position the basis' column sums², row means */
};

struct jpeg_error_windows {
	const struct jpeg_error *e;
	int ds, ready;
	struct jpeg_error_plane_memo plane[3];
};

/* For the windows of e at ds within the width × height full-resolution pixels from (x, y)
 * (any window outside it is made afresh). Without the memory the windows are all made
 * afresh: the same results. */
void jpeg_error_windows_init(struct jpeg_error_windows *w, const struct jpeg_error *e, int ds,
			     int x, int y, int width, int height);
/* jpeg_error_window(w->e, x, y, w->ds, noise, linear, var) */
void jpeg_error_windows_get(struct jpeg_error_windows *w, int x, int y, const double noise[3],
			    int linear, double var[3]);
void jpeg_error_windows_free(struct jpeg_error_windows *w);

/* The 8-point orthonormal DCT-II basis a_u(x) = c(u)/2 cos((2x + 1) u π / 16), c(0) = 1/√2,
 * else 1: the JPEG DCT's, whose 2-D basis is a_u(x) a_v(y). */
double jpeg_error_basis(int u, int x);

/* A coefficient's quantisation error variance under a Laplacian of scale b for the true
 * value, step q: for a coefficient decoded as zero (|c| < q/2) the truncated Laplacian's
 * second moment; for one decoded non-zero, the mean square distance to the bin's centre of an
 * exponential density across the bin. b = ∞ gives q²/12 for both. */
double jpeg_error_zero_bin(double q, double b);
double jpeg_error_nonzero_bin(double q, double b);

/* E[round(e)²] for e ~ N(0, var): the error of a value rounded to a whole code whose exact
 * value was a whole code (var + 1/12 for a large var, 0 for var → 0). */
double jpeg_error_rounded(double var);

#endif
