"""runner.log: MCAP run logs, checked against the mcap reader, a reader written here from
the MCAP spec (tests/mcap_independent.py) and the TypeScript @mcap/core run with node."""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import re
import shutil
import signal
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import jsonschema
import mcap.writer
import numpy as np
import pytest
from mcap.reader import make_reader

from runner.log.reader import describe, read_log
from runner.log.writer import ChannelSpec, McapLog
from tests.mcap_independent import McapFormatError, read_mcap
from tests.waiting import part_files

TS = 0.01
ROW_WIDTH = 10  # column 9 is not logged, and /ctrl lists its columns out of order
CHANNELS = [
    ChannelSpec("/src", [("out", 1, 0)]),
    ChannelSpec("/plant", [("theta", 1, 1), ("state", 3, 2)]),
    ChannelSpec("/ctrl", [("e", 3, 6), ("u", 1, 5)]),
]
SIGNALS = {  # "block.port" -> row columns, written out by hand from CHANNELS
    "src.out": 0, "plant.theta": 1, "plant.state": slice(2, 5),
    "ctrl.e": slice(6, 9), "ctrl.u": 5,
}
DIAGRAM = json.dumps({"name": "loop", "description": "θ feedback, 100 %", "Ts": TS},
                     ensure_ascii=False)
METADATA = {"Ts": repr(TS), "t_final": "1.0", "seed": "7", "runner": "0.1.0"}
TOKENS = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
NODE_PACKAGES = ["@mcap/core@2.2.2", "@mcap/support@1.1.0"]


def make_rows(n: int) -> np.ndarray:
    rows = np.random.default_rng(3).standard_normal((n, ROW_WIDTH)) * 10.0 ** np.arange(-4, 6)
    specials = [(3, 1, math.nan), (5, 3, math.inf), (6, 7, -math.inf), (2, 0, -0.0),
                (4, 2, 5e-324), (4, 6, 1.7976931348623157e308), (7, 5, 1e-310), (9, 8, 0.1)]
    for k, col, value in specials:
        if k < n:
            rows[k, col] = value
    if n > 8:
        rows[8, :] = math.nan
    return rows


def write_log(path, rows: np.ndarray, *, chunk_steps: int = 1000, status: str = "ok") -> None:
    log = McapLog(path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                  diagram_name="loop", metadata=METADATA, chunk_steps=chunk_steps)
    for k, row in enumerate(rows):
        log.append(k, k * TS, row)
    log.close(status)


def expected_ns(n: int) -> list[int]:
    return [round(k * TS * 1e9) for k in range(n)]


def expected_message(topic: str, row: np.ndarray) -> dict:
    """The decoded JSON message of one channel and step, built from CHANNELS by hand."""
    spec = next(s for s in CHANNELS if s.topic == topic)
    return {name: float(row[off]) if width == 1 else [float(v) for v in row[off:off + width]]
            for name, width, off in spec.fields}


def decode_tokens(value, tokens=TOKENS):
    if isinstance(value, list):
        return [decode_tokens(v, tokens) for v in value]
    return tokens[value] if isinstance(value, str) else float(value)


def assert_same_values(decoded: dict, expected: dict, tokens=TOKENS) -> None:
    """Equal including NaN positions and the sign of zero."""
    assert decoded.keys() == expected.keys()
    for name in expected:
        got = np.asarray(decode_tokens(decoded[name], tokens), dtype=float)
        want = np.asarray(expected[name], dtype=float)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(np.signbit(got), np.signbit(want))


@pytest.fixture
def log_path(tmp_path) -> Path:
    return tmp_path / "runs" / "nested" / "loop.mcap"


# --- reading back ---------------------------------------------------------------------

@pytest.mark.parametrize("n, chunk_steps", [(50, 1000), (50, 7), (50, 1), (1, 1000)])
def test_read_log_gives_logged_values_exactly(log_path, n, chunk_steps):
    rows = make_rows(n)
    write_log(log_path, rows, chunk_steps=chunk_steps)
    log = read_log(log_path)
    assert log.status == "ok"
    assert log.topics == ["/src", "/plant", "/ctrl"]
    assert set(log.signals) == set(SIGNALS)
    for name, col in SIGNALS.items():
        want = rows[:, col]
        np.testing.assert_array_equal(log[name], want)
        np.testing.assert_array_equal(np.signbit(log[name]), np.signbit(want))
        assert log[name].dtype == np.float64 and log[name].shape == want.shape
    np.testing.assert_array_equal(np.rint(log.t * 1e9).astype(np.int64), expected_ns(n))
    np.testing.assert_allclose(log.t, np.arange(n) * TS, rtol=0, atol=1e-9)
    assert "plant.state" in log and "plant.nothing" not in log


