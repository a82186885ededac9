/* Test FMU (FMI 2.0 Model Exchange): a mass-spring-damper with the two quirks of some vendor exports that
 * make a linearisation wrong:
 *   x1' = x2,  x2' = -k x1 - c x2 + u,  y = x1          (k = 1e4 N/m, c = 10 N s/m, unit mass)
 * - stale = 1: y is recomputed only when states/inputs changed since the last evaluation, and
 *   fmi2GetDerivatives counts as that evaluation without updating y: y read after the derivatives is stale;
 * - partial = 1: fmi2GetDirectionalDerivative covers the state derivatives only (0 for the output y).
 * Value references: 0 x1, 1 x2, 2 der(x1), 3 der(x2), 4 u, 5 y, 6 k, 7 c, 8 stale, 9 partial.
 * Built by tests/fmu/test_fmu_linearize_quirks.py with the system C compiler against FMPy's FMI headers. */
#include <stdlib.h>
#include "fmi2Functions.h"

typedef struct { double x[2], u, y, k, c, stale, partial; int dirty; } Inst;

static void outputs(Inst *i) { i->y = i->x[0]; i->dirty = 0; }

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }
FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean l, size_t n, const fmi2String s[]) {
    (void)c; (void)l; (void)n; (void)s; return fmi2OK;
}
FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                                          const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    Inst *i = calloc(1, sizeof(Inst));
    (void)name; (void)type; (void)guid; (void)res; (void)cb; (void)vis; (void)log;
    if (i) { i->k = 1e4; i->c = 10.0; i->stale = 1.0; i->partial = 1.0; i->dirty = 1; }
    return i;
}
FMI2_Export void fmi2FreeInstance(fmi2Component c) { free(c); }
FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t, fmi2Boolean d,
                                           fmi2Real e) { (void)c; (void)a; (void)b; (void)t; (void)d; (void)e; return fmi2OK; }
FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) { outputs((Inst *)c); return fmi2OK; }
FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
FMI2_Export fmi2Status fmi2Reset(fmi2Component c) { Inst *i = c; i->x[0] = i->x[1] = i->u = 0; i->dirty = 1; return fmi2OK; }

static void derivatives(Inst *i, double *dx) {
    dx[0] = i->x[1];
    dx[1] = -i->k * i->x[0] - i->c * i->x[1] + i->u;
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    size_t j; Inst *i = c; double dx[2];
    derivatives(i, dx);
    for (j = 0; j < n; j++) {
        switch (vr[j]) {
        case 0: v[j] = i->x[0]; break;
        case 1: v[j] = i->x[1]; break;
        case 2: v[j] = dx[0]; break;
        case 3: v[j] = dx[1]; break;
        case 4: v[j] = i->u; break;
        case 5: if (i->dirty) outputs(i); v[j] = i->y; break;
        case 6: v[j] = i->k; break;
        case 7: v[j] = i->c; break;
        case 8: v[j] = i->stale; break;
        case 9: v[j] = i->partial; break;
        default: return fmi2Error;
        }
    }
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    size_t j; Inst *i = c;
    for (j = 0; j < n; j++) {
        switch (vr[j]) {
        case 0: i->x[0] = v[j]; i->dirty = 1; break;  /* start values (initial = exact) */
        case 1: i->x[1] = v[j]; i->dirty = 1; break;
        case 4: i->u = v[j]; i->dirty = 1; break;
        case 6: i->k = v[j]; break;
        case 7: i->c = v[j]; break;
        case 8: i->stale = v[j]; break;
        case 9: i->partial = v[j]; break;
        default: return fmi2Error;
        }
    }
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { (void)c; (void)t; return fmi2OK; }
FMI2_Export fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Inst *i = c;
    if (nx != 2) return fmi2Error;
    i->x[0] = x[0]; i->x[1] = x[1]; i->dirty = 1;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Inst *i = c;
    if (nx != 2) return fmi2Error;
    x[0] = i->x[0]; x[1] = i->x[1];
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    Inst *i = c;
    if (nx != 2) return fmi2Error;
    derivatives(i, dx);
    if (i->stale != 0.0) i->dirty = 0; /* the quirk: counted as an evaluation, y not updated */
    else outputs(i);
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    (void)c; if (nx != 2) return fmi2Error; x[0] = x[1] = 1.0; return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) { (void)c; (void)z; return n ? fmi2Error : fmi2OK; }
FMI2_Export fmi2Status fmi2EnterEventMode(fmi2Component c) { (void)c; return fmi2OK; }
FMI2_Export fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) {
    (void)c;
#ifdef STUCK_EVENTS  /* a vendor quirk: newDiscreteStatesNeeded is never cleared (tests/fmu/test_fmu_events.py) */
    e->newDiscreteStatesNeeded = fmi2True; e->terminateSimulation = fmi2False;
#else
    e->newDiscreteStatesNeeded = fmi2False; e->terminateSimulation = fmi2False;
#endif
    e->nominalsOfContinuousStatesChanged = fmi2False; e->valuesOfContinuousStatesChanged = fmi2False;
    e->nextEventTimeDefined = fmi2False; e->nextEventTime = 0.0;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { (void)c; return fmi2OK; }
FMI2_Export fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean s, fmi2Boolean *e, fmi2Boolean *t) {
    (void)c; (void)s; *e = fmi2False; *t = fmi2False; return fmi2OK;
}
/* d(der x, y)/d(x, u) times seed; unknowns 2, 3 (der x) and 5 (y); knowns 0, 1 (x) and 4 (u) */
FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference unk[], size_t nu,
                                                    const fmi2ValueReference kn[], size_t nk, const fmi2Real dv[],
                                                    fmi2Real out[]) {
    size_t a, b; Inst *i = c;
    for (a = 0; a < nu; a++) {
        double s = 0.0;
        for (b = 0; b < nk; b++) {
            double p = 0.0;
            if (unk[a] == 2 && kn[b] == 1) p = 1.0;
            else if (unk[a] == 3 && kn[b] == 0) p = -i->k;
            else if (unk[a] == 3 && kn[b] == 1) p = -i->c;
            else if (unk[a] == 3 && kn[b] == 4) p = 1.0;
            else if (unk[a] == 5 && kn[b] == 0 && i->partial == 0.0) p = 1.0;
            s += p * dv[b];
        }
        out[a] = s;
    }
    return fmi2OK;
}
#define NONE(T) { (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) NONE(int)
FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) NONE(int)
FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) NONE(int)
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) NONE(int)
FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) NONE(int)
FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) NONE(int)
FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)c; (void)s; (void)n; return fmi2Error; }
FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { (void)c; (void)s; (void)b; (void)n; return fmi2Error; }
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { (void)c; (void)b; (void)n; (void)s; return fmi2Error; }
