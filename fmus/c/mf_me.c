/* meshflight's compiled integrator for model-exchange FMUs without event indicators (fmus/fastme.py):
 * Dormand-Prince 5(4) with the error control of Hairer, Norsett and Wanner (Solving ODEs I, II.4, the
 * "DOPRI5" of their codes: FSAL, safety 0.9, step ratio in [0.2, 10]), calling the FMU's own
 * SetTime / SetContinuousStates / GetDerivatives and, after every accepted step, CompletedIntegratorStep
 * through its function pointers.  Integrates x from *t to t_end with the inputs held; returns early after
 * the accepted step at which the FMU asks for event mode (flags[0] = 1) or termination (flags[1] = 1).
 * Returns 0, -1 for a failed FMI call (flags[2] = which: 0 SetTime, 1 SetContinuousStates,
 * 2 GetDerivatives, 3 CompletedIntegratorStep; flags[3] = status), -2 when the step size underflows. */
#include <math.h>
#include <stddef.h>

typedef int (*set_time_t)(void *, double);
typedef int (*set_x_t)(void *, const double *, size_t);
typedef int (*get_dx_t)(void *, double *, size_t);
typedef int (*completed2_t)(void *, int, int *, int *);
typedef int (*completed3_t)(void *, _Bool, _Bool *, _Bool *);

typedef struct {
    int version;
    void *c;
    set_time_t set_time;
    set_x_t set_x;
    get_dx_t get_dx;
    void *completed;
} mf_me;

#define MF_EXPORT __attribute__((visibility("default")))

static int f(const mf_me *m, double t, const double *x, double *dx, long n, int *flags) {
    int st;
    if ((st = m->set_time(m->c, t)) > 1) { flags[2] = 0; flags[3] = st; return -1; }
    if ((st = m->set_x(m->c, x, (size_t)n)) > 1) { flags[2] = 1; flags[3] = st; return -1; }
    if ((st = m->get_dx(m->c, dx, (size_t)n)) > 1) { flags[2] = 2; flags[3] = st; return -1; }
    return 0;
}

/* work: 9 n doubles */
MF_EXPORT int mf_me_integrate(const mf_me *m, long n, double *x, double *t, double t_end, double rtol,
                              double atol, double *h_io, double *work, int *flags) {
    static const double c2 = 1.0 / 5, c3 = 3.0 / 10, c4 = 4.0 / 5, c5 = 8.0 / 9;
    static const double a21 = 1.0 / 5, a31 = 3.0 / 40, a32 = 9.0 / 40, a41 = 44.0 / 45, a42 = -56.0 / 15,
        a43 = 32.0 / 9, a51 = 19372.0 / 6561, a52 = -25360.0 / 2187, a53 = 64448.0 / 6561, a54 = -212.0 / 729,
        a61 = 9017.0 / 3168, a62 = -355.0 / 33, a63 = 46732.0 / 5247, a64 = 49.0 / 176, a65 = -5103.0 / 18656,
        a71 = 35.0 / 384, a73 = 500.0 / 1113, a74 = 125.0 / 192, a75 = -2187.0 / 6784, a76 = 11.0 / 84;
    static const double e1 = 71.0 / 57600, e3 = -71.0 / 16695, e4 = 71.0 / 1920, e5 = -17253.0 / 339200,
        e6 = 22.0 / 525, e7 = -1.0 / 40;
    double *k1 = work, *k2 = work + n, *k3 = work + 2 * n, *k4 = work + 3 * n, *k5 = work + 4 * n,
        *k6 = work + 5 * n, *k7 = work + 6 * n, *y = work + 7 * n, *xn = work + 8 * n;
    double h = *h_io, tt = *t;
    flags[0] = flags[1] = 0;
    if (f(m, tt, x, k1, n, flags)) return -1;
    if (h <= 0.0) {                       /* first step: Hairer's guess from |x| and |f| */
        double d0 = 0.0, d1 = 0.0;
        for (long i = 0; i < n; i++) {
            double sc = atol + rtol * fabs(x[i]);
            d0 += (x[i] / sc) * (x[i] / sc);
            d1 += (k1[i] / sc) * (k1[i] / sc);
        }
        d0 = sqrt(d0 / n); d1 = sqrt(d1 / n);
        h = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    }
    double hs = h;                        /* the step proposed before cutting the last one to t_end */
    while (tt < t_end) {
        int last = 0;
        hs = h;
        if (tt + h >= t_end - 1e-13 * fabs(t_end)) { h = t_end - tt; last = 1; }
        if (h < 1e-14 * (fabs(tt) > 1.0 ? fabs(tt) : 1.0)) return -2;
        for (long i = 0; i < n; i++) y[i] = x[i] + h * a21 * k1[i];
        if (f(m, tt + c2 * h, y, k2, n, flags)) return -1;
        for (long i = 0; i < n; i++) y[i] = x[i] + h * (a31 * k1[i] + a32 * k2[i]);
        if (f(m, tt + c3 * h, y, k3, n, flags)) return -1;
        for (long i = 0; i < n; i++) y[i] = x[i] + h * (a41 * k1[i] + a42 * k2[i] + a43 * k3[i]);
        if (f(m, tt + c4 * h, y, k4, n, flags)) return -1;
        for (long i = 0; i < n; i++) y[i] = x[i] + h * (a51 * k1[i] + a52 * k2[i] + a53 * k3[i] + a54 * k4[i]);
        if (f(m, tt + c5 * h, y, k5, n, flags)) return -1;
        for (long i = 0; i < n; i++)
            y[i] = x[i] + h * (a61 * k1[i] + a62 * k2[i] + a63 * k3[i] + a64 * k4[i] + a65 * k5[i]);
        if (f(m, tt + h, y, k6, n, flags)) return -1;
        for (long i = 0; i < n; i++)
            xn[i] = x[i] + h * (a71 * k1[i] + a73 * k3[i] + a74 * k4[i] + a75 * k5[i] + a76 * k6[i]);
        if (f(m, last ? t_end : tt + h, xn, k7, n, flags)) return -1;
        double err = 0.0;
        for (long i = 0; i < n; i++) {
            double e = h * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] + e7 * k7[i]);
            double sc = atol + rtol * (fabs(x[i]) > fabs(xn[i]) ? fabs(x[i]) : fabs(xn[i]));
            err += (e / sc) * (e / sc);
        }
        err = sqrt(err / n);
        double fac = err > 0.0 ? 0.9 * pow(err, -0.2) : 10.0;
        fac = fac < 0.2 ? 0.2 : (fac > 10.0 ? 10.0 : fac);
        if (err <= 1.0) {                 /* accepted: the FMU is at (tt + h, xn) from the last call */
            tt = last ? t_end : tt + h;
            for (long i = 0; i < n; i++) { x[i] = xn[i]; k1[i] = k7[i]; }
            int st;
            if (m->version == 2) {
                int enter = 0, term = 0;
                st = ((completed2_t)m->completed)(m->c, 1, &enter, &term);
                flags[0] = enter; flags[1] = term;
            } else {
                _Bool enter = 0, term = 0;
                st = ((completed3_t)m->completed)(m->c, 1, &enter, &term);
                flags[0] = enter; flags[1] = term;
            }
            if (st > 1) { flags[2] = 3; flags[3] = st; return -1; }
            *t = tt;
            h = last ? hs : h * fac;
            *h_io = h;
            if (flags[0] || flags[1]) return 0;
        } else {
            h *= fac;
        }
    }
    *t = tt;
    return 0;
}
