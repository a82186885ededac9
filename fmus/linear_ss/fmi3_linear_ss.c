/*
 * FMI 3.0 Co-Simulation and Model Exchange interface of the linear state-space FMU
 * (model: linear_ss_core.h). Array variables (row-major):
 *   time (independent); parameters A (n x n), B (n x p), C (q x n), D (q x p), x0 (n)
 *   input u (p); output y (q); locals x (n, the continuous states) and der(x) (n).
 * Value references come from the generated linear_ss_config.h (LSS3_VR_*).
 *
 * Structural build (LSS_STRUCTURAL, `cosim fmu build --fmi 3 --arrays`): the dimensions are the UInt64
 * structural parameters n (states), m (inputs), r (outputs), as in the Modelica Association's StateSpace
 * reference FMU, set in Configuration Mode (each between 1 and LSS_CAP; changing one resets A, B, C, D, x0
 * to their defaults for the new sizes). Both builds accept the state x in Event Mode after initialisation
 * (Co-Simulation with eventModeUsed, or Model Exchange), for importers that set x0 there.
 */
#include <stdarg.h>
#include <stdio.h>

#include "fmi3Functions.h"
#include "linear_ss_core.h"

enum { M_INSTANTIATED = 1, M_CONFIG, M_INIT, M_STEP, M_EVENT, M_CONT, M_TERMINATED, M_ERROR };
enum { K_NONE = 0, K_TIME, K_A, K_B, K_C, K_D, K_X0, K_U, K_Y, K_X, K_DX, K_SN, K_SM, K_SR };

typedef struct {
    lss_data d;
    lss_work w;
    int is_cs, is_me;
    int eventModeUsed;
    int mode;
    int loggingOn;
    char name[256];
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Inst;

static void logf_(Inst *c, fmi3Status st, const char *cat, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!c || !c->log) return;
    if (st == fmi3OK && !c->loggingOn) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    c->log(c->env, st, cat, buf);
}

static fmi3Status fail(Inst *c, const char *fn, const char *msg) {
    logf_(c, fmi3Error, "logStatusError", "%s: %s", fn, msg);
    return fmi3Error;
}

/* kind and element count of an (array) variable */
static int vr_kind(const lss_data *d, fmi3ValueReference vr, size_t *count) {
    (void)d; /* the dimensions DN, DP, DQ of a structural build */
    switch (vr) {
#ifdef LSS_STRUCTURAL
    case LSS3_VR_SN: *count = 1; return K_SN;
    case LSS3_VR_SM: *count = 1; return K_SM;
    case LSS3_VR_SR: *count = 1; return K_SR;
#endif
    case LSS3_VR_TIME: *count = 1; return K_TIME;
    case LSS3_VR_A: *count = DN * DN; return K_A;
    case LSS3_VR_B: *count = DN * DP; return K_B;
    case LSS3_VR_C: *count = DQ * DN; return K_C;
    case LSS3_VR_D: *count = DQ * DP; return K_D;
    case LSS3_VR_X0: *count = DN; return K_X0;
    case LSS3_VR_U: *count = DP; return K_U;
    case LSS3_VR_Y: *count = DQ; return K_Y;
    case LSS3_VR_X: *count = DN; return K_X;
    case LSS3_VR_DX: *count = DN; return K_DX;
    default: *count = 0; return K_NONE;
    }
}

#ifdef LSS_STRUCTURAL
#define NSTATES(c) ((c)->d.n)
#else
#define NSTATES(c) LSS_N
#endif

