/* State estimation between camera frames (Sec 5.4), mirrors magman/estimation.py.
 *
 * Contract (as the Python's): mm_estimator_reset(positions, velocities, t)
 * states the balls' state at t; then mm_estimator_update(t, measurements,
 * applied) once per control tick at increasing t, with the model force held
 * since the previous call and the measurements the supervisor accepted, oldest
 * capture first.  Times in time units (magman_fw.h); intervals within 1e-9 of
 * a whole number of control periods are stepped with exactly the period. */
#include <math.h>
#include <string.h>

#include "magman_fw.h"

static int row_finite(const float v[2]) { return mm_isfinite(v[0]) && mm_isfinite(v[1]); }

/* An interval rounded to a whole number of periods if within MM_TU_SNAP of one
 * (snap_interval: the Python's 1e-9 of a period). */
mm_tu_t mm_snap_interval(mm_tu_t iv)
{
    const mm_tu_t n = (iv + MM_TU_PER_TICK / 2) >> 31; /* nearest whole period */
    const mm_tu_t rest = iv - n * MM_TU_PER_TICK;
    if (n >= 0 && rest <= MM_TU_SNAP && rest >= -MM_TU_SNAP)
        return n * MM_TU_PER_TICK;
    return iv;
}

static float seconds(const mm_est_model_t *m, mm_tu_t d)
{
    return d == MM_TU_PER_TICK ? m->dt : (float)d * m->s_per_tu;
}

/* Hold the force for dt (model_steps_kernel, one step): exact for the double
 * integrator of Eq. 5.1/5.4; friction and slope gravity at the step's start. */
void mm_model_step(const mm_est_model_t *m, float pos[][2], float vel[][2],
                   const float force[][2], int B, float dt)
{
    for (int b = 0; b < B; ++b) {
        float ax = (force[b][0] - m->friction_b * vel[b][0]) / m->inertance_kg;
        float ay = (force[b][1] - m->friction_b * vel[b][1]) / m->inertance_kg;
        if (m->use_slopes) {
            float hx, hy;
            mm_surface_gradient(&m->surface, pos[b][0], pos[b][1], &hx, &hy);
            /* simplified model on z = h: gravity's share along the slope */
            const float q = m->k_grav / (1.0f + hx * hx + hy * hy);
            ax -= q * hx;
            ay -= q * hy;
        }
        pos[b][0] += dt * vel[b][0] + 0.5f * dt * dt * ax;
        pos[b][1] += dt * vel[b][1] + 0.5f * dt * dt * ay;
        vel[b][0] += dt * ax;
        vel[b][1] += dt * ay;
    }
}

/* EstimatorModel.step with an interval: whole control periods, then the rest
 * (split_interval). */
static void model_step_interval(const mm_est_model_t *m, float pos[][2], float vel[][2],
                                const float force[][2], int B, mm_tu_t interval)
{
    const mm_tu_t iv = mm_snap_interval(interval);
    if (iv <= 0)
        return;
    const mm_tu_t n = iv >> 31;
    mm_tu_t rest = iv - n * MM_TU_PER_TICK;
    if (rest <= MM_TU_SNAP)
        rest = 0;
    for (mm_tu_t i = 0; i < n; ++i)
        mm_model_step(m, pos, vel, force, B, m->dt);
    if (rest > 0)
        mm_model_step(m, pos, vel, force, B, seconds(m, rest));
}

static void observer_reset(mm_observer_t *o, const float pos[][2], const float vel[][2],
                           mm_tu_t t)
{
    memcpy(o->pos, pos, sizeof o->pos);
    memcpy(o->vel, vel, sizeof o->vel);
    o->has_y_held = 0;
    o->t_last = t;
}

void mm_estimator_reset(mm_estimator_t *e, const float positions[][2],
                        const float velocities[][2], mm_tu_t t)
{
    for (int b = 0; b < MM_MAX_BALLS; ++b) {
        for (int j = 0; j < 2; ++j) {
            const int in = b < e->n_balls;
            e->pos[b][j] = e->z_pos[b][j] = in ? positions[b][j] : 0.0f;
            e->vel[b][j] = e->z_vel[b][j] = in && velocities ? velocities[b][j] : 0.0f;
        }
    }
    observer_reset(&e->obs, (const float(*)[2])e->pos, (const float(*)[2])e->vel, t);
    e->t_last = t;
    e->has_z = 0;
    e->z_t = 0;
    /* P = diag(R, 0.5^2): shared by every ball and axis */
    e->p[0][0] = e->r_var;
    e->p[0][1] = e->p[1][0] = 0.0f;
    e->p[1][1] = 0.25f;
    e->seg_head = e->seg_count = 0;
}

/* Time since the previous call (snapped to whole periods); remembers t. */
static mm_tu_t elapsed(mm_tu_t *t_last, mm_tu_t t)
{
    const mm_tu_t d = mm_snap_interval(t - *t_last);
    *t_last = t;
    return d;
}

/* LinearObserver.update: Eq. 5.5, x(k+1) = Phi x(k) + Gamma tau(k) + L (y(k) - C x(k)),
 * with the newest frame held between frames. */
