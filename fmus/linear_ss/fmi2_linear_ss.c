/*
 * FMI 2.0 Co-Simulation and Model Exchange interface of the linear state-space FMU
 * (model: linear_ss_core.h). Scalar variables, flattened row-major:
 *   parameters A[i,j], B[i,j], C[i,j], D[i,j], x0[i]   (fixed, settable before/in initialisation)
 *   inputs u[i]; outputs y[i]; locals x[i] (the continuous states) and der(x[i]).
 * Value references come from the generated linear_ss_config.h.
 */
#include <stdarg.h>
#include <stdio.h>

#include "fmi2Functions.h"
#include "linear_ss_core.h"

enum { M_INSTANTIATED = 1, M_INIT, M_STEP, M_EVENT, M_CONT, M_TERMINATED, M_ERROR };
enum { K_NONE = 0, K_A, K_B, K_C, K_D, K_X0, K_U, K_Y, K_X, K_DX };

typedef struct {
    lss_data d;
    lss_work w;
    fmi2Type type;
    int mode;
    int loggingOn;
    char name[256];
    const fmi2CallbackFunctions *cb;
} Inst;

static void logf_(Inst *c, fmi2Status st, const char *cat, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!c || !c->cb || !c->cb->logger) return;
    if (st == fmi2OK && !c->loggingOn) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    c->cb->logger(c->cb->componentEnvironment, c->name, st, cat, buf);
}

static fmi2Status fail(Inst *c, const char *fn, const char *msg) {
    logf_(c, fmi2Error, "logStatusError", "%s: %s", fn, msg);
    return fmi2Error;
}

static int vr_kind(fmi2ValueReference vr, int *idx) {
    if (vr >= LSS_VR_A && vr < LSS_VR_B) { *idx = (int)(vr - LSS_VR_A); return K_A; }
    if (vr >= LSS_VR_B && vr < LSS_VR_C) { *idx = (int)(vr - LSS_VR_B); return K_B; }
    if (vr >= LSS_VR_C && vr < LSS_VR_D) { *idx = (int)(vr - LSS_VR_C); return K_C; }
    if (vr >= LSS_VR_D && vr < LSS_VR_X0) { *idx = (int)(vr - LSS_VR_D); return K_D; }
    if (vr >= LSS_VR_X0 && vr < LSS_VR_U) { *idx = (int)(vr - LSS_VR_X0); return K_X0; }
    if (vr >= LSS_VR_U && vr < LSS_VR_Y) { *idx = (int)(vr - LSS_VR_U); return K_U; }
    if (vr >= LSS_VR_Y && vr < LSS_VR_X) { *idx = (int)(vr - LSS_VR_Y); return K_Y; }
    if (vr >= LSS_VR_X && vr < LSS_VR_DX) { *idx = (int)(vr - LSS_VR_X); return K_X; }
    if (vr >= LSS_VR_DX && vr < LSS_VR_END) { *idx = (int)(vr - LSS_VR_DX); return K_DX; }
    *idx = -1;
    return K_NONE;
}

#define CHECK_C(fn) Inst *c = (Inst *)comp; if (!c) return fmi2Error; (void)c
#define IN_MODES(fn, cond) if (!(cond)) return fail(c, fn, "illegal call sequence (wrong mode)")

