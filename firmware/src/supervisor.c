/* The safety layer between measurements, control step and coils, mirrors
 * magman/supervisor.py: gating (stale, late, future, off-bowl frames; outliers
 * beyond the physical gate), ball-lost timers with re-acquisition, estimator
 * divergence checks, the driver watch, and the all-off verdict. */
#include <math.h>

#include "magman_fw.h"

void mm_supervisor_reset(mm_supervisor_t *s, double t_s, const float positions[][2])
{
    for (int b = 0; b < s->n_balls; ++b) {
        const int known = mm_isfinite(positions[b][0]) && mm_isfinite(positions[b][1]);
        s->acquired[b] = known;
        s->last_pos[b][0] = positions[b][0];
        s->last_pos[b][1] = positions[b][1];
        s->last_seen[b] = known ? t_s : -(double)INFINITY;
        s->cand_pos[b][0] = s->cand_pos[b][1] = NAN;
        s->cand_t[b] = -(double)INFINITY;
        s->cand_n[b] = 0;
        s->reacquired[b] = 0;
    }
    s->last_capture = -(double)INFINITY;
    s->has_frame_id = 0;
    s->last_frame_id = -1;
    s->driver_fault = 0;
    s->tick_faults = 0u;
}

/* How far a ball can be from a position measured interval_s earlier [m]
 * (MotionLimits.gate_m): v_max dt + a_max dt^2 / 2 + the two frames' noise. */
double mm_gate_m(const mm_supervisor_config_t *c, double interval_s)
{
    const double dt = interval_s > 0.0 ? interval_s : 0.0;
    const double sigma = c->noise_std_m > 1e-4 ? c->noise_std_m : 1e-4;
    const double noise = c->gate_sigmas * sqrt(2.0) * sigma;
    return c->speed_max_m_s * dt + 0.5 * c->accel_max_m_s2 * dt * dt + noise;
}

static double dist(const float a[2], const float b[2])
{
    const double dx = (double)a[0] - (double)b[0], dy = (double)a[1] - (double)b[1];
    return sqrt(dx * dx + dy * dy);
}

/* The measurements to pass on, oldest first, rejected balls NaN (Supervisor.gate);
 * returns how many.  Also runs the ball-lost timers. */
int mm_supervisor_gate(mm_supervisor_t *s, double t_s, const mm_measurement_t *in, int n_in,
                       mm_measurement_t *out)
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
        const double c = m->capture_s;
        if (!mm_isfinite_d(c) || c > t_s + 1e-9) {
            s->tick_faults |= MM_FAULT_BAD_TIME;
            continue;
        }
        if (c <= s->last_capture ||
            (m->frame_id >= 0 && s->has_frame_id && m->frame_id == s->last_frame_id)) {
            s->tick_faults |= MM_FAULT_STALE_FRAME;
            continue;
        }
        if (t_s - c > cfg->max_frame_age_s) {
            s->tick_faults |= MM_FAULT_LATE_FRAME;
            continue;
        }
        s->last_capture = c;
        s->last_frame_id = m->frame_id;
        s->has_frame_id = 1;
        mm_measurement_t *o = &out[n_out++];
        *o = *m;
        for (int b = 0; b < B; ++b) {
            float *y = o->positions_m[b];
            const int finite = mm_isfinite(y[0]) && mm_isfinite(y[1]);
            const double rho = finite ? sqrt((double)y[0] * (double)y[0] + (double)y[1] * (double)y[1]) : 0.0;
            const int seen = finite && rho <= cfg->bowl_radius_m;
            if (finite && !seen)
                s->tick_faults |= MM_FAULT_OFF_BOWL;
            if (!seen) {
                y[0] = y[1] = NAN;
                continue;
            }
            if (s->acquired[b]) {
                if (dist(y, s->last_pos[b]) > mm_gate_m(cfg, c - s->last_seen[b])) {
                    s->tick_faults |= MM_FAULT_OUTLIER;
                    y[0] = y[1] = NAN;
                    continue;
                }
                s->last_pos[b][0] = y[0];
                s->last_pos[b][1] = y[1];
                s->last_seen[b] = c;
                continue;
            }
            /* lost or not yet acquired: wait for consistent frames */
            if (s->cand_n[b] > 0 && dist(y, s->cand_pos[b]) <= mm_gate_m(cfg, c - s->cand_t[b]))
                s->cand_n[b] += 1;
            else
                s->cand_n[b] = 1;
            s->cand_pos[b][0] = y[0];
            s->cand_pos[b][1] = y[1];
            s->cand_t[b] = c;
            if (s->cand_n[b] >= cfg->reacquire_frames) {
                s->acquired[b] = 1;
                s->last_pos[b][0] = y[0];
                s->last_pos[b][1] = y[1];
                s->last_seen[b] = c;
                s->cand_n[b] = 0;
                s->reacquired[b] = 1;
                s->tick_faults |= MM_FAULT_REACQUIRED;
            } else {
                y[0] = y[1] = NAN;
            }
        }
    }
    /* ball-lost timers */
    for (int b = 0; b < B; ++b) {
        if (s->acquired[b] && t_s - s->last_seen[b] > cfg->lost_timeout_s) {
            s->acquired[b] = 0;
            s->cand_n[b] = 0;
            s->tick_faults |= MM_FAULT_BALL_LOST;
        }
    }
    return n_out;
}

/* bad[b]: the estimate of ball b must be reset (non-finite, or farther from an
 * accepted measurement than the ball can have moved over its age). */
void mm_supervisor_diverged(mm_supervisor_t *s, double t_s, const float est[][4],
                            const mm_measurement_t *acc, int n_acc, int bad[])
{
    int any = 0;
    for (int b = 0; b < s->n_balls; ++b) {
        bad[b] = !(mm_isfinite(est[b][0]) && mm_isfinite(est[b][1]) && mm_isfinite(est[b][2]) &&
                   mm_isfinite(est[b][3]));
        for (int i = 0; i < n_acc; ++i) {
            const float *y = acc[i].positions_m[b];
            if (!(mm_isfinite(y[0]) && mm_isfinite(y[1])))
                continue;
            const double bound =
                mm_gate_m(&s->cfg, t_s - acc[i].capture_s) + s->cfg.divergence_margin_m;
            if (dist(est[b], y) > bound)
                bad[b] = 1;
        }
        any |= bad[b];
    }
    if (any)
        s->tick_faults |= MM_FAULT_ESTIMATOR_RESET;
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
