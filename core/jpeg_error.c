/* JPEG's compression error from the file's own tables and coefficients (jpeg_error.h).
 *
 * The model (docs/model.md, "JPEG's compression error"). The encoder rounds each DCT
 * coefficient c to the nearest multiple of its step q and the decoder puts back that multiple,
 * so the error of a coefficient is c less its bin's centre, within ±q/2. How it spreads over
 * the bin depends on the density of c there: the coefficients of one plane and frequency are
 * taken as Laplacian of scale b, estimated from the share of blocks where that coefficient was
 * decoded non-zero, P(|c| > q/2) = exp(−q/(2b)) (maximum likelihood), in pools of blocks of
 * like activity (POOLS), so a dark background's zeros do not make the pearl's coefficients
 * look small. Given b, a coefficient decoded as zero has the truncated Laplacian's second
 * moment (≤ q²/12, far less at a frequency that is almost never non-zero) and one decoded
 * non-zero the exponential's mean square distance to its bin's centre (q²/12 for a flat
 * density, up to q²/4 where the density falls steeply across the bin). The luma's DC is
 * q²/12 (the level: flat on the scale of q). The DCT is orthonormal, so coefficient errors
 * (independent) reach a pixel as Σ σ²_uv (a_u(x) a_v(y))², and the mean of a window of pixels
 * as Σ σ²_uv (mean of the basis over the window)² — not the pixel variance over the window's
 * size: a block's errors are correlated. The 8-bit roundings around the DCT are in
 * plane_terms, the sensor noise a zero coefficient removed in window_variance; a region's
 * windows (jpeg_error_windows) make plane_terms once per block content and position. */
#include "jpeg_error.h"

#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <jpeglib.h>

struct jerr_mgr {
	struct jpeg_error_mgr pub;
	jmp_buf jump;
	char message[JMSG_LENGTH_MAX];
};

static void jerr_exit(j_common_ptr cinfo)
{
	struct jerr_mgr *m = (struct jerr_mgr *)cinfo->err;

	m->pub.format_message(cinfo, m->message);
	longjmp(m->jump, 1);
}

/* nothing printed; a warning (level −1: corrupt or truncated data, which libjpeg fills in)
 * is counted, and read_coefficients refuses the file for it */
static void jerr_quiet(j_common_ptr cinfo, int level)
{
	if (level < 0)
		cinfo->err->num_warnings++;
}

/* a_u(x) = c(u)/2 cos((2x + 1) u π / 16), c(0) = 1/√2, to 17 digits (test_jpeg_error checks
 * it against the cosine and for orthonormality) */
static const double basis[8][8] = {
	{ 0.35355339059327379, 0.35355339059327379, 0.35355339059327379, 0.35355339059327379,
	  0.35355339059327379, 0.35355339059327379, 0.35355339059327379, 0.35355339059327379 },
	{ 0.49039264020161522, 0.41573480615127262, 0.27778511650980114, 0.097545161008064166,
	  -0.097545161008064096, -0.27778511650980098, -0.41573480615127267, -0.49039264020161522 },
	{ 0.46193976625564337, 0.19134171618254492, -0.19134171618254486, -0.46193976625564337,
	  -0.46193976625564342, -0.19134171618254517, 0.191341716182545, 0.46193976625564326 },
	{ 0.41573480615127262, -0.097545161008064096, -0.49039264020161522, -0.27778511650980109,
	  0.27778511650980092, 0.49039264020161522, 0.097545161008064388, -0.41573480615127256 },
	{ 0.35355339059327379, -0.35355339059327373, -0.35355339059327384, 0.35355339059327368,
	  0.35355339059327384, -0.35355339059327334, -0.35355339059327356, 0.35355339059327329 },
	{ 0.27778511650980114, -0.49039264020161522, 0.097545161008064152, 0.41573480615127273,
	  -0.41573480615127256, -0.097545161008064013, 0.49039264020161533, -0.27778511650980076 },
	{ 0.19134171618254492, -0.46193976625564342, 0.46193976625564326, -0.19134171618254495,
	  -0.19134171618254528, 0.46193976625564337, -0.4619397662556432, 0.19134171618254478 },
	{ 0.097545161008064166, -0.27778511650980109, 0.41573480615127273, -0.49039264020161533,
	  0.49039264020161522, -0.41573480615127251, 0.27778511650980076, -0.097545161008064291 },
};

