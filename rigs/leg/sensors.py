"""Encoder model between the simulated plant and the controller.

The controller sees what the real leg measures (DESIGN.md): angles quantised to the
encoder resolution (the leg paper's W7: 0.000125 rad at the pivot, 0.000025 rad at the
knee), plus optional white Gaussian noise. On hardware the real encoders do this, and the
component is left out.
"""

from __future__ import annotations

import numpy as np


class Encoders:
    """Component: inputs theta1, theta2 (true, rad) -> outputs theta1, theta2 (measured, rad).

    Quantisation rounds to the nearest count (q·round(θ/q)); resolution 0 disables it.
    Noise is drawn from a seeded generator, so a scenario's run is reproducible.
    """

    inputs = ("theta1", "theta2")
    outputs = ("theta1", "theta2")

    def __init__(self, name: str = "encoder", resolution=(0.0, 0.0), noise_std=(0.0, 0.0),
                 seed: int = 0):
        self.name = name
        self.q = np.asarray(resolution, float)
        self.noise = np.asarray(noise_std, float)
        self.seed = int(seed)
        self._quantise = bool(np.all(self.q > 0))
        self._q_safe = np.where(self.q > 0, self.q, 1.0)
        self._noisy = bool(np.any(self.noise > 0))

    def start(self, t0_ns: int) -> np.ndarray:
        self._rng = np.random.default_rng(self.seed)
        self._buf = np.zeros((0, 2))
        self._i = 0
        return np.full(2, np.nan)  # nothing measured before the first sample at t0

    def _draw(self) -> np.ndarray:
        if self._i >= len(self._buf):  # draw noise in blocks: cheaper than per step
            self._buf = self._rng.standard_normal((4096, 2)) * self.noise
            self._i = 0
        self._i += 1
        return self._buf[self._i - 1]

    def step(self, t_ns: int, dt_ns: int, u: np.ndarray) -> np.ndarray:
        y = u + self._draw() if self._noisy else u
        if self._quantise:
            return np.round(y / self.q) * self.q
        if self.q.any():
            return np.where(self.q > 0, np.round(y / self._q_safe) * self._q_safe, y)
        return y.copy()

    def safe_stop(self) -> None:
        pass

    def close(self) -> None:
        pass
