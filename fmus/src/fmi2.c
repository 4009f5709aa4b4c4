/*
 * FMI 2.0 co-simulation interface for any plant of plant.h (state machine
 * and checks in instance.c).
 *
 * Linked with instance.c, plant.c and one model file (which holds the guid
 * of its modelDescription.xml). fmi2DoStep(t, h) runs `substeps` RK4 steps of size
 * h/substeps with the inputs held. The outputs are the states, so no output
 * depends on an input within a step. Errors always reach the logger
 * (whatever loggingOn says); there are no debug messages.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "instance.h"

/* The FMI 2.0 logger takes a printf format, so a '%' in the text is doubled. */
static void log_error(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment, const char *name,
                      const char *text)
{
    char escaped[2048];
    size_t j = 0;
    if (!logger)
        return;
    for (const char *c = text; *c && j + 2 < sizeof escaped; c++) {
        if (*c == '%')
            escaped[j++] = '%';
        escaped[j++] = *c;
    }
    escaped[j] = '\0';
    logger(environment, name, fmi2Error, "logStatusError", escaped);
}

static void emit(const Instance *inst, const char *text)
{
    log_error((fmi2CallbackLogger)inst->logger, inst->environment, inst->name, text);
}

/* Declares `inst` and returns fmi2Error (reported) unless the call is allowed now. */
#define INSTANCE(c, function, phases)                                                                        \
    Instance *inst = (Instance *)(c);                                                                        \
    if (!inst || !instance_allowed(inst, function, phases))                                                  \
        return fmi2Error

#define STATUS(ok) ((ok) ? fmi2OK : fmi2Error)

const char *fmi2GetTypesPlatform(void)
{
    return fmi2TypesPlatform;
}

const char *fmi2GetVersion(void)
{
    return fmi2Version;
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    INSTANCE(c, "fmi2SetDebugLogging", ANY_PHASE);
    for (size_t i = 0; i < nCategories; i++)
        if (strcmp(categories[i], "logStatusError") != 0)
            return STATUS(instance_fail(inst, "fmi2SetDebugLogging",
                                        "unknown log category '%s' (the only one is logStatusError)", categories[i]));
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    char text[512];
    const fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    void *environment = functions ? functions->componentEnvironment : NULL;
    if (!instanceName)
        instanceName = "";
    if (fmuType != fmi2CoSimulation) {
        snprintf(text, sizeof text, "fmi2Instantiate: %s is a co-simulation FMU (no model exchange)", MODEL.name);
        log_error(logger, environment, instanceName, text);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL.guid) != 0) {
        snprintf(text, sizeof text, "fmi2Instantiate: guid %s does not match this binary's %s",
                 fmuGUID ? fmuGUID : "(null)", MODEL.guid);
        log_error(logger, environment, instanceName, text);
        return NULL;
    }
    return instance_new(instanceName, emit, environment, (void (*)(void))logger);
}

