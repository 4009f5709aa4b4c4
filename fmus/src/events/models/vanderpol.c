/*
 * Van der Pol oscillator, the benchmark model: x0' = x1,
 * x1' = mu (1 - x0^2) x1 - x0; both states are outputs.
 */
#include <math.h>

#include "event_model.h"

enum { X0, X1, DER_X0, DER_X1, MU, N_VALUES };

static const ValueSlot SLOTS[] = {
    {0, X0, 1, 0}, {1, X1, 1, 0}, {2, DER_X0, 1, 0}, {3, DER_X1, 1, 0}, {4, MU, 1, 1},
};

static void start(double *v)
{
    v[X0] = 2.0;
    v[X1] = 0.0;
    v[MU] = 1.0;
}

static void compute(double *v, double t)
{
    v[DER_X0] = v[X1];
    v[DER_X1] = v[MU] * (1.0 - v[X0] * v[X0]) * v[X1] - v[X0];
}

static void indicators(const double *v, double t, double *z) {}

static double event(double *v, double t, int *states_changed, int *terminate)
{
    *states_changed = 0;
    *terminate = 0;
    return INFINITY;
}

const EventModel MODEL = {"VanDerPol", MODEL_TOKEN, N_VALUES, 2, 0, sizeof(SLOTS) / sizeof(SLOTS[0]), SLOTS,
                          start, compute, indicators, event};
