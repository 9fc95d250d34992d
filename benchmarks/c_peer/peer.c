/* The closed loop's hot work in hand-written C, for benchmarks/c_peer.py.
 *
 * Built with the firmware's own sources (firmware/src: the float32 control step,
 * the float64 plant) at -O3 -march=native.  Each function replays or runs n
 * control periods in one call, so that no per-call overhead of the binding is
 * timed.  SI units throughout. */
#include <math.h>
#include <stddef.h>

#include "magman_fw.h"
#include "magman_plant.h"

/* The plant over n periods of dt [s], the coil weights of period i in w + i K
 * (the sequence a closed loop applied).  xs (B, 4) is advanced in place.
 * Returns the first non-zero event code, else 0. */
int peer_plant(const mm_plant_params_t *p, double *xs, const double *w, int nb, double dt,
               double *work, int n)
{
    long impacts = 0;
    for (int i = 0; i < n; i++) {
        int code = mm_plant_advance(p, xs, w + (ptrdiff_t)i * p->n_coils, nb, dt, work, &impacts);
        if (code != 0)
            return code;
    }
    return 0;
}

/* A closed loop of n periods: the firmware's step (supervisor, estimator,
 * controller, allocation; float32) and the C plant (float64).  The camera: a
 * frame every `every` periods, of the positions one frame earlier (its delay)
 * plus noise (frames x B x 2 [m]); the step's activations become the plant's
 * weights through the coils' f^2 map (q, c3).  Returns the periods run. */
int peer_loop(mm_step_t *s, const mm_plant_params_t *p, double *xs, int nb, double dt,
              double *work, int n, int every, const double *noise, double q, double c3)
{
    mm_measurement_t meas[1];
    mm_command_t cmd;
    double w[MM_PLANT_MAX_COILS];
    double prev[MM_MAX_BALLS][2];
    long impacts = 0;
    int frame = 0;
    const int K = p->n_coils;
    for (int b = 0; b < nb; b++) {
        prev[b][0] = xs[4 * b];
        prev[b][1] = xs[4 * b + 1];
    }
    for (int i = 0; i < n; i++) {
        const double t = i * dt;
        int n_meas = 0;
        if (i % every == 0) {
            meas[0].capture_s = t - every * dt;
            meas[0].frame_id = frame;
            for (int b = 0; b < MM_MAX_BALLS; b++) {
                const double *e = noise + ((ptrdiff_t)frame * nb + b) * 2;
                meas[0].positions_m[b][0] = b < nb ? (float)(prev[b][0] + e[0]) : NAN;
                meas[0].positions_m[b][1] = b < nb ? (float)(prev[b][1] + e[1]) : NAN;
            }
            for (int b = 0; b < nb; b++) {
                prev[b][0] = xs[4 * b];
                prev[b][1] = xs[4 * b + 1];
            }
            frame++;
            n_meas = 1;
        }
        mm_step(s, t, meas, n_meas, -1, 0.0, &cmd);
        for (int k = 0; k < K; k++) {
            const double u = cmd.activations[k];
            w[k] = (q * u * u - c3 * u * u * u) / (q - c3);
        }
        if (mm_plant_advance(p, xs, w, nb, dt, work, &impacts) != 0)
            return i;
    }
    return n;
}
