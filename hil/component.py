"""The HIL plant: the drive/encoder board on a serial port, as a Component.

Lifecycle (the Component protocol, testbench/component.py)::

    start   open the port (serial.serial_for_url: a device, a pty, loop://, spy://...),
            CONFIGURE the board (watchdog, counts per revolution)
            and wait for its CONFIG_ACK, then send one disabled zero-torque COMMAND and
            return its READING: the measured pose at t0
    step k  limit the command (finite, torque limit, slew limit), send COMMAND seq=k+1 with
            enable, wait for the READING that answers it, return it in SI units
    safe_stop  COMMAND(0 N·m, disabled), best effort, never raises; idempotent
    close   close the port

The exchange runs on the stepping thread: write the command, then select + read on the port
until the reading that answers it is decoded (or the watchdog time has passed). Only one
command is ever in flight, so there is nothing for a reader thread to collect between steps,
and without one the answer costs one wake-up instead of two plus a GIL handoff (from the
reading's bytes arriving to ``step`` running again, a reader thread and a Condition took
84-97 µs at p50 here; bench/hil_realtime.py measures the round trip). Frames that do not
answer the current command are dropped.

The reading answering command k measures the leg when the command arrived (t_k plus the
link latency; the emulator answers with its last completed tick, up to one tick earlier: the
``reading_age`` of hil/bound.py), so the controller at step k+1 sees the pose at t_k: one
step of latency against the simulated plant, which returns the state at t_{k+1}.

This module is the only place where a serial error becomes a LinkError (exit 4): a dropped
port, EOF, or no answer within the host watchdog time. An amplifier fault bit, a non-finite
command and an implausible encoder jump are ComponentErrors (exit 3).

Inputs ``d1``, ``d2`` (disturbance torques) are accepted so a scenario wires the same way on
hardware; the device cannot apply them (a person or a rig does; the emulator applies the
scenario's schedule itself) and ignores them.
"""

from __future__ import annotations

import math
import os
import select
import time

import numpy as np
import serial

from testbench.errors import ComponentError, InputError, LinkError, Problem

from . import protocol as p
from .config import HilConfig

OUTPUTS = ("theta1", "theta2", "current", "status", "faults")
# The wait for a reading wakes at least this often. A pty's (and a USB serial port's) bytes
# reach the port through a kernel worker, an ordinary task: queued behind a busy task on a CPU
# (another session's job; autogroups make its nice 19 count for nothing) it waits for that
# CPU's next reschedule, up to a 4 ms tick here (HZ=250), and the round trip with it. Each
# wake-up of this thread is such a reschedule of its CPU, for 1-2 more wake-ups a step.
WAIT_SLICE_S = 100e-6


def link_budget_s(cfg: HilConfig) -> float:
    """Seconds one step's exchange takes on the line (8N1: 10 bits a byte): binary, one
    COMMAND and one READING; odrive, the worst-case ASCII lines (hil/odrive.py)."""
    if cfg.protocol == "odrive":
        from .odrive import exchange_bytes

        nbytes = exchange_bytes(cfg)
    else:
        nbytes = p.wire_size(p.Command) + p.wire_size(p.Reading)
    return nbytes * 10 / cfg.baud


def check_link_budget(cfg: HilConfig, dt_s: float, source: str) -> None:
    """InputError (exit 2), naming the HIL file's ``link.baud``, if one exchange does not
    fit in the control period (``run.step`` of the scenario ``source``)."""
    need = link_budget_s(cfg)
    if need > dt_s:
        raise InputError(Problem(
            cfg.path, "link.baud",
            f"a line fast enough for {source}'s run.step of {dt_s * 1e3:g} ms "
            f"({1 / dt_s:g} Hz): one step's exchange ({cfg.protocol} protocol) takes "
            f"{need * 1e3:.3f} ms at this baud rate, so at most {math.floor(1 / need)} Hz is "
            f"possible; raise link.baud to at least {math.ceil(cfg.baud * need / dt_s)} or "
            f"lengthen run.step", f"{cfg.baud}"))


