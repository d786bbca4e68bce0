#include "image.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#include "colour.h"
#include "image_cv.h"

int image_init(struct image *img, int width, int height, int channels)
{
	memset(img, 0, sizeof(*img));
	if (width <= 0 || height <= 0 || width > IMAGE_MAX_SIZE || height > IMAGE_MAX_SIZE ||
	    (channels != 1 && channels != 3 && channels != 4))
		return -EINVAL;
	img->pixels = calloc((size_t)width * (size_t)height * (size_t)channels, sizeof(float));
	if (!img->pixels)
		return -ENOMEM;
	img->width = width;
	img->height = height;
	img->channels = channels;
	return 0;
}

void image_free(struct image *img)
{
	free(img->pixels);
	memset(img, 0, sizeof(*img));
}

static size_t image_samples(const struct image *img)
{
	return (size_t)img->width * (size_t)img->height * (size_t)img->channels;
}

static int image_valid(const struct image *img)
{
	return img && img->pixels && img->width > 0 && img->height > 0 &&
	       img->width <= IMAGE_MAX_SIZE && img->height <= IMAGE_MAX_SIZE &&
	       (img->channels == 1 || img->channels == 3 || img->channels == 4);
}

/* "cannot VERB image PATH: what" into err. */
__attribute__((format(printf, 5, 6)))
static void image_err(char *err, size_t err_len, const char *verb, const char *path,
		      const char *fmt, ...)
{
	va_list ap;
	int n;

	if (!err || !err_len)
		return;
	n = snprintf(err, err_len, "cannot %s image %s: ", verb, path);
	if (n >= 0 && (size_t)n < err_len) {
		va_start(ap, fmt);
		vsnprintf(err + n, err_len - (size_t)n, fmt, ap);
		va_end(ap);
	}
}

static int host_is_little_endian(void)
{
	const uint32_t one = 1;
	unsigned char first;

	memcpy(&first, &one, 1);
	return first == 1;
}

static uint32_t bswap32(uint32_t v)
{
	return (v >> 24) | ((v >> 8) & 0xff00u) | ((v << 8) & 0xff0000u) | (v << 24);
}

/* ---- Portable FloatMap (http://www.pauldebevec.com/Research/HDR/PFM/) ---- */

int image_write_pfm(const struct image *img, const char *path)
{
	const int swap = !host_is_little_endian();
	const size_t row_len = img ? (size_t)img->width * (size_t)img->channels : 0;
	uint32_t *row;
	FILE *f;
	int ret = 0;

	if (!image_valid(img) || img->channels == 4)
		return -EINVAL;
	for (size_t i = 0; i < image_samples(img); i++)
		if (!isfinite(img->pixels[i]))
			return -EINVAL;
	row = malloc(row_len * sizeof(*row));
	if (!row)
		return -ENOMEM;
	f = fopen(path, "wb");
	if (!f) {
		ret = -errno;
		goto out_free_row;
	}
	errno = 0;
	if (fprintf(f, "%s\n%d %d\n-1.0\n", img->channels == 3 ? "PF" : "Pf", img->width,
		    img->height) < 0)
		goto out_write_failed;
	for (int y = img->height - 1; y >= 0; y--) {
		memcpy(row, image_at(img, 0, y), row_len * sizeof(*row));
		if (swap)
			for (size_t i = 0; i < row_len; i++)
				row[i] = bswap32(row[i]);
		if (fwrite(row, sizeof(*row), row_len, f) != row_len)
			goto out_write_failed;
	}
	if (fclose(f) != 0) {
		ret = errno ? -errno : -EIO;
		goto out_unlink;
	}
	goto out_free_row;

out_write_failed:
	ret = errno ? -errno : -EIO;
	fclose(f);
out_unlink:
	unlink(path);
out_free_row:
	free(row);
	return ret;
}

/* One header line without its '\n' into line; -1 on EOF, a NUL byte or an overlong line. */
static int pfm_read_line(FILE *f, char *line, size_t len)
{
	size_t n = 0;
	int c;

	while ((c = getc(f)) != '\n') {
		if (c == EOF || c == '\0' || n + 1 >= len)
			return -1;
		line[n++] = (char)c;
	}
	line[n] = '\0';
	return 0;
}

/* A decimal size 1..IMAGE_MAX_SIZE at *p (digits only), advancing *p; -1 if none or too big. */
static int pfm_parse_size(const char **p)
{
	long v = 0;

	if (**p < '0' || **p > '9')
		return -1;
	while (**p >= '0' && **p <= '9') {
		v = v * 10 + (**p - '0');
		if (v > IMAGE_MAX_SIZE)
			return -1;
		(*p)++;
	}
	return v >= 1 ? (int)v : -1;
}

static const char *skip_blanks(const char *p)
{
	while (*p == ' ' || *p == '\t')
		p++;
	return p;
}

