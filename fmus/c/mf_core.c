/* meshflight FMU core (see mf_core.h). */
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include "mf_core.h"

typedef long long casadi_int;
typedef double casadi_real;
extern int mf_out(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
extern int mf_deriv(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
extern int mf_update(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
extern int mf_jac(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
extern int mf_out_work(casadi_int *a, casadi_int *r, casadi_int *i, casadi_int *w);
extern int mf_deriv_work(casadi_int *a, casadi_int *r, casadi_int *i, casadi_int *w);
extern int mf_update_work(casadi_int *a, casadi_int *r, casadi_int *i, casadi_int *w);
extern int mf_jac_work(casadi_int *a, casadi_int *r, casadi_int *i, casadi_int *w);

typedef int (*mf_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

int mf_core_init(mf_core *m) {
    casadi_int na = 5, nr = 1, ni = 0, nw = 0;
    mf_work_fn fns[4] = {mf_out_work, mf_deriv_work, mf_update_work, mf_jac_work};
    for (int k = 0; k < 4; k++) {
        casadi_int a = 0, r = 0, i = 0, w = 0;
        fns[k](&a, &r, &i, &w);
        if (a > na) na = a;
        if (r > nr) nr = r;
        if (i > ni) ni = i;
        if (w > nw) nw = w;
    }
    m->arg = (const double **)calloc((size_t)na, sizeof(double *));
    m->res = (double **)calloc((size_t)nr, sizeof(double *));
    m->iw = (long long *)calloc((size_t)(ni + 1), sizeof(long long));
    m->w = (double *)calloc((size_t)(nw + 1), sizeof(double));
    if (!m->arg || !m->res || !m->iw || !m->w) return -1;
    mf_core_reset(m);
    return 0;
}

void mf_core_free(mf_core *m) {
    free(m->arg); free(m->res); free(m->iw); free(m->w);
    m->arg = NULL; m->res = NULL; m->iw = NULL; m->w = NULL;
}

void mf_core_reset(mf_core *m) {
    memcpy(m->v, MF_START, sizeof(double) * MF_NV);
    m->exact_steps = MF_LTI;
    m->initialized = 0;
}

/* a channel's mode process: θ(0) ~ MF_PI0, θ(k+1) ~ row θ(k) of MF_PMODE, from splitmix64 seeded by "seed" */
static double mf_uniform(mf_core *m) {
    unsigned long long z = (m->rng += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    z ^= z >> 31;
    return (double)(z >> 11) * (1.0 / 9007199254740992.0);   /* 53 random bits in [0, 1) */
}

static double mf_draw(mf_core *m, const double *p) {
    double r = mf_uniform(m), c = 0.0;
    for (int k = 0; k < MF_NMODES - 1; k++) {
        c += p[k];
        if (r < c) return (double)k;
    }
    return (double)(MF_NMODES - 1);
}

void mf_core_exit_init(mf_core *m) {
    /* Φ and Γ were computed at export time for the export parameter values */
    m->exact_steps = MF_LTI;
    for (int i = 0; i < MF_NP; i++)
        if (m->v[MF_VR_P + i] != MF_START[MF_VR_P + i]) m->exact_steps = 0;
    if (MF_NMODES > 1) {
        double seed = m->v[MF_VR_SEED];
        m->rng = (unsigned long long)(seed < 0 ? -seed : seed) * 0x2545F4914F6CDD1DULL + 1ULL;
        m->v[MF_VR_THETA] = mf_draw(m, MF_PI0);
    }
    m->initialized = 1;
}

/* casadi arguments (t, xc, xd, u, p) taken from v, except xc which may be a stage value */
static void mf_args(mf_core *m, const double *xc) {
    m->arg[0] = &m->v[0];
    m->arg[1] = xc;
    m->arg[2] = &m->v[MF_VR_XD];
    m->arg[3] = &m->v[MF_VR_U];
    m->arg[4] = &m->v[MF_VR_P];
}

int mf_core_outputs(mf_core *m) {
    mf_args(m, &m->v[MF_VR_X]);
    m->res[0] = &m->v[MF_VR_Y];
    return mf_out(m->arg, m->res, m->iw, m->w, 0);
}

/* the discrete update xd+ = update(t, xc, xd, u) from the current values, into xd_next (model exchange:
 * computed at the sample event t_k, applied at t_{k+1}, as the co-simulation step does) */
int mf_core_sample(mf_core *m) {
    if (MF_NXD == 0) return 0;
    mf_args(m, &m->v[MF_VR_X]);
    m->res[0] = m->xd_next;
    return mf_update(m->arg, m->res, m->iw, m->w, 0);
}

int mf_core_derivatives(mf_core *m) {
    mf_args(m, &m->v[MF_VR_X]);
    m->res[0] = &m->v[MF_VR_DX];
    return mf_deriv(m->arg, m->res, m->iw, m->w, 0);
}

static int mf_f(mf_core *m, double t, const double *x, double *dx) {
    double t_saved = m->v[0];
    int rc;
    m->v[0] = t;
    mf_args(m, x);
    m->res[0] = dx;
    rc = mf_deriv(m->arg, m->res, m->iw, m->w, 0);
    m->v[0] = t_saved;
    return rc;
}

/* one classical Runge–Kutta step of length dt, inputs and discrete states held */
static int mf_rk4(mf_core *m, double t, double dt) {
    double *x = &m->v[MF_VR_X];
    int n = MF_NX;
    if (mf_f(m, t, x, m->k1)) return -1;
    for (int i = 0; i < n; i++) m->xk[i] = x[i] + 0.5 * dt * m->k1[i];
    if (mf_f(m, t + 0.5 * dt, m->xk, m->k2)) return -1;
    for (int i = 0; i < n; i++) m->xk[i] = x[i] + 0.5 * dt * m->k2[i];
    if (mf_f(m, t + 0.5 * dt, m->xk, m->k3)) return -1;
    for (int i = 0; i < n; i++) m->xk[i] = x[i] + dt * m->k3[i];
    if (mf_f(m, t + dt, m->xk, m->k4)) return -1;
    for (int i = 0; i < n; i++) x[i] += dt / 6.0 * (m->k1[i] + 2.0 * m->k2[i] + 2.0 * m->k3[i] + m->k4[i]);
    return 0;
}

/* exact zero-order-hold step over the export step h: x+ = Φ x + Γu u + Γd xd + γ0 */
static void mf_zoh(mf_core *m) {
    const double *x = &m->v[MF_VR_X], *u = &m->v[MF_VR_U], *xd = &m->v[MF_VR_XD];
    for (int i = 0; i < MF_NX; i++) {
        double s = MF_G0[i];
        for (int j = 0; j < MF_NX; j++) s += MF_PHI[i * MF_NX_ALLOC + j] * x[j];
        for (int j = 0; j < MF_NU; j++) s += MF_GU[i * MF_NU_ALLOC + j] * u[j];
        for (int j = 0; j < MF_NXD; j++) s += MF_GD[i * MF_NXD_ALLOC + j] * xd[j];
        m->xk[i] = s;
    }
    memcpy(&m->v[MF_VR_X], m->xk, sizeof(double) * MF_NX);
}

/* one sub-step of length dt from t: discrete update (from the values at t), then the continuous part */
static int mf_substep(mf_core *m, double t, double dt, int exact) {
    if (MF_NXD > 0) {
        mf_args(m, &m->v[MF_VR_X]);
        m->res[0] = m->xd_next;
        if (mf_update(m->arg, m->res, m->iw, m->w, 0)) return -1;
    }
    if (MF_NX > 0) {
        if (exact) {
            mf_zoh(m);
        } else {
            double h = dt / MF_RK4_SUBSTEPS;
            for (int k = 0; k < MF_RK4_SUBSTEPS; k++)
                if (mf_rk4(m, t + k * h, h)) return -1;
        }
    }
    if (MF_NXD > 0) memcpy(&m->v[MF_VR_XD], m->xd_next, sizeof(double) * MF_NXD);
    if (MF_NMODES > 1) m->v[MF_VR_THETA] = mf_draw(m, &MF_PMODE[(int)m->v[MF_VR_THETA] * MF_NMODES]);
    return 0;
}

int mf_core_step(mf_core *m, double t, double H) {
    double ratio = H / MF_H;
    long n = lround(ratio);
    int on_grid = n >= 1 && fabs(ratio - (double)n) <= 1e-9 * (ratio > 1.0 ? ratio : 1.0);
    if (!on_grid) {
        /* off the export grid: equal RK4 sub-steps no longer than h (discrete states
         * still update once per sub-step, so only multiples of h keep them exact) */
        if (MF_NXD > 0) return -2;
        n = (long)ceil(ratio - 1e-9);
        if (n < 1) n = 1;
    }
    double dt = H / (double)n;
    /* parameters are tunable: Φ, Γ hold only while they equal their export values (checked every step) */
    if (MF_LTI) {
        m->exact_steps = 1;
        for (int i = 0; i < MF_NP; i++)
            if (m->v[MF_VR_P + i] != MF_START[MF_VR_P + i]) m->exact_steps = 0;
    }
    int exact = on_grid && m->exact_steps;
    for (long k = 0; k < n; k++)
        if (mf_substep(m, t + k * dt, dt, exact)) return -1;
    m->v[0] = t + H;
    return 0;
}

int mf_core_valid_vr(unsigned int vr) { return vr < MF_NV; }

int mf_core_settable(unsigned int vr, int initializing) {
    if (vr >= MF_VR_U && vr < MF_VR_U + MF_NU) return 1;                 /* inputs */
    if (vr >= MF_VR_P && vr < MF_VR_P + MF_NP) return 1;                 /* parameters: tunable */
    if (!initializing) return 0;
    if (MF_NMODES > 1 && vr == MF_VR_THETA) return 0;                     /* drawn, not set */
    if (vr >= MF_VR_P && vr < MF_VR_P + MF_NP) return 1;                 /* parameters */
    if (MF_NMODES > 1 && vr == MF_VR_SEED) return 1;
    if (vr >= MF_VR_X && vr < MF_VR_X + MF_NX) return 1;                 /* state start values */
    if (vr >= MF_VR_XD && vr < MF_VR_XD + MF_NXD) return 1;
    return 0;
}

/* rows of the Jacobian: derivatives then outputs; columns: states then inputs */
static int mf_row(unsigned int vr) {
    if (vr >= MF_VR_DX && vr < MF_VR_DX + MF_NX) return (int)(vr - MF_VR_DX);
    if (vr >= MF_VR_Y && vr < MF_VR_Y + MF_NY) return MF_NX + (int)(vr - MF_VR_Y);
    return -1;
}

static int mf_col(unsigned int vr) {
    if (vr >= MF_VR_X && vr < MF_VR_X + MF_NX) return (int)(vr - MF_VR_X);
    if (vr >= MF_VR_U && vr < MF_VR_U + MF_NU) return MF_NX + (int)(vr - MF_VR_U);
    return -1;
}

int mf_core_directional(mf_core *m, const unsigned int *unknowns, size_t n_unknowns,
                        const unsigned int *knowns, size_t n_knowns, const double *seed, double *sensitivity) {
    const int rows = MF_NX + MF_NY;
    mf_args(m, &m->v[MF_VR_X]);
    m->res[0] = m->jac;
    if (mf_jac(m->arg, m->res, m->iw, m->w, 0)) return -1;
    for (size_t i = 0; i < n_unknowns; i++) {
        int r = mf_row(unknowns[i]);
        if (r < 0) return -1;
        double s = 0.0;
        for (size_t j = 0; j < n_knowns; j++) {
            int c = mf_col(knowns[j]);
            if (c < 0) return -1;
            s += m->jac[(size_t)c * rows + r] * seed[j];   /* casadi stores dense matrices by column */
        }
        sensitivity[i] = s;
    }
    return 0;
}
