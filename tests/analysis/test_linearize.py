"""The diagram's linearization (runner/analysis/linearize.py) and the blocks' saved state
(Block.get_state/set_state), against python-control and closed forms."""

from __future__ import annotations

from pathlib import Path

import control as ct
import numpy as np
import pytest

import runner
from runner.analysis.linearize import StepMap, linearize, operating_plan
from runner.analysis.margins import response
from runner.diagram.load import load
from runner.errors import InputError
from tests.analysis import loops

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"
NATIVE = sorted(p.stem for p in DIAGRAMS.glob("*.json") if "fmu" not in p.stem)


@pytest.mark.parametrize("name", NATIVE)
def test_restored_state_steps_as_the_engine(name):
    """Restoring every block's state and stepping again twice gives the engine's next state both times
    (a state a block forgot to declare would leak from the first evaluation into the second)."""
    K = 37
    plan, k = operating_plan(load(DIAGRAMS / f"{name}.json"), K * 0.01 if name != "example_mass_pd" else 0.37)
    step = StepMap(plan, k, [], [])
    first, _ = step(step.x0, np.zeros(0))
    second, _ = step(step.x0, np.zeros(0))
    after = StepMap(*operating_plan(load(DIAGRAMS / f"{name}.json"), (k + 1) * plan.Ts), [], [])
    np.testing.assert_array_equal(first, after.x0)
    np.testing.assert_array_equal(second, after.x0)


def test_closed_loop_from_a_plant_input_disturbance():
    """mass_pid with a disturbance force added at the plant input: z/d = P/(1 + C P) (python-control)."""
    diagram = load(DIAGRAMS / "mass_pid.json", overrides={"alpha": 0}, block_overrides={("ref", "amplitude"): 0.0})
    expected = ct.feedback(loops.mass_plant(), loops.mass_controller(diagram))
    sys = linearize(diagram, ["mass.F"], ["mass.z"])
    assert sys.dt == loops.TS
    assert (sys.input_labels, sys.output_labels) == (["mass:F"], ["mass:z"])
    omega = np.array([0.01, 0.3, 1.0, 3.0, 30.0, 300.0])
    np.testing.assert_allclose(response(sys, omega), response(expected, omega), rtol=1e-6)


THETA0 = 0.6
ARM_AT_THETA0 = {("arm", "x0"): [THETA0, 0.0], ("ref", "amplitude"): THETA0, ("ref", "t_step"): 0.0,
                 ("pid", "y0"): THETA0}


def test_nonlinear_arm_at_theta0():
    """arm_pid held at theta0 = 0.6 rad: the torque-to-angle closed loop of the hand linearization,
    P(s) = b0 / (s^2 + a1 s - (3 g / 2 l) sin(theta0)) under the PID with its cos(theta0)-scaled
    integral and the gravity feedforward's slope."""
    diagram = load(DIAGRAMS / "arm_pid.json", overrides={"alpha": 0}, block_overrides=ARM_AT_THETA0)
    expected = ct.feedback(loops.arm_plant(THETA0), loops.arm_controller_at(diagram, THETA0))
    sys = linearize(diagram, ["arm.tau"], ["arm.theta"])
    omega = np.array([0.05, 0.5, 3.0, 30.0])
    np.testing.assert_allclose(response(sys, omega), response(expected, omega), rtol=1e-5)


def test_nonlinear_arm_state_jacobian():
    """The arm's own rows of A at theta0: one RK4 step of x' = J x with the hand Jacobian
    J = [[0, 1], [(3 g / 2 l) sin(theta0), -3 b / (m l^2)]], i.e. expm(J Ts) to RK4's O((|J| Ts)^5)."""
    from scipy.linalg import expm

    m, l, b, g = 0.5, 0.3, 0.01, 9.8
    J = np.array([[0.0, 1.0], [3 * g / (2 * l) * np.sin(THETA0), -3 * b / (m * l**2)]])
    diagram = load(DIAGRAMS / "arm_pid.json", overrides={"alpha": 0}, block_overrides=ARM_AT_THETA0)
    sys = linearize(diagram, ["arm.tau"], ["arm.theta"], open_at="arm.tau")
    rows = [sys.state_labels.index(f"arm:x[{i}]") for i in range(2)]
    np.testing.assert_allclose(sys.A[np.ix_(rows, rows)], expm(J * loops.TS), rtol=1e-7, atol=1e-9)


