/* Design study C: satellite body with a flexibly attached solar panel
 * (the equations of blocks/plants/satellite.py, in the same arithmetic order).
 *
 *   Js thetaddot = tau - b (thetadot - phidot) - k (theta - phi)
 *   Jp phiddot   =     - b (phidot - thetadot) - k (phi - theta)
 */
#define MODEL_NAME "Satellite"
#define MODEL_DESCRIPTION \
    "Satellite with a flexible solar panel (Beard & McLain design study C): torque tau on the body, " \
    "body angle theta and panel angle phi coupled by a torsional spring and damper"

#define PARAMETERS(X) \
    X(Js, REAL, TUNABLE, POSITIVE, 5.0, "kg.m2", "moment of inertia of the body") \
    X(Jp, REAL, TUNABLE, POSITIVE, 1.0, "kg.m2", "moment of inertia of the panel") \
    X(k, REAL, TUNABLE, NONNEGATIVE, 0.15, "N.m/rad", "torsional spring constant of the panel joint") \
    X(b, REAL, TUNABLE, NONNEGATIVE, 0.05, "N.m.s/rad", "torsional damping of the panel joint")
#define INPUTS(X) \
    X(tau, "N.m", "torque on the body")
#define STATES(X) \
    X(theta, 0.0, "rad", "body angle") \
    X(phi, 0.0, "rad", "panel angle") \
    X(thetadot, 0.0, "rad/s", "body angular velocity") \
    X(phidot, 0.0, "rad/s", "panel angular velocity")

#include "model_table.h"

static void derivative(const double *v, const double *x, double *dx)
{
    const double Js = v[P_Js], Jp = v[P_Jp], k = v[P_k], b = v[P_b];
    const double tau = v[U_tau];
    const double theta = x[S_theta], phi = x[S_phi], thetadot = x[S_thetadot], phidot = x[S_phidot];
    const double coupling = b * (thetadot - phidot) + k * (theta - phi);
    dx[S_theta] = thetadot;
    dx[S_phi] = phidot;
    dx[S_thetadot] = (tau - coupling) / Js;
    dx[S_phidot] = coupling / Jp;
}
