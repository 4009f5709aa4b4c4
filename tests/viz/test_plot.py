"""``runner plot`` and ``runner animate``: figures and GIFs from run logs.

Logs come from running diagrams: the flagship (satellite loopshaping, 20 s) through
``runner run`` as a subprocess, and for the other five plants small open-loop diagrams
written here (the plant driven by steps or sines for a few seconds). Observer logs are
written directly with :class:`runner.log.writer.McapLog` from states and estimates computed
here, since the observer blocks are not part of this module.

Images are checked for being valid and non-trivial (PIL opens them, size, grey-level
spread, coloured curve pixels); GIFs for their frame count and for frames that differ,
in the live plot and in the drawing. Geometry is checked against the book's drawing
formulas evaluated here from the logged states.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from runner.cli.exits import EXIT_INPUT
from runner.cli.main import main as runner_main
from runner import read_log
from runner.viz.animate import Scene, animate_log, save_frame
from runner.log.writer import ChannelSpec, McapLog
from runner.viz.plot import PlotError, default_panels, observer_panels, plot_log, response_panels

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"
HOVER = (1.0 + 2 * 0.25) * 9.81 / 2  # VTOL rotor thrust at hover, (mc + 2 mr) g / 2
BALL_EQ = 0.35 * 9.8 * 0.25 / 0.5 + 2.0 * 9.8 / 2  # ball-beam force holding z = l/2, theta = 0

# plant type -> (plant params, {input port: source block}, t_final, response or None)
OPEN_LOOP = {
    "Arm": ({}, {"tau": {"type": "Sine", "params": {"amplitude": 0.3, "omega": 3.0}}}, 3.0, None),
    "Pendulum": ({"l": 0.5}, {"F": {"type": "Sine", "params": {"amplitude": 1.0, "omega": 2.0}}}, 2.0,
                 {"name": "z", "reference": "src_F.out", "output": "plant.z"}),
    "MassSpringDamper": ({}, {"F": {"type": "Step", "params": {"amplitude": 2.0, "t_step": 0.5}}}, 5.0,
                         {"name": "z", "reference": "src_F.out", "output": "plant.z", "effort": "src_F.out",
                          "limit": 2.5}),
    # Both are unstable in open loop: a cosine keeps the mean rate of the push zero, and the
    # ball-beam run is short enough for the ball to stay on the beam.
    "BallBeam": ({"x0": [0.25, 0.0, 0.0, 0.0]},
                 {"F": {"type": "Sine", "params": {"amplitude": 1.0, "omega": 8.0, "phase": math.pi / 2,
                                                   "offset": BALL_EQ}}}, 1.0, None),
    "VTOL": ({}, {"fr": {"type": "Sine", "params": {"amplitude": 0.02, "omega": 3.0, "phase": math.pi / 2,
                                                    "offset": HOVER + 0.5}},
                  "fl": {"type": "Sine", "params": {"amplitude": -0.02, "omega": 3.0, "phase": math.pi / 2,
                                                    "offset": HOVER + 0.5}}}, 3.0,
             {"name": "z", "reference": "target.out", "output": "plant.z"}),
}


def open_loop_diagram(plant_type: str) -> dict:
    params, sources, t_final, response = OPEN_LOOP[plant_type]
    blocks = {"plant": {"type": plant_type, "params": params}}
    connections = []
    for port, source in sources.items():
        blocks[f"src_{port}"] = source
        connections.append([f"src_{port}.out", f"plant.{port}"])
    if plant_type == "VTOL":
        blocks["target"] = {"type": "Step", "params": {"amplitude": 1.0, "t_step": 1.0}}
    doc = {"name": f"open_loop_{plant_type.lower()}", "Ts": 0.01, "t_final": t_final, "seed": 0,
           "blocks": blocks, "connections": connections, "log": "all"}
    if response:
        doc["responses"] = [response]
    return doc


def cli(argv: list[str]) -> int:
    """``runner ARGV`` in this process, with main's error handling."""
    return runner_main(argv)


@pytest.fixture(scope="session")
def logs(tmp_path_factory) -> dict[str, Path]:
    """One log per plant type: the flagship for Satellite, open-loop diagrams for the others."""
    folder = tmp_path_factory.mktemp("logs")
    out = {"Satellite": folder / "flagship.mcap"}
    subprocess.run([sys.executable, "-m", "runner.cli", "run", str(FLAGSHIP), "--t-final", "20", "--quiet",
                    "-o", str(out["Satellite"])], check=True, cwd=ROOT, timeout=300)
    for plant_type in OPEN_LOOP:
        diagram = folder / f"{plant_type}.json"
        diagram.write_text(json.dumps(open_loop_diagram(plant_type)))
        out[plant_type] = folder / f"{plant_type}.mcap"
        assert runner_main(["run", str(diagram), "--quiet", "-o", str(out[plant_type])]) == 0
    return out