def test_unknown_signal_names_the_logged_ones(log_path):
    write_log(log_path, make_rows(3))
    with pytest.raises(KeyError, match=re.escape(
            "no signal 'plant.x'; logged: src.out, plant.theta, plant.state, ctrl.e, ctrl.u")):
        read_log(log_path)["plant.x"]


def test_zero_steps_give_empty_arrays_of_the_port_widths(log_path):
    write_log(log_path, np.empty((0, ROW_WIDTH)))
    log = read_log(log_path)
    assert log.t.shape == (0,) and log["src.out"].shape == (0,)
    assert log["plant.state"].shape == (0, 3)
    assert log.metadata["run_status"] == {"status": "ok", "message": "", "steps": "0"}
    assert "time:     (no messages)" in describe(log_path)


def test_run_metadata_and_diagram_attachment(log_path):
    write_log(log_path, make_rows(5))
    with open(log_path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    assert metadata["run"] == {
        **METADATA, "diagram_name": "loop",
        "diagram_sha256": hashlib.sha256(DIAGRAM.encode("utf-8")).hexdigest(),
        "python": platform.python_version(), "numpy": np.__version__, "mcap": version("mcap")}
    assert metadata["run_status"] == {"status": "ok", "message": "", "steps": "5"}
    [attachment] = attachments
    assert (attachment.name, attachment.media_type) == ("diagram.json", "application/json")
    assert (attachment.log_time, attachment.create_time) == (0, 0)
    assert attachment.data == DIAGRAM.encode("utf-8")
    log = read_log(log_path)
    assert log.diagram == DIAGRAM and log.metadata == metadata


def test_mcap_reader_with_crc_validation_sees_every_message(log_path):
    n = 40
    rows = make_rows(n)
    write_log(log_path, rows, chunk_steps=9)
    seen = {spec.topic: [] for spec in CHANNELS}
    with open(log_path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages():
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
            assert message.publish_time == message.log_time
            seen[channel.topic].append(message)
    for topic, messages in seen.items():
        assert [m.sequence for m in messages] == list(range(n))
        assert [m.log_time for m in messages] == expected_ns(n)
        for k, m in enumerate(messages):
            assert_same_values(json.loads(m.data), expected_message(topic, rows[k]))
    assert json.loads(seen["/plant"][3].data)["theta"] == "NaN"
    assert json.loads(seen["/plant"][5].data)["state"][1] == "Infinity"
    assert json.loads(seen["/ctrl"][6].data)["e"][1] == "-Infinity"
    stats = summary.statistics
    assert stats.message_count == 3 * n
    assert {summary.channels[c].topic: count
            for c, count in stats.channel_message_counts.items()} == dict.fromkeys(seen, n)
    assert (stats.message_start_time, stats.message_end_time) == (0, expected_ns(n)[-1])
    assert stats.metadata_count == 2 and stats.attachment_count == 1
    assert summary.chunk_indexes


def test_schemas_are_json_schema_in_the_form_foxglove_parses(log_path):
    """Foxglove's parser (foxglove/mcap typescript/support/src/parseJsonSchema.ts) needs an
    object schema whose properties each have one type name: "number", or "array" with
    "number" items. Finite messages must validate; non-finite ones carry the tokens."""
    rows = make_rows(12)
    write_log(log_path, rows)
    with open(log_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages())
    schemas = {}
    for channel in summary.channels.values():
        schema = json.loads(summary.schemas[channel.schema_id].data)
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["type"] == "object"
        for prop in schema["properties"].values():
            assert prop["type"] == "number" or (
                prop["type"] == "array" and prop["items"]["type"] == "number")
        schemas[channel.topic] = schema
    assert schemas["/plant"]["properties"]["state"]["maxItems"] == 3
    assert schemas["/plant"]["properties"]["theta"]["description"] == (
        'float64; NaN, +inf and -inf are the strings "NaN", "Infinity", "-Infinity"')
    for _, channel, message in messages:
        value = json.loads(message.data)
        if np.isfinite(rows[message.sequence]).all():
            jsonschema.validate(value, schemas[channel.topic])
        else:
            flat = [v for x in value.values() for v in (x if isinstance(x, list) else [x])]
            assert {v for v in flat if isinstance(v, str)} <= set(TOKENS)


# --- independent readers ----------------------------------------------------------------

def test_reader_written_from_the_spec_accepts_the_file(log_path):
    n = 6000  # more than one MiB of messages: several MCAP chunks and message indexes
    rows = make_rows(n)
    write_log(log_path, rows)
    contents = read_mcap(log_path.read_bytes())
    assert contents.statistics["chunk_count"] >= 2
    topics = {c["id"]: c["topic"] for c in contents.channels.values()}
    assert sorted(topics.values()) == ["/ctrl", "/plant", "/src"]
    per_topic = {topic: [] for topic in topics.values()}
    for message in contents.messages:
        per_topic[topics[message["channel_id"]]].append(message)
    for topic, messages in per_topic.items():
        assert [m["sequence"] for m in messages] == list(range(n))
        assert [m["log_time"] for m in messages] == expected_ns(n)
        for k in (0, 2, 3, 4, 5, 6, 7, 8, n - 1):
            assert_same_values(json.loads(messages[k]["data"]), expected_message(topic, rows[k]))
    assert [name for name, _ in contents.metadata] == ["run", "run_status"]
    assert contents.attachments[0]["data"] == DIAGRAM.encode("utf-8")


@pytest.mark.parametrize("position, message", [
    (-1, "missing trailing magic"),
    (-8 - 29 - 1, "summary CRC mismatch"),
])
def test_reader_written_from_the_spec_rejects_corruption(log_path, position, message):
    write_log(log_path, make_rows(5))
    data = bytearray(log_path.read_bytes())
    data[position] ^= 0xFF
    with pytest.raises(McapFormatError, match=message):
        read_mcap(bytes(data))


@pytest.fixture(scope="session")
def node_prefix() -> Path:
    """@mcap/core and @mcap/support installed once into .cache/ of the project."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node/npm not installed: cannot run the TypeScript MCAP reader")
    prefix = Path(__file__).resolve().parents[2] / ".cache" / "mcap-node"
    installed = [prefix / "node_modules" / "@mcap" / name / "package.json"
                 for name in ("core", "support")]
    if not all(p.exists() for p in installed):
        prefix.mkdir(parents=True, exist_ok=True)
        result = subprocess.run(
            ["npm", "install", "--prefix", str(prefix), "--no-audit", "--no-fund", *NODE_PACKAGES],
            capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, f"npm install failed:\n{result.stdout}\n{result.stderr}"
    return prefix


def test_typescript_mcap_reader_reads_the_file(log_path, node_prefix):
    n = 6000
    rows = make_rows(n)
    write_log(log_path, rows)
    script = Path(__file__).resolve().parents[1] / "mcap_independent.mjs"
    result = subprocess.run(["node", str(script), str(node_prefix), str(log_path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)

    counts = out["streamCounts"]
    assert counts["Message"] == 3 * n and counts["DataEnd"] == 1 and counts["Footer"] == 1
    assert counts["Metadata"] == 2 and counts["Attachment"] == 1
    assert out["chunkCount"] >= 2
    topics = {c["id"]: c["topic"] for c in out["channels"]}
    for channel in out["channels"]:
        assert (channel["messageEncoding"], channel["schemaEncoding"]) == ("json", "jsonschema")
        assert channel["schema"]["type"] == "object"
    assert out["statistics"]["messageCount"] == str(3 * n)
    assert set(out["statistics"]["channelMessageCounts"].values()) == {str(n)}

    per_topic = {topic: [] for topic in topics.values()}
    for message in out["messages"]:
        per_topic[topics[message["channelId"]]].append(message)
    ns = [str(t) for t in expected_ns(n)]
    for topic, messages in per_topic.items():
        assert [m["sequence"] for m in messages] == list(range(n))
        assert [m["logTime"] for m in messages] == ns
        assert [m["publishTime"] for m in messages] == ns
        for k in (0, 2, 3, 4, 5, 6, 7, 8, n - 1):
            assert_same_values(messages[k]["value"], expected_message(topic, rows[k]),
                               tokens={**TOKENS, "-0": -0.0})
    assert [m["name"] for m in out["metadata"]] == ["run", "run_status"]
    assert out["metadata"][0]["metadata"]["diagram_sha256"] == hashlib.sha256(
        DIAGRAM.encode("utf-8")).hexdigest()
    [attachment] = out["attachments"]
    assert attachment == {"name": "diagram.json", "mediaType": "application/json",
                          "logTime": "0", "createTime": "0", "data": DIAGRAM}


# --- stopping early -----------------------------------------------------------------------

def test_close_with_error_after_37_steps_gives_a_valid_file(log_path):
    rows = make_rows(37)
    log = McapLog(log_path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                  diagram_name="loop", metadata=METADATA, chunk_steps=10)
    for k in range(37):
        log.append(k, k * TS, rows[k])
    log.close(status="error", message="StepError: plant diverged at t=0.36")
    contents = read_mcap(log_path.read_bytes())
    assert contents.statistics["channel_message_counts"] == {1: 37, 2: 37, 3: 37}
    log = read_log(log_path)
    assert log.status == "error" and len(log.t) == 37
    assert log.metadata["run_status"] == {
        "status": "error", "message": "StepError: plant diverged at t=0.36", "steps": "37"}
    np.testing.assert_array_equal(log["plant.state"], rows[:, 2:5])


def test_keyboard_interrupt_in_with_block_gives_status_interrupted(log_path):
    rows = make_rows(30)
    with pytest.raises(KeyboardInterrupt):
        with McapLog(log_path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                     diagram_name="loop", metadata=METADATA, chunk_steps=8) as log:
            for k in range(30):
                log.append(k, k * TS, rows[k])
                if k == 12:
                    raise KeyboardInterrupt
    read_mcap(log_path.read_bytes())
    log = read_log(log_path)
    assert log.metadata["run_status"] == {
        "status": "interrupted", "message": "KeyboardInterrupt", "steps": "13"}
    np.testing.assert_array_equal(log["ctrl.e"], rows[:13, 6:9])


def test_exception_in_with_block_gives_status_error_with_its_text(log_path):
    with pytest.raises(RuntimeError):
        with McapLog(log_path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                     diagram_name="loop", metadata=METADATA) as log:
            log.append(0, 0.0, make_rows(1)[0])
            raise RuntimeError("solver diverged")
    log = read_log(log_path)
    assert (log.status, log.metadata["run_status"]["message"]) == (
        "error", "RuntimeError: solver diverged")
    assert len(log.t) == 1


@pytest.mark.skipif(not hasattr(signal, "SIGINT") or os.name != "posix", reason="POSIX signals")
def test_ctrl_c_while_messages_are_written_waits_for_the_chunk(log_path, monkeypatch):
    """A SIGINT arriving inside Writer.add_message is delivered after the buffered chunk."""
    original = mcap.writer.Writer.add_message
    calls = []

    def add_message_and_sigint(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 5:
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(mcap.writer.Writer, "add_message", add_message_and_sigint)
    rows = make_rows(30)
    steps_appended = 0
    with pytest.raises(KeyboardInterrupt):
        with McapLog(log_path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                     diagram_name="loop", metadata=METADATA, chunk_steps=10) as log:
            for k in range(30):
                log.append(k, k * TS, rows[k])
                steps_appended += 1
    assert steps_appended == 9  # the 10th append wrote the chunk, then raised
    monkeypatch.undo()
    read_mcap(log_path.read_bytes())
    log = read_log(log_path)
    assert log.status == "interrupted" and len(log.t) == 10
    np.testing.assert_array_equal(log["src.out"], rows[:10, 0])


def test_killed_writer_leaves_no_file_under_the_final_name(tmp_path):
    path = tmp_path / "runs" / "killed.mcap"
    code = f"""
import os, numpy as np
from runner.log.writer import ChannelSpec, McapLog
log = McapLog({str(path)!r}, channels=[ChannelSpec("/a", [("x", 1, 0)])], row_width=1,
              diagram_text="{{}}", diagram_name="k", metadata={{}}, chunk_steps=100)
for k in range(1000):
    log.append(k, k * 0.01, np.array([float(k)]))
os._exit(9)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parents[2], timeout=60)
    assert result.returncode == 9, result.stderr
    assert not path.exists()
    assert len(part_files(path)) == 1  # a synchronous run has no writer to finalize it


# --- determinism, describe, API errors -----------------------------------------------------

def test_identical_inputs_give_identical_bytes(tmp_path):
    rows = make_rows(300)
    write_log(tmp_path / "a" / "one.mcap", rows)
    write_log(tmp_path / "b" / "two.mcap", rows)
    write_log(tmp_path / "c" / "three.mcap", rows, chunk_steps=7)
    first = (tmp_path / "a" / "one.mcap").read_bytes()
    assert (tmp_path / "b" / "two.mcap").read_bytes() == first
    assert (tmp_path / "c" / "three.mcap").read_bytes() == first


def test_close_twice_changes_nothing(log_path):
    log = McapLog(log_path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                  diagram_name="loop", metadata=METADATA)
    log.append(0, 0.0, make_rows(1)[0])
    log.close()
    first = log_path.read_bytes()
    log.close("error", "again")
    assert log_path.read_bytes() == first
    assert not part_files(log_path)
    with pytest.raises(ValueError, match=re.escape(f"append to closed log {log_path}")):
        log.append(1, TS, make_rows(1)[0])


def test_describe_lists_channels_counts_fields_and_metadata(log_path):
    write_log(log_path, make_rows(50), status="error")
    text = describe(log_path)
    lines = text.splitlines()
    assert lines[0].startswith(f"loop  ({log_path}, ")
    assert "status:   error" in lines and "steps:    50" in lines
    assert "time:     0 s .. 0.49 s" in lines
    assert "channels: 3" in lines
    assert re.search(r"^  /src \s+50 messages  out$", text, re.M)
    assert re.search(r"^  /plant\s+50 messages  theta, state\[3\]$", text, re.M)
    assert re.search(r"^  /ctrl \s+50 messages  e\[3\], u$", text, re.M)
    assert "metadata run:" in lines and "metadata run_status:" in lines
    assert re.search(r"^  Ts\s+0\.01$", text, re.M)
    assert f"attachment diagram.json: application/json, {len(DIAGRAM.encode())} bytes" in lines


def _log_kwargs(**changes):
    kwargs = dict(channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                  diagram_name="loop", metadata=METADATA)
    kwargs.update(changes)
    return kwargs


@pytest.mark.parametrize("changes, error, message", [
    ({"channels": CHANNELS + [ChannelSpec("/src", [("y", 1, 9)])]}, ValueError,
     "duplicate channel topics ['/src']"),
    ({"channels": [ChannelSpec("src", [("out", 1, 0)])]}, ValueError,
     "channel topic 'src' must start with '/'"),
    ({"channels": [ChannelSpec("/x", [("y", 2, 9)])]}, ValueError,
     "channel /x: field 'y' (width 2, offset 9) does not fit in a row of width 10"),
    ({"channels": [ChannelSpec("/x", [("y", 1, 0), ("y", 1, 1)])]}, ValueError,
     "channel /x: duplicate field names ['y', 'y']"),
    ({"metadata": {"Ts": "0.01", "diagram_sha256": "x"}}, ValueError,
     "metadata keys ['diagram_sha256'] are written by the log itself"),
    ({"metadata": {"Ts": 0.01}}, TypeError, "metadata must map str to str, got 'Ts': 0.01"),
    ({"chunk_steps": 0}, ValueError, "chunk_steps must be >= 1, got 0"),
])
def test_bad_construction_is_refused_before_any_file_is_made(log_path, changes, error, message):
    with pytest.raises(error, match=re.escape(message)):
        McapLog(log_path, **_log_kwargs(**changes))
    assert not log_path.parent.exists()


@pytest.mark.parametrize("k, t, row, message", [
    (0, 0.0, np.zeros(9), "row must have shape (10,), got (9,)"),
    (0, 0.0, np.zeros((1, 10)), "row must have shape (10,), got (1, 10)"),
    (0, -0.01, np.zeros(10), "log time must be finite and >= 0, got t=-0.01"),
    (0, math.nan, np.zeros(10), "log time must be finite and >= 0, got t=nan"),
    (0, math.inf, np.zeros(10), "log time must be finite and >= 0, got t=inf"),
    (-1, 0.0, np.zeros(10), "step index must fit in uint32, got k=-1"),
    (2 ** 32, 0.0, np.zeros(10), "step index must fit in uint32, got k=4294967296"),
])
def test_bad_append_is_refused(log_path, k, t, row, message):
    with McapLog(log_path, **_log_kwargs()) as log:
        with pytest.raises(ValueError, match=re.escape(message)):
            log.append(k, t, row)
    assert read_log(log_path).t.shape == (0,)


def test_port_names_needing_json_escapes_round_trip(log_path):
    names = ['θ%s', 'say "hi"', "back\\slash\nnewline"]
    channels = [ChannelSpec("/odd", [(name, 1, i) for i, name in enumerate(names)])]
    rows = make_rows(4)[:, :3]
    with McapLog(log_path, channels=channels, row_width=3, diagram_text=DIAGRAM,
                 diagram_name="odd", metadata={}) as log:
        for k, row in enumerate(rows):
            log.append(k, k * TS, row)
    result = read_log(log_path)
    for i, name in enumerate(names):
        np.testing.assert_array_equal(result[f"odd.{name}"], rows[:, i])