static void observer_update(const mm_estimator_t *e, mm_observer_t *o, mm_tu_t t,
                            const mm_measurement_t *meas, int n_meas, const float applied[][2])
{
    const int B = e->n_balls;
    const float pitch = e->model.pitch_m;
    const mm_tu_t d = elapsed(&o->t_last, t);
    if (d > 0) {
        float innov[MM_MAX_BALLS][2];
        for (int b = 0; b < B; ++b) {
            for (int j = 0; j < 2; ++j) {
                float v = 0.0f;
                if (o->has_y_held) {
                    v = o->y_held[b][j] - o->pos[b][j] / pitch;
                    if (!mm_isfinite(v))
                        v = 0.0f;
                }
                innov[b][j] = v;
            }
        }
        model_step_interval(&e->model, o->pos, o->vel, applied, B, d);
        for (int b = 0; b < B; ++b) {
            for (int j = 0; j < 2; ++j) {
                o->pos[b][j] += e->gain[0] * innov[b][j];
                o->vel[b][j] += e->gain[1] * innov[b][j];
            }
        }
    }
    for (int i = 0; i < n_meas; ++i) {
        for (int b = 0; b < B; ++b) {
            const int ok = row_finite(meas[i].positions_m[b]);
            for (int j = 0; j < 2; ++j)
                o->y_held[b][j] = ok ? meas[i].positions_m[b][j] / pitch : NAN; /* [d_c] */
        }
        o->has_y_held = 1;
    }
}

/* ---- the predictor's force record ---- */

static mm_segment_t *segment(mm_estimator_t *e, int i)
{
    return &e->seg[(e->seg_head + i) % MM_SEGMENTS];
}

static void push_segment(mm_estimator_t *e, mm_tu_t start, mm_tu_t length, const float f[][2])
{
    if (e->seg_count == MM_SEGMENTS) { /* full: drop the oldest (see MM_SEGMENTS) */
        e->seg_head = (e->seg_head + 1) % MM_SEGMENTS;
        --e->seg_count;
    }
    mm_segment_t *s = segment(e, e->seg_count++);
    s->start = start;
    s->length = length;
    memcpy(s->force, f, sizeof(float) * 2u * (unsigned)e->n_balls);
}

typedef void (*piece_fn)(mm_estimator_t *e, const float f[][2], mm_tu_t d, void *ctx);

/* Forces and durations covering [a, b), zero where none is stored (_pieces). */
static void walk_pieces(mm_estimator_t *e, mm_tu_t a, mm_tu_t b, piece_fn fn, void *ctx)
{
    static const float zero[MM_MAX_BALLS][2];
    mm_tu_t t = a;
    for (int i = 0; i < e->seg_count; ++i) {
        const mm_segment_t *s = segment(e, i);
        const mm_tu_t end = s->start + s->length;
        if (end <= t)
            continue;
        if (s->start >= b)
            break;
        if (s->start > t) { /* a gap in the record: nothing was applied */
            const mm_tu_t gap = mm_snap_interval(s->start - t);
            if (gap > 0)
                fn(e, zero, gap, ctx);
            t = s->start;
        }
        const mm_tu_t stop = end < b ? end : b;
        const mm_tu_t piece =
            (t == s->start && stop == end) ? s->length : mm_snap_interval(stop - t);
        if (piece > 0)
            fn(e, (const float(*)[2])s->force, piece, ctx);
        t = stop;
    }
    if (t < b) {
        const mm_tu_t rest = mm_snap_interval(b - t);
        if (rest > 0)
            fn(e, zero, rest, ctx);
    }
}

typedef struct {
    float (*pos)[2], (*vel)[2];
} state_ref_t;

static void propagate_piece(mm_estimator_t *e, const float f[][2], mm_tu_t d, void *ctx)
{
    state_ref_t *s = ctx;
    mm_model_step(&e->model, s->pos, s->vel, f, e->n_balls, seconds(&e->model, d));
}

/* P <- Phi P Phi^T + Q over one piece, Q = g g^T (s_f^2 + s_rel^2 |f|_max^2),
 * g = [d^2/2, d] / I (white acceleration noise held over the piece). */
static void covariance_piece(mm_estimator_t *e, const float f[][2], mm_tu_t d_u, void *ctx)
{
    (void)ctx;
    const float d = seconds(&e->model, d_u);
    float f2 = 0.0f;
    for (int b = 0; b < e->n_balls; ++b)
        f2 = mm_max(f2, f[b][0] * f[b][0] + f[b][1] * f[b][1]);
    const float s = e->force_var + e->rel_var * f2;
    const float g0 = 0.5f * d * d / e->model.inertance_kg, g1 = d / e->model.inertance_kg;
    const float p00 = e->p[0][0], p01 = e->p[0][1], p11 = e->p[1][1];
    e->p[0][0] = p00 + 2.0f * d * p01 + d * d * p11 + g0 * g0 * s;
    e->p[0][1] = p01 + d * p11 + g0 * g1 * s;
    e->p[1][0] = e->p[0][1];
    e->p[1][1] = p11 + g1 * g1 * s;
}

