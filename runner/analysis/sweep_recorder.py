"""What a batch run of a sweep records: response signals every step, band points, traces, non-finite rows.

:class:`_Recorder` is the step loop's sink (or drives the numba backend) for
one batch of :mod:`runner.analysis.sweep_chunk`; its big arrays live in
per-process scratch buffers reused from batch to batch.
"""

from __future__ import annotations

import math

import numpy as np

from runner.diagram.load import Port

_SCRATCH: dict[str, np.ndarray] = {}


def _scratch(name: str, shape: tuple[int, ...]) -> np.ndarray:
    """An uninitialized array of ``shape`` reusing this process's buffer ``name``.

    Fresh memory costs a page fault per 4 kB on first touch, which on a
    virtual machine is as slow as the simulation itself at this size; the
    groups and chunks a process runs one after another reuse one buffer.
    """
    size = math.prod(shape)
    buf = _SCRATCH.get(name)
    if buf is None or buf.size < size:
        buf = _SCRATCH[name] = np.empty(size)
    return buf[:size].reshape(shape)


class _Recorder:
    """The step loop's sink: response signals every step, band points, traces, non-finite rows.

    The response signals end up as ``resp[row, column, step]``, so each row's
    metrics read contiguous arrays; they are collected ``_BLOCK`` steps at a
    time and transposed a block at a time (a cache-sized transpose, unlike one
    strided gather per row). The band points go straight into the chunk's
    array ``bands[:, band_rows]``. The compiled step hands over its rows a
    chunk at a time (:meth:`rows`). Call :meth:`finish` after the loop.
    """

    _BLOCK = 64

    def __init__(self, plan, response_ports: list[Port], band_ports: list[Port], stride: int,
                 trace_rows: list[int], bands: np.ndarray, band_rows: list[int]):
        n = plan.n_steps + 1
        batch = plan.batch
        self.resp_cols = plan.columns(response_ports)
        self.band_cols = plan.columns(band_ports)
        self.stride = stride
        self.resp = _scratch("resp", (batch, len(self.resp_cols), n))
        self._block = _scratch("block", (min(self._BLOCK, n), batch, len(self.resp_cols)))
        self._k0 = 0
        self.steps = 0
        self.bands = bands
        self.band_rows = np.asarray(band_rows)
        self.trace_rows = trace_rows
        self.trace = np.full((n, len(trace_rows), len(self.band_cols)), np.nan) if trace_rows else None
        self.bad_step = np.full(batch, -1)
        self.bad_col = np.zeros(batch, dtype=int)

    def __call__(self, k: int, t: float, S: np.ndarray) -> None:
        j = k - self._k0
        self._block[j] = S[:, self.resp_cols]
        self.steps = k + 1
        if j == len(self._block) - 1:
            self._flush()
        if k % self.stride == 0:
            self.bands[k // self.stride, self.band_rows] = S[:, self.band_cols]
        if self.trace is not None:
            self.trace[k] = S[self.trace_rows][:, self.band_cols]
        if not np.isfinite(S.sum()):
            finite = np.isfinite(S)
            new = ~finite.all(axis=1) & (self.bad_step < 0)
            self.bad_step[new] = k
            self.bad_col[new] = np.argmin(finite[new], axis=1)

    def rows(self, k0: int, R: np.ndarray) -> None:
        """Steps ``k0 .. k0 + len(R) - 1`` of a batch-1 run at once (``R[i]`` the signal row of one step)."""
        self.finish()
        k1 = k0 + len(R)
        self.resp[0, :, k0:k1] = R[:, self.resp_cols].T
        self.steps = self._k0 = k1
        ks = np.arange(k0, k1)
        hit = ks % self.stride == 0
        self.bands[ks[hit] // self.stride, self.band_rows[0]] = R[hit][:, self.band_cols]
        if self.trace is not None:
            self.trace[k0:k1, 0] = R[:, self.band_cols]
        finite = np.isfinite(R)
        bad = ~finite.all(axis=1)
        if bad.any() and self.bad_step[0] < 0:
            j = int(np.argmax(bad))
            self.bad_step[0] = k0 + j
            self.bad_col[0] = np.argmin(finite[j])

    def every_step_columns(self) -> np.ndarray:
        """The columns :meth:`run_numba` needs at every step: the responses', and the bands' for a trace."""
        return self.resp_cols if self.trace is None else np.concatenate([self.resp_cols, self.band_cols])

    def run_numba(self, step) -> None:
        """Run every step of a batch on the numba backend, recording as the loop would.

        ``step`` is from :func:`runner.analysis.sweep_chunk._numba_batch`. The
        response columns go straight into ``resp``, the band points into the
        chunk's band array; traced rows get every step of the band columns
        (recorded for every row then, so only for the few batches a trace asks for).
        """
        from runner.engine.numba_step import BATCH_CHUNK_STEPS

        n = self.resp.shape[2]
        nr = len(self.resp_cols)
        R = self.resp if self.trace is None else np.empty((self.resp.shape[0], len(step.every), n))
        rows = self.band_rows
        contiguous = len(rows) and np.array_equal(rows, np.arange(rows[0], rows[0] + len(rows)))
        Q = self.bands[:, rows[0]:rows[0] + len(rows)] if contiguous else self.bands[:, rows]
        for k0 in range(0, n, BATCH_CHUNK_STEPS):
            step.run_batch(k0, min(k0 + BATCH_CHUNK_STEPS, n), R, 0, Q)
        if not contiguous:
            self.bands[:, rows] = Q
        if self.trace is not None:
            self.resp[:] = R[:, :nr]
            self.trace[:] = R[self.trace_rows, nr:].transpose(2, 0, 1)
        self.steps = self._k0 = n
        self.bad_step[:] = step.BAD
        width = step.plan.S.shape[1]
        for r in np.flatnonzero(step.BAD >= 0):
            self.bad_col[r] = np.argmin(np.isfinite(step.ST[r, :width]))

    def _flush(self) -> None:
        k1 = self.steps
        self.resp[:, :, self._k0:k1] = self._block[:k1 - self._k0].transpose(1, 2, 0)
        self._k0 = k1

    def finish(self) -> None:
        """Move the last partial block of response signals into ``resp``."""
        if self.steps > self._k0:
            self._flush()
