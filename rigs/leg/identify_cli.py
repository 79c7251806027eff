"""``testbench identify leg LOG.mcap [--json] [--out PLANT.toml]``: the verb around identify.py.

Prints the identifiable combinations with standard errors, the fit residual, what could not
be identified and the [plant] table it maps to (with the ``--set`` flags for ``analyze leg``
and ``synth leg-mu``). ``--out`` writes that table as TOML (``[plant]``, parameter = value),
only when the identification succeeded. JSON: the CLI's envelope (``outcome``, ``exit_code``)
with the fields of :func:`to_json`. Exit 0, or 2 on bad input (nothing written).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

from testbench.errors import EXIT_PASSED, InputError, Problem

SUMMARY = "estimate the leg's physical parameters from a run log (scenarios/leg_identify.toml)"


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "identify", help=SUMMARY,
        description="Identify the leg from the MCAP log of an identification run "
        "(scenarios/leg_identify.toml, simulated or HIL): the six combinations of its physical "
        "parameters that the experiment determines, with standard errors and the fit residual, "
        "and a [plant] table (L1, M1, M2 held at nominal) for scenarios, `analyze leg --set` and "
        "`synth leg-mu --set`. Exit 0; 2 on bad input (missing channels, a run too short or too "
        "weakly excited, a non-physical estimate), nothing written.")
    p.add_argument("model", choices=("leg",), help="the plant")
    p.add_argument("log", metavar="LOG.mcap", help="the run's MCAP log")
    p.add_argument("--out", metavar="PLANT.toml", help="write the identified [plant] table here")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_identify)
    return p


def to_json(ident, log: str, out: str | None) -> dict:
    from .identify import FORMULAS, HELD, UNITS

    return {
        "log": log, "out": out,
        "combinations": {k: {"value": v, "std": ident.std[k], "unit": UNITS[k],
                             "relative_std": ident.std[k] / abs(v), "formula": FORMULAS[k]}
                         for k, v in ident.values.items()},
        "theta2_ref_rad": ident.theta2_ref,
        "residual_rms_nm": list(ident.residual_rms),
        "residual_relative": ident.residual_rel,
        "samples": ident.samples, "duration_s": ident.duration_s,
        "unidentifiable": {"M2*L1*Lc2": {"relative_std_if_fitted": ident.beta3_rel_std,
                                         "held_as": "L1 * m2lc2 (L1 at nominal)"}},
        "plant": ident.plant, "held_at_nominal": list(HELD),
        "sets": [f"plant.{k}={v!r}" for k, v in ident.plant.items()],
        "settings": ident.settings,
    }


def _toml(ident, log: str) -> str:
    from .identify import HELD

    lines = [f"# identified by `testbench identify leg {log}` on "
             f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC",
             "# identifiable: " + ", ".join(f"{k} = {v:.6g} ± {ident.std[k]:.2g}"
                                            for k, v in ident.values.items()),
             f"# at theta2* = {math.degrees(ident.theta2_ref):.4f} deg; held at nominal: "
             + ", ".join(HELD) + " (not identifiable from this experiment)", "[plant]"]
    lines += [f"{k} = {v!r}" for k, v in ident.plant.items()]
    return "\n".join(lines) + "\n"


def _write(path: str, text: str) -> None:
    target = Path(path)
    if target.is_dir() or not target.parent.is_dir():
        raise InputError(Problem("--out", "", "a file path in an existing directory", repr(path)))
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, target)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise InputError(Problem("--out", "", "a writable file", f"{path!r}: {e}")) from None


def cmd_identify(args: argparse.Namespace) -> int:
    from .identify import COMBOS, FORMULAS, HELD, UNITS, identify
    from .identify_log import load_leg_log

    if args.out is not None and (Path(args.out).is_dir() or not Path(args.out).parent.is_dir()):
        raise InputError(Problem("--out", "", "a file path in an existing directory",
                                 repr(args.out)))
    ident = identify(load_leg_log(args.log))
    if args.out:
        _write(args.out, _toml(ident, args.log))
    if args.json:
        print(json.dumps({"outcome": "passed", "exit_code": EXIT_PASSED,
                          **to_json(ident, args.log, args.out)}, indent=2, allow_nan=False))
        return EXIT_PASSED
    w = sys.stdout.write
    w(f"{args.log}: identified (exit 0), {ident.duration_s:.1f} s, {ident.samples} samples per "
      f"equation, theta2* = {math.degrees(ident.theta2_ref):.4f} deg\n")
    for k in COMBOS:
        v, s = ident.values[k], ident.std[k]
        w(f"  {k:12s} = {v:10.6g} ± {s:.2g} {UNITS[k]:6s} ({100 * s / abs(v):.2g} %)  "
          f"{FORMULAS[k]}\n")
    r1, r2 = ident.residual_rms
    w(f"  fit residual: {r1:.3g} N.m (link 1), {r2:.3g} N.m (knee; {100 * ident.residual_rel:.2g} "
      "% of its torque variation)\n")
    w(f"  not identifiable here: M2*L1*Lc2 (fitted freely: ±{100 * ident.beta3_rel_std:.3g} %); "
      f"held at L1*m2lc2\n  [plant] with {', '.join(HELD)} held at nominal:\n")
    for k, v in ident.plant.items():
        w(f"    {k:5s} = {v:.6g}{'   (nominal, held)' if k in HELD else ''}\n")
    w("  --set " + " --set ".join(f"plant.{k}={v:.6g}" for k, v in ident.plant.items()) + "\n")
    if args.out:
        w(f"  wrote {args.out}\n")
    return EXIT_PASSED
