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

typedef struct mm_part mm_part_t; /* defined by the part: mm_fmu_vars_t first */

size_t mm_part_size(void);
/* After the variables took their start values: the part's own state before init. */
void mm_part_defaults(mm_part_t *p);
/* After initialisation mode: check the parameters, set up the state at t0 [s]. */
int mm_part_init(mm_part_t *p, double t0, char msg[MM_FMU_MSG]);
/* One communication step from t [s] over h [s]. */
int mm_part_step(mm_part_t *p, double t, double h, char msg[MM_FMU_MSG]);
/* An input was set (outputs that feed through from it are stale). */
void mm_part_inputs_changed(mm_part_t *p);
/* Before an output is read: bring the outputs up to date with the inputs. */
void mm_part_outputs(mm_part_t *p);

#endif
