/* A bouncing ball, FMI 2.0 model exchange: the event test fixture of tests/test_fmi_events.py.
 *
 *   der(h) = v,  der(v) = -g;   event indicator z = h;
 *   state event  h <= 0 and v < 0  ->  h = 0, v = -e v   (reinitialization, counted in n_bounce)
 *   time event   t = t_kick         ->  v = v + dv        (nextEventTime; off while t_kick >= 1e29)
 *   step events  step_events = 1    ->  completedIntegratorStep asks for event mode (counted in n_step)
 *
 * Value references: 0 h, 1 der(h), 2 v, 3 der(v), 4 g, 5 e, 6 t_kick, 7 dv, 8 step_events,
 * 9 n_bounce, 10 n_step.  Written for meshflight's tests; compiled by them with gcc against the
 * FMI 2 headers fmpy ships.
 */
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define NR 11

typedef struct {
    double r[NR];
    double time;
    int kicked, pending_step;
    fmi2CallbackFunctions cb;
} Ball;

static void derivs(Ball *b) { b->r[1] = b->r[2]; b->r[3] = -b->r[4]; }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String loc,
                              const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    Ball *b;
    if (type != fmi2ModelExchange || strcmp(guid, "{8c4e810f-3df3-4a00-8276-176fa3c9f000}") != 0) return NULL;
    b = (Ball *)calloc(1, sizeof(Ball));
    b->r[0] = 1.0; b->r[2] = 0.0; b->r[4] = 9.81; b->r[5] = 0.8; b->r[6] = 1e30; b->r[7] = 0.0;
    b->cb = *cb;
    derivs(b);
    return b;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_def, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_def,
                               fmi2Real stop) { ((Ball *)c)->time = t0; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { derivs((Ball *)c); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { return fmi2Error; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Ball *b = (Ball *)c; size_t i;
    derivs(b);
    for (i = 0; i < n; i++) { if (vr[i] >= NR) return fmi2Error; v[i] = b->r[vr[i]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Ball *b = (Ball *)c; size_t i;
    for (i = 0; i < n; i++) { if (vr[i] >= NR || vr[i] == 1 || vr[i] == 3) return fmi2Error; b->r[vr[i]] = v[i]; }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    return fmi2Error;
}

fmi2Status fmi2EnterEventMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *ev) {
    Ball *b = (Ball *)c;
    ev->newDiscreteStatesNeeded = fmi2False;
    ev->terminateSimulation = fmi2False;
    ev->nominalsOfContinuousStatesChanged = fmi2False;
    ev->valuesOfContinuousStatesChanged = fmi2False;
    if (!b->kicked && b->r[6] < 1e29 && b->time >= b->r[6] - 1e-12) {
        b->r[2] += b->r[7]; b->kicked = 1; ev->valuesOfContinuousStatesChanged = fmi2True;
    }
    if (b->r[0] <= 0.0 && b->r[2] < 0.0) {
        b->r[0] = 0.0; b->r[2] = -b->r[5] * b->r[2]; b->r[9] += 1.0;
        ev->valuesOfContinuousStatesChanged = fmi2True;
    }
    if (b->pending_step) { b->pending_step = 0; b->r[10] += 1.0; }
    ev->nextEventTimeDefined = (!b->kicked && b->r[6] < 1e29) ? fmi2True : fmi2False;
    ev->nextEventTime = b->r[6];
    derivs(b);
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noPrior, fmi2Boolean *enter, fmi2Boolean *term) {
    Ball *b = (Ball *)c;
    *term = fmi2False;
    *enter = b->r[8] > 0.5 ? fmi2True : fmi2False;
    if (*enter) b->pending_step = 1;
    return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((Ball *)c)->time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Ball *b = (Ball *)c;
    if (nx != 2) return fmi2Error;
    b->r[0] = x[0]; b->r[2] = x[1]; derivs(b);
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    Ball *b = (Ball *)c;
    if (nx != 2) return fmi2Error;
    derivs(b); dx[0] = b->r[1]; dx[1] = b->r[3];
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) {
    if (nz != 1) return fmi2Error;
    z[0] = ((Ball *)c)->r[0];
    return fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Ball *b = (Ball *)c;
    if (nx != 2) return fmi2Error;
    x[0] = b->r[0]; x[1] = b->r[2];
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    size_t i; for (i = 0; i < nx; i++) x[i] = 1.0;
    return fmi2OK;
}
/* co-simulation entry points are not provided (the model description declares ModelExchange only) */
