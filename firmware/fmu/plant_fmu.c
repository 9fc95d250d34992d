/* magman FMU, the plant: the twin's ball model and its camera behind FMI 2.0.
 *
 * Per control tick of dt (the communication step is a whole number of ticks),
 * as magman's closed loop does it (magman/objects_loop.py):
 *   1. the coil activations u (inputs, held over the step) become weights,
 *      w = (q u^2 - c3 u^3) / (q - c3) with u clipped to [0, 1] and NaN -> 0
 *      (coilfield.activations_to_weights_kernel);
 *   2. the plant (src/plant.c, the simplified model in double) advances dt;
 *   3. the camera (magman/camera.py, camera_timing.py): a frame is taken at the
 *      first tick at or after each instant n T_cam, the true position plus
 *      seeded Gaussian noise (numpy's default_rng(seed).normal, src/random.c,
 *      so that the noise is the very numbers simulate() draws), and delivered
 *      delay_samples T_cam + the processing delay later; the outputs x_meas,
 *      y_meas hold the newest delivered frame (zero-order hold), valid says
 *      whether it saw the ball.
 * A ball that leaves the surface ends the run: the step returns fmi2Discard and
 * the state stays where the plant stopped it.
 */
#include <math.h>
#include <string.h>
#include <stdio.h>

#define MM_FMU_PART_DATA /* the scenario's constant arrays of fmu_model.h */
#include "fmu_model.h"
#include "fmu_part.h"
#include "magman_plant.h"
#include "magman_random.h"

#define B MM_FMU_BALLS
#define K MM_FMU_COILS

struct mm_part {
    mm_fmu_vars_t v; /* first: the FMI layer's store of the variables */
    mm_plant_params_t prm;
    double x[B * 4];
    double w[K];
    double work[MM_PLANT_WORK_SLOTS * 4 * B];
    long impacts;
    long tick;
    int ended;
    /* camera */
    mm_rng_t rng;
    mm_fmu_camera_t cam;
    double frame[MM_FMU_QUEUE][B][2]; /* frames in flight, by sequence number mod queue */
    double held[B][2];
};

size_t mm_part_size(void) { return sizeof(struct mm_part); }

void mm_part_defaults(mm_part_t *p) { (void)p; }

/* The plant's outputs follow from its state alone (no feedthrough). */
void mm_part_inputs_changed(mm_part_t *p) { (void)p; }
void mm_part_outputs(mm_part_t *p) { (void)p; }

/* The outputs from the state and the held frame. */
static void publish(mm_part_t *p)
{
    int b;
    for (b = 0; b < B; b++) {
        p->v.real[VR_X + b] = p->x[4 * b + 0];
        p->v.real[VR_Y + b] = p->x[4 * b + 1];
        p->v.real[VR_VX + b] = p->x[4 * b + 2];
        p->v.real[VR_VY + b] = p->x[4 * b + 3];
        if ((MM_FINITE(p->held[b][0]) && MM_FINITE(p->held[b][1]))) {
            p->v.real[VR_X_MEAS + b] = p->held[b][0];
            p->v.real[VR_Y_MEAS + b] = p->held[b][1];
            p->v.boolean[VR_VALID + b] = 1;
        } else { /* the last position seen stays on the output; valid says it is old */
            p->v.boolean[VR_VALID + b] = 0;
        }
    }
}

/* The camera at the tick t [s]: take a frame if one is due, hold the newest delivered. */
static void camera(mm_part_t *p, double t)
{
    const double std = p->v.real[VR_NOISE_STD];
    long seq = mm_fmu_camera_capture(&p->cam, t), id;
    double capture_s;
    int b;
    if (seq >= 0) {
        double(*y)[2] = p->frame[seq % MM_FMU_QUEUE];
        for (b = 0; b < B; b++) { /* noise in simulate()'s order: ball by ball, x then y */
            y[b][0] = p->x[4 * b + 0];
            y[b][1] = p->x[4 * b + 1];
            if (std > 0.0) {
                y[b][0] = p->x[4 * b + 0] + mm_rng_normal(&p->rng, 0.0, std);
                y[b][1] = p->x[4 * b + 1] + mm_rng_normal(&p->rng, 0.0, std);
            }
        }
    }
    if (mm_fmu_camera_deliver(&p->cam, t, &id, &capture_s, &seq) > 0)
        memcpy(p->held, p->frame[seq % MM_FMU_QUEUE], sizeof p->held);
}

