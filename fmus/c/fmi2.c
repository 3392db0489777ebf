/* FMI 2.0 co-simulation and model exchange wrapper around the meshflight core. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stdarg.h>
#include <math.h>
#include "fmi2Functions.h"
#include "mf_core.h"

typedef struct {
    mf_core core;
    fmi2CallbackFunctions cb;
    int logging;
    fmi2Type type;
    double last_time;
    long sample_k;     /* model exchange with discrete states: samples taken so far (next at t0 + k h) */
    double t0;
} mf2;

static void mf2_log(mf2 *s, fmi2Status st, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!s || !s->cb.logger) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    s->cb.logger(s->cb.componentEnvironment, s->core.name, st, st == fmi2OK ? "logAll" : "logStatusError", "%s", buf);
}

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)n; (void)cat;
    ((mf2 *)c)->logging = on;
    return fmi2OK;
}

FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                                          const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean loggingOn) {
    mf2 *s;
    (void)res; (void)visible;
    if (guid && strcmp(guid, MF_GUID) != 0) {
        if (cb && cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                                         "GUID does not match modelDescription.xml");
        return NULL;
    }
    if ((type == fmi2CoSimulation && !MF_HAS_CS) || (type == fmi2ModelExchange && !MF_HAS_ME)) {
        if (cb && cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                                         "this FMU does not provide the requested interface type");
        return NULL;
    }
    s = (mf2 *)calloc(1, sizeof(mf2));
    if (!s) return NULL;
    if (cb) s->cb = *cb;
    s->logging = loggingOn;
    s->type = type;
    snprintf(s->core.name, sizeof s->core.name, "%s", name ? name : MF_MODEL_ID);
    if (mf_core_init(&s->core)) { free(s); return NULL; }
    return s;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    mf_core_free(&((mf2 *)c)->core);
    free(c);
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                                           fmi2Boolean stopDef, fmi2Real stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ((mf2 *)c)->core.v[0] = start;
    ((mf2 *)c)->t0 = start;
    ((mf2 *)c)->sample_k = 0;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    mf2 *s = (mf2 *)c;
    mf_core_exit_init(&s->core);
    if (!s->core.exact_steps && MF_LTI)
        mf2_log(s, fmi2OK, "parameters differ from their export values: doStep uses RK4 sub-steps");
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
FMI2_Export fmi2Status fmi2Reset(fmi2Component c) { mf_core_reset(&((mf2 *)c)->core); return fmi2OK; }

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    mf2 *s = (mf2 *)c;
    int need_y = 0, need_dx = 0;
    for (size_t k = 0; k < n; k++) {
        if (!mf_core_valid_vr(vr[k])) { mf2_log(s, fmi2Error, "unknown value reference %u", vr[k]); return fmi2Error; }
        if (vr[k] >= MF_VR_Y && vr[k] < MF_VR_Y + MF_NY) need_y = 1;
        if (vr[k] >= MF_VR_DX && vr[k] < MF_VR_DX + MF_NX) need_dx = 1;
    }
    if (need_y && mf_core_outputs(&s->core)) return fmi2Error;
    if (need_dx && mf_core_derivatives(&s->core)) return fmi2Error;
    for (size_t k = 0; k < n; k++) v[k] = s->core.v[vr[k]];
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    mf2 *s = (mf2 *)c;
    for (size_t k = 0; k < n; k++) {
        if (!mf_core_valid_vr(vr[k]) || !mf_core_settable(vr[k], !s->core.initialized)) {
            mf2_log(s, fmi2Error, "value reference %u cannot be set now", vr[k]);
            return fmi2Error;
        }
        s->core.v[vr[k]] = v[k];
    }
    return fmi2OK;
}

/* Integer and Boolean variables (a TypeCast's typed ports) live in the same double array: read back
 * only when the value is one the type holds (never rounded or wrapped), set exactly */
