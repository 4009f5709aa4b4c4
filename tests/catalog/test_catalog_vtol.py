"""The design-study catalog for study F, the planar VTOL (HW F.12-F.14, F.18).

Every diagram ``diagrams/vtol_<design>.json`` is checked against numbers
computed here, independently of the code under test:

1. gains: the hover linearizations written from the constants of
   design-studies.md (longitudinal x = [h, hdot], B = [0; 1/(mc+2mr)];
   lateral x = [z, theta, zdot, thetadot] with zddot = -g theta - mu/(mc+2mr) zdot,
   B = [0; 0; 0; 1/(Jc+2 mr d^2)]) and the tuning stated in the descriptions
   give, with Ackermann's formula (``control.acker``, not the diagrams'
   ``place``), the diagrams' [K, ki]; the observer gains place the eigenvalues of
   A - L C (A2 - L2 C2) at the designed poles; the loopshaping controllers are
   rebuilt from the design rules (lead phase from the plant's phase at the
   crossover, gain from |L(j wc)| = 1, both with ``control.evalfr``);
2. behaviour, from nominal runs (alpha = 0): rise times within 20 % of tr_h
   and tr_z, overshoot that of zeta = 0.707 within 2 points, the rotor demands
   (F +- tau/d)/2 inside 0..10 N (the Mixer never clips), every z step ending
   within 0.05 m (1 % of the 5 m swing), the altitude within 0.25 m of h_r
   while the lateral moves tilt the thrust, and, with z_r held still, zero
   steady-state error and the observers' estimation error decaying to zero
   (but for the wind's, 3.);
3. the wind, a constant lateral force F_wind on z (the VTOL's F_wind input):
   the state feedback's lateral integrator rejects it (closed-loop DC gain
   from F_wind to z zero, nonzero without the integrator) and the VTOL leans
   into it, tan(theta) = F_wind / ((mc+2mr) g); the plain observer keeps the
   steady error -(A - L C)^-1 w, with w = [0, 0, g theta, 0] the linear
   model's miss at that tilt; the disturbance observers' dhat_F equals the altitude disturbance
   plus the model's hover error, while the lateral one, whose disturbance
   enters through the torque and cannot represent a lateral force, settles
   on the equivalent torque and steady error of -(A2 - L2 C2)^-1 [w; 0],
   z still reaching z_r through the integrator on the measured z;
4. robustness: one batch of 20 plants drawn with alpha = 0.2 per diagram, every
   run finite, every z step ending within 0.05 m and h within its tolerance;
5. loopshaping: PM, GM and crossover of the three loops (the outer one through
   the closed inner loop) with ``control.stability_margins`` from the diagram's
   controller blocks and plant models, and the tracking and noise bands.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from runner.diagram.load import load
from runner.simulation import simulate
from tests.catalog_support import pair

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"
STATE_DESIGNS = ("statefeedback", "observer", "dist_observer")
DESIGNS = STATE_DESIGNS + ("loopshape",)

# design-studies.md, section F, written out again on purpose.
MC, JC, MR, D, MU, G = 1.0, 0.0042, 0.25, 0.3, 0.1, 9.81
F_MAX = 10.0
MASS = MC + 2 * MR
J = JC + 2 * MR * D**2
TS = 0.01
H_STEP = 5.0
Z_SWING = 5.0  # the square wave 3 +- 2.5 m
HALF_PERIOD = 625  # steps: 0.08 Hz
N_HALVES = 6

# The tuning of the diagrams (their descriptions).
TR_H, P_IH = 3.0, -3.0
TR_TH, TR_Z, P_IZ = 0.5, 1.5, -4.0
ZETA = 0.707
OBS_FACTOR = 5.0
DIST_POLE = -1.0
H_DIST = 1.0  # F.14: hddot += 1 m/s^2
V_WIND = 1.0  # F.14: 1 m/s, applied as the lateral force of its drag, mu * v_wind
F_WIND = {"statefeedback": 0.1, "observer": 0.0, "dist_observer": MU * V_WIND, "loopshape": 0.0}  # F.12: 0.1 N
PM_SPEC = 60.0
WC = {"h": 3.0, "theta": 15.0, "z": 1.5}

Z_TOL = 0.01 * Z_SWING
H_TOL = 0.25
BATCH = 20

STATE_RECORD = [("vtol", "state"), ("h_ref", "out"), ("z_ref", "out"), ("ctrl_lon", "u"), ("ctrl_lat", "u"),
                ("mixer", "fr"), ("mixer", "fl")]
OBS_RECORD = STATE_RECORD + [("obs_lon", "xhat"), ("obs_lat", "xhat")]
RECORDS = {
    "statefeedback": STATE_RECORD,
    "observer": OBS_RECORD,
    "dist_observer": OBS_RECORD + [("obs_lon", "dhat"), ("obs_lat", "dhat")],
    "loopshape": [("vtol", "state"), ("h_ref", "out"), ("z_ref", "out"), ("F", "out"), ("tau", "out")],
}
EFFORT = {"loopshape": (("F", "out"), ("tau", "out"))}
LON, LAT = [1, 4], [0, 2, 3, 5]  # plant state indices of the two design models


def path(design: str) -> Path:
    return DIAGRAMS / f"vtol_{design}.json"


def lon_model():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1 / MASS]])
    C = np.array([[1.0, 0.0]])
    return A, B, C, C


def lat_model():
    A = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, -G, -MU / MASS, 0.0], [0.0, 0.0, 0.0, 0.0]])
    B = np.array([[0.0], [0.0], [0.0], [1 / J]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    Cr = np.array([[1.0, 0.0, 0.0, 0.0]])
    return A, B, C, Cr


def controller_poles(loop: str) -> np.ndarray:
    if loop == "lon":
        return np.concatenate([pair(2.2 / TR_H, ZETA), [P_IH]])
    return np.concatenate([pair(2.2 / TR_TH, ZETA), pair(2.2 / TR_Z, ZETA), [P_IZ]])


def observer_poles(loop: str) -> np.ndarray:
    if loop == "lon":
        return pair(OBS_FACTOR * 2.2 / TR_H, ZETA)
    return np.concatenate([pair(OBS_FACTOR * 2.2 / TR_TH, ZETA), pair(OBS_FACTOR * 2.2 / TR_Z, ZETA)])


def controller_gains(loop: str):
    """[K, ki] by Ackermann's formula on A1 = [[A, 0], [-Cr, 0]], B1 = [B; 0] (book eq. 12.1)."""
    import control as ct

    A, B, _, Cr = lon_model() if loop == "lon" else lat_model()
    n = A.shape[0]
    A1 = np.block([[A, np.zeros((n, 1))], [-Cr, np.zeros((1, 1))]])
    B1 = np.vstack([B, [[0.0]]])
    K1 = np.atleast_2d(np.asarray(ct.acker(A1, B1, controller_poles(loop)), dtype=float))
    return K1[:, :n], float(K1[0, n]), A1, B1


