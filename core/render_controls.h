/* The paper's appearance controls, one at a time: each maps a value in [0, 1] (clamped) onto
 * the physical parameters it owns and leaves every other parameter alone, so a user can turn
 * one control without undoing explicit settings of the others. */
#ifndef PEARLRIG_RENDER_CONTROLS_H
#define PEARLRIG_RENDER_CONTROLS_H

#include "render.h"

/* depth (深み感) d: interference_strength = 0.1 + 0.9 d, diffuse_strength = 0.5 − 0.3 d. */
void render_control_depth(struct render_scene *scene, double depth);
/* luster (輝き感) l: roughness m = 0.35 (0.05/0.35)^l, blur growth = 1.2 − 0.9 l,
 * blur strength = 0.3 − 0.15 l. */
void render_control_luster(struct render_scene *scene, double luster);
/* grain (きめ感) g: grain_strength = 0.12 g rad, grain_sheen = 0.04 g. */
void render_control_grain(struct render_scene *scene, double grain);

/* All three at once. */
void render_controls_apply(const struct render_controls *controls, struct render_scene *scene);

#endif
