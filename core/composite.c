#include "composite.h"

#include <math.h>

void composite_contact_shadow(struct image *photo, double cx, double cy, double diameter_px,
			      double opacity)
{
	const double sx = 0.35 * diameter_px, sy = 0.12 * diameter_px;
	const double sy_centre = cy + 0.45 * diameter_px;
	/* pixel centres within 3.5 standard deviations (beyond, below 0.3 % of the peak):
	 * x + 0.5 in [cx − 3.5 sx, cx + 3.5 sx], a window symmetric about cx */
	int x_lo = (int)ceil(cx - 3.5 * sx - 0.5), x_hi = (int)floor(cx + 3.5 * sx - 0.5);
	int y_lo = (int)ceil(sy_centre - 3.5 * sy - 0.5);
	int y_hi = (int)floor(sy_centre + 3.5 * sy - 0.5);

	if (x_lo < 0)
		x_lo = 0;
	if (y_lo < 0)
		y_lo = 0;
	if (x_hi > photo->width - 1)
		x_hi = photo->width - 1;
	if (y_hi > photo->height - 1)
		y_hi = photo->height - 1;
	for (int y = y_lo; y <= y_hi; y++) {
		double dy = (y + 0.5 - sy_centre) / sy;

		for (int x = x_lo; x <= x_hi; x++) {
			double dx = (x + 0.5 - cx) / sx;
			float keep = (float)(1.0 - opacity * exp(-0.5 * (dx * dx + dy * dy)));
			float *p = image_at(photo, x, y);

			for (int c = 0; c < photo->channels && c < 3; c++)
				p[c] *= keep;
		}
	}
}

void composite_over(struct image *photo, const struct image *pearl, int x0, int y0,
		    double exposure)
{
	for (int y = 0; y < pearl->height; y++) {
		int py = y0 + y;

		if (py < 0 || py >= photo->height)
			continue;
		for (int x = 0; x < pearl->width; x++) {
			int px = x0 + x;
			const float *s = image_at(pearl, x, y);
			float a = s[3], *d;

			if (px < 0 || px >= photo->width || a <= 0.0f)
				continue;
			d = image_at(photo, px, py);
			for (int c = 0; c < 3; c++)
				d[c] = a * (float)exposure * s[c] + (1.0f - a) * d[c];
		}
	}
}
