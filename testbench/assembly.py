"""The one Assembly type: a built system and what ``runner.run`` needs to run it.

Every way into a run ends here: a general-form scenario (testbench/general.py) and every rig's
``assemble`` (e.g. rigs/leg/assemble.py) return an :class:`Assembly`. The CLI runs it as::

    res = run(asm.algorithm, n_steps, asm.info, observers + asm.extra_observers(observers),
              asm.externals, asm.edges, asm.evaluate, clock=asm.clock)

A rig's ``RunInfo`` metadata starts from :func:`run_metadata` (the scenario, the plant, the
step, the provenance and the resolved values) and adds its own keys (the leg's equilibrium,
the biped's ``walk.*``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .algorithm import Algorithm
from .criteria import evaluate as _evaluate
from .observer import Event, RunInfo
from .provenance import provenance
from .system import System

#: the packages whose versions a rig run records (``version.<package>``)
RUN_PACKAGES = ("fmpy", "numpy", "scipy", "control", "mcap", "sympy")


@dataclass
class Assembly:
    """A built system. ``criteria`` (default: the scenario's [[criteria]] on the recording,
    around ``equilibrium``) and ``observers`` (extra observers given the run's others, e.g.
    the biped's impact events) are a rig's hooks; ``data`` its own values (the leg's ``teq``,
    the biped's ``walk``)."""

    scenario: Any
    system: System
    algorithm: Algorithm
    externals: Any  # the undriven inputs, row k for step k (an array or a stream), or None
    edges: list[tuple[int, Event]]
    info: RunInfo
    equilibrium: dict[str, float] = field(default_factory=dict)  # signal -> its rest value
    clock: object = None  # a real-time clock (HIL); None: simulation time
    criteria: Callable[["Assembly", Any, bool], list] | None = None
    observers: Callable[[list], list] | None = None
    data: dict[str, Any] = field(default_factory=dict)

    def evaluate(self, recorder, faulted: bool) -> list:
        """The run's criterion results (``runner.run`` calls it once, after the run)."""
        if self.criteria is not None:
            return self.criteria(self, recorder, faulted)
        sc = self.scenario
        return _evaluate(sc.criteria, recorder, self.equilibrium, sc.disturbances, faulted)

    def extra_observers(self, observers: list) -> list:
        """Observers the rig adds to the run's ``observers`` (which they may feed)."""
        return list(self.observers(observers)) if self.observers is not None else []


def run_metadata(sc: Any, plant: Any, rig_keys: Mapping[str, str] | None = None,
                 packages: tuple[str, ...] = RUN_PACKAGES) -> dict[str, str]:
    """The generic ``RunInfo`` metadata of a rig scenario ``sc`` (testbench/scenario.py) run
    with ``plant`` (its ``guid``, if an FMU): the scenario, the plant, the step and stop time,
    the algorithm, the controller type, ``rig_keys`` (the rig's own, e.g. the leg's
    equilibrium), the ``--set`` overrides, the provenance of ``packages`` and every resolved
    value (``resolved.<field>``). Values are strings."""
    md = {
        "scenario": sc.path,
        "scenario.name": sc.run.name,
        "plant": sc.run.plant,
        "plant.fmu_guid": getattr(plant, "guid", ""),
        "step_ns": str(sc.run.dt_ns),
        "stop_ns": str(sc.run.stop_ns),
        "algorithm": sc.run.algorithm,
        "controller": sc.controller.type,
        **(rig_keys or {}),
        "sets": " ".join(sc.sets),
        **provenance(packages),
    }
    md.update({f"resolved.{k}": v for k, v in sc.metadata().items()})
    return md
