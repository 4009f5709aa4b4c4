"""`runner run` under faults: signals, a killed process, a dead writer, a full disk, shared and odd
output paths, a run far longer than memory. The log at ``-o`` is always whole (summary and
indexes) or not there; nothing is left behind but it."""

from __future__ import annotations

import contextlib
import os
import re
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import runner
from runner.log.writer_process import ORPHANED
from tests.e2e.test_cli import ROOT, assert_valid_mcap, cli, small_loop
from tests.log.test_log_background import children_of, needs_linux, process_gone
from tests.waiting import part_files, step_marker, wait_for_file, wait_for_messages, wait_until

pytestmark = needs_linux


def start_run(tmp_path, *extra, t_final=1e5, t_mark=10.0, **popen):
    """A `runner run` of 10^7 steps (the signal always lands inside it), and the file its step
    marker creates at ``t_mark`` (step 1000 for 10 s)."""
    marker, mark = step_marker(tmp_path, t_mark)
    diagram = small_loop(tmp_path, t_final=t_final, extra_blocks={"mark": marker}, extra_conn=[["r.out", "mark.in"]])
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "runner.cli", "run", str(diagram), "--allow-user-blocks",
                             "-o", str(out), "--quiet", *extra], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)
    return proc, out, mark


def finish(proc) -> str:
    try:
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return stderr


def assert_whole_log(out: Path, status: str, at_least: int, why="") -> runner.RunLog:
    """``out`` is a finalized log with ``status``, ``at_least`` steps in order, nothing beside it."""
    log = runner.read_log(out)
    assert log.status == status
    n = len(log.t)
    assert n >= at_least, why
    assert log.metadata["run_status"]["steps"] == str(n)
    np.testing.assert_allclose(log.t, np.arange(n) * 0.01, rtol=0, atol=1e-9)
    assert assert_valid_mcap(out) == 4 * n  # r, e, k, plant (the marker has no outputs)
    assert not part_files(out)
    return log


@pytest.mark.slow
@pytest.mark.parametrize("to_group", [False, True], ids=["process", "group"])
@pytest.mark.parametrize("signum, code, reason", [(signal.SIGTERM, 143, "terminated (SIGTERM)"),
                                                  (signal.SIGHUP, 129, "hung up (SIGHUP)")], ids=["TERM", "HUP"])
def test_a_stop_signal_finalizes_the_log(tmp_path, to_group, signum, code, reason):
    """SIGTERM (kill, timeout, a cancelled CI job) or SIGHUP (the terminal closed), to the
    run or to its whole process group (the writer process ignores both and finishes the file)."""
    proc, out, mark = start_run(tmp_path, start_new_session=True)
    wait_for_file(mark, proc)
    if to_group:
        assert wait_until(lambda: children_of(proc.pid))
        os.killpg(proc.pid, signum)
    else:
        proc.send_signal(signum)
    stderr = finish(proc)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    assert [line for line in stderr.splitlines() if line] == [f"log: {out} (finalized up to the stop)", reason]
    log = assert_whole_log(out, "interrupted", 1000, f"mark {mark.read_text()} {stderr}")
    assert log.metadata["run_status"]["message"] == reason


@pytest.mark.slow
def test_sigkill_of_the_run_is_finalized_by_its_writer(tmp_path):
    """The simulation's process killed outright (or crashing in an FMU's native code): the
    writer process finalizes the log with every step it was given."""
    proc, out, mark = start_run(tmp_path)
    wait_for_file(mark, proc)
    assert wait_until(lambda: children_of(proc.pid))
    writers = children_of(proc.pid)
    wait_for_messages(out, 5 * 1000, proc)  # a chunk on disk: the writer has been handed steps
    proc.kill()
    finish(proc)
    assert wait_until(lambda: all(process_gone(pid) for pid in writers))
    log = assert_whole_log(out, "error", 1000)
    message = log.metadata["run_status"]["message"]
    assert message == f"{ORPHANED} after step {len(log.t) - 1}"


