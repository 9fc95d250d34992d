/* magman firmware core: the 270 Hz control step in C99, float32, no heap.
 *
 * Mirrors the Python reference module by module, with the same names:
 *   coilfield.c   <- magman/coilfield.py   (gain kernel, Eq. 1.5; f^2 map, Eq. 1.3)
 *   allocation.c  <- magman/allocation.py  (box-constrained ridge LSQ, exact active set)
 *   surface.c     <- magman/surface.py     (flat + arc centre surface, Eq. 2.3 / 3.8)
 *   estimation.c  <- magman/estimation.py  (predictor, observer Eq. 5.5, reset Eq. 5.8)
 *   control.c     <- magman/control.py     (PID Eq. 5.9, natural oscillation, tracking)
 *   step.c        <- the control step      (estimation -> control -> allocation)
 *
 * Units are SI throughout (m, s, N); the PID converts its error to coil
 * diameters on entry, as the Python does.  Capacities are compile-time
 * constants; every array lives in the caller's mm_step_t (static storage on the
 * target).  No recursion, no dynamic memory, only float (the Cortex-M4F FPU is
 * single precision; the build adds -Wdouble-promotion to keep doubles out).
 */
#ifndef MAGMAN_FW_H
#define MAGMAN_FW_H

#include <stdint.h>

/* MM_MAX_BALLS, MM_MAX_COILS and the configuration's MM_CFG_* offsets: generated from
 * firmware/config_fields.toml (see magman_cfg.h). */
#include "magman_cfg.h"

#define MM_MAX_ROWS (2 * MM_MAX_BALLS)
/* Forces the predictor keeps for the replay over the camera delay [ticks]:
 * 6 ticks per frame at 45/270 Hz, a one-frame delay plus processing: 12;
 * 64 leaves room for a stalled camera (0.24 s at 270 Hz). */
#define MM_FORCE_HISTORY 64

/* Coil status codes of the active-set method (allocation.py _EXCL ... _FREE). */
#define MM_EXCL (-1)
#define MM_LOW 0
#define MM_UP 1
#define MM_FREE 2

/* Allocation result flags (allocation.py FLAG_*). */
#define MM_FLAG_OK 0
#define MM_FLAG_NOT_CONVERGED 1
#define MM_FLAG_BAD_INPUT 2
#define MM_FLAG_NONFINITE 3

/* Surface kinds (surface.py PLANE, FLAT_ARC). */
#define MM_SURFACE_PLANE 0
#define MM_SURFACE_FLAT_ARC 1

/* Estimator kinds. */
#define MM_EST_PREDICTOR 0
#define MM_EST_OBSERVER 1
#define MM_EST_RESET 2

/* Controller kinds. */
#define MM_CTRL_NATURAL_OSCILLATION 0
#define MM_CTRL_REFERENCE_TRACKING 1
#define MM_CTRL_POSITION_HOLD 2

/* Inline helpers: newlib's isfinite() and fminf()/fmaxf() are library calls on
 * the target (__fpclassifyf), 10-20 instructions each in the hot loops. */
static inline int mm_isfinite(float x) { return (x - x) == 0.0f; } /* NaN for inf, NaN */
static inline int mm_isfinite_d(double x) { return (x - x) == 0.0; }
static inline float mm_clamp(float x, float lo, float hi)
{
    return x < lo ? lo : (x > hi ? hi : x); /* NaN stays NaN */
}
static inline float mm_max(float a, float b) { return a > b ? a : b; }

/* ---- coilfield.c ------------------------------------------------------- */
void mm_gain_kernel(float x, float y, float h, const float coil_xy[][2], int n_coils,
                    float strength, float depth, float gx[], float gy[]);
void mm_weights_to_activations(const float w[], int n, float q, float c3, float out[]);
void mm_activations_to_weights(const float u[], int n, float q, float c3, float out[]);

