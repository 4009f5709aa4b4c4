"""``runner draw``: the picture of a diagram, read back from its SVG.

The SVG is parsed here (xml.etree): each block is the group ``block:ID``, each wire the
group ``wire:SRC.PORT->DST.PORT`` whose paths are the wire's polyline and its arrowhead. The wires
expected are read from the diagram's JSON directly (its connections, a ``to`` list
counting once per input), not from the loader. Geometry is checked on the SVG's own
coordinates: every wire leaves its source block's right edge and enters its destination's
left edge, no wire crosses a block, and a wire into a block that is not to the right of
its source (feedback) runs below every block.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import pytest

from runner.diagram.load import load
from runner.viz.draw import draw_diagram

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"
PICTURE = ROOT / "docs" / "satellite_loopshape.svg"
SVG = "{http://www.w3.org/2000/svg}"
NATIVE = sorted(p for p in (ROOT / "diagrams").glob("*.json")
                if all(b["type"] != "FMU" for b in json.loads(p.read_text())["blocks"].values()))


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "runner.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def json_wires(path: Path) -> Counter:
    """(source block, destination block) -> number of wires, from the diagram file's connections."""
    wires = Counter()
    for conn in json.loads(path.read_text())["connections"]:
        src, dst = (conn if isinstance(conn, list) else (conn["from"], conn["to"]))
        for d in (dst if isinstance(dst, list) else [dst]):
            wires[src.split(".")[0], d.split(".")[0]] += 1
    return wires


def points(d: str) -> list[tuple[float, float]]:
    numbers = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", d)]
    return list(zip(numbers[::2], numbers[1::2]))


def read_svg(path: Path):
    """Block boxes (x0, y0, x1, y1), wire polylines by id (ending at the arrow's tip), every text of the SVG."""
    root = ET.parse(path).getroot()
    boxes, wires = {}, {}
    for g in root.iter(f"{SVG}g"):
        gid = g.get("id", "")
        paths = [p.get("d") for p in g.iter(f"{SVG}path")]
        if gid.startswith("block:"):
            xy = points(paths[0])
            boxes[gid[6:]] = (min(x for x, _ in xy), min(y for _, y in xy), max(x for x, _ in xy),
                              max(y for _, y in xy))
        elif gid.startswith("wire:"):
            # the line, then its head (the line stops where the head begins)
            wires[gid[5:]] = points(paths[0]) + [max(points(paths[1]))]
    texts = [t.text for t in root.iter(f"{SVG}text")]
    return boxes, wires, texts


def crosses(a, b, box, inset=1.0) -> bool:
    """Whether the axis-parallel segment a-b enters the inside of ``box`` (SVG units)."""
    x0, y0, x1, y1 = box[0] + inset, box[1] + inset, box[2] - inset, box[3] - inset
    return max(a[0], b[0]) > x0 and min(a[0], b[0]) < x1 and max(a[1], b[1]) > y0 and min(a[1], b[1]) < y1


@pytest.mark.parametrize("path", NATIVE, ids=lambda p: p.stem)
def test_every_block_and_wire_is_drawn_and_readable(path, tmp_path):
    out = draw_diagram(load(path), tmp_path / "d.svg")
    boxes, wires, texts = read_svg(out)
    doc = json.loads(path.read_text())
    assert set(boxes) == set(doc["blocks"])
    for block_id, spec in doc["blocks"].items():
        assert block_id in texts and spec["type"] in texts
    drawn = Counter(tuple(side.split(".")[0] for side in wire.split("->")) for wire in wires)
    assert drawn == json_wires(path)
    lowest = max(box[3] for box in boxes.values())
    for wire, line in wires.items():
        src, dst = (side.split(".")[0] for side in wire.split("->"))
        assert line[0][0] == pytest.approx(boxes[src][2], abs=0.5), wire
        assert line[-1][0] == pytest.approx(boxes[dst][0], abs=1.5), wire  # the tip, less its stroke
        assert boxes[src][1] < line[0][1] < boxes[src][3] and boxes[dst][1] < line[-1][1] < boxes[dst][3], wire
        for a, b in zip(line, line[1:]):
            assert a[0] == pytest.approx(b[0]) or a[1] == pytest.approx(b[1]), f"{wire}: a slanted segment"
            assert not [k for k, box in boxes.items() if crosses(a, b, box)], f"{wire} crosses a block"
        if boxes[dst][0] <= boxes[src][0]:
            assert max(y for _, y in line) > lowest, f"{wire} is feedback and must return below the blocks"


def test_flagship_flows_left_to_right_with_its_loops_returning_below(tmp_path):
    boxes, wires, _ = read_svg(draw_diagram(load(FLAGSHIP), tmp_path / "f.svg"))
    # the forward path of the book's figure, left to right
    chain = ["phi_ref", "F", "e_phi", "Cout", "theta_r", "e_th", "Cin", "tau_unsat", "tau", "satellite"]
    assert [boxes[b][0] for b in chain] == sorted(boxes[b][0] for b in chain)
    assert len({boxes[b][0] for b in chain}) == len(chain)
    lowest = max(box[3] for box in boxes.values())
    for loop in ("satellite.phi->e_phi.in2", "satellite.theta->e_th.in2", "kD_phi.out->theta_r.in2",
                 "kD_th.out->tau_unsat.in2"):
        assert max(y for _, y in wires[loop]) > lowest, loop


def test_the_readme_picture_is_the_flagship_drawn_now(tmp_path):
    """docs/satellite_loopshape.svg holds what `runner draw` draws today (texts and wires; regenerate with
    `runner draw diagrams/satellite_loopshape.json -o docs/satellite_loopshape.svg`)."""
    shipped = read_svg(PICTURE)
    fresh = read_svg(draw_diagram(load(FLAGSHIP), tmp_path / "f.svg"))
    assert sorted(shipped[0]) == sorted(fresh[0])
    assert sorted(shipped[1]) == sorted(fresh[1])
    assert shipped[2] == fresh[2]
    assert "docs/satellite_loopshape.svg" in (ROOT / "README.md").read_text()


def test_draw_command_writes_png_and_validate_points_to_it(tmp_path):
    from PIL import Image

    proc = cli("draw", FLAGSHIP, "-o", tmp_path / "f.png")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(tmp_path / "f.png")
    with Image.open(tmp_path / "f.png") as im:
        assert im.width > 2 * im.height  # left to right
    proc = cli("validate", FLAGSHIP)
    assert proc.stdout.splitlines()[-1] == f"picture: runner draw {FLAGSHIP} -o satellite_loopshape.svg"


def test_draw_command_defaults_to_the_diagram_name(tmp_path):
    proc = cli("draw", FLAGSHIP, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert read_svg(tmp_path / "satellite_loopshape.svg")[0].keys() == json.loads(FLAGSHIP.read_text())["blocks"].keys()


@pytest.mark.parametrize("name, suffix", [("f.pdf", "'.pdf'"), ("f", "'(no suffix)'")])
def test_a_bad_output_suffix_is_one_line_and_exit_2(tmp_path, name, suffix):
    proc = cli("draw", FLAGSHIP, "-o", tmp_path / name)
    assert proc.returncode == 2
    assert proc.stderr == f"error: {tmp_path / name}: cannot draw a {suffix} file (use .svg or .png)\n"
    assert not (tmp_path / name).exists()
