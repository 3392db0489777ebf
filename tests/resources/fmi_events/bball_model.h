/* The bouncing ball of the event fixtures, independent of the FMI version (bball.c: FMI 2, bball3.c: FMI 3).
 *
 *   der(h) = v,  der(v) = -g;   event indicator z = h;
 *   state event  h <= 0 and v < 0  ->  h = 0, v = -e v   (reinitialization, counted in n_bounce)
 *   time event   t = t_kick         ->  v = v + dv        (nextEventTime; off while t_kick >= 1e29)
 *   step events  step_events = 1    ->  completedIntegratorStep asks for event mode (counted in n_step)
 *
 * Value references: 0 h, 1 der(h), 2 v, 3 der(v), 4 g, 5 e, 6 t_kick, 7 dv, 8 step_events,
 * 9 n_bounce, 10 n_step.  Written for meshflight's tests.
 */
#include <stdlib.h>
#include <string.h>

#define NR 11
#define GUID "{8c4e810f-3df3-4a00-8276-176fa3c9f000}"

typedef struct {
    double r[NR];
    double time;
    int kicked, pending_step;
} Ball;

static void derivs(Ball *b) { b->r[1] = b->r[2]; b->r[3] = -b->r[4]; }

static Ball *ball_new(void) {
    Ball *b = (Ball *)calloc(1, sizeof(Ball));
    b->r[0] = 1.0; b->r[2] = 0.0; b->r[4] = 9.81; b->r[5] = 0.8; b->r[6] = 1e30; b->r[7] = 0.0;
    derivs(b);
    return b;
}

static int ball_get(Ball *b, const unsigned int vr[], size_t n, double v[]) {
    size_t i;
    derivs(b);
    for (i = 0; i < n; i++) { if (vr[i] >= NR) return 0; v[i] = b->r[vr[i]]; }
    return 1;
}

static int ball_set(Ball *b, const unsigned int vr[], size_t n, const double v[]) {
    size_t i;
    for (i = 0; i < n; i++) { if (vr[i] >= NR || vr[i] == 1 || vr[i] == 3) return 0; b->r[vr[i]] = v[i]; }
    return 1;
}

/* one pass of the event iteration; returns whether the continuous states changed */
static int ball_event(Ball *b, int *next_defined, double *next_time) {
    int changed = 0;
    if (!b->kicked && b->r[6] < 1e29 && b->time >= b->r[6] - 1e-12) {
        b->r[2] += b->r[7]; b->kicked = 1; changed = 1;
    }
    if (b->r[0] <= 0.0 && b->r[2] < 0.0) {
        b->r[0] = 0.0; b->r[2] = -b->r[5] * b->r[2]; b->r[9] += 1.0; changed = 1;
    }
    if (b->pending_step) { b->pending_step = 0; b->r[10] += 1.0; }
    *next_defined = !b->kicked && b->r[6] < 1e29;
    *next_time = b->r[6];
    derivs(b);
    return changed;
}

static int ball_completed_step(Ball *b) {
    int enter = b->r[8] > 0.5;
    if (enter) b->pending_step = 1;
    return enter;
}
