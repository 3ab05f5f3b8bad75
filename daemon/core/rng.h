/* Counter-based random numbers: every value is a hash of (seed, pixel,
 * sample, dimension), so a render depends on its seed alone and not on
 * which thread rendered which tile in which order. */
#ifndef BRDFD_CORE_RNG_H
#define BRDFD_CORE_RNG_H

#include <stdint.h>

struct rng {
        uint64_t state;
};

/* SplitMix64's finalizer (Steele, Lea, Flood 2014): a bijective mixer with
 * full avalanche, the standard way to turn counters into random bits. */
static inline uint64_t rng_mix(uint64_t z)
{
        z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
        z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
        return z ^ (z >> 31);
}

static inline struct rng rng_for(uint64_t seed, uint64_t pixel, uint64_t sample)
{
        struct rng r;

        r.state = rng_mix(rng_mix(rng_mix(seed) ^ pixel) ^ (sample * 0x9e3779b97f4a7c15ull));
        return r;
}

static inline uint64_t rng_next_u64(struct rng *r)
{
        r->state += 0x9e3779b97f4a7c15ull;
        return rng_mix(r->state);
}

/* Uniform float in [0, 1): the top 24 bits, so 1.0 is never returned. */
static inline float rng_next(struct rng *r)
{
        return (float)(rng_next_u64(r) >> 40) * 0x1p-24f;
}

#endif
