"""The leg's own equilibrium for a scenario's ``[plant]`` values: θ2o(p) and Teq(p) at θ1o.

A leg with one actuator holds one output at a reference; θ1 = θ1o (upright: 90°) is the
natural one, and the leg then rests at its own balancing angle θ2o(p) with the knee torque
Teq(p) (eqs. (2)–(3) of the paper, corrected: ``plant_models/leg/derive.equilibrium``). The
criteria judge a run against the equilibrium of the leg actually simulated, computed here
from the scenario's ``[plant]`` table after every ``--set plant.P=…`` (``testbench run`` and
``testbench montecarlo`` alike)::

    from rigs.leg.equilibrium import equilibrium
    eq = equilibrium(math.pi / 2, {"M2": 8.58})   # LegEquilibrium(theta1o, theta2o, teq)
    eq.signals()   # {"plant.theta1": ..., "plant.theta2": ..., "controller.tau": teq, ...}

``physical`` picks the leg's physical parameters out of a ``[plant]`` table (which also holds
FMU-only values such as the initial state); names the leg does not know are ignored.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from plant_models.leg import derive
from plant_models.leg.linear import physical

#: the bus signals that carry the leg's angles (rad) and its knee torque (N·m)
ANGLE_SIGNALS = {"plant.theta1": 0, "plant.theta2": 1, "encoder.theta1": 0, "encoder.theta2": 1}
TORQUE_SIGNALS = ("controller.tau", "plant.tau_knee")




@dataclass(frozen=True)
class LegEquilibrium:
    theta1o: float  # rad, the held reference
    theta2o: float  # rad, this leg's balancing angle θ2o(p)
    teq: float  # N·m, the knee torque that holds it, Teq(p)

    def signals(self) -> dict[str, float]:
        """Signal -> equilibrium value: the angles (rad) and the torque signals (N·m)."""
        angles = (self.theta1o, self.theta2o)
        return {**{s: angles[i] for s, i in ANGLE_SIGNALS.items()},
                **{s: self.teq for s in TORQUE_SIGNALS}}


def equilibrium(theta1o: float, params: Mapping[str, object] | None = None) -> LegEquilibrium:
    """The equilibrium of the leg of ``params`` (a ``[plant]`` table; default the paper's
    leg) holding θ1 = ``theta1o`` (rad). ValueError if no posture of link 2 balances it."""
    th2o, teq = derive.equilibrium(theta1o, physical(params or {}))
    return LegEquilibrium(float(theta1o), float(th2o), float(teq))


def theta2o(theta1o: float, params: Mapping[str, object] | None = None) -> float:
    """θ2o(p), rad."""
    return equilibrium(theta1o, params).theta2o


def teq(theta1o: float, params: Mapping[str, object] | None = None) -> float:
    """Teq(p), N·m."""
    return equilibrium(theta1o, params).teq


__all__ = ["LegEquilibrium", "equilibrium", "physical", "theta2o", "teq", "ANGLE_SIGNALS",
           "TORQUE_SIGNALS"]