def test_vector_signals_name_their_components():
    diagram = load(DIAGRAMS / "satellite_loopshape.json")
    sys = linearize(diagram, ["tau.out"], ["satellite.state"], 1.0)
    assert sys.output_labels == [f"satellite:state[{i}]" for i in range(4)]
    # no direct path from the torque to the state within one step: the plant integrates it
    np.testing.assert_array_equal(sys.D, np.zeros((4, 1)))


def test_python_api_linearize():
    sys = runner.linearize(DIAGRAMS / "mass_pid.json", inputs="mass.F", outputs="mass.z", set={"alpha": 0},
                           set_block={"ref.amplitude": 0.0})
    diagram = load(DIAGRAMS / "mass_pid.json", overrides={"alpha": 0}, block_overrides={("ref", "amplitude"): 0.0})
    expected = ct.feedback(loops.mass_plant(), loops.mass_controller(diagram))
    np.testing.assert_allclose(response(sys, np.array([1.0])), response(expected, np.array([1.0])),
                               rtol=1e-6)


USER_BLOCK = (
    "import numpy as np\n"
    "from blocks.base import DiscreteBlock\n"
    "class Memory(DiscreteBlock):\n"
    "    def setup(self):\n"
    "        self.declare_input('in')\n"
    "        self.declare_output('out')\n"
    "        self.declare_no_feedthrough()\n"
    "    def initialize(self, batch, rng):\n"
    "        self.m = np.zeros((batch, 1))\n"
    "    def output(self, t, u):\n"
    "        return (self.m,)\n"
    "    def update(self, t, u):\n"
    "        self.m = u[0].copy()\n")


def _small(tmp_path, extra=None, connections=()):
    import json

    doc = {"name": "small", "Ts": 0.01, "t_final": 1.0,
           "blocks": {"r": {"type": "Constant", "params": {"value": 1.0}},
                      "plant": {"type": "MassSpringDamper"}, **(extra or {})},
           "connections": [["r.out", "plant.F"], *connections]}
    path = tmp_path / "small.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("inputs, outputs, at, message", [
    (["plant.G"], ["plant.z"], 0.0, r"small.json: --input plant.G: block 'plant' \(MassSpringDamper\) has no "
                                    r"port 'G' \(inputs: F; outputs: z, state\)$"),
    (["nope.out"], ["plant.z"], 0.0, r"small.json: --input nope.out: the diagram has no block 'nope' "
                                     r"\(blocks: r, plant\)$"),
    (["plant.F"], ["plant"], 0.0, r"small.json: --output plant: expected BLOCK.PORT$"),
    (["plant.F"], ["plant.z"], 2.0, r"small.json: --at 2 s is outside the run, \[0, 1\] s$"),
    (["plant.F"], ["plant.z"], -0.5, r"small.json: --at -0.5 s is outside the run, \[0, 1\] s$"),
])
def test_bad_requests(tmp_path, inputs, outputs, at, message):
    with pytest.raises(InputError, match=message):
        linearize(load(_small(tmp_path)), inputs, outputs, at)


def test_a_block_without_saved_state_is_refused(tmp_path):
    (tmp_path / "memory_blocks.py").write_text(USER_BLOCK)
    path = _small(tmp_path, {"mem": {"type": "memory_blocks:Memory"}}, [["r.out", "mem.in"]])
    diagram = load(path, allow_user_blocks=True)
    with pytest.raises(InputError, match=r"small.json: block 'mem': Memory blocks cannot save and restore their "
                                         r"state, so the diagram cannot be linearized$"):
        linearize(diagram, ["plant.F"], ["plant.z"])
