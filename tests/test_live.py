"""The live view (testbench/live.py): a real ``testbench run --live`` subprocess, real
WebSocket clients (``websockets``) speaking the Foxglove WebSocket protocol's subscribe flow,
and the run's real MCAP log read back with the mcap reader as the oracle.

The oracle is the log of the same run: the live server is the MCAP logger with another sink,
so every message it sends must be byte for byte the log's message at the same log time on the
same topic, and its channel list the log's topics with the log's schemas. No tolerance: the
same formatting code made both.

foxglove-sdk's server (0.30 here) accepts only the subprotocol ``foxglove.sdk.v1``, its name
for ``foxglove.websocket.v1`` (the same messages: serverInfo, advertise, subscribe, binary
MessageData); the clients offer both names and take what the server picks.
"""

from __future__ import annotations

import asyncio
import json
import re
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

from mcap.reader import make_reader  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "testbench.cli"]
LEG = ROOT / "build/fmus/Leg.fmu"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
STOP_S = 28  # after the 1st pulse recovered, before the 2nd: the two later recoveries are not
# evaluated, so the run exits 1 (criteria_failed) with every evaluated criterion passed
MIDRUN_AFTER = 20  # client 1's /plant messages before client 2 connects (0.1 s at 200 Hz)

pytestmark = pytest.mark.skipif(not LEG.exists(), reason="build/fmus/Leg.fmu missing: make fmus")


def _start(out: Path, *extra: str) -> tuple[subprocess.Popen, str, list[str]]:
    """``testbench run --live 0`` (any free port); returns the process, the URL it printed
    and a list that a thread keeps filling with the rest of its stderr."""
    proc = subprocess.Popen(
        [*CLI, "run", "scenarios/leg_disturbance.toml", "--out", str(out), "--live", "0",
         "--live-rate", "200", "--set", f"run.stop_time={STOP_S}", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    before = []  # the scenario's warnings (a run cut short: pulses never applied) come first
    first = proc.stderr.readline()
    while first.startswith("warning: "):
        before.append(first)
        first = proc.stderr.readline()
    assert first.startswith("live: ws://127.0.0.1:"), "".join(before) + first + proc.stderr.read()
    rest: list[str] = []
    threading.Thread(target=lambda: rest.extend(proc.stderr), daemon=True).start()
    return proc, first.split()[1], rest


def _log(path: Path) -> tuple[dict, dict[str, dict[int, bytes]], dict[str, int]]:
    """Topics -> (schema name, schema text); topic -> {log_time: body}; topic -> count."""
    topics: dict[str, tuple[str, str]] = {}
    bodies: dict[str, dict[int, bytes]] = {}
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic] = (schema.name, schema.data.decode())
            bodies.setdefault(channel.topic, {})[message.log_time] = message.data
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return topics, bodies, counts


class Client:
    """One Foxglove WebSocket client: serverInfo, advertise, subscribe by topic, then binary
    MessageData frames (opcode 1, subscription id u32, log time u64 ns, payload)."""

    def __init__(self, url: str):
        self.url = url
        self.info: dict | None = None
        self.channels: dict[str, dict] = {}
        self.received: list[tuple[int, bytes]] = []

    async def open(self, topic: str):
        self.ws = await websockets.connect(self.url, subprotocols=SUBPROTOCOLS,
                                           max_size=None, open_timeout=30)
        assert self.ws.subprotocol in SUBPROTOCOLS
        while topic not in self.channels:
            msg = json.loads(await asyncio.wait_for(self.ws.recv(), 30))
            if msg["op"] == "serverInfo":
                self.info = msg
            elif msg["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in msg["channels"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": self.channels[topic]["id"]}]}))

    async def collect(self, until: int | None = None, got_some: asyncio.Event | None = None):
        """Binary messages until the server closes (or ``until`` of them)."""
        try:
            async for frame in self.ws:
                if isinstance(frame, bytes) and frame[0] == 1:
                    sub, t_ns = struct.unpack_from("<IQ", frame, 1)
                    assert sub == 1
                    self.received.append((t_ns, frame[13:]))
                    if got_some is not None and len(self.received) >= MIDRUN_AFTER:
                        got_some.set()
                    if until is not None and len(self.received) >= until:
                        return
        except websockets.ConnectionClosed:
            pass


