"""``testbench emulate`` and ``testbench hil zero`` (contract: ../shared/CLI.md)."""

from __future__ import annotations

import json
import math
import statistics
import sys

from testbench.errors import EXIT_PASSED, InputError, Problem


def cmd_emulate(args) -> int:
    from . import emulator

    if bool(args.pty) == bool(args.port):
        raise InputError("emulate: give exactly one of --pty or --port DEVICE")
    return emulator.main(args.pty, args.port, list(args.fault or []), args.scenario,
                         list(args.set or []), args.tick_us, args.amp_lag_ms, args.protocol,
                         args.hil, args.cpu, args.live, args.live_rate)


def cmd_hil_zero(args) -> int:
    """Hold the leg at the known pose; record the encoder counts there as the offsets."""
    from .component import HilPlant
    from .config import load_hil, write_offsets

    if args.samples < 1:
        raise InputError(Problem("--samples", "", "a whole number >= 1", str(args.samples)))
    cfg = load_hil(args.config)
    if cfg.protocol == "odrive":
        raise InputError(Problem(cfg.path, "link.protocol", "'binary' (hil zero records the "
                                 "binary board's counts; for the ODrive write the 'f' readings "
                                 "at the zero pose into odrive.offset_turns)", "'odrive'"))
    pose = (tuple(math.radians(d) for d in args.pose_deg) if args.pose_deg
            else cfg.zero_pose_rad)
    plant = HilPlant("plant", args.port, cfg)
    try:
        plant.start(0)
        counts = plant.sample_counts(args.samples)
    finally:
        plant.safe_stop()
        plant.close()
    c1 = [c[0] for c in counts]
    c2 = [c[1] for c in counts]
    offsets = (round(statistics.median(c1)), round(statistics.median(c2)))
    spread = (max(c1) - min(c1), max(c2) - min(c2))
    write_offsets(args.config, offsets, pose)
    report = {"config": args.config, "port": args.port, "offset_counts": list(offsets),
              "zero_pose_rad": list(pose), "samples": len(counts),
              "spread_counts": list(spread), "outcome": "passed", "exit_code": EXIT_PASSED}
    if args.json:
        sys.stdout.write(json.dumps(report) + "\n")
    else:
        print(f"{args.config}: offset_counts = {list(offsets)} at pose "
              f"{[round(math.degrees(x), 4) for x in pose]} deg ({len(counts)} samples, "
              f"spread {list(spread)} counts)", file=sys.stderr)
    return EXIT_PASSED


def add_parsers(sub) -> None:
    e = sub.add_parser("emulate", help="serve the drive/encoder board protocol on a pty, "
                       "with the plant FMU behind it in real time")
    e.add_argument("--pty", action="store_true", help="create a pseudo-terminal; prints "
                   "PORT <path> first")
    e.add_argument("--port", metavar="DEVICE", help="serve on a serial device instead")
    e.add_argument("--fault", action="append", metavar="SPEC",
                   help="drop@T, stall@T:D, corrupt[@T]:R, glitch@T[:COUNTS], amp@T "
                   "(world seconds; repeatable)")
    e.add_argument("--protocol", choices=("binary", "odrive"), default="binary",
                   help="binary: our drive/encoder board; odrive: the ODrive's ASCII protocol "
                   "(hil/PROTOCOL.md)")
    e.add_argument("--hil", metavar="HIL.toml", help="with --protocol odrive: the wiring "
                   "([odrive] axis, pivot encoder, belt ratio, counts per revolution; "
                   "default hil/leg.toml)")
    e.add_argument("--scenario", default="scenarios/leg_disturbance.toml",
                   help="the world: plant parameters, initial state and disturbances")
    e.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value, as for run")
    e.add_argument("--tick-us", type=float, default=100.0,  # hil/emulator.py TICK_NS
                   help="physics tick (µs)")
    e.add_argument("--amp-lag-ms", type=float, default=0.2,
                   help="amplifier time constant (ms)")
    e.add_argument("--cpu", type=int, metavar="N",
                   help="pin the emulator to CPU N (negative: from the last), away from the "
                   "run's own (the HIL file's realtime.cpu)")
    e.add_argument("--live", nargs="?", const="127.0.0.1:8765", metavar="[HOST:]PORT",
                   help="serve the board's side (its world: angles, rates, applied torque; "
                   "its event lines) to Foxglove; default 127.0.0.1:8765 (loopback only); "
                   "give the host run another port")
    e.add_argument("--live-rate", type=float, default=100.0, metavar="HZ",
                   help="with --live: at most HZ samples per second (default 100; 0: every "
                   "serve-loop turn)")
    e.set_defaults(func=cmd_emulate)

    h = sub.add_parser("hil", help="HIL set-up commands")
    hs = h.add_subparsers(dest="hil_command", required=True, parser_class=type(h))
    z = hs.add_parser("zero", help="record the encoder offsets with the leg held at the "
                      "known pose (writes them into HIL.toml)")
    z.add_argument("config", metavar="HIL.toml",
                   help="the HIL configuration; its [encoders] offset_counts and "
                   "zero_pose_rad are rewritten")
    z.add_argument("--port", required=True, metavar="URL", help="pyserial URL of the board")
    z.add_argument("--pose-deg", type=float, nargs=2, metavar=("THETA1", "THETA2"),
                   help="the held pose (default: the file's zero_pose_rad)")
    z.add_argument("--samples", type=int, default=50, metavar="N",
                   help="encoder readings to take at the pose; the offsets are their median "
                   "(default 50)")
    z.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout (with outcome and exit_code)")
    z.set_defaults(func=cmd_hil_zero)