static int pfm_read_header(FILE *f, const char *path, int *width, int *height, int *channels,
			   int *little_endian, char *err, size_t err_len)
{
	char line[128];
	const char *p;
	char *end;
	double scale;

	if (pfm_read_line(f, line, sizeof(line)) ||
	    (strcmp(line, "PF") != 0 && strcmp(line, "Pf") != 0)) {
		image_err(err, err_len, "read", path,
			  "not a PFM file (the first line must be \"PF\" or \"Pf\")");
		return -EINVAL;
	}
	*channels = line[1] == 'F' ? 3 : 1;
	if (pfm_read_line(f, line, sizeof(line))) {
		image_err(err, err_len, "read", path, "PFM header: missing or overlong size line");
		return -EINVAL;
	}
	p = skip_blanks(line);
	*width = pfm_parse_size(&p);
	if (*width > 0 && (*p == ' ' || *p == '\t')) {
		p = skip_blanks(p);
		*height = pfm_parse_size(&p);
	} else {
		*height = -1;
	}
	if (*width < 0 || *height < 0 || *skip_blanks(p) != '\0') {
		image_err(err, err_len, "read", path,
			  "PFM header: bad size line \"%s\" (want \"WIDTH HEIGHT\", each 1..%d)",
			  line, IMAGE_MAX_SIZE);
		return -EINVAL;
	}
	if (pfm_read_line(f, line, sizeof(line))) {
		image_err(err, err_len, "read", path, "PFM header: missing or overlong scale line");
		return -EINVAL;
	}
	p = skip_blanks(line);
	scale = strtod(p, &end);
	if (end == p || *skip_blanks(end) != '\0' || !isfinite(scale) || scale == 0.0) {
		image_err(err, err_len, "read", path, "PFM header: bad scale \"%s\" (want a finite "
			  "non-zero number, negative for little-endian)", line);
		return -EINVAL;
	}
	*little_endian = scale < 0.0;
	return 0;
}

int image_read_pfm(struct image *img, const char *path, char *err, size_t err_len)
{
	int width, height, channels, little_endian, swap, c, ret;
	size_t row_len, data_len;
	struct stat st;
	long data_start;
	FILE *f;

	memset(img, 0, sizeof(*img));
	f = fopen(path, "rb");
	if (!f) {
		image_err(err, err_len, "read", path, "%s", strerror(errno));
		return -EINVAL;
	}
	ret = pfm_read_header(f, path, &width, &height, &channels, &little_endian, err, err_len);
	if (ret)
		goto out_close;
	swap = little_endian != host_is_little_endian();
	row_len = (size_t)width * (size_t)channels;
	data_len = row_len * (size_t)height * sizeof(float);
	data_start = ftell(f);
	/* Check a regular file's length before allocating for it. */
	if (data_start >= 0 && fstat(fileno(f), &st) == 0 && S_ISREG(st.st_mode)) {
		size_t have = st.st_size > data_start ? (size_t)(st.st_size - data_start) : 0;

		if (have != data_len) {
			image_err(err, err_len, "read", path,
				  "%s: %dx%d with %d channel%s needs %zu bytes of pixel data, "
				  "the file has %zu",
				  have < data_len ? "truncated PFM" : "trailing bytes after PFM",
				  width, height, channels, channels == 1 ? "" : "s", data_len,
				  have);
			ret = -EINVAL;
			goto out_close;
		}
	}
	ret = image_init(img, width, height, channels);
	if (ret)
		goto out_close;
	for (int r = 0; r < height; r++) {
		const int y = height - 1 - r; /* stored bottom row first */
		float *px = image_at(img, 0, y);

		if (fread(px, sizeof(float), row_len, f) != row_len) {
			ret = ferror(f) ? -EIO : -EINVAL;
			image_err(err, err_len, "read", path, "%s in pixel row %d of %d",
				  ferror(f) ? "read error" : "truncated PFM data", r + 1, height);
			goto out_free;
		}
		for (size_t i = 0; i < row_len; i++) {
			uint32_t bits;

			if (swap) {
				memcpy(&bits, &px[i], sizeof(bits));
				bits = bswap32(bits);
				memcpy(&px[i], &bits, sizeof(bits));
			}
			if (!isfinite(px[i])) {
				image_err(err, err_len, "read", path,
					  "%s at pixel (%zu, %d) channel %zu (x, y from top left)",
					  isnan(px[i]) ? "NaN" : "infinite value",
					  i / (size_t)channels, y, i % (size_t)channels);
				ret = -EINVAL;
				goto out_free;
			}
		}
	}
	c = getc(f);
	if (c != EOF) {
		image_err(err, err_len, "read", path, "trailing bytes after PFM data");
		ret = -EINVAL;
		goto out_free;
	}
	fclose(f);
	return 0;

out_free:
	image_free(img);
out_close:
	fclose(f);
	return ret;
}

