"""A Foxglove layout for a diagram's run: the book's figure as Foxglove Plot panels.

From what the diagram declares, as ``runner plot`` draws it: per response its reference
and output; per distinct effort the effort, with the limit fixing the y range at
``±1.2 limit`` and named in the title; per observer (an ``Observer`` or
``DisturbanceObserver`` with an ``xhat`` output, next to a design-study plant with a
``state`` output of the same width) each state true against estimated, and the
disturbance estimate ``dhat``. The panels are stacked in one column. Topics and paths
are the log's (``/block.port``, ``/block.port[i]``), so the same layout serves a live
run (``runner run --live``) and its MCAP log; import it in Foxglove with Layouts ->
Import from file.
"""

from __future__ import annotations

import json
from pathlib import Path

from runner.diagram.load import Diagram
from runner.viz.plot import OBSERVER_TYPES, PLANT_TYPES, plant_states


def layout(diagram: Diagram) -> dict:
    """The layout of ``diagram`` as Foxglove's layout JSON (``configById`` and a ``layout`` tree)."""
    panels: list[tuple[str, list[str], dict]] = []
    for r in diagram.responses:
        panels.append((f"{r.name}: reference and output", [_path(r.reference), _path(r.output)], {}))
    efforts = {}
    for r in diagram.responses:
        if r.effort is not None and r.effort not in efforts:
            efforts[r.effort] = r.limit
    for effort, limit in efforts.items():
        bounds = {"minYValue": -1.2 * limit, "maxYValue": 1.2 * limit} if limit else {}
        title = f"effort {_path(effort)[1:]}" + (f" (limit ±{limit:g})" if limit else "")
        panels.append((title, [_path(effort)], bounds))
    for obs, typ in diagram.types.items():
        outputs = diagram.blocks[obs].out_width
        if typ not in OBSERVER_TYPES or "xhat" not in outputs:
            continue
        plants = [(b, t) for b, t in diagram.types.items()
                  if t in PLANT_TYPES and diagram.blocks[b].out_width.get("state") == outputs["xhat"]]
        if plants:
            plant, plant_type = plants[0]
            for i, name in enumerate(plant_states(plant_type)):
                panels.append((f"{obs}: {name} true and estimated",
                               [f"/{plant}.state[{i}]", f"/{obs}.xhat[{i}]"], {}))
        if "dhat" in outputs:
            panels.append((f"{obs}: disturbance estimate", [_path((obs, "dhat"))], {}))
    config = {}
    for i, (title, paths, extra) in enumerate(panels):
        config[f"Plot!{i}"] = {
            "title": title,
            "paths": [{"value": p, "enabled": True, "timestampMethod": "receiveTime"} for p in paths],
            "showLegend": True, "isSynced": True, "xAxisVal": "timestamp", **extra,
        }
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": _column(list(config))}


def write_layout(diagram: Diagram, path: str | Path) -> Path:
    """Write :func:`layout` of ``diagram`` to ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(layout(diagram), indent=2) + "\n", encoding="utf-8")
    return path


def _path(port) -> str:
    return f"/{port[0]}.{port[1]}"


def _column(ids: list[str]):
    """A column of panels as Foxglove's binary split tree, each panel the same height."""
    if len(ids) <= 1:
        return ids[0] if ids else None
    return {"first": ids[0], "second": _column(ids[1:]), "direction": "column",
            "splitPercentage": 100 / len(ids)}