/* cinfo zeroed, its errors to jerr (jerr_exit longjmps to jerr.jump: set it next) */
static void jerr_init(struct jpeg_decompress_struct *cinfo, struct jerr_mgr *jerr)
{
	memset(cinfo, 0, sizeof(*cinfo));
	cinfo->err = jpeg_std_error(&jerr->pub);
	jerr->pub.error_exit = jerr_exit;
	jerr->pub.emit_message = jerr_quiet;
}

double jpeg_error_basis(int u, int x)
{
	return basis[u & 7][x & 7];
}

double jpeg_error_zero_bin(double q, double b)
{
	double h = 0.5 * q, t;

	if (!(b > 0))
		return 0;
	t = h / b;
	if (t < 1e-3)
		return h * h / 3;
	/* E[c² | |c| < h] for density ∝ exp(−|c|/b): b² (2 − e^−t (t² + 2t + 2)) / (1 − e^−t) */
	return b * b * (2 - exp(-t) * (t * t + 2 * t + 2)) / -expm1(-t);
}

double jpeg_error_nonzero_bin(double q, double b)
{
	double h = 0.5 * q, s;

	if (!(b > 0))
		return h * h; /* all the mass at the bin's inner edge */
	s = h / b;
	if (s < 1e-3)
		return h * h / 3;
	/* E[u²], u ∈ [−h, h] with density ∝ exp(−u/b): h² (1 − 2 coth(s)/s + 2/s²) */
	return h * h * (1 - 2 / (s * tanh(s)) + 2 / (s * s));
}

void jpeg_error_free(struct jpeg_error *e)
{
	if (!e)
		return;
	for (int c = 0; c < 3; c++) {
		free(e->coef_var[c]);
		free(e->zero_mask[c]);
	}
	free(e->slope);
	memset(e, 0, sizeof(*e));
}

/* d(linear)/d(code) of image_read_8bit's decoding, colour_srgb_decode(code / 255) */
static float srgb_slope(int code)
{
	double v = code / 255.0;

	if (v <= 0.04045)
		return (float)(1 / (12.92 * 255));
	return (float)(2.4 / 1.055 * pow((v + 0.055) / 1.055, 1.4) / 255);
}

static int decode_slope(const void *data, size_t len, struct jpeg_error *e, char *err,
			size_t err_len)
{
	struct jpeg_decompress_struct cinfo;
	struct jerr_mgr jerr;
	unsigned char *volatile row = NULL;
	volatile int ret = 0;
	float slope[256]; /* srgb_slope of each code */

	for (int k = 0; k < 256; k++)
		slope[k] = srgb_slope(k);
	jerr_init(&cinfo, &jerr);
	if (setjmp(jerr.jump)) {
		snprintf(err, err_len, "libjpeg: %s", jerr.message);
		jpeg_destroy_decompress(&cinfo);
		free(row);
		return -EINVAL;
	}
	jpeg_create_decompress(&cinfo);
	jpeg_mem_src(&cinfo, (const unsigned char *)data, (unsigned long)len);
	jpeg_read_header(&cinfo, TRUE);
	cinfo.out_color_space = e->components == 1 ? JCS_GRAYSCALE : JCS_RGB;
	jpeg_start_decompress(&cinfo);
	row = malloc((size_t)cinfo.output_width * (size_t)cinfo.output_components);
	e->slope = malloc((size_t)e->width * (size_t)e->height * 3 * sizeof(float));
	if (!row || !e->slope) {
		ret = -ENOMEM;
		goto out;
	}
	while (cinfo.output_scanline < cinfo.output_height) {
		JSAMPROW rows[1] = { row };
		int y = (int)cinfo.output_scanline;

		jpeg_read_scanlines(&cinfo, rows, 1);
		for (int x = 0; x < e->width; x++)
			for (int c = 0; c < 3; c++)
				e->slope[((size_t)y * e->width + x) * 3 + c] = slope[
					row[(size_t)x * cinfo.output_components +
					    (cinfo.output_components == 1 ? 0 : c)]];
	}
	jpeg_finish_decompress(&cinfo);
out:
	jpeg_destroy_decompress(&cinfo);
	free(row);
	return ret;
}

/* blocks pooled by how many AC coefficients are non-zero: 0, 1-2, 3-9, 10 or more */
#define POOLS 4

