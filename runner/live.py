"""A run served live to the Foxglove app: ``runner run --live [--realtime X]``.

:class:`LiveServer` is a tap of :func:`runner.simulation.simulate` (it sees every logged
port, chunk by chunk, as the run goes) and a Foxglove WebSocket server (the
``foxglove-sdk`` package, protocol ``foxglove.websocket.v1``). It advertises one channel
per block, the MCAP log's channels with the same JSON schema, and sends each step as the
same JSON message the log holds, stamped with the same log time (simulation time in ns),
so a live view and the log opened later show the same numbers.

The run waits for the first subscription before its first message, so nothing is sent
before anyone watches; at ``realtime`` X each step leaves no earlier than X times real
time after the first (the run computes ahead by at most a chunk of steps). After the last
step the server stays up until every client has unsubscribed (Ctrl-C ends it too), so
the app keeps the whole run. A slow client loses the oldest messages first (the SDK's
backlog), never the newest.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from runner.diagram.load import Diagram
from runner.log.encoding import START_NS, ChannelSpec, channel_schema, json_number, message_template

WAIT_POLL = 0.2  # s between two looks for a subscriber, so Ctrl-C is seen while waiting


class LiveServer:
    """Serve ``diagram``'s run on ``ws://host:port``, paced at ``realtime`` x real time if given."""

    def __init__(self, diagram: Diagram, *, host: str = "127.0.0.1", port: int = 8765,
                 realtime: float | None = None):
        import foxglove

        self.ports = list(diagram.log)
        self.realtime = realtime
        self._subscribed = threading.Event()
        self._subscriptions: set[tuple[int, int]] = set()
        self._lock = threading.Lock()
        self._start: float | None = None
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=diagram.name, host=host, port=port, context=self.context,
                                            server_listener=self)
        self.url = f"ws://{host}:{self.server.port}"
        widths = {p: diagram.blocks[p[0]].out_width[p[1]] for p in self.ports}
        self._channels = []
        col = 0
        by_block: dict[str, list[tuple[str, int, int]]] = {}
        for block_id, port in self.ports:
            by_block.setdefault(block_id, []).append((port, widths[block_id, port], col))
            col += widths[block_id, port]
        for block_id, fields in by_block.items():
            spec = ChannelSpec(f"/{block_id}", fields)
            template, columns = message_template(spec, "%s")
            channel = foxglove.Channel(spec.topic, schema=channel_schema(spec), message_encoding="json",
                                       context=self.context)
            self._channels.append((channel, template, np.array(columns)))

    # -- foxglove.ServerListener ------------------------------------------------------
    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self._subscriptions.add((client.id, channel.id))
        self._subscribed.set()

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            self._subscriptions.discard((client.id, channel.id))

    # -- simulation tap ----------------------------------------------------------------
    def feed(self, t: np.ndarray, values: np.ndarray) -> None:
        """Send steps at times ``t`` with rows ``values[:, 0, :]`` (the logged ports' columns)."""
        if self._start is None:
            while not self._subscribed.wait(WAIT_POLL):
                pass
            self._start = time.monotonic() - (t[0] / self.realtime if self.realtime else 0.0)
        for tk, row in zip(t, values[:, 0, :]):
            if self.realtime:
                ahead = self._start + tk / self.realtime - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)  # the pace asked for, not a wait for a condition
            log_time = START_NS + round(float(tk) * 1e9)
            for channel, template, columns in self._channels:
                text = template % tuple(json_number(float(x)).decode() for x in row[columns])
                channel.log(text.encode(), log_time=log_time)

    def close(self) -> None:
        """Once every client has unsubscribed (or at Ctrl-C), stop the server."""
        try:
            while self._start is not None:
                with self._lock:
                    if not self._subscriptions:
                        break
                time.sleep(WAIT_POLL)
        finally:
            self.server.stop()