def assert_picture(path: Path, min_size=(400, 300)) -> np.ndarray:
    """A valid image with content: grey levels spread out and coloured (curve) pixels."""
    with Image.open(path) as im:
        im.load()
        assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1], im.size
        rgb = np.asarray(im.convert("RGB"), dtype=float)
    assert rgb.mean(axis=2).std() > 15
    saturation = rgb.max(axis=2) - rgb.min(axis=2)
    assert (saturation > 60).mean() > 0.001
    return rgb


def gif_frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        assert im.format == "GIF"
        frames = []
        for i in range(im.n_frames):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB"), dtype=np.int16))
    return frames


# ---------------------------------------------------------------- plot

def test_flagship_plot_default(logs, tmp_path):
    out = plot_log(logs["Satellite"], tmp_path / "fig.png")
    assert out == tmp_path / "fig.png"
    assert_picture(out, (600, 400))


def test_plot_default_output_is_log_path_with_png(logs, tmp_path):
    log = tmp_path / "copy.mcap"
    log.write_bytes(logs["MassSpringDamper"].read_bytes())
    assert plot_log(log) == tmp_path / "copy.png"
    assert_picture(tmp_path / "copy.png")


def test_response_panels_follow_the_declaration(logs):
    log = read_log(logs["Satellite"])
    reference_output, effort = response_panels(log)
    assert [line.label for line in reference_output.lines] == [
        "phi_ref.out (reference)", "satellite.phi (output)"]
    np.testing.assert_array_equal(reference_output.lines[1].y, log["satellite.phi"])
    assert effort.title == "control effort tau.out"
    np.testing.assert_array_equal(effort.lines[0].y, log["tau.out"])
    assert [value for value, _ in effort.hlines] == [5.0, -5.0]


@pytest.mark.parametrize("plant_type", ["Arm", "BallBeam"])
def test_plot_without_responses_draws_every_scalar_signal(logs, tmp_path, plant_type):
    log = read_log(logs[plant_type])
    assert response_panels(log) == []
    assert_picture(plot_log(logs[plant_type], tmp_path / "fig.png"))


def test_default_panels_stop_at_twelve_scalar_signals(tmp_path):
    channels = [ChannelSpec(f"/g{i}", [("out", 1, i)]) for i in range(15)]
    with McapLog(tmp_path / "many.mcap", channels=channels, row_width=15, diagram_text="{}",
                 diagram_name="many", metadata={}) as log:
        for k in range(50):
            log.append(k, 0.1 * k, np.sin(0.1 * k + np.arange(15)))
    panels, note = default_panels(read_log(tmp_path / "many.mcap"))
    assert [p.title for p in panels] == [f"g{i}.out" for i in range(12)]
    assert note == "first 12 of 15 signals; choose with --signals, or declare responses in the diagram"
    assert_picture(plot_log(tmp_path / "many.mcap"), (1000, 1000))


@pytest.mark.parametrize("signals", [["satellite.state"], ["tau.out,satellite.phi"],
                                     ["satellite.state[1]", "tau.out"]])
def test_plot_chosen_signals(logs, tmp_path, signals):
    assert_picture(plot_log(logs["Satellite"], tmp_path / "fig.png", signals=signals))


@pytest.mark.parametrize("suffix", [".pdf", ".svg"])
def test_plot_other_formats(logs, tmp_path, suffix):
    out = plot_log(logs["Arm"], tmp_path / f"fig{suffix}")
    assert out.stat().st_size > 5000


# ---------------------------------------------------------------- observers

# Synthetic plant states: damped oscillations of different sizes and frequencies.
STATE_SHAPES = {"Arm": ([0.5, 1.0], [0.3, 0.4], [2.0, 2.0], [0.0, 1.6]),
                "VTOL": ([2.0, 1.0, 0.05, 0.5, 0.3, 0.1], [0.2, 0.3, 0.5, 0.25, 0.35, 0.45],
                         [0.8, 0.5, 3.0, 1.1, 0.6, 2.5], [0.0, 0.5, 1.0, 1.5, 2.0, 2.5])}