/* ---- allocation.c ------------------------------------------------------ */
typedef struct {
    float G[MM_MAX_ROWS][MM_MAX_COILS];
    float F[MM_MAX_ROWS];
    float ub[MM_MAX_COILS];
    int8_t status[MM_MAX_COILS];
    float w[MM_MAX_COILS];
    float M[MM_MAX_ROWS][MM_MAX_ROWS];
    float r[MM_MAX_ROWS];
    float y[MM_MAX_ROWS];
    float e[MM_MAX_ROWS];
    float wstar[MM_MAX_COILS];
    float gnorm[MM_MAX_COILS];
    float m_norm2, r_norm2; /* |M|_F^2 and |r|^2 of the last dual solve (error bound) */
    int8_t free_idx[MM_MAX_COILS]; /* the free coils of the last solve, n_free of them */
    int n_free;
    int has_solution;
} mm_alloc_ws_t;

typedef struct {
    float regularization;     /* lam [N^2] */
    float exclusion_radius_m; /* r_c [m] */
    int max_iterations;
} mm_alloc_params_t;

typedef struct {
    float activations[MM_MAX_COILS];
    float weights[MM_MAX_COILS];
    float force_n[MM_MAX_BALLS][2];
    float residual_n[MM_MAX_BALLS];
    float cost;
    int iterations;
    int flag;
} mm_alloc_result_t;

int mm_solve_exact(mm_alloc_ws_t *ws, int m, int K, float lam, int max_iter, int warm,
                   int *converged);
int mm_allocate(mm_alloc_ws_t *ws, const mm_alloc_params_t *prm, const float coil_xy[][2],
                int K, float strength, float depth, float q, float c3, const float pos[][3],
                const float forces[][2], int B, int warm_start, mm_alloc_result_t *res);

/* ---- surface.c --------------------------------------------------------- */
typedef struct {
    int kind;
    float flat_radius_m; /* R */
    float arc_radius_m;  /* r_e of the centre surface */
} mm_surface_t;

void mm_profile_eval(const mm_surface_t *s, float rho, float *h, float *d1, float *d2);
float mm_surface_height(const mm_surface_t *s, float x, float y);
void mm_surface_gradient(const mm_surface_t *s, float x, float y, float *hx, float *hy);

/* ---- estimation.c ------------------------------------------------------ */
/* Time.  The interface takes double seconds on the loop's clock (float32
 * cannot hold a clock: its ulp at one hour is 0.24 ms).  Inside, every time
 * is an int64 count of MM_TU_PER_TICK-ths of a control period ("time units",
 * 2^31 per period): the Cortex-M4 has no double FPU, and the Python's rule
 * "an interval within 1e-9 of a whole number of periods is that number"
 * becomes an exact integer test (|rest| <= MM_TU_SNAP = 2 units = 0.93e-9
 * periods).  Intervals enter the float32 dynamics as seconds. */
typedef int64_t mm_tu_t;
#define MM_TU_PER_TICK ((int64_t)1 << 31)
#define MM_TU_SNAP ((int64_t)2)
#define MM_TU_NEVER INT64_MIN
typedef struct {
    float dt, pitch_m, inertance_kg, friction_b;
    float s_per_tu; /* dt / MM_TU_PER_TICK [s] */
    int use_slopes;
    mm_surface_t surface;
    float k_grav; /* m g / I [m/s^2] */
} mm_est_model_t;

/* Forces the predictor keeps: one segment per tick since the newest accepted
 * capture.  64 ticks (0.24 s) exceed the supervisor's lost timeout (configure
 * checks it): past it every coil is off and a dropped segment's force is zero,
 * as the gap that replaces it. */
#define MM_SEGMENTS 64

typedef struct {
    mm_tu_t start, length;
    float force[MM_MAX_BALLS][2];
} mm_segment_t;

typedef struct {
    double capture_s;
    int32_t frame_id;
    float positions_m[MM_MAX_BALLS][2]; /* NaN where a ball was not found */
    mm_tu_t capture;                    /* set by the supervisor's gate */
} mm_measurement_t;

typedef struct {
    float pos[MM_MAX_BALLS][2], vel[MM_MAX_BALLS][2];
    float y_held[MM_MAX_BALLS][2]; /* [d_c], NaN where not seen */
    int has_y_held;
    mm_tu_t t_last;
} mm_observer_t;