async def _three_clients(url: str):
    first, second, third = Client(url), Client(url), Client(url)
    got_some = asyncio.Event()
    await first.open("/plant")
    task = asyncio.create_task(first.collect(got_some=got_some))
    await asyncio.wait_for(got_some.wait(), 60)
    seen_before = first.received[-1][0]  # already sent before client 2 existed
    await second.open("/plant")
    task2 = asyncio.create_task(second.collect())
    await third.open("/plant")
    await third.collect(until=5)
    third.ws.transport.abort()  # gone without a closing handshake
    await asyncio.wait_for(asyncio.gather(task, task2), 120)
    return first, second, third, seen_before


def test_live_clients_see_the_log(tmp_path):
    out = tmp_path / "live.mcap"
    proc, url, stderr = _start(out)
    try:
        first, second, third, seen_before = asyncio.run(_three_clients(url))
        assert proc.wait(timeout=120) == 1, "".join(stderr)  # 2 criteria not evaluated (above)
    finally:
        proc.kill()
    topics, bodies, counts = _log(out)

    # the log is whole although a client vanished mid-run: t0 + one message per step
    n = STOP_S * 1000  # scenario step 1 ms
    for topic in ("/plant", "/controller", "/encoder"):
        assert counts[topic] == n + 1, topic
    assert json.loads(list(bodies["/events"].values())[-1])["kind"] == "run_end"

    for client in (first, second):
        # the channel list: the log's topics, each with the log's schema
        assert client.info["name"] == "testbench"
        assert {t: (c["schemaName"], c["schema"]) for t, c in client.channels.items()} \
            == topics
        assert all(c["encoding"] == "json" for c in client.channels.values())
        # every message is the log's message at that log time, byte for byte
        assert len(client.received) >= 5
        times = [t for t, _ in client.received]
        assert times == sorted(set(times))
        for t_ns, body in client.received:
            assert body == bodies["/plant"][t_ns], t_ns
    assert len(first.received) >= MIDRUN_AFTER
    # the mid-run client gets the data from then on: nothing the first had before it came
    assert second.received[0][0] > seen_before
    assert len(third.received) == 5


def _bad(*live: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, "run", "scenarios/leg_disturbance.toml", "--out",
                           "/dev/null", *live], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("value", ["99999", "host:", "abc", "[::1]8765", "-1"])
def test_bad_live_address_exits_2_before_the_run(value):
    r = _bad(f"--live={value}")
    assert r.returncode == 2, r.stderr
    assert "--live: expected [HOST:]PORT" in r.stderr and repr(value) in r.stderr
    assert "steps" not in r.stderr and "Traceback" not in r.stderr  # no run happened


def test_live_port_in_use_exits_2_before_the_run():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = _bad("--live", str(port))
    assert r.returncode == 2, r.stderr
    assert "--live: expected a free port" in r.stderr and f"127.0.0.1:{port}" in r.stderr
    assert "in use" in r.stderr and "steps" not in r.stderr and "Traceback" not in r.stderr


def test_bad_live_rate_exits_2():
    r = _bad("--live", "0", "--live-rate", "-5")
    assert r.returncode == 2, r.stderr
    assert "--live-rate: expected messages per second" in r.stderr
    assert "Traceback" not in r.stderr


# ----------------------------------------------------------------------------- layouts
_PATH = re.compile(r"^(/[a-z_]+(?:/[a-z_]+)?)"  # topic
                   r"(\{kind==\"([a-z_]+)\"\})?"  # an /events filter
                   r"((?:\.[A-Za-z_0-9]+)*?)(\.@degrees)?$")  # fields, a unit conversion


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def _layout_paths(layout: dict) -> list[str]:
    return [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])] \
        + [cfg["topicPath"] for cfg in layout["configById"].values() if "topicPath" in cfg]


