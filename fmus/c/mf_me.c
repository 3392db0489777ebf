/* meshflight's compiled integrator for model-exchange FMUs (fmus/fastme.py), with or without event indicators:
 * Dormand-Prince 5(4) with the error control of Hairer, Norsett and Wanner (Solving ODEs I, II.4, the
 * "DOPRI5" of their codes: FSAL, safety 0.9, step ratio in [0.2, 10]) and its continuous extension of
 * order 4 (II.6) for the root location, calling the FMU's own GetContinuousStates / SetTime /
 * SetContinuousStates / GetDerivatives / GetEventIndicators and, after every accepted step,
 * CompletedIntegratorStep through its function pointers.  Integrates x from *t to t_end with the inputs held.
 *
 * State events (nz > 0): after every accepted step the indicators are read at its end; an indicator whose
 * sign (taken at the start, an indicator at zero taking the sign it leaves with) has changed is a state
 * event.  It is located by bisection on the step's continuous extension to a bracket of width
 * event_tol * max(1, |t|); the integration stops at the bracket's right end (the first time at which the
 * indicator has changed sign), with the FMU set there (flags[4] = 1).  With check_last, the signs passed
 * in are those of the end of the previous communication step: an indicator whose sign differs at the
 * start is an event at the start (flags[5] = 1, nothing integrated).  On return sign[] holds the signs
 * the next step must compare against.
 *
 * Without continuous states (n = 0; the indicators depend on time or on the held inputs) each segment is one
 * step to t_end: no state is set or read, the indicators are compared at its end and a crossing is located
 * by the same bisection in time, and CompletedIntegratorStep is called after it as after any step.
 *
 * Returns early after the accepted step at which the FMU asks for event mode (flags[0] = 1) or termination
 * (flags[1] = 1).  Returns 0, -1 for a failed FMI call (flags[2] = which: 0 SetTime, 1 SetContinuousStates,
 * 2 GetDerivatives, 3 CompletedIntegratorStep, 4 GetEventIndicators, 5 GetContinuousStates;
 * flags[3] = status), -2 when the step size underflows. */
#include <math.h>
#include <stddef.h>

typedef int (*set_time_t)(void *, double);
typedef int (*set_x_t)(void *, const double *, size_t);
typedef int (*get_v_t)(void *, double *, size_t);
typedef int (*completed2_t)(void *, int, int *, int *);
typedef int (*completed3_t)(void *, _Bool, _Bool *, _Bool *);

typedef struct {
    int version;
    void *c;
    set_time_t set_time;
    set_x_t set_x;
    get_v_t get_dx;
    void *completed;
    get_v_t get_z;
    get_v_t get_x;
} mf_me;

#define MF_EXPORT __attribute__((visibility("default")))
#define FAIL(which, st) do { flags[2] = (which); flags[3] = (st); return -1; } while (0)

static int at(const mf_me *m, double t, const double *x, long n, int *flags) {
    int st;
    if ((st = m->set_time(m->c, t)) > 1) FAIL(0, st);
    if (n > 0 && (st = m->set_x(m->c, x, (size_t)n)) > 1) FAIL(1, st);
    return 0;
}

static int f(const mf_me *m, double t, const double *x, double *dx, long n, int *flags) {
    int st;
    if (at(m, t, x, n, flags)) return -1;
    if (n > 0 && (st = m->get_dx(m->c, dx, (size_t)n)) > 1) FAIL(2, st);
    return 0;
}

static int indicators(const mf_me *m, double *z, long nz, int *flags) {
    int st;
    if ((st = m->get_z(m->c, z, (size_t)nz)) > 1) FAIL(4, st);
    return 0;
}

static double sgn(double v) { return v > 0.0 ? 1.0 : (v < 0.0 ? -1.0 : 0.0); }

/* crossed[i]: indicator i, of sign s != 0 at the step's start, has z * s <= 0 at its end; whether any has */
static int any_crossed(const double *z, const double *s, long nz, int *crossed) {
    int any = 0;
    for (long i = 0; i < nz; i++) {
        crossed[i] = s[i] != 0.0 && z[i] * s[i] <= 0.0;
        any |= crossed[i];
    }
    return any;
}