typedef struct {
    int kind;
    int n_balls;
    mm_est_model_t model;
    float gain[2];  /* observer / reset: L = (l0, l1) [m/d_c, m/(s d_c)] */
    float r_var, force_var, rel_var; /* predictor R [m^2], Q scales [N^2], [-] */
    float pos[MM_MAX_BALLS][2], vel[MM_MAX_BALLS][2];
    mm_tu_t t_last;
    mm_observer_t obs; /* observer, and the reset estimator's velocity observer */
    /* predictor */
    float z_pos[MM_MAX_BALLS][2], z_vel[MM_MAX_BALLS][2];
    mm_tu_t z_t;
    int has_z;
    float p[2][2];
    mm_segment_t seg[MM_SEGMENTS]; /* FIFO: seg_head, seg_count */
    int seg_head, seg_count;
} mm_estimator_t;

mm_tu_t mm_snap_interval(mm_tu_t interval);
void mm_model_step(const mm_est_model_t *m, float pos[][2], float vel[][2],
                   const float force[][2], int B, float dt);
void mm_estimator_reset(mm_estimator_t *e, const float positions[][2],
                        const float velocities[][2], mm_tu_t t);
void mm_estimator_update(mm_estimator_t *e, mm_tu_t t, const mm_measurement_t *meas,
                         int n_meas, const float applied[][2], float out[][4]);

/* ---- supervisor.c ------------------------------------------------------ */
#define MM_MAX_MEAS 8 /* measurements per tick */

/* Fault bits of a tick (the Python's fault names). */
#define MM_FAULT_BAD_TIME (1u << 0)
#define MM_FAULT_STALE_FRAME (1u << 1)
#define MM_FAULT_LATE_FRAME (1u << 2)
#define MM_FAULT_OFF_BOWL (1u << 3)
#define MM_FAULT_OUTLIER (1u << 4)
#define MM_FAULT_REACQUIRED (1u << 5)
#define MM_FAULT_BALL_LOST (1u << 6)
#define MM_FAULT_ESTIMATOR_RESET (1u << 7)
#define MM_FAULT_DRIVER (1u << 8)
#define MM_FAULT_CONTROLLER_NAN (1u << 9)
#define MM_FAULT_ALLOCATION_NAN (1u << 10)

typedef struct {
    mm_tu_t lost_timeout, max_frame_age; /* time units */
    double driver_timeout_s;
    float gate_sigmas, divergence_margin_m;
    int reacquire_frames;
    /* MotionLimits */
    float speed_max_m_s, accel_max_m_s2, noise_std_m, bowl_radius_m;
    float s_per_tu;
    double tu_per_s; /* MM_TU_PER_TICK / dt */
} mm_supervisor_config_t;

typedef struct {
    mm_supervisor_config_t cfg;
    int n_balls;
    int acquired[MM_MAX_BALLS];
    float last_pos[MM_MAX_BALLS][2];
    mm_tu_t last_seen[MM_MAX_BALLS];
    float cand_pos[MM_MAX_BALLS][2];
    mm_tu_t cand_t[MM_MAX_BALLS];
    int cand_n[MM_MAX_BALLS];
    mm_tu_t last_capture;
    int32_t last_frame_id;
    int has_frame_id;
    int driver_fault;
    int reacquired[MM_MAX_BALLS]; /* this tick */
    uint32_t tick_faults;
} mm_supervisor_t;

mm_tu_t mm_time_units(const mm_supervisor_config_t *c, double t_s);
void mm_supervisor_reset(mm_supervisor_t *s, mm_tu_t t, const float positions[][2]);
float mm_gate_m(const mm_supervisor_config_t *c, mm_tu_t interval);
int mm_supervisor_gate(mm_supervisor_t *s, mm_tu_t t, const mm_measurement_t *in, int n_in,
                       mm_measurement_t *out, const float (*est)[4], mm_tu_t est_t);