@pytest.mark.parametrize("name, scenario, stop", [
    ("leg", "scenarios/leg_disturbance.toml", 18.5),  # past the first pulse (17-18 s)
    ("biped", "scenarios/biped_walk.toml", 0.7),  # past the first impact (0.62 s)
])
def test_layout_paths_name_what_the_log_holds(tmp_path, name, scenario, stop):
    """Every message path of layouts/NAME.json names a topic and field of a real log of that
    robot (its schemas), an event kind and data key the log's events carry, or a field the
    layout's own user script returns; every panel of the mosaic has a config and back."""
    layout = json.loads((ROOT / "layouts" / f"{name}.json").read_text())
    assert sorted(_leaves(layout["layout"])) == sorted(layout["configById"])
    out = tmp_path / f"{name}.mcap"
    r = subprocess.run([*CLI, "run", scenario, "--out", str(out), "--quiet", "--set",
                        f"run.stop_time={stop}"], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode in (0, 1), r.stderr  # a criterion may fail on a cut-short run
    topics, bodies, _ = _log(out)
    schema = {t: json.loads(s) for t, (_, s) in topics.items()}
    events = [json.loads(b) for b in bodies["/events"].values()]
    data_keys = {e["kind"]: set(e["data"]) for e in events}
    data_keys["fault"] = set()  # testbench/runner.py's one fault path: kind "fault"
    script = "".join(n["sourceCode"] for n in layout["userNodes"].values())
    outputs = {f"/studio_script/{m}" for m in re.findall(r'output = "/studio_script/(\w+)"',
                                                         script)}
    paths = _layout_paths(layout)
    assert paths
    for path in paths:
        m = _PATH.match(path)
        assert m, path
        topic, kind, fields = m.group(1), m.group(3), m.group(4).lstrip(".").split(".")
        if topic.startswith("/studio_script/"):
            assert topic in outputs and re.search(rf"\b{fields[0]}:", script), path
        elif topic == "/events":
            assert kind is None or kind in data_keys, path
            if fields[0] == "data":
                assert fields[1] in data_keys[kind], path
            else:
                assert fields == [""] or fields[0] in schema["/events"]["properties"], path
        else:
            assert topic in schema, path
            group, signal = fields
            assert signal in schema[topic]["properties"][group]["properties"], path


# ------------------------------------------------------------------------------ emulate
async def _watch_board(url: str, host_cmd: list[str]) -> tuple[Client, list[bytes], int]:
    """Subscribe to /board and /events, run the host against the emulator, collect."""
    c = Client(url)
    await c.open("/board")
    await c.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": 2, "channelId": c.channels["/events"]["id"]}]}))
    host = await asyncio.create_subprocess_exec(*host_cmd, cwd=ROOT,
                                                stdout=asyncio.subprocess.DEVNULL,
                                                stderr=asyncio.subprocess.DEVNULL)
    events: list[bytes] = []
    done = asyncio.ensure_future(host.wait())
    loop = asyncio.get_running_loop()
    end = None  # the board's world runs on after the host stops: read 1 s more, then stop
    while end is None or loop.time() < end:
        if end is None and done.done():
            end = loop.time() + 1.0
        try:
            frame = await asyncio.wait_for(c.ws.recv(), 0.5)
        except asyncio.TimeoutError:
            continue
        sub, t_ns = struct.unpack_from("<IQ", frame, 1)
        (c.received.append((t_ns, frame[13:])) if sub == 1 else events.append(frame[13:]))
    await c.ws.close()
    return c, events, done.result()


def test_emulate_live_serves_the_board(tmp_path):
    """``testbench emulate --pty --live 0``: a client sees the board's world on /board and
    the emulator's witness lines (its stdout, the oracle) as /events, same data, in order."""
    emu = subprocess.Popen([*CLI, "emulate", "--pty", "--live", "0"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = emu.stderr.readline()
        assert line.startswith("live: ws://127.0.0.1:"), line
        port = emu.stdout.readline().split()[1]
        host = [*CLI, "run", "scenarios/leg_disturbance.toml", "--plant", f"serial:{port}",
                "--set", "run.stop_time=1", "--out", str(tmp_path / "hil.mcap"), "--quiet"]
        client, events, _ = asyncio.run(_watch_board(line.split()[1], host))
    finally:
        emu.terminate()
        out, _ = emu.communicate(timeout=60)
    witness = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    served = [json.loads(b) for b in events]
    assert [e["kind"] for e in served][:2] == ["configure", "enabled"]
    for e in served:  # each one of the lines, with the same fields (the summary comes later)
        assert {"event": e["kind"], **e["data"]} in witness and e["source"] == "emulator"
    assert client.channels["/board"]["schemaName"] == "board"
    assert len(client.received) >= 5  # 100 Hz for the ~1 s the host ran, at least
    for t_ns, body in client.received:
        msg = json.loads(body)
        assert set(msg["inputs"]) == {"target", "enabled"}
        assert set(msg["outputs"]) == {"theta1", "theta2", "omega1", "omega2", "applied"}
        assert all(isinstance(v, float) for v in msg["outputs"].values())