def overshoot_for(zeta: float) -> float:
    return 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))


# -- runs ---------------------------------------------------------------------------------------


def run(design: str, batch: int = 1, **overrides):
    diagram = load(path(design), overrides=overrides)
    result = simulate(diagram, record=RECORDS[design], batch=batch)
    assert result.status == "ok", result.error
    return diagram, result


@pytest.fixture(scope="module")
def runs():
    """Runs cached by (design, overrides): ``runs("observer", alpha=0.0)``."""
    cache = {}

    def get(design: str, **overrides):
        key = (design, tuple(sorted(overrides.items())))
        if key not in cache:
            cache[key] = run(design, **overrides)
        return cache[key]

    return get


def nominal(runs, design):
    return runs(design, alpha=0.0)


def still(runs, design, **extra):
    """z_r held at 3 m (one lateral move at t = 0), nominal plant unless told."""
    return runs(design, **{"alpha": 0.0, "z_amplitude": 0.0, **extra})


def sig(result, block: str, port: str, row: int = 0) -> np.ndarray:
    v = result.signals[(block, port)][:, row]
    return v[:, 0] if v.shape[1] == 1 else v


def efforts(design: str, result, row: int = 0):
    (fb, fp), (tb, tp) = EFFORT.get(design, (("ctrl_lon", "u"), ("ctrl_lat", "u")))
    return sig(result, fb, fp, row), sig(result, tb, tp, row)


