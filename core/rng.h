/* Seeded pseudo-random numbers: xoshiro256** (Blackman & Vigna 2018), seeded by splitmix64.
 * Streams for parallel work come from rng_stream(seed, index), so results do not depend on
 * how work is split across threads. */
#ifndef PEARLRIG_RNG_H
#define PEARLRIG_RNG_H

#include <stdint.h>

struct rng {
	uint64_t s[4];
};

void rng_seed(struct rng *rng, uint64_t seed);
/* An independent stream for work item `index` of a job seeded with `seed`. */
void rng_stream(struct rng *rng, uint64_t seed, uint64_t index);
uint64_t rng_next(struct rng *rng);
/* Uniform in [0, 1) with 53 random bits. */
double rng_uniform(struct rng *rng);
/* Uniform in (0, 1]: safe under log(). */
double rng_uniform_pos(struct rng *rng);
/* Standard normal (Box–Muller; one value per call). */
double rng_gaussian(struct rng *rng);

#endif
