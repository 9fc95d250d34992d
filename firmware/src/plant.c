/* The simplified ball model in double precision: magman/dynamics/simplified.py in C99.
 *
 * Mirrors, function by function and operation by operation (the same IEEE
 * operations in the same order, so that the result equals the compiled Python
 * to rounding, not just to a tolerance):
 *
 *   profile_eval, surface_local   <- magman/surface.py
 *   coil_force                    <- magman/coilfield.py force_kernel
 *   ball_deriv, rolling_resist.   <- simplified.py ball_deriv, forces.py rolling_resistance
 *   pair_forces                   <- forces.py pair_forces_into
 *   resolve_contacts              <- contacts.py resolve_contacts_kernel
 *   ball_rk4, stop_within_step    <- simplified.py _ball_rk4, _stop_within_step
 *   mm_plant_advance              <- simplified.py simplified_advance_into (and its
 *                                    one-ball path _one_ball_advance, which performs
 *                                    the same operations: no separate path here)
 *
 * Build with contraction off (the C99 default of gcc with -std=c99; never
 * -ffast-math or -ffp-contract=fast): a fused multiply-add rounds once where
 * the Python rounds twice.  Python's max(a, b) is a unless b > a (pymax). */
#include <math.h>
#include <stddef.h>

#include "magman_plant.h"

static double pymax(double a, double b)
{
    return b > a ? b : a;
}

/* isfinite without <math.h>'s macro, which mingw-w64 expands through a float
 * branch that -Wconversion rejects for a double: x - x is NaN for inf and NaN. */
static int finite_d(double x)
{
    return (x - x) == 0.0;
}

/* -- surface (magman/surface.py) ------------------------------------------------ */

/* h = r - sqrt(r^2 - u^2) and its two derivatives at u (arc_profile). */
static void arc_profile(double u, double r, double *h, double *d1, double *d2)
{
    /* the root's argument kept positive past the vertical tangent: finite, never NaN */
    const double s2 = pymax(r * r - u * u, 1e-18 * r * r);
    const double s = sqrt(s2);
    *h = r - s;
    *d1 = u / s;
    *d2 = r * r / (s2 * s);
}

/* The centre surface of z = a (rho - R)^2 offset by rb (offset_parabola): the foot
 * point by Newton's method, at most 50 steps. */
static void offset_parabola(double rho, double big_r, double a, double rb, double *h,
                            double *d1, double *d2)
{
    double s = rho;
    double u, zp, q;
    int i;
    for (i = 0; i < 50; ++i) {
        double g, dg, step;
        zp = 2.0 * a * (s - big_r);
        q = sqrt(1.0 + zp * zp);
        g = s - rb * zp / q - rho;
        dg = 1.0 - rb * 2.0 * a / (q * q * q);
        step = g / dg;
        s -= step;
        if (fabs(step) < 1e-15) {
            break;
        }
    }
    u = s - big_r;
    zp = 2.0 * a * u;
    q = sqrt(1.0 + zp * zp);
    *h = a * u * u + rb / q - rb;
    *d1 = zp;
    *d2 = 2.0 * a / (1.0 - rb * 2.0 * a / (q * q * q));
}

/* h(rho) [m], dh/drho [-], d2h/drho2 [1/m] of the kind (profile_eval). */
static void profile_eval(int kind, const double *p, double rho, double *h, double *d1,
                         double *d2)
{
    double u;
    *h = *d1 = *d2 = 0.0;
    switch (kind) {
    case MM_PLANT_PLANE:
        return;
    case MM_PLANT_FLAT_ARC:
        u = rho - p[0];
        if (u > 0.0) {
            arc_profile(u, p[1], h, d1, d2);
        }
        return;
    case MM_PLANT_FLAT_PARABOLA:
        u = rho - p[0];
        if (u > 0.0) {
            *h = p[1] * u * u;
            *d1 = 2.0 * p[1] * u;
            *d2 = 2.0 * p[1];
        }
        return;
    case MM_PLANT_FLAT_PARABOLA_OFFSET:
        if (rho > p[0]) {
            offset_parabola(rho, p[0], p[1], p[2], h, d1, d2);
        }
        return;
    case MM_PLANT_CONE:
        *h = rho * p[0];
        *d1 = p[0];
        return;
    case MM_PLANT_SPHERE:
        arc_profile(rho, p[0], h, d1, d2);
        return;
    default:
        *h = *d1 = *d2 = NAN;
        return;
    }
}