/* ITU-T T.81 Annex K.1: the luminance table, natural order (libjpeg's quantval order) */
static const unsigned char annex_k_luma[DCTSIZE2] = {
	16, 11, 10, 16, 24, 40, 51, 61,		12, 12, 14, 19, 26, 58, 60, 55,
	14, 13, 16, 24, 40, 57, 69, 56,		14, 17, 22, 29, 51, 87, 80, 62,
	18, 22, 37, 56, 68, 109, 103, 77,	24, 35, 55, 64, 81, 104, 113, 92,
	49, 64, 78, 87, 103, 121, 120, 101,	72, 92, 95, 98, 112, 100, 103, 99
};

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;

	return (x > y) - (x < y);
}

double jpeg_error_ijg_scale(int quality)
{
	return quality < 50 ? 50.0 / quality : 2 - quality / 50.0;
}

/* jpeg_error.luma_scale of a luma table: the median of its 64 steps over Annex K's */
static double table_scale(const UINT16 *quant)
{
	double r[DCTSIZE2];

	for (int k = 0; k < DCTSIZE2; k++)
		r[k] = quant[k] / (double)annex_k_luma[k];
	qsort(r, DCTSIZE2, sizeof(r[0]), cmp_double);
	return 0.5 * (r[DCTSIZE2 / 2 - 1] + r[DCTSIZE2 / 2]);
}

/* The Laplacian scale b of each AC frequency of one pool of n blocks, nz[k] of which had it
 * non-zero: the maximum-likelihood value from P(|c| > q/2) = exp(−q/(2b)),
 * b = q / (2 ln(n/nz)); none non-zero gives b = 0 (the coefficient taken as zero: no error),
 * all non-zero the flat density (n/nz taken as n/(n − ½)). */
static void laplacian_scales(long n, const long nz[64], const UINT16 *quant, double b[64])
{
	for (int k = 0; k < 64; k++) {
		double p = nz[k] < n ? (double)nz[k] / n : (n - 0.5) / n;

		b[k] = n > 0 && nz[k] > 0 ? 0.5 * quant[k] / -log(p) : 0;
	}
}

/* libjpeg's reading of the coefficients, its errors longjmp'd to here; everything the
 * handler reads lives in memory (no local is changed after the setjmp) */
static int read_coefficients(const void *data, size_t len, struct jpeg_error *e, char *err,
			     size_t err_len);

int jpeg_error_from_memory(const void *data, size_t len, struct jpeg_error *e, char *err,
			   size_t err_len)
{
	char dummy[1];
	int ret;

	if (!err || !err_len) {
		err = dummy;
		err_len = sizeof(dummy);
	}
	memset(e, 0, sizeof(*e));
	if (!data || len < 4 || len > 0x7fffffffu) {
		snprintf(err, err_len, "no JPEG data");
		return -EINVAL;
	}
	ret = read_coefficients(data, len, e, err, err_len);
	if (!ret)
		ret = decode_slope(data, len, e, err, err_len);
	if (ret)
		jpeg_error_free(e);
	return ret;
}

