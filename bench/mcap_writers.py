"""Our MCAP writer (testbench/log/mcap_writer.py) against foxglove-sdk's, on the leg log.

    .venv/bin/python bench/mcap_writers.py [--log RUN.mcap] [--repeat 3]

Takes a leg log (default: runs ``testbench run scenarios/leg_disturbance.toml`` into a
temporary file: 50 s at 1 kHz, /plant /controller /encoder /events) and writes its schemas,
channels, messages, metadata and attachment again with each writer, same chunk size (32 KiB)
and compression (lz4):

- ours: ``McapWriter.add_messages`` with one call per step for the three component channels,
  as ``McapLogger.on_step`` makes it;
- foxglove-sdk: one ``Channel.log(bytes, log_time)`` per message (the Rust base channel's
  ``log``, without the Python wrapper) into ``open_mcap`` on its own Context; ``flush()``
  where ours closes a chunk on time (every 250 ms of simulation time) is not done: it would
  only add to its cost.

The bodies are made once beforehand: both writers get the same bytes, so this measures the
writers, not JSON. For scale it also times the encoding (``McapLogger``'s template, one
``%`` per step) and ``json.dumps`` of one /plant message. Then it reads both files back with
the mcap reader and says what differs (topics, schemas, bodies, log and publish times,
sequence numbers, metadata, attachments). Best of ``--repeat`` runs, in µs per message.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from testbench.log.mcap_log import DEFAULT_CHUNK_SIZE, DEFAULT_MAX_CHUNK_NS, _template  # noqa: E402
from testbench.log.mcap_writer import McapWriter  # noqa: E402


def read(path: Path) -> dict:
    """Everything in a log, in file order."""
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        msgs = [(ch.topic, sc.name, sc.data, ch.message_encoding, m.log_time, m.publish_time,
                 m.sequence, m.data) for sc, ch, m in r.iter_messages()]
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        att = [(a.name, a.media_type, a.data) for a in r.iter_attachments()]
    return {"messages": msgs, "metadata": meta, "attachments": att,
            "channels": {c.topic: c for c in summary.channels.values()}}


def steps(log: dict) -> tuple[list, list]:
    """Component messages grouped per log time (one add_messages per step), and events."""
    per_t: dict[int, list] = {}
    events = []
    for topic, _, _, _, t, _, _, body in log["messages"]:
        (events if topic == "/events" else per_t.setdefault(t, [])).append((topic, t, body))
    return list(per_t.items()), events


def write_ours(log: dict, path: Path, topics: list[str], schemas: dict) -> tuple[float, float]:
    """Wall and CPU time (all threads of the process), s."""
    grouped, events = steps(log)
    w = McapWriter(path, DEFAULT_CHUNK_SIZE, DEFAULT_MAX_CHUNK_NS, "lz4")
    ids = {t: w.add_channel(t, w.add_schema(*schemas[t])) for t in topics}
    for name, data in log["metadata"].items():
        w.add_metadata(name, data)
    for name, media, data in log["attachments"]:
        w.add_attachment(name, media, data)
    plan = [(t, k, tuple(ids[m[0]] for m in ms), tuple(m[2] for m in ms))  # t0: seq 0
            for k, (t, ms) in enumerate(grouped)]
    ev = [(e[1], ids["/events"], e[2]) for e in events]
    add = w.add_messages
    t0, c0 = time.perf_counter(), time.process_time()
    for t, seq, chans, bodies in plan:
        add(t, seq, chans, bodies)
    for t, cid, body in ev:
        add(t, 0, (cid,), (body,))
    w.finish()
    return time.perf_counter() - t0, time.process_time() - c0


def write_sdk(log: dict, path: Path, topics: list[str], schemas: dict) -> tuple[float, float]:
    """Wall and CPU time (all threads: the SDK may work on threads of its own), s."""
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    ctx = foxglove.Context()
    opts = MCAPWriteOptions(compression=MCAPCompression.Lz4, chunk_size=DEFAULT_CHUNK_SIZE)
    w = foxglove.open_mcap(str(path), allow_overwrite=True, context=ctx, writer_options=opts)
    logs = {}
    for t in topics:
        name, schema = schemas[t]
        ch = foxglove.Channel(t, schema=foxglove.Schema(name=name, encoding="jsonschema",
                                                        data=json.dumps(schema).encode()),
                              message_encoding="json", context=ctx)
        logs[t] = ch.base.log
    for name, data in log["metadata"].items():
        w.write_metadata(name, data)
    for name, media, data in log["attachments"]:
        w.attach(log_time=0, create_time=0, name=name, media_type=media, data=data)
    grouped, events = steps(log)
    plan = [(logs[topic], body, t) for _, ms in grouped for topic, t, body in ms]
    plan += [(logs["/events"], body, t) for _, t, body in events]
    t0, c0 = time.perf_counter(), time.process_time()
    for fn, body, t in plan:
        fn(body, t)
    w.close()
    return time.perf_counter() - t0, time.process_time() - c0


def encode_cost(log: dict) -> tuple[float, float]:
    """µs per step of the logger's one-template '%' (3 channels), and µs of json.dumps for
    one /plant message."""
    plant = [json.loads(m[7]) for m in log["messages"] if m[0] == "/plant"][:2000]
    others = {m[0]: json.loads(m[7]) for m in log["messages"] if m[0] not in ("/plant",
                                                                             "/events")}
    msgs = [("plant", plant[0])] + [(t[1:], v) for t, v in others.items()]
    tpl = "\0".join(_template(list(v["inputs"]), list(v["outputs"]), "%.17g") for _, v in msgs)
    vals = tuple(x for _, v in msgs for x in (*v["inputs"].values(), *v["outputs"].values()))
    n = 20000
    t0 = time.perf_counter()
    for _ in range(n):
        (tpl % vals).encode().split(b"\0")
    fmt = (time.perf_counter() - t0) / n * 1e6
    t0 = time.perf_counter()
    for m in plant[:n]:
        json.dumps(m, separators=(",", ":"))
    dumps = (time.perf_counter() - t0) / len(plant[:n]) * 1e6
    return fmt, dumps


def compare(a: dict, b: dict) -> list[str]:
    """What differs between two logs read back, field by field."""
    out = []
    fields = ["topic", "schema name", "schema", "encoding", "log_time", "publish_time",
              "sequence", "body"]
    if len(a["messages"]) != len(b["messages"]):
        out.append(f"message count {len(a['messages'])} vs {len(b['messages'])}")
    key = lambda m: (m[0], m[4], m[7])  # noqa: E731 - order within one log time may differ
    ma, mb = sorted(a["messages"], key=key), sorted(b["messages"], key=key)
    for i, name in enumerate(fields):
        diff = [(x, y) for x, y in zip(ma, mb) if x[i] != y[i]]
        if diff:
            x, y = diff[0]
            out.append(f"{name}: {len(diff)} of {len(ma)} messages differ (e.g. {x[0]} at "
                       f"{x[4]} ns: {x[i]!r:.40} vs {y[i]!r:.40})")
    if a["metadata"] != b["metadata"]:
        out.append("metadata differs")
    if a["attachments"] != b["attachments"]:
        out.append("attachments differ")
    for t, ch in a["channels"].items():
        other = b["channels"].get(t)
        if other is not None and dict(ch.metadata) != dict(other.metadata):
            out.append(f"channel {t} metadata: {dict(ch.metadata)} vs {dict(other.metadata)}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--log", type=Path, help="a leg log (default: make one)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = args.log
        if src is None:
            src = tmp / "leg.mcap"
            subprocess.run([sys.executable, "-m", "testbench.cli", "run",
                            "scenarios/leg_disturbance.toml", "--out", str(src), "--quiet"],
                           cwd=ROOT, check=False)
        log = read(src)
        topics = list(log["channels"])
        schemas = {}
        for topic, name, data, *_ in log["messages"]:
            schemas.setdefault(topic, (name, json.loads(data)))
        n = len(log["messages"])
        print(f"{src}: {n} messages on {', '.join(topics)}; "
              f"{os.path.getsize(src) / 1e6:.2f} MB; load average {os.getloadavg()[0]:.2f}")
        runs = {"ours": [], "sdk": []}
        for _ in range(args.repeat):  # interleaved: a change of load falls on both
            runs["ours"].append(write_ours(log, tmp / "ours.mcap", topics, schemas))
            runs["sdk"].append(write_sdk(log, tmp / "sdk.mcap", topics, schemas))
        (ours, ours_cpu), (sdk, sdk_cpu) = (min(runs["ours"]), min(runs["sdk"]))
        fmt, dumps = encode_cost(log)
        print(f"ours (testbench/log/mcap_writer.py): {ours / n * 1e6:6.2f} µs/message wall, "
              f"{ours_cpu / n * 1e6:6.2f} CPU, {os.path.getsize(tmp / 'ours.mcap') / 1e6:.2f} MB")
        print(f"foxglove-sdk open_mcap:          {sdk / n * 1e6:6.2f} µs/message wall, "
              f"{sdk_cpu / n * 1e6:6.2f} CPU, {os.path.getsize(tmp / 'sdk.mcap') / 1e6:.2f} MB"
              f"  (wall {sdk / ours:.2f}x ours, CPU {sdk_cpu / ours_cpu:.2f}x)")
        print(f"encoding, for scale: the logger's template {fmt:.2f} µs/step (3 channels); "
              f"json.dumps of one /plant message {dumps:.2f} µs")
        print("ours vs the source log:", compare(log, read(tmp / "ours.mcap")) or "identical")
        print("foxglove-sdk vs ours:  ", compare(read(tmp / "ours.mcap"),
                                                 read(tmp / "sdk.mcap")) or "identical")


if __name__ == "__main__":
    main()
