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
typedef struct {
    mm_step_t core;
    mm_fmu_camera_t cam; /* the camera's clock: when a frame arrives, and its capture */
} tick_state_t;

struct mm_part {
    mm_fmu_vars_t v; /* first: the FMI layer's store of the variables */
    /* s[cur]: the state at the current communication point; s[1 - cur]: after its
     * tick, once computed (a step then only flips cur) */
    tick_state_t s[2];
    int cur;
    int computed;
    long tick;
};

size_t mm_part_size(void) { return sizeof(struct mm_part); }

void mm_part_defaults(mm_part_t *p)
{
    p->tick = -1; /* not configured: no tick until initialisation ends */
}

/* One control tick at the current communication point, from s[cur] into s[1 - cur]. */
static void compute(mm_part_t *p)
{
    const double dt = MM_FMU_DT;
    const double t = (double)p->tick * dt;
    tick_state_t *next = &p->s[1 - p->cur];
    mm_fmu_camera_t *c = &next->cam;
    mm_measurement_t meas[MM_MAX_MEAS];
    mm_command_t cmd;
    long id, seq;
    int n_meas, b, k;
    memcpy(next, &p->s[p->cur], sizeof *next);
    mm_fmu_camera_capture(c, t);
    /* the frames due now; the inputs hold the newest (older ones due at the same tick
     * would need a delay that shrinks under a run), so the newest alone is passed */
    n_meas = mm_fmu_camera_deliver(c, t, &id, &meas[0].capture_s, &seq) > 0 ? 1 : 0;
    if (n_meas) {
        meas[0].frame_id = (int32_t)id;
        meas[0].capture = 0; /* set by the supervisor's gate */
        for (b = 0; b < MM_MAX_BALLS; b++) {
            int seen = b < B && p->v.boolean[VR_VALID + b];
            meas[0].positions_m[b][0] = seen ? (float)p->v.real[VR_X_MEAS + b] : NAN;
            meas[0].positions_m[b][1] = seen ? (float)p->v.real[VR_Y_MEAS + b] : NAN;
        }
    }
    mm_step(&next->core, t, meas, n_meas, -1, 0.0, &cmd);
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

int mm_part_init(mm_part_t *p, char msg[MM_FMU_MSG])
{
    float pos[MM_MAX_BALLS][2];
    int b, rc;
    p->tick = -1; /* no tick until the configuration is taken */
    p->cur = 0;
    memset(&p->s[0], 0, sizeof p->s[0]);
    if (mm_fmu_camera_start(&p->s[0].cam, p->v.real[VR_CAMERA_RATE],
                            p->v.integer[VR_DELAY_SAMPLES], p->v.real[VR_PROCESSING_DELAY],
                            msg) != MM_FMU_OK)
        return MM_FMU_ERROR;
    rc = mm_configure(&p->s[0].core, p->v.real, MM_CFG_MAX);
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
    mm_step_reset(&p->s[0].core, 0.0, (const float(*)[2])pos);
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
    p->cur = 1 - p->cur;
    p->tick++;
    p->computed = 0;
    return MM_FMU_OK;
}