def write_observer_log(path: Path, observer_type: str, plant_type: str = "Arm",
                       observed: list[int] | None = None) -> dict:
    """A log of a plant under an observer: x damped oscillations, xhat = x + a decaying error.

    ``observed``: the plant state indices the observer estimates (default all of them).
    """
    t = np.arange(0, 5.0001, 0.01)
    amp, decay, omega, phase = (np.array(v) for v in STATE_SHAPES[plant_type])
    x = amp * np.exp(-decay * t[:, None]) * np.cos(omega * t[:, None] + phase)
    observed = observed if observed is not None else list(range(len(amp)))
    xhat = x[:, observed] - np.exp(-2 * t)[:, None] * 0.4 * amp[observed]
    dhat = 0.01 * (1 - np.exp(-3 * t))
    n_x, n = len(amp), len(observed)
    disturbance = observer_type == "DisturbanceObserver"
    fields = [("xhat", n, 1 + n_x)] + ([("dhat", 1, 1 + n_x + n)] if disturbance else [])
    channels = [ChannelSpec("/plant", [("y", 1, 0), ("state", n_x, 1)]), ChannelSpec("/obs", fields)]
    meta = {"block_types": json.dumps({"plant": plant_type, "obs": observer_type}),
            "responses": json.dumps([{"name": "y", "reference": "plant.y", "output": "plant.y",
                                      "effort": None, "limit": None}])}
    with McapLog(path, channels=channels, row_width=1 + n_x + n + disturbance, diagram_text="{}",
                 diagram_name="observer_test", metadata=meta) as log:
        for k, tk in enumerate(t):
            log.append(k, tk, np.concatenate([x[k, :1], x[k], xhat[k], dhat[k : k + 1] if disturbance else []]))
    return {"x": x, "xhat": xhat, "dhat": dhat}


@pytest.mark.parametrize("observer_type", ["Observer", "DisturbanceObserver"])
def test_observer_panels_true_estimate_and_error(tmp_path, observer_type):
    data = write_observer_log(tmp_path / "obs.mcap", observer_type)
    panels = observer_panels(read_log(tmp_path / "obs.mcap"))
    titles = [p.title for p in panels]
    expected = ["obs: theta true and estimated", "obs: thetadot true and estimated",
                "obs: estimation error x - xhat"]
    if observer_type == "DisturbanceObserver":
        expected.append("obs: disturbance estimate")
    assert titles == expected
    for i in range(2):
        np.testing.assert_allclose(panels[i].lines[0].y, data["x"][:, i], rtol=0, atol=1e-15)
        np.testing.assert_allclose(panels[i].lines[1].y, data["xhat"][:, i], rtol=0, atol=1e-15)
        np.testing.assert_allclose(panels[2].lines[i].y, data["x"][:, i] - data["xhat"][:, i], atol=1e-12)
    if observer_type == "DisturbanceObserver":
        np.testing.assert_allclose(panels[3].lines[0].y, data["dhat"], atol=1e-15)
    assert_picture(plot_log(tmp_path / "obs.mcap", tmp_path / "obs.png"), (600, 800))


@pytest.mark.parametrize("observed, names", [
    ([1, 4], ["h", "hdot"]),                            # the VTOL's altitude observer
    ([0, 2, 3, 5], ["z", "theta", "zdot", "thetadot"]),  # its lateral observer
])
def test_observer_of_part_of_the_state_is_paired_by_fit(tmp_path, observed, names):
    data = write_observer_log(tmp_path / "obs.mcap", "Observer", "VTOL", observed)
    panels = observer_panels(read_log(tmp_path / "obs.mcap"))
    assert [p.title for p in panels[:-1]] == [f"obs: {n} true and estimated" for n in names]
    for panel, j in zip(panels, observed):
        np.testing.assert_array_equal(panel.lines[0].y, data["x"][:, j])
    assert_picture(plot_log(tmp_path / "obs.mcap", tmp_path / "obs.png"))


# ---------------------------------------------------------------- animate

@pytest.mark.parametrize("plant_type", ["Arm", "Pendulum", "Satellite", "MassSpringDamper", "BallBeam", "VTOL"])
def test_animate_every_plant(logs, tmp_path, plant_type):
    out = animate_log(logs[plant_type], tmp_path / "movie.gif", fps=10, max_frames=24)
    frames = gif_frames(out)
    t_final = 20.0 if plant_type == "Satellite" else OPEN_LOOP[plant_type][2]
    assert len(frames) == min(24, round(t_final * 10))
    assert frames[0].shape[0] >= 350 and frames[0].shape[1] == 512
    assert_picture(out, (500, 350))
    # Every frame moves the cursor; the drawing (upper half, below the title) changes too.
    assert all(np.abs(a - b).sum() > 0 for a, b in zip(frames, frames[1:]))
    top = slice(int(0.1 * frames[0].shape[0]), int(0.5 * frames[0].shape[0]))
    assert np.abs(frames[0][top] - frames[-1][top]).mean() > 0.05


