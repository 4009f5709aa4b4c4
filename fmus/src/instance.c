/* FMI-version independent instance handling; see instance.h. */
#include "instance.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *const PHASE_NAMES[] = {"the instantiated state", "initialization mode", "step mode",
                                          "the terminated state", "the error state"};

Instance *instance_new(const char *name, EmitFunction emit, void *environment, void (*logger)(void))
{
    Instance *inst = calloc(1, sizeof *inst);
    if (inst) {
        inst->emit = emit;
        inst->environment = environment;
        inst->logger = logger;
        inst->name = malloc(strlen(name) + 1);
    }
    if (!inst || !inst->name || !plant_init(&inst->plant)) {
        if (inst) {
            Instance reporter = *inst;
            reporter.name = (char *)name;
            emit(&reporter, "instantiate: out of memory");
            free(inst->name);
            free(inst);
        }
        return NULL;
    }
    strcpy(inst->name, name);
    inst->phase = PHASE_INSTANTIATED;
    return inst;
}

void instance_free(Instance *inst)
{
    if (!inst)
        return;
    plant_free(&inst->plant);
    free(inst->name);
    free(inst);
}

int instance_fail(Instance *inst, const char *function, const char *format, ...)
{
    char text[1024];
    const int n = snprintf(text, sizeof text, "%s: ", function);
    va_list args;
    va_start(args, format);
    vsnprintf(text + n, sizeof text - (size_t)n, format, args);
    va_end(args);
    inst->emit(inst, text);
    return 0;
}

int instance_allowed(Instance *inst, const char *function, unsigned int phases)
{
    if (phases & IN(inst->phase))
        return 1;
    return instance_fail(inst, function, "may not be called in %s", PHASE_NAMES[inst->phase]);
}

int instance_get(Instance *inst, const char *function, unsigned int vr, VariableType type, const char *type_name,
                 double *value)
{
    char reason[256];
    if (type == TYPE_REAL && vr == VR_TIME) {
        *value = inst->plant.time;
        return 1;
    }
    const int index = plant_lookup(&inst->plant, vr, type, type_name, reason, sizeof reason);
    if (index < 0)
        return instance_fail(inst, function, "%s", reason);
    *value = inst->plant.v[index];
    return 1;
}

int instance_set(Instance *inst, const char *function, unsigned int vr, VariableType type, const char *type_name,
                 double value)
{
    char reason[256];
    const int index = plant_lookup(&inst->plant, vr, type, type_name, reason, sizeof reason);
    if (index < 0)
        return instance_fail(inst, function, "%s", reason);
    if (plant_may_set(&inst->plant, index, inst->phase == PHASE_STEP, reason, sizeof reason) ||
        plant_set(&inst->plant, index, value, reason, sizeof reason))
        return instance_fail(inst, function, "%s", reason);
    return 1;
}

int instance_no_variables(Instance *inst, const char *function, const char *type_name, const unsigned int vr[],
                          size_t nvr)
{
    if (nvr == 0)
        return 1;
    return instance_fail(inst, function, "%s has no %s variables (value reference %u)", MODEL.name, type_name, vr[0]);
}

int instance_check_count(Instance *inst, const char *function, size_t nvr, size_t nvalues)
{
    if (nvr == nvalues)
        return 1;
    return instance_fail(inst, function, "every variable is a scalar: %zu value references need %zu values, got %zu",
                         nvr, nvr, nvalues);
}

int instance_unsupported(Instance *inst, const char *function, const char *what)
{
    return instance_fail(inst, function, "%s is a co-simulation FMU without %s", MODEL.name, what);
}

void instance_reset(Instance *inst)
{
    plant_reset(&inst->plant);
    inst->phase = PHASE_INSTANTIATED;
}

void instance_enter_initialization(Instance *inst, double start_time)
{
    inst->plant.time = start_time;
    inst->phase = PHASE_INITIALIZATION;
}

void instance_exit_initialization(Instance *inst)
{
    plant_start(&inst->plant);
    inst->phase = PHASE_STEP;
}

int instance_do_step(Instance *inst, const char *function, double t, double h)
{
    if (!(h > 0))
        return instance_fail(inst, function, "the communication step size must be positive, got %g", h);
    if (!plant_do_step(&inst->plant, t, h)) {
        inst->phase = PHASE_ERROR;
        return instance_fail(inst, function, "the state of %s is not finite at t = %.17g", MODEL.name, t + h);
    }
    return 1;
}

size_t instance_state_size(const Instance *inst)
{
    return plant_snapshot_size(&inst->plant);
}

void *instance_get_state(Instance *inst, const char *function, void *state)
{
    double *snapshot = state ? state : malloc(plant_snapshot_size(&inst->plant));
    if (!snapshot) {
        instance_fail(inst, function, "out of memory");
        return NULL;
    }
    plant_save(&inst->plant, snapshot);
    return snapshot;
}

int instance_set_state(Instance *inst, const char *function, const void *state)
{
    if (!state)
        return instance_fail(inst, function, "the FMU state is NULL");
    plant_restore(&inst->plant, state);
    return 1;
}

int instance_serialize_state(Instance *inst, const char *function, const void *state, unsigned char *bytes,
                             size_t size)
{
    const size_t expected = plant_snapshot_size(&inst->plant);
    if (!state)
        return instance_fail(inst, function, "the FMU state is NULL");
    if (size != expected)
        return instance_fail(inst, function, "a serialized %s state has %zu bytes, got a buffer of %zu", MODEL.name,
                             expected, size);
    memcpy(bytes, state, size);
    return 1;
}

void *instance_deserialize_state(Instance *inst, const char *function, const unsigned char *bytes, size_t size,
                                 void *state)
{
    const size_t expected = plant_snapshot_size(&inst->plant);
    if (size != expected) {
        instance_fail(inst, function, "a serialized %s state has %zu bytes, got %zu", MODEL.name, expected, size);
        return NULL;
    }
    void *snapshot = state ? state : malloc(size);
    if (!snapshot) {
        instance_fail(inst, function, "out of memory");
        return NULL;
    }
    memcpy(snapshot, bytes, size);
    return snapshot;
}
