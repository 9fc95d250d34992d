/* The 270 Hz control step: estimation -> control -> allocation (Sec 5.3, Fig. 5.2),
 * mirrors the control step of magman/simulation.py. */
#include <string.h>

#include "magman_fw.h"

void mm_step_reset(mm_step_t *s, const float positions[][2])
{
    s->est.n_balls = s->cfg.n_balls;
    s->ctrl.n_balls = s->cfg.n_balls;
    mm_estimator_reset(&s->est, positions);
    mm_controller_reset(&s->ctrl);
    memset(&s->ws, 0, sizeof s->ws);
    memset(s->applied, 0, sizeof s->applied);
}

/* One tick k at t_k = k dt: the estimator advances with the delivered frame (if
 * any) and the force the allocation achieved during tick k-1; the controller
 * asks for forces; the allocation turns them into activations at the estimated
 * positions (with their height on the centre surface). */
void mm_step(mm_step_t *s, int32_t tick, int has_meas, int32_t capture_tick,
             const float meas[][2], mm_command_t *cmd)
{
    const mm_step_config_t *cfg = &s->cfg;
    const int B = cfg->n_balls, K = cfg->n_coils;
    const float t = (float)tick * cfg->dt;
    mm_estimator_update(&s->est, tick, has_meas, capture_tick, meas,
                        (const float(*)[2])s->applied, cmd->estimate);
    mm_controller_compute(&s->ctrl, t, (const float(*)[4])cmd->estimate, cmd->force_desired,
                          cmd->reference);
    float pos[MM_MAX_BALLS][3];
    for (int b = 0; b < B; ++b) {
        pos[b][0] = cmd->estimate[b][0];
        pos[b][1] = cmd->estimate[b][1];
        pos[b][2] = mm_surface_height(&cfg->surface, pos[b][0], pos[b][1]);
    }
    static mm_alloc_result_t res; /* static: keeps the stack small on the target */
    mm_allocate(&s->ws, &cfg->alloc, (const float(*)[2])cfg->coil_xy, K, cfg->strength,
                cfg->depth, cfg->q, cfg->c3, (const float(*)[3])pos,
                (const float(*)[2])cmd->force_desired, B, 1, &res);
    memcpy(cmd->activations, res.activations, sizeof(float) * (unsigned)K);
    for (int b = 0; b < B; ++b) {
        cmd->force_model[b][0] = s->applied[b][0] = res.force_n[b][0];
        cmd->force_model[b][1] = s->applied[b][1] = res.force_n[b][1];
        cmd->residual_n[b] = res.residual_n[b];
    }
    cmd->flag = res.flag;
    cmd->iterations = res.iterations;
}