static void propagate(mm_estimator_t *e, float pos[][2], float vel[][2], mm_tu_t a, mm_tu_t b)
{
    if (b <= a)
        return;
    state_ref_t s = {pos, vel};
    walk_pieces(e, a, b, propagate_piece, &s);
}

/* Kalman correction at the frame's capture instant (_correct). */
static void predictor_correct(mm_estimator_t *e, const mm_measurement_t *m)
{
    const int B = e->n_balls;
    const mm_tu_t c = m->capture;
    if (!e->has_z) {
        for (int b = 0; b < B; ++b)
            if (row_finite(m->positions_m[b])) {
                e->z_pos[b][0] = m->positions_m[b][0];
                e->z_pos[b][1] = m->positions_m[b][1];
            }
        e->z_t = c;
        e->has_z = 1;
        return;
    }
    if (c < e->z_t) /* older than the filtered state: nothing to learn from it */
        return;
    propagate(e, e->z_pos, e->z_vel, e->z_t, c);
    walk_pieces(e, e->z_t, c, covariance_piece, NULL);
    e->z_t = c;
    const float k0 = e->p[0][0] / (e->p[0][0] + e->r_var);
    const float k1 = e->p[1][0] / (e->p[0][0] + e->r_var);
    for (int b = 0; b < B; ++b) {
        const int ok = row_finite(m->positions_m[b]);
        for (int j = 0; j < 2; ++j) {
            const float innov = ok ? m->positions_m[b][j] - e->z_pos[b][j] : 0.0f;
            e->z_pos[b][j] += k0 * innov;
            e->z_vel[b][j] += k1 * innov;
        }
    }
    /* P <- P - K P[0, :] */
    const float p00 = e->p[0][0], p01 = e->p[0][1], p10 = e->p[1][0], p11 = e->p[1][1];
    e->p[0][0] = p00 - k0 * p00;
    e->p[0][1] = p01 - k0 * p01;
    e->p[1][0] = p10 - k1 * p00;
    e->p[1][1] = p11 - k1 * p01;
}

/* DelayCompensatingPredictor.update: store the last force; on frames, correct
 * at their capture times and predict to now over each frame's measured age. */
static void predictor_update(mm_estimator_t *e, mm_tu_t t, const mm_measurement_t *meas,
                             int n_meas, const float applied[][2])
{
    const mm_tu_t t_prev = e->t_last;
    const mm_tu_t d = elapsed(&e->t_last, t);
    if (d > 0)
        push_segment(e, t_prev, d, applied);
    if (n_meas == 0) {
        if (d > 0)
            model_step_interval(&e->model, e->pos, e->vel,
                                (const float(*)[2])segment(e, e->seg_count - 1)->force,
                                e->n_balls, d);
        return;
    }
    for (int i = 0; i < n_meas; ++i)
        predictor_correct(e, &meas[i]);
    const mm_tu_t c = e->z_t;
    memcpy(e->pos, e->z_pos, sizeof e->pos);
    memcpy(e->vel, e->z_vel, sizeof e->vel);
    propagate(e, e->pos, e->vel, c, t);
    /* forget the forces before the newest capture (no frame can correct before it) */
    while (e->seg_count > 0 && !(segment(e, 0)->start + segment(e, 0)->length > c)) {
        e->seg_head = (e->seg_head + 1) % MM_SEGMENTS;
        --e->seg_count;
    }
}

void mm_estimator_update(mm_estimator_t *e, mm_tu_t t, const mm_measurement_t *meas,
                         int n_meas, const float applied[][2], float out[][4])
{
    const int B = e->n_balls;
    if (e->kind == MM_EST_PREDICTOR) {
        predictor_update(e, t, meas, n_meas, applied);
    } else if (e->kind == MM_EST_OBSERVER) {
        observer_update(e, &e->obs, t, meas, n_meas, applied);
        e->t_last = t;
        memcpy(e->pos, e->obs.pos, sizeof e->pos);
        memcpy(e->vel, e->obs.vel, sizeof e->vel);
    } else {
        /* ResetEstimator: simulate the model; on a new frame reset to (measured
         * position, observer velocity) (Eq. 5.8). */
        observer_update(e, &e->obs, t, meas, n_meas, applied);
        const mm_tu_t d = elapsed(&e->t_last, t);
        if (d > 0)
            model_step_interval(&e->model, e->pos, e->vel, applied, B, d);
        for (int i = 0; i < n_meas; ++i) {
            for (int b = 0; b < B; ++b) {
                if (!row_finite(meas[i].positions_m[b]))
                    continue;
                e->pos[b][0] = meas[i].positions_m[b][0];
                e->pos[b][1] = meas[i].positions_m[b][1];
                e->vel[b][0] = e->obs.vel[b][0];
                e->vel[b][1] = e->obs.vel[b][1];
            }
        }
    }
    for (int b = 0; b < B; ++b) {
        out[b][0] = e->pos[b][0];
        out[b][1] = e->pos[b][1];
        out[b][2] = e->vel[b][0];
        out[b][3] = e->vel[b][1];
    }
}