/* ---- 8-bit sRGB and floating-point files, through OpenCV (core/image_cv.cpp) ---- */

static unsigned char encode_u8(double encoded)
{
	if (!(encoded > 0.0)) /* also NaN */
		return 0;
	if (encoded >= 1.0)
		return 255;
	return (unsigned char)(encoded * 255.0 + 0.5);
}

/* Colour channels to 8-bit sRGB codes (colour_srgb_encode), packed `out_channels` (1, 3 or 4,
 * as img's or 3 for an RGBA img) bytes a pixel; alpha, when kept, linear and straight. */
static void image_to_u8(const struct image *img, unsigned char *bytes, int out_channels)
{
	const int colour_channels = img->channels == 1 ? 1 : 3;

#pragma omp parallel for schedule(static)
	for (int y = 0; y < img->height; y++) {
		for (int x = 0; x < img->width; x++) {
			const float *px = image_at(img, x, y);
			const size_t at = (size_t)y * (size_t)img->width + (size_t)x;
			unsigned char *out = bytes + at * (size_t)out_channels;

			for (int c = 0; c < colour_channels; c++)
				out[c] = encode_u8(colour_srgb_encode(px[c]));
			if (out_channels == 4)
				out[3] = encode_u8(px[3]); /* alpha stays linear and straight */
		}
	}
}

enum image_file_kind image_file_kind(const char *path)
{
	const char *slash = strrchr(path, '/');
	const char *dot = strrchr(slash ? slash + 1 : path, '.');

	if (!dot)
		return IMAGE_FILE_UNKNOWN;
	if (strcasecmp(dot, ".png") == 0)
		return IMAGE_FILE_PNG;
	if (strcasecmp(dot, ".jpg") == 0 || strcasecmp(dot, ".jpeg") == 0)
		return IMAGE_FILE_JPEG;
	if (strcasecmp(dot, ".pfm") == 0)
		return IMAGE_FILE_PFM;
	return IMAGE_FILE_UNKNOWN;
}

static int jpeg_quality_valid(int quality)
{
	return quality >= IMAGE_JPEG_QUALITY_MIN && quality <= IMAGE_JPEG_QUALITY_MAX;
}

int image_write_8bit(const struct image *img, const char *path, char *err, size_t err_len)
{
	return image_write_8bit_quality(img, path, IMAGE_JPEG_QUALITY_DEFAULT, err, err_len);
}

int image_write_8bit_quality(const struct image *img, const char *path, int jpeg_quality,
			     char *err, size_t err_len)
{
	const enum image_file_kind kind = image_file_kind(path);
	char why[256] = "";
	unsigned char *bytes;
	int out_channels, ret;
	size_t pixel_count;

	if (kind != IMAGE_FILE_PNG && kind != IMAGE_FILE_JPEG) {
		image_err(err, err_len, "write", path, "not an 8-bit image's extension (use .png, "
			  ".jpg or .jpeg)");
		return -EINVAL;
	}
	if (!image_valid(img)) {
		image_err(err, err_len, "write", path, "empty or malformed buffer");
		return -EINVAL;
	}
	if (!jpeg_quality_valid(jpeg_quality)) {
		image_err(err, err_len, "write", path, "JPEG quality %d not in %d..%d",
			  jpeg_quality, IMAGE_JPEG_QUALITY_MIN, IMAGE_JPEG_QUALITY_MAX);
		return -EINVAL;
	}
	out_channels = kind == IMAGE_FILE_JPEG && img->channels == 4 ? 3 : img->channels;
	pixel_count = (size_t)img->width * (size_t)img->height;
	bytes = malloc(pixel_count * (size_t)out_channels);
	if (!bytes) {
		image_err(err, err_len, "write", path, "out of memory");
		return -ENOMEM;
	}
	image_to_u8(img, bytes, out_channels);
	ret = image_cv_write_u8(bytes, img->width, img->height, out_channels, path, jpeg_quality,
				why, sizeof(why));
	if (ret)
		image_err(err, err_len, "write", path, "%s", why);
	free(bytes);
	return ret;
}

int image_jpeg_roundtrip(struct image *img, int quality, char *err, size_t err_len)
{
	return image_jpeg_roundtrip_keep(img, quality, NULL, NULL, err, err_len);
}

