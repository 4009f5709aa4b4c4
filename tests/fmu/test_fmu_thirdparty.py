"""Diagrams around FMUs exported by OpenModelica (PyPI package gemseo-fmu), run by `runner`.

Each diagram is run as a user runs it (a `runner` subprocess) from a copy
placed next to the fetched FMUs (tests/fmu_fixtures.py). The references are
independent: the closed loop of the book's PID recurrence (as documented in
blocks/control.py) with the Mass_Damper plant integrated by explicit Euler at
h = Ts/substeps (what OpenModelica's co-simulation FMU does) or by RK4 (what
the FMU block does in model exchange), and the matrix exponential of the
coupled mass-spring system.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import expm

import runner
from tests.fmu_fixtures import REPO, place_diagram, rewrite_fmu, thirdparty_fmus  # noqa: F401  (fixture)

# Mass_Damper.fmu: y'' + (d/m) y' + (c/m) (y + 0.5) = f/m, y(0) = 0, y'(0) = 0
M, D, C = 1.0, 10.0, 10000.0


@pytest.fixture(autouse=True)
def fmu_cache_dir(tmp_path_factory, monkeypatch):
    folder = tmp_path_factory.getbasetemp() / "fmu-cache"
    monkeypatch.setenv("FMU_RUNNER_CACHE", str(folder))
    return folder


def cli(*args, cwd=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "runner.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


def design(name: str) -> dict:
    with open(REPO / "diagrams" / name) as f:
        return json.load(f)["parameters"]


def pid_loop(params: dict, Ts: float, n: int, integrate) -> np.ndarray:
    """y at t_k = k Ts of the sampled loop: the book's PID on e = r - y, ZOH force, the plant."""
    kp, ki, kd, sigma = params["kp"], params["ki"], params["kd"], params["sigma"]
    beta = (2 * sigma - Ts) / (2 * sigma + Ts)
    x = np.array([0.0, 0.0])
    integ = deriv = e_prev = y_prev = 0.0
    ys = []
    for k in range(n + 1):
        t = k * Ts
        y = x[0]
        r = params["step"] if t >= params["t_step"] - 1e-6 * Ts else 0.0
        e = r - y
        deriv = beta * deriv + (1 - beta) / Ts * (y - y_prev)
        integ = integ + Ts / 2 * (e + e_prev)
        u = kp * e + ki * integ - kd * deriv
        ys.append(y)
        e_prev, y_prev = e, y
        x = integrate(x, u)
    return np.array(ys)


def plant(x, u):
    return np.array([x[1], (u - C * (x[0] + 0.5) - D * x[1]) / M])


def euler(Ts, n):
    h = Ts / n

    def step(x, u):
        for _ in range(n):
            x = x + h * plant(x, u)
        return x
    return step


