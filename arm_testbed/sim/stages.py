"""The physical stages of one episode between the plant and the control law, per tick:
measure (sensors → measured state), σ (the mode the controller believes), and the command delay
line (u_k → the command the motor receives). The motor lag and Coulomb friction are MuJoCo's,
set on the plant's models (plant/mujoco_arm.py).

Random draws continue the episode's Generator after the mode path (``Exogenous.rng_state``),
in a fixed order: first σ's schedule (model/mode_observation.py), then the sensor noise in
blocks of ``NOISE_BLOCK`` ticks × NOISE_PER_TICK standard normals, drawn when a block begins.
Ideal stages draw nothing and pass every value through unchanged, bit for bit.
"""

from __future__ import annotations

import numpy as np

from arm_testbed.model import markov
from arm_testbed.model.mode_observation import believed_schedule
from arm_testbed.model.scenario import Scenario
from arm_testbed.plant import actuation, sensing

#: Ticks of sensor noise drawn at once (fixed: the draws do not depend on the horizon's split).
NOISE_BLOCK = 1000


def plant_schedule(path: markov.ModePath, period_s: float, n_ticks: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """r's segments in control ticks (start tick, 0-based mode): a switch takes effect at the
    first tick at or after it, as in the plant (plant/matched.py ``tick_modes``)."""
    modes = path.mode_at(np.arange(n_ticks + 1) * period_s).astype(np.int64)
    starts = np.concatenate(([0], np.flatnonzero(np.diff(modes)) + 1)).astype(np.int64)
    return starts, modes[starts]


class EpisodeStages:
    """Sensing, σ and the command delay of one episode (``period_s`` = T_c, ``n_ticks``)."""

    def __init__(self, sc: Scenario, period_s: float, n_ticks: int, path: markov.ModePath,
                 rng: np.random.Generator | None) -> None:
        self.sensing = sc.sensing
        self.ideal_sensing = sc.sensing == sensing.IDEAL
        self.p = sc.sensing.params(period_s)
        self.state = np.zeros(sc.sensing.state_size())
        self.out = np.empty(2)
        self.noise = np.zeros((NOISE_BLOCK, sensing.NOISE_PER_TICK))
        self.delay = sc.actuation.computation_delay_ticks
        self.line = np.zeros(sc.actuation.state_size())
        obs = sc.mode_observation
        plant_starts, plant_modes = plant_schedule(path, period_s, n_ticks)
        if obs.needs_draws and rng is None:
            raise ValueError("the mode observation draws from the episode's Generator: none given")
        self.sigma_start, self.sigma_mode = believed_schedule(
            obs, plant_starts, plant_modes, period_s, rng, n_ticks=n_ticks)  # type: ignore[arg-type]
        self.exact_mode = obs.kind == "exact"
        self._seg = 0
        if sc.sensing.needs_noise and rng is None:
            raise ValueError("the sensor noise draws from the episode's Generator: none given")
        self.rng = rng

    def measure(self, k: int, x: np.ndarray) -> np.ndarray:
        """The measured state (2,) at tick k from the sensors' reading x = (jointpos, jointvel)."""
        if self.ideal_sensing:
            return x
        if self.sensing.needs_noise and k % NOISE_BLOCK == 0:
            self.noise = self.rng.standard_normal((NOISE_BLOCK, sensing.NOISE_PER_TICK))
        sensing.measure(float(x[0]), float(x[1]), self.noise[k % NOISE_BLOCK], self.p,
                        self.state, self.out)
        return self.out.copy()

    def believed_mode(self, k: int, true_mode: int) -> int:
        """σ at tick k (0-based); ticks must be asked in increasing order."""
        if self.exact_mode:
            return true_mode
        starts = self.sigma_start
        while self._seg + 1 < len(starts) and starts[self._seg + 1] <= k:
            self._seg += 1
        return int(self.sigma_mode[self._seg])

    def command(self, k: int, u: float) -> float:
        """The command the motor receives at tick k (u_{k − delay}; 0 before the first)."""
        if self.delay == 0:
            return u
        return actuation.delayed_command(k, u, self.delay, self.line)