def half_periods(n_samples: int):
    """(start, end) of each half period of z_r, the end exclusive."""
    return [(i * HALF_PERIOD, min((i + 1) * HALF_PERIOD, n_samples)) for i in range(N_HALVES)]


def rise_and_overshoot(t, y, start, target):
    z = (y - start) / (target - start)
    i10 = np.flatnonzero(z >= 0.1)[0]
    i90 = np.flatnonzero(z >= 0.9)[0]
    return t[i90] - t[i10], max(100 * (z.max() - 1), 0.0)


def estimation_errors(result, row: int = 0):
    x = sig(result, "vtol", "state", row)
    return x[:, LON] - sig(result, "obs_lon", "xhat", row), x[:, LAT] - sig(result, "obs_lat", "xhat", row)


def lean(F_wind: float, mass: float = MASS) -> float:
    """Roll angle at rest in the wind: thrust T with T sin(theta) = F_wind, T cos(theta) = mass g."""
    return math.atan2(F_wind, mass * G)


def wind_miss(F_wind: float, mass: float = MASS) -> np.ndarray:
    """w such that the resting plant obeys 0 = A x + B tau + w in the lateral design model.

    At rest the true zddot is 0, the model's -g theta, so w = [0, 0, g theta, 0].
    """
    return np.array([0.0, 0.0, G * lean(F_wind, mass), 0.0])


def lateral_do_steady_error(diagram, F_wind: float, mass: float = MASS) -> np.ndarray:
    """[x - xhat; d - dhat] at rest from 0 = (A2 - L2 C2) [e; e_d] + [w; 0] (no torque acts, d = 0)."""
    A, B, C, _ = lat_model()
    obs = diagram.blocks["obs_lat"].p
    L2 = np.vstack([np.asarray(obs["L"]), np.asarray(obs["Ld"])])
    A2 = np.block([[A, B], [np.zeros((1, 5))]])
    C2 = np.hstack([C, np.zeros((2, 1))])
    return -np.linalg.solve(A2 - L2 @ C2, np.append(wind_miss(F_wind, mass), 0.0))


# -- 0. the catalog loads -----------------------------------------------------------------------


@pytest.mark.parametrize("design", DESIGNS)
def test_diagram_loads(design):
    diagram = load(path(design))
    assert diagram.name == f"vtol_{design}"
    assert diagram.Ts == TS
    plant = diagram.blocks["vtol"].p
    assert (plant["mc"], plant["Jc"], plant["mr"], plant["d"], plant["mu"], plant["g"]) == (MC, JC, MR, D, MU, G)
    mixer = diagram.blocks["mixer"].p
    assert (mixer["d"], mixer["f_max"]) == (D, F_MAX)
    z_ref = diagram.blocks["z_ref"].p
    assert (abs(float(z_ref["amplitude"][0])), float(z_ref["offset"][0]), z_ref["frequency"]) == (2.5, 3.0, 0.08)


# -- 1. gains -----------------------------------------------------------------------------------


@pytest.mark.parametrize("design", STATE_DESIGNS)
@pytest.mark.parametrize("loop", ["lon", "lat"])
def test_controller_gains_recomputed(design, loop):
    K, ki, A1, B1 = controller_gains(loop)
    diagram = load(path(design))
    p = diagram.parameters
    np.testing.assert_allclose(p[f"K_{loop}"], K, rtol=1e-8)
    assert p[f"ki_{loop}"] == pytest.approx(ki, rel=1e-8)
    ctrl = diagram.blocks[f"ctrl_{loop}"].p
    np.testing.assert_allclose(ctrl["K"], K, rtol=1e-8)
    assert float(np.asarray(ctrl["ki"]).item()) == pytest.approx(ki, rel=1e-8)
    assert bool(p[f"controllable_{loop}"])
    got = np.sort_complex(np.linalg.eigvals(A1 - B1 @ np.hstack([K, [[ki]]])))
    np.testing.assert_allclose(got, np.sort_complex(controller_poles(loop)), atol=1e-8)


