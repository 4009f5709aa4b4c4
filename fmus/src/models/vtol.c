/* Design study F: planar VTOL aircraft with two rotors
 * (the equations of blocks/plants/vtol.py, in the same arithmetic order).
 *
 *   (mc + 2 mr) zddot         = -(fr + fl) sin(theta) - mu zdot
 *   (mc + 2 mr) hddot         = -(mc + 2 mr) g + (fr + fl) cos(theta)
 *   (Jc + 2 mr d^2) thetaddot = d (fr - fl)
 *
 * With saturate true the rotor forces are clipped to [0, f_max] (as np.clip).
 */
#include <math.h>

#define MODEL_NAME "VTOL"
#define MODEL_DESCRIPTION \
    "Planar VTOL aircraft (Beard & McLain design study F): rotor thrusts fr and fl, " \
    "lateral position z, altitude h and roll angle theta"

#define PARAMETERS(X) \
    X(mc, REAL, TUNABLE, POSITIVE, 1.0, "kg", "mass of the centre pod") \
    X(Jc, REAL, TUNABLE, POSITIVE, 0.0042, "kg.m2", "moment of inertia of the centre pod") \
    X(mr, REAL, TUNABLE, POSITIVE, 0.25, "kg", "mass of each rotor") \
    X(d, REAL, TUNABLE, POSITIVE, 0.3, "m", "distance from the centre to each rotor") \
    X(mu, REAL, TUNABLE, NONNEGATIVE, 0.1, "kg/s", "lateral drag coefficient") \
    X(g, REAL, TUNABLE, ANY, 9.81, "m/s2", "gravitational acceleration") \
    X(saturate, BOOLEAN, FIXED, ANY, 0, "", "clip fr and fl to [0, f_max] inside the plant") \
    X(f_max, REAL, TUNABLE, POSITIVE, 10.0, "N", "largest rotor thrust (used when saturate is true)")
#define INPUTS(X) \
    X(fr, "N", "thrust of the right rotor") \
    X(fl, "N", "thrust of the left rotor")
#define STATES(X) \
    X(z, 0.0, "m", "lateral position") \
    X(h, 0.0, "m", "altitude") \
    X(theta, 0.0, "rad", "roll angle") \
    X(zdot, 0.0, "m/s", "lateral velocity") \
    X(hdot, 0.0, "m/s", "vertical velocity") \
    X(thetadot, 0.0, "rad/s", "roll rate")

#include "model_table.h"

static double clip(double f, double f_max)
{
    return f < 0.0 ? 0.0 : (f > f_max ? f_max : f);
}

static void derivative(const double *v, const double *x, double *dx)
{
    const double mc = v[P_mc], Jc = v[P_Jc], mr = v[P_mr], d = v[P_d], mu = v[P_mu], g = v[P_g];
    double fr = v[U_fr], fl = v[U_fl];
    const double theta = x[S_theta], zdot = x[S_zdot], hdot = x[S_hdot], thetadot = x[S_thetadot];
    if (v[P_saturate] != 0) {
        fr = clip(fr, v[P_f_max]);
        fl = clip(fl, v[P_f_max]);
    }
    const double mass = mc + 2 * mr;
    const double F = fr + fl;
    dx[S_z] = zdot;
    dx[S_h] = hdot;
    dx[S_theta] = thetadot;
    dx[S_zdot] = (-F * sin(theta) - mu * zdot) / mass;
    dx[S_hdot] = -g + F * cos(theta) / mass;
    dx[S_thetadot] = d * (fr - fl) / (Jc + 2 * mr * (d * d));
}
