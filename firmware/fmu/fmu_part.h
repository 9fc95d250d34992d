/* magman FMU: what a part (the plant, the controller) gives the FMI 2.0 layer.
 *
 * fmu_common.c implements the FMI 2.0 co-simulation functions once; each part
 * (plant_fmu.c, controller_fmu.c) is a fixed-size structure with these hooks.
 * The variables' value references, start values and the scenario's structural
 * constants come from the generated fmu_model.h (magman.fmu writes it per FMU
 * from the same table as modelDescription.xml).  No heap beyond the one
 * instance the environment allocates, no globals: several instances coexist.
 */
#ifndef MAGMAN_FMU_PART_H
#define MAGMAN_FMU_PART_H

#include <stddef.h>

#include "fmu_model.h"

#define MM_FMU_MSG 256

/* True for a finite double (false for NaN and +-inf), without C99 isfinite's
 * library call on some targets. */
#define MM_FINITE(x) ((x) - (x) == 0.0)

/* What a variable may be set as (mm_fmu_*_kind[] of fmu_model.h). */
#define MM_FMU_FIXED 0   /* a parameter, before initialisation ends */
#define MM_FMU_TUNABLE 1 /* a parameter, also between steps */
#define MM_FMU_INPUT 2
#define MM_FMU_OUTPUT 3  /* never set by the environment */

/* Results of a hook: OK, the step cannot be done (fmi2Discard), a bad call (fmi2Error). */
#define MM_FMU_OK 0
#define MM_FMU_DISCARD 1
#define MM_FMU_ERROR 2

/* The variables by type, indexed by value reference; the first member of a part's
 * structure, so that the FMI layer reads and writes them without the part. */
typedef struct {
    double real[MM_FMU_N_REAL];
    int integer[MM_FMU_N_INT];
    int boolean[MM_FMU_N_BOOL];
} mm_fmu_vars_t;

/* The camera's clock, magman/camera_timing.py's rules once for both parts (frame n at
 * the first tick at or after n T, delivered at the first tick at or after its capture +
 * delay, both to MM_FMU_TOL of a period): the frames in flight, oldest first. */
#define MM_FMU_QUEUE 16  /* frames in flight: the delay is below MM_FMU_QUEUE - 1 periods */
#define MM_FMU_TOL 1e-9  /* camera_timing.TOL, a fraction of the camera period */
typedef struct {
    double period_s, delay_s; /* 1 / rate; delay_samples periods + processing */
    long frames;              /* the next frame's number */
    long captured;            /* frames taken so far: a frame's sequence number */
    int n;                    /* frames in flight */
    double capture_s[MM_FMU_QUEUE], delivery_s[MM_FMU_QUEUE];
    long id[MM_FMU_QUEUE], seq[MM_FMU_QUEUE];
} mm_fmu_camera_t;

/* The clock at t = 0 from the camera's parameters; MM_FMU_ERROR (with msg) when they
 * are out of range or the delay does not fit the queue. */
int mm_fmu_camera_start(mm_fmu_camera_t *c, double rate_hz, int delay_samples,
                        double processing_s, char msg[MM_FMU_MSG]);
/* At the tick t [s]: the sequence number of the frame taken now, or -1 (none due). */
long mm_fmu_camera_capture(mm_fmu_camera_t *c, double t);
/* At the tick t [s]: remove the frames delivered by now; how many, the newest's frame
 * number, capture time and sequence number in *id, *capture_s, *seq. */
int mm_fmu_camera_deliver(mm_fmu_camera_t *c, double t, long *id, double *capture_s, long *seq);

typedef struct mm_part mm_part_t; /* defined by the part: mm_fmu_vars_t first */

size_t mm_part_size(void);
/* After the variables took their start values: the part's own state before init. */
void mm_part_defaults(mm_part_t *p);
/* After initialisation mode (the start time is 0, the camera's first frame): check
 * the parameters, set up the state. */
int mm_part_init(mm_part_t *p, char msg[MM_FMU_MSG]);
/* One communication step from t [s] over h [s]. */
int mm_part_step(mm_part_t *p, double t, double h, char msg[MM_FMU_MSG]);
/* An input was set (outputs that feed through from it are stale). */
void mm_part_inputs_changed(mm_part_t *p);
/* Before an output is read: bring the outputs up to date with the inputs. */
void mm_part_outputs(mm_part_t *p);

#endif
