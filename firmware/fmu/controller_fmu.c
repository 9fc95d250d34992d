/* magman FMU, the controller: the firmware's control step behind FMI 2.0.
 *
 * The C core (src/step.c: supervisor, estimator, controller, allocation; float32)
 * configured by the flat array of config_fields.toml, whose every element is a
 * parameter of this FMU (value reference = offset, MM_CFG_*).  Once per control
 * tick (the communication step is one control period) it takes the camera's
 * newest frame from the inputs x_meas, y_meas, valid and returns the coil
 * activations u and all_off.
 *
 * The frame timing is the camera model's (magman/camera_timing.py), from the
 * parameters camera_period_s and camera_delay_s: frame n is taken at the first
 * tick at or after n T_cam and delivered at the first tick at or after its
 * capture + delay; at that tick the inputs are read as frame n, captured then.
 * So a plant that holds each frame on its outputs from its delivery (the plant
 * FMU, or a zero-order hold at T_cam behind a delay in Simulink) is sampled as
 * magman's closed loop samples its camera.
 *
 * The outputs at a communication point follow from the inputs set at it (direct
 * feedthrough, as magman's loop applies a tick's command over that tick): the
 * tick is computed on the first read of an output, or by fmi2DoStep, from a copy
 * of the state at the tick's start, so inputs set again before the step are
 * taken, not added.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fmu_model.h"
#include "fmu_part.h"
#include "magman_fw.h"

#define B MM_FMU_BALLS
#define K MM_FMU_COILS
#define QUEUE 16
#define TOL 1e-9 /* camera_timing.TOL */

typedef struct {
    long frames;
    int n_pending;
    double pend_t[QUEUE][2]; /* capture, delivery [s] */
    int32_t pend_id[QUEUE];
} shadow_t;

typedef struct {
    mm_step_t core;
    shadow_t cam;
} tick_state_t;

struct mm_part {
    mm_fmu_vars_t v; /* first: the FMI layer's store of the variables */
    tick_state_t at_t; /* the state at the current communication point */
    tick_state_t next; /* after the tick, once computed */
    double period_s, delay_s; /* camera: 1 / rate, delay_samples period + processing */
    int computed;
    long tick;
};

size_t mm_part_size(void) { return sizeof(struct mm_part); }

void mm_part_defaults(mm_part_t *p)
{
    p->tick = -1; /* not configured: no tick until initialisation ends */
}

/* One control tick at the current communication point, from at_t into next. */
static void compute(mm_part_t *p)
{
    const double dt = MM_FMU_DT;
    const double period = p->period_s, delay = p->delay_s;
    const double t = (double)p->tick * dt;
    shadow_t *c = &p->next.cam;
    mm_measurement_t meas[MM_MAX_MEAS];
    mm_command_t cmd;
    int n_due = 0, n_meas, j, b, k;
    memcpy(&p->next, &p->at_t, sizeof p->next);
    if (t >= (0.0 + (double)c->frames * period) - TOL * period && c->n_pending < QUEUE) {
        long next = (long)floor((t - 0.0) / period + TOL) + 1; /* camera_timing.frames_after */
        c->pend_t[c->n_pending][0] = t;
        c->pend_t[c->n_pending][1] = t + delay;
        c->pend_id[c->n_pending] = (int32_t)c->frames;
        c->n_pending++;
        c->frames = next > c->frames + 1 ? next : c->frames + 1;
    }
    while (n_due < c->n_pending && c->pend_t[n_due][1] <= t + TOL * period) n_due++;
    /* the frames due now; the inputs hold the newest, and the older ones (only when
     * the delay changed under a run) are the same, so the newest alone is passed */
    n_meas = n_due > 0 ? 1 : 0;
    if (n_meas) {
        memset(meas, 0, sizeof meas[0]);
        meas[0].capture_s = c->pend_t[n_due - 1][0];
        meas[0].frame_id = c->pend_id[n_due - 1];
        for (b = 0; b < MM_MAX_BALLS; b++) {
            int seen = b < B && p->v.boolean[VR_VALID + b];
            meas[0].positions_m[b][0] = seen ? (float)p->v.real[VR_X_MEAS + b] : NAN;
            meas[0].positions_m[b][1] = seen ? (float)p->v.real[VR_Y_MEAS + b] : NAN;
        }
        for (j = n_due; j < c->n_pending; j++) {
            c->pend_t[j - n_due][0] = c->pend_t[j][0];
            c->pend_t[j - n_due][1] = c->pend_t[j][1];
            c->pend_id[j - n_due] = c->pend_id[j];
        }
        c->n_pending -= n_due;
    }
    mm_step(&p->next.core, t, meas, n_meas, -1, 0.0, &cmd);
    for (k = 0; k < K; k++) p->v.real[VR_U + k] = (double)cmd.activations[k];
    for (b = 0; b < B; b++) {
        p->v.real[VR_X_EST + b] = (double)cmd.estimate[b][0];
        p->v.real[VR_Y_EST + b] = (double)cmd.estimate[b][1];
        p->v.real[VR_VX_EST + b] = (double)cmd.estimate[b][2];
        p->v.real[VR_VY_EST + b] = (double)cmd.estimate[b][3];
    }
    p->v.boolean[VR_ALL_OFF] = cmd.all_off != 0;
    p->v.integer[VR_FAULTS] = (int)cmd.faults;
    p->computed = 1;
}

