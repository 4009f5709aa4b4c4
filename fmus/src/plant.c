/*
 * The FMI-independent part of every plant FMU: values, parameter checks,
 * fixed-step RK4, snapshots.
 *
 * The RK4 step reproduces blocks/base.py rk4 operation for operation
 * (stages at x, x + (h/2)*k1, x + (h/2)*k2, x + h*k3, then
 * x + (h/6)*(k1 + 2*k2 + 2*k3 + k4) summed left to right) so that, built
 * without floating-point contraction (-ffp-contract=off), an FMU and the
 * native plant block give the same numbers up to the last bits of sin/cos.
 * The plants are time-invariant, so the stages need no time argument.
 */
#include "plant.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int plant_init(Plant *plant)
{
    const ModelInfo *m = &MODEL;
    plant->model = m;
    plant->v = calloc((size_t)m->n_variables, sizeof(double));
    plant->work = calloc((size_t)(5 * m->n_states), sizeof(double));
    if (!plant->v || !plant->work) {
        plant_free(plant);
        return 0;
    }
    plant_reset(plant);
    return 1;
}

void plant_free(Plant *plant)
{
    free(plant->v);
    free(plant->work);
    plant->v = NULL;
    plant->work = NULL;
}

void plant_reset(Plant *plant)
{
    const ModelInfo *m = plant->model;
    for (int i = 0; i < m->n_variables; i++)
        plant->v[i] = m->variables[i].start;
    for (int i = 0; i < m->n_states; i++)
        plant->v[m->first_output + i] = plant->v[m->first_initial_state + i];
    plant->time = 0.0;
    plant->started = 0;
}

int plant_lookup(const Plant *plant, unsigned int vr, VariableType type, const char *type_name, char *buf,
                 size_t size)
{
    const ModelInfo *m = plant->model;
    if (vr == VR_TIME) {
        snprintf(buf, size, "value reference %u is the independent variable time (a real that cannot be set)", vr);
        return -1;
    }
    if (vr - VR_OFFSET >= (unsigned int)m->n_variables) {
        snprintf(buf, size, "unknown value reference %u", vr);
        return -1;
    }
    const int index = (int)(vr - VR_OFFSET);
    if (m->variables[index].type != type) {
        snprintf(buf, size, "value reference %u is '%s', which is not a %s", vr, m->variables[index].name,
                 type_name);
        return -1;
    }
    return index;
}

const char *plant_may_set(const Plant *plant, int index, int initialized, char *buf, size_t size)
{
    const VariableInfo *var = &plant->model->variables[index];
    if (var->kind == KIND_OUTPUT) {
        snprintf(buf, size, "'%s' is an output and cannot be set", var->name);
        return buf;
    }
    if (initialized && var->variability == VARIABILITY_FIXED) {
        snprintf(buf, size, "'%s' is a fixed parameter and cannot be set after initialization", var->name);
        return buf;
    }
    return NULL;
}

const char *plant_set(Plant *plant, int index, double value, char *buf, size_t size)
{
    const ModelInfo *m = plant->model;
    const VariableInfo *var = &m->variables[index];
    if (var->kind == KIND_PARAMETER || var->kind == KIND_INITIAL_STATE) {
        if (!isfinite(value)) {
            snprintf(buf, size, "parameter '%s' must be finite, got %g", var->name, value);
            return buf;
        }
        if (var->check == CHECK_POSITIVE && !(value > 0)) {
            snprintf(buf, size, "parameter '%s' must be positive, got %g", var->name, value);
            return buf;
        }
        if (var->check == CHECK_NONNEGATIVE && !(value >= 0)) {
            snprintf(buf, size, "parameter '%s' must be nonnegative, got %g", var->name, value);
            return buf;
        }
    }
    plant->v[index] = value;
    if (var->kind == KIND_INITIAL_STATE && !plant->started)
        plant->v[m->first_output + (index - m->first_initial_state)] = value;
    return NULL;
}

void plant_start(Plant *plant)
{
    const ModelInfo *m = plant->model;
    memcpy(plant->v + m->first_output, plant->v + m->first_initial_state, (size_t)m->n_states * sizeof(double));
    plant->started = 1;
}

static void rk4_step(const ModelInfo *m, const double *v, double *x, double h, double *work)
{
    const int n = m->n_states;
    double *k1 = work, *k2 = work + n, *k3 = work + 2 * n, *k4 = work + 3 * n, *xt = work + 4 * n;
    int i;
    m->derivative(v, x, k1);
    for (i = 0; i < n; i++)
        xt[i] = x[i] + (h / 2) * k1[i];
    m->derivative(v, xt, k2);
    for (i = 0; i < n; i++)
        xt[i] = x[i] + (h / 2) * k2[i];
    m->derivative(v, xt, k3);
    for (i = 0; i < n; i++)
        xt[i] = x[i] + h * k3[i];
    m->derivative(v, xt, k4);
    for (i = 0; i < n; i++)
        x[i] = x[i] + (h / 6) * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
}

int plant_do_step(Plant *plant, double t, double h)
{
    const ModelInfo *m = plant->model;
    const int substeps = (int)plant->v[m->substeps];
    const double hs = h / substeps;
    double *x = plant->v + m->first_output;
    for (int i = 0; i < substeps; i++)
        rk4_step(m, plant->v, x, hs, plant->work);
    plant->time = t + h;
    for (int i = 0; i < m->n_states; i++)
        if (!isfinite(x[i]))
            return 0;
    return 1;
}

size_t plant_snapshot_size(const Plant *plant)
{
    return (size_t)(plant->model->n_variables + 2) * sizeof(double);
}

void plant_save(const Plant *plant, double *snapshot)
{
    snapshot[0] = plant->time;
    snapshot[1] = plant->started;
    memcpy(snapshot + 2, plant->v, (size_t)plant->model->n_variables * sizeof(double));
}

void plant_restore(Plant *plant, const double *snapshot)
{
    plant->time = snapshot[0];
    plant->started = snapshot[1] != 0;
    memcpy(plant->v, snapshot + 2, (size_t)plant->model->n_variables * sizeof(double));
}
