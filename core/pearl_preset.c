#include "pearl_preset.h"

#include "render_controls.h"

#include <errno.h>
#include <string.h>
#include <strings.h>

struct pearl_preset {
	const char *name;
	const char *description;
	double diameter_mm;
	double body_rgb[3];          /* linear RGB albedo */
	struct render_controls controls;
	double aragonite_nm;         /* tablet thickness: sets the interference colour */
	double aragonite_jitter_nm;
	double nucleus_index;
	double blemish_density_per_mm2;
	/* 0: as the depth control sets it. Pigmented (dark, golden) nacre absorbs the light
	 * spread through it, so its luminous body is dimmer than depth alone gives. */
	double interference_strength;
};

/* Values and their sources: docs/model.md, "Presets". */
static const struct pearl_preset presets[] = {
	{ "akoya-white", "Akoya (Pinctada fucata), white body, silver overtone",
	  7.0, { 0.90, 0.89, 0.87 }, { 0.5, 0.85, 0.2 }, 360.0, 45.0, 1.53, 0.005, 0 },
	{ "akoya-rose", "Akoya (Pinctada fucata), white body, rose overtone",
	  7.0, { 0.90, 0.87, 0.85 }, { 0.6, 0.85, 0.2 }, 360.0, 30.0, 1.53, 0.005, 0 },
	{ "south-sea-golden", "South Sea (Pinctada maxima), golden body",
	  12.0, { 0.85, 0.60, 0.25 }, { 0.5, 0.7, 0.25 }, 330.0, 30.0, 1.53, 0.01, 0.2 },
	{ "tahitian-black", "Tahitian (Pinctada margaritifera), dark body, green overtone",
	  11.0, { 0.10, 0.10, 0.11 }, { 0.8, 0.75, 0.3 }, 380.0, 25.0, 1.53, 0.01, 0.05 },
	{ "freshwater-white", "freshwater (Hyriopsis cumingii), all nacre, softer luster",
	  8.0, { 0.92, 0.90, 0.88 }, { 0.35, 0.45, 0.45 }, 400.0, 40.0, 1.68, 0.03, 0 },
};

#define PRESET_COUNT ((int)(sizeof(presets) / sizeof(presets[0])))

int pearl_preset_apply(const char *name, struct render_scene *scene, struct nacre *nacre)
{
	struct render_scene defaults;

	for (int i = 0; i < PRESET_COUNT; i++) {
		const struct pearl_preset *p = &presets[i];

		if (strcasecmp(name, p->name) != 0)
			continue;
		render_scene_default(&defaults);
		scene->pearl = defaults.pearl;
		scene->blur = defaults.blur;
		scene->pearl.tables = NULL;
		scene->pearl.diameter_mm = p->diameter_mm;
		memcpy(scene->pearl.body_rgb, p->body_rgb, sizeof(p->body_rgb));
		scene->pearl.blemish_density_per_mm2 = p->blemish_density_per_mm2;
		render_controls_apply(&p->controls, scene);
		if (p->interference_strength > 0)
			scene->pearl.interference_strength = p->interference_strength;
		nacre_default(nacre);
		nacre->aragonite_nm = p->aragonite_nm;
		nacre->aragonite_jitter_nm = p->aragonite_jitter_nm;
		nacre->nucleus_index = p->nucleus_index;
		return 0;
	}
	return -ENOENT;
}

const char *pearl_preset_name(int i)
{
	return i >= 0 && i < PRESET_COUNT ? presets[i].name : NULL;
}

const char *pearl_preset_description(int i)
{
	return i >= 0 && i < PRESET_COUNT ? presets[i].description : NULL;
}
