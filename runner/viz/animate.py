"""The physical system moving with a run log's states: ``runner animate LOG.mcap``.

The plant is the log's design-study plant block (type Arm, Pendulum, Satellite,
MassSpringDamper, BallBeam or VTOL, from the ``block_types`` metadata) with a logged
``state`` port; with several, the one whose output the first response declares. It is
drawn as in the book's Appendix A and homework a-problems:

- Arm: the link of length ``l`` turned by ``theta`` from the dashed horizontal;
- Pendulum: the cart (magenta) at ``z`` on the track and the rod of length ``l`` at
  ``theta`` from straight up (tip at ``z + l sin(theta)``);
- Satellite: the body (blue) at ``theta`` and the panel (green) at ``phi``, with the
  book's rotation matrix ``[[cos, sin], [-sin, cos]]`` (positive angles turn clockwise);
- MassSpringDamper: the mass at ``z`` on the ground, a spring from the wall;
- BallBeam: the beam of length ``l`` pivoting at its left end at ``theta``, the ball at
  ``z`` along it;
- VTOL: the pod at ``(z, h)`` rolled by ``theta``, rotors at ``+-d``, and the target on
  the ground at ``z_t``.

Lengths ``l`` and ``d`` are the plant block's parameters in the diagram (their nominal
values; the class default when an expression cannot be evaluated again). The reference
of a response whose output is the drawn coordinate is drawn in red: the arm's and the
panel's reference angle as a dashed line, the VTOL's target on the ground at ``z_t``, a
triangle under the track at ``z_r`` (pendulum, mass), a hollow ball on the beam.

Under the drawing, a live plot of the main signal: the first response's reference and
output (else the plant's first measured output), faint over the whole run, solid up to
the current time, with a cursor.

Frames: the movie lasts ``duration`` seconds (default: the simulated time, so it plays
in real time) at ``fps`` frames per second, but holds at most ``max_frames`` frames
(default 300): a longer movie keeps ``fps`` and takes a larger step of simulated time
per frame, so it plays faster than real time (the factor is shown). A 200 s log at
20 fps would need 4000 frames; capped at 300, each frame advances 0.67 s, the GIF
lasts 15 s and plays 13x real time. Each frame shows the logged sample nearest to its
time.

Speed: artists are built once; after one full draw the layout is frozen and each frame
restores the static background and draws only the moving artists (blitting), then maps
the canvas onto one palette for the GIF (see :class:`_BlittingPillowWriter`). The
flagship's 300 frames take a few seconds, most of it reading the log. matplotlib is used
through its Agg canvas directly (no pyplot, no global backend switch); this module is
imported only by the ``animate`` command.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle
from PIL import Image

from runner.viz.plot import (PLANT_TYPES, PlotError, check_output_path, diagram_doc, find_plants, open_log,
                         plant_class, responses, signal)

FPS = 20
MAX_FRAMES = 300
_GIF_DPI = 80
_FIG_WIDTH = 6.4  # inches

Update = Callable[[int], None]


def animate_log(log_path: str | os.PathLike, out_path: str | os.PathLike | None = None, fps: float = FPS,
                duration: float | None = None, max_frames: int = MAX_FRAMES) -> Path:
    """Write a GIF of the log's plant moving with its logged state.

    Parameters
    ----------
    log_path : path
        MCAP log written by ``runner run``.
    out_path : path, optional
        GIF file; default ``log_path`` with ``.gif``.
    fps : float
        Frames per second of the movie.
    duration : float, optional
        Movie length in s; default the simulated time (real time).
    max_frames : int
        Most frames written (>= 2); see the module docstring.

    Returns
    -------
    Path
        The written GIF.

    Raises
    ------
    PlotError
        Missing or unreadable log, no known plant, bad option value or output path.
    """
    if not fps > 0:
        raise PlotError(f"fps must be > 0, got {fps:g}")
    if duration is not None and not duration > 0:
        raise PlotError(f"duration must be > 0, got {duration:g}")
    if max_frames < 2:
        raise PlotError(f"max-frames must be at least 2, got {max_frames}")
    out = Path(out_path) if out_path is not None else Path(log_path).with_suffix(".gif")
    check_output_path(out, ("gif",))
    scene = Scene(open_log(log_path), log_path, dpi=_GIF_DPI)
    span = scene.t[-1] - scene.t[0]
    n_frames = int(min(max_frames, max(2, round((span if duration is None else duration) * fps))))
    speedup = span / (n_frames / fps)
    scene.speed_note = "" if abs(speedup - 1) < 0.05 else f"  ({speedup:.3g}x real time)"

    out.parent.mkdir(parents=True, exist_ok=True)
    writer = _BlittingPillowWriter(fps=fps)
    with writer.saving(scene.fig, out, dpi=_GIF_DPI):
        scene.start_blitting()
        # The last frame holds every colour of the movie (all traces drawn solid).
        writer.palette = scene.image(scene.t[-1]).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        for t in np.linspace(scene.t[0], scene.t[-1], n_frames):
            scene.blit(t)
            writer.grab_frame()
    return out


def save_frame(log_path: str | os.PathLike, t: float, out_path: str | os.PathLike | None = None) -> Path:
    """Write the animation frame at the logged sample nearest to time ``t`` (s) as PNG.

    Default ``out_path``: ``<log stem>_t<t>.png`` beside the log.
    """
    log_path = Path(log_path)
    out = Path(out_path) if out_path is not None else log_path.with_name(f"{log_path.stem}_t{t:g}.png")
    check_output_path(out, ("png",))
    scene = Scene(open_log(log_path), log_path, dpi=100)
    if not scene.t[0] <= t <= scene.t[-1]:
        raise PlotError(f"frame time {t:g} s is outside the log ({scene.t[0]:g} .. {scene.t[-1]:g} s)")
    out.parent.mkdir(parents=True, exist_ok=True)
    scene.show(t)
    scene.fig.savefig(out)
    return out


class _BlittingPillowWriter(PillowWriter):
    """PillowWriter that takes each frame from the canvas as last blitted.

    ``PillowWriter.grab_frame`` renders the whole figure again (axes, ticks, layout) and
    the GIF encoder then computes a palette per frame; together about 0.1 s a frame.
    Here the canvas already holds the frame and every frame is mapped onto one
    palette (``palette``, set before the first frame), which also keeps colours from
    flickering between frames.
    """

    palette: Image.Image

    def setup(self, fig, outfile, dpi=None):
        super().setup(fig, outfile, dpi=dpi)
        self.frames: list[Image.Image] = []

    def grab_frame(self, **savefig_kwargs):
        rgb = Image.fromarray(np.asarray(self.fig.canvas.buffer_rgba())[..., :3])
        self.frames.append(rgb.quantize(palette=self.palette, dither=Image.Dither.NONE))

    def finish(self):
        self.frames[0].save(self.outfile, save_all=True, append_images=self.frames[1:],
                            duration=round(1000 / self.fps), loop=0)


class Scene:
    """The figure of one log: the drawing of the plant over the live plot of the main signal."""

    def __init__(self, log, log_path, dpi: float):
        if len(log.t) == 0:
            raise PlotError(f"{log_path}: the log holds no steps")
        self.t = log.t
        self.speed_note = ""
        plant, plant_type = self._plant(log, log_path)
        drawing = _DRAWINGS[plant_type]
        x = signal(log, f"{plant}.state")
        ref, out, name = self._main_signal(log, plant)
        target = self._reference_of(log, f"{plant}.{drawing.target}")
        geometry = _geometry(log, plant, plant_type)

        (x0, x1), (y0, y1) = drawing.extent(x, geometry, target)
        draw_height = float(np.clip(_FIG_WIDTH * (y1 - y0) / (x1 - x0), 2.0, 5.0))
        plot_height = 2.0
        self.fig = Figure(figsize=(_FIG_WIDTH, draw_height + plot_height + 0.4), dpi=dpi, layout="constrained")
        FigureCanvasAgg(self.fig)
        ax_draw, ax_plot = self.fig.subplots(2, 1, height_ratios=[draw_height, plot_height])
        ax_draw.set_xlim(x0, x1)
        ax_draw.set_ylim(y0, y1)
        ax_draw.set_aspect("equal", adjustable="box")
        ax_draw.tick_params(labelsize=8)
        self.diagram = log.metadata.get("run", {}).get("diagram_name", Path(log_path).stem)
        self.title = ax_draw.set_title("", fontsize=10)
        self.update_drawing, drawn = drawing.draw(ax_draw, x, geometry, target)
        if target is not None:
            ax_draw.legend(fontsize=8, loc="upper right")
        self.update_plot, plotted = _live_plot(ax_plot, self.t, ref, out, name)
        # Legends move with nothing, but drawn last they stay above the moving artists.
        legends = [ax.get_legend() for ax in (ax_draw, ax_plot) if ax.get_legend() is not None]
        self.moving = [self.title, *drawn, *plotted, *legends]
        self.background = None

    @staticmethod
    def _plant(log, log_path) -> tuple[str, str]:
        plants = find_plants(log)
        if not plants:
            raise PlotError(f"no plant with a state port in {log_path} "
                            f"(animate knows: {', '.join(PLANT_TYPES)})")
        declared = [r["output"].partition(".")[0] for r in responses(log) if r.get("output")]
        return next((p for p in plants if declared and p[0] == declared[0]), plants[0])

    @staticmethod
    def _main_signal(log, plant) -> tuple[np.ndarray | None, np.ndarray, str]:
        for r in responses(log):
            if r.get("output") in log.signals:
                ref = signal(log, r["reference"])[:, 0] if r.get("reference") in log.signals else None
                return ref, signal(log, r["output"])[:, 0], r.get("name") or r["output"]
        name = next((s for s in log.signals if s.startswith(f"{plant}.") and s != f"{plant}.state"),
                    f"{plant}.state[0]")
        return None, signal(log, name)[:, 0], name

    @staticmethod
    def _reference_of(log, output: str) -> np.ndarray | None:
        """The reference of the response whose output is ``output``, if one is declared."""
        for r in responses(log):
            if r.get("output") == output and r.get("reference") in log.signals:
                return signal(log, r["reference"])[:, 0]
        return None

    def show(self, t: float) -> None:
        """Move every moving artist to the logged sample nearest to ``t``."""
        k = int(np.clip(np.searchsorted(self.t, t), 0, len(self.t) - 1))
        if k and t - self.t[k - 1] < self.t[k] - t:
            k -= 1
        self.title.set_text(f"{self.diagram}   t = {self.t[k]:.2f} s{self.speed_note}")
        self.update_drawing(k)
        self.update_plot(k)

    def start_blitting(self) -> None:
        """Fix the layout and keep the canvas without the moving artists as the background."""
        self.show(self.t[0])
        self.fig.canvas.draw()
        self.fig.set_layout_engine("none")
        for artist in self.moving:
            artist.set_animated(True)
        self.fig.canvas.draw()
        self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def blit(self, t: float) -> None:
        """Draw the frame at ``t`` on the canvas: the background, then the moving artists."""
        self.show(t)
        self.fig.canvas.restore_region(self.background)
        for artist in self.moving:
            self.fig.draw_artist(artist)

    def image(self, t: float) -> Image.Image:
        """The blitted frame at ``t`` as an RGB image."""
        self.blit(t)
        return Image.fromarray(np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy())


def _geometry(log, plant: str, plant_type: str) -> dict[str, float]:
    """The plant's drawing lengths (``l``, ``d``) from its diagram parameters."""
    cls = plant_class(plant_type)
    params = diagram_doc(log).get("blocks", {}).get(plant, {}).get("params", {})
    values = json.loads(log.metadata.get("run", {}).get("parameters", "{}") or "{}")
    geometry = {}
    for name in ("l", "d"):
        if name not in cls.parameters:
            continue
        geometry[name] = float(cls.parameters[name].default)
        spec = params.get(name)
        if spec is None:
            continue
        try:
            from runner.diagram.parameters import evaluate_parameter

            value = float(evaluate_parameter(spec, values))
        except Exception:  # a length only sizes the drawing: fall back to the nominal one
            continue
        if math.isfinite(value) and value > 0:
            geometry[name] = value
    return geometry


