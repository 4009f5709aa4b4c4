/*
 * FMI 2.0 co-simulation interface for any plant of plant.h.
 *
 * Linked with plant.c and one model file; runner/fmu_build.py compiles it
 * with -DMODEL_GUID="{...}" (the guid of the generated modelDescription.xml).
 * fmi2DoStep(t, h) runs `substeps` RK4 steps of size h/substeps with the
 * inputs held. Outputs are the states, so no output depends on an input
 * within a step. Errors always reach the logger (whatever loggingOn says);
 * there are no debug messages.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "plant.h"

#ifndef MODEL_GUID
#error "define MODEL_GUID, the guid of modelDescription.xml (runner/fmu_build.py does)"
#endif

typedef enum {
    PHASE_INSTANTIATED,
    PHASE_INITIALIZATION,
    PHASE_STEP,
    PHASE_TERMINATED,
    PHASE_ERROR,
} Phase;

static const char *const PHASE_NAMES[] = {"the instantiated state", "initialization mode", "step mode",
                                          "the terminated state", "the error state"};

#define IN(phase) (1u << (phase))
#define SETTABLE (IN(PHASE_INSTANTIATED) | IN(PHASE_INITIALIZATION) | IN(PHASE_STEP))
#define READABLE (IN(PHASE_INITIALIZATION) | IN(PHASE_STEP) | IN(PHASE_TERMINATED) | IN(PHASE_ERROR))
#define NOT_ERROR (SETTABLE | IN(PHASE_TERMINATED))
#define ANY_PHASE (NOT_ERROR | IN(PHASE_ERROR))

typedef struct {
    Plant plant;
    char *name;
    fmi2CallbackFunctions functions;
    Phase phase;
} Instance;

/* The logger takes a printf format, so a '%' in the text is doubled. */
static void emit(const fmi2CallbackFunctions *functions, const char *name, const char *text)
{
    char escaped[2048];
    size_t j = 0;
    if (!functions || !functions->logger)
        return;
    for (const char *c = text; *c && j + 2 < sizeof escaped; c++) {
        if (*c == '%')
            escaped[j++] = '%';
        escaped[j++] = *c;
    }
    escaped[j] = '\0';
    functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError", escaped);
}

static fmi2Status fail(Instance *inst, const char *function, const char *format, ...)
{
    char text[1024];
    int n = snprintf(text, sizeof text, "%s: ", function);
    va_list args;
    va_start(args, format);
    vsnprintf(text + n, sizeof text - (size_t)n, format, args);
    va_end(args);
    emit(&inst->functions, inst->name, text);
    return fmi2Error;
}

static int allowed(Instance *inst, const char *function, unsigned int phases)
{
    if (phases & IN(inst->phase))
        return 1;
    fail(inst, function, "may not be called in %s", PHASE_NAMES[inst->phase]);
    return 0;
}

/* Declares `inst` and returns fmi2Error (logged) unless the call is allowed in the current phase. */
#define INSTANCE(c, function, phases)                                                                        \
    Instance *inst = (Instance *)(c);                                                                        \
    if (!inst || !allowed(inst, function, phases))                                                           \
        return fmi2Error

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
    (void)loggingOn;
    for (size_t i = 0; i < nCategories; i++)
        if (strcmp(categories[i], "logStatusError") != 0)
            return fail(inst, "fmi2SetDebugLogging", "unknown log category '%s' (the only one is logStatusError)",
                        categories[i]);
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    char text[512];
    (void)fmuResourceLocation;
    (void)visible;
    (void)loggingOn;
    if (!instanceName)
        instanceName = "";
    if (fmuType != fmi2CoSimulation) {
        snprintf(text, sizeof text, "fmi2Instantiate: %s is a co-simulation FMU (no model exchange)", MODEL.name);
        emit(functions, instanceName, text);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        snprintf(text, sizeof text, "fmi2Instantiate: guid %s does not match this binary's %s", fmuGUID ? fmuGUID : "(null)",
                 MODEL_GUID);
        emit(functions, instanceName, text);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (inst)
        inst->name = malloc(strlen(instanceName) + 1);
    if (!inst || !inst->name || !plant_init(&inst->plant)) {
        emit(functions, instanceName, "fmi2Instantiate: out of memory");
        if (inst)
            free(inst->name);
        free(inst);
        return NULL;
    }
    strcpy(inst->name, instanceName);
    if (functions)
        inst->functions = *functions;
    inst->phase = PHASE_INSTANTIATED;
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (!inst)
        return;
    plant_free(&inst->plant);
    free(inst->name);
    free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    INSTANCE(c, "fmi2SetupExperiment", IN(PHASE_INSTANTIATED));
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    inst->plant.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    INSTANCE(c, "fmi2EnterInitializationMode", IN(PHASE_INSTANTIATED));
    inst->phase = PHASE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    INSTANCE(c, "fmi2ExitInitializationMode", IN(PHASE_INITIALIZATION));
    plant_start(&inst->plant);
    inst->phase = PHASE_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    INSTANCE(c, "fmi2Terminate", IN(PHASE_INITIALIZATION) | IN(PHASE_STEP) | IN(PHASE_ERROR));
    inst->phase = PHASE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    INSTANCE(c, "fmi2Reset", ANY_PHASE);
    plant_reset(&inst->plant);
    inst->phase = PHASE_INSTANTIATED;
    return fmi2OK;
}