/* the order-4 continuous extension of the step (t0, x0) -> (t0 + h, x1) with stages k[0..6], at t */
static void dense(long n, double t0, double h, const double *x0, const double *x1, double *const *k, double t,
                  double *y) {
    static const double d1 = -12715105075.0 / 11282082432.0, d3 = 87487479700.0 / 32700410799.0,
        d4 = -10690763975.0 / 1880347072.0, d5 = 701980252875.0 / 199316789632.0,
        d6 = -1453857185.0 / 822651844.0, d7 = 69997945.0 / 29380423.0;
    double th = (t - t0) / h, th1 = 1.0 - th;
    for (long i = 0; i < n; i++) {
        double dy = x1[i] - x0[i], b = h * k[0][i] - dy, r4 = dy - h * k[6][i] - b;
        double r5 = h * (d1 * k[0][i] + d3 * k[2][i] + d4 * k[3][i] + d5 * k[4][i] + d6 * k[5][i] + d7 * k[6][i]);
        y[i] = x0[i] + th * (dy + th1 * (b + th * (r4 + th1 * r5)));
    }
}

/* one Dormand-Prince attempt from (tt, x) with k[0] = f(tt, x): stages k[1..6], xn, the scaled error */
static int attempt(const mf_me *m, long n, const double *x, double tt, double h, double t_next, double *const *k,
                   double *y, double *xn, double rtol, double atol, double *err_out, int *flags) {
    static const double c2 = 1.0 / 5, c3 = 3.0 / 10, c4 = 4.0 / 5, c5 = 8.0 / 9;
    static const double a21 = 1.0 / 5, a31 = 3.0 / 40, a32 = 9.0 / 40, a41 = 44.0 / 45, a42 = -56.0 / 15,
        a43 = 32.0 / 9, a51 = 19372.0 / 6561, a52 = -25360.0 / 2187, a53 = 64448.0 / 6561, a54 = -212.0 / 729,
        a61 = 9017.0 / 3168, a62 = -355.0 / 33, a63 = 46732.0 / 5247, a64 = 49.0 / 176, a65 = -5103.0 / 18656,
        a71 = 35.0 / 384, a73 = 500.0 / 1113, a74 = 125.0 / 192, a75 = -2187.0 / 6784, a76 = 11.0 / 84;
    static const double e1 = 71.0 / 57600, e3 = -71.0 / 16695, e4 = 71.0 / 1920, e5 = -17253.0 / 339200,
        e6 = 22.0 / 525, e7 = -1.0 / 40;
    double *k1 = k[0], *k2 = k[1], *k3 = k[2], *k4 = k[3], *k5 = k[4], *k6 = k[5], *k7 = k[6];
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
    if (f(m, t_next, xn, k7, n, flags)) return -1;
    double err = 0.0;
    for (long i = 0; i < n; i++) {
        double e = h * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] + e7 * k7[i]);
        double sc = atol + rtol * (fabs(x[i]) > fabs(xn[i]) ? fabs(x[i]) : fabs(xn[i]));
        err += (e / sc) * (e / sc);
    }
    *err_out = n > 0 ? sqrt(err / n) : 0.0;
    return 0;
}

static int completed(const mf_me *m, int *flags) {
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
    if (st > 1) FAIL(3, st);
    return 0;
}

/* the state event inside the accepted step (tt, x) -> (tn, xn): bisection on the continuous extension
 * among the crossed indicators, the FMU left at the bracket's right end, whose states go to x */
static int locate(const mf_me *m, long n, long nz, double tt, double h, double tn, double *x, const double *xn,
                  double *const *k, double *y, double *z, const double *sign, int *crossed, double event_tol,
                  double *t_event, int *flags) {
    double ta = tt, tb = tn, tol = event_tol * (fabs(tn) > 1.0 ? fabs(tn) : 1.0);
    while (tb - ta > tol) {
        double tm = 0.5 * (ta + tb);
        dense(n, tt, h, x, xn, k, tm, y);
        if (at(m, tm, y, n, flags) || indicators(m, z, nz, flags)) return -1;
        int hit = 0;
        for (long i = 0; i < nz; i++) hit |= crossed[i] && z[i] * sign[i] <= 0.0;
        if (hit) tb = tm; else ta = tm;
    }
    dense(n, tt, h, x, xn, k, tb, y);
    if (at(m, tb, y, n, flags)) return -1;
    for (long i = 0; i < n; i++) x[i] = y[i];
    *t_event = tb;
    return 0;
}