@pytest.mark.parametrize("design", STATE_DESIGNS)
def test_hover_thrust_and_limits(design):
    diagram = load(path(design))
    lon, lat = diagram.blocks["ctrl_lon"].p, diagram.blocks["ctrl_lat"].p
    assert lon["u_e"].item() == pytest.approx(MASS * G, rel=1e-15)
    assert (lon["lower"].item(), lon["upper"].item()) == (0.0, 2 * F_MAX)
    assert lat["limit"].item() == pytest.approx(D * F_MAX)
    if design != "statefeedback":
        assert diagram.blocks["obs_lon"].p["u_e"].item() == pytest.approx(MASS * G, rel=1e-15)


@pytest.mark.parametrize("design", ["observer", "dist_observer"])
@pytest.mark.parametrize("loop", ["lon", "lat"])
def test_observer_gains_place_the_observer_poles(design, loop):
    import control as ct

    A, B, C, _ = lon_model() if loop == "lon" else lat_model()
    obs = load(path(design)).blocks[f"obs_{loop}"].p
    L = np.asarray(obs["L"])
    if design == "observer":
        poles = observer_poles(loop)
        got = np.linalg.eigvals(A - L @ C)
    else:
        n, p = A.shape[0], C.shape[0]
        A2 = np.block([[A, B], [np.zeros((1, n + 1))]])
        C2 = np.hstack([C, np.zeros((p, 1))])
        L = np.vstack([L, np.asarray(obs["Ld"])])
        poles = np.concatenate([observer_poles(loop), [DIST_POLE]])
        got = np.linalg.eigvals(A2 - L @ C2)
        A, C = A2, C2
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(poles), atol=1e-7)
    # with two outputs L is not unique: the same algorithm on the same poles, up to its iteration
    np.testing.assert_allclose(L, np.asarray(ct.place(A.T, C.T, poles)).T, rtol=1e-5)


@pytest.mark.parametrize("design", STATE_DESIGNS)
def test_disturbances_are_the_books(design):
    """The wind is a constant lateral force into vtol.F_wind; the F.14 altitude disturbance an
    external vertical force d_F, half on each rotor after the Mixer; nothing else."""
    diagram = load(path(design))
    blocks, wiring = diagram.blocks, diagram.wiring
    assert blocks["vtol"].p["wind"] is True
    assert wiring[("vtol", "F_wind")] == ("wind", "out")
    assert diagram.types["wind"] == "Constant"
    assert float(blocks["wind"].p["value"][0]) == pytest.approx(F_WIND[design], rel=1e-15)
    split = [b for b, t in diagram.types.items() if t == "Disturbance"]
    if design == "dist_observer":
        assert sorted(split) == ["alt_l", "alt_r"]
        assert wiring[("vtol", "fr")] == ("alt_r", "out") and wiring[("vtol", "fl")] == ("alt_l", "out")
        for b in split:
            assert float(blocks[b].p["amplitude"][0]) == pytest.approx(MASS * H_DIST / 2, rel=1e-15)
    else:
        assert split == []
        assert wiring[("vtol", "fr")] == ("mixer", "fr") and wiring[("vtol", "fl")] == ("mixer", "fl")


# loopshaping design rules, applied with python-control's own frequency responses