class HilPlant:
    """The board behind ``url`` (a pyserial URL), configured by ``cfg``. SI on the bus:
    theta1, theta2 in rad, current in A, status and faults as the protocol's bit fields."""

    def __init__(self, name: str, url: str, cfg: HilConfig,
                 inputs: tuple[str, ...] = ("tau_knee", "d1", "d2")):
        self.name = name
        self.url = url
        self.cfg = cfg
        self.inputs = tuple(inputs)
        self.outputs = OUTPUTS
        self.guid = ""
        self._ser: serial.SerialBase | None = None
        self._fd: int | None = None  # the posix port's descriptor: the fast path
        self._frames = p.FrameReader()
        self._link_error: BaseException | None = None
        self._seq = 0
        self._last_tau = 0.0
        self._last_theta: tuple[float, float] | None = None
        self._t_theta_ns = 0  # when the command _last_theta answers was sent (monotonic)
        self._t_sent_ns = 0  # when the command the newest reading answers was sent
        self._last_sample_us: int | None = None  # the board's timestamp of _last_theta
        self._y = np.zeros(len(OUTPUTS))
        self.host_watchdog_s = cfg.host_watchdog_s  # the host profile's, once the clock chose
        self.stopped = False
        self.stop_acknowledged = False  # the board answered the zero-torque disable frame
        self.bad_frames = 0
        self._dt_s = 1e-3
        self.resends = 0
        self._rtt = np.zeros(1 << 18, dtype=np.int64)  # round trips, ns (a ring)
        self._n_rtt = 0

    # ------------------------------------------------------------------ the exchange
    def _read_some(self, deadline_ns: int) -> bytes:
        """What arrived on the port by ``deadline_ns``, or within WAIT_SLICE_S (b"" if
        nothing did; callers loop to their deadline)."""
        try:
            if self._fd is not None:  # a posix port: one select, one read, nothing else
                left = min((deadline_ns - time.monotonic_ns()) * 1e-9, WAIT_SLICE_S)
                if not select.select((self._fd,), (), (), max(left, 0.0))[0]:
                    return b""
                try:
                    data = os.read(self._fd, 4096)
                except BlockingIOError:
                    return b""
                if not data:
                    raise OSError("end of file: the device went away")
                return data
            n = self._ser.in_waiting  # loop://, spy://, socket://...
            if n or deadline_ns > time.monotonic_ns():
                return self._ser.read(n or 1)
            return b""
        except (serial.SerialException, OSError, TypeError, AttributeError, ValueError) as e:
            # TypeError/AttributeError/ValueError: pyserial or os after a concurrent close
            self._link_error = e
            raise LinkError(self.name, f"{self.url}: link dropped: {e}") from None

    def _send(self, frame: bytes) -> None:
        try:
            if self._fd is not None:
                if os.write(self._fd, frame) == len(frame):
                    return
                raise OSError("short write: the output buffer is full")
            self._ser.write(frame)
        except (serial.SerialException, OSError) as e:
            self._link_error = self._link_error or e
            raise LinkError(self.name, f"{self.url}: write failed: {e}") from None

    def _await(self, kind: type, seq: int, deadline_ns: int):
        """The ``kind`` message with ``seq``, or None at ``deadline_ns``. Frames answering
        earlier commands (a resend answered twice, a late reading) are dropped."""
        frames = self._frames
        while True:
            data = self._read_some(deadline_ns)
            if data:
                for m in frames.feed(data):
                    if type(m) is kind and m.seq == seq:
                        self.bad_frames = frames.bad_frames
                        return m
                self.bad_frames = frames.bad_frames
            if time.monotonic_ns() >= deadline_ns:  # also for a line that never goes quiet
                return None

    def _exchange(self, torque: float, enable: bool, timeout: float,
                  timed: bool = False) -> p.Reading:
        """Send one command and wait for its reading. A frame lost to line noise is sent
        again (same seq, so the board just answers twice) after a third of the watchdog
        time; no reading after three tries is a lost link. ``timed``: a step's exchange,
        its round trip goes into :meth:`realtime_stats`."""
        self._seq = (self._seq + 1) % p.SEQ_MOD
        seq = self._seq
        frame = p.encode(p.Command(seq, torque, enable))
        wait_ns = int(timeout * 1e9 / 3)
        for _ in range(3):
            t_sent = time.monotonic_ns()
            self._send(frame)
            r = self._await(p.Reading, seq, t_sent + wait_ns)
            if r is not None:
                self._t_sent_ns = t_sent
                if timed:
                    self._round_trip(t_sent)
                return r
            self.resends += 1
        self.resends -= 1  # the third try was not a resend
        raise LinkError(self.name, f"{self.url}: no reading answering command {seq} within "
                        f"{timeout * 1e3:.1f} ms (host watchdog)")

    def _round_trip(self, t_sent_ns: int) -> None:
        """Record one step's round trip: from ``t_sent_ns`` (the command written) to now."""
        self._rtt[self._n_rtt % len(self._rtt)] = time.monotonic_ns() - t_sent_ns
        self._n_rtt += 1

    def realtime_stats(self) -> dict:
        """Link figures for the run's ``realtime`` object: the round trip (command written
        to its reading decoded) over the last ``window`` steps, resends, bad frames."""
        n = min(self._n_rtt, len(self._rtt))
        x = self._rtt[:n] / 1e3 if n else np.zeros(1)
        return {"round_trip_us": {q: round(float(np.percentile(x, v)), 1)
                                  for q, v in (("p50", 50), ("p99", 99))}
                | {"max": round(float(x.max()), 1)},
                "exchanges": self._n_rtt, "window": n, "resends": self.resends,
                "bad_frames": self.bad_frames}

    # ------------------------------------------------------------------ the protocol
    def _open(self) -> None:
        """Open the port; keep its descriptor for the fast path when it is a posix one."""
        try:
            # the read timeout only paces the generic (non-posix) path's watchdog checks
            self._ser = serial.serial_for_url(self.url, baudrate=self.cfg.baud,
                                              timeout=min(0.05, self.cfg.host_watchdog_s / 6),
                                              write_timeout=self.cfg.host_watchdog_s)
        except (serial.SerialException, OSError, ValueError) as e:
            raise LinkError(self.name, f"cannot open {self.url}: {e}") from None
        try:
            self._ser.reset_input_buffer()  # stale frames of an earlier session
        except (serial.SerialException, OSError, AttributeError):
            pass
        # exactly pyserial's posix Serial (a device, a pty): its descriptor is non-blocking,
        # so select + os.read/os.write do what Serial.read/write do, minus their extra
        # syscalls. Subclasses (spy://) and other handlers keep their own read/write.
        if type(self._ser) is serial.Serial and hasattr(self._ser, "fd"):
            self._fd = self._ser.fd
            try:  # a USB-serial adapter's latency timer (FTDI: 16 ms) to its minimum
                self._ser.set_low_latency_mode(True)
            except (serial.SerialException, OSError, ValueError, AttributeError):
                pass  # a pty, a CDC-ACM board: nothing to set

    def start(self, t0_ns: int) -> np.ndarray:
        self._open()
        c = self.cfg
        self._seq = (self._seq + 1) % p.SEQ_MOD
        seq = self._seq
        self._send(p.encode(p.Configure(seq, round(c.board_watchdog_s * 1e6), *c.cpr)))
        ack = self._await(p.ConfigAck, seq, time.monotonic_ns() + int(c.open_timeout_s * 1e9))
        if ack is None:
            raise LinkError(self.name, f"{self.url}: no configure acknowledgement within "
                            f"{c.open_timeout_s * 1e3:.1f} ms (watchdog)")
        if not ack.ok or tuple((ack.cpr1, ack.cpr2)) != c.cpr:
            raise ComponentError(self.name, f"board refused the configuration: {ack}",
                                 kind="configure_refused")
        r = self._exchange(0.0, False, c.open_timeout_s)
        return self._convert(r, check_speed=False).copy()

    def _checked_angles(self, th, check_speed: bool, sample_us: int | None = None):
        """An apparent motion faster than max_speed_rad_s between two encoder samples is an
        encoder glitch (ComponentError); otherwise th becomes the last angles.

        The span is the time between the two *samples*, not between the readings' arrivals:
        a reading held up on its way (a stalled pty worker or USB poll, an emulator that was
        descheduled before answering with its last sample) arrives late, the next one on
        time, and the arrival times then squeeze the motion of the stall into one period
        (seen: 0.39 rad "in 1.11 ms", a 50 ms move). With the board's sample timestamps
        (``sample_us``, binary protocol) the span is exact; without (ODrive) it is bounded
        from above by the time from the previous reading's command being sent (its sample
        came after that) to now (this one's came before): never shorter than the truth.
        At least one control period either way."""
        now = time.monotonic_ns()
        if check_speed and self._last_theta is not None:
            jump = max(abs(th[0] - self._last_theta[0]), abs(th[1] - self._last_theta[1]))
            if sample_us is not None and self._last_sample_us is not None:
                span = ((sample_us - self._last_sample_us) % (1 << 32)) * 1e-6
                clock = "board clock"
            else:
                span = (now - self._t_theta_ns) * 1e-9
                clock = "at most, host clock"
            span = max(self._dt_s, span)
            if jump > self.cfg.max_speed_rad_s * span:
                raise ComponentError(self.name, f"encoder glitch: {jump:.4f} rad in "
                                     f"{span * 1e3:.3g} ms ({clock}; more than "
                                     f"{self.cfg.max_speed_rad_s:g} rad/s)",
                                     kind="encoder_glitch")
        self._last_theta = th
        self._last_sample_us = sample_us
        self._t_theta_ns = self._t_sent_ns  # this sample came after its command was sent
        return th

    def _convert(self, r: p.Reading, check_speed: bool = True) -> np.ndarray:
        if r.faults & p.Fault.AMPLIFIER:
            raise ComponentError(self.name, f"amplifier fault (faults 0x{r.faults:04x}, "
                                 f"status 0x{r.status:02x})", kind="amplifier_fault")
        if r.faults & p.Fault.ENCODER:
            raise ComponentError(self.name, f"encoder fault (faults 0x{r.faults:04x})",
                                 kind="encoder_fault")
        th = self._checked_angles(self.cfg.radians(r.count1, r.count2), check_speed,
                                  r.timestamp_us)
        y = self._y
        y[0], y[1], y[2], y[3], y[4] = th[0], th[1], r.current, r.status, r.faults
        return y

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        tau = float(u[0])
        if not math.isfinite(tau):
            raise ComponentError(self.name, f"the controller asked for {tau} N·m; not sent",
                                 kind="nonfinite_command")
        self._dt_s = dt_ns * 1e-9
        lim = self.cfg.torque_limit_nm
        tau = min(max(tau, -lim), lim)
        ds = self.cfg.slew_nm_per_s * self._dt_s
        tau = min(max(tau, self._last_tau - ds), self._last_tau + ds)
        self._last_tau = tau
        r = self._exchange(tau, True, self.host_watchdog_s, timed=True)
        return self._convert(r)

    def take_limits(self, limits) -> None:
        """The real-time clock's chosen host profile (testbench/criteria_realtime.py
        RealtimeLimits): its ``host_watchdog_ms``, when it sets one, replaces the link's."""
        if limits.host_watchdog_ms is not None:
            self.host_watchdog_s = limits.host_watchdog_ms * 1e-3

    def sample_counts(self, n: int) -> list[tuple[int, int]]:
        """``n`` raw encoder readings with the drive disabled (for ``testbench hil zero``)."""
        out = []
        for _ in range(n):
            r = self._exchange(0.0, False, self.host_watchdog_s)
            out.append((r.count1, r.count2))
            time.sleep(0.002)
        return out

    def safe_stop(self) -> None:
        if self.stopped:
            return
        self.stopped = True
        self._last_tau = 0.0
        if self._ser is None or self._link_error is not None:
            return
        try:
            self._exchange(0.0, False, self.host_watchdog_s)
            self.stop_acknowledged = True
        except BaseException:  # noqa: BLE001 - best effort: the board watchdog is the backstop
            pass

    def close(self) -> None:
        ser, self._ser, self._fd = self._ser, None, None
        if ser is None:
            return
        try:
            ser.close()
        except BaseException:  # noqa: BLE001
            pass
