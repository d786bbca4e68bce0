/* Presets for common pearl types, from physical parameters (sources in docs/model.md). */
#ifndef PEARLRIG_PEARL_PRESET_H
#define PEARLRIG_PEARL_PRESET_H

#include "nacre.h"
#include "render.h"

/* Set the pearl, its appearance controls and its nacre to preset `name` on top of
 * render_scene_default()'s pearl and nacre_default(). Lights, camera and surroundings are left
 * alone. Returns 0 or -ENOENT for an unknown name. */
int pearl_preset_apply(const char *name, struct render_scene *scene, struct nacre *nacre);

/* The i-th preset's name and one-line description; NULL past the last. */
const char *pearl_preset_name(int i);
const char *pearl_preset_description(int i);

#endif
