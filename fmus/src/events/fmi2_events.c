/*
 * FMI 2.0 model exchange and co-simulation for an event test model
 * (event_model.h). Values of every type are stored as doubles. A discrete
 * input (settable == 2) may only be set outside continuous-time mode, as the
 * standard says; a co-simulation step that reaches a termination request
 * returns fmi2Discard with fmi2Terminated and fmi2LastSuccessfulTime set.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "event_model.h"
#include "fmi2Functions.h"

/* The environment's callbacks live in inst->environment (a malloc'ed copy). */
static void emit2(void *p, const char *text)
{
    EventInstance *inst = p;
    const fmi2CallbackFunctions *cb = inst->environment;
    if (cb->logger)
        cb->logger(cb->componentEnvironment, inst->name, fmi2Error, "logStatusError", "%s", text);
}

#define CORE(c) ((EventInstance *)(c))

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) { return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *callbacks, fmi2Boolean visible, fmi2Boolean logging)
{
    if (!guid || strcmp(guid, MODEL.token) != 0)
        return NULL;
    EventInstance *inst = event_new(name ? name : "", type == fmi2CoSimulation);
    fmi2CallbackFunctions *cb = malloc(sizeof(fmi2CallbackFunctions));
    if (!inst || !cb) {
        event_free(inst);
        free(cb);
        return NULL;
    }
    *cb = *callbacks;
    inst->environment = cb;
    inst->emit = emit2;
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (!c)
        return;
    free(CORE(c)->environment);
    event_free(CORE(c));
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                               fmi2Real t1)
{
    CORE(c)->time = t0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    CORE(c)->mode = MODE_INITIALIZATION;
    MODEL.compute(CORE(c)->v, CORE(c)->time);
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    EventInstance *inst = CORE(c);
    if (inst->co_simulation) {
        int changed, terminate, defined;
        double next;
        event_update(inst, &changed, &terminate, &defined, &next);
        inst->mode = MODE_STEP;
    } else {
        inst->mode = MODE_EVENT;
    }
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { CORE(c)->mode = MODE_TERMINATED; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { event_reset(CORE(c)); return fmi2OK; }

/* Every getter and setter: look up each value reference, convert each value. */
#define GETTER(fname, ftype, convert)                                                                        \
    fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, ftype value[])             \
    {                                                                                                        \
        EventInstance *inst = CORE(c);                                                                       \
        MODEL.compute(inst->v, inst->time);                                                                  \
        for (size_t i = 0; i < nvr; i++) {                                                                   \
            const ValueSlot *slot = event_slot(inst, vr[i], #fname ": unknown value reference");            \
            if (!slot)                                                                                       \
                return fmi2Error;                                                                            \
            value[i] = convert(inst->v[slot->offset]);                                                       \
        }                                                                                                    \
        return fmi2OK;                                                                                       \
    }
#define SETTER(fname, ftype)                                                                                 \
    fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const ftype value[])       \
    {                                                                                                        \
        EventInstance *inst = CORE(c);                                                                       \
        for (size_t i = 0; i < nvr; i++) {                                                                   \
            const ValueSlot *slot = event_slot(inst, vr[i], #fname ": unknown value reference");            \
            if (!slot)                                                                                       \
                return fmi2Error;                                                                            \
            if (!slot->settable) {                                                                           \
                event_fail(inst, #fname ": variable cannot be set");                                        \
                return fmi2Error;                                                                            \
            }                                                                                                \
            if (slot->settable == 2 && inst->mode == MODE_CONTINUOUS) {                                      \
                event_fail(inst, #fname ": discrete input set in continuous-time mode");                    \
                return fmi2Error;                                                                            \
            }                                                                                                \
            inst->v[slot->offset] = (double)value[i];                                                        \
        }                                                                                                    \
        return fmi2OK;                                                                                       \
    }
#define AS_REAL(x) (x)
#define AS_INT(x) ((fmi2Integer)llround(x))
#define AS_BOOL(x) ((x) != 0.0 ? fmi2True : fmi2False)
GETTER(fmi2GetReal, fmi2Real, AS_REAL)
GETTER(fmi2GetInteger, fmi2Integer, AS_INT)
GETTER(fmi2GetBoolean, fmi2Boolean, AS_BOOL)
SETTER(fmi2SetReal, fmi2Real)
SETTER(fmi2SetInteger, fmi2Integer)
SETTER(fmi2SetBoolean, fmi2Boolean)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dz[],
                                        fmi2Real du[]) { return fmi2Error; }

/* -- model exchange -- */
fmi2Status fmi2EnterEventMode(fmi2Component c) { CORE(c)->mode = MODE_EVENT; return fmi2OK; }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    int changed, terminate, defined;
    double next;
    event_update(CORE(c), &changed, &terminate, &defined, &next);
    memset(info, 0, sizeof(*info));
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = terminate ? fmi2True : fmi2False;
    info->valuesOfContinuousStatesChanged = changed ? fmi2True : fmi2False;
    info->nextEventTimeDefined = defined ? fmi2True : fmi2False;
    info->nextEventTime = defined ? next : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { CORE(c)->mode = MODE_CONTINUOUS; return fmi2OK; }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean nosave, fmi2Boolean *event, fmi2Boolean *stop)
{
    *event = fmi2False;
    *stop = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { CORE(c)->time = t; return fmi2OK; }

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) { event_set_states(CORE(c), x, n); return fmi2OK; }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) { event_derivatives(CORE(c), dx, n); return fmi2OK; }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) { event_indicators(CORE(c), z); return fmi2OK; }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { event_get_states(CORE(c), x, n); return fmi2OK; }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { event_nominals(x, n); return fmi2OK; }

/* -- co-simulation -- */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) { return fmi2Error; }

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior)
{
    EventInstance *inst = CORE(c);
    if (inst->terminated_by_model) {
        event_fail(inst, "fmi2DoStep: the model asked to terminate");
        return fmi2Error;
    }
    return event_do_step(inst, t, h) ? fmi2Discard : fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) { return fmi2Discard; }

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    if (s != fmi2LastSuccessfulTime)
        return fmi2Discard;
    *value = CORE(c)->last_successful_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) { return fmi2Discard; }

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (s != fmi2Terminated)
        return fmi2Discard;
    *value = CORE(c)->terminated_by_model ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) { return fmi2Discard; }
