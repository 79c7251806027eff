"""The live view: a run served over the Foxglove WebSocket protocol as it happens.

``testbench run SCENARIO --live [HOST:]PORT`` adds a :class:`LiveServer` beside the MCAP
logger. It *is* the logger (:class:`~testbench.log.mcap_log.McapLogger`) with another sink: the
schemas, channels and message bodies it sends are made by the logger's own code, so they are
the log's by construction (``/<component>``, ``/events``, and ``/clock`` on a real-time run).
Only the destination differs: a :class:`FoxgloveSink` hands each body to a foxglove-sdk
channel in its own ``foxglove.Context``, bound to one WebSocket server (Rust threads; a
client that is slow or goes away costs the run nothing, the SDK drops its oldest messages).

Off the stepping path: :func:`live_observer` wraps the server as
``Throttled(QueuedObserver(LiveServer))``. The run loop pays one clock read per step, and
for the steps that pass the rate limit (``--live-rate``, messages per second per channel,
wall clock) one bus copy and one queue put; formatting and publishing run on a writer thread
that, in a real-time run, waits for the loop's quiet window (testbench/realtime.py). Events
are never thinned. The log is a separate observer and still gets every step.

``testbench emulate --live`` serves the emulated board the same way: :class:`BoardView`
lays the board out as one component ``board`` and its witness lines as ``/events``.

Use::

    addr = parse_address("127.0.0.1:8765")   # InputError (exit 2) for a bad value
    obs = live_observer(addr, rate_hz=100.0)  # binds now: InputError if the port is taken
    print(obs.url)
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .component import FunctionComponent
from .errors import InputError, Problem
from .log.mcap_log import McapLogger
from .observer import Event, RunInfo
from .system import System

DEFAULT_HOST = "127.0.0.1"  # loopback: nothing outside this machine can connect
DEFAULT_PORT = 8765  # Foxglove's default for "Open connection"
DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
DEFAULT_RATE_HZ = 100.0  # per channel: about what a plot redraws; 0 = every step


@dataclass(frozen=True)
class LiveAddress:
    host: str
    port: int  # 0: any free port (the server reports the one it got)


def parse_address(text: str, flag: str = "--live") -> LiveAddress:
    """``PORT``, ``HOST:PORT`` or ``[IPv6]:PORT``; the host defaults to loopback."""
    expected = "[HOST:]PORT with PORT an integer 0..65535 (0: any free port), e.g. 8765 or " \
               "127.0.0.1:8765"
    raw = text.strip()
    host, port = DEFAULT_HOST, raw
    if raw.startswith("["):  # [::1]:8765
        end = raw.find("]")
        if end < 0 or raw[end + 1:end + 2] != ":":
            raise InputError(Problem(flag, "", expected, repr(text)))
        host, port = raw[1:end], raw[end + 2:]
    elif ":" in raw:
        host, _, port = raw.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(Problem(flag, "", expected, repr(text)))
    return LiveAddress(host, int(port))


def check_rate(rate_hz: float, flag: str = "--live-rate") -> float:
    if not (math.isfinite(rate_hz) and rate_hz >= 0):
        raise InputError(Problem(flag, "", "messages per second per channel, a number >= 0 "
                                 "(0: every step)", repr(rate_hz)))
    return float(rate_hz)


def start_server(addr: LiveAddress, name: str = "testbench"):
    """A foxglove-sdk WebSocket server on its own Context: ``(context, server)``. A port in
    use or a host that does not resolve is bad input (exit 2), raised before any run starts."""
    import foxglove

    context = foxglove.Context()
    try:
        server = foxglove.start_server(name=name, host=addr.host, port=addr.port,
                                       context=context)
    except RuntimeError as e:  # the SDK reports every bind failure as a RuntimeError
        why = str(e).removeprefix("FoxgloveError: ")
        raise InputError(Problem("--live", "", "a free port on an address of this machine",
                                 f"{addr.host}:{addr.port} ({why})")) from None
    return context, server


def url(host: str, port: int) -> str:
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"


# -------------------------------------------------------------------------------- sink
class FoxgloveSink:
    """The part of :class:`~testbench.log.mcap_writer.McapWriter`'s interface the logger uses,
    over foxglove-sdk channels of one Context. Schema text is ``json.dumps(schema)``, as in
    the file; metadata and attachments have no place in the WebSocket protocol and are
    dropped."""

    def __init__(self, context):
        self._context = context
        self._schemas: list[Any] = []
        self._log: list[Any] = [None]  # channel id -> the channel's log(bytes, log_time)
        self._channels: list[Any] = []

    def add_schema(self, name: str, schema: dict[str, Any]) -> int:
        import foxglove

        self._schemas.append(foxglove.Schema(name=name, encoding="jsonschema",
                                             data=json.dumps(schema).encode()))
        return len(self._schemas)

    def add_channel(self, topic: str, schema_id: int) -> int:
        import foxglove

        ch = foxglove.Channel(topic, schema=self._schemas[schema_id - 1],
                              message_encoding="json", context=self._context)
        self._channels.append(ch)
        self._log.append(ch.base.log)  # the Rust call itself: no Python wrapper per message
        return len(self._log) - 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        pass

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        pass

    def add_messages(self, t_ns: int, seq: int, channels, bodies) -> None:
        log = self._log
        for cid, body in zip(channels, bodies):
            log[cid](body, t_ns)

    def flush_chunk(self) -> None:
        pass

    def finish(self) -> None:
        for ch in self._channels:
            ch.close()  # unadvertised to the clients
        self._channels.clear()

    def close(self) -> None:
        self.finish()


# ------------------------------------------------------------------------------ server
class LiveServer(McapLogger):
    """The MCAP logger writing to a Foxglove WebSocket server instead of a file. The server
    is bound at construction (so a taken port fails before the run) and stopped in
    ``on_stop``, after the ``run_end`` event went out."""

    def __init__(self, addr: LiveAddress, name: str = "testbench"):
        self._context, self.server = start_server(addr, name)
        self.url = url(addr.host, self.server.port)
        super().__init__(Path(self.url))

    def _make_writer(self) -> FoxgloveSink:
        return FoxgloveSink(self._context)

    def on_stop(self, summary: dict[str, Any]) -> None:
        try:
            super().on_stop(summary)
        finally:
            try:
                self.server.stop()
            except Exception as exc:  # never raise from on_stop
                print(f"testbench: live view {self.url}: could not stop: {exc}",
                      file=sys.stderr)


class Throttled:
    """Forwards ``on_step`` at most ``rate_hz`` times per wall-clock second (0: every step);
    ``on_start``, ``on_event`` and ``on_stop`` always. Costs the loop one clock read a step."""

    def __init__(self, inner, rate_hz: float):
        self.inner = inner
        self._period = int(1e9 / rate_hz) if rate_hz > 0 else 0
        self._next = 0

    def on_start(self, system: System, info: RunInfo, bus: np.ndarray) -> None:
        self.inner.on_start(system, info, bus)

    def due(self) -> bool:
        """Whether a step now passes the rate limit (and, if so, counts as sent)."""
        if not self._period:
            return True
        now = time.monotonic_ns()
        if now < self._next:
            return False
        # on a steady grid, unless far behind: then from now (no burst to catch up)
        nxt = self._next + self._period
        self._next = nxt if nxt > now else now + self._period
        return True

    def on_step(self, k: int, t_ns: int, bus: np.ndarray) -> None:
        if self.due():
            self.inner.on_step(k, t_ns, bus)

    def on_event(self, event: Event) -> None:
        self.inner.on_event(event)

    def on_stop(self, summary: dict[str, Any]) -> None:
        self.inner.on_stop(summary)


def live_observer(addr: LiveAddress, rate_hz: float = DEFAULT_RATE_HZ,
                  name: str = "testbench") -> Throttled:
    """The observer ``testbench run --live`` adds: ``Throttled(QueuedObserver(LiveServer))``.
    Binds the server now (InputError if it cannot)."""
    from .realtime import QueuedObserver

    rate_hz = check_rate(rate_hz)
    server = LiveServer(addr, name)
    obs = Throttled(QueuedObserver(server), rate_hz)
    obs.url = server.url  # the bound address (port 0: the one the server got)
    return obs


# ------------------------------------------------------------------------------- board
class BoardView:
    """``testbench emulate --live``: an emulated board's world as one component ``board``
    with the ``inputs`` and ``outputs`` its emulator names (the leg board's: hil/emulator.py,
    ``LIVE_INPUTS``, ``LIVE_OUTPUTS``) on ``/board``, and each witness line the emulator
    prints as an ``/events`` message (kind = its ``event``).
    In the serve loop ``if view.due(): view.sample(t_ns, values)`` costs one clock read, and
    a bus write and a queue put when the rate limit lets it through."""

    def __init__(self, addr: LiveAddress, rate_hz: float = DEFAULT_RATE_HZ,
                 inputs: tuple[str, ...] = (), outputs: tuple[str, ...] = ()):
        self.INPUTS, self.OUTPUTS = tuple(inputs), tuple(outputs)
        # the board laid out on a System for the logger's channel; never stepped (the
        # emulator's own loop writes the bus in sample())
        board = FunctionComponent("board", self.INPUTS, self.OUTPUTS, fn=None)
        self.system = System([board], externals=[f"board.{n}" for n in self.INPUTS])
        self._obs = live_observer(addr, rate_hz, name="testbench emulate")
        self.url = self._obs.url
        self._bus = self.system.new_bus()
        s = self.system.slot
        self._at = [s[f"board.{n}"] for n in (*self.INPUTS, *self.OUTPUTS)]
        self._k = -1
        self._t_ns = 0

    def start(self, scenario_path: str) -> None:
        self._obs.on_start(self.system, RunInfo(scenario_path, 0, 0), self._bus)

    def due(self) -> bool:
        """Whether a sample now passes the rate limit: call :meth:`sample` only then."""
        return self._obs.due()

    def sample(self, t_ns: int, values: tuple[float, ...]) -> None:
        """Values in the order inputs + outputs, at world time ``t_ns``."""
        self._t_ns = t_ns
        self._k += 1
        bus = self._bus
        for i, v in zip(self._at, values):
            bus[i] = v
        self._obs.inner.on_step(self._k, t_ns, bus)

    def event(self, kind: str, data: dict[str, Any]) -> None:
        t = data.get("t")  # the emulator's lines carry world time in s where they have one
        t_ns = round(t * 1e9) if isinstance(t, (int, float)) else self._t_ns
        self._obs.on_event(Event(t_ns, kind, "emulator", "", dict(data)))

    def stop(self, summary: dict[str, Any]) -> None:
        self._obs.on_stop(summary)
