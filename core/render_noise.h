/* Seeded 3-D value noise with its analytic gradient, shared by the renderer's grain texture and
 * the baroque shape's radial relief. Perlin's permutation hashing (Perlin 1985, 2002) of a
 * seeded permutation of 0..255 into seeded lattice values in [−1, 1], interpolated with the
 * quintic fade 6t⁵ − 15t⁴ + 10t³ (C2). The lattice repeats every 256 cells; the value lies in
 * [−1, 1]. */
#ifndef PEARLRIG_RENDER_NOISE_H
#define PEARLRIG_RENDER_NOISE_H

#include <math.h>
#include <stdint.h>

struct render_noise {
	uint8_t perm[256];
	float value[256];
};

/* Fill the lattice from stream `stream` of `seed` (rng_stream): a Fisher–Yates shuffle. */
void render_noise_init(struct render_noise *n, uint64_t seed, uint64_t stream);

/* Noise at q and its gradient ∂n/∂q. Inline: it sits in the per-pixel path. The corner hashes
 * share their partial permutations, 14 lookups instead of 24, same values. */
static inline float render_noise_eval(const struct render_noise *nz, const float q[3],
				      float grad[3])
{
	const uint8_t *p = nz->perm;
	float t[3], w[3], dw[3], v[8];
	int32_t i0[3];
	int px0, px1, pxy[4];

	for (int k = 0; k < 3; k++) {
		float fl = floorf(q[k]);

		i0[k] = (int32_t)fl;
		t[k] = q[k] - fl;
		w[k] = t[k] * t[k] * t[k] * (t[k] * (t[k] * 6 - 15) + 10);
		dw[k] = 30 * t[k] * t[k] * (t[k] * (t[k] - 2) + 1);
	}
	px0 = p[i0[0] & 255];
	px1 = p[(i0[0] + 1) & 255];
	pxy[0] = p[(px0 + i0[1]) & 255];
	pxy[1] = p[(px1 + i0[1]) & 255];
	pxy[2] = p[(px0 + i0[1] + 1) & 255];
	pxy[3] = p[(px1 + i0[1] + 1) & 255];
	for (int c = 0; c < 4; c++) {
		v[c] = nz->value[p[(pxy[c] + i0[2]) & 255]];
		v[c + 4] = nz->value[p[(pxy[c] + i0[2] + 1) & 255]];
	}
	{
		float x00 = v[0] + w[0] * (v[1] - v[0]), x10 = v[2] + w[0] * (v[3] - v[2]);
		float x01 = v[4] + w[0] * (v[5] - v[4]), x11 = v[6] + w[0] * (v[7] - v[6]);
		float y0 = x00 + w[1] * (x10 - x00), y1 = x01 + w[1] * (x11 - x01);
		float dx00 = v[1] - v[0], dx10 = v[3] - v[2], dx01 = v[5] - v[4], dx11 = v[7] - v[6];
		float dxy0 = dx00 + w[1] * (dx10 - dx00), dxy1 = dx01 + w[1] * (dx11 - dx01);

		grad[0] = dw[0] * (dxy0 + w[2] * (dxy1 - dxy0));
		grad[1] = dw[1] * ((x10 - x00) + w[2] * ((x11 - x01) - (x10 - x00)));
		grad[2] = dw[2] * (y1 - y0);
		return y0 + w[2] * (y1 - y0);
	}
}

#endif
