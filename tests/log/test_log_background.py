"""runner.log's writer process: same bytes as the synchronous writer, Ctrl-C, a dying or
hanging writer, and no process left behind.

The synchronous writer (``background=False``) goes through mcap's public
``Writer.add_message``; the writer process writes through ``_MessageAppender``. Comparing
their files byte for byte checks the appender against the library.
"""

from __future__ import annotations

import gc
import json
import math
import multiprocessing
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import runner.log.mcap_file
import runner.log.writer
import runner.log.writer_process
from runner.log.reader import read_log
from runner.log.writer import ChannelSpec, LogWriterError, McapLog
from tests.mcap_independent import read_mcap
from tests.waiting import part_files, step_marker, wait_for_file, wait_for_messages, wait_until
from tests.log.test_log import CHANNELS, DIAGRAM, METADATA, ROW_WIDTH, TS, make_rows

ROOT = Path(__file__).resolve().parents[2]
LINUX = sys.platform.startswith("linux")
METHODS = [m for m in ("fork", "spawn") if m in multiprocessing.get_all_start_methods()]
needs_linux = pytest.mark.skipif(not LINUX, reason="reads /proc and sends POSIX signals")


def write(path, rows, times=None, *, background, start_method=None, chunk_steps=1000,
          status="ok", message="") -> McapLog:
    log = McapLog(path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                  diagram_name="loop", metadata=METADATA, chunk_steps=chunk_steps,
                  background=background, start_method=start_method)
    times = np.arange(len(rows)) * TS if times is None else times
    for k, (t, row) in enumerate(zip(times, rows)):
        log.append(k, float(t), row)
    log.close(status, message)
    return log


