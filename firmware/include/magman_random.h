/* magman random: numpy's default_rng in C99, for the twin's camera noise.
 *
 * The same numbers as numpy draws, bit for bit (tests/test_random_c.py):
 * mm_rng_seed(r, seed) is np.random.default_rng(seed) (SeedSequence(seed) seeding
 * a PCG64), mm_rng_next_uint64 its bit_generator.random_raw(), mm_rng_next_double
 * Generator.random(), mm_rng_standard_normal and mm_rng_normal Generator's
 * standard_normal() and normal(loc, scale), one value per call, in the order
 * numpy fills an array (C order).  Only <stdint.h> and <math.h>: no 128-bit
 * integers (MSVC has none), no heap, no globals.  Build without contraction
 * (gcc's default with -std=c99): the wedge test must round as numpy's does.
 */
#ifndef MAGMAN_RANDOM_H
#define MAGMAN_RANDOM_H

#include <stdint.h>

/* PCG64's 128-bit LCG state and increment (odd), as 64-bit halves.  numpy's
 * PCG64 also buffers a 32-bit half for its 32-bit draws, which none of the
 * draws here use. */
typedef struct {
    uint64_t state_hi, state_lo;
    uint64_t inc_hi, inc_lo;
} mm_rng_t;

/* np.random.default_rng(seed) for a seed below 2^64. */
void mm_rng_seed(mm_rng_t *r, uint64_t seed);

/* The next 64 bits (PCG64 XSL-RR 128/64). */
uint64_t mm_rng_next_uint64(mm_rng_t *r);

/* Uniform on [0, 1) with 53 bits: (next_uint64 >> 11) * 2^-53. */
double mm_rng_next_double(mm_rng_t *r);

/* Standard normal (numpy's 256-layer ziggurat). */
double mm_rng_standard_normal(mm_rng_t *r);

/* loc + scale * standard normal. */
double mm_rng_normal(mm_rng_t *r, double loc, double scale);

#endif /* MAGMAN_RANDOM_H */