/* A new frame on the inputs: the tick is computed again from its start. */
void mm_part_inputs_changed(mm_part_t *p) { p->computed = 0; }

/* The outputs of this communication point, from the inputs set at it. */
void mm_part_outputs(mm_part_t *p)
{
    if (p->tick >= 0 && !p->computed) compute(p);
}

int mm_part_init(mm_part_t *p, double t0, char msg[MM_FMU_MSG])
{
    float pos[MM_MAX_BALLS][2];
    int b, rc;
    p->tick = -1; /* no tick until the configuration is taken */
    if (t0 != 0.0) {
        snprintf(msg, MM_FMU_MSG, "the start time must be 0 (the camera's first frame), got %g", t0);
        return MM_FMU_ERROR;
    }
    p->period_s = 1.0 / p->v.real[VR_CAMERA_RATE]; /* CameraParams.period_s */
    p->delay_s = (double)p->v.integer[VR_DELAY_SAMPLES] * p->period_s +
                 p->v.real[VR_PROCESSING_DELAY]; /* CameraModel.delay_s */
    if (!(p->v.real[VR_CAMERA_RATE] > 0.0) || !(p->v.real[VR_PROCESSING_DELAY] >= 0.0) ||
        p->v.integer[VR_DELAY_SAMPLES] < 0 || !(p->delay_s < (QUEUE - 1) * p->period_s)) {
        snprintf(msg, MM_FMU_MSG, "camera_rate_hz must be > 0, and the delay (delay_samples "
                                  "periods + processing) within [0, %d periods)", QUEUE - 1);
        return MM_FMU_ERROR;
    }
    memset(&p->at_t, 0, sizeof p->at_t);
    rc = mm_configure(&p->at_t.core, p->v.real, MM_CFG_MAX);
    if (rc != 0) {
        snprintf(msg, MM_FMU_MSG, rc == -2 ? "supervisor lost_timeout must be below 62 control "
                                             "periods (the force record holds 64)"
                                           : "the control step rejected its configuration "
                                             "(mm_configure returned %d)", rc);
        return MM_FMU_ERROR;
    }
    for (b = 0; b < MM_MAX_BALLS; b++) {
        pos[b][0] = b < B ? (float)p->v.real[VR_X0 + b] : NAN;
        pos[b][1] = b < B ? (float)p->v.real[VR_Y0 + b] : NAN;
    }
    mm_step_reset(&p->at_t.core, t0, (const float(*)[2])pos);
    p->tick = 0;
    p->computed = 0;
    return MM_FMU_OK;
}

int mm_part_step(mm_part_t *p, double t, double h, char msg[MM_FMU_MSG])
{
    const double dt = MM_FMU_DT;
    if (fabs(h - dt) > 1e-6 * dt || fabs(t - (double)p->tick * dt) > 1e-6 * dt) {
        snprintf(msg, MM_FMU_MSG, "steps must be one control period of %.17g s from the "
                                  "previous communication point (t = %.17g s, h = %.17g s, "
                                  "the controller is at %.17g s)", dt, t, h, (double)p->tick * dt);
        return MM_FMU_ERROR;
    }
    if (!p->computed) compute(p);
    memcpy(&p->at_t, &p->next, sizeof p->at_t);
    p->tick++;
    p->computed = 0;
    return MM_FMU_OK;
}