int image_jpeg_roundtrip_keep(struct image *img, int quality, void **jpeg, size_t *jpeg_len,
			      char *err, size_t err_len)
{
	char why[256] = "";
	unsigned char *bytes, *encoded = NULL;
	int ret;

	if (jpeg)
		*jpeg = NULL;

	if (!image_valid(img) || img->channels == 1 || !jpeg_quality_valid(quality)) {
		if (err && err_len)
			snprintf(err, err_len, "JPEG round trip: %s", !image_valid(img) ?
				 "empty or malformed buffer" : img->channels == 1 ?
				 "a grey image (RGB or RGBA only)" : "quality not in 1..100");
		return -EINVAL;
	}
	bytes = malloc((size_t)img->width * (size_t)img->height * 3);
	if (!bytes) {
		if (err && err_len)
			snprintf(err, err_len, "JPEG round trip: out of memory");
		return -ENOMEM;
	}
	image_to_u8(img, bytes, 3);
	ret = image_cv_jpeg_roundtrip_u8(bytes, img->width, img->height, quality,
					 jpeg ? &encoded : NULL, jpeg ? jpeg_len : NULL, why,
					 sizeof(why));
	if (jpeg)
		*jpeg = encoded;
	if (ret) {
		if (err && err_len)
			snprintf(err, err_len, "JPEG round trip: %s", why);
		goto out_free;
	}
	/* decoded as image_read_8bit does: code / 255, sRGB to linear; alpha untouched */
#pragma omp parallel for schedule(static)
	for (int y = 0; y < img->height; y++) {
		for (int x = 0; x < img->width; x++) {
			const size_t at = (size_t)y * (size_t)img->width + (size_t)x;
			float *px = image_at(img, x, y);

			for (int c = 0; c < 3; c++)
				px[c] = (float)colour_srgb_decode(bytes[3 * at + c] / 255.0);
		}
	}
out_free:
	free(bytes);
	return ret;
}

/* Decode through the shim into a new 3-channel image; want_float as for image_cv_read. */
static int image_read_cv(struct image *img, const char *path, int want_float, char *err,
			 size_t err_len)
{
	char why[256] = "";
	float *pixels;
	int w, h, channels, ret;
	FILE *probe;

	memset(img, 0, sizeof(*img));
	/* OpenCV cannot say why a file would not open; errno can. */
	probe = fopen(path, "rb");
	if (!probe) {
		image_err(err, err_len, "read", path, "%s", strerror(errno));
		return -EINVAL;
	}
	fclose(probe);
	ret = image_cv_read(path, want_float, &pixels, &w, &h, &channels, why, sizeof(why));
	if (ret) {
		image_err(err, err_len, "read", path, "%s", why);
		return ret;
	}
	if (w > IMAGE_MAX_SIZE || h > IMAGE_MAX_SIZE || channels != 3) {
		image_err(err, err_len, "read", path, "%dx%d is over the %d-pixel limit", w, h,
			  IMAGE_MAX_SIZE);
		free(pixels);
		return -EINVAL;
	}
	img->width = w;
	img->height = h;
	img->channels = channels;
	img->pixels = pixels;
	return 0;
}

int image_read_8bit(struct image *img, const char *path, char *err, size_t err_len)
{
	int ret = image_read_cv(img, path, 0, err, err_len);
	const size_t count = image_samples(img);

	if (ret)
		return ret;
#pragma omp parallel for schedule(static)
	for (size_t i = 0; i < count; i++)
		img->pixels[i] = (float)colour_srgb_decode(img->pixels[i]);
	return 0;
}

int image_read_hdr(struct image *img, const char *path, char *err, size_t err_len)
{
	int ret = image_read_cv(img, path, 1, err, err_len);
	const size_t count = image_samples(img);

	if (ret)
		return ret;
	for (size_t i = 0; i < count; i++) {
		if (!isfinite(img->pixels[i])) {
			image_err(err, err_len, "read", path, "NaN or infinite value at pixel "
				  "(%zu, %zu)", i / 3 % (size_t)img->width,
				  i / 3 / (size_t)img->width);
			image_free(img);
			return -EINVAL;
		}
	}
	return 0;
}

int image_decode_8bit(const void *data, size_t len, struct image *img, char *err,
		      size_t err_len)
{
	char why[256] = "";
	float *pixels;
	int w, h, channels, ret;

	memset(img, 0, sizeof(*img));
	ret = image_cv_decode(data, len, &pixels, &w, &h, &channels, why, sizeof(why));
	if (ret) {
		if (err && err_len)
			snprintf(err, err_len, "cannot decode image (%zu bytes in memory): %s", len,
				 why);
		return ret;
	}
	if (w > IMAGE_MAX_SIZE || h > IMAGE_MAX_SIZE || channels != 3) {
		if (err && err_len)
			snprintf(err, err_len, "cannot decode image (%zu bytes in memory): %dx%d "
				 "is over the %d-pixel limit", len, w, h, IMAGE_MAX_SIZE);
		free(pixels);
		return -EINVAL;
	}
	img->width = w;
	img->height = h;
	img->channels = channels;
	img->pixels = pixels;
	return 0;
}
