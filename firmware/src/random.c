/* numpy's default_rng in C99: SeedSequence seeding, PCG64, the ziggurat normal.
 *
 * See magman_random.h.  Every step is integer arithmetic (exact) or the IEEE
 * operations numpy performs in the same order, so the draws are numpy's bits.
 */
#include "magman_random.h"

#include <math.h>

#include "magman_normal_tables.h"

/* ---- SeedSequence: the entropy's 32-bit words hashed into a pool of 4 ---------- */

#define SS_POOL 4
#define SS_INIT_A 0x43b0d7e5u
#define SS_MULT_A 0x931e8875u
#define SS_INIT_B 0x8b51f9ddu
#define SS_MULT_B 0x58f38dedu
#define SS_MIX_L 0xca01f9ddu
#define SS_MIX_R 0x4973f715u

/* a * b mod 2^32, through 64 bits so that no int promotion can overflow. */
static uint32_t mul32(uint32_t a, uint32_t b)
{
    return (uint32_t)(((uint64_t)a * b) & 0xffffffffu);
}

static uint32_t hashmix(uint32_t value, uint32_t *hash)
{
    value ^= *hash;
    *hash = mul32(*hash, SS_MULT_A);
    value = mul32(value, *hash);
    return value ^ (value >> 16);
}

static uint32_t mix(uint32_t x, uint32_t y)
{
    uint32_t m = (uint32_t)(mul32(SS_MIX_L, x) - mul32(SS_MIX_R, y));
    return m ^ (m >> 16);
}

/* SeedSequence(seed).generate_state(4, uint64): the int's 32-bit words, low word
 * first (0 is the one word 0), no spawn key. */
static void seed_sequence(uint64_t seed, uint64_t out[4])
{
    uint32_t entropy[2], pool[SS_POOL], words[8], hash = SS_INIT_A;
    int n = seed >> 32 ? 2 : 1, i, j;
    entropy[0] = (uint32_t)(seed & 0xffffffffu);
    entropy[1] = (uint32_t)(seed >> 32);
    for (i = 0; i < SS_POOL; i++) {
        pool[i] = hashmix(i < n ? entropy[i] : 0u, &hash);
    }
    for (i = 0; i < SS_POOL; i++) {  /* every word into every other one */
        for (j = 0; j < SS_POOL; j++) {
            if (i != j) {
                pool[j] = mix(pool[j], hashmix(pool[i], &hash));
            }
        }
    }
    hash = SS_INIT_B;
    for (i = 0; i < 8; i++) {
        uint32_t v = pool[i % SS_POOL] ^ hash;
        hash = mul32(hash, SS_MULT_B);
        v = mul32(v, hash);
        words[i] = v ^ (v >> 16);
    }
    for (i = 0; i < 4; i++) {  /* the uint32 array viewed as little-endian uint64 */
        out[i] = (uint64_t)words[2 * i] | ((uint64_t)words[2 * i + 1] << 32);
    }
}

/* ---- PCG64: a 128-bit LCG in 64-bit halves ------------------------------------- */

#define PCG_MULT_HI UINT64_C(2549297995355413924)
#define PCG_MULT_LO UINT64_C(4865540595714422341)

/* The high 64 bits of a * b, from 32-bit partial products. */
static uint64_t mulhi64(uint64_t a, uint64_t b)
{
    uint64_t a0 = a & 0xffffffffu, a1 = a >> 32, b0 = b & 0xffffffffu, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t mid = (p00 >> 32) + (p01 & 0xffffffffu) + (p10 & 0xffffffffu); /* < 3 * 2^32 */
    return p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);
}

/* state = state * MULT + inc (mod 2^128). */
static void pcg_step(mm_rng_t *r)
{
    uint64_t lo = r->state_lo * PCG_MULT_LO;
    uint64_t hi = mulhi64(r->state_lo, PCG_MULT_LO) + r->state_lo * PCG_MULT_HI
                  + r->state_hi * PCG_MULT_LO;
    r->state_lo = lo + r->inc_lo;
    r->state_hi = hi + r->inc_hi + (r->state_lo < lo ? 1u : 0u);
}

void mm_rng_seed(mm_rng_t *r, uint64_t seed)
{
    uint64_t w[4];
    seed_sequence(seed, w);
    /* PCG's srandom: inc = (initseq << 1) | 1, state = 0, step, += initstate, step;
     * numpy takes initstate = (w[0] high, w[1] low), initseq = (w[2], w[3]). */
    r->inc_hi = (w[2] << 1) | (w[3] >> 63);
    r->inc_lo = (w[3] << 1) | 1u;
    r->state_hi = 0u;
    r->state_lo = 0u;
    pcg_step(r);
    r->state_lo += w[1];
    r->state_hi += w[0] + (r->state_lo < w[1] ? 1u : 0u);
    pcg_step(r);
}

uint64_t mm_rng_next_uint64(mm_rng_t *r)
{
    uint64_t x;
    unsigned rot;
    pcg_step(r);
    /* XSL-RR: the halves xor-ed, rotated right by the top 6 bits */
    x = r->state_hi ^ r->state_lo;
    rot = (unsigned)(r->state_hi >> 58);
    return (x >> rot) | (x << ((64u - rot) & 63u));
}

double mm_rng_next_double(mm_rng_t *r)
{
    return (double)(mm_rng_next_uint64(r) >> 11) * (1.0 / 9007199254740992.0);
}

/* ---- the ziggurat --------------------------------------------------------------- */

double mm_rng_standard_normal(mm_rng_t *r)
{
    for (;;) {
        /* one draw: bits 0-7 the layer, bit 8 the sign, bits 9-60 the magnitude */
        uint64_t u = mm_rng_next_uint64(r);
        unsigned idx = (unsigned)(u & 0xffu);
        uint64_t rabs = (u >> 9) & UINT64_C(0x000fffffffffffff);
        double x = (double)rabs * mm_zig_wi[idx];  /* exact conversion: 52 bits */
        if ((u >> 8) & 1u) {
            x = -x;
        }
        if (rabs < mm_zig_ki[idx]) {
            return x;  /* inside the layer below: some 99 % of draws */
        }
        if (idx == 0) {
            /* the tail beyond r (Marsaglia): 1 - U, not U, so that log never sees 0;
             * numpy signs it with bit 8 of the magnitude, not with the sign bit */
            for (;;) {
                double xx = -MM_ZIG_NOR_INV_R * log1p(-mm_rng_next_double(r));
                double yy = -log1p(-mm_rng_next_double(r));
                if (yy + yy > xx * xx) {
                    return ((rabs >> 8) & 1u) ? -(MM_ZIG_NOR_R + xx) : MM_ZIG_NOR_R + xx;
                }
            }
        }
        /* the wedge between the layer's two heights: accept under the density */
        if ((mm_zig_fi[idx - 1] - mm_zig_fi[idx]) * mm_rng_next_double(r) + mm_zig_fi[idx]
            < exp(-0.5 * x * x)) {
            return x;
        }
    }
}

double mm_rng_normal(mm_rng_t *r, double loc, double scale)
{
    return loc + scale * mm_rng_standard_normal(r);
}
