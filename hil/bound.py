"""How far a HIL run over the emulator may drift from the simulated run, derived.

Both runs close the same loop (the scenario's controller, LQR or μ, and the Leg FMU), so near
equilibrium their difference e = x_hil - x_sim obeys the linearised closed loop
(``controllers/linear_loop.py``: the controller's ``linear()`` with the leg linearised at its
equilibrium, ``plant_models/leg/linear.py``) driven by what differs between them:

- measurement: the simulated controller sees Q_q(theta(t_k)); the HIL one sees
  Q_q'(theta(t_k - tau)), the pose when its previous command arrived (one step of latency,
  tau = dt + the clock's worst lateness + the worst exchange time + the reading's age a).
  Relative to the true state the difference is at most
  w_j = q_j/2 + q'_j/2 + max|dtheta_j/dt| * tau per channel;
- torque: the amplifier lag (time constant tau_a), the arrival jitter and the age a shift
  the applied torque impulse by at most du = (tau_a + jitter + a)/dt * max|u_k - u_{k-1}|.

The age a is how much older than the command's arrival the reading may be: the emulator
(hil/emulator.py) answers at once with the state of its last completed tick, so a is up to
one tick (TICK_NS, 100 µs by default), and the torque a command carries acts from that tick's
start, up to the same tick before its arrival. It is ``reading_age`` below, the emulator's
default tick unless given (a board answering with its newest encoder sample: that sample
period; ``--tick-us`` other than 100: that tick).

With h the impulse responses of that closed loop from (w1, w2, du) to (theta1, theta2), the
peak-to-peak (l1) gain bounds the trajectory difference for any such perturbation:
|e_i| <= sum_j ||h_ij||_1 * W_j; ``hil_bound_series`` applies it step by step, convolving
|h| with the perturbation each step's logged motion and delay allow (so over a finite run
the slow modes of a μ controller need no decay). Comparing the logs adds the HIL
quantisation q'/2 and the sampling time uncertainty max|dtheta/dt| * tau, because the HIL plant reports the measured
pose at t_k where the simulated plant reports the true state at t_{k+1}.
"""

from __future__ import annotations

import math

import numpy as np

from controllers.linear_loop import loop_matrix
from plant_models.leg.linear import C as CP
from plant_models.leg.linear import linear_leg

from .world import TICK_NS

READING_AGE_S = TICK_NS * 1e-9  # the emulator's default tick: the oldest its reading can be


def impulse_abs(controller, n: int = 30000, theta1o: float = math.pi / 2) -> np.ndarray:
    """(n, 2, 3) |impulse responses| of the closed loop from (w1, w2, du) to (theta1, theta2):
    w adds to the measured angles, du to the applied torque. ``controller``: any leg
    controller with ``linear()`` (controllers/linear_loop.py)."""
    A, B, C, D, Ts = controller.linear()
    Ap, Bp = linear_leg(theta1o).zoh(Ts)
    m = A.shape[0]
    Acl = loop_matrix(A, B, C, D, Ap, Bp)  # state z = (x, xk)
    Bcl = np.vstack([np.hstack([Bp @ D, Bp]), np.hstack([B, np.zeros((m, 1))])])
    Cz = np.hstack([CP, np.zeros((2, m))])
    out = np.empty((n, 2, 3))
    z = Bcl.copy()
    for k in range(n):
        out[k] = np.abs(Cz @ z)
        z = Acl @ z
    return out


def hil_bound_series(controller, dt: float, q_sim, q_hil, dtheta, du, delay, amp_lag: float,
                     window: int = 20, reading_age: float = READING_AGE_S) -> np.ndarray:
    """The bound of the module docstring step by step (``controller``: the run's, with
    ``linear()``), from what the logs measured at each step: ``dtheta`` (2, N)
    |theta_k - theta_{k-1}|, ``du`` (N,) |u_k - u_{k-1}|, ``delay`` (N,) that step's lateness
    plus compute time (s), to which ``reading_age`` (s: how much older than the command's
    arrival the reading may be) is added here. The perturbation at step k is bounded by the
    largest per-step motion in the last ``window`` steps times (1 + (delay_k +
    reading_age)/dt) steps of age, and the bound is the convolution of |h| with it (a
    peak-to-peak bound that follows time).
    Returns (2, N) rad."""
    q_sim, q_hil = np.asarray(q_sim, float), np.asarray(q_hil, float)
    delay = np.asarray(delay, float) + reading_age
    n = dtheta.shape[1]
    from numpy.lib.stride_tricks import sliding_window_view as swv

    pad = np.concatenate([np.zeros((2, window - 1)), dtheta], axis=1)
    motion = swv(pad, window, axis=1).max(axis=2)  # (2, N)
    age = 1.0 + np.asarray(delay) / dt
    W = q_sim[:, None] / 2 + q_hil[:, None] / 2 + motion * age  # (2, N)
    padu = np.concatenate([np.zeros(window - 1), du])
    dU = swv(padu, window).max(axis=1) * ((amp_lag + np.asarray(delay)) / dt)
    h = impulse_abs(controller, n)
    bound = np.zeros((2, n))
    for i in range(2):
        for j, src in enumerate((W[0], W[1], dU)):
            bound[i] += np.convolve(h[:, i, j], src)[:n]
    return bound + q_hil[:, None] / 2 + motion * age