/* work: 9 n + nz doubles, crossed: nz ints; flags: 6 ints (see above) */
MF_EXPORT int mf_me_integrate(const mf_me *m, long n, long nz, double *x, double *t, double t_end, double rtol,
                              double atol, double event_tol, double *h_io, double *sign, int read_x,
                              int check_last, double *work, int *crossed, int *flags) {
    double *k[7], *y = work + 7 * n, *xn = work + 8 * n, *z = work + 9 * n;
    for (int j = 0; j < 7; j++) k[j] = work + j * n;
    double h = *h_io, tt = *t;
    int st;
    for (int j = 0; j < 6; j++) flags[j] = 0;
    if (read_x && n > 0 && (st = m->get_x(m->c, x, (size_t)n)) > 1) FAIL(5, st);
    if (f(m, tt, x, k[0], n, flags)) return -1;
    if (nz > 0) {
        if (indicators(m, z, nz, flags)) return -1;
        if (check_last) {                 /* a sign change across the communication point: an event at *t */
            for (long i = 0; i < nz; i++)
                if (sign[i] != 0.0 && z[i] * sign[i] < 0.0) { flags[5] = 1; return 0; }
        }
        for (long i = 0; i < nz; i++) sign[i] = sgn(z[i]);
    }
    if (n == 0) h = t_end - tt;           /* no states: one step per segment, the indicators read at its end */
    else if (h <= 0.0) {                  /* first step: Hairer's guess from |x| and |f| */
        double d0 = 0.0, d1 = 0.0;
        for (long i = 0; i < n; i++) {
            double sc = atol + rtol * fabs(x[i]);
            d0 += (x[i] / sc) * (x[i] / sc);
            d1 += (k[0][i] / sc) * (k[0][i] / sc);
        }
        d0 = sqrt(d0 / n); d1 = sqrt(d1 / n);
        h = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    }
    double hs = h;                        /* the step proposed before cutting the last one to t_end */
    while (tt < t_end) {
        int last = 0;
        double err;
        hs = h;
        if (tt + h >= t_end - 1e-13 * fabs(t_end)) { h = t_end - tt; last = 1; }
        if (h < 1e-14 * (fabs(tt) > 1.0 ? fabs(tt) : 1.0)) return -2;
        double tn = last ? t_end : tt + h;
        if (attempt(m, n, x, tt, h, tn, k, y, xn, rtol, atol, &err, flags)) return -1;
        double fac = err > 0.0 ? 0.9 * pow(err, -0.2) : 10.0;
        fac = fac < 0.2 ? 0.2 : (fac > 10.0 ? 10.0 : fac);
        if (err > 1.0) { h *= fac; continue; }
        /* accepted: the FMU is at (tn, xn) from the last right-hand side */
        if (nz > 0) {
            if (indicators(m, z, nz, flags)) return -1;
            if (any_crossed(z, sign, nz, crossed)) {
                *h_io = h;
                if (locate(m, n, nz, tt, h, tn, x, xn, k, y, z, sign, crossed, event_tol, t, flags)) return -1;
                flags[4] = 1;
                return 0;
            }
            for (long i = 0; i < nz; i++) if (sign[i] == 0.0) sign[i] = sgn(z[i]);
        }
        tt = tn;
        for (long i = 0; i < n; i++) { x[i] = xn[i]; k[0][i] = k[6][i]; }
        if (completed(m, flags)) return -1;
        *t = tt;
        h = last ? hs : h * fac;
        *h_io = h;
        if (flags[0] || flags[1]) return 0;
    }
    *t = tt;
    return 0;
}
