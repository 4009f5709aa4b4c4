/* Design study B: rod balanced on a cart pushed by a horizontal force
 * (the equations of blocks/plants/pendulum.py, in the same arithmetic order).
 *
 *   [ m1+m2             m1 l/2 cos(theta) ] [ zddot     ]   [ m1 l/2 thetadot^2 sin(theta) + F - b zdot ]
 *   [ m1 l/2 cos(theta) m1 l^2/4          ] [ thetaddot ] = [ m1 g l/2 sin(theta)                       ]
 *
 * solved in closed form (Cramer's rule). The default initial angle is the
 * book's balance test, 10 deg (np.deg2rad(10.0) written out exactly).
 */
#include <math.h>

#define MODEL_NAME "Pendulum"
#define MODEL_DESCRIPTION \
    "Inverted pendulum on a cart (Beard & McLain design study B): horizontal force F on the cart, " \
    "cart position z and rod angle theta from straight up"

#define PARAMETERS(X) \
    X(m1, REAL, TUNABLE, POSITIVE, 0.25, "kg", "mass of the rod") \
    X(m2, REAL, TUNABLE, POSITIVE, 1.0, "kg", "mass of the cart") \
    X(l, REAL, TUNABLE, POSITIVE, 1.0, "m", "length of the rod") \
    X(b, REAL, TUNABLE, NONNEGATIVE, 0.05, "N.s/m", "viscous friction on the cart") \
    X(g, REAL, TUNABLE, ANY, 9.8, "m/s2", "gravitational acceleration")
#define INPUTS(X) \
    X(F, "N", "horizontal force on the cart")
#define STATES(X) \
    X(z, 0.0, "m", "cart position") \
    X(theta, 0.17453292519943295, "rad", "rod angle from straight up") \
    X(zdot, 0.0, "m/s", "cart velocity") \
    X(thetadot, 0.0, "rad/s", "rod angular velocity")

#include "model_table.h"

static void derivative(const double *v, const double *x, double *dx)
{
    const double m1 = v[P_m1], m2 = v[P_m2], l = v[P_l], b = v[P_b], g = v[P_g];
    const double F = v[U_F];
    const double theta = x[S_theta], zdot = x[S_zdot], thetadot = x[S_thetadot];
    const double s = sin(theta), c = cos(theta);
    const double M11 = m1 + m2;
    const double M12 = m1 * l / 2 * c;
    const double M22 = m1 * (l * l) / 4;
    const double r1 = m1 * l / 2 * (thetadot * thetadot) * s + F - b * zdot;
    const double r2 = m1 * g * l / 2 * s;
    const double det = M11 * M22 - M12 * M12;
    dx[S_z] = zdot;
    dx[S_theta] = thetadot;
    dx[S_zdot] = (M22 * r1 - M12 * r2) / det;
    dx[S_thetadot] = (M11 * r2 - M12 * r1) / det;
}
