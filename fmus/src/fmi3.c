/*
 * FMI 3.0 co-simulation interface for any plant of plant.h (state machine
 * and checks in instance.c).
 *
 * Linked with instance.c, plant.c and one model file (which holds the
 * instantiation token of its modelDescription.xml). fmi3DoStep(t, h) runs `substeps` RK4 steps
 * of size h/substeps with the inputs held and always completes the step (no
 * event mode, no early return, no intermediate updates). Exit from
 * initialization mode goes straight to step mode. Errors always reach the
 * logger (whatever loggingOn says); there are no debug messages.
 *
 * Every FMI 3.0 function is exported: the model-exchange, scheduled-execution,
 * clock and event functions report that this FMU does not have them.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "instance.h"

static void emit(const Instance *inst, const char *text)
{
    const fmi3LogMessageCallback logger = (fmi3LogMessageCallback)inst->logger;
    if (logger)
        logger(inst->environment, fmi3Error, "logStatusError", text);
}

/* Declares `inst` and returns fmi3Error (reported) unless the call is allowed now. */
#define INSTANCE(instance, function, phases)                                                                 \
    Instance *inst = (Instance *)(instance);                                                                 \
    if (!inst || !instance_allowed(inst, function, phases))                                                  \
        return fmi3Error

#define STATUS(ok) ((ok) ? fmi3OK : fmi3Error)

const char *fmi3GetVersion(void)
{
    return fmi3Version;
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    INSTANCE(instance, "fmi3SetDebugLogging", ANY_PHASE);
    for (size_t i = 0; i < nCategories; i++)
        if (strcmp(categories[i], "logStatusError") != 0)
            return STATUS(instance_fail(inst, "fmi3SetDebugLogging",
                                        "unknown log category '%s' (the only one is logStatusError)", categories[i]));
    return fmi3OK;
}

/* Reports a failed instantiation through a stack instance that has the logger but no plant. */
static fmi3Instance refuse(fmi3String name, fmi3InstanceEnvironment environment, fmi3LogMessageCallback logMessage,
                           const char *reason)
{
    Instance reporter;
    memset(&reporter, 0, sizeof reporter);
    reporter.name = (char *)(name ? name : "");
    reporter.emit = emit;
    reporter.environment = environment;
    reporter.logger = (void (*)(void))logMessage;
    instance_fail(&reporter, "instantiate", "%s", reason);
    return NULL;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    return refuse(instanceName, instanceEnvironment, logMessage, "this is a co-simulation FMU (no model exchange)");
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    return refuse(instanceName, instanceEnvironment, logMessage,
                  "this is a co-simulation FMU (no scheduled execution)");
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    char reason[512];
    if (!instantiationToken || strcmp(instantiationToken, MODEL.guid) != 0) {
        snprintf(reason, sizeof reason, "the instantiation token %s does not match this binary's %s",
                 instantiationToken ? instantiationToken : "(null)", MODEL.guid);
        return refuse(instanceName, instanceEnvironment, logMessage, reason);
    }
    if (eventModeUsed)
        return refuse(instanceName, instanceEnvironment, logMessage, "this FMU has no event mode (hasEventMode=\"false\")");
    return instance_new(instanceName ? instanceName : "", emit, instanceEnvironment, (void (*)(void))logMessage);
}

