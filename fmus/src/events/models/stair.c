/*
 * Stair: the integer output n counts the time events at t = period, 2 period,
 * ...; the state x integrates it (x' = n, x(0) = 0); at the n_stop-th event
 * the model asks to terminate the simulation.
 */
#include <math.h>

#include "event_model.h"

enum { X, DER_X, N, PERIOD, N_STOP, N_VALUES };

static const ValueSlot SLOTS[] = {
    {0, X, 1, 0}, {1, DER_X, 1, 0}, {2, N, 1, 0}, {3, PERIOD, 1, 1}, {4, N_STOP, 1, 1},
};

static void start(double *v)
{
    v[X] = 0.0;
    v[N] = 0.0;
    v[PERIOD] = 0.25;
    v[N_STOP] = 5.0;
}

static void compute(double *v, double t)
{
    v[DER_X] = v[N];
}

static void indicators(const double *v, double t, double *z) {}

static double event(double *v, double t, int *states_changed, int *terminate)
{
    double next = (v[N] + 1.0) * v[PERIOD];
    *states_changed = 0;
    if (t >= next - 1e-12 * (1.0 + fabs(t))) {
        v[N] += 1.0;
        next = (v[N] + 1.0) * v[PERIOD];
    }
    *terminate = v[N] >= v[N_STOP];
    return next;
}

const EventModel MODEL = {"Stair", MODEL_TOKEN, N_VALUES, 1, 0, sizeof(SLOTS) / sizeof(SLOTS[0]), SLOTS,
                          start, compute, indicators, event};
