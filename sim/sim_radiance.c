/* The sim camera's radiance: the pearl rendered under the drive's LEDs, over the enclosure and
 * the backlight (sim_radiance.h). */
#include "sim_radiance.h"

#include <errno.h>
#include <stdio.h>
#include <string.h>

void sim_radiance_init(struct sim_radiance *r)
{
	memset(r, 0, sizeof(*r));
}

void sim_radiance_free(struct sim_radiance *r)
{
	if (r->out_ready)
		render_output_free(&r->out);
	sim_radiance_init(r);
}

void sim_radiance_camera(const struct sim_geometry *g, int width, int height,
			 struct render_camera *camera)
{
	struct render_scene defaults;

	render_scene_default(&defaults);
	*camera = defaults.camera;
	camera->width = width;
	camera->height = height;
	camera->kind = RENDER_CAMERA_PINHOLE;
	camera->focal_length_mm = g->focal_length_mm;
	camera->sensor_width_mm = g->sensor_width_mm;
	memcpy(camera->position_mm, g->camera_position_mm, sizeof(camera->position_mm));
	memcpy(camera->target_mm, g->camera_target_mm, sizeof(camera->target_mm));
	memcpy(camera->up, g->camera_up, sizeof(camera->up));
}

double sim_radiance_enclosure_share(const struct sim_geometry *g, const double *power)
{
	double on = 0, all = 0;

	for (int c = 0; c < g->led_count; c++) {
		if (!sim_geometry_is_led(g, c))
			continue;
		const double *p = g->leds[c].position_mm;
		double d2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
		double e = g->leds[c].power / (d2 > 1 ? d2 : 1);

		all += e;
		on += e * power[c];
	}
	return all > 0 ? on / all : 0;
}

/* What the pearl mirrors (the lit enclosure) and what is seen behind it (that and the
 * backlight; behind may be NULL). Returns whether any light is on (the enclosure's LEDs or
 * the backlight). */
static bool backgrounds(const struct sim_geometry *g, const double *power, double mirrored[3],
			float behind[3])
{
	double share = sim_radiance_enclosure_share(g, power);
	double backlight = sim_geometry_backlight_drive(g, power);

	for (int c = 0; c < 3; c++) {
		mirrored[c] = g->enclosure_rgb[c] * share;
		if (behind)
			behind[c] = (float)(mirrored[c] + g->backlight_rgb[c] * backlight);
	}
	return share > 0 || backlight > 0;
}

int sim_radiance_over(struct sim_radiance *r, const struct sim_geometry *g,
		      const struct sim_pearl_truth *truth, const struct nacre_tables *tables,
		      const double *power, struct image *rad, char *err, size_t err_len)
{
	struct render_scene scene;
	struct render_context *ctx;
	double bg[3];
	int w = rad->width, h = rad->height, ret;

	if (!rad->pixels || rad->channels != 3) {
		snprintf(err, err_len, "sim radiance: no 3-channel image to render into");
		return -EINVAL;
	}
	backgrounds(g, power, bg, NULL);
	sim_pearl_scene(truth, &scene);
	scene.pearl.tables = tables;
	sim_radiance_camera(g, w, h, &scene.camera);
	scene.light_count = 0;
	for (int c = 0; c < g->led_count; c++) {
		struct render_light *l;

		if (!sim_geometry_is_led(g, c) || !(power[c] > 0) || !(g->leds[c].power > 0))
			continue;
		l = &scene.lights[scene.light_count++];
		memset(l, 0, sizeof(*l));
		l->kind = RENDER_LIGHT_DISC;
		memcpy(l->position_mm, g->leds[c].position_mm, sizeof(l->position_mm));
		l->radius_mm = g->leds[c].radius_mm;
		l->power = g->leds[c].power * power[c];
		l->spectrum = g->leds[c].spectrum;
	}
	scene.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	memcpy(scene.surroundings.top_rgb, bg, sizeof(bg));
	memcpy(scene.surroundings.bottom_rgb, bg, sizeof(bg));
	/* no LED on and a dark enclosure: every component is 0, only the coverage is wanted */
	scene.mask = scene.light_count > 0 || bg[0] + bg[1] + bg[2] > 0 ? RENDER_MASK_ALL :
									 RENDER_MASK_COMPOSITE;
	ret = render_prepare(&scene, &ctx);
	if (ret) {
		snprintf(err, err_len, "sim radiance: cannot render pearl %llu: %s",
			 (unsigned long long)truth->id, strerror(-ret));
		return ret;
	}
	if (r->out_ready && (r->width != w || r->height != h))
		sim_radiance_free(r);
	if (!r->out_ready) {
		ret = render_output_init_composite(&r->out, &scene);
		if (ret) {
			render_context_free(ctx);
			snprintf(err, err_len, "sim radiance: out of memory for %d x %d", w, h);
			return -ENOMEM;
		}
		r->out_ready = true;
		r->width = w;
		r->height = h;
	}
	ret = render_components(ctx, &r->out);
	render_context_free(ctx);
	if (ret) {
		snprintf(err, err_len, "sim radiance: render failed: %s", strerror(-ret));
		return ret;
	}
	/* composite over what the image holds */
#pragma omp parallel for schedule(static)
	for (int y = 0; y < h; y++) {
		const float *in = image_at(&r->out.composite, 0, y);
		float *o = image_at(rad, 0, y);

		for (int x = 0; x < w; x++, in += 4, o += 3) {
			float a = in[3];

			for (int c = 0; c < 3; c++)
				o[c] = in[c] * a + o[c] * (1 - a);
		}
	}
	return 0;
}

int sim_radiance_render(struct sim_radiance *r, const struct sim_geometry *g,
			const struct sim_pearl_truth *truth, const struct nacre_tables *tables,
			const double *power, int width, int height, struct image *rad, char *err,
			size_t err_len)
{
	double bg[3];
	float behind[3];
	size_t n;
	bool lit;

	if (!rad->pixels && image_init(rad, width, height, 3)) {
		snprintf(err, err_len, "sim radiance: out of memory for %d x %d", width, height);
		return -ENOMEM;
	}
	if (rad->width != width || rad->height != height || rad->channels != 3) {
		snprintf(err, err_len, "sim radiance: the image is %d x %d x %d, not %d x %d x 3",
			 rad->width, rad->height, rad->channels, width, height);
		return -EINVAL;
	}
	lit = backgrounds(g, power, bg, behind);
	n = (size_t)width * height;
	for (size_t i = 0; i < n; i++)
		memcpy(rad->pixels + 3 * i, behind, sizeof(behind));
	/* nothing to render: the empty seat, or every light off (only the enclosure, which is
	 * then dark, could light the pearl) */
	if (!truth || !lit)
		return 0;
	return sim_radiance_over(r, g, truth, tables, power, rad, err, err_len);
}