void mm_plant_surface_local(const mm_plant_params_t *p, double x, double y, double out[6])
{
    const double rho = sqrt(x * x + y * y);
    double h, d1, d2, ex, ey, t;
    profile_eval(p->kind, p->surface, rho, &h, &d1, &d2);
    out[0] = h;
    if (rho < 1e-12) {
        /* on the axis the surface is flat (all kinds but the cone's apex), h'/rho -> h'' */
        out[1] = 0.0;
        out[2] = 0.0;
        out[3] = d2;
        out[4] = 0.0;
        out[5] = d2;
        return;
    }
    ex = x / rho;
    ey = y / rho;
    t = d1 / rho;
    out[1] = d1 * ex;
    out[2] = d1 * ey;
    out[3] = d2 * ex * ex + t * ey * ey;
    out[4] = (d2 - t) * ex * ey;
    out[5] = d2 * ey * ey + t * ex * ex;
}

static double height(const mm_plant_params_t *p, double x, double y)
{
    double h, d1, d2;
    profile_eval(p->kind, p->surface, sqrt(x * x + y * y), &h, &d1, &d2);
    return h;
}

/* -- forces (coilfield.py, forces.py) ------------------------------------------- */

/* The coils' force on a ball centred at (x, y, h) [N] (force_kernel). */
static void coil_force(const mm_plant_params_t *p, const double *w, double x, double y,
                       double h, double f[3])
{
    const double dz = p->depth + h;
    int k;
    f[0] = f[1] = f[2] = 0.0;
    for (k = 0; k < p->n_coils; ++k) {
        const double wk = w[k];
        double dx, dy, r2, g;
        if (wk == 0.0) {
            continue;
        }
        dx = x - p->coil_xy[k][0];
        dy = y - p->coil_xy[k][1];
        r2 = dx * dx + dy * dy + dz * dz;
        g = p->strength * wk / (r2 * r2 * r2);
        f[0] -= g * dx;
        f[1] -= g * dy;
        f[2] -= g * dz;
    }
}

/* Rolling resistance into r [N]; 1 when static contact holds a ball at rest
 * (rolling_resistance: N = m c_n - F.n, -mu N v/|v| rolling, -F_t or
 * -mu N F_t/|F_t| at rest). */
static int rolling_resistance(const double f[3], const double v[3], const double n[3],
                              double c_n, double m, double mu, double r[3])
{
    const double fn = f[0] * n[0] + f[1] * n[1] + f[2] * n[2];
    const double normal = m * c_n - fn;
    double speed, t[3], ft, limit, k;
    r[0] = r[1] = r[2] = 0.0;
    if (!(normal > 0.0) || mu <= 0.0) {
        return 0;
    }
    speed = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (speed > 0.0) {
        k = mu * normal / speed;
        r[0] = -k * v[0];
        r[1] = -k * v[1];
        r[2] = -k * v[2];
        return 0;
    }
    t[0] = f[0] - fn * n[0];
    t[1] = f[1] - fn * n[1];
    t[2] = f[2] - fn * n[2];
    ft = sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
    limit = mu * normal;
    if (ft <= limit) {
        r[0] = -t[0];
        r[1] = -t[1];
        r[2] = -t[2];
        return 1;
    }
    k = limit / ft;
    r[0] = -k * t[0];
    r[1] = -k * t[1];
    r[2] = -k * t[2];
    return 0;
}

/* Induced-dipole attraction c / d^4 between every pair, into out (stride 4, the
 * first three columns) [N] (pair_forces_into; distance floored at 1 mm). */
static void pair_forces(const mm_plant_params_t *p, const double *xs, int nb, double *out)
{
    int i, j;
    for (i = 0; i < nb; ++i) {
        out[4 * i] = out[4 * i + 1] = out[4 * i + 2] = 0.0;
    }
    if (p->attraction == 0.0 || nb < 2) {
        return;
    }
    for (i = 0; i < nb; ++i) {
        const double hi = height(p, xs[4 * i], xs[4 * i + 1]);
        for (j = i + 1; j < nb; ++j) {
            const double dx = xs[4 * j] - xs[4 * i];
            const double dy = xs[4 * j + 1] - xs[4 * i + 1];
            const double dz = height(p, xs[4 * j], xs[4 * j + 1]) - hi;
            const double d = pymax(sqrt(dx * dx + dy * dy + dz * dz), 1e-3);
            const double f = p->attraction / (d * d * d * d * d); /* |F| / d */
            out[4 * i] += f * dx;
            out[4 * i + 1] += f * dy;
            out[4 * i + 2] += f * dz;
            out[4 * j] -= f * dx;
            out[4 * j + 1] -= f * dy;
            out[4 * j + 2] -= f * dz;
        }
    }
}

