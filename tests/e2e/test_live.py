"""``runner run --live``: the run served over Foxglove's WebSocket protocol, read by a real client.

The client is the ``websockets`` package speaking Foxglove's WebSocket protocol by hand (the
subprotocol ``foxglove.sdk.v1``, the name foxglove-sdk gives today's revision of
``foxglove.websocket.v1``, with the same framing):
``serverInfo`` and ``advertise`` (JSON text), a ``subscribe`` to every channel, then
binary message-data frames (opcode 1, uint32 subscription id, uint64 log time in ns,
the payload). Every message received must be, byte for byte, the message the MCAP log
holds on the same topic at the same log time (read back with the ``mcap`` reader), and
each channel must receive the last step (the SDK drops the oldest messages of a slow
client, never the newest).
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.waiting import wait_until

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

ROOT = Path(__file__).resolve().parents[2]
FLAGSHIP = ROOT / "diagrams" / "satellite_loopshape.json"
SUBPROTOCOL = "foxglove.sdk.v1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


async def watch(port: int, last_ns: int) -> tuple[dict[int, str], dict[str, dict[int, bytes]]]:
    """Subscribe to every advertised channel; collect messages until each has the step at ``last_ns``."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        topics: dict[int, str] = {}
        while not topics:
            frame = await ws.recv()
            if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
                for ch in json.loads(frame)["channels"]:
                    assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
                    topics[ch["id"]] = ch["topic"]
        subscriptions = dict(enumerate(topics, start=1))  # subscription id -> channel id
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": cid} for sid, cid in subscriptions.items()]}))
        got: dict[str, dict[int, bytes]] = {topic: {} for topic in topics.values()}
        while any(last_ns not in got[topics[cid]] for cid in subscriptions.values()):
            frame = await ws.recv()
            if isinstance(frame, bytes) and frame[0] == 1:
                sid, log_time = struct.unpack_from("<IQ", frame, 1)
                got[topics[subscriptions[sid]]][log_time] = frame[13:]
    return topics, got


def mcap_messages(path: Path) -> dict[str, dict[int, bytes]]:
    out: dict[str, dict[int, bytes]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, {})[message.log_time] = message.data
    return out


def test_a_live_run_serves_the_logged_messages_to_a_websocket_client(tmp_path):
    port = free_port()
    log = tmp_path / "live.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "runner.cli", "run", FLAGSHIP, "--t-final", "2", "-o", log,
                             "--live", "--live-port", str(port), "--realtime", "10", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: listening(port) or proc.poll() is not None, timeout=120)
        assert proc.poll() is None, proc.stderr.read()
        topics, got = asyncio.run(asyncio.wait_for(watch(port, 200 * 10_000_000), timeout=300))
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    layout_path = tmp_path / "live.layout.json"
    assert stderr.splitlines()[0] == (f"live: ws://127.0.0.1:{port} (Foxglove: Open connection -> Foxglove "
                                      f"WebSocket); the run starts at the first subscription; layout: {layout_path}")
    logged = mcap_messages(log)
    blocks = json.loads(FLAGSHIP.read_text())["blocks"]
    assert sorted(topics.values()) == sorted(logged) == sorted(f"/{b}" for b in blocks)
    for topic, messages in got.items():
        assert messages, topic
        for log_time, payload in messages.items():
            assert payload == logged[topic][log_time], (topic, log_time)
    # the layout plots the flagship's response, its effort and limit, on the live topics
    layout = json.loads(layout_path.read_text())
    plots = {c["title"]: [p["value"] for p in c["paths"]] for c in layout["configById"].values()}
    responses = json.loads(FLAGSHIP.read_text())["responses"]
    assert plots[f"{responses[0]['name']}: reference and output"] == [
        "/" + responses[0]["reference"], "/" + responses[0]["output"]]
    effort = [c for c in layout["configById"].values() if c["title"].startswith("effort")]
    assert [p["value"] for p in effort[0]["paths"]] == ["/" + responses[0]["effort"]]
    assert effort[0]["maxYValue"] == pytest.approx(1.2 * responses[0]["limit"])
    for paths in plots.values():
        for path in paths:
            assert path.split(".")[0] in topics.values()


def test_an_observer_layout_pairs_every_state_with_its_estimate(tmp_path):
    from runner.diagram.load import load
    from runner.viz.foxglove_layout import layout

    doc = json.loads((ROOT / "diagrams" / "satellite_observer.json").read_text())
    observers = [b for b, s in doc["blocks"].items() if s["type"] == "Observer"]
    plant = next(b for b, s in doc["blocks"].items() if s["type"] == "Satellite")
    plots = [[p["value"] for p in c["paths"]] for c in layout(load(ROOT / "diagrams" / "satellite_observer.json"))
             ["configById"].values()]
    for i in range(4):  # the satellite's four states
        assert [f"/{plant}.state[{i}]", f"/{observers[0]}.xhat[{i}]"] in plots


@pytest.mark.parametrize("args, message", [
    (["--realtime", "2"], "error: --realtime X paces a --live run: add --live, with X > 0"),
    (["--live", "--realtime", "0"], "error: --realtime X paces a --live run: add --live, with X > 0"),
])
def test_realtime_without_live_is_one_line_and_exit_2(tmp_path, args, message):
    proc = subprocess.run([sys.executable, "-m", "runner.cli", "run", FLAGSHIP, "-o", tmp_path / "x.mcap", *args],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr == message + "\n"
    assert not (tmp_path / "x.mcap").exists()
