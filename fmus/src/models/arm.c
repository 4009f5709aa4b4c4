/* Design study A: single link robot arm driven by a torque at the joint
 * (the equations of blocks/plants/arm.py, in the same arithmetic order).
 *
 *   (m l^2/3) thetaddot + (m g l/2) cos(theta) = tau - b thetadot
 */
#include <math.h>

#define MODEL_NAME "Arm"
#define MODEL_DESCRIPTION \
    "Single link robot arm (Beard & McLain design study A): torque tau at the joint, " \
    "arm angle theta from horizontal"

#define PARAMETERS(X) \
    X(m, REAL, TUNABLE, POSITIVE, 0.5, "kg", "mass of the arm") \
    X(l, REAL, TUNABLE, POSITIVE, 0.3, "m", "length of the arm") \
    X(b, REAL, TUNABLE, NONNEGATIVE, 0.01, "N.m.s/rad", "viscous damping at the joint") \
    X(g, REAL, TUNABLE, ANY, 9.8, "m/s2", "gravitational acceleration")
#define INPUTS(X) \
    X(tau, "N.m", "torque at the joint")
#define STATES(X) \
    X(theta, 0.0, "rad", "arm angle from horizontal") \
    X(thetadot, 0.0, "rad/s", "arm angular velocity")

#include "model_table.h"

static void derivative(const double *v, const double *x, double *dx)
{
    const double m = v[P_m], l = v[P_l], b = v[P_b], g = v[P_g];
    const double tau = v[U_tau];
    const double theta = x[S_theta], thetadot = x[S_thetadot];
    dx[S_theta] = thetadot;
    dx[S_thetadot] = 3 / (m * (l * l)) * (tau - b * thetadot - m * g * l / 2 * cos(theta));
}