#define CHECK_C(fn) Inst *c = (Inst *)instance; if (!c) return fmi3Error; (void)c
#define IN_MODES(fn, cond) if (!(cond)) return fail(c, fn, "illegal call sequence (wrong mode)")
#define NO_VARS(fn, T)                                                                                    \
    fmi3Status fn(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[], size_t nValues) { \
        CHECK_C(#fn); (void)vr; (void)values; (void)nValues;                                              \
        return nvr == 0 ? fmi3OK : fail(c, #fn, "the model has no variables of this type");              \
    }
#define NOT_SUPPORTED(fn) return fail(c, fn, "not supported by this FMU")

static Inst *new_inst(fmi3String name, fmi3String token, fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                      fmi3LogMessageCallback log) {
    Inst *c;
    if (!token || strcmp(token, LSS_TOKEN) != 0) {
        if (log) log(env, fmi3Error, "logStatusError", "fmi3Instantiate: wrong instantiationToken (binary built for another modelDescription)");
        return NULL;
    }
    c = (Inst *)calloc(1, sizeof(Inst));
    if (!c) return NULL;
    c->env = env;
    c->log = log;
    c->loggingOn = loggingOn ? 1 : 0;
    snprintf(c->name, sizeof(c->name), "%s", name ? name : "linear_ss");
#ifdef LSS_STRUCTURAL
    c->d.n = LSS_N; c->d.p = LSS_P; c->d.q = LSS_Q;
#endif
    lss_defaults(&c->d);
    c->mode = M_INSTANTIATED;
    return c;
}

/* ---- common ---------------------------------------------------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t n, const fmi3String cats[]) {
    CHECK_C("fmi3SetDebugLogging"); (void)n; (void)cats;
    c->loggingOn = loggingOn ? 1 : 0;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    Inst *c = new_inst(name, token, loggingOn, env, log);
    (void)resourcePath; (void)visible;
    if (c) c->is_me = 1;
    return c;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference req[],
                                         size_t nReq, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback iu) {
    Inst *c = new_inst(name, token, loggingOn, env, log);
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed; (void)req; (void)nReq; (void)iu;
    if (c) { c->is_cs = 1; c->eventModeUsed = eventModeUsed ? 1 : 0; }
    return c;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback cu, fmi3LockPreemptionCallback lp,
                                               fmi3UnlockPreemptionCallback up) {
    (void)name; (void)token; (void)resourcePath; (void)visible; (void)loggingOn; (void)cu; (void)lp; (void)up;
    if (log) log(env, fmi3Error, "logStatusError", "fmi3InstantiateScheduledExecution: not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean tolDef, fmi3Float64 tol,
                                       fmi3Float64 startTime, fmi3Boolean stopDef, fmi3Float64 stopTime) {
    CHECK_C("fmi3EnterInitializationMode"); (void)tolDef; (void)tol; (void)stopDef; (void)stopTime;
    IN_MODES("fmi3EnterInitializationMode", c->mode == M_INSTANTIATED);
    c->d.time = startTime;
    memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
    c->mode = M_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CHECK_C("fmi3ExitInitializationMode");
    IN_MODES("fmi3ExitInitializationMode", c->mode == M_INIT);
    memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
    c->d.cache_valid = 0;
    c->mode = (c->is_cs && !c->eventModeUsed) ? M_STEP : M_EVENT;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    CHECK_C("fmi3EnterEventMode");
    IN_MODES("fmi3EnterEventMode", c->mode == M_CONT || c->mode == M_STEP || c->mode == M_EVENT);
    c->mode = M_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    CHECK_C("fmi3Terminate");
    c->mode = M_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    CHECK_C("fmi3Reset");
#ifdef LSS_STRUCTURAL
    c->d.n = LSS_N; c->d.p = LSS_P; c->d.q = LSS_Q;
#endif
    lss_defaults(&c->d);
    c->mode = M_INSTANTIATED;
    return fmi3OK;
}

/* ---- Float64 getters and setters (arrays, row-major) ------------------------------------------------ */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    size_t i, n, k = 0;
    const double *src;
    CHECK_C("fmi3GetFloat64");
    if (nvr > 0 && (!vr || !values)) return fail(c, "fmi3GetFloat64", "NULL argument");
    if (c->mode <= M_INIT) memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
    for (i = 0; i < nvr; i++) {
        int kind = vr_kind(&c->d, vr[i], &n);
        switch (kind) {
        case K_TIME: src = &c->d.time; break;
        case K_A: src = c->d.A; break;
        case K_B: src = c->d.B; break;
        case K_C: src = c->d.C; break;
        case K_D: src = c->d.D; break;
        case K_X0: src = c->d.x0; break;
        case K_U: src = c->d.u; break;
        case K_X: src = c->d.x; break;
        case K_Y: lss_outputs(&c->d, c->w.y); src = c->w.y; break;
        case K_DX: lss_derivatives(&c->d, c->w.dx); src = c->w.dx; break;
        default: return fail(c, "fmi3GetFloat64", "unknown value reference");
        }
        if (k + n > nValues) return fail(c, "fmi3GetFloat64", "nValues too small for the requested variables");
        memcpy(values + k, src, n * sizeof(double));
        k += n;
    }
    if (k != nValues) return fail(c, "fmi3GetFloat64", "nValues does not match the sizes of the variables");
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    size_t i, n, k = 0;
    double *dst;
    CHECK_C("fmi3SetFloat64");
    if (nvr > 0 && (!vr || !values)) return fail(c, "fmi3SetFloat64", "NULL argument");
    for (i = 0; i < nvr; i++) {
        int kind = vr_kind(&c->d, vr[i], &n);
        if (kind >= K_A && kind <= K_X0) {
            if (c->mode != M_INSTANTIATED && c->mode != M_INIT)
                return fail(c, "fmi3SetFloat64", "the parameters A, B, C, D, x0 are fixed: set them before or during initialisation");
            if (kind == K_A || kind == K_B) c->d.cache_valid = 0;
        } else if (kind == K_U) {
            if (c->mode == M_TERMINATED || c->mode == M_ERROR) return fail(c, "fmi3SetFloat64", "illegal call sequence");
        } else if (kind == K_X) {
            if (c->mode != M_EVENT)
                return fail(c, "fmi3SetFloat64", "the state x can be set in Event Mode only (after initialisation)");
        } else if (kind == K_NONE) {
            return fail(c, "fmi3SetFloat64", "unknown value reference");
        } else {
            return fail(c, "fmi3SetFloat64", "variable is not settable (time, outputs, states and derivatives)");
        }
        switch (kind) {
        case K_A: dst = c->d.A; break;
        case K_B: dst = c->d.B; break;
        case K_C: dst = c->d.C; break;
        case K_D: dst = c->d.D; break;
        case K_X0: dst = c->d.x0; break;
        case K_X: dst = c->d.x; break;
        default: dst = c->d.u; break;
        }
        if (k + n > nValues) return fail(c, "fmi3SetFloat64", "nValues too small for the given variables");
        memcpy(dst, values + k, n * sizeof(double));
        k += n;
    }
    if (k != nValues) return fail(c, "fmi3SetFloat64", "nValues does not match the sizes of the variables");
    return fmi3OK;
}

NO_VARS(fmi3GetFloat32, fmi3Float32)
NO_VARS(fmi3GetInt8, fmi3Int8)
NO_VARS(fmi3GetUInt8, fmi3UInt8)
NO_VARS(fmi3GetInt16, fmi3Int16)
NO_VARS(fmi3GetUInt16, fmi3UInt16)
NO_VARS(fmi3GetInt32, fmi3Int32)
NO_VARS(fmi3GetUInt32, fmi3UInt32)
NO_VARS(fmi3GetInt64, fmi3Int64)
#ifdef LSS_STRUCTURAL
static int *dim_of(Inst *c, int kind) {
    return kind == K_SN ? &c->d.n : kind == K_SM ? &c->d.p : kind == K_SR ? &c->d.q : NULL;
}

fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 values[],
                         size_t nValues) {
    size_t i, n;
    CHECK_C("fmi3GetUInt64");
    if (nvr != nValues || (nvr > 0 && (!vr || !values))) return fail(c, "fmi3GetUInt64", "bad arguments");
    for (i = 0; i < nvr; i++) {
        int *dim = dim_of(c, vr_kind(&c->d, vr[i], &n));
        if (!dim) return fail(c, "fmi3GetUInt64", "unknown value reference");
        values[i] = (fmi3UInt64)*dim;
    }
    return fmi3OK;
}

fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 values[],
                         size_t nValues) {
    size_t i, n;
    int changed = 0;
    CHECK_C("fmi3SetUInt64");
    if (nvr != nValues || (nvr > 0 && (!vr || !values))) return fail(c, "fmi3SetUInt64", "bad arguments");
    for (i = 0; i < nvr; i++) {
        int *dim = dim_of(c, vr_kind(&c->d, vr[i], &n));
        if (!dim) return fail(c, "fmi3SetUInt64", "unknown value reference");
        if (c->mode != M_CONFIG)
            return fail(c, "fmi3SetUInt64", "the structural parameters n, m, r can be set in Configuration Mode only");
        if (values[i] < 1 || values[i] > LSS_CAP) {
            logf_(c, fmi3Error, "logStatusError", "fmi3SetUInt64: a dimension must be between 1 and %d, got %llu",
                  LSS_CAP, (unsigned long long)values[i]);
            return fmi3Error;
        }
        if (*dim != (int)values[i]) { *dim = (int)values[i]; changed = 1; }
    }
    if (changed) lss_defaults(&c->d);
    return fmi3OK;
}
#else
NO_VARS(fmi3GetUInt64, fmi3UInt64)
#endif
NO_VARS(fmi3GetBoolean, fmi3Boolean)
NO_VARS(fmi3GetString, fmi3String)
NO_VARS(fmi3SetFloat32, const fmi3Float32)
NO_VARS(fmi3SetInt8, const fmi3Int8)
NO_VARS(fmi3SetUInt8, const fmi3UInt8)
NO_VARS(fmi3SetInt16, const fmi3Int16)
NO_VARS(fmi3SetUInt16, const fmi3UInt16)
NO_VARS(fmi3SetInt32, const fmi3Int32)
NO_VARS(fmi3SetUInt32, const fmi3UInt32)
NO_VARS(fmi3SetInt64, const fmi3Int64)
#ifndef LSS_STRUCTURAL
NO_VARS(fmi3SetUInt64, const fmi3UInt64)
#endif
NO_VARS(fmi3SetBoolean, const fmi3Boolean)
NO_VARS(fmi3SetString, const fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t sizes[],
                         fmi3Binary values[], size_t nValues) {
    CHECK_C("fmi3GetBinary"); (void)vr; (void)sizes; (void)values; (void)nValues;
    return nvr == 0 ? fmi3OK : fail(c, "fmi3GetBinary", "the model has no Binary variables");
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t sizes[],
                         const fmi3Binary values[], size_t nValues) {
    CHECK_C("fmi3SetBinary"); (void)vr; (void)sizes; (void)values; (void)nValues;
    return nvr == 0 ? fmi3OK : fail(c, "fmi3SetBinary", "the model has no Binary variables");
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    CHECK_C("fmi3GetClock"); (void)vr; (void)values;
    return nvr == 0 ? fmi3OK : fail(c, "fmi3GetClock", "the model has no clocks");
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    CHECK_C("fmi3SetClock"); (void)vr; (void)values;
    return nvr == 0 ? fmi3OK : fail(c, "fmi3SetClock", "the model has no clocks");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr, size_t *n) {
    CHECK_C("fmi3GetNumberOfVariableDependencies"); (void)vr; (void)n;
    NOT_SUPPORTED("fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dep, size_t ed[],
                                       fmi3ValueReference ind[], size_t ei[], fmi3DependencyKind dk[], size_t n) {
    CHECK_C("fmi3GetVariableDependencies"); (void)dep; (void)ed; (void)ind; (void)ei; (void)dk; (void)n;
    NOT_SUPPORTED("fmi3GetVariableDependencies");
}

/* ---- FMU state ------------------------------------------------------------------------------------- */

typedef struct { lss_data d; int mode; } Snapshot;
#define LSS_MAGIC 0x4c535333u /* "LSS3" */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state) {
    Snapshot *s;
    CHECK_C("fmi3GetFMUState");
    if (!state) return fail(c, "fmi3GetFMUState", "NULL argument");
    s = (Snapshot *)*state;
    if (!s) { s = (Snapshot *)calloc(1, sizeof(Snapshot)); if (!s) return fail(c, "fmi3GetFMUState", "out of memory"); }
    s->d = c->d;
    s->mode = c->mode;
    *state = s;
    return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) {
    const Snapshot *s = (const Snapshot *)state;
    CHECK_C("fmi3SetFMUState");
    if (!s) return fail(c, "fmi3SetFMUState", "NULL state");
    c->d = s->d;
    c->mode = s->mode;
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state) {
    CHECK_C("fmi3FreeFMUState");
    if (state && *state) { free(*state); *state = NULL; }
    return fmi3OK;
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size) {
    CHECK_C("fmi3SerializedFMUStateSize"); (void)state;
    if (!size) return fail(c, "fmi3SerializedFMUStateSize", "NULL argument");
    *size = sizeof(unsigned) + sizeof(Snapshot);
    return fmi3OK;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state, fmi3Byte buf[], size_t size) {
    unsigned magic = LSS_MAGIC;
    CHECK_C("fmi3SerializeFMUState");
    if (!state || !buf || size < sizeof(unsigned) + sizeof(Snapshot)) return fail(c, "fmi3SerializeFMUState", "bad arguments");
    memcpy(buf, &magic, sizeof(unsigned));
    memcpy(buf + sizeof(unsigned), state, sizeof(Snapshot));
    return fmi3OK;
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte buf[], size_t size, fmi3FMUState *state) {
    unsigned magic;
    Snapshot *s;
    CHECK_C("fmi3DeserializeFMUState");
    if (!buf || !state || size != sizeof(unsigned) + sizeof(Snapshot)) return fail(c, "fmi3DeserializeFMUState", "wrong size");
    memcpy(&magic, buf, sizeof(unsigned));
    if (magic != LSS_MAGIC) return fail(c, "fmi3DeserializeFMUState", "not a linear_ss state");
    s = (Snapshot *)*state;
    if (!s) { s = (Snapshot *)calloc(1, sizeof(Snapshot)); if (!s) return fail(c, "fmi3DeserializeFMUState", "out of memory"); }
    memcpy(s, buf + sizeof(unsigned), sizeof(Snapshot));
    *state = s;
    return fmi3OK;
}

