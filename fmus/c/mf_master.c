/* meshflight's compiled stepping loop for a group of FMI 2.0 co-simulation FMUs with real inputs and
 * outputs (fmus/fastgroup.py): one call per communication step gathers every FMU's inputs from the
 * master's signal vector, calls fmi2SetReal / fmi2DoStep / fmi2GetReal through the FMUs' own function
 * pointers, and scatters the outputs back, instead of ~4 Python calls per FMU.  Returns 0, or 1 + the
 * index of the FMU whose call failed, with the call (0 set, 1 doStep, 2 get) and status in err[0..1]. */
#include <stddef.h>
#include "fmi2Functions.h"

typedef fmi2Status (*mf_set_t)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2Real *);
typedef fmi2Status (*mf_get_t)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef fmi2Status (*mf_step_t)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);

typedef struct {
    void *component;
    mf_set_t set;
    mf_step_t step;
    mf_get_t get;
    long nu, ny;
    const unsigned int *vr_u, *vr_y;
    const long *in_idx, *out_idx;   /* positions in the signal vector */
    double *u, *y;                  /* scratch of nu / ny values */
} mf_slot;

#define MF_EXPORT __attribute__((visibility("default")))

static int mf_set_inputs(mf_slot *s, const double *sig) {
    for (long j = 0; j < s->nu; j++) s->u[j] = sig[s->in_idx[j]];
    return s->nu ? (int)s->set(s->component, s->vr_u, (size_t)s->nu, s->u) : 0;
}

/* outputs at t_k (coupling "direct"): set the inputs of t_k, read the outputs; cached[i] skips slot i */
MF_EXPORT int mf_group_outputs(long n, mf_slot *slots, double *sig, const int *cached, int *err) {
    for (long i = 0; i < n; i++) {
        mf_slot *s = &slots[i];
        int st;
        if (cached[i]) continue;
        if ((st = mf_set_inputs(s, sig)) > fmi2Warning) { err[0] = 0; err[1] = st; return (int)i + 1; }
        if (s->ny && (st = (int)s->get(s->component, s->vr_y, (size_t)s->ny, s->y)) > fmi2Warning) {
            err[0] = 2; err[1] = st; return (int)i + 1;
        }
        for (long j = 0; j < s->ny; j++) sig[s->out_idx[j]] = s->y[j];
    }
    return 0;
}

/* one communication step [t, t + h] of every slot with the inputs of t; after[i]: read the outputs
 * right after the step into cache[i * max_ny …] (coupling "after_step") */
MF_EXPORT int mf_group_advance(long n, mf_slot *slots, const double *sig, double t, double h,
                               const int *after, double *cache, long max_ny, int *err) {
    for (long i = 0; i < n; i++) {
        mf_slot *s = &slots[i];
        int st;
        if ((st = mf_set_inputs(s, sig)) > fmi2Warning) { err[0] = 0; err[1] = st; return (int)i + 1; }
        if ((st = (int)s->step(s->component, t, h, fmi2True)) > fmi2Warning) { err[0] = 1; err[1] = st; return (int)i + 1; }
        if (after[i] && s->ny) {
            if ((st = (int)s->get(s->component, s->vr_y, (size_t)s->ny, &cache[i * max_ny])) > fmi2Warning) {
                err[0] = 2; err[1] = st; return (int)i + 1;
            }
        }
    }
    return 0;
}
