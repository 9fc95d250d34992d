/* Controllers that ask for forces (Sec 5.5), mirrors magman/control.py. */
#include <math.h>

#include "magman_fw.h"

void mm_pid_init(mm_pid_t *pid, const mm_pid_gains_t *g, float dt, float pitch_m,
                 int channels, float output_scale)
{
    pid->gains = *g;
    pid->dt = dt;
    pid->pitch = pitch_m;
    pid->scale = output_scale;
    pid->channels = channels;
    mm_pid_reset(pid);
}

void mm_pid_reset(mm_pid_t *pid)
{
    for (int i = 0; i < 2 * MM_MAX_BALLS; ++i)
        pid->integral[i] = pid->deriv[i] = pid->prev_error[i] = 0.0f;
    pid->has_prev = 0;
}

/* Parallel PID with filtered derivative and clamping anti-windup (Eq. 5.9, PID.update):
 * tau = K_P e + K_I int(e) + K_D N s/(s + N) e on errors in coil diameters;
 * backward Euler for the derivative filter, forward Euler for the integral,
 * frozen while the output saturates in the direction the error pushes. */
void mm_pid_update(mm_pid_t *pid, const float error_m[], float out[])
{
    const mm_pid_gains_t *g = &pid->gains;
    const float limit = g->force_limit_n;
    for (int c = 0; c < pid->channels; ++c) {
        const float e = error_m[c] / pid->pitch;
        const float prev = pid->has_prev ? pid->prev_error[c] : e;
        /* d_k = (d_{k-1} + N (e_k - e_{k-1})) / (1 + N dt) */
        pid->deriv[c] = (pid->deriv[c] + g->n * (e - prev)) / (1.0f + g->n * pid->dt);
        pid->prev_error[c] = e;
        const float raw = g->kp * e + pid->integral[c] + g->kd * pid->deriv[c];
        const float o = mm_clamp(raw, -limit, limit);
        const int frozen = (raw != o) && (e * raw > 0.0f);
        pid->integral[c] += (g->ki * pid->dt) * (frozen ? 0.0f : e);
        out[c] = pid->scale * o;
    }
    pid->has_prev = 1;
}

/* Piecewise-linear reference of an oscillation through the centre (Fig. 5.4,
 * OscillationReference.__call__): ramps at +-speed, rests at +-amplitude. */
void mm_osc_reference(const mm_osc_reference_t *r, float t, float *pos, float *vel)
{
    const float v = r->speed_m_s, a = r->amplitude_m;
    const float ramp = 2.0f * a / v;
    const float rest = mm_max(0.5f * r->period_s - ramp, 0.0f);
    const float full = 2.0f * (ramp + rest);
    float tau = fmodf(t + 0.5f * ramp + 0.5f * rest, full);
    if (tau < 0.0f)
        tau += full; /* Python's % is non-negative */
    *vel = 0.0f;
    if (tau < 0.5f * rest) {
        *pos = -a;
        return;
    }
    tau -= 0.5f * rest;
    if (tau < ramp) {
        *pos = -a + v * tau;
        *vel = v;
        return;
    }
    tau -= ramp;
    if (tau < rest) {
        *pos = a;
        return;
    }
    tau -= rest;
    if (tau < ramp) {
        *pos = a - v * tau;
        *vel = -v;
        return;
    }
    *pos = -a;
}

void mm_controller_reset(mm_controller_t *c)
{
    mm_pid_reset(&c->pid_x);
    mm_pid_reset(&c->pid_y);
    for (int b = 0; b < MM_MAX_BALLS; ++b)
        c->direction[b] = 0.0f;
}

static float rowdot(const float a[], const float b[2]) { return a[0] * b[0] + a[1] * b[1]; }

/* Desired forces (B, 2) [N] at time t [s] from the estimate (B, 4) [m, m/s];
 * ref (B, 2) receives the reference positions (NaN: none). */
void mm_controller_compute(mm_controller_t *c, float t, const float est[][4],
                           float force[][2], float ref[][2])
{
    const int B = c->n_balls;
    float err[2 * MM_MAX_BALLS] = {0.0f}, fa[2 * MM_MAX_BALLS], fp[MM_MAX_BALLS];
    for (int b = 0; b < B; ++b) {
        ref[b][0] = ref[b][1] = NAN;
        err[2 * b] = err[2 * b + 1] = fa[2 * b] = fa[2 * b + 1] = fp[b] = 0.0f;
    }
    if (c->kind == MM_CTRL_POSITION_HOLD) {
        /* PositionHold.compute: PID of both coordinates to the set point */
        for (int b = 0; b < B; ++b) {
            err[2 * b] = c->target[b][0] - est[b][0];
            err[2 * b + 1] = c->target[b][1] - est[b][1];
        }
        mm_pid_update(&c->pid_y, err, fa);
        for (int b = 0; b < B; ++b) {
            force[b][0] = fa[2 * b];
            force[b][1] = fa[2 * b + 1];
        }
        return;
    }
    /* _PerpendicularRegulation: PID of the coordinate across the axis, to zero */
    for (int b = 0; b < B; ++b)
        err[b] = -rowdot(est[b], c->perp[b]);
    if (c->kind == MM_CTRL_REFERENCE_TRACKING) {
        /* ReferenceTracking.compute: PID_x toward the reference along the axis */
        float e_along[MM_MAX_BALLS];
        for (int b = 0; b < B; ++b) {
            float rp, rv;
            mm_osc_reference(&c->reference, t - c->phase_s[b], &rp, &rv);
            e_along[b] = rp - rowdot(est[b], c->axis[b]);
            ref[b][0] = rp * c->axis[b][0];
            ref[b][1] = rp * c->axis[b][1];
        }
        mm_pid_update(&c->pid_x, e_along, fa);
        mm_pid_update(&c->pid_y, err, fp);
    } else {
        /* NaturalOscillation.compute: +-F_m along the axis in the direction of
         * motion below v_max and inside the active radius (Sec 5.5.3) */
        for (int b = 0; b < B; ++b) {
            const float along = rowdot(est[b], c->axis[b]);
            const float v_along = rowdot(&est[b][2], c->axis[b]);
            const float speed = sqrtf(est[b][2] * est[b][2] + est[b][3] * est[b][3]);
            /* Below 5 mm/s the direction is noise: keep the last (at the start, toward
             * the centre). */
            const float start = along > 0.0f ? -1.0f : 1.0f;
            const float held = c->direction[b] != 0.0f ? c->direction[b] : start;
            float direction = held;
            if (fabsf(v_along) > 5e-3f) /* false for NaN: held, as np.where */
                direction = v_along > 0.0f ? 1.0f : -1.0f;
            c->direction[b] = direction;
            const int inside =
                sqrtf(est[b][0] * est[b][0] + est[b][1] * est[b][1]) < c->radius_m;
            fa[b] = (speed < c->v_max_m_s && inside) ? direction * c->force_n * c->mass_scale
                                                     : 0.0f;
        }
        mm_pid_update(&c->pid_y, err, fp);
    }
    for (int b = 0; b < B; ++b) {
        force[b][0] = fa[b] * c->axis[b][0] + fp[b] * c->perp[b][0];
        force[b][1] = fa[b] * c->axis[b][1] + fp[b] * c->perp[b][1];
    }
}
