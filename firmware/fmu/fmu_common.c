/* magman FMU: the FMI 2.0 co-simulation interface, once for both parts.
 *
 * The instance is one block from the environment's allocateMemory: this
 * header, then the part's structure (fmu_part.h).  A copy of the block is an
 * FMU state (fmi2GetFMUstate), which the part's structures allow because they
 * hold no pointers.  Errors are reported through the logger with the call's
 * name; after fmi2Error the instance refuses every call but fmi2FreeInstance
 * and fmi2Reset, as the standard's state machine asks.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#define MM_FMU_DATA /* the start values and kinds of fmu_model.h */
#include "fmu_model.h"
#include "fmu_part.h"

enum { ST_INSTANTIATED, ST_INIT, ST_STEP, ST_TERMINATED, ST_ERROR };

typedef struct {
    fmi2CallbackFunctions cb;
    char name[64];
    int logging;
    int status;
    double time;
    size_t part_size;
} instance_t;

static mm_part_t *part_of(instance_t *c) { return (mm_part_t *)(void *)(c + 1); }
static mm_fmu_vars_t *vars_of(instance_t *c) { return (mm_fmu_vars_t *)(void *)(c + 1); }

/* Every variable at its start value, then the part's own state. */
static void defaults(instance_t *c)
{
    mm_fmu_vars_t *v = vars_of(c);
    memcpy(v->real, mm_fmu_real_start, sizeof v->real);
    memcpy(v->integer, mm_fmu_int_start, sizeof v->integer);
    memcpy(v->boolean, mm_fmu_bool_start, sizeof v->boolean);
    mm_part_defaults(part_of(c));
}

/* May a variable of this kind be set now (FMI 2.0: fixed parameters until the
 * initialisation ends, tunable ones and inputs also between steps)? */
static int settable(unsigned char kind, int initialised)
{
    return kind == MM_FMU_INPUT || kind == MM_FMU_TUNABLE || (!initialised && kind == MM_FMU_FIXED);
}

static void logf_(instance_t *c, fmi2Status s, const char *fmt, ...)
{
    char buf[MM_FMU_MSG + 64];
    va_list ap;
    if (c == NULL || c->cb.logger == NULL || (s == fmi2OK && !c->logging)) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->cb.logger(c->cb.componentEnvironment, c->name, s, s == fmi2OK ? "logAll" : "logStatusError",
                 "%s", buf);
}

static fmi2Status fail(instance_t *c, const char *fn, const char *why)
{
    logf_(c, fmi2Error, "%s: %s", fn, why);
    if (c != NULL) c->status = ST_ERROR;
    return fmi2Error;
}

/* The call is allowed in the instance's state (a bit per state). */
static int allowed(instance_t *c, const char *fn, unsigned mask)
{
    if (c == NULL) return 0;
    if (mask & (1u << c->status)) return 1;
    fail(c, fn, "not allowed in the instance's current state");
    return 0;
}

#define M_INST (1u << ST_INSTANTIATED)
#define M_INIT (1u << ST_INIT)
#define M_STEP (1u << ST_STEP)
#define M_TERM (1u << ST_TERMINATED)
#define M_ERR (1u << ST_ERROR)
#define M_ANY (M_INST | M_INIT | M_STEP | M_TERM)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean on, size_t n, const fmi2String cat[])
{
    instance_t *c = (instance_t *)comp;
    (void)n;
    (void)cat;
    if (!allowed(c, "fmi2SetDebugLogging", M_ANY)) return fmi2Error;
    c->logging = on != fmi2False;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String location, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging)
{
    instance_t *c;
    size_t size = sizeof(instance_t) + mm_part_size();
    (void)location;
    (void)visible;
    if (cb == NULL || cb->allocateMemory == NULL || cb->freeMemory == NULL) return NULL;
    if (type != fmi2CoSimulation || guid == NULL || strcmp(guid, MM_FMU_GUID) != 0) {
        if (cb->logger != NULL)
            cb->logger(cb->componentEnvironment, name ? name : "?", fmi2Error, "logStatusError",
                       type != fmi2CoSimulation ? "fmi2Instantiate: this FMU is co-simulation only"
                                                : "fmi2Instantiate: wrong GUID for this FMU");
        return NULL;
    }
    c = (instance_t *)cb->allocateMemory(1, size);
    if (c == NULL) return NULL;
    memset(c, 0, size);
    c->cb = *cb;
    snprintf(c->name, sizeof c->name, "%s", name ? name : MM_FMU_MODEL_NAME);
    c->logging = logging != fmi2False;
    c->part_size = mm_part_size();
    c->status = ST_INSTANTIATED;
    defaults(c);
    return c;
}

