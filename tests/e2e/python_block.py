"""A diagram with a block that has no compiled form, for the engine-choice tests."""

from __future__ import annotations

import json
from pathlib import Path

FLAGSHIP = Path(__file__).resolve().parents[2] / "diagrams" / "satellite_loopshape.json"

HALF_BLOCK = (
    "from blocks.base import FunctionBlock\n"
    "class Half(FunctionBlock):\n"
    "    def setup(self):\n"
    "        self.declare_input('in')\n"
    "        self.declare_output('out')\n"
    "    def output(self, t, u):\n"
    "        return (u[0] / 2,)\n")


def flagship_with_a_python_block(folder: Path) -> Path:
    """The flagship plus a user block ``half`` (``half_blocks:Half``, no ``emit``) on the panel angle."""
    (folder / "half_blocks.py").write_text(HALF_BLOCK)
    doc = json.loads(FLAGSHIP.read_text())
    doc["blocks"]["half"] = {"type": "half_blocks:Half"}
    doc["connections"].append(["satellite.phi", "half.in"])
    path = folder / "flagship_halved.json"
    path.write_text(json.dumps(doc))
    return path
