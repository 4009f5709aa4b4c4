/*
 * Test models with events (fmus/src/events/models/<model>.c) and the generic
 * FMI 2.0 / 3.0 model-exchange and co-simulation wrappers around them
 * (fmi2_events.c, fmi3_events.c, sharing core.c).
 *
 * A model keeps every value as a double in one array v: the continuous
 * states first (v[0 .. n_states-1]), then their derivatives, then anything
 * else. A value reference maps to a run of values (an FMI 3.0 array has
 * several); the wrappers convert each FMI type to and from double, which is
 * exact for every value the tests use (integers below 2^53).
 */
#ifndef EVENT_MODEL_H
#define EVENT_MODEL_H

#include <stddef.h>

typedef struct {
    unsigned int vr;
    int offset; /* index of the first value in v */
    int count;  /* values behind this value reference */
    int settable;
} ValueSlot;

typedef struct {
    const char *name;
    const char *token; /* FMI 2.0 guid, FMI 3.0 instantiation token */
    int n_values, n_states, n_indicators, n_slots;
    const ValueSlot *slots;
    /* start values of every entry of v */
    void (*start)(double *v);
    /* derivatives (v[n_states ..]) and outputs from states, inputs and time */
    void (*compute)(double *v, double t);
    void (*indicators)(const double *v, double t, double *z);
    /* what is due at time t (an event or initialization): updates v, tells
     * whether the states changed and whether the model asks to terminate;
     * returns the next time event, INFINITY for none */
    double (*event)(double *v, double t, int *states_changed, int *terminate);
} EventModel;

extern const EventModel MODEL;

typedef enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_EVENT, MODE_CONTINUOUS, MODE_STEP,
               MODE_TERMINATED } Mode;

typedef struct {
    double time, next_time, *v, *z;
    int co_simulation, terminated_by_model;
    double last_successful_time;
    Mode mode;
    void *environment;
    void (*logger)(void);
    void (*emit)(void *inst, const char *text);
    char *name;
} EventInstance;

EventInstance *event_new(const char *name, int co_simulation);
void event_free(EventInstance *inst);
void event_reset(EventInstance *inst);
/* the slot of vr, or NULL (reported) */
const ValueSlot *event_slot(EventInstance *inst, unsigned int vr, const char *function);
/* one event iteration round: whatever is due at inst->time */
void event_update(EventInstance *inst, int *states_changed, int *terminate, int *next_defined, double *next);
/* co-simulation: from t over h, RK4 steps of at most 1e-3 s ending at each time event, state events at
 * step ends; returns 1 if the model asked to terminate (inst->last_successful_time says when) */
int event_do_step(EventInstance *inst, double t, double h);
void event_fail(EventInstance *inst, const char *text);
/* model exchange, the same in both ABIs: states in and out, derivatives, event indicators */
void event_set_states(EventInstance *inst, const double *x, size_t n);
void event_get_states(const EventInstance *inst, double *x, size_t n);
void event_derivatives(EventInstance *inst, double *dx, size_t n);
void event_indicators(const EventInstance *inst, double *z);
void event_nominals(double *x, size_t n);

#endif