def test_animate_frame_count_follows_fps_and_cap(logs, tmp_path):
    # 3 s at 10 fps is 30 frames, under the cap; at 200 fps it is 600 frames, capped.
    assert len(gif_frames(animate_log(logs["Arm"], tmp_path / "a.gif", fps=10))) == 30
    assert len(gif_frames(animate_log(logs["Arm"], tmp_path / "b.gif", fps=200, max_frames=40))) == 40
    assert len(gif_frames(animate_log(logs["Arm"], tmp_path / "c.gif", fps=5, duration=3))) == 15
    with Image.open(tmp_path / "a.gif") as im:
        assert im.info["duration"] == 100


def test_animate_default_output(logs, tmp_path):
    log = tmp_path / "m.mcap"
    log.write_bytes(logs["MassSpringDamper"].read_bytes())
    assert animate_log(log, max_frames=12) == tmp_path / "m.gif"
    assert len(gif_frames(tmp_path / "m.gif")) == 12


def artist_at(scene: Scene, t: float, index: int):
    scene.show(t)
    return scene.moving[1 + index]


def test_pendulum_rod_follows_the_book_geometry(logs):
    log = read_log(logs["Pendulum"])
    scene = Scene(log, logs["Pendulum"], dpi=50)
    k = 150
    z, theta = log["plant.state"][k, 0], log["plant.state"][k, 1]
    rod = artist_at(scene, log.t[k], 1)
    l, base = 0.5, 0.01 * 0.5 + 0.1 * 0.5
    np.testing.assert_allclose(np.asarray(rod.get_data()),
                               [[z, z + l * math.sin(theta)], [base, base + l * math.cos(theta)]], atol=1e-12)
    cart = artist_at(scene, log.t[k], 0)
    assert cart.get_x() == pytest.approx(z - l / 2)


def test_ball_sits_on_the_beam_at_z(logs):
    log = read_log(logs["BallBeam"])
    scene = Scene(log, logs["BallBeam"], dpi=50)
    k = 80
    z, theta = log["plant.state"][k, 0], log["plant.state"][k, 1]
    ball = artist_at(scene, log.t[k], 1)
    r = 0.5 / 16
    assert ball.center == pytest.approx((z * math.cos(theta) - r * math.sin(theta),
                                         z * math.sin(theta) + r * math.cos(theta)), abs=1e-12)


def test_vtol_rotors_and_target(logs):
    log = read_log(logs["VTOL"])
    scene = Scene(log, logs["VTOL"], dpi=50)
    k = 250
    z, h, theta = log["plant.state"][k, :3]
    arm = artist_at(scene, log.t[k], 0)
    d = 0.3
    np.testing.assert_allclose(np.asarray(arm.get_data()),
                               [[z - d * math.cos(theta), z + d * math.cos(theta)],
                                [h - d * math.sin(theta), h + d * math.sin(theta)]], atol=1e-12)
    target = artist_at(scene, log.t[k], 4)
    assert target.get_x() + target.get_width() / 2 == pytest.approx(log["target.out"][k])


def test_arm_link_tip(logs):
    log = read_log(logs["Arm"])
    scene = Scene(log, logs["Arm"], dpi=50)
    k = 200
    theta = log["plant.state"][k, 0]
    link = artist_at(scene, log.t[k], 1)
    corners = link.get_xy()
    tip = (corners[1] + corners[2]) / 2
    assert tip == pytest.approx((0.3 * math.cos(theta), 0.3 * math.sin(theta)), abs=1e-12)


def test_show_picks_the_nearest_sample(logs):
    log = read_log(logs["Arm"])
    scene = Scene(log, logs["Arm"], dpi=50)
    link = artist_at(scene, 1.0049, 1)
    theta = log["plant.state"][100, 0]
    tip = (link.get_xy()[1] + link.get_xy()[2]) / 2
    assert tip == pytest.approx((0.3 * math.cos(theta), 0.3 * math.sin(theta)), abs=1e-12)


def test_save_frame(logs, tmp_path):
    out = save_frame(logs["Satellite"], 5.0, tmp_path / "frame.png")
    assert_picture(out, (600, 500))


# ---------------------------------------------------------------- command line

def test_cli_plot_and_animate(logs, tmp_path, capsys):
    assert cli(["plot", str(logs["Satellite"]), "-o", str(tmp_path / "p.png"),
                "--signals", "satellite.theta", "--signals", "tau.out"]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "p.png")
    assert_picture(tmp_path / "p.png")
    assert cli(["animate", str(logs["VTOL"]), "-o", str(tmp_path / "v.gif"), "--fps", "8"]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "v.gif")
    assert len(gif_frames(tmp_path / "v.gif")) == 24
    assert cli(["animate", str(logs["VTOL"]), "--frame", "2", "-o", str(tmp_path / "f.png")]) == 0
    assert_picture(tmp_path / "f.png")