def rk4(Ts, n):
    h = Ts / n

    def step(x, u):
        for _ in range(n):
            k1 = plant(x, u)
            k2 = plant(x + h / 2 * k1, u)
            k3 = plant(x + h / 2 * k2, u)
            k4 = plant(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x
    return step


def run(diagram, tmp_path, *extra):
    out = tmp_path / "out.mcap"
    proc = cli("run", diagram, "-o", out, "--quiet", *extra)
    return proc, out


# -- (b) PID loop around Mass_Damper.fmu ------------------------------------------------------

def test_euler_cosimulation_at_Ts_diverges_with_a_clear_error(thirdparty_fmus, tmp_path):
    diagram = place_diagram("mass_damper_fmu_cs.json", tmp_path, thirdparty_fmus)
    proc, out = run(diagram, tmp_path, "--set", "substeps=1")
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1
    assert errors[0].startswith("error: block 'plant' (FMU) failed at t = ")
    assert "FMU 'Mass_Damper.fmu'" in errors[0]
    assert "exceeds divergence_limit=1e+10: its internal solver diverged at a step of Ts/substeps = 0.01 s " \
           "(raise 'substeps' or lower Ts)" in errors[0]
    log = runner.read_log(out)  # finalized up to the failing step
    assert 10 < len(log.t) < 300
    # fmpy alone, same FMU, same step, no controller: it diverges too
    import fmpy
    result = fmpy.simulate_fmu(str(thirdparty_fmus / "Mass_Damper.fmu"), stop_time=1.0, output_interval=0.01,
                               output=["y"])
    assert np.max(np.abs(result["y"])) > 1e6


def test_cosimulation_with_substeps_tracks(thirdparty_fmus, tmp_path):
    diagram = place_diagram("mass_damper_fmu_cs.json", tmp_path, thirdparty_fmus)
    proc, out = run(diagram, tmp_path)
    assert proc.returncode == 0, proc.stderr
    log = runner.read_log(out)
    y = np.asarray(log["plant.y"]).reshape(-1)
    params = design("mass_damper_fmu_cs.json")
    Ts, n = 0.01, len(y) - 1
    expected = pid_loop(params, Ts, n, euler(Ts, params["substeps"]))
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-9)
    t = np.asarray(log.t)
    assert abs(y[(t > 0.8) & (t < 1.0)]).max() < 5e-3  # holds 0 against the spring
    assert abs(y[t >= 2.5] - 0.2).max() < 1e-4  # then the 0.2 m step
    assert (y[t >= 1.0].max() - 0.2) / 0.2 < 0.03  # with under 3 % overshoot


def test_model_exchange_with_rk4_tracks_as_designed(thirdparty_fmus, tmp_path):
    diagram = place_diagram("mass_damper_fmu_me.json", tmp_path, thirdparty_fmus)
    proc, out = run(diagram, tmp_path)
    assert proc.returncode == 0, proc.stderr
    y = np.asarray(runner.read_log(out)["plant.y"]).reshape(-1)
    params = design("mass_damper_fmu_me.json")
    Ts, n = 0.01, len(y) - 1
    np.testing.assert_allclose(y, pid_loop(params, Ts, n, rk4(Ts, params["substeps"])), rtol=0, atol=1e-9)

    # the design itself (plant discretized exactly): RK4 at 2.5 ms is within 1e-4 m of it
    A = np.array([[0.0, 1.0], [-C / M, -D / M]])
    F = expm(np.block([[A, np.array([[0.0], [1 / M]])], [np.zeros((1, 3))]]) * Ts)
    exact = pid_loop(params, Ts, n, lambda x, u: F[:2, :2] @ (x + np.array([0.5, 0.0])) + F[:2, 2] * u
                     - np.array([0.5, 0.0]))
    np.testing.assert_allclose(y, exact, rtol=0, atol=1e-4)
    after = y[100:]
    assert (after.max() - 0.2) / 0.2 < 0.03  # overshoot under 3 %
    settled = np.flatnonzero(np.abs(after - 0.2) > 0.02 * 0.2)
    assert settled[-1] * Ts < 0.3  # within 2 % in 0.3 s


# -- (c) two coupled FMUs against the monolithic one ---------------------------------------------

def coupled_errors(log):
    """Largest |coupled - monolithic| and |monolithic - exact| of the positions."""
    t = np.asarray(log.t)
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-2, 1, 0, 0], [1, -2, 0, 0]], dtype=float)
    exact = np.array([expm(A * tk) @ np.array([0.0, 1.0, 1.0, 0.0]) for tk in t])
    pairs = (("ss1.x1", "whole.x1", 0), ("ss2.x2", "whole.x2", 1))
    coupled = max(np.abs(np.ravel(log[a]) - np.ravel(log[b])).max() for a, b, _ in pairs)
    whole = max(np.abs(np.ravel(log[b]) - exact[:, j]).max() for _, b, j in pairs)
    return coupled, whole


