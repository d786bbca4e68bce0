/* xoshiro256** seeded by splitmix64, after the reference code of D. Blackman and S. Vigna,
 * "Scrambled linear pseudorandom number generators", ACM TOMS 47(4), 2021 (arXiv:1805.01407);
 * https://prng.di.unimi.it/ */
#include "rng.h"

#include <math.h>

#define TWO_PI 6.283185307179586476925286766559

/* One step of splitmix64: advances *x and returns a well-mixed 64-bit value. */
static uint64_t splitmix64(uint64_t *x)
{
	uint64_t z = (*x += 0x9e3779b97f4a7c15);

	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9;
	z = (z ^ (z >> 27)) * 0x94d049bb133111eb;
	return z ^ (z >> 31);
}

void rng_seed(struct rng *rng, uint64_t seed)
{
	uint64_t x = seed;
	int i;

	/* splitmix64 is a bijection of its counter, so the four words are never all zero. */
	for (i = 0; i < 4; i++)
		rng->s[i] = splitmix64(&x);
}

void rng_stream(struct rng *rng, uint64_t seed, uint64_t index)
{
	/* Hash the index (splitmix64 of index * golden ratio) so that nearby indices start far
	 * apart in splitmix's counter sequence and their seeding windows cannot overlap. */
	uint64_t x = index * 0x9e3779b97f4a7c15;

	rng_seed(rng, seed ^ splitmix64(&x));
}

double rng_gaussian(struct rng *rng)
{
	double r = sqrt(-2.0 * log(rng_uniform_pos(rng)));

	return r * cos(TWO_PI * rng_uniform(rng));
}