static int read_coefficients(const void *data, size_t len, struct jpeg_error *e, char *err,
			     size_t err_len)
{
	struct jpeg_decompress_struct cinfo;
	struct jerr_mgr jerr;
	jvirt_barray_ptr *coefs;
	volatile int ret = 0;
	volatile int hmax = 1, vmax = 1;

	jerr_init(&cinfo, &jerr);
	if (setjmp(jerr.jump)) {
		snprintf(err, err_len, "libjpeg: %s", jerr.message);
		jpeg_destroy_decompress(&cinfo);
		return -EINVAL;
	}
	jpeg_create_decompress(&cinfo);
	jpeg_mem_src(&cinfo, (const unsigned char *)data, (unsigned long)len);
	jpeg_read_header(&cinfo, TRUE);
	if (!(cinfo.jpeg_color_space == JCS_YCbCr && cinfo.num_components == 3) &&
	    !(cinfo.jpeg_color_space == JCS_GRAYSCALE && cinfo.num_components == 1)) {
		snprintf(err, err_len, "not a YCbCr or grey JPEG (%d components, colour space %d)",
			 cinfo.num_components, (int)cinfo.jpeg_color_space);
		ret = -EINVAL;
		goto out;
	}
	coefs = jpeg_read_coefficients(&cinfo);
	if (jerr.pub.num_warnings > 0) {
		snprintf(err, err_len, "corrupt or truncated JPEG data");
		ret = -EINVAL;
		goto out;
	}
	e->width = (int)cinfo.image_width;
	e->height = (int)cinfo.image_height;
	e->components = cinfo.num_components;
	for (int ci = 0; ci < e->components; ci++) {
		hmax = cinfo.comp_info[ci].h_samp_factor > hmax ? cinfo.comp_info[ci].h_samp_factor :
								  hmax;
		vmax = cinfo.comp_info[ci].v_samp_factor > vmax ? cinfo.comp_info[ci].v_samp_factor :
								  vmax;
	}
	for (int ci = 0; ci < e->components; ci++) {
		jpeg_component_info *comp = &cinfo.comp_info[ci];
		const JQUANT_TBL *qt = comp->quant_table ? comp->quant_table :
				       cinfo.quant_tbl_ptrs[comp->quant_tbl_no];
		int bw = (int)comp->width_in_blocks, bh = (int)comp->height_in_blocks;
		unsigned char *own;
		long n[POOLS] = { 0 }, nz[POOLS][DCTSIZE2];
		/* (the luma's DC is not pooled: below) */
		double b[POOLS][DCTSIZE2];

		if (!qt || hmax % comp->h_samp_factor || vmax % comp->v_samp_factor) {
			snprintf(err, err_len, "component %d: %s", ci, !qt ? "no quantisation table" :
				 "sampling factors this reader does not take");
			ret = -EINVAL;
			goto out;
		}
		if (ci == 0)
			e->luma_scale = table_scale(qt->quantval);
		e->step_x[ci] = hmax / comp->h_samp_factor;
		e->step_y[ci] = vmax / comp->v_samp_factor;
		e->blocks_w[ci] = bw;
		e->blocks_h[ci] = bh;
		e->coef_var[ci] = malloc((size_t)bw * bh * DCTSIZE2 * sizeof(float));
		e->zero_mask[ci] = malloc((size_t)bw * bh * sizeof(uint64_t));
		own = calloc((size_t)bw * bh, 1);
		if (!e->coef_var[ci] || !e->zero_mask[ci] || !own) {
			free(own);
			ret = -ENOMEM;
			goto out;
		}
		/* which coefficients each block has decoded as zero, which blocks have a
		 * non-zero AC coefficient */
		for (int by = 0; by < bh; by++) {
			JBLOCKARRAY rows = cinfo.mem->access_virt_barray((j_common_ptr)&cinfo,
									 coefs[ci], (JDIMENSION)by,
									 1, FALSE);

			for (int bx = 0; bx < bw; bx++) {
				uint64_t zm = 0;

				for (int k = 0; k < DCTSIZE2; k++)
					if (!rows[0][bx][k])
						zm |= (uint64_t)1 << k;
				int count = 64 - __builtin_popcountll(zm | 1);

				e->zero_mask[ci][(size_t)by * bw + bx] = zm;
				own[(size_t)by * bw + bx] = (unsigned char)(count == 0 ? 0 : count <= 2 ? 1 :
									  count <= 9 ? 2 : 3);
			}
		}
		memset(nz, 0, sizeof(nz));
		for (size_t i = 0; i < (size_t)bw * bh; i++) {
			int pool = own[i];

			n[pool]++;
			for (int k = 0; k < DCTSIZE2; k++)
				nz[pool][k] += !(e->zero_mask[ci][i] >> k & 1);
		}
		for (int pool = 0; pool < POOLS; pool++)
			laplacian_scales(n[pool], nz[pool], qt->quantval, b[pool]);
		for (size_t i = 0; i < (size_t)bw * bh; i++) {
			int pool = own[i];
			float *v = e->coef_var[ci] + i * DCTSIZE2;
			uint64_t zm = e->zero_mask[ci][i];
			double q0 = qt->quantval[0];

			/* the luma's DC is the level, flat on the scale of q; a chroma DC is
			 * often exactly zero (grey: Cb = Cr = 128), a density like the AC's */
			v[0] = (float)(q0 * q0 / 12);
			for (int k = ci == 0 ? 1 : 0; k < DCTSIZE2; k++) {
				double q = qt->quantval[k];

				v[k] = (float)(zm >> k & 1 ? jpeg_error_zero_bin(q, b[pool][k]) :
							     jpeg_error_nonzero_bin(q, b[pool][k]));
			}
		}
		free(own);
	}
	jpeg_finish_decompress(&cinfo);
out:
	jpeg_destroy_decompress(&cinfo);
	return ret;
}

