/* FMI 3.0 model exchange and co-simulation wrapper around the meshflight core. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stdarg.h>
#include <math.h>
#include "fmi3Functions.h"
#include "mf_core.h"

typedef struct {
    mf_core core;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int logging;
    int cs;
    int init_mode;
    long sample_k;     /* model exchange with discrete states: samples taken so far (next at t0 + k h) */
    double t0;
} mf3;

static void mf3_log(mf3 *s, fmi3Status st, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!s || !s->log) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    s->log(s->env, st, st == fmi3OK ? "logAll" : "logStatusError", buf);
}

static fmi3Instance mf3_new(fmi3String name, fmi3String token, fmi3Boolean loggingOn,
                            fmi3InstanceEnvironment env, fmi3LogMessageCallback log, int cs) {
    mf3 *s;
    if (token && strcmp(token, MF_GUID) != 0) {
        if (log) log(env, fmi3Error, "logStatusError", "instantiationToken does not match modelDescription.xml");
        return NULL;
    }
    s = (mf3 *)calloc(1, sizeof(mf3));
    if (!s) return NULL;
    s->env = env; s->log = log; s->logging = loggingOn; s->cs = cs;
    snprintf(s->core.name, sizeof s->core.name, "%s", name ? name : MF_MODEL_ID);
    if (mf_core_init(&s->core)) { free(s); return NULL; }
    return s;
}

FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance i, fmi3Boolean on, size_t n, const fmi3String c[]) {
    (void)n; (void)c;
    ((mf3 *)i)->logging = on;
    return fmi3OK;
}

FMI3_Export fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res,
        fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    (void)res; (void)visible;
    return mf3_new(name, token, loggingOn, env, log, 0);
}

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res,
        fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
        const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
        fmi3IntermediateUpdateCallback upd) {
    (void)res; (void)visible; (void)eventModeUsed; (void)earlyReturnAllowed; (void)req; (void)nreq; (void)upd;
    return mf3_new(name, token, loggingOn, env, log, 1);
}

FMI3_Export void fmi3FreeInstance(fmi3Instance i) {
    if (!i) return;
    mf_core_free(&((mf3 *)i)->core);
    free(i);
}

FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance i, fmi3Boolean tolDef, fmi3Float64 tol,
                                                   fmi3Float64 start, fmi3Boolean stopDef, fmi3Float64 stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ((mf3 *)i)->core.v[0] = start;
    ((mf3 *)i)->init_mode = 1;
    ((mf3 *)i)->t0 = start;
    ((mf3 *)i)->sample_k = 0;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3ExitInitializationMode(fmi3Instance i) {
    mf3 *s = (mf3 *)i;
    s->init_mode = 0;
    mf_core_exit_init(&s->core);
    if (!s->core.exact_steps && MF_LTI)
        mf3_log(s, fmi3OK, "parameters differ from their export values: doStep uses RK4 sub-steps");
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3EnterEventMode(fmi3Instance i) { (void)i; return fmi3OK; }
FMI3_Export fmi3Status fmi3Terminate(fmi3Instance i) { (void)i; return fmi3OK; }
FMI3_Export fmi3Status fmi3Reset(fmi3Instance i) { mf_core_reset(&((mf3 *)i)->core); return fmi3OK; }

static fmi3Status mf3_refresh(mf3 *s, const fmi3ValueReference vr[], size_t n) {
    int need_y = 0, need_dx = 0;
    for (size_t k = 0; k < n; k++) {
        if (!mf_core_valid_vr(vr[k])) { mf3_log(s, fmi3Error, "unknown value reference %u", vr[k]); return fmi3Error; }
        if (vr[k] >= MF_VR_Y && vr[k] < MF_VR_Y + MF_NY) need_y = 1;
        if (vr[k] >= MF_VR_DX && vr[k] < MF_VR_DX + MF_NX) need_dx = 1;
    }
    if (need_y && mf_core_outputs(&s->core)) return fmi3Error;
    if (need_dx && mf_core_derivatives(&s->core)) return fmi3Error;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetFloat64(fmi3Instance i, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    mf3 *s = (mf3 *)i;
    if (nv < n) return fmi3Error;
    if (mf3_refresh(s, vr, n) != fmi3OK) return fmi3Error;
    for (size_t k = 0; k < n; k++) v[k] = s->core.v[vr[k]];
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3SetFloat64(fmi3Instance i, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    mf3 *s = (mf3 *)i;
    if (nv < n) return fmi3Error;
    for (size_t k = 0; k < n; k++) {
        if (!mf_core_valid_vr(vr[k]) || !mf_core_settable(vr[k], !s->core.initialized)) {
            mf3_log(s, fmi3Error, "value reference %u cannot be set now", vr[k]);
            return fmi3Error;
        }
        s->core.v[vr[k]] = v[k];
    }
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3UpdateDiscreteStates(fmi3Instance i, fmi3Boolean *need, fmi3Boolean *term,
        fmi3Boolean *nominalsChanged, fmi3Boolean *valuesChanged, fmi3Boolean *nextDef, fmi3Float64 *next) {
    mf3 *s = (mf3 *)i;
    *need = fmi3False; *term = fmi3False; *nominalsChanged = fmi3False; *valuesChanged = fmi3False;
    *nextDef = fmi3False; *next = 0.0;
    if (MF_NXD > 0 && !s->cs) {
        /* a sampled block keeps its sampling: a time event at every t0 + k h.  At t_k the discrete state
         * takes the value computed at t_{k-1}, and the next one is computed from the values at t_k
         * (x_d(k+1) = f(x_d(k), u(t_k))), exactly the co-simulation step's order */
        double t = s->core.v[0], tk = s->t0 + (double)s->sample_k * MF_H;
        double tl = s->t0 + (double)(s->sample_k - 1) * MF_H;
        if (s->sample_k > 0 && fabs(t - tl) <= 1e-9 * (fabs(tl) > 1.0 ? fabs(tl) : 1.0)) {
            /* event mode again at the sample time (inputs set anew there): the sample takes the latest values */
            if (mf_core_sample(&s->core)) return fmi3Error;
        } else if (t >= tk - 1e-9 * (fabs(tk) > 1.0 ? fabs(tk) : 1.0)) {
            if (s->sample_k > 0) {
                memcpy(&s->core.v[MF_VR_XD], s->core.xd_next, sizeof(double) * MF_NXD);
                *valuesChanged = fmi3True;
            }
            if (mf_core_sample(&s->core)) return fmi3Error;
            s->sample_k++;
        }
        *nextDef = fmi3True;
        *next = s->t0 + (double)s->sample_k * MF_H;
    }
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance i) { (void)i; return fmi3OK; }

FMI3_Export fmi3Status fmi3CompletedIntegratorStep(fmi3Instance i, fmi3Boolean noSet, fmi3Boolean *enter, fmi3Boolean *term) {
    (void)i; (void)noSet;
    *enter = fmi3False; *term = fmi3False;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3SetTime(fmi3Instance i, fmi3Float64 t) { ((mf3 *)i)->core.v[0] = t; return fmi3OK; }

FMI3_Export fmi3Status fmi3SetContinuousStates(fmi3Instance i, const fmi3Float64 x[], size_t n) {
    if (n != MF_NX) return fmi3Error;
    memcpy(&((mf3 *)i)->core.v[MF_VR_X], x, sizeof(double) * n);
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetContinuousStates(fmi3Instance i, fmi3Float64 x[], size_t n) {
    if (n != MF_NX) return fmi3Error;
    memcpy(x, &((mf3 *)i)->core.v[MF_VR_X], sizeof(double) * n);
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance i, fmi3Float64 dx[], size_t n) {
    mf3 *s = (mf3 *)i;
    if (n != MF_NX || mf_core_derivatives(&s->core)) return fmi3Error;
    memcpy(dx, &s->core.v[MF_VR_DX], sizeof(double) * n);
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetEventIndicators(fmi3Instance i, fmi3Float64 z[], size_t n) {
    (void)i; (void)z;
    return n == 0 ? fmi3OK : fmi3Error;   /* the block has no state events */
}

FMI3_Export fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance i, fmi3Float64 x[], size_t n) {
    (void)i;
    for (size_t k = 0; k < n; k++) x[k] = 1.0;
    return n == MF_NX ? fmi3OK : fmi3Error;
}

FMI3_Export fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance i, size_t *n) { (void)i; *n = 0; return fmi3OK; }
FMI3_Export fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance i, size_t *n) { (void)i; *n = MF_NX; return fmi3OK; }

FMI3_Export fmi3Status fmi3GetDirectionalDerivative(fmi3Instance i, const fmi3ValueReference unknowns[], size_t nUnknowns,
        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
        fmi3Float64 sensitivity[], size_t nSensitivity) {
    mf3 *s = (mf3 *)i;
    if (nSeed != nKnowns || nSensitivity != nUnknowns) return fmi3Error;
    if (mf_core_directional(&s->core, unknowns, nUnknowns, knowns, nKnowns, seed, sensitivity)) {
        mf3_log(s, fmi3Error, "fmi3GetDirectionalDerivative: only derivatives and outputs with respect to "
                "states and inputs are provided");
        return fmi3Error;
    }
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance i, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet,
        fmi3Boolean *eventNeeded, fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) {
    mf3 *s = (mf3 *)i;
    int rc;
    (void)noSet;
    *eventNeeded = fmi3False; *term = fmi3False; *early = fmi3False;
    rc = mf_core_step(&s->core, t, h);
    *last = s->core.v[0];
    if (rc == -2) { mf3_log(s, fmi3Error, "doStep: step %g is not a multiple of the export step %g", h, MF_H); return fmi3Error; }
    return rc ? fmi3Error : fmi3OK;
}

/* FMU state, as in fmi2.c: the variable array, the generator of a channel and the flags */
typedef struct { double v[MF_NV]; double xd_next[MF_NXD_ALLOC]; unsigned long long rng; int exact_steps, initialized;
                 long sample_k; double t0; } mf3_state;

FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance i, fmi3FMUState *st) {
    mf3 *s = (mf3 *)i;
    mf3_state *p = *st ? (mf3_state *)*st : (mf3_state *)malloc(sizeof(mf3_state));
    if (!p) return fmi3Error;
    memcpy(p->v, s->core.v, sizeof(p->v));
    memcpy(p->xd_next, s->core.xd_next, sizeof(p->xd_next));
    p->rng = s->core.rng;
    p->exact_steps = s->core.exact_steps;
    p->initialized = s->core.initialized;
    p->sample_k = s->sample_k;
    p->t0 = s->t0;
    *st = p;
    return fmi3OK;
}
FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance i, fmi3FMUState st) {
    mf3 *s = (mf3 *)i;
    const mf3_state *p = (const mf3_state *)st;
    if (!p) return fmi3Error;
    memcpy(s->core.v, p->v, sizeof(p->v));
    memcpy(s->core.xd_next, p->xd_next, sizeof(p->xd_next));
    s->core.rng = p->rng;
    s->core.exact_steps = p->exact_steps;
    s->core.initialized = p->initialized;
    s->sample_k = p->sample_k;
    s->t0 = p->t0;
    return fmi3OK;
}
FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance i, fmi3FMUState *st) {
    (void)i;
    if (st && *st) { free(*st); *st = NULL; }
    return fmi3OK;
}