void fmi2FreeInstance(fmi2Component c)
{
    instance_free((Instance *)c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    INSTANCE(c, "fmi2SetupExperiment", IN(PHASE_INSTANTIATED));
    inst->plant.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    INSTANCE(c, "fmi2EnterInitializationMode", IN(PHASE_INSTANTIATED));
    instance_enter_initialization(inst, inst->plant.time);
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    INSTANCE(c, "fmi2ExitInitializationMode", IN(PHASE_INITIALIZATION));
    instance_exit_initialization(inst);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    INSTANCE(c, "fmi2Terminate", TERMINABLE);
    inst->phase = PHASE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    INSTANCE(c, "fmi2Reset", ANY_PHASE);
    instance_reset(inst);
    return fmi2OK;
}

/* -- values ----------------------------------------------------------------------------------------- */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    INSTANCE(c, "fmi2GetReal", READABLE);
    for (size_t i = 0; i < nvr; i++)
        if (!instance_get(inst, "fmi2GetReal", vr[i], TYPE_REAL, "Real", &value[i]))
            return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    INSTANCE(c, "fmi2GetInteger", READABLE);
    for (size_t i = 0; i < nvr; i++) {
        double v;
        if (!instance_get(inst, "fmi2GetInteger", vr[i], TYPE_INTEGER, "Integer", &v))
            return fmi2Error;
        value[i] = (fmi2Integer)v;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    INSTANCE(c, "fmi2GetBoolean", READABLE);
    for (size_t i = 0; i < nvr; i++) {
        double v;
        if (!instance_get(inst, "fmi2GetBoolean", vr[i], TYPE_BOOLEAN, "Boolean", &v))
            return fmi2Error;
        value[i] = v != 0 ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    INSTANCE(c, "fmi2GetString", READABLE);
    return STATUS(instance_no_variables(inst, "fmi2GetString", "String", vr, nvr));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    INSTANCE(c, "fmi2SetReal", SETTABLE);
    for (size_t i = 0; i < nvr; i++)
        if (!instance_set(inst, "fmi2SetReal", vr[i], TYPE_REAL, "Real", value[i]))
            return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    INSTANCE(c, "fmi2SetInteger", SETTABLE);
    for (size_t i = 0; i < nvr; i++)
        if (!instance_set(inst, "fmi2SetInteger", vr[i], TYPE_INTEGER, "Integer", value[i]))
            return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    INSTANCE(c, "fmi2SetBoolean", SETTABLE);
    for (size_t i = 0; i < nvr; i++)
        if (!instance_set(inst, "fmi2SetBoolean", vr[i], TYPE_BOOLEAN, "Boolean", value[i] ? 1.0 : 0.0))
            return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    INSTANCE(c, "fmi2SetString", SETTABLE);
    return STATUS(instance_no_variables(inst, "fmi2SetString", "String", vr, nvr));
}

/* -- FMU state ----------------------------------------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c, "fmi2GetFMUstate", NOT_ERROR);
    void *state = instance_get_state(inst, "fmi2GetFMUstate", *FMUstate);
    if (!state)
        return fmi2Error;
    *FMUstate = state;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    INSTANCE(c, "fmi2SetFMUstate", NOT_ERROR);
    return STATUS(instance_set_state(inst, "fmi2SetFMUstate", FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c, "fmi2FreeFMUstate", ANY_PHASE);
    if (FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    INSTANCE(c, "fmi2SerializedFMUstateSize", NOT_ERROR);
    *size = instance_state_size(inst);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    INSTANCE(c, "fmi2SerializeFMUstate", NOT_ERROR);
    return STATUS(instance_serialize_state(inst, "fmi2SerializeFMUstate", FMUstate, (unsigned char *)serializedState,
                                           size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    INSTANCE(c, "fmi2DeSerializeFMUstate", NOT_ERROR);
    void *state = instance_deserialize_state(inst, "fmi2DeSerializeFMUstate", (const unsigned char *)serializedState,
                                             size, *FMUstate);
    if (!state)
        return fmi2Error;
    *FMUstate = state;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    INSTANCE(c, "fmi2GetDirectionalDerivative", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi2GetDirectionalDerivative", "directional derivatives"));
}

/* -- co-simulation ------------------------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    INSTANCE(c, "fmi2SetRealInputDerivatives", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi2SetRealInputDerivatives", "input interpolation (inputs are held)"));
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    INSTANCE(c, "fmi2GetRealOutputDerivatives", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi2GetRealOutputDerivatives", "output derivatives"));
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    INSTANCE(c, "fmi2DoStep", IN(PHASE_STEP));
    return STATUS(instance_do_step(inst, "fmi2DoStep", currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    INSTANCE(c, "fmi2CancelStep", ANY_PHASE);
    return STATUS(instance_unsupported(inst, "fmi2CancelStep", "asynchronous steps (doStep never returns pending)"));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    INSTANCE(c, "fmi2GetStatus", READABLE);
    if (s != fmi2DoStepStatus)
        return STATUS(instance_fail(inst, "fmi2GetStatus", "status kind %d is not a fmi2Status", (int)s));
    *value = inst->phase == PHASE_ERROR ? fmi2Error : fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    INSTANCE(c, "fmi2GetRealStatus", READABLE);
    if (s != fmi2LastSuccessfulTime)
        return STATUS(instance_fail(inst, "fmi2GetRealStatus", "status kind %d is not a Real", (int)s));
    *value = inst->plant.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    INSTANCE(c, "fmi2GetIntegerStatus", READABLE);
    return STATUS(instance_fail(inst, "fmi2GetIntegerStatus", "status kind %d is not an Integer", (int)s));
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    INSTANCE(c, "fmi2GetBooleanStatus", READABLE);
    if (s != fmi2Terminated)
        return STATUS(instance_fail(inst, "fmi2GetBooleanStatus", "status kind %d is not a Boolean", (int)s));
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    INSTANCE(c, "fmi2GetStringStatus", READABLE);
    if (s != fmi2PendingStatus)
        return STATUS(instance_fail(inst, "fmi2GetStringStatus", "status kind %d is not a String", (int)s));
    *value = "";
    return fmi2OK;
}