/* ---- common functions ---------------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t n, const fmi2String cats[]) {
    CHECK_C("fmi2SetDebugLogging");
    (void)n; (void)cats;
    c->loggingOn = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                              fmi2String resourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Inst *c;
    (void)resourceLocation; (void)visible;
    if (!functions || !functions->logger) return NULL;
    if (!guid || strcmp(guid, LSS_TOKEN) != 0) {
        functions->logger(functions->componentEnvironment, instanceName ? instanceName : "?", fmi2Error,
                          "logStatusError", "fmi2Instantiate: wrong GUID (this binary was built for another modelDescription)");
        return NULL;
    }
    c = (Inst *)calloc(1, sizeof(Inst));
    if (!c) return NULL;
    c->cb = functions;
    c->type = fmuType;
    c->loggingOn = loggingOn ? 1 : 0;
    snprintf(c->name, sizeof(c->name), "%s", instanceName ? instanceName : "linear_ss");
    lss_defaults(&c->d);
    c->mode = M_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component comp) { free(comp); }

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean tolDef, fmi2Real tol, fmi2Real startTime,
                               fmi2Boolean stopDef, fmi2Real stopTime) {
    CHECK_C("fmi2SetupExperiment");
    (void)tolDef; (void)tol; (void)stopDef; (void)stopTime;
    IN_MODES("fmi2SetupExperiment", c->mode == M_INSTANTIATED);
    c->d.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    CHECK_C("fmi2EnterInitializationMode");
    IN_MODES("fmi2EnterInitializationMode", c->mode == M_INSTANTIATED);
    memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
    c->mode = M_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    CHECK_C("fmi2ExitInitializationMode");
    IN_MODES("fmi2ExitInitializationMode", c->mode == M_INIT);
    memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
    c->d.cache_valid = 0;
    c->mode = c->type == fmi2CoSimulation ? M_STEP : M_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    CHECK_C("fmi2Terminate");
    c->mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    CHECK_C("fmi2Reset");
    lss_defaults(&c->d);
    c->mode = M_INSTANTIATED;
    return fmi2OK;
}

/* ---- getters and setters --------------------------------------------------------------------------- */

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    int have_y = 0, have_dx = 0, idx;
    CHECK_C("fmi2GetReal");
    if (nvr > 0 && (!vr || !value)) return fail(c, "fmi2GetReal", "NULL argument");
    for (i = 0; i < nvr; i++) {
        switch (vr_kind(vr[i], &idx)) {
        case K_A: value[i] = c->d.A[idx]; break;
        case K_B: value[i] = c->d.B[idx]; break;
        case K_C: value[i] = c->d.C[idx]; break;
        case K_D: value[i] = c->d.D[idx]; break;
        case K_X0: value[i] = c->d.x0[idx]; break;
        case K_U: value[i] = c->d.u[idx]; break;
        case K_X: value[i] = c->mode <= M_INIT ? c->d.x0[idx] : c->d.x[idx]; break;
        case K_Y:
            if (!have_y) {
                if (c->mode <= M_INIT) memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
                lss_outputs(&c->d, c->w.y);
                have_y = 1;
            }
            value[i] = c->w.y[idx];
            break;
        case K_DX:
            if (!have_dx) {
                if (c->mode <= M_INIT) memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
                lss_derivatives(&c->d, c->w.dx);
                have_dx = 1;
            }
            value[i] = c->w.dx[idx];
            break;
        default: return fail(c, "fmi2GetReal", "unknown value reference");
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    int idx, k;
    CHECK_C("fmi2SetReal");
    if (nvr > 0 && (!vr || !value)) return fail(c, "fmi2SetReal", "NULL argument");
    for (i = 0; i < nvr; i++) {
        k = vr_kind(vr[i], &idx);
        if (k >= K_A && k <= K_X0) {
            if (c->mode != M_INSTANTIATED && c->mode != M_INIT)
                return fail(c, "fmi2SetReal", "the parameters A, B, C, D, x0 are fixed: set them before or during initialisation");
            switch (k) {
            case K_A: c->d.A[idx] = value[i]; c->d.cache_valid = 0; break;
            case K_B: c->d.B[idx] = value[i]; c->d.cache_valid = 0; break;
            case K_C: c->d.C[idx] = value[i]; break;
            case K_D: c->d.D[idx] = value[i]; break;
            default: c->d.x0[idx] = value[i]; break;
            }
        } else if (k == K_U) {
            if (c->mode == M_TERMINATED || c->mode == M_ERROR) return fail(c, "fmi2SetReal", "illegal call sequence");
            c->d.u[idx] = value[i];
        } else if (k == K_NONE) {
            return fail(c, "fmi2SetReal", "unknown value reference");
        } else {
            return fail(c, "fmi2SetReal", "variable is not settable (outputs, states and derivatives are calculated)");
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    CHECK_C("fmi2GetInteger"); (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail(c, "fmi2GetInteger", "the model has no Integer variables");
}
fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    CHECK_C("fmi2GetBoolean"); (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail(c, "fmi2GetBoolean", "the model has no Boolean variables");
}
fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    CHECK_C("fmi2GetString"); (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail(c, "fmi2GetString", "the model has no String variables");
}
fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    CHECK_C("fmi2SetInteger"); (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail(c, "fmi2SetInteger", "the model has no Integer variables");
}
fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    CHECK_C("fmi2SetBoolean"); (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail(c, "fmi2SetBoolean", "the model has no Boolean variables");
}
fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    CHECK_C("fmi2SetString"); (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail(c, "fmi2SetString", "the model has no String variables");
}

/* ---- FMU state ------------------------------------------------------------------------------------- */

typedef struct { lss_data d; int mode; } Snapshot;
#define LSS_MAGIC 0x4c535332u /* "LSS2" */

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    Snapshot *s;
    CHECK_C("fmi2GetFMUstate");
    if (!state) return fail(c, "fmi2GetFMUstate", "NULL argument");
    s = (Snapshot *)*state;
    if (!s) { s = (Snapshot *)calloc(1, sizeof(Snapshot)); if (!s) return fail(c, "fmi2GetFMUstate", "out of memory"); }
    s->d = c->d;
    s->mode = c->mode;
    *state = s;
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate state) {
    const Snapshot *s = (const Snapshot *)state;
    CHECK_C("fmi2SetFMUstate");
    if (!s) return fail(c, "fmi2SetFMUstate", "NULL state");
    c->d = s->d;
    c->mode = s->mode;
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    CHECK_C("fmi2FreeFMUstate");
    if (state && *state) { free(*state); *state = NULL; }
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate state, size_t *size) {
    CHECK_C("fmi2SerializedFMUstateSize"); (void)state;
    if (!size) return fail(c, "fmi2SerializedFMUstateSize", "NULL argument");
    *size = sizeof(unsigned) + sizeof(Snapshot);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate state, fmi2Byte buf[], size_t size) {
    unsigned magic = LSS_MAGIC;
    CHECK_C("fmi2SerializeFMUstate");
    if (!state || !buf || size < sizeof(unsigned) + sizeof(Snapshot)) return fail(c, "fmi2SerializeFMUstate", "bad arguments");
    memcpy(buf, &magic, sizeof(unsigned));
    memcpy(buf + sizeof(unsigned), state, sizeof(Snapshot));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte buf[], size_t size, fmi2FMUstate *state) {
    unsigned magic;
    Snapshot *s;
    CHECK_C("fmi2DeSerializeFMUstate");
    if (!buf || !state || size != sizeof(unsigned) + sizeof(Snapshot)) return fail(c, "fmi2DeSerializeFMUstate", "wrong size");
    memcpy(&magic, buf, sizeof(unsigned));
    if (magic != LSS_MAGIC) return fail(c, "fmi2DeSerializeFMUstate", "not a linear_ss state");
    s = (Snapshot *)*state;
    if (!s) { s = (Snapshot *)calloc(1, sizeof(Snapshot)); if (!s) return fail(c, "fmi2DeSerializeFMUstate", "out of memory"); }
    memcpy(s, buf + sizeof(unsigned), sizeof(Snapshot));
    *state = s;
    return fmi2OK;
}

/* ---- directional derivatives (ME and CS): d(der x, y)/d(x, u) = [[A, B], [C, D]] ----------------- */

static char kind_char(int k) {
    switch (k) { case K_DX: return 'd'; case K_Y: return 'y'; case K_X: return 'x'; case K_U: return 'u'; default: return 0; }
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown[], size_t nU,
                                        const fmi2ValueReference vKnown[], size_t nK, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    size_t i, j;
    CHECK_C("fmi2GetDirectionalDerivative");
    for (i = 0; i < nU; i++) {
        int iu, ku = vr_kind(vUnknown[i], &iu);
        char cu = kind_char(ku);
        double s = 0.0;
        if (!cu) return fail(c, "fmi2GetDirectionalDerivative", "unknown must be a derivative, output or state");
        for (j = 0; j < nK; j++) {
            int ik, kk = vr_kind(vKnown[j], &ik);
            char ck = kind_char(kk);
            if (ck != 'x' && ck != 'u') return fail(c, "fmi2GetDirectionalDerivative", "known must be a state or an input");
            s += lss_partial(&c->d, cu, iu, ck, ik) * dvKnown[j];
        }
        dvUnknown[i] = s;
    }
    return fmi2OK;
}

/* ---- Model Exchange -------------------------------------------------------------------------------- */

fmi2Status fmi2EnterEventMode(fmi2Component comp) {
    CHECK_C("fmi2EnterEventMode");
    IN_MODES("fmi2EnterEventMode", c->mode == M_CONT || c->mode == M_EVENT);
    c->mode = M_EVENT;
    return fmi2OK;
}
fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *ev) {
    CHECK_C("fmi2NewDiscreteStates");
    IN_MODES("fmi2NewDiscreteStates", c->mode == M_EVENT);
    if (!ev) return fail(c, "fmi2NewDiscreteStates", "NULL argument");
    ev->newDiscreteStatesNeeded = fmi2False;
    ev->terminateSimulation = fmi2False;
    ev->nominalsOfContinuousStatesChanged = fmi2False;
    ev->valuesOfContinuousStatesChanged = fmi2False;
    ev->nextEventTimeDefined = fmi2False;
    ev->nextEventTime = 0.0;
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp) {
    CHECK_C("fmi2EnterContinuousTimeMode");
    IN_MODES("fmi2EnterContinuousTimeMode", c->mode == M_EVENT || c->mode == M_CONT);
    c->mode = M_CONT;
    return fmi2OK;
}
fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSet, fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    CHECK_C("fmi2CompletedIntegratorStep"); (void)noSet;
    if (enterEventMode) *enterEventMode = fmi2False;
    if (terminateSimulation) *terminateSimulation = fmi2False;
    return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time) {
    CHECK_C("fmi2SetTime");
    c->d.time = time;
    return fmi2OK;
}
fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx) {
    CHECK_C("fmi2SetContinuousStates");
    if (nx != LSS_N || !x) return fail(c, "fmi2SetContinuousStates", "wrong number of states");
    memcpy(c->d.x, x, sizeof(c->d.x));
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real dx[], size_t nx) {
    CHECK_C("fmi2GetDerivatives");
    if (nx != LSS_N || !dx) return fail(c, "fmi2GetDerivatives", "wrong number of states");
    if (c->mode <= M_INIT) memcpy(c->d.x, c->d.x0, sizeof(c->d.x));
    lss_derivatives(&c->d, dx);
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real z[], size_t nz) {
    CHECK_C("fmi2GetEventIndicators"); (void)z;
    return nz == 0 ? fmi2OK : fail(c, "fmi2GetEventIndicators", "the model has no event indicators");
}
fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx) {
    CHECK_C("fmi2GetContinuousStates");
    if (nx != LSS_N || !x) return fail(c, "fmi2GetContinuousStates", "wrong number of states");
    memcpy(x, c->mode <= M_INIT ? c->d.x0 : c->d.x, sizeof(c->d.x));
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real xn[], size_t nx) {
    size_t i;
    CHECK_C("fmi2GetNominalsOfContinuousStates");
    if (nx != LSS_N || !xn) return fail(c, "fmi2GetNominalsOfContinuousStates", "wrong number of states");
    for (i = 0; i < nx; i++) xn[i] = 1.0;
    return fmi2OK;
}

