/* One control step: supervisor -> estimator -> controller -> allocation ->
 * supervisor (Sec 5.3, Fig. 5.2), mirrors magman/step.py's ControlStep. */
#include <math.h>
#include <string.h>

#include "magman_fw.h"

void mm_step_reset(mm_step_t *s, double t_s, const float positions[][2])
{
    const mm_tu_t t = mm_time_units(&s->sup.cfg, t_s);
    const int B = s->cfg.n_balls;
    float pos[MM_MAX_BALLS][2] = {{0.0f}};
    int all_known = 1;
    for (int b = 0; b < B; ++b) {
        const int known = mm_isfinite(positions[b][0]) && mm_isfinite(positions[b][1]);
        all_known &= known;
        pos[b][0] = known ? positions[b][0] : 0.0f;
        pos[b][1] = known ? positions[b][1] : 0.0f;
    }
    s->est.n_balls = s->ctrl.n_balls = s->sup.n_balls = B;
    mm_estimator_reset(&s->est, (const float(*)[2])pos, NULL, t);
    mm_controller_reset(&s->ctrl);
    s->ws.has_solution = 0;
    mm_supervisor_reset(&s->sup, t, positions);
    memset(s->applied, 0, sizeof s->applied);
    s->was_off = !all_known;
    s->has_last_est = 0;
    s->ticks = 0u;
}

/* Reset the estimator with the `which` balls at their newest accepted position
 * (ControlStep._reset_estimate). */
static void reset_estimate(mm_step_t *s, mm_tu_t t, float est[][4], const int which[],
                           int n_acc)
{
    const int B = s->cfg.n_balls;
    float pos[MM_MAX_BALLS][2], vel[MM_MAX_BALLS][2], newest[MM_MAX_BALLS][2];
    memcpy(newest, s->sup.last_pos, sizeof newest);
    for (int i = 0; i < n_acc; ++i)
        for (int b = 0; b < B; ++b) {
            const float *y = s->accepted[i].positions_m[b];
            if (mm_isfinite(y[0]) && mm_isfinite(y[1])) {
                newest[b][0] = y[0];
                newest[b][1] = y[1];
            }
        }
    for (int b = 0; b < B; ++b) {
        pos[b][0] = which[b] ? newest[b][0] : est[b][0];
        pos[b][1] = which[b] ? newest[b][1] : est[b][1];
        vel[b][0] = which[b] ? 0.0f : est[b][2];
        vel[b][1] = which[b] ? 0.0f : est[b][3];
        if (!(mm_isfinite(pos[b][0]) && mm_isfinite(pos[b][1]) && mm_isfinite(vel[b][0]) &&
              mm_isfinite(vel[b][1]))) {
            for (int j = 0; j < 2; ++j) { /* np.nan_to_num: NaN -> 0, +-inf -> +-max */
                const float v = newest[b][j];
                pos[b][j] = isnan(v) ? 0.0f : (isinf(v) ? (v > 0.0f ? 3.4028235e38f
                                                                     : -3.4028235e38f)
                                                        : v);
            }
            vel[b][0] = vel[b][1] = 0.0f;
        }
    }
    mm_estimator_reset(&s->est, (const float(*)[2])pos, (const float(*)[2])vel, t);
    for (int b = 0; b < B; ++b) {
        est[b][0] = pos[b][0];
        est[b][1] = pos[b][1];
        est[b][2] = vel[b][0];
        est[b][3] = vel[b][1];
    }
}

/* One control tick at t_s [s] (ControlStep.step): activations in [0, 1], always
 * finite; all coils off on any fault the supervisor reports. */