/* ---- directional derivatives: d(der x, y)/d(x, u) = [[A, B], [C, D]] ------------------------------- */

static char kind_char(int k) {
    switch (k) { case K_DX: return 'd'; case K_Y: return 'y'; case K_X: return 'x'; case K_U: return 'u'; default: return 0; }
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nU,
                                        const fmi3ValueReference knowns[], size_t nK, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sens[], size_t nSens) {
    size_t i, j, a, b, nu, nk, ks, ku = 0;
    CHECK_C("fmi3GetDirectionalDerivative");
    for (i = 0; i < nU; i++) {
        char cu = kind_char(vr_kind(&c->d, unknowns[i], &nu));
        if (!cu) return fail(c, "fmi3GetDirectionalDerivative", "unknown must be der(x), y or x");
        for (a = 0; a < nu; a++) {
            double s = 0.0;
            ks = 0;
            for (j = 0; j < nK; j++) {
                char ck = kind_char(vr_kind(&c->d, knowns[j], &nk));
                if (ck != 'x' && ck != 'u') return fail(c, "fmi3GetDirectionalDerivative", "known must be x or u");
                for (b = 0; b < nk; b++) {
                    if (ks >= nSeed) return fail(c, "fmi3GetDirectionalDerivative", "nSeed too small");
                    s += lss_partial(&c->d, cu, (int)a, ck, (int)b) * seed[ks++];
                }
            }
            if (ks != nSeed) return fail(c, "fmi3GetDirectionalDerivative", "nSeed does not match the knowns");
            if (ku >= nSens) return fail(c, "fmi3GetDirectionalDerivative", "nSensitivity too small");
            sens[ku++] = s;
        }
    }
    if (ku != nSens) return fail(c, "fmi3GetDirectionalDerivative", "nSensitivity does not match the unknowns");
    return fmi3OK;
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nU,
                                    const fmi3ValueReference k[], size_t nK, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sens[], size_t nSens) {
    CHECK_C("fmi3GetAdjointDerivative"); (void)u; (void)nU; (void)k; (void)nK; (void)seed; (void)nSeed; (void)sens; (void)nSens;
    NOT_SUPPORTED("fmi3GetAdjointDerivative");
}