@pytest.mark.slow
def test_a_dead_writer_gives_exit_1_and_the_log_up_to_the_last_step(tmp_path):
    proc, out, mark = start_run(tmp_path)
    wait_for_file(mark, proc)
    assert wait_until(lambda: children_of(proc.pid))
    (writer,) = children_of(proc.pid)
    os.kill(writer, signal.SIGKILL)
    stderr = finish(proc)
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    (line,) = stderr.strip().splitlines()
    match = re.fullmatch(re.escape(f"error: MCAP log writer process {writer} for {out} died (exit code -9); "
                                   "the log was finalized with its ") + r"(\d+) steps", line)
    assert match, line
    log = assert_whole_log(out, "error", 1000)
    assert len(log.t) == int(match.group(1))
    # every step the run took before it noticed is there, the last ones from its own memory
    assert "died (exit code -9)" in log.metadata["run_status"]["message"]


def _limit_file_size(limit: int):
    def limit_it():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG), not the process
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return limit_it


@pytest.mark.parametrize("t_final, where", [(2.0, "in process"), (300.0, "writer process")])
def test_no_room_for_the_log_is_a_clear_error_and_leaves_nothing(tmp_path, t_final, where):
    """A disk that fills up (here: a file size limit, which fails writes as a full disk does):
    exit 1, one line, the partial log removed."""
    diagram = small_loop(tmp_path, t_final=t_final)
    out = tmp_path / "logs" / "full.mcap"
    proc = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(diagram), "-o", str(out), "--quiet"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120,
                          preexec_fn=_limit_file_size(8192))
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "File too large" in line and "removed" in line, line
    assert list(out.parent.iterdir()) == []


