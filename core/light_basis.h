/* Basis images for the lighting optimiser (issue 7): light transport is linear in the lights,
 * so a pearl is rendered once per LED at full drive, and once per LED for each perturbed
 * parameter, and every plan after that is weighted sums (plan_fisher.h) — no more renders.
 *
 * Per LED l the radiance image B_l is the pearl lit by that LED alone over the enclosure's
 * share of that LED (as the sim camera composes it), in a crop around the pearl at
 * 1/downsample of the frame's resolution (the pinhole's principal point stays at the crop's
 * centre, so the crop is symmetric about the image centre). Derivatives by finite
 * differences of renders, per LED:
 *
 *   ln m                   central, ±0.05 (m e^{±h})
 *   blemish density ρ      a probe: the secant (I(ρ_ref) − I(0)) / ρ_ref with ρ_ref = 40 spots
 *                          / π d² (spots from the pearl's seed), scaled by √(ρ_ref / ρ_eff),
 *                          ρ_eff = max(ρ, 0.002 /mm²). N ∝ ρ spots each seen with SNR s give
 *                          information A s² / ρ about ρ (counting: Poisson); the probe's many
 *                          spots average s² over the visible surface, so the figure does not
 *                          hang on where the pearl's own few spots happen to lie. It treats
 *                          spot positions as known: a visibility proxy, not a detector model
 *   albedo R, G, B         central ±0.02 on all three at once (the renderer keeps channels
 *                          apart: channel c depends on body_rgb[c] alone)
 *   interference strength  forward +0.05 (the image is linear in it)
 *   aragonite thickness    central over the two extra tables at ∓ aragonite_step_nm
 *   blur strength          forward +0.02 (linear); blur growth central ±0.05
 *
 * Pure computation: the caller supplies every nacre table. */
#ifndef PEARLRIG_LIGHT_BASIS_H
#define PEARLRIG_LIGHT_BASIS_H

#include <stdbool.h>

#include "image.h"
#include "plan_fisher.h"
#include "render.h"

struct light_basis_scene {
	struct render_pearl pearl; /* the truth, tables set */
	struct render_blur blur;
	/* the same nacre aragonite_step_nm thinner and thicker */
	const struct nacre_tables *tables_thin, *tables_thick;
	double aragonite_step_nm;
	struct render_camera camera; /* PINHOLE at the frame's full size */
	int led_count;
	struct render_light leds[PLAN_MAX_LEDS]; /* DISC lights at full drive */
	double enclosure_rgb[PLAN_MAX_LEDS][3];  /* the enclosure's radiance per LED at full drive */
};

struct light_basis_options {
	int downsample;   /* render at 1/downsample of the frame's pixel pitch; default 2 */
	bool keep_images; /* keep B and D over the pearl's entries (exact checks); default off */
	/* The highlight cores: each LED's brightest share of the pearl's entries (those at or
	 * above the (1 − share) quantile of its basis image) may clip. They are left out of the
	 * Gram blocks, the brightness weights, the peaks and the saturation skyline: the bound
	 * takes no information from them whatever the exposure (conservative: a clipped value
	 * still says the model reached saturation), and only the other entries must stay below
	 * the saturation level. 0 (the default) = no entry may clip. */
	double highlight_share;
	/* plans whose exact information (per pixel, with clipping) is computed while the
	 * images are at hand, into plan_pearl.exact_fisher (e.g. the rig's current plan) */
	int exact_count;
	const struct plan *exact_plans;
	/* the camera: for exact_plans, and (when set) the one-LED variance tables
	 * plan_pearl.hvar are made with its read_var */
	const struct plan_sensor *sensor;
};

void light_basis_options_default(struct light_basis_options *o);

/* The crop camera: a pinhole with the frame camera's pose, pixel pitch × downsample, square,
 * just large enough for the pearl's bounding sphere (clamped to the frame). */
int light_basis_crop_camera(const struct light_basis_scene *s, int downsample,
			    struct render_camera *crop);

/* The radiance (3 channels, (re)allocated at cam's size) of the pearl in s (tables as set in
 * s->pearl) lit by LED led alone at full drive, composed over the enclosure; alpha
 * (1 channel, may be NULL) receives the coverage. Returns 0, -EINVAL, -ENOMEM. */
int light_basis_render(const struct light_basis_scene *s, const struct render_pearl *pearl,
		       const struct render_blur *blur, const struct render_camera *cam, int led,
		       struct image *radiance, struct image *alpha);

/* Render every basis and derivative image of one pearl and reduce them to what plan
 * evaluation reads (Gram blocks, brightness weights, peaks, the saturation skyline).
 * Renders in parallel (OpenMP) and is deterministic whatever the thread count.
 * Returns 0, -EINVAL (bad scene), -ENOMEM. */
int light_basis_compute(const struct light_basis_scene *s, const struct light_basis_options *o,
			struct plan_pearl *out);

#endif