static fmi2Status mf2_get_typed(mf2 *s, const fmi2ValueReference vr[], size_t n, int *out, int boolean) {
    int need_y = 0;
    for (size_t k = 0; k < n; k++) {
        if (!mf_core_valid_vr(vr[k])) { mf2_log(s, fmi2Error, "unknown value reference %u", vr[k]); return fmi2Error; }
        if (vr[k] >= MF_VR_Y && vr[k] < MF_VR_Y + MF_NY) need_y = 1;
    }
    if (need_y && mf_core_outputs(&s->core)) return fmi2Error;
    for (size_t k = 0; k < n; k++) {
        double x = s->core.v[vr[k]];
        if (x != floor(x) || x < (boolean ? 0.0 : -2147483648.0) || x > (boolean ? 1.0 : 2147483647.0)) {
            mf2_log(s, fmi2Error, "value reference %u holds %.17g, which is not %s", vr[k], x,
                    boolean ? "a Boolean (0 or 1)" : "an Integer");
            return fmi2Error;
        }
        out[k] = (int)x;
    }
    return fmi2OK;
}
static fmi2Status mf2_set_typed(mf2 *s, const fmi2ValueReference vr[], size_t n, const int *in) {
    for (size_t k = 0; k < n; k++) {
        if (!mf_core_valid_vr(vr[k]) || !mf_core_settable(vr[k], !s->core.initialized)) {
            mf2_log(s, fmi2Error, "value reference %u cannot be set now", vr[k]);
            return fmi2Error;
        }
        s->core.v[vr[k]] = (double)in[k];
    }
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    return mf2_get_typed((mf2 *)c, vr, n, v, 0);
}
FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    return mf2_get_typed((mf2 *)c, vr, n, v, 1);
}
FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    return mf2_set_typed((mf2 *)c, vr, n, v);
}
FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    return mf2_set_typed((mf2 *)c, vr, n, v);
}
FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}

/* FMU state: the variable array (time, inputs, parameters, states…) and the two flags; the rest of
 * mf_core is scratch space recomputed by every call */
typedef struct { double v[MF_NV]; double xd_next[MF_NXD_ALLOC]; unsigned long long rng; int exact_steps, initialized;
                 double last_time; long sample_k; double t0; } mf2_state;

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) {
    mf2 *s = (mf2 *)c;
    mf2_state *p = *st ? (mf2_state *)*st : (mf2_state *)malloc(sizeof(mf2_state));
    if (!p) return fmi2Error;
    memcpy(p->v, s->core.v, sizeof(p->v));
    memcpy(p->xd_next, s->core.xd_next, sizeof(p->xd_next));
    p->rng = s->core.rng;
    p->exact_steps = s->core.exact_steps;
    p->initialized = s->core.initialized;
    p->last_time = s->last_time;
    p->sample_k = s->sample_k;
    p->t0 = s->t0;
    *st = p;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) {
    mf2 *s = (mf2 *)c;
    const mf2_state *p = (const mf2_state *)st;
    if (!p) return fmi2Error;
    memcpy(s->core.v, p->v, sizeof(p->v));
    memcpy(s->core.xd_next, p->xd_next, sizeof(p->xd_next));
    s->core.rng = p->rng;
    s->core.exact_steps = p->exact_steps;
    s->core.initialized = p->initialized;
    s->last_time = p->last_time;
    s->sample_k = p->sample_k;
    s->t0 = p->t0;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) {
    (void)c;
    if (st && *st) { free(*st); *st = NULL; }
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *n) {
    (void)c; (void)st; (void)n; return fmi2Error;
}
FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n) {
    (void)c; (void)st; (void)b; (void)n; return fmi2Error;
}
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *st) {
    (void)c; (void)b; (void)n; (void)st; return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference unknowns[], size_t nu,
        const fmi2ValueReference knowns[], size_t nk, const fmi2Real seed[], fmi2Real sens[]) {
    mf2 *s = (mf2 *)c;
    if (mf_core_directional(&s->core, unknowns, nu, knowns, nk, seed, sens)) {
        mf2_log(s, fmi2Error, "fmi2GetDirectionalDerivative: only derivatives and outputs with respect to "
                "states and inputs are provided");
        return fmi2Error;
    }
    return fmi2OK;
}