int mm_part_init(mm_part_t *p, char msg[MM_FMU_MSG])
{
    mm_plant_params_t *q = &p->prm;
    const double *r = p->v.real;
    const double deg = 3.141592653589793 / 180.0; /* math.radians */
    double tb, ta, g;
    int b, k, seed = p->v.integer[VR_SEED];
    if (!(r[VR_BALL_MASS] > 0.0) || !(r[VR_GRAVITY] > 0.0) || !(r[VR_FRICTION_B] >= 0.0) ||
        !(r[VR_ROLLING_RESISTANCE] >= 0.0) || !(r[VR_COIL_FACTOR] >= 0.0) ||
        !(r[VR_ATTRACTION_N] >= 0.0) || !(r[VR_RESTITUTION] >= 0.0 && r[VR_RESTITUTION] <= 1.0) ||
        !(r[VR_NOISE_STD] >= 0.0) || !(fabs(r[VR_TILT_DEG]) <= 10.0) ||
        !MM_FINITE(r[VR_TILT_AZIMUTH_DEG]) || seed < 0) {
        snprintf(msg, MM_FMU_MSG, "a parameter is out of its range (masses, g and the rate > 0; "
                                  "friction, resistance, factors, noise and seed >= 0; "
                                  "restitution in [0, 1]; |tilt| <= 10 deg)");
        return MM_FMU_ERROR;
    }
    if (mm_fmu_camera_start(&p->cam, r[VR_CAMERA_RATE], p->v.integer[VR_DELAY_SAMPLES],
                            r[VR_PROCESSING_DELAY], msg) != MM_FMU_OK)
        return MM_FMU_ERROR;
    memset(q, 0, sizeof *q);
    q->kind = MM_FMU_SURFACE_KIND;
    q->n_coils = K;
    for (k = 0; k < MM_FMU_N_SURFACE; k++) q->surface[k] = mm_fmu_surface[k];
    for (k = 0; k < K; k++) {
        q->coil_xy[k][0] = mm_fmu_coil_xy[k][0];
        q->coil_xy[k][1] = mm_fmu_coil_xy[k][1];
    }
    q->strength = MM_FMU_STRENGTH_NOMINAL * r[VR_COIL_FACTOR];
    q->depth = MM_FMU_DEPTH;
    q->mass = r[VR_BALL_MASS];
    q->inertance = 1.4 * r[VR_BALL_MASS];
    /* PlantParams.gravity_vector, the same operations */
    tb = r[VR_TILT_DEG] * deg;
    ta = r[VR_TILT_AZIMUTH_DEG] * deg;
    g = r[VR_GRAVITY];
    q->gravity[0] = g * sin(tb) * cos(ta);
    q->gravity[1] = g * sin(tb) * sin(ta);
    q->gravity[2] = -g * cos(tb);
    q->friction_b = r[VR_FRICTION_B];
    q->rolling_resistance = r[VR_ROLLING_RESISTANCE];
    q->attraction = r[VR_ATTRACTION_N] * pow(MM_FMU_BALL_RADIUS / 0.010, 6.0) * pow(0.025, 4.0);
    q->ball_radius = MM_FMU_BALL_RADIUS;
    q->restitution = r[VR_RESTITUTION];
    q->physics_dt = MM_FMU_PHYSICS_DT;
    q->rho_max = MM_FMU_RHO_MAX;
    for (b = 0; b < B; b++) {
        p->x[4 * b + 0] = r[VR_X0 + b];
        p->x[4 * b + 1] = r[VR_Y0 + b];
        p->x[4 * b + 2] = r[VR_VX0 + b];
        p->x[4 * b + 3] = r[VR_VY0 + b];
        if (!(hypot(r[VR_X0 + b], r[VR_Y0 + b]) < MM_FMU_RHO_MAX) ||
            !(MM_FINITE(r[VR_VX0 + b]) && MM_FINITE(r[VR_VY0 + b]))) {
            snprintf(msg, MM_FMU_MSG, "ball %d starts off the surface or with a non-finite "
                                      "velocity (x0, y0 within %g m of the centre)", b + 1,
                     MM_FMU_RHO_MAX);
            return MM_FMU_ERROR;
        }
        p->held[b][0] = p->held[b][1] = NAN;
        p->v.real[VR_X_MEAS + b] = p->v.real[VR_Y_MEAS + b] = 0.0;
    }
    mm_rng_seed(&p->rng, (uint64_t)seed);
    p->tick = 0;
    p->impacts = 0;
    p->ended = 0;
    p->v.integer[VR_EVENT] = MM_PLANT_OK;
    camera(p, 0.0);
    publish(p);
    return MM_FMU_OK;
}

int mm_part_step(mm_part_t *p, double t, double h, char msg[MM_FMU_MSG])
{
    const double dt = MM_FMU_DT;
    double n_real = h / dt;
    long n = (long)floor(n_real + 0.5), i;
    int k, code;
    if (n < 1 || fabs(n_real - (double)n) > 1e-6 || fabs(t - (double)p->tick * dt) > 1e-6 * dt) {
        snprintf(msg, MM_FMU_MSG, "steps must be whole control periods of %.17g s from the "
                                  "previous communication point (t = %.17g s, h = %.17g s, "
                                  "the plant is at %.17g s)", dt, t, h, (double)p->tick * dt);
        return MM_FMU_ERROR;
    }
    if (p->ended) {
        snprintf(msg, MM_FMU_MSG, "the run ended at t = %.6f s (event %d: %s)",
                 (double)p->tick * dt, p->v.integer[VR_EVENT],
                 p->v.integer[VR_EVENT] == MM_PLANT_LEFT_SURFACE ? "a ball left the surface"
                                                               : "a non-finite state");
        return MM_FMU_DISCARD;
    }
    for (k = 0; k < K; k++) { /* activations_to_weights_kernel */
        double u = p->v.real[VR_U + k];
        u = u > 0.0 ? (u < 1.0 ? u : 1.0) : 0.0;
        p->w[k] = (MM_FMU_ACT_Q * u * u - MM_FMU_ACT_C3 * u * u * u) /
                  (MM_FMU_ACT_Q - MM_FMU_ACT_C3);
    }
    for (i = 0; i < n; i++) {
        code = mm_plant_advance(&p->prm, p->x, p->w, B, dt, p->work, &p->impacts);
        if (code != MM_PLANT_OK) {
            p->ended = 1;
            p->v.integer[VR_EVENT] = code;
            publish(p);
            snprintf(msg, MM_FMU_MSG, "%s at t = %.6f s", code == MM_PLANT_LEFT_SURFACE
                     ? "a ball left the surface" : "the plant's state became non-finite",
                     (double)(p->tick + 1) * dt);
            return MM_FMU_DISCARD;
        }
        p->tick++;
        camera(p, (double)p->tick * dt);
    }
    p->v.integer[VR_IMPACTS] = (int)p->impacts;
    publish(p);
    return MM_FMU_OK;
}
