/* Layout of the generated test vectors (magman.firmware.write_vectors_c). */
#ifndef MAGMAN_VECTORS_H
#define MAGMAN_VECTORS_H

#include <stdint.h>

#include "magman_fw.h"

typedef struct {
    int n_balls, warm;
    float pos[MM_MAX_BALLS][3];
    float force[MM_MAX_BALLS][2];
    float u_exp[16];
    float u_tol[16];
} vec_alloc_t;

typedef struct {
    double t_s, driver_age_s;
    int meas_first, n_meas, driver_ok, all_off, ill_posed;
} vec_tick_t;

typedef struct {
    const char *name;
    const double *config;
    int config_size;
    const float (*init)[2];
    int n_ticks;
    const vec_tick_t *ticks;
    const mm_measurement_t *meas;
    const float *expected; /* [n_ticks][K] activations */
    const float *tol;      /* [n_ticks][K] */
    const float *estimate; /* [n_ticks][MM_MAX_BALLS][4] */
    float est_tol_x, est_tol_v;
} vec_case_t;

extern const float vk_coil_xy[16][2];
extern const float vk_strength, vk_depth, vk_q, vk_c3;
extern const int vk_n_coils, vk_n_gain, vk_n_w, vk_n_alloc, vk_alloc_maxit, v_n_cases;
extern const float vk_gain_pos[][3];
extern const float vk_gain_exp[][2][16];
extern const float vk_gain_tol[][2][16];
extern const float vk_w_in[], vk_u_exp[], vk_u_tol[];
extern const float vk_alloc_lam, vk_alloc_rexcl;
extern const vec_alloc_t vk_alloc[];
extern const vec_case_t v_cases[];

/* The runner: output through put (a line at a time); returns failed vectors.
 * count_fn, if given, brackets each mm_step call (instruction counting). */
typedef void (*vec_put_fn)(const char *line);
typedef uint32_t (*vec_clock_fn)(void);
int run_vectors(vec_put_fn put, vec_clock_fn clock, uint32_t clock_overhead);

#endif
