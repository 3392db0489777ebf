/* FMI 2.0 co-simulation fixture with typed variables, an output that aliases a state, and
 * get/set FMU state (meshflight test fixture, compiled by tests/fmi_fixtures.py):
 *   x' = (u - x) / tau over each doStep, exactly: x+ = u + (x - u) e^{-h/tau}   (Real, vr 0; der(x) vr 1)
 *   xo        = x               (Real output, alias of x: same value reference 0)
 *   y         = 2 x + u         (Real output, vr 3; feeds through u)
 *   cnt       = 2 n + mode      (Integer output, vr 11; n Integer input vr 10, mode Enumeration input vr 12)
 *   flag      = !b              (Boolean output, vr 21; b Boolean input vr 20)
 *   label                      (String parameter, vr 30: unconnected, harmless)
 * Value references of different types are separate (FMI 2.0 allows overlap; these do not overlap
 * except for the alias).  Compiled with -DNO_STATE: fmi2GetFMUstate returns fmi2Error.
 * Compiled with -DLOOP_FOREVER: fmi2DoStep never returns (the Ctrl-C and fmu_timeout fixture).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct { double x, u, tau, t; int n, mode, b; } M;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String loc,
                              const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    M *m;
    if (type != fmi2CoSimulation) return NULL;
    m = (M *)calloc(1, sizeof(M));
    m->x = 0.5; m->tau = 0.4; m->mode = 1;
    return m;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0, fmi2Boolean d, fmi2Real e) {
    ((M *)c)->t = t0; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { return fmi2Error; }

static int real(M *m, fmi2ValueReference vr, double *v) {
    switch (vr) {
    case 0: *v = m->x; return 1;
    case 1: *v = (m->u - m->x) / m->tau; return 1;
    case 2: *v = m->u; return 1;
    case 3: *v = 2 * m->x + m->u; return 1;
    case 4: *v = m->tau; return 1;
    }
    return 0;
}
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    size_t i;
    for (i = 0; i < n; i++) if (!real((M *)c, vr[i], &v[i])) return fmi2Error;
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    M *m = (M *)c; size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] == 0) m->x = v[i]; else if (vr[i] == 2) m->u = v[i]; else if (vr[i] == 4) m->tau = v[i];
        else return fmi2Error;
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    M *m = (M *)c; size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] == 10) v[i] = m->n; else if (vr[i] == 11) v[i] = 2 * m->n + m->mode;
        else if (vr[i] == 12) v[i] = m->mode; else return fmi2Error;
    }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    M *m = (M *)c; size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] == 10) m->n = v[i];
        else if (vr[i] == 12 && v[i] >= 1 && v[i] <= 3) m->mode = v[i];
        else return fmi2Error;
    }
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    M *m = (M *)c; size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] == 20) v[i] = m->b; else if (vr[i] == 21) v[i] = !m->b; else return fmi2Error;
    }
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    M *m = (M *)c; size_t i;
    for (i = 0; i < n; i++) { if (vr[i] == 20) m->b = v[i] ? 1 : 0; else return fmi2Error; }
    return fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    size_t i;
    for (i = 0; i < n; i++) { if (vr[i] == 30) v[i] = "lag"; else return fmi2Error; }
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    size_t i;
    for (i = 0; i < n; i++) if (vr[i] != 30) return fmi2Error;
    return fmi2OK;
}
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
#ifdef NO_STATE
    return fmi2Error;
#else
    M *copy = (M *)malloc(sizeof(M));
    if (*s != NULL) free(*s);
    memcpy(copy, c, sizeof(M));
    *s = copy;
    return fmi2OK;
#endif
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    if (s == NULL) return fmi2Error;
    memcpy(c, s, sizeof(M));
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { free(*s); *s = NULL; return fmi2OK; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) { return fmi2Error; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean reset) {
    M *m = (M *)c;
#ifdef LOOP_FOREVER
    {   /* never returns; marks the file named by MF_LOOP_MARK first, so a test knows it is inside */
        volatile int spin = 1;
        const char *mark = getenv("MF_LOOP_MARK");
        if (mark) { FILE *f = fopen(mark, "w"); if (f) fclose(f); }
        while (spin) { }
    }
#endif
    m->x = m->u + (m->x - m->u) * exp(-h / m->tau);
    m->t = t + h;
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { return fmi2Error; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) { return fmi2Error; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { return fmi2Error; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) { return fmi2Error; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { return fmi2Error; }
