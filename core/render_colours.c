/* A light's colours under a set of nacre tables, and their cache (render_colours.h). */
#include "render_colours.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "colour.h"
#include "film.h"

#define COLOUR_CACHE_SLOTS 32 /* lights × tables kept (the fit's 4–8 lights, a few entries) */

struct colour_slot {
	const struct nacre_tables *tables;
	const double *body, *highlight; /* the tables' data, which the key includes */
	struct wavelength_grid grid;
	int angle_count;
	struct illuminant spectrum;
	bool untinted;
	struct render_light_colours colours;
};

struct render_colour_cache {
	int used, next; /* slots filled; the next to replace (round robin) once all are */
	struct colour_slot slot[COLOUR_CACHE_SLOTS];
	bool fresnel_ok;
	double fresnel_index;
	float fresnel[RENDER_COS_LUT_N];
};

int render_colour_cache_new(struct render_colour_cache **cache)
{
	*cache = calloc(1, sizeof(**cache));
	return *cache ? 0 : -ENOMEM;
}

void render_colour_cache_free(struct render_colour_cache *cache)
{
	free(cache);
}

/* rgb[angle_count][3] (uniform in the angle, 0..90°) at cos θ = j / (RENDER_COS_LUT_N − 1),
 * linear in the angle, clamped at 0. */
static void resample_to_cos(const double *rgb, int angle_count, double (*out)[3])
{
	for (int j = 0; j < RENDER_COS_LUT_N; j++) {
		double c = (double)j / (RENDER_COS_LUT_N - 1);
		double pos = acos(c) * (180.0 / M_PI) / 90.0 * (angle_count - 1);
		int a = (int)pos;
		double f;

		if (a > angle_count - 2)
			a = angle_count - 2;
		if (a < 0)
			a = 0;
		f = pos - a;
		for (int k = 0; k < 3; k++) {
			double x = rgb[3 * a + k] + f * (rgb[3 * (a + 1) + k] - rgb[3 * a + k]);

			out[j][k] = x > 0 ? x : 0;
		}
	}
}

int render_light_colours_compute(const struct illuminant *spectrum, const struct nacre_tables *t,
				 bool untinted, struct render_light_colours *out)
{
	int n = t->spec.angle_count, err;
	struct colour_weights cw;
	double white_xyz[3], *xyz = malloc(sizeof(double) * 3 * (size_t)n);
	double *rgb = malloc(sizeof(double) * 3 * (size_t)n);
	double *ones = malloc(sizeof(double) * (size_t)t->spec.grid.count);

	if (!xyz || !rgb || !ones) {
		err = -ENOMEM;
		goto out;
	}
	err = colour_weights_init(&cw, &t->spec.grid, spectrum);
	if (err)
		goto out;
	for (int i = 0; i < t->spec.grid.count; i++)
		ones[i] = 1.0;
	colour_spectrum_to_xyz(&cw, ones, white_xyz);
	colour_xyz_to_srgb_linear(white_xyz, out->white);

	nacre_table_to_xyz(t, t->body, &cw, xyz);
	for (int a = 0; a < n; a++)
		colour_xyz_to_srgb_linear(xyz + 3 * a, rgb + 3 * a);
	resample_to_cos(rgb, n, out->body);

	nacre_table_to_xyz(t, t->highlight, &cw, xyz);
	for (int a = 0; a < n; a++) {
		if (untinted) {
			/* the tint's luminance in the light's white: energy kept, hue dropped */
			for (int c = 0; c < 3; c++)
				rgb[3 * a + c] = xyz[3 * a + 1] * (out->white[c] > 0 ? out->white[c] : 0);
			continue;
		}
		colour_xyz_to_srgb_linear(xyz + 3 * a, rgb + 3 * a);
	}
	resample_to_cos(rgb, n, out->highlight);
	colour_weights_free(&cw);
out:
	free(xyz);
	free(rgb);
	free(ones);
	return err;
}

static bool slot_matches(const struct colour_slot *s, const struct illuminant *spectrum,
			 const struct nacre_tables *t, bool untinted)
{
	return s->tables == t && s->body == t->body && s->highlight == t->highlight &&
	       s->angle_count == t->spec.angle_count && s->grid.count == t->spec.grid.count &&
	       s->grid.start_nm == t->spec.grid.start_nm &&
	       s->grid.step_nm == t->spec.grid.step_nm && s->untinted == untinted &&
	       s->spectrum.kind == spectrum->kind &&
	       s->spectrum.temperature_k == spectrum->temperature_k &&
	       s->spectrum.peak_nm == spectrum->peak_nm && s->spectrum.fwhm_nm == spectrum->fwhm_nm;
}

int render_light_colours_get(struct render_colour_cache *cache, const struct illuminant *spectrum,
			     const struct nacre_tables *t, bool untinted,
			     struct render_light_colours *scratch,
			     const struct render_light_colours **out)
{
	struct colour_slot *s;
	int err;

	if (!cache) {
		*out = scratch;
		return render_light_colours_compute(spectrum, t, untinted, scratch);
	}
	for (int i = 0; i < cache->used; i++)
		if (slot_matches(&cache->slot[i], spectrum, t, untinted)) {
			*out = &cache->slot[i].colours;
			return 0;
		}
	if (cache->used < COLOUR_CACHE_SLOTS) {
		s = &cache->slot[cache->used++];
	} else {
		s = &cache->slot[cache->next];
		cache->next = (cache->next + 1) % COLOUR_CACHE_SLOTS;
	}
	s->tables = NULL; /* not a match until filled */
	err = render_light_colours_compute(spectrum, t, untinted, &s->colours);
	if (err)
		return err;
	s->tables = t;
	s->body = t->body;
	s->highlight = t->highlight;
	s->grid = t->spec.grid;
	s->angle_count = t->spec.angle_count;
	s->spectrum = *spectrum;
	s->untinted = untinted;
	*out = &s->colours;
	return 0;
}

static void fresnel_lut(double aragonite_index, float lut[RENDER_COS_LUT_N])
{
	for (int j = 0; j < RENDER_COS_LUT_N; j++) {
		/* unpolarised Fresnel reflectance air → aragonite (Macleod §2.2, film.h) */
		double c = (double)j / (RENDER_COS_LUT_N - 1);
		struct film_rt rt = fresnel_power(1.0, aragonite_index, acos(c), FILM_POL_UNPOLARISED);

		lut[j] = (float)(isfinite(rt.R) ? fmin(fmax(rt.R, 0), 1) : 1);
	}
	lut[0] = 1.0f; /* grazing limit */
}

void render_fresnel_lut_get(struct render_colour_cache *cache, double aragonite_index,
			    float lut[RENDER_COS_LUT_N])
{
	if (!cache) {
		fresnel_lut(aragonite_index, lut);
		return;
	}
	if (!cache->fresnel_ok || cache->fresnel_index != aragonite_index) {
		fresnel_lut(aragonite_index, cache->fresnel);
		cache->fresnel_index = aragonite_index;
		cache->fresnel_ok = true;
	}
	memcpy(lut, cache->fresnel, sizeof(cache->fresnel));
}
