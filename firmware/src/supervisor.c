/* The safety layer between measurements, control step and coils, mirrors
 * magman/supervisor.py: gating (stale, late, future, off-bowl frames; outliers
 * beyond the physical gate), ball-lost timers with re-acquisition, estimator
 * divergence checks, the driver watch, and the all-off verdict.  Times in time
 * units (magman_fw.h); distances compared squared, in float32. */
#include <math.h>
#include <stddef.h>

#include "magman_fw.h"

/* Seconds on the loop's clock -> time units (the nearest; |t| < 1.7e7 s). */
mm_tu_t mm_time_units(const mm_supervisor_config_t *c, double t_s)
{
    const double x = t_s * c->tu_per_s;
    return x >= 0.0 ? (mm_tu_t)(x + 0.5) : -(mm_tu_t)(-x + 0.5);
}

void mm_supervisor_reset(mm_supervisor_t *s, mm_tu_t t, const float positions[][2])
{
    for (int b = 0; b < s->n_balls; ++b) {
        const int known = mm_isfinite(positions[b][0]) && mm_isfinite(positions[b][1]);
        s->acquired[b] = known;
        s->last_pos[b][0] = positions[b][0];
        s->last_pos[b][1] = positions[b][1];
        s->last_seen[b] = known ? t : MM_TU_NEVER;
        s->cand_pos[b][0] = s->cand_pos[b][1] = NAN;
        s->cand_t[b] = MM_TU_NEVER;
        s->cand_n[b] = 0;
        s->reacquired[b] = 0;
    }
    s->last_capture = MM_TU_NEVER;
    s->has_frame_id = 0;
    s->last_frame_id = -1;
    s->driver_fault = 0;
    s->tick_faults = 0u;
}

/* How far a ball can be from a position measured `interval` earlier [m]
 * (MotionLimits.gate_m): v_max dt + a_max dt^2 / 2 + the two frames' noise. */
float mm_gate_m(const mm_supervisor_config_t *c, mm_tu_t interval)
{
    const float dt = interval > 0 ? (float)interval * c->s_per_tu : 0.0f;
    const float sigma = c->noise_std_m > 1e-4f ? c->noise_std_m : 1e-4f;
    const float noise = c->gate_sigmas * 1.41421356f * sigma;
    return c->speed_max_m_s * dt + 0.5f * c->accel_max_m_s2 * dt * dt + noise;
}

/* |a - b| > r, squared (no square root) */
static int farther(const float a[2], const float b[2], float r)
{
    const float dx = a[0] - b[0], dy = a[1] - b[1];
    return dx * dx + dy * dy > r * r;
}

/* The measurements to pass on, oldest first, rejected balls NaN (Supervisor.gate);
 * returns how many.  est (B, 4), the estimator's latest state at est_t (NULL:
 * none since the reset): an accepted position must lie within the gate both of
 * the ball's last accepted position and of that estimate.  Frames that fail are
 * candidates: reacquire_frames + 1 consecutive candidates that agree mean the
 * estimate is wrong, and the ball is re-locked there (reacquired[b], the step
 * resets the estimator).  Also runs the ball-lost timers. */