/* -- values ----------------------------------------------------------------------------------------- */

static int read_value(Instance *inst, const char *function, fmi2ValueReference vr, VariableType type,
                      const char *type_name, double *out)
{
    char reason[256];
    if (type == TYPE_REAL && vr == VR_TIME) {
        *out = inst->plant.time;
        return 1;
    }
    const int index = plant_lookup(&inst->plant, vr, type, type_name, reason, sizeof reason);
    if (index < 0) {
        fail(inst, function, "%s", reason);
        return 0;
    }
    *out = inst->plant.v[index];
    return 1;
}

static fmi2Status set_value(Instance *inst, const char *function, fmi2ValueReference vr, VariableType type,
                            const char *type_name, double value)
{
    char reason[256];
    const int index = plant_lookup(&inst->plant, vr, type, type_name, reason, sizeof reason);
    if (index < 0)
        return fail(inst, function, "%s", reason);
    if (plant_may_set(&inst->plant, index, inst->phase == PHASE_STEP, reason, sizeof reason) ||
        plant_set(&inst->plant, index, value, reason, sizeof reason))
        return fail(inst, function, "%s", reason);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    INSTANCE(c, "fmi2GetReal", READABLE);
    for (size_t i = 0; i < nvr; i++)
        if (!read_value(inst, "fmi2GetReal", vr[i], TYPE_REAL, "Real", &value[i]))
            return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    INSTANCE(c, "fmi2GetInteger", READABLE);
    for (size_t i = 0; i < nvr; i++) {
        double v;
        if (!read_value(inst, "fmi2GetInteger", vr[i], TYPE_INTEGER, "Integer", &v))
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
        if (!read_value(inst, "fmi2GetBoolean", vr[i], TYPE_BOOLEAN, "Boolean", &v))
            return fmi2Error;
        value[i] = v != 0 ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    INSTANCE(c, "fmi2GetString", READABLE);
    (void)value;
    if (nvr)
        return fail(inst, "fmi2GetString", "%s has no String variables (value reference %u)", MODEL.name, vr[0]);
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    INSTANCE(c, "fmi2SetReal", SETTABLE);
    for (size_t i = 0; i < nvr; i++)
        if (set_value(inst, "fmi2SetReal", vr[i], TYPE_REAL, "Real", value[i]) != fmi2OK)
            return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    INSTANCE(c, "fmi2SetInteger", SETTABLE);
    for (size_t i = 0; i < nvr; i++)
        if (set_value(inst, "fmi2SetInteger", vr[i], TYPE_INTEGER, "Integer", value[i]) != fmi2OK)
            return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    INSTANCE(c, "fmi2SetBoolean", SETTABLE);
    for (size_t i = 0; i < nvr; i++)
        if (set_value(inst, "fmi2SetBoolean", vr[i], TYPE_BOOLEAN, "Boolean", value[i] ? 1.0 : 0.0) != fmi2OK)
            return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    INSTANCE(c, "fmi2SetString", SETTABLE);
    (void)value;
    if (nvr)
        return fail(inst, "fmi2SetString", "%s has no String variables (value reference %u)", MODEL.name, vr[0]);
    return fmi2OK;
}

/* -- FMU state ----------------------------------------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c, "fmi2GetFMUstate", NOT_ERROR);
    double *snapshot = *FMUstate ? (double *)*FMUstate : malloc(plant_snapshot_size(&inst->plant));
    if (!snapshot)
        return fail(inst, "fmi2GetFMUstate", "out of memory");
    plant_save(&inst->plant, snapshot);
    *FMUstate = snapshot;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    INSTANCE(c, "fmi2SetFMUstate", NOT_ERROR);
    if (!FMUstate)
        return fail(inst, "fmi2SetFMUstate", "the FMU state is NULL");
    plant_restore(&inst->plant, (const double *)FMUstate);
    return fmi2OK;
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
    (void)FMUstate;
    *size = plant_snapshot_size(&inst->plant);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    INSTANCE(c, "fmi2SerializeFMUstate", NOT_ERROR);
    if (!FMUstate || size != plant_snapshot_size(&inst->plant))
        return fail(inst, "fmi2SerializeFMUstate", "expected a state and %zu bytes, got %zu",
                    plant_snapshot_size(&inst->plant), size);
    memcpy(serializedState, FMUstate, size);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    INSTANCE(c, "fmi2DeSerializeFMUstate", NOT_ERROR);
    if (size != plant_snapshot_size(&inst->plant))
        return fail(inst, "fmi2DeSerializeFMUstate", "a serialized %s state has %zu bytes, got %zu", MODEL.name,
                    plant_snapshot_size(&inst->plant), size);
    void *snapshot = *FMUstate ? *FMUstate : malloc(size);
    if (!snapshot)
        return fail(inst, "fmi2DeSerializeFMUstate", "out of memory");
    memcpy(snapshot, serializedState, size);
    *FMUstate = snapshot;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    INSTANCE(c, "fmi2GetDirectionalDerivative", READABLE);
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return fail(inst, "fmi2GetDirectionalDerivative", "not provided (providesDirectionalDerivative=\"false\")");
}

/* -- co-simulation ------------------------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    INSTANCE(c, "fmi2SetRealInputDerivatives", SETTABLE);
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return fail(inst, "fmi2SetRealInputDerivatives", "inputs are held over a step (canInterpolateInputs=\"false\")");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    INSTANCE(c, "fmi2GetRealOutputDerivatives", READABLE);
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return fail(inst, "fmi2GetRealOutputDerivatives", "not provided (maxOutputDerivativeOrder=\"0\")");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    INSTANCE(c, "fmi2DoStep", IN(PHASE_STEP));
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!(communicationStepSize > 0))
        return fail(inst, "fmi2DoStep", "the communication step size must be positive, got %g", communicationStepSize);
    if (!plant_do_step(&inst->plant, currentCommunicationPoint, communicationStepSize)) {
        inst->phase = PHASE_ERROR;
        return fail(inst, "fmi2DoStep", "the state of %s is not finite at t = %.17g", MODEL.name,
                    currentCommunicationPoint + communicationStepSize);
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    INSTANCE(c, "fmi2CancelStep", IN(PHASE_STEP));
    return fail(inst, "fmi2CancelStep", "fmi2DoStep never returns fmi2Pending, there is nothing to cancel");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    INSTANCE(c, "fmi2GetStatus", READABLE);
    if (s != fmi2DoStepStatus)
        return fail(inst, "fmi2GetStatus", "status kind %d is not a fmi2Status", (int)s);
    *value = inst->phase == PHASE_ERROR ? fmi2Error : fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    INSTANCE(c, "fmi2GetRealStatus", READABLE);
    if (s != fmi2LastSuccessfulTime)
        return fail(inst, "fmi2GetRealStatus", "status kind %d is not a Real", (int)s);
    *value = inst->plant.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    INSTANCE(c, "fmi2GetIntegerStatus", READABLE);
    (void)value;
    return fail(inst, "fmi2GetIntegerStatus", "status kind %d is not an Integer", (int)s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    INSTANCE(c, "fmi2GetBooleanStatus", READABLE);
    if (s != fmi2Terminated)
        return fail(inst, "fmi2GetBooleanStatus", "status kind %d is not a Boolean", (int)s);
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    INSTANCE(c, "fmi2GetStringStatus", READABLE);
    if (s != fmi2PendingStatus)
        return fail(inst, "fmi2GetStringStatus", "status kind %d is not a String", (int)s);
    *value = "";
    return fmi2OK;
}