def loopshape_design():
    """Plants and controllers of the F.18 design rebuilt from the rules in vtol_loopshape's description."""
    import control as ct

    s = ct.tf("s")

    def lead(w, M):
        return M * (s + w / math.sqrt(M)) / (s + w * math.sqrt(M))

    def lpf(p):
        return p / (s + p)

    def shape(plant, rest, wc, sign=1.0):
        """sign k lead(wc, M) rest: the lead adds what PM_SPEC needs, k > 0 makes |L(j wc)| = 1."""
        base = ct.evalfr(sign * plant * rest, 1j * wc)
        phi = (math.radians(PM_SPEC) - math.pi - np.angle(base) + math.pi) % (2 * math.pi) - math.pi
        M = (1 + math.sin(phi)) / (1 - math.sin(phi))
        C0 = lead(wc, M) * rest
        k = 1 / abs(ct.evalfr(plant * C0, 1j * wc))
        return sign * k * C0

    P_h = 1 / (MASS * s**2)
    P_th = 1 / (J * s**2)
    P_z = -G / (s * (s + MU / MASS))
    wh, wt, wz = WC["h"], WC["theta"], WC["z"]
    C_h = shape(P_h, (s + wh / 10) / s * lpf(10 * wh), wh)
    C_th = shape(P_th, lpf(6 * wt), wt)
    C_z = shape(P_z, lpf(20 * wz), wz, sign=-1.0)  # P_z < 0: a negative gain closes a negative feedback
    return {"P_h": P_h, "P_th": P_th, "P_z": P_z, "C_h": C_h, "C_th": C_th, "C_z": C_z,
            "F_h": lpf(0.6) ** 2, "F_z": lpf(0.8) ** 2}


def block_tf(diagram, name: str):
    import control as ct

    p = diagram.blocks[name].p
    return ct.tf(np.asarray(p["num"], dtype=float), np.asarray(p["den"], dtype=float))


def param_tf(diagram, name: str):
    import control as ct

    from runner.diagram.parameters import den, num

    G_ = diagram.parameters[name]
    return ct.tf(num(G_), den(G_))


FREQS = np.logspace(-3, 3, 61)


@pytest.mark.parametrize("name", ["C_h", "C_th", "C_z", "F_h", "F_z"])
def test_loopshaping_controllers_follow_the_design_rules(name):
    want = loopshape_design()[name]
    got = block_tf(load(path("loopshape")), name)
    assert len(got.den[0][0]) == len(want.den[0][0])
    np.testing.assert_allclose(got(1j * FREQS), want(1j * FREQS), rtol=1e-8)


@pytest.mark.parametrize("name", ["P_h", "P_th", "P_z"])
def test_loopshaping_plant_models_are_the_constants(name):
    want = loopshape_design()[name]
    got = param_tf(load(path("loopshape")), name)
    np.testing.assert_allclose(got(1j * FREQS), want(1j * FREQS), rtol=1e-12)


# -- 2. behaviour -------------------------------------------------------------------------------


@pytest.mark.parametrize("design", STATE_DESIGNS)
def test_altitude_rise_time_and_overshoot(runs, design):
    _, result = nominal(runs, design)
    h = sig(result, "vtol", "state")[:, 1]
    rise, overshoot = rise_and_overshoot(result.t, h, 0.0, H_STEP)
    assert rise == pytest.approx(TR_H, rel=0.2)
    assert abs(overshoot - overshoot_for(ZETA)) < 2.0


@pytest.mark.parametrize("design", STATE_DESIGNS)
def test_lateral_rise_time_and_overshoot(runs, design):
    _, result = nominal(runs, design)
    t, ref, z = result.t, sig(result, "z_ref", "out"), sig(result, "vtol", "state")[:, 0]
    for a, b in half_periods(len(t)):
        if a == 0 and design == "dist_observer":
            continue  # the 0.5 m first move coincides with the disturbance observer's transient
        rise, overshoot = rise_and_overshoot(t[a:b] - t[a], z[a:b], z[a], ref[a])
        assert rise == pytest.approx(TR_Z, rel=0.2)
        assert abs(overshoot - overshoot_for(ZETA)) < 2.0


@pytest.mark.parametrize("design", DESIGNS)
def test_rotor_demands_within_0_to_10_N(runs, design):
    _, result = nominal(runs, design)
    F, tau = efforts(design, result)
    fr, fl = (F + tau / D) / 2, (F - tau / D) / 2
    for f in (fr, fl):
        assert np.all((f > 0.0) & (f < F_MAX))


