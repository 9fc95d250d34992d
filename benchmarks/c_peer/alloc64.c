/* The firmware's allocation (firmware/src/allocation.c, coilfield.c) compiled in
 * double precision, for benchmarks/c_peer.py: the same source with float read as
 * double, so that it does what magman.allocation.allocate_kernel does at its
 * precision.  Its convergence tolerance stays FLT_EPSILON-based (a looser stop:
 * never more iterations than at DBL_EPSILON). */
#include <float.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define float double
#define sqrtf sqrt
#define fabsf fabs
#include "coilfield.c"
#include "allocation.c"

/* n allocations in sequence, those with warm[i] != 0 warm-started: the inputs a
 * closed loop gave it, pos (n, B, 3) [m] and forces (n, B, 2) [N].  The weights
 * of allocation i go to w_out + i K.  Returns the iterations in all. */
long peer_alloc64(const mm_alloc_params_t *prm, const double (*coil_xy)[2], int K,
                  double strength, double depth, double q, double c3, const double *pos,
                  const double *forces, const int *warm, int B, int n, double *w_out)
{
    static mm_alloc_ws_t ws; /* one caller at a time (the benchmark) */
    mm_alloc_result_t res;
    long it = 0;
    memset(&ws, 0, sizeof ws);
    for (int i = 0; i < n; i++) {
        mm_allocate(&ws, prm, coil_xy, K, strength, depth, q, c3,
                    (const double (*)[3])(pos + (ptrdiff_t)3 * B * i),
                    (const double (*)[2])(forces + (ptrdiff_t)2 * B * i), B, warm[i], &res);
        it += res.iterations;
        for (int k = 0; k < K; k++)
            w_out[(ptrdiff_t)i * K + k] = res.weights[k];
    }
    return it;
}

unsigned peer_alloc64_params_size(void) { return (unsigned)sizeof(mm_alloc_params_t); }