/* ---- model exchange ---- */
FMI2_Export fmi2Status fmi2EnterEventMode(fmi2Component c) { (void)c; return fmi2OK; }
FMI2_Export fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) {
    mf2 *s = (mf2 *)c;
    e->newDiscreteStatesNeeded = fmi2False; e->terminateSimulation = fmi2False;
    e->nominalsOfContinuousStatesChanged = fmi2False; e->valuesOfContinuousStatesChanged = fmi2False;
    e->nextEventTimeDefined = fmi2False; e->nextEventTime = 0.0;
    if (MF_NXD > 0 && s->type == fmi2ModelExchange) {
        /* a sampled block keeps its sampling, as in fmi3UpdateDiscreteStates: a time event at every
         * t0 + k h; at t_k the discrete state takes the value computed at t_{k-1}, and the next one is
         * computed from the values at t_k (the co-simulation step's order) */
        double t = s->core.v[0], tk = s->t0 + (double)s->sample_k * MF_H;
        double tl = s->t0 + (double)(s->sample_k - 1) * MF_H;
        if (s->sample_k > 0 && fabs(t - tl) <= 1e-9 * (fabs(tl) > 1.0 ? fabs(tl) : 1.0)) {
            /* event mode again at the sample time (inputs set anew there): the sample takes the latest values */
            if (mf_core_sample(&s->core)) return fmi2Error;
        } else if (t >= tk - 1e-9 * (fabs(tk) > 1.0 ? fabs(tk) : 1.0)) {
            if (s->sample_k > 0) memcpy(&s->core.v[MF_VR_XD], s->core.xd_next, sizeof(double) * MF_NXD);
            if (mf_core_sample(&s->core)) return fmi2Error;
            s->sample_k++;
        }
        e->nextEventTimeDefined = fmi2True;
        e->nextEventTime = s->t0 + (double)s->sample_k * MF_H;
    }
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { (void)c; return fmi2OK; }
FMI2_Export fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter, fmi2Boolean *term) {
    (void)c; (void)noSet; *enter = fmi2False; *term = fmi2False; return fmi2OK;
}
FMI2_Export fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((mf2 *)c)->core.v[0] = t; return fmi2OK; }
FMI2_Export fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    if (n != MF_NX) return fmi2Error;
    memcpy(&((mf2 *)c)->core.v[MF_VR_X], x, sizeof(double) * n);
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    mf2 *s = (mf2 *)c;
    if (n != MF_NX || mf_core_derivatives(&s->core)) return fmi2Error;
    memcpy(dx, &s->core.v[MF_VR_DX], sizeof(double) * n);
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) {
    (void)c; (void)z; return n == 0 ? fmi2OK : fmi2Error;
}
FMI2_Export fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    if (n != MF_NX) return fmi2Error;
    memcpy(x, &((mf2 *)c)->core.v[MF_VR_X], sizeof(double) * n);
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    (void)c;
    for (size_t k = 0; k < n; k++) x[k] = 1.0;
    return n == MF_NX ? fmi2OK : fmi2Error;
}

/* ---- co-simulation ---- */
FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                   const fmi2Integer order[], const fmi2Real v[]) {
    (void)c; (void)vr; (void)order; (void)v; return n ? fmi2Error : fmi2OK;
}
FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                    const fmi2Integer order[], fmi2Real v[]) {
    (void)c; (void)vr; (void)order; (void)v; return n ? fmi2Error : fmi2OK;
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    mf2 *s = (mf2 *)c;
    int rc;
    (void)noSet;
    rc = mf_core_step(&s->core, t, h);
    s->last_time = s->core.v[0];
    if (rc == -2) { mf2_log(s, fmi2Error, "fmi2DoStep: step %g is not a multiple of the export step %g", h, MF_H); return fmi2Error; }
    if (rc) { mf2_log(s, fmi2Error, "fmi2DoStep failed at t = %g", t); return fmi2Error; }
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    (void)c; (void)k; *v = fmi2OK; return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    if (k != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((mf2 *)c)->last_time;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
