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

static inline uint64_t rng_rotl(uint64_t x, int k)
{
	return (x << k) | (x >> (64 - k));
}

/* The next 64 bits. Inline so hot loops keep the state in registers. */
static inline uint64_t rng_next(struct rng *rng)
{
	uint64_t *s = rng->s;
	uint64_t result = rng_rotl(s[1] * 5, 7) * 9;
	uint64_t t = s[1] << 17;

	s[2] ^= s[0];
	s[3] ^= s[1];
	s[1] ^= s[2];
	s[0] ^= s[3];
	s[2] ^= t;
	s[3] = rng_rotl(s[3], 45);
	return result;
}

/* Uniform in [0, 1) with 53 random bits. */
static inline double rng_uniform(struct rng *rng)
{
	return (double)(rng_next(rng) >> 11) * 0x1.0p-53;
}

/* Uniform in (0, 1]: safe under log(). */
static inline double rng_uniform_pos(struct rng *rng)
{
	return (double)((rng_next(rng) >> 11) + 1) * 0x1.0p-53;
}
/* Standard normal (Box–Muller; one value per call). */
double rng_gaussian(struct rng *rng);

#endif
