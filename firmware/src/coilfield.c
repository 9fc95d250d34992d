/* The coils' force on a steel ball (Sec 1.4), mirrors magman/coilfield.py. */
#include <math.h>

#include "magman_fw.h"

/* In-plane force per unit weight of every coil on one ball (gain_kernel):
 * Eq. 1.5, F_k = strength w_k Delta_k / |Delta_k|^6 with Delta_k from the ball
 * to the coil point a depth d + h below the ball centre [N]. */
void mm_gain_kernel(float x, float y, float h, const float coil_xy[][2], int n_coils,
                    float strength, float depth, float gx[], float gy[])
{
    const float dz = depth + h;
    const float dz2 = dz * dz;
    for (int k = 0; k < n_coils; ++k) {
        const float dx = coil_xy[k][0] - x;
        const float dy = coil_xy[k][1] - y;
        const float r2 = dx * dx + dy * dy + dz2;
        const float g = strength / (r2 * r2 * r2);
        gx[k] = g * dx;
        gy[k] = g * dy;
    }
}

/* w = f^2(u i_max) / f^2(i_max), q = f_quad i_max^2, c3 = f_cubic i_max^3 (Eq. 1.3). */
static float weight_of_activation(float u, float q, float c3)
{
    return (q * u * u - c3 * u * u * u) / (q - c3);
}

/* Invert w = f^2(u i_max)/f^2(i_max) for u in [0, 1] (weights_to_activations_kernel):
 * safeguarded Newton on the monotone cubic; NaN or w <= 0 -> 0, w >= 1 -> 1.
 * Stops when a step no longer changes u by more than one float32 ulp at 1
 * (2^-23): the Python's 1e-15 is below float32 resolution; that test comes
 * before the bracket safeguard (2-5 iterations instead of up to 24). */
void mm_weights_to_activations(const float w[], int n, float q, float c3, float out[])
{
    const float den = q - c3;
    for (int k = 0; k < n; ++k) {
        const float wk = w[k];
        if (!(wk > 0.0f)) { /* also catches NaN */
            out[k] = 0.0f;
            continue;
        }
        if (wk >= 1.0f) {
            out[k] = 1.0f;
            continue;
        }
        const float target = wk * den;
        float lo = 0.0f, hi = 1.0f;
        float u = sqrtf(target / q); /* a lower bound: q u^2 >= target */
        for (int it = 0; it < 30; ++it) {
            const float g = q * u * u - c3 * u * u * u - target;
            if (g > 0.0f)
                hi = u;
            else
                lo = u;
            const float dg = 2.0f * q * u - 3.0f * c3 * u * u;
            float un = dg > 0.0f ? u - g / dg : 0.5f * (lo + hi);
            /* converged first: at convergence the Newton point may sit on a bracket
             * end (lo or hi is the previous iterate), and bisecting then would crawl */
            if (fabsf(un - u) <= 1.1920929e-7f) {
                u = un;
                break;
            }
            if (!(lo < un && un < hi))
                un = 0.5f * (lo + hi);
            u = un;
        }
        out[k] = mm_clamp(u, 0.0f, 1.0f);
    }
}

/* w = f^2(u i_max)/f^2(i_max) element-wise; u clipped to [0, 1], NaN -> 0. */
void mm_activations_to_weights(const float u[], int n, float q, float c3, float out[])
{
    for (int k = 0; k < n; ++k) {
        float uk = u[k];
        uk = uk > 0.0f ? (uk < 1.0f ? uk : 1.0f) : 0.0f;
        out[k] = weight_of_activation(uk, q, c3);
    }
}