/* -- the ball's motion (simplified.py) ------------------------------------------ */

/* dx/dt (4) of one ball at y (4), the other balls' force extra (3) held (ball_deriv). */
static void ball_deriv(const mm_plant_params_t *p, const double *w, const double *y,
                       const double *extra, double *out)
{
    const double x = y[0], yy = y[1], vx = y[2], vy = y[3];
    double s[6], f[3], c, qx, qy, gg, dot, vz, hx, hy;
    mm_plant_surface_local(p, x, yy, s);
    hx = s[1];
    hy = s[2];
    vz = hx * vx + hy * vy;
    coil_force(p, w, x, yy, s[0], f);
    f[0] += p->mass * p->gravity[0] - p->friction_b * vx + extra[0];
    f[1] += p->mass * p->gravity[1] - p->friction_b * vy + extra[1];
    f[2] += p->mass * p->gravity[2] - p->friction_b * vz + extra[2];
    c = vx * vx * s[3] + 2.0 * vx * vy * s[4] + vy * vy * s[5];
    if (p->rolling_resistance > 0.0) {
        const double iq = 1.0 / sqrt(1.0 + hx * hx + hy * hy);
        const double v[3] = {vx, vy, vz};
        const double n[3] = {-hx * iq, -hy * iq, iq};
        double r[3];
        if (rolling_resistance(f, v, n, c * iq, p->mass, p->rolling_resistance, r)) {
            out[0] = out[1] = out[2] = out[3] = 0.0; /* static contact: at rest */
            return;
        }
        f[0] += r[0];
        f[1] += r[1];
        f[2] += r[2];
    }
    qx = (f[0] + f[2] * hx) / p->inertance - hx * c;
    qy = (f[1] + f[2] * hy) / p->inertance - hy * c;
    gg = 1.0 / (1.0 + hx * hx + hy * hy);
    dot = hx * qx + hy * qy;
    out[0] = vx;
    out[1] = vy;
    out[2] = qx - hx * dot * gg;
    out[3] = qy - hy * dot * gg;
}

/* dx/dt of all balls at xs into out (B x 4); extra (B x 4) is scratch
 * (simplified_rhs_into). */
static void rhs_all(const mm_plant_params_t *p, const double *w, const double *xs, int nb,
                    double *extra, double *out)
{
    int i;
    pair_forces(p, xs, nb, extra);
    for (i = 0; i < nb; ++i) {
        ball_deriv(p, w, xs + 4 * i, extra + 4 * i, out + 4 * i);
    }
}

/* Whether a (stage) state's velocity points against v0 or is zero (_reverses). */
static int reverses(const double *y, double v0x, double v0y)
{
    return y[2] * v0x + y[3] * v0y <= 0.0;
}

/* One RK4 step h of one ball into out, extra held; whether a stage or the result
 * reverses the start velocity (_ball_rk4). */
