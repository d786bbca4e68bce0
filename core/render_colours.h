/* A light's colours under a set of nacre tables — its white and the luminous body's and the
 * highlight's tables reduced to linear sRGB, resampled uniform in cos θ — which render_prepare
 * needs for every context and which depend on neither the geometry, the roughness nor the
 * strengths; and the cache that keeps them for a caller that renders the same lights and
 * tables many times (render.h's render_colour_cache). Internal to the renderer. */
#ifndef PEARLRIG_RENDER_COLOURS_H
#define PEARLRIG_RENDER_COLOURS_H

#include <stdbool.h>

#include "illuminant.h"
#include "nacre.h"
#include "render.h"

#define RENDER_COS_LUT_N 256 /* entries uniform in cos θ on [0, 1], linear interpolation */

/* Before the light's power and the pearl's strengths: white (linear sRGB of the light's
 * spectrum, Y = 1 for E), and each table resampled at cos θ = j / (RENDER_COS_LUT_N − 1)
 * (linear in the tables' angle) and clamped at 0. */
struct render_light_colours {
	double white[3];
	double body[RENDER_COS_LUT_N][3];      /* the luminous body's, at cos θ_v */
	double highlight[RENDER_COS_LUT_N][3]; /* the highlight's tint, at cos θ_d */
};

/* The colours of a light of this spectrum under tables t; untinted: the highlight's tint as
 * its luminance in the light's white (RENDER_FLAG_UNTINTED_HIGHLIGHT). 0, -EINVAL, -ENOMEM. */
int render_light_colours_compute(const struct illuminant *spectrum, const struct nacre_tables *t,
				 bool untinted, struct render_light_colours *out);

/* The same from cache (NULL: none), computed and kept there the first time; *out points into
 * the cache, or at scratch when there is none. 0, -EINVAL, -ENOMEM. */
int render_light_colours_get(struct render_colour_cache *cache, const struct illuminant *spectrum,
			     const struct nacre_tables *t, bool untinted,
			     struct render_light_colours *scratch,
			     const struct render_light_colours **out);

/* The unpolarised Fresnel reflectance air → aragonite at cos θ = j / (RENDER_COS_LUT_N − 1)
 * (clamped to [0, 1], 1 at grazing) into lut, from cache (NULL: none) when it holds this
 * index's, computed and kept there otherwise. */
void render_fresnel_lut_get(struct render_colour_cache *cache, double aragonite_index,
			    float lut[RENDER_COS_LUT_N]);

#endif