def _live_plot(ax, t: np.ndarray, ref: np.ndarray | None, out: np.ndarray, name: str) -> tuple[Update, list]:
    # Long logs are thinned for the moving trace only; the faint full curves keep every sample.
    stride = max(1, len(t) // 2000)
    if ref is not None:
        ax.plot(t, ref, color="k", linestyle="--", linewidth=1.0, alpha=0.35)
        ref_trace, = ax.plot([], [], color="k", linestyle="--", linewidth=1.2, label="reference")
    ax.plot(t, out, color="C0", linewidth=1.0, alpha=0.3)
    out_trace, = ax.plot([], [], color="C0", linewidth=1.6, label=name)
    dot, = ax.plot([], [], "o", color="C0", markersize=5)
    cursor = ax.axvline(t[0], color="C3", linewidth=1.0)
    ax.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
    ax.set_xlabel("t [s]", fontsize=9)
    ax.tick_params(labelsize=8)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")

    def update(k: int) -> None:
        sl = slice(0, k + 1, stride)
        ts = np.append(t[sl], t[k])
        out_trace.set_data(ts, np.append(out[sl], out[k]))
        if ref is not None:
            ref_trace.set_data(ts, np.append(ref[sl], ref[k]))
        dot.set_data([t[k]], [out[k]])
        cursor.set_xdata([t[k], t[k]])

    return update, [out_trace, dot, cursor, *([ref_trace] if ref is not None else [])]


def _rotate(points: np.ndarray, angle: float) -> np.ndarray:
    """Points (2, n) turned counterclockwise by ``angle``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]]) @ points


def _span(values, low: float, high: float, margin: float) -> tuple[float, float]:
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    if finite.size:
        low, high = min(low, finite.min() - margin), max(high, finite.max() + margin)
    return low, high


class _Arm:
    """Book Fig. A.1: the link's corners ``[[0, L, L, 0], [-w/2, -w/2, w/2, w/2]]`` turned by theta."""

    target = "theta"

    @staticmethod
    def extent(x, geo, target):
        L = geo["l"]
        return (-1.4 * L, 1.4 * L), (-1.2 * L, 1.2 * L)

    @staticmethod
    def draw(ax, x, geo, target) -> tuple[Update, list]:
        L = geo["l"]
        w = 0.2 * L
        ax.plot([0, L], [0, 0], "k--", linewidth=1.0)
        reference, = ax.plot([], [], color="C3", linestyle="--", linewidth=1.2, label="reference theta_r")
        link = Polygon(np.zeros((4, 2)), closed=True, facecolor="C0", edgecolor="k")
        ax.add_patch(link)
        ax.plot([0], [0], "o", color="k", markersize=6, zorder=3)
        corners = np.array([[0, L, L, 0], [-w / 2, -w / 2, w / 2, w / 2]])

        def update(k):
            link.set_xy(_rotate(corners, x[k, 0]).T)
            if target is not None:
                reference.set_data([0, 1.2 * L * math.cos(target[k])], [0, 1.2 * L * math.sin(target[k])])

        return update, [reference, link]


class _Pendulum:
    """Book Fig. A.3: the cart (width l, height 0.1 l, gap 0.01 l) and the rod of length l."""

    target = "z"

    @staticmethod
    def extent(x, geo, target):
        L = geo["l"]
        lo, hi = _span(x[:, 0], -3 * L, 3 * L, 1.2 * L)
        lo, hi = _span(target if target is not None else [], lo, hi, 0.6 * L)
        return (lo, hi), (-0.3 * L, 1.3 * L)

    @staticmethod
    def draw(ax, x, geo, target) -> tuple[Update, list]:
        L = geo["l"]
        width, height, gap = L, 0.1 * L, 0.01 * L
        _track(ax, 0.0)
        cart = Rectangle((0, gap), width, height, facecolor="m", edgecolor="k")
        ax.add_patch(cart)
        rod, = ax.plot([], [], color="k", linewidth=3, solid_capstyle="round")
        marker_update, marker = _ground_marker(ax, target, -0.12 * L, 0.1 * L)

        def update(k):
            z, theta = x[k, 0], x[k, 1]
            cart.set_x(z - width / 2)
            base = gap + height
            rod.set_data([z, z + L * math.sin(theta)], [base, base + L * math.cos(theta)])
            marker_update(k)

        return update, [cart, rod, *marker]


class _Satellite:
    """Book's satellite_animation: body (width w, side tabs) at theta, panel (2 L by w/3) at phi.

    The book's drawing parameters: panel half-length L = 1, body width w = 0.3.
    """

    target = "phi"
    LENGTH, WIDTH = 1.0, 0.3

    @classmethod
    def extent(cls, x, geo, target):
        L = cls.LENGTH
        return (-1.3 * L, 1.3 * L), (-0.8 * L, 0.8 * L)

    @classmethod
    def draw(cls, ax, x, geo, target) -> tuple[Update, list]:
        L, w = cls.LENGTH, cls.WIDTH
        ax.plot([-2 * L, 2 * L], [0, 0], "k--", linewidth=1.0)
        reference, = ax.plot([], [], color="C3", linestyle="--", linewidth=1.2, label="reference phi_r")
        body_pts = np.array([
            [w / 2, -w / 2], [w / 2, -w / 6], [w / 2 + w / 6, -w / 6], [w / 2 + w / 6, w / 6],
            [w / 2, w / 6], [w / 2, w / 2], [-w / 2, w / 2], [-w / 2, w / 6],
            [-w / 2 - w / 6, w / 6], [-w / 2 - w / 6, -w / 6], [-w / 2, -w / 6], [-w / 2, -w / 2]]).T
        panel_pts = np.array([[-L, -w / 6], [L, -w / 6], [L, w / 6], [-L, w / 6]]).T
        body = Polygon(body_pts.T, closed=True, facecolor="b", edgecolor="k")
        panel = Polygon(panel_pts.T, closed=True, facecolor="g", edgecolor="k")
        ax.add_patch(body)
        ax.add_patch(panel)
        ends = np.array([[-1.2 * L, 1.2 * L], [0.0, 0.0]])

        def update(k):
            # The book's R = [[cos, sin], [-sin, cos]]: positive angles turn clockwise.
            body.set_xy(_rotate(body_pts, -x[k, 0]).T)
            panel.set_xy(_rotate(panel_pts, -x[k, 1]).T)
            if target is not None:
                reference.set_data(*_rotate(ends, -target[k]))

        return update, [reference, body, panel]


class _MassSpringDamper:
    """Homework D.a: the mass (0.5 m square) at z on the ground, a spring from the wall.

    The dotted line marks z = 0, where the spring is relaxed.
    """

    target = "z"
    SIDE = 0.5

    @classmethod
    def _wall(cls, x) -> float:
        lo, _ = _span(x[:, 0], 0.0, 0.0, 0.0)
        return min(-1.5, lo - 0.75 - cls.SIDE / 2)

    @classmethod
    def extent(cls, x, geo, target):
        s = cls.SIDE
        wall = cls._wall(x)
        lo, hi = _span(x[:, 0], wall - 0.2, 1.5, s)
        _, hi = _span(target if target is not None else [], lo, hi, s)
        return (lo, hi), (-0.3, 2.5 * s)

    @classmethod
    def draw(cls, ax, x, geo, target) -> tuple[Update, list]:
        s = cls.SIDE
        wall = cls._wall(x)
        _track(ax, 0.0, start=wall)
        ax.plot([wall, wall], [0, 2 * s], "k", linewidth=3)
        ax.plot([0, 0], [-0.05, 2 * s], color="0.5", linestyle=":", linewidth=1.0)
        mass = Rectangle((0, 0), s, s, facecolor="C0", edgecolor="k")
        ax.add_patch(mass)
        spring, = ax.plot([], [], color="k", linewidth=1.2)
        marker_update, marker = _ground_marker(ax, target, -0.12, 0.1)
        n_coils = 8
        phase = np.arange(2 * n_coils + 1)
        zig = np.where(phase % 2 == 0, 0.0, np.where(phase % 4 == 1, 1.0, -1.0)) * 0.08

        def update(k):
            left = x[k, 0] - s / 2
            mass.set_x(left)
            coil = np.linspace(wall + 0.1, left - 0.1, len(phase))
            spring.set_data(np.concatenate([[wall], coil, [left]]),
                            np.concatenate([[s / 2], s / 2 + zig, [s / 2]]))
            marker_update(k)

        return update, [mass, spring, *marker]


class _BallBeam:
    """Homework E.a: the beam of length l pivoting at its left end, the ball at z along it."""

    target = "z"

    @staticmethod
    def extent(x, geo, target):
        L = geo["l"]
        lo, hi = _span(L * np.sin(x[:, 1]), -0.25 * L, 0.25 * L, 0.15 * L)
        return (-0.15 * L, 1.15 * L), (min(lo, -0.2 * L), hi)

    @staticmethod
    def draw(ax, x, geo, target) -> tuple[Update, list]:
        L = geo["l"]
        thick, r = L / 40, L / 16
        beam_pts = np.array([[0, L, L, 0], [-thick, -thick, 0, 0]])
        ax.add_patch(Polygon([[0, -thick], [-0.04 * L, -0.12 * L], [0.04 * L, -0.12 * L]],
                             closed=True, facecolor="0.6", edgecolor="k"))
        beam = Polygon(beam_pts.T, closed=True, facecolor="C1", edgecolor="k")
        ball = Circle((0, 0), r, facecolor="C0", edgecolor="k")
        moving = [beam, ball]
        if target is not None:
            moving.append(Circle((0, 0), r, facecolor="none", edgecolor="C3", linestyle="--",
                                 label="reference z_r"))
        for patch in moving:
            ax.add_patch(patch)

        def on_beam(z, theta):
            return (z * math.cos(theta) - r * math.sin(theta), z * math.sin(theta) + r * math.cos(theta))

        def update(k):
            z, theta = x[k, 0], x[k, 1]
            beam.set_xy(_rotate(beam_pts, theta).T)
            ball.center = on_beam(z, theta)
            if target is not None:
                moving[2].center = on_beam(target[k], theta)

        return update, moving


class _VTOL:
    """Homework F.a: the pod at (z, h) rolled by theta, rotors at +-d, the target at z_t."""

    target = "z"

    @staticmethod
    def extent(x, geo, target):
        d = geo["d"]
        lo, hi = _span(x[:, 0], -1.0, 1.0, 2 * d)
        lo, hi = _span(target if target is not None else [], lo, hi, 2 * d)
        _, top = _span(x[:, 1], 0.0, 1.0, 2 * d)
        return (lo, hi), (-0.3, top)

    @staticmethod
    def draw(ax, x, geo, target) -> tuple[Update, list]:
        d = geo["d"]
        pod = d / 2.5
        _track(ax, 0.0)
        pod_pts = np.array([[-pod / 2, pod / 2, pod / 2, -pod / 2], [-pod / 2, -pod / 2, pod / 2, pod / 2]])
        angle = np.linspace(0, 2 * math.pi, 24)
        rotor_pts = np.array([0.5 * d * np.cos(angle), 0.12 * d * np.sin(angle)])
        hubs = np.array([[d, -d], [0.04 * d, 0.04 * d]])
        arm_pts = np.array([[-d, d], [0.0, 0.0]])
        arm, = ax.plot([], [], color="k", linewidth=2)
        body = Polygon(pod_pts.T, closed=True, facecolor="C0", edgecolor="k")
        rotors = [Polygon(rotor_pts.T, closed=True, facecolor="C1", edgecolor="k") for _ in range(2)]
        moving = [arm, body, *rotors]
        tw, th = 0.5 * d, 0.25 * d
        if target is not None:
            moving.append(Rectangle((0, 0), tw, th, facecolor="C3", edgecolor="k", label="target z_t"))
        for patch in moving[1:]:
            ax.add_patch(patch)

        def update(k):
            z, h, theta = x[k, 0], x[k, 1], x[k, 2]
            centre = np.array([[z], [h]])
            body.set_xy((_rotate(pod_pts, theta) + centre).T)
            arm.set_data(*(_rotate(arm_pts, theta) + centre))
            hub = _rotate(hubs, theta) + centre
            for i, rotor in enumerate(rotors):
                rotor.set_xy((_rotate(rotor_pts, theta) + hub[:, i : i + 1]).T)
            if target is not None:
                moving[4].set_x(target[k] - tw / 2)

        return update, moving


def _track(ax, y: float, start: float | None = None) -> None:
    """The ground line, long enough to cross the axes whatever their final limits."""
    x0, x1 = ax.get_xlim()
    wide = 10 * (x1 - x0)
    ax.plot([x0 - wide if start is None else start, x1 + wide], [y, y], "k", linewidth=1.5)


def _ground_marker(ax, target, y: float, size: float) -> tuple[Update, list]:
    """A triangle under the track at the reference position (nothing without a reference)."""
    if target is None:
        return (lambda k: None), []
    shape = np.array([[0, y + size / 2], [-size / 2, y - size / 2], [size / 2, y - size / 2]])
    marker = Polygon(shape, closed=True, facecolor="C3", edgecolor="k", label="reference z_r")
    ax.add_patch(marker)

    def update(k):
        marker.set_xy(shape + [target[k], 0])

    return update, [marker]


_DRAWINGS = {"Arm": _Arm, "Pendulum": _Pendulum, "Satellite": _Satellite,
             "MassSpringDamper": _MassSpringDamper, "BallBeam": _BallBeam, "VTOL": _VTOL}
