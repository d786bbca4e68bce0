/* Pearl description files (INI, read with libinih): every physical parameter of a pearl.
 *
 *   [pearl]      preset, diameter_mm, body_color = R, G, B (linear, 0..1), seed,
 *                shape = round|oval|button|drop|baroque, axis_ratio, taper,
 *                relief_amplitude, relief_seed, position_mm = X, Y, Z,
 *                orientation = AXIS_X, AXIS_Y, AXIS_Z, ANGLE_DEG
 *   [controls]   depth, luster, grain (0..1: the paper's controls, mapped by
 *                render_controls_apply)
 *   [nacre]      aragonite_index, aragonite_nm, aragonite_jitter_nm, organic_index,
 *                organic_nm, organic_jitter_nm, periods, nucleus_index
 *   [surface]    roughness_m, grain_strength, grain_size_mm, grain_sheen,
 *                blemish_density_per_mm2, blemish_radius_mm, blemish_albedo
 *   [appearance] diffuse_strength, interference_strength, highlight_strength, mirror_strength
 *   [blur]       layers, growth, decay, strength
 *
 * Whatever their order in the file, a preset applies first, then the controls, then every
 * physical key, so an explicit parameter always wins over the control that would set it. */
#ifndef PEARLRIG_PEARL_FILE_H
#define PEARLRIG_PEARL_FILE_H

#include <stddef.h>

#include "nacre.h"
#include "render.h"

/* Apply the file at path onto scene (its pearl and blur) and nacre. Returns 0; -EINVAL with
 * "path:line: what" in err for an unknown section or key, a value that is not a number or is
 * out of range, a repeated key, a syntax error; -ENOENT/-EIO with "path: reason" when the file
 * cannot be read. */
int pearl_file_load(const char *path, struct render_scene *scene, struct nacre *nacre,
		    char *err, size_t err_len);

#endif
