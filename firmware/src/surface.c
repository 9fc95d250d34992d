/* Centre surface z = h(rho) (Sec 2.2, 3.2), mirrors magman/surface.py for the
 * plane and the flat region with a circular arc side (Eq. 2.3; offset by the
 * ball radius it stays an arc, r_e = r_s - r_b, Eq. 3.8). */
#include <math.h>

#include "magman_fw.h"

/* h = r - sqrt(r^2 - u^2) and its two derivatives at u = rho - R (arc_profile). */
static void arc_profile(float u, float r, float *h, float *d1, float *d2)
{
    /* keep the root's argument positive past the vertical tangent: finite, never NaN */
    const float s2 = mm_max(r * r - u * u, 1e-18f * r * r);
    const float s = sqrtf(s2);
    *h = r - s;
    *d1 = u / s;
    *d2 = r * r / (s2 * s);
}

void mm_profile_eval(const mm_surface_t *s, float rho, float *h, float *d1, float *d2)
{
    const float u = rho - s->flat_radius_m;
    if (s->kind != MM_SURFACE_FLAT_ARC || u <= 0.0f) {
        *h = *d1 = *d2 = 0.0f;
        return;
    }
    arc_profile(u, s->arc_radius_m, h, d1, d2);
}

float mm_surface_height(const mm_surface_t *s, float x, float y)
{
    float h, d1, d2;
    mm_profile_eval(s, sqrtf(x * x + y * y), &h, &d1, &d2);
    return h;
}

/* Gradient (dh/dx, dh/dy) of z = h(sqrt(x^2 + y^2)) (surface_local). */
void mm_surface_gradient(const mm_surface_t *s, float x, float y, float *hx, float *hy)
{
    const float rho = sqrtf(x * x + y * y);
    float h, d1, d2;
    mm_profile_eval(s, rho, &h, &d1, &d2);
    if (rho < 1e-12f) {
        *hx = *hy = 0.0f;
        return;
    }
    *hx = d1 * x / rho;
    *hy = d1 * y / rho;
}
