/* State estimation between camera frames (Sec 5.4), mirrors magman/estimation.py.
 *
 * Contract (as the Python's): mm_estimator_update(tick, measurement, applied)
 * once per control tick k = 0, 1, ...; applied (B, 2) [N] is the model force of
 * the activations held during tick k-1 (zeros at k = 0); the measurement is in
 * metres with NaN where a ball was not found. */
#include <math.h>
#include <string.h>

#include "magman_fw.h"

static int row_finite(const float v[2]) { return isfinite(v[0]) && isfinite(v[1]); }

/* One control period with the force held (model_steps_kernel, one tick):
 * exact for the double integrator of Eq. 5.1/5.4; friction and slope gravity at
 * the tick's start. */
void mm_model_step(const mm_est_model_t *m, float pos[][2], float vel[][2],
                   const float force[][2], int B)
{
    const float dt = m->dt;
    for (int b = 0; b < B; ++b) {
        float ax = (force[b][0] - m->friction_b * vel[b][0]) / m->inertance_kg;
        float ay = (force[b][1] - m->friction_b * vel[b][1]) / m->inertance_kg;
        if (m->use_slopes) {
            float hx, hy;
            mm_surface_gradient(&m->surface, pos[b][0], pos[b][1], &hx, &hy);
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

void mm_estimator_reset(mm_estimator_t *e, const float positions[][2])
{
    for (int b = 0; b < MM_MAX_BALLS; ++b) {
        for (int j = 0; j < 2; ++j) {
            const float p0 = b < e->n_balls ? positions[b][j] : 0.0f;
            e->pos[b][j] = e->obs_pos[b][j] = e->z_pos[b][j] = p0;
            e->vel[b][j] = e->obs_vel[b][j] = e->z_vel[b][j] = 0.0f;
            e->y_held[b][j] = NAN;
        }
    }
    e->has_y_held = 0;
    e->started = 0;
    e->obs_started = 0;
    e->has_z = 0;
    e->z_tick = 0;
    /* P = diag(R, 0.5^2): shared by every ball and axis */
    e->p[0][0] = e->r_var;
    e->p[0][1] = e->p[1][0] = 0.0f;
    e->p[1][1] = 0.25f;
    for (int i = 0; i < MM_FORCE_HISTORY; ++i)
        e->force_tick[i] = -1;
}

/* LinearObserver.update: one step of Eq. 5.5 with the measurement held during
 * the previous tick, x(k+1) = Phi x(k) + Gamma tau(k) + L (y(k) - C x(k)). */
static void observer_update(mm_estimator_t *e, int has_meas, const float meas[][2],
                            const float applied[][2])
{
    const int B = e->n_balls;
    const float pitch = e->model.pitch_m;
    if (e->obs_started) {
        float innov[MM_MAX_BALLS][2];
        for (int b = 0; b < B; ++b) {
            for (int j = 0; j < 2; ++j) {
                float v = 0.0f;
                if (e->has_y_held) {
                    v = e->y_held[b][j] - e->obs_pos[b][j] / pitch;
                    if (!isfinite(v))
                        v = 0.0f;
                }
                innov[b][j] = v;
            }
        }
        mm_model_step(&e->model, e->obs_pos, e->obs_vel, applied, B);
        for (int b = 0; b < B; ++b) {
            for (int j = 0; j < 2; ++j) {
                e->obs_pos[b][j] += e->gain[0] * innov[b][j];
                e->obs_vel[b][j] += e->gain[1] * innov[b][j];
            }
        }
    }
    e->obs_started = 1;
    if (has_meas) {
        for (int b = 0; b < B; ++b) {
            const int ok = row_finite(meas[b]);
            for (int j = 0; j < 2; ++j)
                e->y_held[b][j] = ok ? meas[b][j] / pitch : NAN; /* [d_c] */
        }
        e->has_y_held = 1;
    }
}

/* Forces applied at a tick, zero where none is stored (self.forces.get(k, zero)). */
static const float (*stored_force(const mm_estimator_t *e, int32_t k))[2]
{
    static const float zero[MM_MAX_BALLS][2];
    if (k < 0)
        return zero;
    const int i = (int)(k % MM_FORCE_HISTORY);
    return e->force_tick[i] == k ? e->forces[i] : zero;
}

static void propagate(const mm_estimator_t *e, float pos[][2], float vel[][2], int32_t start,
                      int32_t stop)
{
    for (int32_t k = start; k < stop; ++k)
        mm_model_step(&e->model, pos, vel, stored_force(e, k), e->n_balls);
}

/* DelayCompensatingPredictor.update: store the last force; on a frame, correct
 * the state at its capture tick (Kalman) and predict to now with the stored forces. */
static void predictor_update(mm_estimator_t *e, int32_t tick, int has_meas,
                             int32_t capture_tick, const float meas[][2],
                             const float applied[][2])
{
    const int B = e->n_balls;
    if (tick > 0) {
        const int i = (int)((tick - 1) % MM_FORCE_HISTORY);
        memcpy(e->forces[i], applied, sizeof(float) * 2u * (unsigned)B);
        e->force_tick[i] = tick - 1;
    }
    if (!has_meas) {
        if (tick > 0)
            mm_model_step(&e->model, e->pos, e->vel, stored_force(e, tick - 1), B);
        return;
    }
    const int32_t c = capture_tick;
    if (!e->has_z) {
        for (int b = 0; b < B; ++b)
            if (row_finite(meas[b])) {
                e->z_pos[b][0] = meas[b][0];
                e->z_pos[b][1] = meas[b][1];
            }
        e->z_tick = c;
        e->has_z = 1;
    } else {
        propagate(e, e->z_pos, e->z_vel, e->z_tick, c);
        const float dt = e->model.dt;
        for (int32_t k = e->z_tick; k < c; ++k) {
            const float(*f)[2] = stored_force(e, k);
            float f2 = 0.0f;
            for (int b = 0; b < B; ++b)
                f2 = fmaxf(f2, f[b][0] * f[b][0] + f[b][1] * f[b][1]);
            const float s = e->force_var + e->rel_var * f2;
            /* P <- Phi P Phi^T + Q, Phi = [[1, dt], [0, 1]] */
            const float p00 = e->p[0][0], p01 = e->p[0][1], p11 = e->p[1][1];
            e->p[0][0] = p00 + 2.0f * dt * p01 + dt * dt * p11 + e->q_unit[0][0] * s;
            e->p[0][1] = p01 + dt * p11 + e->q_unit[0][1] * s;
            e->p[1][0] = e->p[0][1];
            e->p[1][1] = p11 + e->q_unit[1][1] * s;
        }
        e->z_tick = c;
        const float k0 = e->p[0][0] / (e->p[0][0] + e->r_var);
        const float k1 = e->p[1][0] / (e->p[0][0] + e->r_var);
        for (int b = 0; b < B; ++b) {
            const int ok = row_finite(meas[b]);
            for (int j = 0; j < 2; ++j) {
                const float innov = ok ? meas[b][j] - e->z_pos[b][j] : 0.0f;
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
    memcpy(e->pos, e->z_pos, sizeof e->pos);
    memcpy(e->vel, e->z_vel, sizeof e->vel);
    propagate(e, e->pos, e->vel, c, tick);
}

void mm_estimator_update(mm_estimator_t *e, int32_t tick, int has_meas, int32_t capture_tick,
                         const float meas[][2], const float applied[][2], float out[][4])
{
    const int B = e->n_balls;
    if (e->kind == MM_EST_PREDICTOR) {
        predictor_update(e, tick, has_meas, capture_tick, meas, applied);
    } else if (e->kind == MM_EST_OBSERVER) {
        observer_update(e, has_meas, meas, applied);
        memcpy(e->pos, e->obs_pos, sizeof e->pos);
        memcpy(e->vel, e->obs_vel, sizeof e->vel);
    } else {
        /* ResetEstimator: simulate the model; on a new frame reset to (measured
         * position, observer velocity) (Eq. 5.8). */
        observer_update(e, has_meas, meas, applied);
        if (e->started)
            mm_model_step(&e->model, e->pos, e->vel, applied, B);
        if (has_meas) {
            for (int b = 0; b < B; ++b) {
                if (!row_finite(meas[b]))
                    continue;
                e->pos[b][0] = meas[b][0];
                e->pos[b][1] = meas[b][1];
                e->vel[b][0] = e->obs_vel[b][0];
                e->vel[b][1] = e->obs_vel[b][1];
            }
        }
    }
    e->started = 1;
    for (int b = 0; b < B; ++b) {
        out[b][0] = e->pos[b][0];
        out[b][1] = e->pos[b][1];
        out[b][2] = e->vel[b][0];
        out[b][3] = e->vel[b][1];
    }
}