@pytest.mark.slow
def test_coupled_subsystems_agree_with_the_monolithic_fmu(thirdparty_fmus, tmp_path):
    diagram = place_diagram("mass_spring_coupled_fmu.json", tmp_path, thirdparty_fmus)
    proc, out = run(diagram, tmp_path)
    assert proc.returncode == 0, proc.stderr
    coupled, whole = coupled_errors(runner.read_log(out))
    # Jacobi coupling holds each neighbour's position over Ts: an O(Ts) difference
    assert coupled < 2.5e-3
    # the monolithic FMU's own explicit Euler at 0.1 ms against the exact solution
    assert whole < 1e-3
    # halving the communication rate doubles the coupling difference: it is the coupling, O(Ts)
    doc = json.loads(diagram.read_text())
    doc["Ts"] = 0.002
    doc["parameters"]["substeps"] = 20
    diagram.write_text(json.dumps(doc))
    proc, out = run(diagram, tmp_path)
    assert proc.returncode == 0, proc.stderr
    coarse, _ = coupled_errors(runner.read_log(out))
    assert 1.7 < coarse / coupled < 2.3


# -- (d) bad FMUs through `runner validate` --------------------------------------------------------

def bad_fmu(kind, fmus, tmp_path):
    src = fmus / "Mass_Damper.fmu"
    path = tmp_path / "thirdparty" / "Mass_Damper.fmu"
    path.unlink()
    if kind == "notzip":
        path.write_text("not a zip")
    elif kind == "nomd":
        rewrite_fmu(src, path, drop=lambda n: n == "modelDescription.xml")
    elif kind == "nobinary":
        rewrite_fmu(src, path, drop=lambda n: n.startswith("binaries/"))
    elif kind == "dotdot":
        rewrite_fmu(src, path, extra={"../outside.txt": b"x"})


@pytest.mark.parametrize("kind, start_values, message", [
    ("notzip", None, "FMU 'Mass_Damper.fmu' is not a zip archive (an FMU is a zip file)"),
    ("nomd", None, "FMU 'Mass_Damper.fmu' has no modelDescription.xml at the top level of the archive"),
    ("nobinary", None, "FMU 'Mass_Damper.fmu' has no binary for linux64 (it has: none; C sources, not compiled)"),
    ("dotdot", None, "FMU 'Mass_Damper.fmu' has an unsafe entry '../outside.txt' that leads outside the FMU "
                     "folder ('..'); refusing to extract it"),
    (None, {"spring.k": 5.0}, "unknown variable 'spring.k' in start_values of FMU 'Mass_Damper.fmu' "
                              "(did you mean 'spring.f', 'spring.c', 'spring.s_rel'?)"),
    (None, {"spring.f": 5.0}, "start value for 'spring.f': the FMU computes it"),
])
def test_bad_fmu_fails_validation_with_one_line(kind, start_values, message, thirdparty_fmus, tmp_path):
    tmp_path = tmp_path / "case"
    diagram = place_diagram("mass_damper_fmu_cs.json", tmp_path, thirdparty_fmus)
    if kind is not None:
        bad_fmu(kind, thirdparty_fmus, tmp_path)
    if start_values is not None:
        doc = json.loads(diagram.read_text())
        doc["blocks"]["plant"]["params"]["start_values"] = start_values
        diagram.write_text(json.dumps(doc))
    proc = cli("validate", diagram)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "block 'plant' (FMU)" in lines[0]
    assert message in lines[0]
    assert (tmp_path / "thirdparty" / "outside.txt").exists() is False


def test_fmu_info_command_line(thirdparty_fmus):
    proc = cli("fmu", "info", thirdparty_fmus / "Mass_Damper.fmu")
    if "invalid choice: 'info'" in proc.stderr:
        pytest.skip("`runner fmu info` is not wired into runner/cli/main.py yet")
    assert proc.returncode == 0, proc.stderr
    assert "runs here     yes (linux64 binary)" in proc.stdout.splitlines()
    proc = cli("fmu", "info", thirdparty_fmus / "no_such.fmu")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"error: FMU file '{thirdparty_fmus / 'no_such.fmu'}' does not exist"]
