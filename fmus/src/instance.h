/*
 * What the FMI 2.0 and FMI 3.0 wrappers share: one FMU instance, its phase
 * in the co-simulation state machine, the checks on every call, and the
 * error messages sent to the environment's logger.
 *
 * Every checking function returns 1 when the call may proceed and 0 after
 * reporting why not (as "<function>: <reason>"); the wrappers turn that into
 * their version's status codes.
 */
#ifndef INSTANCE_H
#define INSTANCE_H

#include <stddef.h>

#include "plant.h"

typedef enum {
    PHASE_INSTANTIATED,
    PHASE_INITIALIZATION,
    PHASE_STEP,
    PHASE_TERMINATED,
    PHASE_ERROR,
} Phase;

#define IN(phase) (1u << (phase))
#define SETTABLE (IN(PHASE_INSTANTIATED) | IN(PHASE_INITIALIZATION) | IN(PHASE_STEP))
#define READABLE (IN(PHASE_INITIALIZATION) | IN(PHASE_STEP) | IN(PHASE_TERMINATED) | IN(PHASE_ERROR))
#define NOT_ERROR (SETTABLE | IN(PHASE_TERMINATED))
#define ANY_PHASE (NOT_ERROR | IN(PHASE_ERROR))
#define TERMINABLE (IN(PHASE_INITIALIZATION) | IN(PHASE_STEP) | IN(PHASE_ERROR))

typedef struct Instance Instance;

/* Sends one error message to the environment's logger (version-specific). */
typedef void (*EmitFunction)(const Instance *inst, const char *text);

struct Instance {
    Plant plant;
    char *name;
    Phase phase;
    EmitFunction emit;
    void *environment;   /* the environment's own pointer, handed back to its logger */
    void (*logger)(void); /* the environment's logger; emit casts it back to its real type */
};

/* A new instance in the instantiated phase, or NULL (out of memory, reported through emit). */
Instance *instance_new(const char *name, EmitFunction emit, void *environment, void (*logger)(void));
void instance_free(Instance *inst);

/* Report "<function>: <message>"; returns 0. */
int instance_fail(Instance *inst, const char *function, const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;
/* 1 if the current phase is one of `phases`. */
int instance_allowed(Instance *inst, const char *function, unsigned int phases);

/* One value of type `type` (time for value reference 0 if `type` is real). */
int instance_get(Instance *inst, const char *function, unsigned int vr, VariableType type, const char *type_name,
                 double *value);
int instance_set(Instance *inst, const char *function, unsigned int vr, VariableType type, const char *type_name,
                 double value);
/* For the value types no plant has: only an empty request is fine. */
int instance_no_variables(Instance *inst, const char *function, const char *type_name, const unsigned int vr[],
                          size_t nvr);
/* FMI 3.0 passes a value count next to the value references. */
int instance_check_count(Instance *inst, const char *function, size_t nvr, size_t nvalues);
int instance_unsupported(Instance *inst, const char *function, const char *what);

void instance_reset(Instance *inst);
void instance_enter_initialization(Instance *inst, double start_time);
void instance_exit_initialization(Instance *inst);
/* One communication step; on a non-finite state the phase becomes error. */
int instance_do_step(Instance *inst, const char *function, double t, double h);

/* FMU states are plant snapshots (malloc'ed arrays of doubles). */
size_t instance_state_size(const Instance *inst);
void *instance_get_state(Instance *inst, const char *function, void *state);
int instance_set_state(Instance *inst, const char *function, const void *state);
void *instance_deserialize_state(Instance *inst, const char *function, const unsigned char *bytes, size_t size,
                                 void *state);
int instance_serialize_state(Instance *inst, const char *function, const void *state, unsigned char *bytes,
                             size_t size);

#endif
