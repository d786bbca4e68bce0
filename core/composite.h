/* Placing a rendered pearl into a photograph: alpha "over" and a soft contact shadow. */
#ifndef PEARLRIG_COMPOSITE_H
#define PEARLRIG_COMPOSITE_H

#include "image.h"

/* Darken photo (3 channels, linear) under a pearl of diameter_px centred at (cx, cy) resting
 * on the photographed surface: an elliptical Gaussian below the contact point,
 * photo *= 1 − opacity · exp(−(dx²/(2 sx²) + dy²/(2 sy²))), sx = 0.35 D, sy = 0.12 D, centred
 * 0.45 D below the pearl's centre (image down). opacity in [0, 1]. */
void composite_contact_shadow(struct image *photo, double cx, double cy, double diameter_px,
			      double opacity);

/* Porter–Duff "over" in linear light: photo = a·pearl + (1 − a)·photo, with pearl a straight-
 * alpha RGBA image whose top-left corner lands at (x0, y0) (may be partly or wholly outside
 * the photo: the overlap is composited). pearl colour is multiplied by exposure. */
void composite_over(struct image *photo, const struct image *pearl, int x0, int y0,
		    double exposure);

#endif