/* Σ over the blocks the window covers of Σ_uv σ²_uv (A_u B_v / n)², A_u the sum of a_u over
 * the window's columns in the block (a plane sample counted once per full-resolution pixel it
 * stands for), B_v the same over rows; *zero the same sum with σ² = 1 on the coefficients
 * decoded as zero only */
static double plane_window(const struct jpeg_error *e, int ci, int x, int y, int ds,
			   double *zero, int *all_zero)
{
	int sx = e->step_x[ci], sy = e->step_y[ci];
	int bx0 = x / sx / 8, bx1 = (x + ds - 1) / sx / 8;
	int by0 = y / sy / 8, by1 = (y + ds - 1) / sy / 8;
	double inv_n = 1.0 / ((double)ds * ds), var = 0, z = 0;

	for (int by = by0; by <= by1; by++) {
		double bsum[8] = { 0 };

		for (int py = y; py < y + ds; py++)
			if (py / sy / 8 == by)
				for (int v = 0; v < 8; v++)
					bsum[v] += basis[v][(py / sy) % 8];
		for (int bx = bx0; bx <= bx1; bx++) {
			const float *s;
			uint64_t zm;
			double asum[8] = { 0 };

			if (bx >= e->blocks_w[ci] || by >= e->blocks_h[ci])
				continue;
			s = e->coef_var[ci] + ((size_t)by * e->blocks_w[ci] + bx) * 64;
			zm = e->zero_mask[ci][(size_t)by * e->blocks_w[ci] + bx];
			*all_zero &= zm == ~(uint64_t)0;
			for (int px = x; px < x + ds; px++)
				if (px / sx / 8 == bx)
					for (int u = 0; u < 8; u++)
						asum[u] += basis[u][(px / sx) % 8];
			for (int v = 0; v < 8; v++) {
				double bv = bsum[v] * inv_n, row = 0, zrow = 0;

				for (int u = 0; u < 8; u++) {
					double a2 = asum[u] * asum[u];

					row += s[v * 8 + u] * a2;
					if (zm >> (v * 8 + u) & 1)
						zrow += a2;
				}
				var += row * bv * bv;
				z += zrow * bv * bv;
			}
		}
	}
	*zero = z;
	return var;
}

double jpeg_error_rounded(double var)
{
	double sd = sqrt(var), m = 0;

	if (!(var > 0))
		return 0;
	if (sd > 4)
		return var + 1.0 / 12;
	/* Σ_k k² P(round(e) = k), e ~ N(0, var), to the k beyond which P(|e| > k − 1/2) is
	 * below erfc(9 / √2) ≈ 2·10⁻¹⁹ of the sum's scale (sd ≤ 4: k ≤ 37); each term's upper
	 * erfc is the next one's lower */
	{
		int kmax = (int)ceil(0.5 + 9 * sd);
		double lo = erfc(0.5 / (sd * M_SQRT2));

		for (int k = 1; k <= kmax; k++) {
			double hi = erfc((k + 0.5) / (sd * M_SQRT2));

			m += (double)k * k * (lo - hi);
			lo = hi;
		}
	}
	return m;
}

/* The variance of the window's mean of white noise of variance 1 per sample of plane ci:
 * Σ over the samples the window covers of (pixels on that sample / n)² */
static double plane_white(const struct jpeg_error *e, int ci, int x, int y, int ds)
{
	int sx = e->step_x[ci], sy = e->step_y[ci];
	double n = (double)ds * ds, s = 0;

	for (int py = y / sy; py <= (y + ds - 1) / sy; py++) {
		int rows = (py + 1) * sy < y + ds ? (py + 1) * sy : y + ds;

		rows -= py * sy > y ? py * sy : y;
		for (int px = x / sx; px <= (x + ds - 1) / sx; px++) {
			int cols = (px + 1) * sx < x + ds ? (px + 1) * sx : x + ds;

			cols -= px * sx > x ? px * sx : x;
			s += (rows * cols / n) * (rows * cols / n);
		}
	}
	return s;
}

/* The rest of plane ci's share of the window's variance that the sensor noise does not
 * change, from plane_window's sum v and zero weight z: its compression error in code² with
 * the 8-bit roundings */
