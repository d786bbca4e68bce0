#include "render_controls.h"

#include <math.h>

static double clamp_unit(double x)
{
	return x < 0.0 ? 0.0 : x > 1.0 ? 1.0 : x;
}

void render_control_depth(struct render_scene *scene, double depth)
{
	double d = clamp_unit(depth);

	scene->pearl.interference_strength = 0.1 + 0.9 * d;
	scene->pearl.diffuse_strength = 0.5 - 0.3 * d;
}

void render_control_luster(struct render_scene *scene, double luster)
{
	double l = clamp_unit(luster);

	scene->pearl.roughness_m = 0.35 * pow(0.05 / 0.35, l);
	scene->blur.growth = 1.2 - 0.9 * l;
	scene->blur.strength = 0.3 - 0.15 * l;
}

void render_control_grain(struct render_scene *scene, double grain)
{
	double g = clamp_unit(grain);

	scene->pearl.grain_strength = 0.12 * g;
	scene->pearl.grain_sheen = 0.04 * g;
}

void render_controls_apply(const struct render_controls *controls, struct render_scene *scene)
{
	render_control_depth(scene, controls->depth);
	render_control_luster(scene, controls->luster);
	render_control_grain(scene, controls->grain);
}
