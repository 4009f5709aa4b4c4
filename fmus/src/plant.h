/*
 * The interface between a design-study plant (fmus/src/models/<plant>.c) and
 * the generic FMI wrappers (fmi2.c, fmi3.c).
 *
 * A model file lists its parameters, inputs and states in X-macros and
 * includes model_table.h, which turns the lists into the variable table
 * (MODEL) and the index constants the equations use. The wrappers, the
 * build-time describer (describe.c, which prints the table for
 * modelDescription.xml) and the RK4 core (plant.c) only see MODEL.
 *
 * Every variable's value is kept as a double in one array, in table order:
 * parameters, "substeps", one initial-state parameter per state ("<state>0"),
 * inputs, then the states themselves, which are the outputs. The value
 * reference of table entry i is i + 1; value reference 0 is time.
 */
#ifndef PLANT_H
#define PLANT_H

#include <stddef.h>

typedef enum { KIND_PARAMETER, KIND_INITIAL_STATE, KIND_INPUT, KIND_OUTPUT } VariableKind;
typedef enum { TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN } VariableType;
typedef enum { VARIABILITY_FIXED, VARIABILITY_TUNABLE, VARIABILITY_CONTINUOUS } Variability;
typedef enum { CHECK_NONE, CHECK_POSITIVE, CHECK_NONNEGATIVE } ValueCheck;

typedef struct {
    const char *name;
    VariableKind kind;
    VariableType type;
    Variability variability;
    ValueCheck check;
    double start;
    const char *unit; /* "" when dimensionless */
    const char *description;
} VariableInfo;

/* dx = f(x; v): the state derivative, reading parameters and (held) inputs from v. */
typedef void (*DerivativeFunction)(const double *v, const double *x, double *dx);

typedef struct {
    const char *name;
    const char *guid; /* of modelDescription.xml: the FMI 2.0 guid, the FMI 3.0 instantiation token */
    const char *description;
    int n_variables;
    int n_states;
    int substeps;            /* table index of "substeps" */
    int first_initial_state; /* table index of "<state 0>0" */
    int first_output; /* table index of state 0 */
    const VariableInfo *variables;
    DerivativeFunction derivative;
} ModelInfo;

extern const ModelInfo MODEL;

#define VR_TIME 0u
#define VR_OFFSET 1u /* value reference of table entry 0 */

typedef struct {
    const ModelInfo *model;
    double time;
    int started; /* the state has been set from the initial-state parameters */
    double *v;   /* every variable, in table order */
    double *work; /* RK4 stages */
} Plant;

/* Allocate and set every variable to its start value; 0 when out of memory. */
int plant_init(Plant *plant);
void plant_free(Plant *plant);
/* Back to the start values, time 0, not started. */
void plant_reset(Plant *plant);
/* Table index of value reference vr if it holds a value of type `type`, else
 * -1 with the reason in buf; type_name is the FMI name of `type` ("Real"). */
int plant_lookup(const Plant *plant, unsigned int vr, VariableType type, const char *type_name, char *buf,
                 size_t size);
/* NULL if table entry `index` may be set now (initialized: after the end of
 * initialization mode), else the reason in buf. */
const char *plant_may_set(const Plant *plant, int index, int initialized, char *buf, size_t size);
/* Store a value; while not started, an initial-state parameter also sets its state.
 * Returns NULL or a message (in buf) when a parameter value breaks its check. */
const char *plant_set(Plant *plant, int index, double value, char *buf, size_t size);
/* Copy the initial-state parameters into the state. */
void plant_start(Plant *plant);
/* substeps RK4 steps of size h/substeps from time t, inputs held; 0 when the
 * new state is not finite (the state is left as computed). */
int plant_do_step(Plant *plant, double t, double h);

/* FMU state snapshots: time, started flag and every value. */
size_t plant_snapshot_size(const Plant *plant);
void plant_save(const Plant *plant, double *snapshot);
void plant_restore(Plant *plant, const double *snapshot);

#endif