int mm_supervisor_diverged(mm_supervisor_t *s, const float est[][4], int bad[]);
void mm_supervisor_driver(mm_supervisor_t *s, int ok, double last_ack_age_s);
int mm_supervisor_verdict(const mm_supervisor_t *s, uint32_t *faults);

/* ---- control.c --------------------------------------------------------- */
typedef struct {
    float kp, ki, kd, n, force_limit_n;
} mm_pid_gains_t;

typedef struct {
    mm_pid_gains_t gains;
    float dt, pitch, scale;
    int channels;
    float integral[2 * MM_MAX_BALLS], deriv[2 * MM_MAX_BALLS], prev_error[2 * MM_MAX_BALLS];
    int has_prev;
} mm_pid_t;

void mm_pid_init(mm_pid_t *pid, const mm_pid_gains_t *g, float dt, float pitch_m,
                 int channels, float output_scale);
void mm_pid_reset(mm_pid_t *pid);
void mm_pid_update(mm_pid_t *pid, const float error_m[], float out[]);

typedef struct {
    float speed_m_s, amplitude_m, period_s;
} mm_osc_reference_t;

void mm_osc_reference(const mm_osc_reference_t *r, float t, float *pos, float *vel);

typedef struct {
    int kind;
    int n_balls;
    float mass_scale;
    float axis[MM_MAX_BALLS][2], perp[MM_MAX_BALLS][2];
    /* natural oscillation */
    float force_n, v_max_m_s, radius_m;
    float direction[MM_MAX_BALLS];
    /* reference tracking */
    mm_osc_reference_t reference;
    float phase_s[MM_MAX_BALLS];
    /* position hold */
    float target[MM_MAX_BALLS][2];
    mm_pid_t pid_x, pid_y; /* pid_y: across the axis (or both axes: position hold) */
} mm_controller_t;

void mm_controller_reset(mm_controller_t *c);
void mm_controller_compute(mm_controller_t *c, float t, const float est[][4],
                           float force[][2], float ref[][2]);

/* ---- step.c ------------------------------------------------------------ */
typedef struct {
    int n_balls, n_coils;
    float dt;
    float coil_xy[MM_MAX_COILS][2];
    float strength, depth, q, c3;
    mm_alloc_params_t alloc;
    mm_surface_t surface; /* the allocation's height h(x, y) */
} mm_step_config_t;

typedef struct {
    mm_step_config_t cfg;
    mm_supervisor_t sup;
    mm_estimator_t est;
    mm_controller_t ctrl;
    mm_alloc_ws_t ws;
    mm_alloc_result_t res;
    mm_measurement_t accepted[MM_MAX_MEAS];
    float applied[MM_MAX_BALLS][2];
    float last_est[MM_MAX_BALLS][4]; /* the previous tick's estimate (for the gate) */
    mm_tu_t last_est_t;
    int has_last_est;
    int was_off;
    uint32_t ticks;
} mm_step_t;

typedef struct {
    float activations[MM_MAX_COILS];
    float estimate[MM_MAX_BALLS][4];
    float force_desired[MM_MAX_BALLS][2];
    float force_model[MM_MAX_BALLS][2];
    float residual_n[MM_MAX_BALLS];
    float reference[MM_MAX_BALLS][2];
    int flag, iterations;
    int all_off;
    uint32_t faults;
} mm_command_t;

/* positions (B, 2) [m], NaN: unknown (coils off until acquired). */
void mm_step_reset(mm_step_t *s, double t_s, const float positions[][2]);
/* driver_ok < 0: no driver status this tick. */
void mm_step(mm_step_t *s, double t_s, const mm_measurement_t *meas, int n_meas,
             int driver_ok, double driver_ack_age_s, mm_command_t *cmd);

/* ---- configure.c: the flat configuration array ------------------------- */
/* MM_CFG_* (offsets), MM_CFG_MAX (size): magman_cfg.h, generated from the field table. */
int mm_configure(mm_step_t *s, const double *params, int n);
unsigned mm_sizeof_step(void);
unsigned mm_sizeof_alloc_ws(void);
unsigned mm_sizeof_command(void);

#endif