@pytest.mark.parametrize("design", DESIGNS)
def test_every_lateral_step_settles(runs, design):
    _, result = nominal(runs, design)
    ref, z = sig(result, "z_ref", "out"), sig(result, "vtol", "state")[:, 0]
    for _, b in half_periods(len(ref)):
        assert abs(ref[b - 1] - z[b - 1]) < Z_TOL


@pytest.mark.parametrize("design", DESIGNS)
def test_altitude_holds_while_the_vtol_moves_sideways(runs, design):
    _, result = nominal(runs, design)
    h = sig(result, "vtol", "state")[:, 1]
    assert np.max(np.abs(h[result.t > 10.0] - H_STEP)) < H_TOL


@pytest.mark.parametrize("design", DESIGNS)
def test_zero_steady_state_error_with_z_r_still(runs, design):
    _, result = still(runs, design)
    x = sig(result, "vtol", "state")[-1]
    assert abs(x[1] - H_STEP) < 1e-3
    assert abs(x[0] - 3.0) < 1e-3
    assert abs(x[2] - lean(F_WIND[design])) < 1e-6


def steady_estimation_errors(design: str, diagram):
    """Where the estimation errors settle at rest, nominal plant: zero, except the lateral one of
    the disturbance observer, which the wind drives (it is not a torque)."""
    if design == "observer":
        return np.zeros(2), np.zeros(4)
    return np.zeros(2), lateral_do_steady_error(diagram, F_WIND[design])[:4]


@pytest.mark.parametrize("design", ["observer", "dist_observer"])
def test_estimation_error_settles_when_still(runs, design):
    diagram, result = still(runs, design)
    e_lon, e_lat = estimation_errors(result)
    s_lon, s_lat = steady_estimation_errors(design, diagram)
    assert np.max(np.abs(e_lat[:300] - s_lat)) > 1e-4  # the move to z = 3 m disturbs the estimate
    for k in (2499, len(result.t) - 1):
        assert np.max(np.abs(e_lon[k] - s_lon)) < 1e-5
        assert np.max(np.abs(e_lat[k] - s_lat)) < 1e-5


@pytest.mark.parametrize("design", ["observer", "dist_observer"])
def test_estimation_error_grows_with_each_move_and_decays(runs, design):
    diagram, result = nominal(runs, design)
    e_lon, e_lat = estimation_errors(result)
    s_lon, s_lat = steady_estimation_errors(design, diagram)
    for a, b in half_periods(len(result.t))[1:]:
        for e in (e_lon - s_lon, e_lat - s_lat):
            peak = np.max(np.abs(e[a:b]))
            assert np.max(np.abs(e[b - 1])) < 0.05 * peak


# -- 3. the wind --------------------------------------------------------------------------------


def test_wind_is_rejected_only_through_the_lateral_integrator():
    """Linear closed loop of the lateral design with the wind's input E = [0; 0; 1/M; 0]."""
    import control as ct

    A, B, _, Cr = lat_model()
    E = np.array([[0.0], [0.0], [1 / MASS], [0.0]])
    K, ki, A1, B1 = controller_gains("lat")
    E1 = np.vstack([E, [[0.0]]])
    x_ss = -np.linalg.solve(A1 - B1 @ np.hstack([K, [[ki]]]), E1[:, 0])  # per newton of wind
    assert abs(x_ss[0]) < 1e-12  # z
    assert x_ss[1] == pytest.approx(1 / (MASS * G), rel=1e-12)  # theta: the lean
    K0 = np.atleast_2d(np.asarray(ct.acker(A, B, controller_poles("lat")[:4]), dtype=float))
    z_without = (Cr @ -np.linalg.solve(A - B @ K0, E[:, 0])).item()
    assert abs(z_without) > 0.01  # the same poles without the integrator: the wind pushes z away


