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

/* ---- the whole run (fmus/_fastrun.py): every group of a diagram made of compiled FMU groups only ---- */
#include <math.h>

typedef struct {
    long n;                 /* slots */
    mf_slot *slots;
    const int *after;       /* per slot: coupling "after_step" */
    double *cache;          /* n × max_ny: outputs read right after the last step */
    long max_ny;
    int *held;              /* per slot: cache holds outputs read after a step (then outputs are not read) */
} mf_group;

static void mf_fail(int *err, long g, long i, int call, int st) {
    err[0] = (int)g; err[1] = (int)i; err[2] = call; err[3] = st;
}

/* outputs of one group at t_k, in the order of the per-step path: FMUs whose outputs are not held set
 * their inputs and are read (in slot order), then the held outputs are scattered */
static int mf_run_outputs(mf_group *G, long g, double *sig, int *err) {
    for (long i = 0; i < G->n; i++) {
        mf_slot *s = &G->slots[i];
        int st;
        if (G->after[i] && G->held[i]) continue;
        if ((st = mf_set_inputs(s, sig)) > fmi2Warning) { mf_fail(err, g, i, 0, st); return 1; }
        if (s->ny && (st = (int)s->get(s->component, s->vr_y, (size_t)s->ny, s->y)) > fmi2Warning) {
            mf_fail(err, g, i, 2, st); return 1;
        }
        for (long j = 0; j < s->ny; j++) sig[s->out_idx[j]] = s->y[j];
    }
    for (long i = 0; i < G->n; i++) {
        mf_slot *s = &G->slots[i];
        if (!(G->after[i] && G->held[i])) continue;
        const double *c = &G->cache[i * G->max_ny];
        for (long j = 0; j < s->ny; j++) sig[s->out_idx[j]] = c[j];
    }
    return 0;
}

static int mf_run_advance(mf_group *G, long g, const double *sig, double t, double h, int *err) {
    for (long i = 0; i < G->n; i++) {
        mf_slot *s = &G->slots[i];
        int st;
        if ((st = mf_set_inputs(s, sig)) > fmi2Warning) { mf_fail(err, g, i, 0, st); return 1; }
        if ((st = (int)s->step(s->component, t, h, fmi2True)) > fmi2Warning) { mf_fail(err, g, i, 1, st); return 1; }
        if (G->after[i]) {
            if (s->ny && (st = (int)s->get(s->component, s->vr_y, (size_t)s->ny, &G->cache[i * G->max_ny]))
                    > fmi2Warning) {
                mf_fail(err, g, i, 2, st); return 1;
            }
            G->held[i] = 1;
        }
    }
    return 0;
}

/* communication steps k0 ≤ k < k1 of a run of `steps` steps (t_k = k h): outputs of every pass in order,
 * the record rec[k] = sig[rec_idx], the finiteness check of the whole signal vector, then (k < steps) every
 * advancing group over [t_k, t_k + h].  Returns 0 (done up to k1, or to steps), 1 (an FMI call failed:
 * err = pass/advance position, slot, call 0 set 1 doStep 2 get, status; err[4] = 0 outputs 1 advance),
 * 2 (a signal is not finite at step *k_stop, after recording it). */
MF_EXPORT int mf_run(long n_pass, mf_group *const *passes, long n_adv, mf_group *const *adv, double *sig,
                     long n_sig, long k0, long k1, long steps, double h, const long *rec_idx, long nrec,
                     double *rec, int *err, long *k_stop) {
    for (long k = k0; k < k1; k++) {
        double t = (double)k * h;
        *k_stop = k;
        for (long g = 0; g < n_pass; g++)
            if (mf_run_outputs(passes[g], g, sig, err)) { err[4] = 0; return 1; }
        double *r = &rec[k * nrec];
        for (long j = 0; j < nrec; j++) r[j] = sig[rec_idx[j]];
        for (long j = 0; j < n_sig; j++)
            if (!isfinite(sig[j])) return 2;
        if (k == steps) return 0;
        for (long g = 0; g < n_adv; g++)
            if (mf_run_advance(adv[g], g, sig, t, h, err)) { err[4] = 1; return 1; }
    }
    *k_stop = k1;
    return 0;
}
