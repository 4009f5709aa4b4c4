/* Design study D: mass on a spring and damper pushed by a force
 * (the equation of blocks/plants/mass.py, in the same arithmetic order).
 *
 *   m zddot = F - b zdot - k z
 */
#define MODEL_NAME "MassSpringDamper"
#define MODEL_DESCRIPTION \
    "Mass spring damper (Beard & McLain design study D): force F on the mass, position z"

#define PARAMETERS(X) \
    X(m, REAL, TUNABLE, POSITIVE, 5.0, "kg", "mass") \
    X(k, REAL, TUNABLE, NONNEGATIVE, 3.0, "N/m", "spring constant") \
    X(b, REAL, TUNABLE, NONNEGATIVE, 0.5, "N.s/m", "damping coefficient")
#define INPUTS(X) \
    X(F, "N", "force on the mass")
#define STATES(X) \
    X(z, 0.0, "m", "position of the mass") \
    X(zdot, 0.0, "m/s", "velocity of the mass")

#include "model_table.h"

static void derivative(const double *v, const double *x, double *dx)
{
    const double z = x[S_z], zdot = x[S_zdot];
    const double F = v[U_F];
    dx[S_z] = zdot;
    dx[S_zdot] = (F - v[P_b] * zdot - v[P_k] * z) / v[P_m];
}