@pytest.mark.parametrize("alpha", [0.0, 0.2])
def test_statefeedback_rejects_the_wind_force(runs, alpha):
    diagram, result = still(runs, "statefeedback", alpha=alpha)
    values = diagram.blocks["vtol"].values
    mass = values["mc"][0] + 2 * values["mr"][0]
    x = sig(result, "vtol", "state")[-1]
    assert abs(x[0] - 3.0) < 1e-6
    assert x[2] == pytest.approx(lean(F_WIND["statefeedback"], mass), rel=1e-6)
    assert abs(sig(result, "ctrl_lat", "u")[-1]) < 1e-8  # at rest no torque: the tilt holds


def test_plain_observer_keeps_a_steady_error_under_the_wind(runs):
    F_wind = F_WIND["statefeedback"]  # F.12's wind, 0.1 N
    diagram, result = still(runs, "observer", F_wind=F_wind)
    A, _, C, _ = lat_model()
    L = np.asarray(diagram.blocks["obs_lat"].p["L"])
    e_ss = -np.linalg.solve(A - L @ C, wind_miss(F_wind))  # e' = (A - L C) e + w at rest
    # altitude: the model's hddot = (F - F_e)/M misses the true 0 by the extra thrust of the lean
    A_h, _, C_h, _ = lon_model()
    w_h = np.array([0.0, -(math.hypot(MASS * G, F_wind) - MASS * G) / MASS])
    e_h_ss = -np.linalg.solve(A_h - np.asarray(diagram.blocks["obs_lon"].p["L"]) @ C_h, w_h)
    e_lon, e_lat = estimation_errors(result)
    assert np.max(np.abs(e_ss)) > 1e-3  # far above the 1e-5 to which the undisturbed error decays
    np.testing.assert_allclose(e_lat[-1], e_ss, rtol=1e-4, atol=1e-8)
    np.testing.assert_allclose(e_lon[-1], e_h_ss, rtol=1e-3, atol=1e-9)
    x = sig(result, "vtol", "state")[-1]
    assert abs(x[0] - 3.0) < 1e-6 and abs(x[1] - H_STEP) < 1e-6  # the integrators on the measured h, z track
    assert x[2] == pytest.approx(lean(F_wind), rel=1e-6)


@pytest.mark.parametrize("alpha", [0.0, 0.2])
def test_disturbance_estimates(runs, alpha):
    """dhat_F -> the altitude disturbance plus the model's error at hover; the lateral observer,
    which can only explain a torque, -> the equivalent torque of the wind and a steady error."""
    diagram, result = still(runs, "dist_observer", alpha=alpha)
    values = diagram.blocks["vtol"].values
    mass = values["mc"][0] + 2 * values["mr"][0]
    assert (mass != MASS) == (alpha > 0)
    F_wind = MU * V_WIND  # the diagram's nominal mu
    thrust = math.hypot(mass * G, F_wind)  # total thrust at rest, leaning into the wind
    dhat_F, dhat_tau = sig(result, "obs_lon", "dhat"), sig(result, "obs_lat", "dhat")
    assert dhat_F[-1] == pytest.approx(MASS * H_DIST + MASS * G - thrust, abs=1e-5)
    steady = lateral_do_steady_error(diagram, F_wind, mass)
    assert dhat_tau[-1] == pytest.approx(-steady[4], rel=1e-4)  # no torque acts: dhat = -(d - dhat)
    assert abs(steady[4]) > 1e-3
    e_lon, e_lat = estimation_errors(result)
    assert np.max(np.abs(e_lon[-1])) < 1e-5
    np.testing.assert_allclose(e_lat[-1], steady[:4], rtol=1e-4, atol=1e-8)
    x = sig(result, "vtol", "state")[-1]
    assert abs(x[0] - 3.0) < 1e-6  # the integrator on the measured z: z = z_r although zhat misses it
    assert abs(steady[0]) > 1e-3  # by this much, which an integrator on zhat would leave in z
    assert x[2] == pytest.approx(lean(F_wind, mass), rel=1e-6)