def no_plant_log(tmp_path) -> Path:
    doc = {"name": "no_plant", "Ts": 0.01, "t_final": 0.5,
           "blocks": {"s": {"type": "Step", "params": {}}, "g": {"type": "Gain", "params": {"K": 2}}},
           "connections": [["s.out", "g.in"]], "log": "all"}
    (tmp_path / "np.json").write_text(json.dumps(doc))
    assert runner_main(["run", str(tmp_path / "np.json"), "--quiet", "-o", str(tmp_path / "np.mcap")]) == 0
    return tmp_path / "np.mcap"


@pytest.mark.parametrize("argv, message", [
    (["plot", "{tmp}/missing.mcap"], "error: {tmp}/missing.mcap: no such file"),
    (["animate", "{tmp}/missing.mcap"], "error: {tmp}/missing.mcap: no such file"),
    (["plot", "{tmp}/junk.mcap"], "error: {tmp}/junk.mcap: not a readable MCAP log ("),
    (["plot", "{sat}", "--signals", "satellite.phy"],
     "error: unknown signal 'satellite.phy' in {sat} (did you mean 'satellite.phi'"),
    (["plot", "{sat}", "--signals", "nothing_like_it.q"],
     "error: unknown signal 'nothing_like_it.q' in {sat} (logged: phi_ref.out, F.out,"),
    (["plot", "{sat}", "--signals", "satellite.state[4]"],
     "error: signal 'satellite.state' has 4 components, index [4] is out of range"),
    (["plot", "{sat}", "-o", "{tmp}/fig.bmp"], "error: output '{tmp}/fig.bmp': unsupported file type '.bmp'"),
    (["animate", "{sat}", "-o", "{tmp}/movie.mp4"],
     "error: output '{tmp}/movie.mp4': unsupported file type '.mp4' (use .gif)"),
    (["animate", "{sat}", "--fps", "0"], "error: fps must be > 0, got 0"),
    (["animate", "{sat}", "--max-frames", "1"], "error: max-frames must be at least 2, got 1"),
    (["animate", "{sat}", "--frame", "50"], "error: frame time 50 s is outside the log (0 .. 20 s)"),
    (["animate", "{noplant}"], "error: no plant with a state port in {noplant} (animate knows: Arm, Pendulum, "
                               "Satellite, MassSpringDamper, BallBeam, VTOL)"),
])
def test_cli_input_errors(logs, tmp_path, capsys, argv, message):
    (tmp_path / "junk.mcap").write_text("not an mcap file")
    names = {"tmp": tmp_path, "sat": logs["Satellite"],
             "noplant": no_plant_log(tmp_path) if "{noplant}" in " ".join(argv) else ""}
    argv = [a.format(**names) for a in argv]
    assert cli(argv) == EXIT_INPUT
    err = capsys.readouterr().err
    assert err.startswith(message.format(**names)), err
    assert len(err.strip().splitlines()) == 1


def test_plot_error_is_a_value_error(tmp_path):
    with pytest.raises(PlotError, match="no such file"):
        plot_log(tmp_path / "none.mcap")


# What the `runner` console script runs.
RUNNER = [sys.executable, "-c", "import sys; from runner.cli.main import main; sys.exit(main())"]


@pytest.mark.slow
def test_runner_plot_and_animate_commands(logs, tmp_path):
    """The ``runner`` command line (passes once cli.py registers the plot commands)."""
    plot = subprocess.run(RUNNER + ["plot", str(logs["Satellite"]), "-o", str(tmp_path / "p.png")],
                          capture_output=True, text=True, timeout=120)
    assert plot.returncode == 0, plot.stderr
    assert plot.stdout.strip() == str(tmp_path / "p.png")
    assert_picture(tmp_path / "p.png")
    anim = subprocess.run(RUNNER + ["animate", str(logs["Satellite"]), "-o", str(tmp_path / "m.gif"),
                                    "--max-frames", "30"], capture_output=True, text=True, timeout=120)
    assert anim.returncode == 0, anim.stderr
    assert len(gif_frames(tmp_path / "m.gif")) == 30
    missing = subprocess.run(RUNNER + ["plot", str(tmp_path / "none.mcap")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2
    assert missing.stderr == f"error: {tmp_path / 'none.mcap'}: no such file\n"