void fmi2FreeInstance(fmi2Component comp)
{
    instance_t *c = (instance_t *)comp;
    if (c != NULL) c->cb.freeMemory(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean tol_defined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop)
{
    instance_t *c = (instance_t *)comp;
    (void)tol_defined;
    (void)tol;
    (void)stop_defined;
    (void)stop;
    if (!allowed(c, "fmi2SetupExperiment", M_INST)) return fmi2Error;
    c->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp)
{
    instance_t *c = (instance_t *)comp;
    if (!allowed(c, "fmi2EnterInitializationMode", M_INST)) return fmi2Error;
    c->status = ST_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    instance_t *c = (instance_t *)comp;
    char msg[MM_FMU_MSG] = "";
    if (!allowed(c, "fmi2ExitInitializationMode", M_INIT)) return fmi2Error;
    if (c->time != 0.0) {
        snprintf(msg, sizeof msg, "the start time must be 0 (the camera's first frame), got %g",
                 c->time);
        return fail(c, "fmi2ExitInitializationMode", msg);
    }
    if (mm_part_init(part_of(c), msg) != MM_FMU_OK)
        return fail(c, "fmi2ExitInitializationMode", msg);
    c->status = ST_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp)
{
    instance_t *c = (instance_t *)comp;
    if (!allowed(c, "fmi2Terminate", M_STEP)) return fmi2Error;
    c->status = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp)
{
    instance_t *c = (instance_t *)comp;
    if (!allowed(c, "fmi2Reset", M_ANY | M_ERR)) return fmi2Error;
    memset(part_of(c), 0, c->part_size);
    defaults(c);
    c->time = 0.0;
    c->status = ST_INSTANTIATED;
    return fmi2OK;
}

/* -- the camera's clock (fmu_part.h) ------------------------------------------------ */

int mm_fmu_camera_start(mm_fmu_camera_t *c, double rate_hz, int delay_samples,
                        double processing_s, char msg[MM_FMU_MSG])
{
    memset(c, 0, sizeof *c);
    c->period_s = 1.0 / rate_hz;                                      /* CameraParams.period_s */
    c->delay_s = (double)delay_samples * c->period_s + processing_s; /* CameraModel.delay_s */
    if (!(rate_hz > 0.0) || delay_samples < 0 || !(processing_s >= 0.0) ||
        !(c->delay_s < (MM_FMU_QUEUE - 1) * c->period_s)) {
        snprintf(msg, MM_FMU_MSG, "camera_rate_hz must be > 0, camera_delay_samples and "
                                  "camera_processing_delay_s >= 0, and the delay under %d "
                                  "camera periods", MM_FMU_QUEUE - 1);
        return MM_FMU_ERROR;
    }
    return MM_FMU_OK;
}

long mm_fmu_camera_capture(mm_fmu_camera_t *c, double t)
{
    const double period = c->period_s;
    long next;
    /* camera_timing.frame_due(t, frame_instant(0, frames, T), T); the delay's bound in
     * mm_fmu_camera_start keeps the queue from filling */
    if (!(t >= (0.0 + (double)c->frames * period) - MM_FMU_TOL * period) || c->n >= MM_FMU_QUEUE)
        return -1;
    c->capture_s[c->n] = t;
    c->delivery_s[c->n] = t + c->delay_s;
    c->id[c->n] = c->frames;
    c->seq[c->n] = c->captured;
    c->n++;
    next = (long)floor((t - 0.0) / period + MM_FMU_TOL) + 1; /* camera_timing.frames_after */
    c->frames = next > c->frames + 1 ? next : c->frames + 1;
    return c->captured++;
}

int mm_fmu_camera_deliver(mm_fmu_camera_t *c, double t, long *id, double *capture_s, long *seq)
{
    int n_due = 0, j;
    while (n_due < c->n && c->delivery_s[n_due] <= t + MM_FMU_TOL * c->period_s) /* delivered */
        n_due++;
    if (n_due == 0) return 0;
    *id = c->id[n_due - 1];
    *capture_s = c->capture_s[n_due - 1];
    *seq = c->seq[n_due - 1];
    for (j = n_due; j < c->n; j++) {
        c->capture_s[j - n_due] = c->capture_s[j];
        c->delivery_s[j - n_due] = c->delivery_s[j];
        c->id[j - n_due] = c->id[j];
        c->seq[j - n_due] = c->seq[j];
    }
    c->n -= n_due;
    return n_due;
}

/* -- variables ---------------------------------------------------------------------- */

/* One getter and one setter per type over the common store (vars_of), the kinds from
 * fmu_model.h; reading an output first lets the part bring its outputs up to date. */
#define ACCESSORS(GET, SET, FMITYPE, FIELD, N, KIND)                                     \
    fmi2Status GET(fmi2Component comp, const fmi2ValueReference vr[], size_t n,         \
                   FMITYPE value[])                                                      \
    {                                                                                    \
        instance_t *c = (instance_t *)comp;                                              \
        size_t i;                                                                        \
        if (!allowed(c, #GET, M_INST | M_INIT | M_STEP | M_TERM)) return fmi2Error;      \
        for (i = 0; i < n; i++) {                                                        \
            if (vr[i] >= N) {                                                            \
                char why[64];                                                            \
                snprintf(why, sizeof why, "no such variable: value reference %u",        \
                         (unsigned)vr[i]);                                               \
                return fail(c, #GET, why);                                               \
            }                                                                            \
            if (KIND[vr[i]] == MM_FMU_OUTPUT) mm_part_outputs(part_of(c));               \
            value[i] = (FMITYPE)vars_of(c)->FIELD[vr[i]];                                \
        }                                                                                \
        return fmi2OK;                                                                   \
    }                                                                                    \
    fmi2Status SET(fmi2Component comp, const fmi2ValueReference vr[], size_t n,         \
                   const FMITYPE value[])                                                \
    {                                                                                    \
        instance_t *c = (instance_t *)comp;                                              \
        size_t i;                                                                        \
        if (!allowed(c, #SET, M_INST | M_INIT | M_STEP)) return fmi2Error;               \
        for (i = 0; i < n; i++) {                                                        \
            if (vr[i] >= N || !settable(KIND[vr[i]], c->status == ST_STEP)) {            \
                char why[96];                                                            \
                snprintf(why, sizeof why,                                                \
                         "value reference %u: no such variable, or not settable now",    \
                         (unsigned)vr[i]);                                               \
                return fail(c, #SET, why);                                               \
            }                                                                            \
            vars_of(c)->FIELD[vr[i]] = value[i];                                         \
            if (KIND[vr[i]] == MM_FMU_INPUT) mm_part_inputs_changed(part_of(c));         \
        }                                                                                \
        return fmi2OK;                                                                   \
    }

ACCESSORS(fmi2GetReal, fmi2SetReal, fmi2Real, real, MM_FMU_N_REAL, mm_fmu_real_kind)
ACCESSORS(fmi2GetInteger, fmi2SetInteger, fmi2Integer, integer, MM_FMU_N_INT, mm_fmu_int_kind)
ACCESSORS(fmi2GetBoolean, fmi2SetBoolean, fmi2Boolean, boolean, MM_FMU_N_BOOL,
          mm_fmu_bool_kind)

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                         fmi2String value[])
{
    (void)vr;
    (void)value;
    if (n == 0) return fmi2OK;
    return fail((instance_t *)comp, "fmi2GetString", "this FMU has no string variables");
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                         const fmi2String value[])
{
    (void)vr;
    (void)value;
    if (n == 0) return fmi2OK;
    return fail((instance_t *)comp, "fmi2SetString", "this FMU has no string variables");
}

/* -- FMU states: a copy of the instance block ----------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *state)
{
    instance_t *c = (instance_t *)comp;
    size_t size;
    if (!allowed(c, "fmi2GetFMUstate", M_ANY) || state == NULL) return fmi2Error;
    size = sizeof(instance_t) + c->part_size;
    if (*state == NULL) *state = c->cb.allocateMemory(1, size);
    if (*state == NULL) return fail(c, "fmi2GetFMUstate", "out of memory");
    memcpy(*state, c, size);
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate state)
{
    instance_t *c = (instance_t *)comp;
    if (!allowed(c, "fmi2SetFMUstate", M_ANY) || state == NULL) return fmi2Error;
    /* the callbacks and the name stay this instance's own */
    memcpy(part_of(c), part_of((instance_t *)state), c->part_size);
    c->time = ((instance_t *)state)->time;
    c->status = ((instance_t *)state)->status;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *state)
{
    instance_t *c = (instance_t *)comp;
    if (c == NULL || state == NULL) return fmi2Error;
    if (*state != NULL) c->cb.freeMemory(*state);
    *state = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate state, size_t *size)
{
    (void)state;
    (void)size;
    return fail((instance_t *)comp, "fmi2SerializedFMUstateSize", "not supported");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size)
{
    (void)state;
    (void)bytes;
    (void)size;
    return fail((instance_t *)comp, "fmi2SerializeFMUstate", "not supported");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state)
{
    (void)bytes;
    (void)size;
    (void)state;
    return fail((instance_t *)comp, "fmi2DeSerializeFMUstate", "not supported");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real du[], fmi2Real dz[])
{
    (void)u, (void)nu, (void)z, (void)nz, (void)du, (void)dz;
    return fail((instance_t *)comp, "fmi2GetDirectionalDerivative", "not supported");
}

/* -- co-simulation ---------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)vr, (void)n, (void)order, (void)value;
    return fail((instance_t *)comp, "fmi2SetRealInputDerivatives", "not supported");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)n, (void)order, (void)value;
    return fail((instance_t *)comp, "fmi2GetRealOutputDerivatives", "not supported");
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean no_prior)
{
    instance_t *c = (instance_t *)comp;
    char msg[MM_FMU_MSG] = "";
    int rc;
    (void)no_prior;
    if (!allowed(c, "fmi2DoStep", M_STEP)) return fmi2Error;
    rc = mm_part_step(part_of(c), t, h, msg);
    if (rc == MM_FMU_ERROR) return fail(c, "fmi2DoStep", msg);
    c->time = t + h;
    if (rc == MM_FMU_DISCARD) {
        logf_(c, fmi2Discard, "fmi2DoStep: %s", msg);
        return fmi2Discard;
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component comp)
{
    return fail((instance_t *)comp, "fmi2CancelStep", "steps are never asynchronous");
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    (void)value;
    return fail((instance_t *)comp, "fmi2GetStatus", "steps are never asynchronous");
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value)
{
    instance_t *c = (instance_t *)comp;
    if (c != NULL && s == fmi2LastSuccessfulTime && value != NULL) {
        *value = c->time;
        return fmi2OK;
    }
    return fail(c, "fmi2GetRealStatus", "only fmi2LastSuccessfulTime");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    return fail((instance_t *)comp, "fmi2GetIntegerStatus", "not supported");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value)
{
    instance_t *c = (instance_t *)comp;
    if (c != NULL && s == fmi2Terminated && value != NULL) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fail(c, "fmi2GetBooleanStatus", "only fmi2Terminated");
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    return fail((instance_t *)comp, "fmi2GetStringStatus", "not supported");
}
