/*
 * Bouncing ball: h' = v, v' = -g; event indicator h; when h reaches 0
 * falling, v := -e v and h := DBL_MIN (so the indicator is positive again).
 * Between bounces the motion is an exact parabola, which RK4 integrates
 * exactly: the error of a run is the error of locating the bounces.
 */
#include <float.h>
#include <math.h>

#include "event_model.h"

enum { H, V, DER_H, DER_V, G, E, N_VALUES };

static const ValueSlot SLOTS[] = {
    {0, H, 1, 1}, {1, V, 1, 1}, {2, DER_H, 1, 0}, {3, DER_V, 1, 0}, {4, G, 1, 1}, {5, E, 1, 1},
};

static void start(double *v)
{
    v[H] = 1.0;
    v[V] = 0.0;
    v[G] = 9.81;
    v[E] = 0.7;
}

static void compute(double *v, double t)
{
    v[DER_H] = v[V];
    v[DER_V] = -v[G];
}

static void indicators(const double *v, double t, double *z)
{
    z[0] = v[H];
}

static double event(double *v, double t, int *states_changed, int *terminate)
{
    *terminate = 0;
    *states_changed = 0;
    if (v[H] <= 0.0 && v[V] < 0.0) {
        v[H] = DBL_MIN;
        v[V] = -v[E] * v[V];
        *states_changed = 1;
    }
    return INFINITY;
}

const EventModel MODEL = {"BouncingBall", MODEL_TOKEN, N_VALUES, 2, 1, sizeof(SLOTS) / sizeof(SLOTS[0]), SLOTS,
                          start, compute, indicators, event};