/* ---- configuration mode and clocks (not used by this model) ----------------------------------------- */

#ifdef LSS_STRUCTURAL
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    CHECK_C("fmi3EnterConfigurationMode");
    IN_MODES("fmi3EnterConfigurationMode", c->mode == M_INSTANTIATED);
    c->mode = M_CONFIG;
    return fmi3OK;
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    CHECK_C("fmi3ExitConfigurationMode");
    IN_MODES("fmi3ExitConfigurationMode", c->mode == M_CONFIG);
    c->mode = M_INSTANTIATED;
    return fmi3OK;
}
#else
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { CHECK_C("x"); NOT_SUPPORTED("fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { CHECK_C("x"); NOT_SUPPORTED("fmi3ExitConfigurationMode"); }
#endif
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 iv[],
                                  fmi3IntervalQualifier q[]) {
    CHECK_C("x"); (void)vr; (void)n; (void)iv; (void)q; NOT_SUPPORTED("fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3UInt64 ct[],
                                   fmi3UInt64 res[], fmi3IntervalQualifier q[]) {
    CHECK_C("x"); (void)vr; (void)n; (void)ct; (void)res; (void)q; NOT_SUPPORTED("fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]) {
    CHECK_C("x"); (void)vr; (void)n; (void)s; NOT_SUPPORTED("fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3UInt64 ct[],
                                fmi3UInt64 res[]) {
    CHECK_C("x"); (void)vr; (void)n; (void)ct; (void)res; NOT_SUPPORTED("fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 iv[]) {
    CHECK_C("x"); (void)vr; (void)n; (void)iv; NOT_SUPPORTED("fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                                   const fmi3UInt64 ct[], const fmi3UInt64 res[]) {
    CHECK_C("x"); (void)vr; (void)n; (void)ct; (void)res; NOT_SUPPORTED("fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[]) {
    CHECK_C("x"); (void)vr; (void)n; (void)s; NOT_SUPPORTED("fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 ct[],
                                const fmi3UInt64 res[]) {
    CHECK_C("x"); (void)vr; (void)n; (void)ct; (void)res; NOT_SUPPORTED("fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { CHECK_C("x"); return fmi3OK; }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *needUpdate, fmi3Boolean *terminate,
                                    fmi3Boolean *nominalsChanged, fmi3Boolean *valuesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    CHECK_C("fmi3UpdateDiscreteStates");
    IN_MODES("fmi3UpdateDiscreteStates", c->mode == M_EVENT);
    if (needUpdate) *needUpdate = fmi3False;
    if (terminate) *terminate = fmi3False;
    if (nominalsChanged) *nominalsChanged = fmi3False;
    if (valuesChanged) *valuesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return fmi3OK;
}

/* ---- Model Exchange -------------------------------------------------------------------------------- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    CHECK_C("fmi3EnterContinuousTimeMode");
    IN_MODES("fmi3EnterContinuousTimeMode", c->is_me && (c->mode == M_EVENT || c->mode == M_CONT));
    c->mode = M_CONT;
    return fmi3OK;
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSet, fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    CHECK_C("fmi3CompletedIntegratorStep"); (void)noSet;
    if (enterEventMode) *enterEventMode = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    CHECK_C("fmi3SetTime");
    c->d.time = time;
    return fmi3OK;
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    CHECK_C("fmi3SetContinuousStates");
    if (nx != (size_t)NSTATES(c) || !x) return fail(c, "fmi3SetContinuousStates", "wrong number of states");
    memcpy(c->d.x, x, nx * sizeof(double));
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 dx[], size_t nx) {
    CHECK_C("fmi3GetContinuousStateDerivatives");
    if (nx != (size_t)NSTATES(c) || !dx) return fail(c, "fmi3GetContinuousStateDerivatives", "wrong number of states");
    if (c->mode <= M_INIT) memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
    lss_derivatives(&c->d, dx);
    return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 z[], size_t nz) {
    CHECK_C("fmi3GetEventIndicators"); (void)z;
    return nz == 0 ? fmi3OK : fail(c, "fmi3GetEventIndicators", "the model has no event indicators");
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    CHECK_C("fmi3GetContinuousStates");
    if (nx != (size_t)NSTATES(c) || !x) return fail(c, "fmi3GetContinuousStates", "wrong number of states");
    memcpy(x, c->mode <= M_INIT ? c->d.x0 : c->d.x, nx * sizeof(double));
    return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 xn[], size_t nx) {
    size_t i;
    CHECK_C("fmi3GetNominalsOfContinuousStates");
    if (nx != (size_t)NSTATES(c) || !xn) return fail(c, "fmi3GetNominalsOfContinuousStates", "wrong number of states");
    for (i = 0; i < nx; i++) xn[i] = 1.0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    CHECK_C("fmi3GetNumberOfEventIndicators");
    if (n) *n = 0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    CHECK_C("fmi3GetNumberOfContinuousStates");
    if (n) *n = (size_t)NSTATES(c);
    return fmi3OK;
}

/* ---- Co-Simulation --------------------------------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    CHECK_C("fmi3EnterStepMode");
    IN_MODES("fmi3EnterStepMode", c->is_cs && (c->mode == M_EVENT || c->mode == M_STEP));
    c->mode = M_STEP;
    return fmi3OK;
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 order[], fmi3Float64 values[], size_t nValues) {
    CHECK_C("fmi3GetOutputDerivatives"); (void)vr; (void)nvr; (void)order; (void)values; (void)nValues;
    NOT_SUPPORTED("fmi3GetOutputDerivatives");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    CHECK_C("fmi3DoStep"); (void)noSetPrior;
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (c->mode != M_STEP) return fail(c, "fmi3DoStep", "illegal call sequence (initialise first)");
    if (!(h >= 0.0) || !isfinite(t)) return fail(c, "fmi3DoStep", "communication step size must be finite and >= 0");
    if (lss_step(&c->d, &c->w, h) != 0) {
        c->mode = M_ERROR;
        return fail(c, "fmi3DoStep", "matrix exponential failed (non-finite A, B or step size)");
    }
    c->d.time = t + h;
    if (lastSuccessfulTime) *lastSuccessfulTime = c->d.time;
    return fmi3OK;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clock, fmi3Float64 t) {
    CHECK_C("fmi3ActivateModelPartition"); (void)clock; (void)t;
    NOT_SUPPORTED("fmi3ActivateModelPartition");
}
