/* One flat double array configures a step (the binding, the vectors and the
 * serial link all use it); its layout, MM_CFG_* in magman_cfg.h, is generated
 * from firmware/config_fields.toml, which magman.firmware.layout reads too. */
#include <math.h>
#include <string.h>

#include "magman_fw.h"

static void gains(mm_pid_gains_t *g, const double *p)
{
    g->kp = (float)p[0];
    g->ki = (float)p[1];
    g->kd = (float)p[2];
    g->n = (float)p[3];
    g->force_limit_n = (float)p[4];
}

int mm_configure(mm_step_t *s, const double *p, int n)
{
    if (n < MM_CFG_COIL_XY)
        return -1;
    const int B = (int)p[MM_CFG_N_BALLS], K = (int)p[MM_CFG_N_COILS];
    if (B < 1 || B > MM_MAX_BALLS || K < 1 || K > MM_MAX_COILS || n < MM_CFG_COIL_XY + 2 * K)
        return -1;
    memset(s, 0, sizeof *s);
    mm_step_config_t *c = &s->cfg;
    c->n_balls = B;
    c->n_coils = K;
    c->dt = (float)p[MM_CFG_DT];
    c->strength = (float)p[MM_CFG_STRENGTH];
    c->depth = (float)p[MM_CFG_DEPTH];
    c->q = (float)p[MM_CFG_Q];
    c->c3 = (float)p[MM_CFG_C3];
    c->alloc.regularization = (float)p[MM_CFG_LAM];
    c->alloc.exclusion_radius_m = (float)p[MM_CFG_R_EXCL];
    c->alloc.max_iterations = (int)p[MM_CFG_MAX_ITER];
    c->surface.kind = (int)p[MM_CFG_SURF_KIND];
    c->surface.flat_radius_m = (float)p[MM_CFG_SURF_R];
    c->surface.arc_radius_m = (float)p[MM_CFG_SURF_RE];
    for (int k = 0; k < K; ++k) {
        c->coil_xy[k][0] = (float)p[MM_CFG_COIL_XY + 2 * k];
        c->coil_xy[k][1] = (float)p[MM_CFG_COIL_XY + 2 * k + 1];
    }

    mm_estimator_t *e = &s->est;
    e->kind = (int)p[MM_CFG_EST_KIND];
    e->n_balls = B;
    e->model.dt = c->dt;
    e->model.pitch_m = (float)p[MM_CFG_PITCH];
    e->model.inertance_kg = (float)p[MM_CFG_INERTANCE];
    e->model.friction_b = (float)p[MM_CFG_FRICTION];
    e->model.use_slopes = p[MM_CFG_USE_SLOPES] != 0.0;
    e->model.surface = c->surface;
    e->model.k_grav = (float)p[MM_CFG_K_GRAV];
    e->gain[0] = (float)p[MM_CFG_GAIN0];
    e->gain[1] = (float)p[MM_CFG_GAIN1];
    e->r_var = (float)p[MM_CFG_R_VAR];
    e->force_var = (float)p[MM_CFG_FORCE_VAR];
    e->rel_var = (float)p[MM_CFG_REL_VAR];

    e->model.s_per_tu = (float)(p[MM_CFG_DT] / (double)MM_TU_PER_TICK);

    mm_supervisor_t *sv = &s->sup;
    sv->n_balls = B;
    sv->cfg.tu_per_s = (double)MM_TU_PER_TICK / p[MM_CFG_DT];
    sv->cfg.s_per_tu = e->model.s_per_tu;
    sv->cfg.lost_timeout = mm_time_units(&sv->cfg, p[MM_CFG_LOST_TIMEOUT]);
    sv->cfg.max_frame_age = mm_time_units(&sv->cfg, p[MM_CFG_MAX_FRAME_AGE]);
    sv->cfg.gate_sigmas = (float)p[MM_CFG_GATE_SIGMAS];
    sv->cfg.reacquire_frames = (int)p[MM_CFG_REACQUIRE];
    sv->cfg.divergence_margin_m = (float)p[MM_CFG_DIV_MARGIN];
    sv->cfg.driver_timeout_s = p[MM_CFG_DRIVER_TIMEOUT];
    sv->cfg.speed_max_m_s = (float)p[MM_CFG_SPEED_LIMIT];
    sv->cfg.accel_max_m_s2 = (float)p[MM_CFG_ACCEL_LIMIT];
    sv->cfg.noise_std_m = (float)p[MM_CFG_NOISE_STD];
    sv->cfg.bowl_radius_m = (float)p[MM_CFG_BOWL_RADIUS];
    /* the predictor's force record must outlast the lost timeout (MM_SEGMENTS) */
    if (!(p[MM_CFG_LOST_TIMEOUT] < (double)(MM_SEGMENTS - 2) * p[MM_CFG_DT]))
        return -2;

    mm_controller_t *ct = &s->ctrl;
    ct->kind = (int)p[MM_CFG_CTRL_KIND];
    ct->n_balls = B;
    ct->mass_scale = (float)p[MM_CFG_MASS_SCALE];
    ct->force_n = (float)p[MM_CFG_FORCE_N];
    ct->v_max_m_s = (float)p[MM_CFG_V_MAX];
    ct->radius_m = (float)p[MM_CFG_RADIUS];
    ct->reference.speed_m_s = (float)p[MM_CFG_REF_SPEED];
    ct->reference.amplitude_m = (float)p[MM_CFG_REF_AMP];
    ct->reference.period_s = (float)p[MM_CFG_REF_PERIOD];
    for (int b = 0; b < B; ++b) {
        ct->axis[b][0] = (float)p[MM_CFG_AXIS + 2 * b];
        ct->axis[b][1] = (float)p[MM_CFG_AXIS + 2 * b + 1];
        ct->perp[b][0] = -ct->axis[b][1];
        ct->perp[b][1] = ct->axis[b][0];
        ct->phase_s[b] = (float)p[MM_CFG_PHASE + b];
        ct->target[b][0] = (float)p[MM_CFG_TARGET + 2 * b];
        ct->target[b][1] = (float)p[MM_CFG_TARGET + 2 * b + 1];
    }
    mm_pid_gains_t gx, gy;
    gains(&gx, p + MM_CFG_PID_X);
    gains(&gy, p + MM_CFG_PID_Y);
    const float pitch = e->model.pitch_m;
    mm_pid_init(&ct->pid_x, &gx, c->dt, pitch, B, ct->mass_scale);
    mm_pid_init(&ct->pid_y, &gy, c->dt, pitch,
                ct->kind == MM_CTRL_POSITION_HOLD ? 2 * B : B, ct->mass_scale);
    return 0;
}

unsigned mm_sizeof_step(void) { return (unsigned)sizeof(mm_step_t); }
unsigned mm_sizeof_alloc_ws(void) { return (unsigned)sizeof(mm_alloc_ws_t); }
unsigned mm_sizeof_command(void) { return (unsigned)sizeof(mm_command_t); }
