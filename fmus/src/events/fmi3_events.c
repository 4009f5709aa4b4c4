/*
 * FMI 3.0 model exchange and co-simulation for an event test model
 * (event_model.h). Values of every type are stored as doubles; an array
 * variable is one value reference with several values. Co-simulation has no
 * event mode: fmi3DoStep handles events inside the step and reports a
 * termination request with terminateSimulation and lastSuccessfulTime.
 * Every FMI 3.0 function is exported (fmpy loads them all); the ones this FMU
 * lacks (clocks, FMU states, derivatives, scheduled execution) return
 * fmi3Error.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "event_model.h"
#include "fmi3Functions.h"

static void emit3(void *p, const char *text)
{
    EventInstance *inst = p;
    fmi3LogMessageCallback logger = (fmi3LogMessageCallback)inst->logger;
    if (logger)
        logger(inst->environment, fmi3Error, "logStatusError", text);
}

#define CORE(c) ((EventInstance *)(c))

static fmi3Instance instantiate(fmi3String name, fmi3String token, fmi3InstanceEnvironment environment,
                                fmi3LogMessageCallback logger, int co_simulation)
{
    if (!token || strcmp(token, MODEL.token) != 0)
        return NULL;
    EventInstance *inst = event_new(name ? name : "", co_simulation);
    if (!inst)
        return NULL;
    inst->environment = environment;
    inst->logger = (void (*)(void))logger;
    inst->emit = emit3;
    return inst;
}

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cats[]) { return fmi3OK; }

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
                                          fmi3Boolean logging, fmi3InstanceEnvironment environment,
                                          fmi3LogMessageCallback logger)
{
    return instantiate(name, token, environment, logger, 0);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources,
                                         fmi3Boolean visible, fmi3Boolean logging, fmi3Boolean event_mode_used,
                                         fmi3Boolean early_return_allowed, const fmi3ValueReference required[],
                                         size_t n_required, fmi3InstanceEnvironment environment,
                                         fmi3LogMessageCallback logger, fmi3IntermediateUpdateCallback update)
{
    return instantiate(name, token, environment, logger, 1);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources,
                                               fmi3Boolean visible, fmi3Boolean logging,
                                               fmi3InstanceEnvironment environment, fmi3LogMessageCallback logger,
                                               fmi3ClockUpdateCallback clock_update,
                                               fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock)
{
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) { event_free(CORE(c)); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tol_defined, fmi3Float64 tol, fmi3Float64 t0,
                                       fmi3Boolean stop_defined, fmi3Float64 t1)
{
    CORE(c)->time = t0;
    CORE(c)->mode = MODE_INITIALIZATION;
    MODEL.compute(CORE(c)->v, t0);
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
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
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) { CORE(c)->mode = MODE_EVENT; return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { CORE(c)->mode = MODE_TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { event_reset(CORE(c)); return fmi3OK; }

/* Getters and setters of every numeric type: each value reference covers slot->count values. */
#define GETTER(fname, ftype, convert)                                                                        \
    fmi3Status fname(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, ftype value[], size_t n)    \
    {                                                                                                        \
        EventInstance *inst = CORE(c);                                                                       \
        size_t k = 0;                                                                                        \
        MODEL.compute(inst->v, inst->time);                                                                  \
        for (size_t i = 0; i < nvr; i++) {                                                                   \
            const ValueSlot *slot = event_slot(inst, vr[i], #fname ": unknown value reference");            \
            if (!slot)                                                                                       \
                return fmi3Error;                                                                            \
            for (int j = 0; j < slot->count && k < n; j++)                                                   \
                value[k++] = convert(inst->v[slot->offset + j]);                                             \
        }                                                                                                    \
        if (k != n) {                                                                                        \
            event_fail(inst, #fname ": wrong number of values");                                            \
            return fmi3Error;                                                                                \
        }                                                                                                    \
        return fmi3OK;                                                                                       \
    }
#define SETTER(fname, ftype)                                                                                 \
    fmi3Status fname(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const ftype value[], size_t n) \
    {                                                                                                        \
        EventInstance *inst = CORE(c);                                                                       \
        size_t k = 0;                                                                                        \
        for (size_t i = 0; i < nvr; i++) {                                                                   \
            const ValueSlot *slot = event_slot(inst, vr[i], #fname ": unknown value reference");            \
            if (!slot)                                                                                       \
                return fmi3Error;                                                                            \
            if (!slot->settable || (slot->settable == 2 && inst->mode == MODE_CONTINUOUS)) {                 \
                event_fail(inst, #fname ": variable cannot be set now");                                    \
                return fmi3Error;                                                                            \
            }                                                                                                \
            for (int j = 0; j < slot->count && k < n; j++)                                                   \
                inst->v[slot->offset + j] = (double)value[k++];                                              \
        }                                                                                                    \
        if (k != n) {                                                                                        \
            event_fail(inst, #fname ": wrong number of values");                                            \
            return fmi3Error;                                                                                \
        }                                                                                                    \
        return fmi3OK;                                                                                       \
    }
#define AS(type) (type)
#define AS_BOOL(x) ((x) != 0.0)
#define TYPED(name, type)                                                                                    \
    GETTER(fmi3Get##name, fmi3##name, AS(fmi3##name))                                                        \
    SETTER(fmi3Set##name, fmi3##name)
TYPED(Float64, fmi3Float64)
TYPED(Float32, fmi3Float32)
TYPED(Int8, fmi3Int8)
TYPED(UInt8, fmi3UInt8)
TYPED(Int16, fmi3Int16)
TYPED(UInt16, fmi3UInt16)
TYPED(Int32, fmi3Int32)
TYPED(UInt32, fmi3UInt32)
TYPED(Int64, fmi3Int64)
TYPED(UInt64, fmi3UInt64)
GETTER(fmi3GetBoolean, fmi3Boolean, AS_BOOL)
SETTER(fmi3SetBoolean, fmi3Boolean)

#define LACKING return fmi3Error
fmi3Status fmi3GetString(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3String v[], size_t n) { LACKING; }
fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3String v[], size_t n) { LACKING; }
fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t sizes[], fmi3Binary v[],
                         size_t n) { LACKING; }
fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const size_t sizes[],
                         const fmi3Binary v[], size_t n) { LACKING; }
fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Clock v[]) { LACKING; }
fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock v[]) { LACKING; }
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *n) { LACKING; }
fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent, size_t e1[],
                                       fmi3ValueReference independents[], size_t e2[], fmi3DependencyKind kinds[],
                                       size_t n) { LACKING; }
fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *s) { LACKING; }
fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState s) { LACKING; }
fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *s) { LACKING; }
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState s, size_t *size) { LACKING; }
fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t size) { LACKING; }
fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t size, fmi3FMUState *s) { LACKING; }
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu,
                                        const fmi3ValueReference k[], size_t nk, const fmi3Float64 seed[],
                                        size_t ns, fmi3Float64 sens[], size_t nsens) { LACKING; }
fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu,
                                    const fmi3ValueReference k[], size_t nk, const fmi3Float64 seed[], size_t ns,
                                    fmi3Float64 sens[], size_t nsens) { LACKING; }
fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) { LACKING; }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) { LACKING; }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[],
                                  fmi3IntervalQualifier q[]) { LACKING; }
fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 a[],
                                   fmi3UInt64 b[], fmi3IntervalQualifier q[]) { LACKING; }
fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[]) { LACKING; }
fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 a[],
                                fmi3UInt64 b[]) { LACKING; }
fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[]) { LACKING; }
fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 a[],
                                   const fmi3UInt64 b[]) { LACKING; }
fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[]) { LACKING; }
fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 a[],
                                const fmi3UInt64 b[]) { LACKING; }
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) { LACKING; }
fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 o[],
                                    fmi3Float64 v[], size_t n) { LACKING; }
fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock, fmi3Float64 t) { LACKING; }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need_update, fmi3Boolean *terminate,
                                    fmi3Boolean *nominals_changed, fmi3Boolean *values_changed,
                                    fmi3Boolean *next_defined, fmi3Float64 *next)
{
    int changed, stop, defined;
    double t;
    event_update(CORE(c), &changed, &stop, &defined, &t);
    *need_update = fmi3False;
    *terminate = stop != 0;
    *nominals_changed = fmi3False;
    *values_changed = changed != 0;
    *next_defined = defined != 0;
    *next = defined ? t : 0.0;
    return fmi3OK;
}

/* -- model exchange -- */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { CORE(c)->mode = MODE_CONTINUOUS; return fmi3OK; }

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean nosave, fmi3Boolean *event, fmi3Boolean *stop)
{
    *event = fmi3False;
    *stop = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { CORE(c)->time = t; return fmi3OK; }

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) { event_set_states(CORE(c), x, n); return fmi3OK; }
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t n) { event_derivatives(CORE(c), dx, n); return fmi3OK; }
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t n) { event_indicators(CORE(c), z); return fmi3OK; }
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { event_get_states(CORE(c), x, n); return fmi3OK; }
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { event_nominals(x, n); return fmi3OK; }

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) { *n = (size_t)MODEL.n_indicators; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) { *n = (size_t)MODEL.n_states; return fmi3OK; }

/* -- co-simulation -- */
fmi3Status fmi3EnterStepMode(fmi3Instance c) { CORE(c)->mode = MODE_STEP; return fmi3OK; }

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_prior, fmi3Boolean *event,
                      fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last)
{
    EventInstance *inst = CORE(c);
    if (inst->terminated_by_model) {
        event_fail(inst, "fmi3DoStep: the model asked to terminate");
        return fmi3Error;
    }
    *terminate = event_do_step(inst, t, h) != 0;
    *event = fmi3False;
    *early = fmi3False;
    *last = inst->last_successful_time;
    return fmi3OK;
}