static int ball_rk4(const mm_plant_params_t *p, const double *w, const double *y, double h,
                    const double *extra, double *out)
{
    double k1[4], k2[4], k3[4], k4[4], s2[4], s3[4], s4[4];
    int j;
    ball_deriv(p, w, y, extra, k1);
    for (j = 0; j < 4; ++j) {
        s2[j] = y[j] + 0.5 * h * k1[j];
    }
    ball_deriv(p, w, s2, extra, k2);
    for (j = 0; j < 4; ++j) {
        s3[j] = y[j] + 0.5 * h * k2[j];
    }
    ball_deriv(p, w, s3, extra, k3);
    for (j = 0; j < 4; ++j) {
        s4[j] = y[j] + h * k3[j];
    }
    ball_deriv(p, w, s4, extra, k4);
    for (j = 0; j < 4; ++j) {
        out[j] = y[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
    return reverses(s2, y[2], y[3]) || reverses(s3, y[2], y[3]) || reverses(s4, y[2], y[3])
           || reverses(out, y[2], y[3]);
}

/* Redo a step y0 -> y1 in which rolling resistance reverses the ball, in place in
 * y1 (_stop_within_step): the stop located by bisection on the step length, v set
 * to 0 there, the rest of the step from rest; a reversal leaving more speed than
 * mu_r |g| h is a sharp turn and keeps the plain step. */
static void stop_within_step(const mm_plant_params_t *p, const double *w, const double *y0,
                             double *y1, double h, const double *extra)
{
    const double *gv = p->gravity;
    double lo = 0.0, hi = h, ylo[4], yt[4], g;
    int i, j;
    for (j = 0; j < 4; ++j) {
        ylo[j] = y0[j];
    }
    for (i = 0; i < 60; ++i) {
        const double mid = 0.5 * (lo + hi);
        if (ball_rk4(p, w, y0, mid, extra, yt)) {
            hi = mid;
        } else {
            lo = mid;
            for (j = 0; j < 4; ++j) {
                ylo[j] = yt[j];
            }
        }
        if (hi - lo <= 1e-12 * h) {
            break;
        }
    }
    g = sqrt(gv[0] * gv[0] + gv[1] * gv[1] + gv[2] * gv[2]);
    if (sqrt(ylo[2] * ylo[2] + ylo[3] * ylo[3]) > p->rolling_resistance * g * h) {
        return;
    }
    ylo[2] = 0.0;
    ylo[3] = 0.0;
    (void)ball_rk4(p, w, ylo, h - lo, extra, y1);
}

/* Separate overlapping balls and apply the impact impulse, in place; the impacts
 * faster than 1 mm/s (resolve_contacts_kernel). */
static int resolve_contacts(const mm_plant_params_t *p, double *xs, int nb)
{
    const double dmin = 2.0 * p->ball_radius;
    int impacts = 0, i, j;
    for (i = 0; i < nb; ++i) {
        for (j = i + 1; j < nb; ++j) {
            double *a = xs + 4 * i, *b = xs + 4 * j;
            const double hi = height(p, a[0], a[1]);
            const double hj = height(p, b[0], b[1]);
            const double dx = b[0] - a[0];
            const double dy = b[1] - a[1];
            const double dz = hj - hi;
            const double d = sqrt(dx * dx + dy * dy + dz * dz);
            double dh, nx, ny, need, push, vn;
            if (d >= dmin) {
                continue;
            }
            dh = sqrt(dx * dx + dy * dy);
            if (dh < 1e-12) {
                nx = 1.0;
                ny = 0.0;
            } else {
                nx = dx / dh;
                ny = dy / dh;
            }
            /* horizontal separation that restores a 3D distance of 2 r_b */
            need = sqrt(pymax(dmin * dmin - dz * dz, 0.0));
            push = 0.5 * (need - dh) + 1e-12;
            a[0] -= push * nx;
            a[1] -= push * ny;
            b[0] += push * nx;
            b[1] += push * ny;
            vn = (b[2] - a[2]) * nx + (b[3] - a[3]) * ny;
            if (vn < 0.0) {
                const double k = 0.5 * (1.0 + p->restitution) * vn;
                a[2] += k * nx;
                a[3] += k * ny;
                b[2] -= k * nx;
                b[3] -= k * ny;
                if (vn < -1e-3) { /* slower: balls resting against each other */
                    ++impacts;
                }
            }
        }
    }
    return impacts;
}

/* -- the period ------------------------------------------------------------------ */

int mm_plant_advance(const mm_plant_params_t *p, double *xs, const double *w, int n_balls,
                     double dt, double *work, long *impacts)
{
    const int n4 = 4 * n_balls;
    double *x0, *k[4], *stage[3], *xn, *extra;
    double step, half, sixth, ratio;
    int n, it, st, i;
    if (p == NULL || xs == NULL || w == NULL || work == NULL || n_balls < 1
        || p->n_coils < 0 || p->n_coils > MM_PLANT_MAX_COILS || !(p->physics_dt > 0.0)
        || !(dt >= 0.0)) {
        return MM_PLANT_BAD_INPUT;
    }
    ratio = dt / p->physics_dt;
    if (!(ratio < 1e9)) { /* also catches an infinite dt */
        return MM_PLANT_BAD_INPUT;
    }
    /* substeps(dt, max_dt): equal steps no longer than physics_dt */
    n = (int)ceil(ratio - 1e-9);
    if (n < 1) {
        n = 1;
    }
    step = dt / (double)n;
    half = 0.5 * step;
    sixth = step / 6.0;
    x0 = work;
    for (st = 0; st < 4; ++st) {
        k[st] = work + (1 + st) * n4;
    }
    for (st = 0; st < 3; ++st) {
        stage[st] = work + (5 + st) * n4;
    }
    xn = work + 8 * n4;
    extra = work + 9 * n4;
    for (i = 0; i < n4; ++i) {
        x0[i] = xs[i];
    }
    for (it = 0; it < n; ++it) {
        for (st = 0; st < 4; ++st) {
            rhs_all(p, w, st == 0 ? x0 : stage[st - 1], n_balls, extra, k[st]);
            if (st < 3) {
                const double c = st == 2 ? step : half;
                for (i = 0; i < n4; ++i) {
                    stage[st][i] = xs[i] + c * k[st][i];
                }
            }
        }
        for (i = 0; i < n4; ++i) {
            xn[i] = xs[i] + sixth * (k[0][i] + 2.0 * k[1][i] + 2.0 * k[2][i] + k[3][i]);
        }
        for (i = 0; i < n4; ++i) {
            if (!finite_d(xn[i])) {
                return MM_PLANT_NON_FINITE; /* xs still holds the step's start */
            }
        }
        if (p->rolling_resistance > 0.0) {
            int held = 0; /* the pair forces at the step's start, once, in extra */
            for (i = 0; i < n_balls; ++i) {
                const double v0x = xs[4 * i + 2], v0y = xs[4 * i + 3];
                if ((v0x != 0.0 || v0y != 0.0)
                    && (reverses(stage[0] + 4 * i, v0x, v0y)
                        || reverses(stage[1] + 4 * i, v0x, v0y)
                        || reverses(stage[2] + 4 * i, v0x, v0y)
                        || reverses(xn + 4 * i, v0x, v0y))) {
                    if (!held) {
                        pair_forces(p, xs, n_balls, extra);
                        held = 1;
                    }
                    stop_within_step(p, w, xs + 4 * i, xn + 4 * i, step, extra + 4 * i);
                }
            }
        }
        if (n_balls > 1) {
            const int hits = resolve_contacts(p, xn, n_balls);
            if (impacts != NULL) {
                *impacts += hits;
            }
        }
        for (i = 0; i < n_balls; ++i) {
            const double x = xn[4 * i], y = xn[4 * i + 1];
            if (x * x + y * y >= p->rho_max * p->rho_max) {
                return MM_PLANT_LEFT_SURFACE; /* xs still holds the step's start */
            }
        }
        for (i = 0; i < n4; ++i) {
            xs[i] = xn[i];
            x0[i] = xn[i];
        }
    }
    return MM_PLANT_OK;
}

unsigned mm_plant_sizeof_params(void)
{
    return (unsigned)sizeof(mm_plant_params_t);
}

void mm_plant_offsets(unsigned offsets[MM_PLANT_N_FIELDS])
{
    offsets[0] = (unsigned)offsetof(mm_plant_params_t, kind);
    offsets[1] = (unsigned)offsetof(mm_plant_params_t, n_coils);
    offsets[2] = (unsigned)offsetof(mm_plant_params_t, surface);
    offsets[3] = (unsigned)offsetof(mm_plant_params_t, coil_xy);
    offsets[4] = (unsigned)offsetof(mm_plant_params_t, strength);
    offsets[5] = (unsigned)offsetof(mm_plant_params_t, depth);
    offsets[6] = (unsigned)offsetof(mm_plant_params_t, mass);
    offsets[7] = (unsigned)offsetof(mm_plant_params_t, inertance);
    offsets[8] = (unsigned)offsetof(mm_plant_params_t, gravity);
    offsets[9] = (unsigned)offsetof(mm_plant_params_t, friction_b);
    offsets[10] = (unsigned)offsetof(mm_plant_params_t, rolling_resistance);
    offsets[11] = (unsigned)offsetof(mm_plant_params_t, attraction);
    offsets[12] = (unsigned)offsetof(mm_plant_params_t, ball_radius);
    offsets[13] = (unsigned)offsetof(mm_plant_params_t, restitution);
    offsets[14] = (unsigned)offsetof(mm_plant_params_t, physics_dt);
    offsets[15] = (unsigned)offsetof(mm_plant_params_t, rho_max);
}