int mm_supervisor_gate(mm_supervisor_t *s, mm_tu_t t, const mm_measurement_t *in, int n_in,
                       mm_measurement_t *out, const float (*est)[4], mm_tu_t est_t)
{
    const mm_supervisor_config_t *cfg = &s->cfg;
    const int B = s->n_balls;
    int order[MM_MAX_MEAS];
    const int n = n_in < MM_MAX_MEAS ? n_in : MM_MAX_MEAS;
    s->tick_faults = 0u;
    for (int b = 0; b < B; ++b)
        s->reacquired[b] = 0;
    /* stable insertion sort by capture time (Python's sorted) */
    for (int i = 0; i < n; ++i) {
        int j = i;
        while (j > 0 && in[order[j - 1]].capture_s > in[i].capture_s) {
            order[j] = order[j - 1];
            --j;
        }
        order[j] = i;
    }
    int n_out = 0;
    for (int i = 0; i < n; ++i) {
        const mm_measurement_t *m = &in[order[i]];
        /* a capture in the future (beyond 1e-9 s, half a time unit) or not finite */
        if (!mm_isfinite_d(m->capture_s) || mm_time_units(cfg, m->capture_s) > t) {
            s->tick_faults |= MM_FAULT_BAD_TIME;
            continue;
        }
        const mm_tu_t c = mm_time_units(cfg, m->capture_s);
        if (c <= s->last_capture ||
            (m->frame_id >= 0 && s->has_frame_id && m->frame_id == s->last_frame_id)) {
            s->tick_faults |= MM_FAULT_STALE_FRAME;
            continue;
        }
        if (t - c > cfg->max_frame_age) {
            s->tick_faults |= MM_FAULT_LATE_FRAME;
            continue;
        }
        s->last_capture = c;
        s->last_frame_id = m->frame_id;
        s->has_frame_id = 1;
        mm_measurement_t *o = &out[n_out++];
        *o = *m;
        o->capture = c;
        for (int b = 0; b < B; ++b) {
            float *y = o->positions_m[b];
            const int finite = mm_isfinite(y[0]) && mm_isfinite(y[1]);
            const float r = cfg->bowl_radius_m;
            const int seen = finite && !(y[0] * y[0] + y[1] * y[1] > r * r);
            if (finite && !seen)
                s->tick_faults |= MM_FAULT_OFF_BOWL;
            if (!seen) {
                y[0] = y[1] = NAN;
                continue;
            }
            int need = cfg->reacquire_frames;
            if (s->acquired[b]) {
                const int near_last =
                    !farther(y, s->last_pos[b], mm_gate_m(cfg, c - s->last_seen[b]));
                const mm_tu_t age = c > est_t ? c - est_t : est_t - c;
                const int near_est =
                    est == NULL || !(mm_isfinite(est[b][0]) && mm_isfinite(est[b][1])) ||
                    !farther(y, est[b], mm_gate_m(cfg, age) + cfg->divergence_margin_m);
                if (near_last && near_est) {
                    s->last_pos[b][0] = y[0];
                    s->last_pos[b][1] = y[1];
                    s->last_seen[b] = c;
                    s->cand_n[b] = 0;
                    continue;
                }
                s->tick_faults |= MM_FAULT_OUTLIER;
                need = cfg->reacquire_frames + 1;
            }
            /* a candidate: re-acquire (lost ball) or re-lock (the estimate is wrong)
             * once enough consecutive candidates agree with each other */
            if (s->cand_n[b] > 0 &&
                !farther(y, s->cand_pos[b], mm_gate_m(cfg, c - s->cand_t[b])))
                s->cand_n[b] += 1;
            else
                s->cand_n[b] = 1;
            s->cand_pos[b][0] = y[0];
            s->cand_pos[b][1] = y[1];
            s->cand_t[b] = c;
            if (s->cand_n[b] >= need) {
                s->tick_faults |= s->acquired[b] ? MM_FAULT_ESTIMATOR_RESET : MM_FAULT_REACQUIRED;
                s->acquired[b] = 1;
                s->last_pos[b][0] = y[0];
                s->last_pos[b][1] = y[1];
                s->last_seen[b] = c;
                s->cand_n[b] = 0;
                s->reacquired[b] = 1;
            } else {
                y[0] = y[1] = NAN;
            }
        }
    }
    /* ball-lost timers */
    for (int b = 0; b < B; ++b) {
        if (s->acquired[b] && t - s->last_seen[b] > cfg->lost_timeout) {
            s->acquired[b] = 0;
            s->cand_n[b] = 0;
            s->tick_faults |= MM_FAULT_BALL_LOST;
        }
    }
    return n_out;
}

/* bad[b]: the estimate of ball b is not finite (to be reset; Supervisor.diverged);
 * returns whether any is. */
int mm_supervisor_diverged(mm_supervisor_t *s, const float est[][4], int bad[])
{
    int any = 0;
    for (int b = 0; b < s->n_balls; ++b) {
        bad[b] = !(mm_isfinite(est[b][0]) && mm_isfinite(est[b][1]) &&
                   mm_isfinite(est[b][2]) && mm_isfinite(est[b][3]));
        any |= bad[b];
    }
    if (any)
        s->tick_faults |= MM_FAULT_ESTIMATOR_RESET;
    return any;
}

void mm_supervisor_driver(mm_supervisor_t *s, int ok, double last_ack_age_s)
{
    const int fault =
        !ok || (mm_isfinite_d(last_ack_age_s) && last_ack_age_s > s->cfg.driver_timeout_s);
    s->driver_fault = fault;
    if (fault)
        s->tick_faults |= MM_FAULT_DRIVER;
}

/* All coils off?  faults receives this tick's fault bits. */
int mm_supervisor_verdict(const mm_supervisor_t *s, uint32_t *faults)
{
    int all = 1;
    for (int b = 0; b < s->n_balls; ++b)
        all &= s->acquired[b];
    *faults = s->tick_faults | (all ? 0u : MM_FAULT_BALL_LOST);
    return s->driver_fault || !all;
}