@pytest.mark.slow
def test_runs_writing_the_same_output_at_once_each_leave_a_whole_file(tmp_path):
    diagram = small_loop(tmp_path, t_final=200.0)
    out = tmp_path / "same.mcap"
    procs = [subprocess.Popen([sys.executable, "-m", "runner.cli", "run", str(diagram), "-o", str(out), "--quiet",
                               "--set", f"kp={kp}"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
             for kp in (1.0, 2.0, 3.0, 4.0)]
    for proc in procs:
        stderr = finish(proc)
        assert proc.returncode == 0, stderr
    log = runner.read_log(out)  # the last run to finish wins, whole
    assert log.status == "ok" and len(log.t) == 20001
    assert assert_valid_mcap(out) == 4 * 20001
    assert log.metadata["run"]["overrides"] in {f"kp={kp}" for kp in (1.0, 2.0, 3.0, 4.0)}
    assert sorted(tmp_path.iterdir()) == [diagram, out]


def test_output_that_is_not_a_file_is_refused_and_left_alone(tmp_path):
    diagram = small_loop(tmp_path)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cases = [
        ("", "error: output path is empty"),
        (fifo, f"error: output '{fifo}' is not a regular file (a device, FIFO or socket); give a file path"),
        ("/dev/null", "error: output '/dev/null' is not a regular file (a device, FIFO or socket); give a file path"),
        (tmp_path, f"error: output '{tmp_path}' is a directory"),
        (a_file / "x.mcap", f"error: output '{a_file / 'x.mcap'}': '{a_file}' is not a folder"),
        ("/proc/x/y.mcap", "error: cannot write the log '/proc/x/y.mcap': No such file or directory"),
        ("new/", "error: output 'new/' names a folder; give a file path"),
        ("n" * 300 + ".mcap", f"error: output '{'n' * 300}.mcap': File name too long"),
    ]
    for target, message in cases:
        res = cli("run", diagram, "-o", target, cwd=tmp_path)
        assert (res.returncode, res.stderr.strip()) == (2, message), target
    assert fifo.is_fifo() and a_file.read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "fifo", "loop.json"]


@pytest.mark.parametrize("command", ["plot", "draw"])
def test_pictures_to_odd_outputs_are_refused(tmp_path, command):
    """The other commands that write a file (-o) keep the same rule, with one line each."""
    diagram = small_loop(tmp_path, t_final=1.0)
    source = diagram
    if command == "plot":
        source = tmp_path / "l.mcap"
        assert cli("run", diagram, "-o", source, "--quiet").returncode == 0
    cases = [
        ("/dev/null", "error: output '/dev/null' is not a regular file (a device, FIFO or socket); give a file path"),
        ("/proc/x/y.png", "error: '/proc/x': No such file or directory"),
        ("pics/", "error: output 'pics/' names a folder; give a file path"),
    ]
    for target, message in cases:
        res = cli(command, source, "-o", target, cwd=tmp_path)
        assert (res.returncode, res.stderr.strip()) == (2, message), target


@contextlib.contextmanager
def tmpfs(folder: Path, options: str):
    """A tmpfs mounted at ``folder`` (a real small or read-only file system); skips where
    this user cannot mount."""
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def test_a_full_file_system_is_a_clear_error_and_leaves_nothing(tmp_path):
    diagram = small_loop(tmp_path, t_final=300.0)
    with tmpfs(tmp_path / "small", "size=256k") as small:
        res = cli("run", diagram, "-o", small / "full.mcap", "--quiet")
        left = list(small.iterdir())
    assert res.returncode == 1, res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert "No space left on device" in line and "removed" in line, line
    assert left == []


def test_output_on_a_read_only_file_system_is_refused(tmp_path):
    diagram = small_loop(tmp_path)
    with tmpfs(tmp_path / "ro", "ro,size=64k") as ro:
        res = cli("run", diagram, "-o", ro / "x.mcap")
    assert res.returncode == 2
    assert res.stderr.strip() == f"error: cannot write the log '{ro / 'x.mcap'}': Read-only file system"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_output_in_a_read_only_folder_is_refused(tmp_path):
    diagram = small_loop(tmp_path)
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        res = cli("run", diagram, "-o", folder / "x.mcap")
    finally:
        folder.chmod(0o755)
    assert res.returncode == 2
    assert res.stderr.strip() == f"error: cannot write the log '{folder / 'x.mcap'}': Permission denied"


@pytest.mark.slow
@pytest.mark.parametrize("log", [True, False], ids=["logged", "no-log"])
def test_memory_does_not_grow_with_t_final(tmp_path, log):
    """10^9 steps asked (the limit): the run steps at once in the memory of a short one (it
    used to allocate the whole response record first, 24 GB here), and Ctrl-C still ends it
    cleanly."""
    proc, out, mark = start_run(tmp_path, *([] if log else ["--no-log"]), t_final=1e7)
    wait_for_file(mark, proc)
    peak_kb = int(re.search(r"VmHWM:\s+(\d+) kB", Path(f"/proc/{proc.pid}/status").read_text()).group(1))
    proc.send_signal(signal.SIGINT)
    stderr = finish(proc)
    assert proc.returncode == 130, stderr
    assert peak_kb < 400_000, f"{peak_kb} kB resident at step 1000"
    if log:
        assert_whole_log(out, "interrupted", 1000)


CRASHER = '''
import ctypes

from blocks.base import FunctionBlock, Param


class Crash(FunctionBlock):
    """Test block: dereferences a null pointer at ``t_crash``, as a broken FMU's native code does."""

    parameters = {"t_crash": Param(1.0, "s", "time of the crash")}

    def setup(self):
        self.declare_input("in")

    def output(self, t, u):
        if t >= self.p["t_crash"]:
            ctypes.string_at(0)
        return ()
'''


@pytest.mark.slow
@pytest.mark.parametrize("t_crash", [0.05, 30.0])
def test_a_segfault_in_the_run_leaves_a_log_its_writer_finalized(tmp_path, t_crash):
    """Native code crashing the simulation's process, early (the first buffer not yet full)
    or later: the log holds every step handed to the writer, finalized."""
    (tmp_path / "crasher.py").write_text(CRASHER)
    diagram = small_loop(tmp_path, t_final=100.0, extra_blocks={"crash": {"type": "crasher:Crash",
                                                                          "params": {"t_crash": t_crash}}},
                         extra_conn=[["r.out", "crash.in"]])
    out = tmp_path / "crash.mcap"
    res = subprocess.run([sys.executable, "-m", "runner.cli", "run", str(diagram),
                          "--allow-user-blocks", "-o", str(out), "--quiet"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == -signal.SIGSEGV, res.stderr
    assert wait_until(out.exists)
    log = runner.read_log(out)
    assert log.status == "error"
    assert log.metadata["run_status"]["message"] == f"{ORPHANED} after step {len(log.t) - 1}"
    np.testing.assert_allclose(log.t, np.arange(len(log.t)) * 0.01, rtol=0, atol=1e-9)
    assert len(log.t) <= round(t_crash / 0.01)
    assert not part_files(out)
