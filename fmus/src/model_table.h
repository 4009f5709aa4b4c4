/*
 * Expands a model file's X-macro lists into its variable table and index
 * constants. Before including this, a model file defines
 *
 *   MODEL_NAME, MODEL_DESCRIPTION      string literals
 *   PARAMETERS(X)  X(name, type, variability, check, start, unit, description)
 *   INPUTS(X)      X(name, unit, description)
 *   STATES(X)      X(name, start, unit, description)
 *
 * and after it the function
 *
 *   static void derivative(const double *v, const double *x, double *dx)
 *
 * which reads parameter p as v[P_p], input u as v[U_u] and state s as x[S_s],
 * and writes dx[S_s]. Every model also gets the integer parameter
 * "substeps" (RK4 steps per doStep) and one fixed parameter "<s>0" per state
 * for its initial value; the states are the outputs. MODEL_GUID (a string
 * literal) comes from the compiler command line.
 */
#ifndef MODEL_TABLE_H
#define MODEL_TABLE_H

#include "plant.h"

#define REAL TYPE_REAL
#define INTEGER TYPE_INTEGER
#define BOOLEAN TYPE_BOOLEAN
#define FIXED VARIABILITY_FIXED
#define TUNABLE VARIABILITY_TUNABLE
#define ANY CHECK_NONE
#define POSITIVE CHECK_POSITIVE
#define NONNEGATIVE CHECK_NONNEGATIVE

#define PARAMETER_INDEX_(name, type, variability, check, start, unit, description) P_##name,
#define INITIAL_STATE_INDEX_(name, start, unit, description) X0_##name,
#define INPUT_INDEX_(name, unit, description) U_##name,
#define OUTPUT_INDEX_(name, start, unit, description) Y_##name,
#define STATE_INDEX_(name, start, unit, description) S_##name,

enum {
    PARAMETERS(PARAMETER_INDEX_)
    P_substeps,
    STATES(INITIAL_STATE_INDEX_)
    INPUTS(INPUT_INDEX_)
    STATES(OUTPUT_INDEX_)
    N_VARIABLES
};

enum { STATES(STATE_INDEX_) N_STATES };

#define PARAMETER_ROW_(name, type, variability, check, start, unit, description) \
    {#name, KIND_PARAMETER, type, variability, check, start, unit, description},
#define INITIAL_STATE_ROW_(name, start, unit, description) \
    {#name "0", KIND_INITIAL_STATE, TYPE_REAL, VARIABILITY_FIXED, CHECK_NONE, start, unit, "initial " description},
#define INPUT_ROW_(name, unit, description) \
    {#name, KIND_INPUT, TYPE_REAL, VARIABILITY_CONTINUOUS, CHECK_NONE, 0.0, unit, description},
#define OUTPUT_ROW_(name, start, unit, description) \
    {#name, KIND_OUTPUT, TYPE_REAL, VARIABILITY_CONTINUOUS, CHECK_NONE, start, unit, description},

static const VariableInfo VARIABLES_[N_VARIABLES] = {
    PARAMETERS(PARAMETER_ROW_)
    {"substeps", KIND_PARAMETER, TYPE_INTEGER, VARIABILITY_FIXED, CHECK_POSITIVE, 1, "",
     "RK4 steps per communication step, each of size h/substeps with the inputs held"},
    STATES(INITIAL_STATE_ROW_)
    INPUTS(INPUT_ROW_)
    STATES(OUTPUT_ROW_)
};

static void derivative(const double *v, const double *x, double *dx);

#ifndef MODEL_GUID
#error "define MODEL_GUID, the guid of modelDescription.xml (runner/fmu_build.py does)"
#endif

const ModelInfo MODEL = {
    .name = MODEL_NAME,
    .guid = MODEL_GUID,
    .description = MODEL_DESCRIPTION,
    .n_variables = N_VARIABLES,
    .n_states = N_STATES,
    .substeps = P_substeps,
    .first_initial_state = P_substeps + 1,
    .first_output = N_VARIABLES - N_STATES,
    .variables = VARIABLES_,
    .derivative = derivative,
};

#endif
