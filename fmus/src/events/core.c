/* What the FMI 2.0 and 3.0 wrappers of the event test models share (see event_model.h). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "event_model.h"

EventInstance *event_new(const char *name, int co_simulation)
{
    EventInstance *inst = calloc(1, sizeof(EventInstance));
    if (!inst)
        return NULL;
    inst->v = calloc((size_t)MODEL.n_values, sizeof(double));
    inst->z = calloc((size_t)(MODEL.n_indicators + 1), sizeof(double));
    inst->name = malloc(strlen(name) + 1);
    if (!inst->v || !inst->z || !inst->name) {
        event_free(inst);
        return NULL;
    }
    strcpy(inst->name, name);
    inst->co_simulation = co_simulation;
    event_reset(inst);
    return inst;
}

void event_free(EventInstance *inst)
{
    if (!inst)
        return;
    free(inst->v);
    free(inst->z);
    free(inst->name);
    free(inst);
}

void event_reset(EventInstance *inst)
{
    MODEL.start(inst->v);
    inst->time = 0.0;
    inst->next_time = INFINITY;
    inst->terminated_by_model = 0;
    inst->last_successful_time = 0.0;
    inst->mode = MODE_INSTANTIATED;
}

void event_fail(EventInstance *inst, const char *text)
{
    if (inst->emit)
        inst->emit(inst, text);
}

const ValueSlot *event_slot(EventInstance *inst, unsigned int vr, const char *function)
{
    for (int i = 0; i < MODEL.n_slots; i++)
        if (MODEL.slots[i].vr == vr)
            return &MODEL.slots[i];
    event_fail(inst, function);
    return NULL;
}

void event_update(EventInstance *inst, int *states_changed, int *terminate, int *next_defined, double *next)
{
    inst->next_time = MODEL.event(inst->v, inst->time, states_changed, terminate);
    MODEL.compute(inst->v, inst->time);
    if (*terminate)
        inst->terminated_by_model = 1;
    *next_defined = isfinite(inst->next_time);
    *next = inst->next_time;
}

static void rk4(EventInstance *inst, double t, double h)
{
    int n = MODEL.n_states;
    double *v = inst->v, x0[16], k[4][16];
    static const double c[4] = {0.0, 0.5, 0.5, 1.0};
    memcpy(x0, v, (size_t)n * sizeof(double));
    for (int s = 0; s < 4; s++) {
        for (int i = 0; i < n; i++)
            v[i] = x0[i] + (s ? c[s] * h * k[s - 1][i] : 0.0);
        MODEL.compute(v, t + c[s] * h);
        for (int i = 0; i < n; i++)
            k[s][i] = v[n + i];
    }
    for (int i = 0; i < n; i++)
        v[i] = x0[i] + h / 6.0 * (k[0][i] + 2.0 * k[1][i] + 2.0 * k[2][i] + k[3][i]);
    MODEL.compute(v, t + h);
}

static int event_at(EventInstance *inst)
{
    int changed, terminate, defined;
    double next;
    do {
        event_update(inst, &changed, &terminate, &defined, &next);
    } while (!terminate && next <= inst->time);
    return terminate;
}

int event_do_step(EventInstance *inst, double t, double h)
{
    double end = t + h, *z_old = inst->z;
    double z_new[16];
    inst->time = t;
    MODEL.indicators(inst->v, t, z_old);
    while (inst->time < end - 1e-12 * (1.0 + fabs(end))) {
        double stop = fmin(end, inst->time + 1e-3);
        int time_event = inst->next_time <= stop + 1e-12 * (1.0 + fabs(stop));
        if (time_event)
            stop = inst->next_time;
        rk4(inst, inst->time, stop - inst->time);
        inst->time = stop;
        MODEL.indicators(inst->v, stop, z_new);
        int state_event = 0;
        for (int i = 0; i < MODEL.n_indicators; i++) {
            state_event |= (z_new[i] > 0) != (z_old[i] > 0);
            z_old[i] = z_new[i];
        }
        if ((time_event || state_event) && event_at(inst)) {
            inst->last_successful_time = stop;
            return 1;
        }
        MODEL.indicators(inst->v, stop, z_old);
    }
    inst->time = end;
    inst->last_successful_time = end;
    return 0;
}

void event_set_states(EventInstance *inst, const double *x, size_t n) { memcpy(inst->v, x, n * sizeof(double)); }

void event_get_states(const EventInstance *inst, double *x, size_t n) { memcpy(x, inst->v, n * sizeof(double)); }

void event_derivatives(EventInstance *inst, double *dx, size_t n)
{
    MODEL.compute(inst->v, inst->time);
    memcpy(dx, inst->v + MODEL.n_states, n * sizeof(double));
}

void event_indicators(const EventInstance *inst, double *z) { MODEL.indicators(inst->v, inst->time, z); }

void event_nominals(double *x, size_t n)
{
    for (size_t i = 0; i < n; i++)
        x[i] = 1.0;
}