# -- 4. robustness ------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("design", DESIGNS)
def test_twenty_uncertain_plants_track(design):
    diagram, result = run(design, batch=BATCH, alpha=0.2)
    mc = diagram.blocks["vtol"].values["mc"]
    assert np.ptp(mc) > 0.2 * MC  # the rows are different plants
    x = result.signals[("vtol", "state")]
    assert np.all(np.isfinite(x))
    ref = sig(result, "z_ref", "out")
    for _, b in half_periods(len(ref)):
        assert np.max(np.abs(ref[b - 1] - x[b - 1, :, 0])) < Z_TOL
    h_tol = 0.01 * H_STEP if design == "loopshape" else H_TOL
    assert np.max(np.abs(x[-1, :, 1] - H_STEP)) < h_tol


# -- 5. loopshaping margins and bands -----------------------------------------------------------


def loops(diagram) -> dict:
    import control as ct

    P_h, P_th, P_z = (param_tf(diagram, n) for n in ("P_h", "P_th", "P_z"))
    C_h, C_th, C_z = (block_tf(diagram, n) for n in ("C_h", "C_th", "C_z"))
    L_th = P_th * C_th
    return {"h": P_h * C_h, "theta": L_th, "z": ct.minreal(P_z * ct.feedback(L_th, 1), verbose=False) * C_z}


# (loop, tracking: |L| >= bound below w, noise: |L| <= bound above w)
BANDS = {
    "h": ((0.1, 100.0), (100.0, 0.01)),
    "theta": ((0.1, 1000.0), (100.0, 0.1)),
    "z": ((0.05, 100.0), (30.0, 0.01)),
}


@pytest.fixture(scope="module")
def loopshape_loops():
    return loops(load(path("loopshape")))


@pytest.mark.parametrize("loop", ["h", "theta", "z"])
def test_phase_margin_and_crossover(loopshape_loops, loop):
    import control as ct

    L = loopshape_loops[loop]
    _, pm, _, _, wc, _ = ct.stability_margins(L)
    assert pm == pytest.approx(PM_SPEC, abs=3.0)
    assert wc == pytest.approx(WC[loop], rel=0.1)
    assert abs(abs(ct.evalfr(L, 1j * wc)) - 1) < 1e-6


@pytest.mark.parametrize("loop", ["h", "theta", "z"])
def test_gain_margins(loopshape_loops, loop):
    """Every phase crossover above the gain crossover leaves a factor 5; the one below it of the
    type-3 altitude loop (conditionally stable) a reduction by a factor 10."""
    import control as ct

    L = loopshape_loops[loop]
    wc = ct.stability_margins(L)[4]
    gms, _, _, w180, _, _ = ct.stability_margins(L, returnall=True)
    assert len(w180)
    for gm, w in zip(gms, w180):
        if w > wc:
            assert gm > 5.0
        else:
            assert loop == "h" and gm < 0.1


@pytest.mark.parametrize("loop", ["h", "theta", "z"])
def test_tracking_and_noise_bands(loopshape_loops, loop):
    L = loopshape_loops[loop]
    (w_track, low), (w_noise, high) = BANDS[loop]
    w_low = np.logspace(-3, math.log10(w_track), 200)
    w_high = np.logspace(math.log10(w_noise), 4, 200)
    assert np.min(np.abs(L(1j * w_low))) >= low
    assert np.max(np.abs(L(1j * w_high))) <= high


def test_closed_loops_are_stable(loopshape_loops):
    import control as ct

    for L in loopshape_loops.values():
        assert np.max(ct.poles(ct.feedback(L, 1)).real) < 0


def test_loopshaping_reference_response(runs):
    """The prefilters take the lead's overshoot out: small overshoot, z settled within each half period."""
    _, result = nominal(runs, "loopshape")
    t, ref, x = result.t, sig(result, "z_ref", "out"), sig(result, "vtol", "state")
    _, h_over = rise_and_overshoot(t, x[:, 1], 0.0, H_STEP)
    assert h_over < 2.0
    for a, b in half_periods(len(t)):
        _, overshoot = rise_and_overshoot(t[a:b] - t[a], x[a:b, 0], x[a, 0], ref[a])
        assert overshoot < 2.0
    assert abs(x[-1, 1] - H_STEP) < 0.01 * H_STEP