static double plane_finish(const struct jpeg_error *e, int ci, int x, int y, int ds, double v,
			   double z, int flat)
{
	int sxy = e->step_x[ci] * e->step_y[ci];
	/* the encoder's 8-bit YCbCr (a chroma sample the rounded mean of rounded pixels,
	 * 1/12 (1 + 1/(sx sy)) code²) reaches only the coefficients kept: Σ_k non-zero of
	 * the window's weights, its white noise's share less the zero part */
	double white = plane_white(e, ci, x, y, ds);
	double enc = (1.0 / 12) * (ci == 0 || sxy == 1 ? 1 : 1 + 1.0 / sxy);
	double px = 1.0 / ((double)ds * ds); /* white noise per pixel: its share */

	v += enc * (white - z);
	/* the decoder rounds each sample to 8 bits, of a value the encoder had as 8 bits: an
	 * error well under half a code rounds back to none (jpeg_error_rounded), the window's
	 * distinct samples independently */
	v += (jpeg_error_rounded(v / white) - v / white) * white;
	/* a subsampled plane's upsampling rounds again, on every pixel, unless it is a
	 * constant 128 */
	if (sxy > 1 && !flat)
		v += px / 12;
	return v;
}

/* The part of plane ci's share of the window's variance that the sensor noise does not
 * change: *pv its compression error in code² (plane_finish), *pz the sum of the window's
 * weights on the coefficients decoded as zero (plane_window), *flat whether every
 * coefficient of the blocks it covers was zero */
static void plane_terms(const struct jpeg_error *e, int ci, int x, int y, int ds, double *pv,
			double *pz, int *flat)
{
	double v;

	*flat = 1; /* every coefficient zero: a chroma plane exactly 128 (grey) */
	v = plane_window(e, ci, x, y, ds, pz, flat);
	*pv = plane_finish(e, ci, x, y, ds, v, *pz, *flat);
}

/* The window's variance per RGB channel from each plane's plane_terms and the sensor noise
 * (jpeg_error_window) */
static void window_variance(const struct jpeg_error *e, int x, int y, int ds,
			    const double pv[3], const double pz[3], const int flat[3],
			    const double noise[3], int linear, double var[3])
{
	/* R, G, B from Y, Cb, Cr (JFIF): squared coefficients; and Y, Cb, Cr from R, G, B */
	static const double m2[3][3] = {
		{ 1, 0, 1.402 * 1.402 },
		{ 1, 0.344136 * 0.344136, 0.714136 * 0.714136 },
		{ 1, 1.772 * 1.772, 0 },
	};
	static const double fwd[3][3] = {
		{ 0.299, 0.587, 0.114 },
		{ -0.168736, -0.331264, 0.5 },
		{ 0.5, -0.418688, -0.081312 },
	};
	double nv[3] = { 0, 0, 0 };
	double slope[3] = { 1, 1, 1 };
	int grey = 1;
	double code_noise[3] = { 0, 0, 0 };

	if (linear)
		for (int c = 0; c < 3; c++) {
			double s = 0;

			for (int j = y; j < y + ds; j++)
				for (int i = x; i < x + ds; i++) {
					size_t at = (size_t)j * e->width + i;
					double g = e->gain ? e->gain[at * e->gain_channels +
								     (e->gain_channels == 1 ? 0 : c)] :
							     1.0;

					s += e->slope[at * 3 + c] * g;
				}
			slope[c] = s / ((double)ds * ds);
		}
	if (noise)
		for (int c = 0; c < 3; c++)
			code_noise[c] = slope[c] > 0 ? noise[c] / (slope[c] * slope[c]) : 0;
	for (int ci = 0; ci < e->components; ci++) {
		/* the sensor noise of one plane sample (white: every coefficient's too), a
		 * subsampled plane's sample the mean of step_x × step_y pixels */
		double sn = 0;

		grey &= ci == 0 || flat[ci];
		for (int c = 0; c < 3; c++)
			sn += (e->components == 1 ? (c == 1) : fwd[ci][c] * fwd[ci][c]) *
			      code_noise[c];
		sn /= e->step_x[ci] * e->step_y[ci];
		/* a coefficient decoded as zero lost the sensor's noise with the signal: the
		 * frame's error there is the signal's part alone, E[c²|0] − σ², and the fit's
		 * noise model already counts σ²: the extra is E[c²|0] − 2σ² */
		nv[ci] = 2 * sn * pz[ci];
	}
	for (int c = 0; c < 3; c++) {
		double v = e->components == 1 ? pv[0] :
			   m2[c][0] * pv[0] + m2[c][1] * pv[1] + m2[c][2] * pv[2];
		double vn = e->components == 1 ? nv[0] :
			    m2[c][0] * nv[0] + m2[c][1] * nv[1] + m2[c][2] * nv[2];

		/* the colour conversion's tables round once per output value (not for grey:
		 * Cb = Cr = 128 add exactly 0) */
		if (e->components == 3 && !grey)
			v += 1.0 / (12.0 * ds * ds);
		v -= vn;
		v *= slope[c] * slope[c];
		/* never below the noise model alone */
		var[c] = v > 0 ? v : 0;
	}
}

