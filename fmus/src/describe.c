/*
 * Build-time helper: prints a model's variable table as JSON on stdout, so
 * that runner/fmu_build.py writes modelDescription.xml from the very table
 * the FMU is compiled with. Linked with one model file; not part of an FMU.
 */
#include <stdio.h>

#include "plant.h"

static void print_string(const char *s)
{
    putchar('"');
    for (; *s; s++) {
        if (*s == '"' || *s == '\\')
            putchar('\\');
        putchar(*s);
    }
    putchar('"');
}

int main(void)
{
    static const char *kinds[] = {"parameter", "initial_state", "input", "output"};
    static const char *types[] = {"real", "integer", "boolean"};
    static const char *variabilities[] = {"fixed", "tunable", "continuous"};
    static const char *checks[] = {"none", "positive", "nonnegative"};
    const ModelInfo *m = &MODEL;
    printf("{\"name\": ");
    print_string(m->name);
    printf(", \"guid\": ");
    print_string(m->guid);
    printf(", \"description\": ");
    print_string(m->description);
    printf(", \"n_states\": %d, \"first_initial_state\": %d, \"first_output\": %d, \"variables\": [\n",
           m->n_states, m->first_initial_state, m->first_output);
    for (int i = 0; i < m->n_variables; i++) {
        const VariableInfo *var = &m->variables[i];
        printf("  {\"name\": ");
        print_string(var->name);
        printf(", \"kind\": \"%s\", \"type\": \"%s\", \"variability\": \"%s\", \"check\": \"%s\", "
               "\"start\": %.17g, \"unit\": ",
               kinds[var->kind], types[var->type], variabilities[var->variability], checks[var->check], var->start);
        print_string(var->unit);
        printf(", \"description\": ");
        print_string(var->description);
        printf("}%s\n", i + 1 < m->n_variables ? "," : "");
    }
    printf("]}\n");
    return 0;
}
