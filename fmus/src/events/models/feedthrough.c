/*
 * Feedthrough: every output is its input (y_i = u_i), for one input of every
 * FMI 3.0 numeric type, Boolean, Enumeration and a 2x3 Float64 array (value
 * references 0..12; the outputs are 100..112). The FMI 2.0 model uses the
 * Float64, Int32, Boolean and Enumeration ones. The inputs after the first
 * two Float ones are discrete: model exchange sets them in event mode only.
 */
#include <math.h>

#include "event_model.h"

#define N_SCALARS 12
#define ARRAY 6
#define N_INPUT_VALUES (N_SCALARS + ARRAY)

static const ValueSlot SLOTS[] = {
    {0, 0, 1, 1},   {1, 1, 1, 1},   {2, 2, 1, 2},   {3, 3, 1, 2},   {4, 4, 1, 2},   {5, 5, 1, 2},
    {6, 6, 1, 2},   {7, 7, 1, 2},   {8, 8, 1, 2},   {9, 9, 1, 2},   {10, 10, 1, 2}, {11, 11, 1, 2},
    {12, 12, ARRAY, 1},
    {100, 18, 1, 0}, {101, 19, 1, 0}, {102, 20, 1, 0}, {103, 21, 1, 0}, {104, 22, 1, 0}, {105, 23, 1, 0},
    {106, 24, 1, 0}, {107, 25, 1, 0}, {108, 26, 1, 0}, {109, 27, 1, 0}, {110, 28, 1, 0}, {111, 29, 1, 0},
    {112, 30, ARRAY, 0},
};

static void start(double *v)
{
    for (int i = 0; i < N_INPUT_VALUES; i++)
        v[i] = 0.0;
    v[11] = 1.0; /* the enumeration's first item */
    for (int i = 0; i < ARRAY; i++)
        v[12 + i] = i + 1.0;
}

static void compute(double *v, double t)
{
    for (int i = 0; i < N_INPUT_VALUES; i++)
        v[N_INPUT_VALUES + i] = v[i];
}

static void indicators(const double *v, double t, double *z) {}

static double event(double *v, double t, int *states_changed, int *terminate)
{
    *states_changed = 0;
    *terminate = 0;
    return INFINITY;
}

const EventModel MODEL = {"Feedthrough", MODEL_TOKEN, 2 * N_INPUT_VALUES, 0, 0, sizeof(SLOTS) / sizeof(SLOTS[0]),
                          SLOTS, start, compute, indicators, event};