void jpeg_error_window(const struct jpeg_error *e, int x, int y, int ds,
		       const double noise[3], int linear, double var[3])
{
	double pv[3] = { 0, 0, 0 }, pz[3] = { 0, 0, 0 };
	int flat[3] = { 1, 1, 1 };

	for (int ci = 0; ci < e->components; ci++)
		plane_terms(e, ci, x, y, ds, &pv[ci], &pz[ci], &flat[ci]);
	window_variance(e, x, y, ds, pv, pz, flat, noise, linear, var);
}

void jpeg_error_windows_free(struct jpeg_error_windows *w)
{
	if (!w)
		return;
	for (int ci = 0; ci < 3; ci++) {
		struct jpeg_error_plane_memo *m = &w->plane[ci];

		free(m->block_class);
		free(m->hash);
		free(m->class_block);
		free(m->terms);
		free(m->state);
	}
	memset(w, 0, sizeof(*w));
}

void jpeg_error_windows_init(struct jpeg_error_windows *w, const struct jpeg_error *e, int ds,
			     int x, int y, int width, int height)
{
	memset(w, 0, sizeof(*w));
	w->e = e;
	w->ds = ds;
	if ((ds != 1 && ds != 2 && ds != 4 && ds != 8) || x < 0 || y < 0 || width <= 0 ||
	    height <= 0)
		return;
	for (int ci = 0; ci < e->components; ci++) {
		struct jpeg_error_plane_memo *m = &w->plane[ci];
		int sx = e->step_x[ci], sy = e->step_y[ci];
		size_t blocks, hsize = 1;

		/* a window at a multiple of ds lies within one block and, when smaller than a
		 * sample, within one sample: steps that are powers of 2 */
		if (sx <= 0 || sy <= 0 || (sx & (sx - 1)) || (sy & (sy - 1)))
			goto fail;
		m->bx0 = x / sx / 8;
		m->by0 = y / sy / 8;
		m->bw = (x + width - 1) / sx / 8 - m->bx0 + 1;
		m->bh = (y + height - 1) / sy / 8 - m->by0 + 1;
		/* a window's position in its block: by sample where the window is within one */
		m->gx = ds > sx ? ds : sx;
		m->gy = ds > sy ? ds : sy;
		m->nx = 8 * sx / m->gx;
		m->npos = m->nx * (8 * sy / m->gy);
		/* plane_window's sums of the basis over a window's columns (squared) and rows
		 * (over the window's size), at each position in the block */
		for (int i = 0; i < m->nx; i++) {
			double asum[8] = { 0 };

			for (int p = 0; p < ds; p++)
				for (int u = 0; u < 8; u++)
					asum[u] += basis[u][(i * m->gx + p) / sx];
			for (int u = 0; u < 8; u++)
				m->a2[i][u] = asum[u] * asum[u];
		}
		for (int j = 0; j < m->npos / m->nx; j++) {
			double bsum[8] = { 0 };

			for (int p = 0; p < ds; p++)
				for (int v = 0; v < 8; v++)
					bsum[v] += basis[v][(j * m->gy + p) / sy];
			for (int v = 0; v < 8; v++)
				m->bv[j][v] = bsum[v] * (1.0 / ((double)ds * ds));
		}
		blocks = (size_t)m->bw * m->bh;
		while (hsize < 2 * blocks)
			hsize *= 2;
		m->hash_mask = (int)hsize - 1;
		m->block_class = malloc(blocks * sizeof(int));
		m->hash = malloc(hsize * sizeof(int));
		m->class_block = malloc(blocks * sizeof(int));
		m->terms = malloc(blocks * m->npos * 2 * sizeof(double));
		m->state = calloc(blocks * m->npos, 1);
		if (!m->block_class || !m->hash || !m->class_block || !m->terms || !m->state)
			goto fail;
		memset(m->block_class, 0xff, blocks * sizeof(int));
		memset(m->hash, 0xff, hsize * sizeof(int));
	}
	w->ready = 1;
	return;
fail:
	jpeg_error_windows_free(w);
	w->e = e;
	w->ds = ds;
}