/* ---- Co-Simulation --------------------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    CHECK_C("fmi2SetRealInputDerivatives"); (void)vr; (void)nvr; (void)order; (void)value;
    return fail(c, "fmi2SetRealInputDerivatives", "not supported (canInterpolateInputs = false)");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    CHECK_C("fmi2GetRealOutputDerivatives"); (void)vr; (void)nvr; (void)order; (void)value;
    return fail(c, "fmi2GetRealOutputDerivatives", "not supported (maxOutputDerivativeOrder = 0)");
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    CHECK_C("fmi2DoStep"); (void)noSetPrior;
    if (c->mode != M_STEP) return fail(c, "fmi2DoStep", "illegal call sequence (initialise first)");
    if (!(h >= 0.0) || !isfinite(t)) return fail(c, "fmi2DoStep", "communication step size must be finite and >= 0");
    if (lss_step(&c->d, &c->w, h) != 0) {
        c->mode = M_ERROR;
        return fail(c, "fmi2DoStep", "matrix exponential failed (non-finite A, B or step size)");
    }
    c->d.time = t + h;
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component comp) {
    CHECK_C("fmi2CancelStep");
    return fail(c, "fmi2CancelStep", "doStep is synchronous");
}
fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value) {
    CHECK_C("fmi2GetStatus"); (void)s;
    if (value) *value = fmi2OK;
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value) {
    CHECK_C("fmi2GetRealStatus");
    if (s == fmi2LastSuccessfulTime && value) { *value = c->d.time; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value) {
    CHECK_C("fmi2GetIntegerStatus"); (void)s; (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK_C("fmi2GetBooleanStatus");
    if (s == fmi2Terminated && value) { *value = fmi2False; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value) {
    CHECK_C("fmi2GetStringStatus"); (void)s; (void)value;
    return fmi2Discard;
}
