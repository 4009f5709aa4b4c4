/* Design study E: ball rolling on a beam pivoted at one end, force at the other
 * (the equations of blocks/plants/ballbeam.py, in the same arithmetic order).
 *
 *   m1 zddot = m1 z thetadot^2 - m1 g sin(theta)
 *   (m2 l^2/3 + m1 z^2) thetaddot = F l cos(theta) - 2 m1 z zdot thetadot
 *                                   - m1 g z cos(theta) - m2 g l/2 cos(theta)
 */
#include <math.h>

#define MODEL_NAME "BallBeam"
#define MODEL_DESCRIPTION \
    "Ball on a beam (Beard & McLain design study E): force F at the end of the beam, " \
    "ball position z along the beam and beam angle theta"

#define PARAMETERS(X) \
    X(m1, REAL, TUNABLE, POSITIVE, 0.35, "kg", "mass of the ball") \
    X(m2, REAL, TUNABLE, POSITIVE, 2.0, "kg", "mass of the beam") \
    X(l, REAL, TUNABLE, POSITIVE, 0.5, "m", "length of the beam") \
    X(g, REAL, TUNABLE, ANY, 9.8, "m/s2", "gravitational acceleration")
#define INPUTS(X) \
    X(F, "N", "force at the end of the beam")
#define STATES(X) \
    X(z, 0.0, "m", "ball position along the beam") \
    X(theta, 0.0, "rad", "beam angle from horizontal") \
    X(zdot, 0.0, "m/s", "ball velocity along the beam") \
    X(thetadot, 0.0, "rad/s", "beam angular velocity")

#include "model_table.h"

static void derivative(const double *v, const double *x, double *dx)
{
    const double m1 = v[P_m1], m2 = v[P_m2], l = v[P_l], g = v[P_g];
    const double F = v[U_F];
    const double z = x[S_z], theta = x[S_theta], zdot = x[S_zdot], thetadot = x[S_thetadot];
    const double c = cos(theta);
    dx[S_z] = zdot;
    dx[S_theta] = thetadot;
    dx[S_zdot] = z * (thetadot * thetadot) - g * sin(theta);
    dx[S_thetadot] = (F * l * c - 2 * m1 * z * zdot * thetadot - m1 * g * z * c - m2 * g * l / 2 * c)
                     / (m2 * (l * l) / 3 + m1 * (z * z));
}