/* plane_window's sum and zero weight at every position of a block of coefficient variances
 * s and zero mask zm, into t (per position: the two), in plane_window's order: a row's sum
 * over the columns made once for all the positions in that column */
static void class_sums(const struct jpeg_error_plane_memo *m, const float *s, uint64_t zm,
		       double *t)
{
	double row[8][8], zrow[8][8];

	for (int v = 0; v < 8; v++)
		for (int i = 0; i < m->nx; i++) {
			double r = 0, zr = 0;

			for (int u = 0; u < 8; u++) {
				double a2 = m->a2[i][u];

				r += s[v * 8 + u] * a2;
				if (zm >> (v * 8 + u) & 1)
					zr += a2;
			}
			row[v][i] = r;
			zrow[v][i] = zr;
		}
	for (int at = 0; at < m->npos; at++) {
		int i = at % m->nx, j = at / m->nx;
		double var = 0, z = 0;

		for (int v = 0; v < 8; v++) {
			double bv = m->bv[j][v];

			var += row[v][i] * bv * bv;
			z += zrow[v][i] * bv * bv;
		}
		t[2 * at] = var;
		t[2 * at + 1] = z;
	}
}

/* The class of plane ci's block (bx, by) of the region: the first block seen with its zero
 * mask and coefficient variances */
static int block_class(const struct jpeg_error *e, int ci, struct jpeg_error_plane_memo *m,
		       int bx, int by)
{
	int *c = &m->block_class[(size_t)(by - m->by0) * m->bw + (bx - m->bx0)];
	int b = by * e->blocks_w[ci] + bx;
	uint64_t zm = e->zero_mask[ci][b];
	const float *v = e->coef_var[ci] + (size_t)b * 64;
	size_t h;

	if (*c >= 0)
		return *c;
	h = (size_t)((zm * 0x9e3779b97f4a7c15u) >> 32) & (size_t)m->hash_mask;
	for (;; h = (h + 1) & (size_t)m->hash_mask) {
		int k = m->hash[h];

		if (k < 0) {
			k = m->classes++;
			m->hash[h] = k;
			m->class_block[k] = b;
			class_sums(m, v, zm, m->terms + (size_t)k * m->npos * 2);
			return *c = k;
		}
		if (e->zero_mask[ci][m->class_block[k]] == zm &&
		    !memcmp(e->coef_var[ci] + (size_t)m->class_block[k] * 64, v,
			    64 * sizeof(float)))
			return *c = k;
	}
}

void jpeg_error_windows_get(struct jpeg_error_windows *w, int x, int y, const double noise[3],
			    int linear, double var[3])
{
	const struct jpeg_error *e = w->e;
	int ds = w->ds;
	double pv[3] = { 0, 0, 0 }, pz[3] = { 0, 0, 0 };
	int flat[3] = { 1, 1, 1 };

	if (!w->ready || x % ds || y % ds) {
		jpeg_error_window(e, x, y, ds, noise, linear, var);
		return;
	}
	for (int ci = 0; ci < e->components; ci++) {
		struct jpeg_error_plane_memo *m = &w->plane[ci];
		int sx = e->step_x[ci], sy = e->step_y[ci];
		int bx = x / sx / 8, by = y / sy / 8;
		size_t at;

		if (bx < m->bx0 || by < m->by0 || bx >= m->bx0 + m->bw || by >= m->by0 + m->bh ||
		    bx >= e->blocks_w[ci] || by >= e->blocks_h[ci]) {
			plane_terms(e, ci, x, y, ds, &pv[ci], &pz[ci], &flat[ci]);
			continue;
		}
		at = (size_t)block_class(e, ci, m, bx, by) * m->npos +
		     (size_t)(x % (8 * sx) / m->gx + m->nx * (y % (8 * sy) / m->gy));
		if (!m->state[at]) {
			int f = e->zero_mask[ci][(size_t)by * e->blocks_w[ci] + bx] == ~(uint64_t)0;

			m->terms[2 * at] = plane_finish(e, ci, x, y, ds, m->terms[2 * at],
							m->terms[2 * at + 1], f);
			m->state[at] = (unsigned char)(1 + f);
		}
		pv[ci] = m->terms[2 * at];
		pz[ci] = m->terms[2 * at + 1];
		flat[ci] = m->state[at] - 1;
	}
	window_variance(e, x, y, ds, pv, pz, flat, noise, linear, var);
}