void mm_step(mm_step_t *s, double t_s, const mm_measurement_t *meas, int n_meas,
             int driver_ok, double driver_ack_age_s, mm_command_t *cmd)
{
    const mm_step_config_t *cfg = &s->cfg;
    const int B = cfg->n_balls, K = cfg->n_coils;
    mm_supervisor_t *sup = &s->sup;
    const mm_tu_t t = mm_time_units(&sup->cfg, t_s);
    const int n_acc =
        mm_supervisor_gate(sup, t, meas, n_meas, s->accepted,
                           s->has_last_est ? (const float(*)[4])s->last_est : NULL, s->last_est_t);
    if (driver_ok >= 0)
        mm_supervisor_driver(sup, driver_ok, driver_ack_age_s);
    mm_estimator_update(&s->est, t, s->accepted, n_acc, (const float(*)[2])s->applied,
                        cmd->estimate);
    int any_reacquired = 0;
    for (int b = 0; b < B; ++b)
        any_reacquired |= sup->reacquired[b];
    int finite = 1;
    for (int b = 0; b < B; ++b)
        for (int j = 0; j < 4; ++j)
            finite &= mm_isfinite(cmd->estimate[b][j]);
    if (any_reacquired || !finite) {
        int which[MM_MAX_BALLS];
        mm_supervisor_diverged(sup, (const float(*)[4])cmd->estimate, which);
        for (int b = 0; b < B; ++b)
            which[b] |= sup->reacquired[b];
        reset_estimate(s, t, cmd->estimate, which, n_acc);
    }
    uint32_t faults = 0u;
    int all_off = mm_supervisor_verdict(sup, &faults);
    for (int b = 0; b < B; ++b) {
        cmd->force_desired[b][0] = cmd->force_desired[b][1] = 0.0f;
        cmd->force_model[b][0] = cmd->force_model[b][1] = 0.0f;
        cmd->reference[b][0] = cmd->reference[b][1] = NAN;
    }
    cmd->flag = MM_FLAG_OK;
    cmd->iterations = 0;
    if (!all_off) {
        if (s->was_off) { /* restart: nothing wound up while the coils were off */
            mm_controller_reset(&s->ctrl);
            s->ws.has_solution = 0;
            s->was_off = 0;
        }
        mm_controller_compute(&s->ctrl, (float)t_s, (const float(*)[4])cmd->estimate,
                              cmd->force_desired, cmd->reference);
        int f_ok = 1;
        for (int b = 0; b < B; ++b)
            f_ok &= mm_isfinite(cmd->force_desired[b][0]) && mm_isfinite(cmd->force_desired[b][1]);
        if (!f_ok) {
            faults |= MM_FAULT_CONTROLLER_NAN;
            all_off = 1;
            memset(cmd->force_desired, 0, sizeof cmd->force_desired);
        } else {
            float pos[MM_MAX_BALLS][3];
            for (int b = 0; b < B; ++b) {
                pos[b][0] = cmd->estimate[b][0];
                pos[b][1] = cmd->estimate[b][1];
                pos[b][2] = mm_surface_height(&cfg->surface, pos[b][0], pos[b][1]);
            }
            mm_alloc_result_t *res = &s->res;
            mm_allocate(&s->ws, &cfg->alloc, (const float(*)[2])cfg->coil_xy, K, cfg->strength,
                        cfg->depth, cfg->q, cfg->c3, (const float(*)[3])pos,
                        (const float(*)[2])cmd->force_desired, B, 1, res);
            cmd->flag = res->flag;
            cmd->iterations = res->iterations;
            int good = 1;
            for (int k = 0; k < K; ++k) {
                cmd->activations[k] = res->activations[k];
                good &= mm_isfinite(res->activations[k]);
            }
            for (int b = 0; b < B; ++b) {
                cmd->force_model[b][0] = res->force_n[b][0];
                cmd->force_model[b][1] = res->force_n[b][1];
                cmd->residual_n[b] = res->residual_n[b];
                good &= mm_isfinite(res->force_n[b][0]) && mm_isfinite(res->force_n[b][1]);
            }
            if (!good) {
                faults |= MM_FAULT_ALLOCATION_NAN;
                all_off = 1;
            }
        }
    }
    if (all_off) {
        for (int k = 0; k < K; ++k)
            cmd->activations[k] = 0.0f;
        memset(cmd->force_model, 0, sizeof cmd->force_model);
        s->was_off = 1;
    } else {
        for (int k = 0; k < K; ++k)
            cmd->activations[k] = mm_clamp(cmd->activations[k], 0.0f, 1.0f);
    }
    memcpy(s->applied, cmd->force_model, sizeof s->applied);
    memcpy(s->last_est, cmd->estimate, sizeof s->last_est);
    s->last_est_t = t;
    s->has_last_est = 1;
    s->ticks += 1u;
    cmd->all_off = all_off;
    cmd->faults = faults;
}
