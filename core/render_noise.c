/* Seeded lattice for render_noise_eval. */
#include "render_noise.h"

#include "rng.h"

void render_noise_init(struct render_noise *n, uint64_t seed, uint64_t stream)
{
	struct rng rng;

	rng_stream(&rng, seed, stream);
	for (int i = 0; i < 256; i++) {
		n->perm[i] = (uint8_t)i;
		n->value[i] = (float)(2 * rng_uniform(&rng) - 1);
	}
	for (int i = 255; i > 0; i--) {
		int j = (int)(rng_uniform(&rng) * (i + 1));
		uint8_t t = n->perm[i];

		n->perm[i] = n->perm[j];
		n->perm[j] = t;
	}
}