def process_gone(pid: int) -> bool:
    """No such process, or only its zombie (exited, not yet reaped by its parent)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat[stat.rindex(")") + 2] == "Z"


def children_of(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        if int(text[text.rindex(")") + 2:].split()[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def assert_reaped(pid: int) -> None:
    assert not Path(f"/proc/{pid}").exists()
    assert pid not in [p.pid for p in multiprocessing.active_children()]


# --- same bytes -----------------------------------------------------------------------------

@pytest.mark.parametrize("start_method", METHODS)
@pytest.mark.parametrize("n, chunk_steps, chunk_bytes", [
    (2500, 1000, 1024 * 1024),  # several buffers, a partial last one, one MCAP chunk
    (1500, 1000, 600),          # MCAP chunks of a few messages: boundaries inside steps
    (701, 97, 5000),
    (1, 1000, 1024 * 1024),
    (0, 1000, 1024 * 1024),
])
def test_writer_process_gives_the_bytes_of_the_synchronous_writer(
        tmp_path, monkeypatch, start_method, n, chunk_steps, chunk_bytes):
    monkeypatch.setattr(runner.log.writer, "_CHUNK_BYTES", chunk_bytes)
    rows = make_rows(n)
    write(tmp_path / "sync.mcap", rows, background=False, chunk_steps=chunk_steps)
    log = write(tmp_path / "bg.mcap", rows, background=True, start_method=start_method,
                chunk_steps=chunk_steps)
    assert log.writer_pid is not None
    assert (tmp_path / "bg.mcap").read_bytes() == (tmp_path / "sync.mcap").read_bytes()
    if n:  # a file without messages has its schemas and channels in the summary only
        contents = read_mcap((tmp_path / "bg.mcap").read_bytes())
        assert contents.statistics["message_count"] == 3 * n
    if chunk_bytes == 600:
        assert contents.statistics["chunk_count"] > 100
    assert_reaped(log.writer_pid)


def test_unordered_times_and_status_give_the_same_bytes(tmp_path, monkeypatch):
    """Message start/end times of chunks and statistics are minima/maxima, not first/last."""
    monkeypatch.setattr(runner.log.writer, "_CHUNK_BYTES", 2000)
    rows = make_rows(900)
    times = np.random.default_rng(5).permutation(900) * 0.37
    kwargs = dict(status="error", message="StepError: x")
    write(tmp_path / "sync.mcap", rows, times, background=False, **kwargs)
    write(tmp_path / "bg.mcap", rows, times, background=True, chunk_steps=64, **kwargs)
    assert (tmp_path / "bg.mcap").read_bytes() == (tmp_path / "sync.mcap").read_bytes()
    with open(tmp_path / "bg.mcap", "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    ns = np.rint(times * 1e9).astype(np.int64)
    assert (summary.statistics.message_start_time, summary.statistics.message_end_time) == (
        ns.min(), ns.max())
    assert read_log(tmp_path / "bg.mcap").metadata["run_status"] == {
        "status": "error", "message": "StepError: x", "steps": "900"}


@pytest.mark.skipif("fork" not in METHODS, reason="the fork child inherits the monkeypatch")
def test_unknown_mcap_version_writes_through_add_message_with_the_same_bytes(tmp_path, monkeypatch):
    monkeypatch.setattr(runner.log.mcap_file._MessageAppender, "VERSIONS", ("0.0.",))
    rows = make_rows(1200)
    write(tmp_path / "sync.mcap", rows, background=False)
    write(tmp_path / "bg.mcap", rows, background=True, start_method="fork")
    assert (tmp_path / "bg.mcap").read_bytes() == (tmp_path / "sync.mcap").read_bytes()


def test_wide_rows_and_many_channels(tmp_path):
    """100 channels of width 1..7 with column gaps, non-finite values in every column."""
    rng = np.random.default_rng(11)
    channels, offset = [], 0
    for i in range(100):
        width = 1 + i % 7
        channels.append(ChannelSpec(f"/b{i}", [("out", width, offset), ("aux", 1, offset + width)]))
        offset += width + 2
    rows = rng.standard_normal((1300, offset)) * 1e3
    rows[rng.random(rows.shape) < 0.01] = math.nan
    rows[5, :] = math.inf
    paths = []
    for background in (False, True):
        path = tmp_path / f"{background}.mcap"
        with McapLog(path, channels=channels, row_width=offset, diagram_text="{}",
                     diagram_name="wide", metadata={}, background=background) as log:
            for k, row in enumerate(rows):
                log.append(k, k * TS, row)
        paths.append(path)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    result = read_log(paths[1])
    np.testing.assert_array_equal(result["b3.out"], rows[:, channels[3].fields[0][2]:][:, :4])
    np.testing.assert_array_equal(result["b99.aux"], rows[:, channels[99].fields[1][2]])


# --- which mode -------------------------------------------------------------------------------

@pytest.mark.parametrize("steps, chunk_steps, process", [
    (999, 1000, False),   # never a full buffer: written at close, in this process
    (1000, 1000, True),
    (3000, 499, False),   # buffers too small to be worth a process
    (3000, 500, True),
])
def test_default_mode_starts_a_writer_process_only_for_full_large_buffers(
        tmp_path, steps, chunk_steps, process):
    rows = make_rows(steps)
    log = McapLog(tmp_path / "a.mcap", channels=CHANNELS, row_width=ROW_WIDTH,
                  diagram_text=DIAGRAM, diagram_name="loop", metadata=METADATA,
                  chunk_steps=chunk_steps)
    for k, row in enumerate(rows):
        log.append(k, k * TS, row)
    assert (log.writer_pid is not None) == process
    log.close()
    write(tmp_path / "sync.mcap", rows, background=False)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "sync.mcap").read_bytes()


def _pid_of_writer_in_daemon(conn, path):
    log = McapLog(path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                  diagram_name="loop", metadata=METADATA)
    for k, row in enumerate(make_rows(2000)):
        log.append(k, k * TS, row)
    conn.send(log.writer_pid)
    log.close()


@pytest.mark.skipif("fork" not in METHODS, reason="runs a local function in a child")
def test_a_daemonic_worker_writes_synchronously(tmp_path):
    """multiprocessing forbids children of daemonic processes (Pool workers are daemonic)."""
    ctx = multiprocessing.get_context("fork")
    here, there = ctx.Pipe()
    worker = ctx.Process(target=_pid_of_writer_in_daemon, args=(there, str(tmp_path / "d.mcap")),
                         daemon=True)
    worker.start()
    assert here.poll(60)
    assert here.recv() is None
    worker.join(60)
    assert worker.exitcode == 0
    assert len(read_log(tmp_path / "d.mcap").t) == 2000


@pytest.mark.parametrize("changes, message", [
    ({"background": "yes"}, "background must be True, False or None, got 'yes'"),
    ({"start_method": "teleport"}, "start_method must be one of"),
    ({"start_method": "forkserver"}, "start_method must be one of"),
])
def test_bad_mode_is_refused_before_any_file_is_made(tmp_path, changes, message):
    path = tmp_path / "runs" / "x.mcap"
    with pytest.raises(ValueError, match=re.escape(message)):
        McapLog(path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                diagram_name="loop", metadata=METADATA, **changes)
    assert not path.parent.exists()


# --- stopping early -------------------------------------------------------------------------

@pytest.mark.parametrize("start_method", METHODS)
def test_keyboard_interrupt_in_with_block_finishes_through_the_writer(tmp_path, start_method):
    rows = make_rows(2345)
    path = tmp_path / "int.mcap"
    with pytest.raises(KeyboardInterrupt):
        with McapLog(path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                     diagram_name="loop", metadata=METADATA, background=True,
                     start_method=start_method) as log:
            for k, row in enumerate(rows):
                log.append(k, k * TS, row)
                if k == 2100:
                    raise KeyboardInterrupt
    log = read_log(path)
    assert log.metadata["run_status"] == {
        "status": "interrupted", "message": "KeyboardInterrupt", "steps": "2101"}
    np.testing.assert_array_equal(log["plant.state"], rows[:2101, 2:5])
    assert not part_files(path)


SCRIPT = textwrap.dedent("""
    import signal, sys
    import numpy as np
    from runner.log.writer import ChannelSpec, McapLog

    def main(path, start_method):
        channels = [ChannelSpec("/a", [("x", 1, 0)]), ChannelSpec("/b", [("y", 2, 1)])]
        with McapLog(path, channels=channels, row_width=3, diagram_text="{}", diagram_name="s",
                     metadata={}, background=True, start_method=start_method) as log:
            print(log.writer_pid, flush=True)
            # a bounded run (the file's size does not depend on how fast the machine is),
            # then the log stays open until the signal comes
            for k in range(100_000):
                log.append(k, k * 0.01, np.array([k, 2.0 * k, -1.0 * k]))
            signal.pause()

    if __name__ == "__main__":
        main(sys.argv[1], sys.argv[2])
    """)


@needs_linux
@pytest.mark.parametrize("start_method", METHODS)
@pytest.mark.parametrize("when", ["starting", "writing"])
def test_ctrl_c_to_the_process_group_gives_a_finalized_log(tmp_path, start_method, when):
    """SIGINT to every process of the group, as a terminal's Ctrl-C: the writer ignores it,
    the simulation's process finishes the file through it. "starting": while the writer
    process is still starting (a spawned one is importing); "writing": once the log holds
    messages."""
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    path = tmp_path / "ctrl_c.mcap"
    proc = subprocess.Popen([sys.executable, str(script), str(path), start_method], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        writer = int(proc.stdout.readline())
        if when == "writing":
            wait_for_messages(path, 2 * 1000, proc)
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0 and "KeyboardInterrupt" in stderr
    assert "LogWriterError" not in stderr
    log = read_log(path)
    assert log.status == "interrupted"
    n = len(log.t)
    assert log.metadata["run_status"]["steps"] == str(n)
    np.testing.assert_array_equal(log["a.x"], np.arange(n))
    np.testing.assert_array_equal(log["b.y"], np.stack([2.0 * np.arange(n), -np.arange(n)], axis=1))
    with open(path, "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == 2 * n
    if n:  # "starting" may stop it before the first step; see the zero-step case above
        assert read_mcap(path.read_bytes()).statistics["message_count"] == 2 * n
    assert wait_until(lambda: process_gone(writer))


def long_loop(tmp_path) -> tuple[Path, Path]:
    """10^7 steps (a run the interrupt always stops), and the file a step marker creates at
    t = 10 s (step 1000).

    The test waits for the mark, not for the log: the log on disk trails the steps (its
    writer is a process of its own, starved on a loaded machine)."""
    marker, mark = step_marker(tmp_path, 10.0)
    doc = {
        "name": "long", "Ts": 0.01, "t_final": 1e5, "seed": 1, "parameters": {"kp": 4.0},
        "blocks": {"r": {"type": "Step", "params": {"amplitude": 1.0}},
                   "e": {"type": "Sum", "params": {"signs": "+-"}},
                   "k": {"type": "Gain", "params": {"K": "kp"}},
                   "plant": {"type": "MassSpringDamper"}, "mark": marker},
        "connections": [["r.out", "e.in1"], ["plant.z", "e.in2"], ["e.out", "k.in"],
                        ["k.out", "plant.F"], ["r.out", "mark.in"]],
    }
    path = tmp_path / "long.json"
    path.write_text(json.dumps(doc))
    return path, mark


@needs_linux
def test_runner_run_ctrl_c_to_the_group_gives_status_interrupted(tmp_path):
    out = tmp_path / "long.mcap"
    diagram, mark = long_loop(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "runner.cli", "run", str(diagram), "--allow-user-blocks",
                             "-o", str(out), "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert wait_until(lambda: children_of(proc.pid), timeout=60), "no writer process started"
        writers = children_of(proc.pid)
        wait_for_file(mark, proc)  # 1000 steps taken
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "error" not in stderr
    log = read_log(out)
    assert log.status == "interrupted"
    n = len(log.t)
    assert 1000 <= n < 10_000_001
    assert log.metadata["run_status"]["steps"] == str(n)
    np.testing.assert_allclose(log.t, np.arange(n) * 0.01, rtol=0, atol=1e-9)
    assert read_mcap(out.read_bytes()).statistics["message_count"] == 4 * n
    assert all(wait_until(lambda: process_gone(pid)) for pid in writers)


# --- a failing writer -----------------------------------------------------------------------

def open_log(path, **kwargs) -> McapLog:
    return McapLog(path, channels=CHANNELS, row_width=ROW_WIDTH, diagram_text=DIAGRAM,
                   diagram_name="loop", metadata=METADATA, chunk_steps=100, **kwargs)


@needs_linux
@pytest.mark.parametrize("start_method", METHODS)
@pytest.mark.parametrize("noticed_by", ["append", "close"])
def test_killed_writer_is_a_clear_error_not_a_hang(tmp_path, start_method, noticed_by):
    path = tmp_path / "killed.mcap"
    rows = make_rows(1000)
    log = open_log(path, background=True, start_method=start_method)
    for k in range(300):
        log.append(k, k * TS, rows[k])
    pid = log.writer_pid
    os.kill(pid, signal.SIGKILL)
    assert wait_until(lambda: process_gone(pid))
    expected = re.escape(f"MCAP log writer process {pid} for {path} died (exit code -9); "
                         f"the log was finalized with its ") + r"(\d+) steps"
    t0 = time.monotonic()
    with pytest.raises(LogWriterError, match=expected) as failed:
        if noticed_by == "append":
            for k in range(300, 1000):
                log.append(k, k * TS, rows[k])
        else:
            log.close()
    assert time.monotonic() - t0 < 10
    with pytest.raises(LogWriterError, match=expected):
        log.append(1000, 10.0, rows[0])
    log.close("error", "after the writer died")  # nothing left to do: returns
    # finalized by this process: every step appended, those the writer had put on disk and
    # those it had not, once each, in order
    n = int(re.search(expected, str(failed.value)).group(1))
    assert n >= 300 if noticed_by == "append" else n == 300
    salvaged = read_log(path)
    assert salvaged.status == "error" and "died (exit code -9)" in salvaged.metadata["run_status"]["message"]
    assert salvaged.metadata["run_status"]["steps"] == str(n)
    np.testing.assert_allclose(salvaged.t, np.arange(n) * TS, rtol=0, atol=1e-9)
    assert read_mcap(path.read_bytes()).statistics["message_count"] == n * len(CHANNELS)
    assert not part_files(path)
    assert_reaped(pid)


@pytest.mark.skipif("fork" not in METHODS, reason="the fork child inherits the monkeypatch")
def test_error_in_the_writer_is_reported_with_its_text(tmp_path, monkeypatch):
    def disk_full(self, times, seqs, rows):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(runner.log.mcap_file.McapFile, "write_rows", disk_full)
    path = tmp_path / "full.mcap"
    log = open_log(path, background=True, start_method="fork")
    pid = log.writer_pid
    rows = make_rows(250)
    # the salvage in this process meets the same full disk: nothing is left on it
    with pytest.raises(LogWriterError, match=re.escape(
            f"MCAP log writer process {pid} for {path} failed: OSError: [Errno 28] No space "
            f"left on device (exit code ") + r"(0|-9)" + re.escape(
            "); the log could not be finalized (No space left on device) and was removed")):
        with log:
            for k, row in enumerate(rows):
                log.append(k, k * TS, row)
    assert_reaped(pid)
    assert list(tmp_path.iterdir()) == []


@needs_linux
def test_stopped_writer_times_out(tmp_path, monkeypatch):
    monkeypatch.setattr(runner.log.writer_process, "_WRITER_TIMEOUT", 0.5)
    path = tmp_path / "stopped.mcap"
    log = open_log(path, background=True)
    pid = log.writer_pid
    rows = make_rows(250)
    for k in range(100):
        log.append(k, k * TS, rows[k])
    os.kill(pid, signal.SIGSTOP)
    t0 = time.monotonic()
    with pytest.raises(LogWriterError, match=re.escape(
            f"MCAP log writer process {pid} for {path} did not answer within 0.5 s (exit code -9)")):
        for k in range(100, 250):
            log.append(k, k * TS, rows[k])
        log.close()
    assert time.monotonic() - t0 < 5
    assert_reaped(pid)


# --- nothing left behind --------------------------------------------------------------------

@needs_linux
def test_closed_log_leaves_no_process(tmp_path):
    log = open_log(tmp_path / "a.mcap", background=True)
    for k, row in enumerate(make_rows(450)):
        log.append(k, k * TS, row)
    pid = log.writer_pid
    assert not process_gone(pid)
    log.close()
    assert_reaped(pid)


@needs_linux
def test_log_dropped_without_close_is_finalized_by_its_writer(tmp_path):
    path = tmp_path / "dropped.mcap"
    log = open_log(path, background=True)
    for k, row in enumerate(make_rows(450)):
        log.append(k, k * TS, row)
    pid = log.writer_pid
    del log
    gc.collect()
    assert_reaped(pid)
    assert_orphaned_log(path, at_least=400)  # the 4 full chunks sent; the 50 buffered went with the log


def assert_orphaned_log(path: Path, at_least: int) -> None:
    """``path`` is a whole log its writer finalized alone, with ``at_least`` steps, in order."""
    log = read_log(path)
    assert log.status == "error"
    message = log.metadata["run_status"]["message"]
    assert message.startswith(runner.log.writer_process.ORPHANED), message
    n = len(log.t)
    assert n >= at_least and message.endswith(f"after step {n - 1}")
    assert log.metadata["run_status"]["steps"] == str(n)
    np.testing.assert_allclose(log.t, np.arange(n) * TS, rtol=0, atol=1e-9)
    assert not part_files(path)


@needs_linux
@pytest.mark.parametrize("start_method", METHODS)
def test_killed_simulation_is_finalized_by_the_writer(tmp_path, start_method):
    path = tmp_path / "runs" / "killed.mcap"
    code = textwrap.dedent(f"""
        import os, sys, numpy as np
        from runner.log.writer import ChannelSpec, McapLog
        if __name__ == "__main__":
            log = McapLog({str(path)!r}, channels=[ChannelSpec("/a", [("x", 1, 0)])], row_width=1,
                          diagram_text="{{}}", diagram_name="k", metadata={{}}, chunk_steps=100,
                          background=True, start_method={start_method!r})
            for k in range(1000):
                log.append(k, k * 0.01, np.array([float(k)]))
            log.flush()
            for k in range(1000, 1050):  # buffered here: lost with this process
                log.append(k, k * 0.01, np.array([float(k)]))
            print(log.writer_pid, flush=True)
            os._exit(9)
        """)
    script = tmp_path / "killed.py"
    script.write_text(code)
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                            cwd=ROOT, timeout=60)
    assert result.returncode == 9, result.stderr
    assert wait_until(lambda: process_gone(int(result.stdout)))
    assert_orphaned_log(path, at_least=1000)  # every step flushed to it
