/* A first-order lag, FMI 2.0 model exchange with directional derivatives:
 *   der(x) = (k u - x) / a,   y = x,   k a discrete input (settable only outside continuous-time mode,
 *   as FMI 2.0 requires: fmi2SetReal of k in continuous-time mode returns fmi2Error).
 * Compiled with -DWRONG_DERIVATIVE it reports d y / d x = 0 (the true value is 1): the
 * linearization cross-check fixture of tests/test_fmi_events.py.  With -DSTEP_EVENT it asks for event
 * mode once from fmi2CompletedIntegratorStep (tests/test_fmi_fastme.py).
 * Value references: 0 x, 1 der(x), 2 u, 3 y, 4 a, 5 k.
 */
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct { double r[6]; int continuous; } Lag;
static void eval(Lag *m) { m->r[1] = (m->r[5] * m->r[2] - m->r[0]) / m->r[4]; m->r[3] = m->r[0]; }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String loc,
                              const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    Lag *m;
    if (type != fmi2ModelExchange) return NULL;
    m = (Lag *)calloc(1, sizeof(Lag));
    m->r[0] = 0.5; m->r[4] = 0.3; m->r[5] = 1.0;
    eval(m);
    return m;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0, fmi2Boolean d, fmi2Real e) { return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { eval((Lag *)c); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Lag *m = (Lag *)c; size_t i; eval(m);
    for (i = 0; i < n; i++) { if (vr[i] > 5) return fmi2Error; v[i] = m->r[vr[i]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Lag *m = (Lag *)c; size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] > 5 || vr[i] == 1 || vr[i] == 3 || (vr[i] == 5 && m->continuous)) return fmi2Error;
        m->r[vr[i]] = v[i];
    }
    eval(m);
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

/* d(unknown)/d(known) of the Jacobian [[-1/a, k/a, u/a], [1, 0, 0]] over (der(x), y) x (x, u, k) */
static double jac(Lag *m, fmi2ValueReference unknown, fmi2ValueReference known) {
    if (unknown == 1) return known == 0 ? -1.0 / m->r[4] : known == 2 ? m->r[5] / m->r[4]
                           : known == 5 ? m->r[2] / m->r[4] : 0.0;
#ifdef WRONG_DERIVATIVE
    if (unknown == 3) return 0.0;
#else
    if (unknown == 3) return known == 0 ? 1.0 : 0.0;
#endif
    return 0.0;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    size_t i, j;
    for (i = 0; i < nu; i++) {
        du[i] = 0.0;
        for (j = 0; j < nk; j++) du[i] += jac((Lag *)c, u[i], k[j]) * dk[j];
    }
    return fmi2OK;
}
fmi2Status fmi2EnterEventMode(fmi2Component c) { ((Lag *)c)->continuous = 0; return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *ev) {
    memset(ev, 0, sizeof(*ev));
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { ((Lag *)c)->continuous = 1; return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean p, fmi2Boolean *enter, fmi2Boolean *term) {
    *enter = fmi2False; *term = fmi2False;
#ifdef STEP_EVENT
    /* -DSTEP_EVENT: ask for event mode once, after the first accepted step that ends with x > 0.8 */
    { static int fired = 0; Lag *m = (Lag *)c; if (!fired && m->r[0] > 0.8) { fired = 1; *enter = fmi2True; } }
#endif
    return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Lag *m = (Lag *)c; if (nx != 1) return fmi2Error; m->r[0] = x[0]; eval(m); return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    Lag *m = (Lag *)c; if (nx != 1) return fmi2Error; eval(m); dx[0] = m->r[1]; return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) { return nz ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    if (nx != 1) return fmi2Error; x[0] = ((Lag *)c)->r[0]; return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    size_t i; for (i = 0; i < nx; i++) x[i] = 1.0; return fmi2OK;
}