void fmi3FreeInstance(fmi3Instance instance)
{
    instance_free((Instance *)instance);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    INSTANCE(instance, "fmi3EnterInitializationMode", IN(PHASE_INSTANTIATED));
    instance_enter_initialization(inst, startTime);
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    INSTANCE(instance, "fmi3ExitInitializationMode", IN(PHASE_INITIALIZATION));
    instance_exit_initialization(inst);
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    INSTANCE(instance, "fmi3EnterEventMode", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3EnterEventMode", "event mode"));
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    INSTANCE(instance, "fmi3Terminate", TERMINABLE);
    inst->phase = PHASE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    INSTANCE(instance, "fmi3Reset", ANY_PHASE);
    instance_reset(inst);
    return fmi3OK;
}

/* -- values ----------------------------------------------------------------------------------------- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues)
{
    INSTANCE(instance, "fmi3GetFloat64", READABLE);
    if (!instance_check_count(inst, "fmi3GetFloat64", nValueReferences, nValues))
        return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++)
        if (!instance_get(inst, "fmi3GetFloat64", valueReferences[i], TYPE_REAL, "Float64", &values[i]))
            return fmi3Error;
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues)
{
    INSTANCE(instance, "fmi3GetInt32", READABLE);
    if (!instance_check_count(inst, "fmi3GetInt32", nValueReferences, nValues))
        return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++) {
        double v;
        if (!instance_get(inst, "fmi3GetInt32", valueReferences[i], TYPE_INTEGER, "Int32", &v))
            return fmi3Error;
        values[i] = (fmi3Int32)v;
    }
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues)
{
    INSTANCE(instance, "fmi3GetBoolean", READABLE);
    if (!instance_check_count(inst, "fmi3GetBoolean", nValueReferences, nValues))
        return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++) {
        double v;
        if (!instance_get(inst, "fmi3GetBoolean", valueReferences[i], TYPE_BOOLEAN, "Boolean", &v))
            return fmi3Error;
        values[i] = v != 0;
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues)
{
    INSTANCE(instance, "fmi3SetFloat64", SETTABLE);
    if (!instance_check_count(inst, "fmi3SetFloat64", nValueReferences, nValues))
        return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++)
        if (!instance_set(inst, "fmi3SetFloat64", valueReferences[i], TYPE_REAL, "Float64", values[i]))
            return fmi3Error;
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues)
{
    INSTANCE(instance, "fmi3SetInt32", SETTABLE);
    if (!instance_check_count(inst, "fmi3SetInt32", nValueReferences, nValues))
        return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++)
        if (!instance_set(inst, "fmi3SetInt32", valueReferences[i], TYPE_INTEGER, "Int32", values[i]))
            return fmi3Error;
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues)
{
    INSTANCE(instance, "fmi3SetBoolean", SETTABLE);
    if (!instance_check_count(inst, "fmi3SetBoolean", nValueReferences, nValues))
        return fmi3Error;
    for (size_t i = 0; i < nValueReferences; i++)
        if (!instance_set(inst, "fmi3SetBoolean", valueReferences[i], TYPE_BOOLEAN, "Boolean", values[i] ? 1.0 : 0.0))
            return fmi3Error;
    return fmi3OK;
}

/* The value types no plant has: an empty request succeeds, any value reference is unknown. */
#define NO_VARIABLES(Type, GetArgs, SetArgs, phases_get, phases_set)                                          \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference valueReferences[],              \
                             size_t nValueReferences GetArgs)                                                 \
    {                                                                                                         \
        INSTANCE(instance, "fmi3Get" #Type, phases_get);                                                      \
        return STATUS(instance_no_variables(inst, "fmi3Get" #Type, #Type, valueReferences, nValueReferences)); \
    }                                                                                                         \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference valueReferences[],              \
                             size_t nValueReferences SetArgs)                                                 \
    {                                                                                                         \
        INSTANCE(instance, "fmi3Set" #Type, phases_set);                                                      \
        return STATUS(instance_no_variables(inst, "fmi3Set" #Type, #Type, valueReferences, nValueReferences)); \
    }

/* The parameter lists after nValueReferences start with a comma, which a macro argument cannot hold. */
#define COMMA ,
NO_VARIABLES(Float32, COMMA fmi3Float32 values[] COMMA size_t nValues,
             COMMA const fmi3Float32 values[] COMMA size_t nValues, READABLE, SETTABLE)
NO_VARIABLES(Int8, COMMA fmi3Int8 values[] COMMA size_t nValues, COMMA const fmi3Int8 values[] COMMA size_t nValues,
             READABLE, SETTABLE)
NO_VARIABLES(UInt8, COMMA fmi3UInt8 values[] COMMA size_t nValues, COMMA const fmi3UInt8 values[] COMMA size_t nValues,
             READABLE, SETTABLE)
NO_VARIABLES(Int16, COMMA fmi3Int16 values[] COMMA size_t nValues, COMMA const fmi3Int16 values[] COMMA size_t nValues,
             READABLE, SETTABLE)
NO_VARIABLES(UInt16, COMMA fmi3UInt16 values[] COMMA size_t nValues,
             COMMA const fmi3UInt16 values[] COMMA size_t nValues, READABLE, SETTABLE)
NO_VARIABLES(UInt32, COMMA fmi3UInt32 values[] COMMA size_t nValues,
             COMMA const fmi3UInt32 values[] COMMA size_t nValues, READABLE, SETTABLE)
NO_VARIABLES(Int64, COMMA fmi3Int64 values[] COMMA size_t nValues, COMMA const fmi3Int64 values[] COMMA size_t nValues,
             READABLE, SETTABLE)
NO_VARIABLES(UInt64, COMMA fmi3UInt64 values[] COMMA size_t nValues,
             COMMA const fmi3UInt64 values[] COMMA size_t nValues, READABLE, SETTABLE)
NO_VARIABLES(String, COMMA fmi3String values[] COMMA size_t nValues,
             COMMA const fmi3String values[] COMMA size_t nValues, READABLE, SETTABLE)
NO_VARIABLES(Binary, COMMA size_t valueSizes[] COMMA fmi3Binary values[] COMMA size_t nValues,
             COMMA const size_t valueSizes[] COMMA const fmi3Binary values[] COMMA size_t nValues, READABLE, SETTABLE)
NO_VARIABLES(Clock, COMMA fmi3Clock values[], COMMA const fmi3Clock values[], ANY_PHASE, ANY_PHASE)

/* -- variable dependencies, FMU state, derivatives ------------------------------------------------------ */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    INSTANCE(instance, "fmi3GetNumberOfVariableDependencies", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3GetNumberOfVariableDependencies",
                                       "per-element dependencies (see ModelStructure)"));
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    INSTANCE(instance, "fmi3GetVariableDependencies", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3GetVariableDependencies",
                                       "per-element dependencies (see ModelStructure)"));
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    INSTANCE(instance, "fmi3GetFMUState", NOT_ERROR);
    void *state = instance_get_state(inst, "fmi3GetFMUState", *FMUState);
    if (!state)
        return fmi3Error;
    *FMUState = state;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    INSTANCE(instance, "fmi3SetFMUState", NOT_ERROR);
    return STATUS(instance_set_state(inst, "fmi3SetFMUState", FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    INSTANCE(instance, "fmi3FreeFMUState", ANY_PHASE);
    if (FMUState) {
        free(*FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    INSTANCE(instance, "fmi3SerializedFMUStateSize", NOT_ERROR);
    *size = instance_state_size(inst);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    INSTANCE(instance, "fmi3SerializeFMUState", NOT_ERROR);
    return STATUS(instance_serialize_state(inst, "fmi3SerializeFMUState", FMUState, serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    INSTANCE(instance, "fmi3DeserializeFMUState", NOT_ERROR);
    void *state = instance_deserialize_state(inst, "fmi3DeserializeFMUState", serializedState, size, *FMUState);
    if (!state)
        return fmi3Error;
    *FMUState = state;
    return fmi3OK;
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    INSTANCE(instance, "fmi3GetDirectionalDerivative", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3GetDirectionalDerivative", "directional derivatives"));
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    INSTANCE(instance, "fmi3GetAdjointDerivative", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3GetAdjointDerivative", "adjoint derivatives"));
}

/* -- configuration, clocks, discrete states --------------------------------------------------------------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    INSTANCE(instance, "fmi3EnterConfigurationMode", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3EnterConfigurationMode", "structural parameters"));
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    INSTANCE(instance, "fmi3ExitConfigurationMode", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3ExitConfigurationMode", "structural parameters"));
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    INSTANCE(instance, "fmi3GetIntervalDecimal", ANY_PHASE);
    return STATUS(instance_no_variables(inst, "fmi3GetIntervalDecimal", "Clock", valueReferences, nValueReferences));
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{
    INSTANCE(instance, "fmi3GetIntervalFraction", ANY_PHASE);
    return STATUS(instance_no_variables(inst, "fmi3GetIntervalFraction", "Clock", valueReferences, nValueReferences));
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    INSTANCE(instance, "fmi3GetShiftDecimal", ANY_PHASE);
    return STATUS(instance_no_variables(inst, "fmi3GetShiftDecimal", "Clock", valueReferences, nValueReferences));
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    INSTANCE(instance, "fmi3GetShiftFraction", ANY_PHASE);
    return STATUS(instance_no_variables(inst, "fmi3GetShiftFraction", "Clock", valueReferences, nValueReferences));
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    INSTANCE(instance, "fmi3SetIntervalDecimal", ANY_PHASE);
    return STATUS(instance_no_variables(inst, "fmi3SetIntervalDecimal", "Clock", valueReferences, nValueReferences));
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    INSTANCE(instance, "fmi3SetIntervalFraction", ANY_PHASE);
    return STATUS(instance_no_variables(inst, "fmi3SetIntervalFraction", "Clock", valueReferences, nValueReferences));
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    INSTANCE(instance, "fmi3SetShiftDecimal", ANY_PHASE);
    return STATUS(instance_no_variables(inst, "fmi3SetShiftDecimal", "Clock", valueReferences, nValueReferences));
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    INSTANCE(instance, "fmi3SetShiftFraction", ANY_PHASE);
    return STATUS(instance_no_variables(inst, "fmi3SetShiftFraction", "Clock", valueReferences, nValueReferences));
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    INSTANCE(instance, "fmi3EvaluateDiscreteStates", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3EvaluateDiscreteStates", "discrete states"));
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    INSTANCE(instance, "fmi3UpdateDiscreteStates", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3UpdateDiscreteStates", "event mode"));
}

/* -- model exchange (not provided) --------------------------------------------------------------------- */

#define NO_MODEL_EXCHANGE(function)                                                                          \
    INSTANCE(instance, #function, ANY_PHASE);                                                                \
    return STATUS(instance_unsupported(inst, #function, "model exchange"))

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    NO_MODEL_EXCHANGE(fmi3EnterContinuousTimeMode);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    NO_MODEL_EXCHANGE(fmi3CompletedIntegratorStep);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    NO_MODEL_EXCHANGE(fmi3SetTime);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    NO_MODEL_EXCHANGE(fmi3SetContinuousStates);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    NO_MODEL_EXCHANGE(fmi3GetContinuousStateDerivatives);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    NO_MODEL_EXCHANGE(fmi3GetEventIndicators);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    NO_MODEL_EXCHANGE(fmi3GetContinuousStates);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates)
{
    NO_MODEL_EXCHANGE(fmi3GetNominalsOfContinuousStates);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    NO_MODEL_EXCHANGE(fmi3GetNumberOfEventIndicators);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    NO_MODEL_EXCHANGE(fmi3GetNumberOfContinuousStates);
}

/* -- co-simulation ------------------------------------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    INSTANCE(instance, "fmi3EnterStepMode", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3EnterStepMode",
                                       "event mode (fmi3ExitInitializationMode enters step mode)"));
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    INSTANCE(instance, "fmi3GetOutputDerivatives", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3GetOutputDerivatives", "output derivatives"));
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    INSTANCE(instance, "fmi3DoStep", IN(PHASE_STEP));
    const int ok = instance_do_step(inst, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = ok ? currentCommunicationPoint + communicationStepSize : currentCommunicationPoint;
    return STATUS(ok);
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    INSTANCE(instance, "fmi3ActivateModelPartition", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi3ActivateModelPartition", "scheduled execution"));
}
