"""What leg identification reads from a run log: the measured angles and the knee torque.

:func:`load_leg_log` returns :class:`LegRecord`: per step the encoder angles, the torque that
reached the knee and the link-1 disturbance, taken from the channels a run of either kind
writes:

- angles: ``/encoder`` ``theta1``, ``theta2`` (a simulation: the quantised readings the
  controller saw), else ``/plant`` outputs ``theta1``, ``theta2`` (a HIL run: the plant is
  the board, its outputs are its encoder readings). The simulated plant's true angles are
  never used when an encoder channel exists;
- torque: ``/controller`` output ``tau`` (the command; in a simulation it is exactly what the
  plant's ``tau_knee`` gets), plus ``/plant`` input ``d2`` when logged;
- ``/plant`` input ``d1`` when logged (a simulation), else 0 (nobody pushes the real leg).

Only those topics are decoded, each in one ``json.loads`` over the joined messages, which is
what keeps a 60 s log at 1 kHz fast to read (bench/identify_speed.py). A missing file, a
file that is not MCAP or a log without the channels is :class:`InputError` naming the file
and the channel.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from testbench.errors import InputError, Problem

TOPICS = ("/encoder", "/plant", "/controller")


@dataclass(frozen=True)
class LegRecord:
    path: str
    t: np.ndarray        # s, uniform steps
    theta1: np.ndarray   # rad, measured
    theta2: np.ndarray
    tau: np.ndarray      # N·m, knee torque (command + d2)
    d1: np.ndarray       # N·m, link-1 disturbance (0 where not logged)
    angles_from: str     # "encoder" or "plant"
    metadata: dict[str, str] = field(default_factory=dict)
    filled: int = 0      # steps a HIL run skipped, put back (angles interpolated, torque held)

    @property
    def step_s(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0


def _fast_messages(path: Path, raw: dict[str, tuple[list[int], list[bytes]]]) -> bool:
    """Fill ``raw`` from the chunks the summary indexes (a record walk with struct, several
    times faster than mcap's reader); False when the file has no intact summary."""
    import mmap
    import struct

    from testbench.log.mcap_scan import OP_MESSAGE, decompress_chunk, read_summary

    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        view = memoryview(mm)
        try:
            summary = read_summary(view, len(mm))
            if summary is None or not summary.chunks:
                return False
            wanted = {cid: raw[c.topic] for cid, c in summary.channels.items() if c.topic in raw}
            head = struct.Struct("<BQ")
            msg = struct.Struct("<HIQ")
            for ci in summary.chunks:
                start = ci.chunk_start_offset
                data = decompress_chunk(view[start + 9:start + ci.chunk_length], start)
                pos, end = 0, len(data)
                while pos + 9 <= end:
                    op, length = head.unpack_from(data, pos)
                    body = pos + 9
                    if op == OP_MESSAGE:
                        cid, _, log_time = msg.unpack_from(data, body)
                        dest = wanted.get(cid)
                        if dest is not None:
                            dest[0].append(log_time)
                            dest[1].append(data[body + 22:body + length])
                    pos = body + length
        finally:
            del view
    return True


def _read_topics(path: Path) -> tuple[dict[str, tuple[np.ndarray, list]], dict[str, str]]:
    from mcap.reader import make_reader

    raw: dict[str, tuple[list[int], list[bytes]]] = {t: ([], []) for t in TOPICS}
    fast = _fast_messages(path, raw)
    with open(path, "rb") as f:
        reader = make_reader(f)
        if not fast:
            for _, channel, msg in reader.iter_messages(topics=list(TOPICS),
                                                        log_time_order=False):
                times, datas = raw[channel.topic]
                times.append(msg.log_time)
                datas.append(msg.data)
        meta = {}
        for m in reader.iter_metadata():
            if m.name == "run":
                meta = dict(m.metadata)
    out = {}
    for topic, (times, datas) in raw.items():
        if not times:
            continue
        objs = json.loads(b"[" + b",".join(datas) + b"]", parse_int=float)
        t = np.asarray(times, dtype=np.int64)
        order = np.argsort(t, kind="stable")
        out[topic] = (t[order], [objs[i] for i in order])
    return out, meta


def _column(objs: list, part: str, name: str) -> np.ndarray:
    return np.array([o[part][name] for o in objs], dtype=float)


def load_leg_log(path: str | Path) -> LegRecord:
    """The record identification needs; InputError (exit 2) naming the file and channel."""
    p = Path(path)
    if not p.is_file():
        raise InputError(Problem(str(p), "", "an MCAP run log", "no such file"))
    try:
        topics, meta = _read_topics(p)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 -- any decoding failure is a bad file
        raise InputError(Problem(str(p), "", "a finished MCAP run log (a killed run: "
                                 "`testbench recover` it first)",
                                 f"{type(e).__name__}: {e}")) from None

    def has(topic: str, part: str, *names: str) -> bool:
        return topic in topics and all(n in topics[topic][1][0].get(part, {}) for n in names)

    problems = []
    if has("/encoder", "outputs", "theta1", "theta2"):
        ang_topic, angles_from = "/encoder", "encoder"
    elif has("/plant", "outputs", "theta1", "theta2"):
        ang_topic, angles_from = "/plant", "plant"
    else:
        ang_topic, angles_from = None, ""
        problems.append(Problem(str(p), "/encoder or /plant outputs theta1, theta2",
                                "the measured link angles (rad)", "no such channel"
                                if not ({"/encoder", "/plant"} & topics.keys())
                                else "channels without theta1/theta2"))
    if not has("/controller", "outputs", "tau"):
        problems.append(Problem(str(p), "/controller outputs tau", "the knee torque command "
                                "(N·m)", "no such channel" if "/controller" not in topics
                                else "a /controller channel without tau"))
    if problems:
        raise InputError(problems)
    t_ns, aobjs = topics[ang_topic]
    c_ns, cobjs = topics["/controller"]
    n = min(len(t_ns), len(c_ns))
    if n < 3 or not np.array_equal(t_ns[:n], c_ns[:n]):
        raise InputError(Problem(str(p), "/controller", f"samples at the times of {ang_topic} "
                                 "(one per step)", f"{len(c_ns)} against {len(t_ns)} samples"
                                 + ("" if n < 3 else ", at other times")))
    t_ns = t_ns[:n]
    step = _step_ns(p, ang_topic, t_ns, meta)
    th1 = _column(aobjs[:n], "outputs", "theta1")
    th2 = _column(aobjs[:n], "outputs", "theta2")
    tau = _column(cobjs[:n], "outputs", "tau")
    d1 = np.zeros(n)
    if has("/plant", "inputs", "d1", "d2") and len(topics["/plant"][0]) >= n:
        pobjs = topics["/plant"][1]
        d1 = _column(pobjs[:n], "inputs", "d1")
        tau = tau + _column(pobjs[:n], "inputs", "d2")
    # the first row may precede the encoders' first reading (NaN): start at the first full row
    ok = np.isfinite(th1) & np.isfinite(th2) & np.isfinite(tau) & np.isfinite(d1)
    first = int(np.argmax(ok)) if ok.any() else n
    t_ns, th1, th2, tau, d1 = (x[first:] for x in (t_ns, th1, th2, tau, d1))
    bad = [name for name, a in (("theta1", th1), ("theta2", th2), ("tau", tau), ("d1", d1))
           if not np.all(np.isfinite(a))] if len(th1) else ["theta1", "theta2"]
    if bad:
        raise InputError(Problem(str(p), ", ".join(bad), "finite values in every step",
                                 "NaN or infinite values (a faulted run?)"))
    t_ns, th1, th2, tau, d1, filled = _fill_gaps(t_ns, step, th1, th2, tau, d1)
    return LegRecord(str(p), t_ns * 1e-9, th1, th2, tau, d1, angles_from, meta, filled)


MAX_GAP_S = 0.2         # a longer hole in a HIL log (skipped periods) is not filled
MAX_FILLED = 0.05       # nor more than this fraction of the steps


def _step_ns(p: Path, topic: str, t_ns: np.ndarray, meta: dict[str, str]) -> int:
    """The run's step: the metadata's ``step_ns``, else the shortest sample spacing. Every
    spacing must be a whole number of steps (a HIL run that skipped periods leaves holes)."""
    dt = np.diff(t_ns)
    step = int(meta.get("step_ns") or 0) or (int(dt.min()) if len(dt) else 0)
    if step <= 0 or np.any(dt <= 0) or np.any(dt % step):
        raise InputError(Problem(str(p), f"{topic} log_time", "samples a whole number of run "
                                 "steps apart, in time order", f"spacings from "
                                 f"{dt.min() if len(dt) else 0} to "
                                 f"{dt.max() if len(dt) else 0} ns (step {step} ns)"))
    gaps = dt // step - 1
    if gaps.max(initial=0) * step * 1e-9 > MAX_GAP_S or gaps.sum() > MAX_FILLED * len(t_ns):
        raise InputError(Problem(str(p), f"{topic} log_time", f"holes of at most {MAX_GAP_S:g} s "
                                 f"and {100 * MAX_FILLED:g} % of the steps (skipped periods)",
                                 f"{int(gaps.sum())} missing steps, the longest hole "
                                 f"{gaps.max(initial=0) * step * 1e-9:.3g} s"))
    return step


def _fill_gaps(t_ns, step, th1, th2, tau, d1):
    """Put the steps a HIL run skipped back on the grid: angles linearly interpolated, the
    torque and d1 held (the board keeps applying the last command until the next)."""
    if len(t_ns) < 2 or np.all(np.diff(t_ns) == step):
        return t_ns, th1, th2, tau, d1, 0
    grid = np.arange(t_ns[0], t_ns[-1] + 1, step, dtype=np.int64)
    held = np.searchsorted(t_ns, grid, side="right") - 1
    return (grid, np.interp(grid, t_ns, th1), np.interp(grid, t_ns, th2), tau[held], d1[held],
            len(grid) - len(t_ns))
