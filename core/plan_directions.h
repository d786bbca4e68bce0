/* Whether a plan lights the pearl from three independent directions (issue 7).
 *
 * The grader (core/pearl_fit_tilt.c) estimates the grain's normal tilt per pixel from the frames
 * (fit_tilt_step: linearised photometric stereo about the fitted pearl) and tells a spot from a
 * tilt by how it changes each frame. The Fisher bound on the graded parameters does not see
 * what that needs: four frames under one mix of LEDs carry about the information of one
 * longer frame about roughness and spot density, but a tilt moves all of them alike, so one
 * tilt component is never seen and a spot and a tilt look the same. Measured (docs/model.md,
 * "Three directions"): such plans grade the surface wrong far more often than the rig's own.
 *
 * The measure: photometric stereo (Woodham 1980) has three unknowns per pixel, b = ρ n — the
 * albedo, which a spot changes, and the normal's two tilt components. A Lambertian pixel gives
 * v_k = (ρ/π) g_k E_k · n under pattern k (E_k = Σ_l d_kl e_l the irradiance vector at the
 * seat, e_l LED l's at full drive, g_k its exposure), so ∂v_k/∂b = g_k E_k / π, and with shot
 * noise var_k = a v_k ≤ a (ρ/π) g_k |E_k| the information about b is at least M / (π a ρ),
 *
 *   M = Σ_k g_k E_k E_kᵀ / |E_k|                                                (3 × 3)
 *
 * The weakest combination of albedo and tilt gets λ_min(M) (and so does the weaker tilt
 * component of a pixel whose normal is orthogonal to M's weakest eigenvector: Cauchy
 * interlacing), the mean direction tr(M) / 3. The share
 *
 *   s = 3 λ_min(M) / tr(M)  ∈ [0, 1]
 *
 * is 0 (to rounding) when the patterns' irradiance vectors span fewer than three directions
 * (one LED mix repeated), 1 for equal information along three orthogonal directions, 3/4
 * for one LED at a time of four on a 45° ring, 1 − 1/√2 for three of them; it does not
 * depend on the exposures' or the LEDs' overall scale. */
#ifndef PEARLRIG_PLAN_DIRECTIONS_H
#define PEARLRIG_PLAN_DIRECTIONS_H

#include "plan_fisher.h"

/* The share s above for plan pl with LED irradiance vectors e[L][3] (any common unit). */
double plan_direction_share(const double (*irradiance)[3], int led_count, const struct plan *pl);

/* The smallest eigenvalue of a symmetric 3 × 3 matrix A[9] (cyclic Jacobi). */
double plan_sym3_min_eigenvalue(const double *A);

#endif
