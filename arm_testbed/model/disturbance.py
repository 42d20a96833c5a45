"""Exogenous signals of eqs. (1), (2), (6): d1(t), d2(t), the uncertainty F(t) with ‖F‖ ≤ 1,
the load torque at the joint (unknown to the design model), and the unknown nonlinearity
f(x). Each is a named preset with parameters, read from a scenario's [disturbance] table.

The deterministic kinds (:data:`DETERMINISTIC_KINDS`) are functions of time, evaluated
vectorised. The stochastic kinds (:data:`STOCHASTIC_KINDS`) are processes sampled at the
control ticks from the episode's Generator, block by block (arm_testbed/model/stochastic.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from arm_testbed.model.config import Table

DETERMINISTIC_KINDS = ("zero", "constant", "sine", "decaying_sine", "step", "pulse")
#: Processes drawn per episode (model/stochastic.py); their codes follow the deterministic ones.
STOCHASTIC_KINDS = ("white_noise", "colored_noise", "random_walk", "random_steps",
                    "random_pulses")
SIGNAL_KINDS = DETERMINISTIC_KINDS + STOCHASTIC_KINDS


@njit(cache=True)
def signal_values(code: int, amplitude: float, freq_rad_s: float, phase_rad: float,
                  decay_per_s: float, t_on_s: float, t_off_s: float, t: np.ndarray,
                  out: np.ndarray) -> None:
    """``out[k]`` = the signal of kind ``SIGNAL_KINDS[code]`` at ``t[k]`` (s), one sample at a
    time with scalar libm calls (``math.sin``/``math.exp``), the same bits as CPython's
    ``math`` module on every CPU (a test compares them)."""
    for k in range(t.shape[0]):
        tk = t[k]
        if code == 0:  # zero
            v = 0.0
        elif code == 1:  # constant
            v = amplitude
        elif code == 2:  # sine
            v = amplitude * math.sin(freq_rad_s * tk + phase_rad)
        elif code == 3:  # decaying_sine
            v = amplitude * math.exp(-decay_per_s * tk) * math.sin(freq_rad_s * tk)
        elif code == 4:  # step
            v = amplitude if tk >= t_on_s else 0.0
        else:  # pulse
            v = amplitude if t_on_s <= tk < t_off_s else 0.0
        out[k] = v


@dataclass(frozen=True)
class Signal:
    """A scalar signal of time t (s).

    Deterministic kinds: ``zero``; ``constant`` (value); ``sine`` (amplitude, freq_rad_s,
    phase_rad); ``decaying_sine`` (amplitude · e^(−decay_per_s·t) · sin(freq_rad_s·t), an L2
    signal); ``step`` (amplitude from t_on_s on); ``pulse`` (amplitude on [t_on_s, t_off_s), L2).

    Stochastic kinds (sampled at the control ticks t_k = k T_c, model/stochastic.py), with
    their scale in ``amplitude``: ``white_noise`` (std, each draw held ``hold_s``, default one
    control period); ``colored_noise`` (first-order Gauss–Markov: std, time_constant_s);
    ``random_walk`` (amplitude = std_per_sqrt_s, optional ``walk_bound``, reflecting);
    ``random_steps`` (Poisson arrivals at rate_per_s, each a new level uniform in
    [−amplitude, amplitude]); ``random_pulses`` (the same arrivals, each a pulse of width_s).
    """

    kind: str = "zero"
    amplitude: float = 0.0
    freq_rad_s: float = 1.0
    phase_rad: float = 0.0
    decay_per_s: float = 0.0
    t_on_s: float = 0.0
    t_off_s: float = 0.0
    hold_s: float = 0.0  # white_noise: 0 = one control period
    time_constant_s: float = 0.0  # colored_noise
    walk_bound: float = 0.0  # random_walk: |value| <= walk_bound (reflected); 0: unbounded
    rate_per_s: float = 0.0  # random_steps, random_pulses
    width_s: float = 0.0  # random_pulses

    @property
    def code(self) -> int:
        return SIGNAL_KINDS.index(self.kind)

    @property
    def stochastic(self) -> bool:
        """True for a process drawn from the episode's Generator (not a function of t)."""
        return self.kind in STOCHASTIC_KINDS

    def __call__(self, t: float | np.ndarray) -> float | np.ndarray:
        """The signal at t (s): a float for a scalar t, else an array of t's shape. Evaluated
        sample by sample with the C library's scalar ``exp``/``sin`` (compiled), never with
        numpy's vectorised ufuncs, whose SIMD kernels differ between CPUs. A stochastic kind
        has no value at a time alone: it is drawn per episode (model/stochastic.py)."""
        if self.stochastic:
            raise TypeError(f"a {self.kind} signal is drawn per episode, not evaluated at t "
                            "(arm_testbed.model.stochastic)")
        ta = np.asarray(t, dtype=np.float64)  # (ascontiguousarray would make a scalar 1-d)
        out = np.empty(ta.size)
        signal_values(SIGNAL_KINDS.index(self.kind), self.amplitude, self.freq_rad_s,
                      self.phase_rad, self.decay_per_s, self.t_on_s, self.t_off_s,
                      np.ascontiguousarray(ta.reshape(-1)), out)
        return out.reshape(ta.shape) if ta.ndim else float(out[0])

    @property
    def bound(self) -> float:
        """sup_t |signal(t)| (inf for the unbounded noises and an unbounded random walk)."""
        if self.kind == "zero" or self.amplitude == 0.0:
            return 0.0
        if self.kind in ("white_noise", "colored_noise"):
            return math.inf
        if self.kind == "random_walk":
            return self.walk_bound if self.walk_bound > 0 else math.inf
        return abs(self.amplitude)


def read_signal(parent: Table, name: str, default: dict | None = None, *, bound: float | None = None
                ) -> Signal:
    """Read ``name = { kind = ..., ... }`` (or the bare string ``"zero"``)."""
    raw = parent.data.get(name, default if default is not None else {"kind": "zero"})
    parent._used.add(name)
    if isinstance(raw, str):
        raw = {"kind": raw}
    if not isinstance(raw, dict):
        raise parent.error(name, f"must be a table {{ kind = ... }} or a kind's name, got "
                           f"{type(raw).__name__}")
    t = Table(raw, parent.source, parent.key(name))
    kind = t.str("kind", choices=SIGNAL_KINDS)
    sig = Signal(kind=kind)
    if kind == "constant":
        sig = Signal(kind=kind, amplitude=t.float("value"))
    elif kind == "sine":
        sig = Signal(kind=kind, amplitude=t.float("amplitude"), freq_rad_s=t.float("freq_rad_s"),
                     phase_rad=t.float("phase_rad", 0.0))
    elif kind == "decaying_sine":
        sig = Signal(kind=kind, amplitude=t.float("amplitude"), freq_rad_s=t.float("freq_rad_s"),
                     decay_per_s=t.float("decay_per_s", positive=True))
    elif kind == "step":
        sig = Signal(kind=kind, amplitude=t.float("amplitude"), t_on_s=t.float("t_on_s", 0.0))
    elif kind == "pulse":
        on = t.float("t_on_s", 0.0, nonnegative=True)
        off = t.float("t_off_s", positive=True)
        if off <= on:
            raise t.error("t_off_s", f"must be after t_on_s = {on}")
        sig = Signal(kind=kind, amplitude=t.float("amplitude"), t_on_s=on, t_off_s=off)
    elif kind in STOCHASTIC_KINDS:
        sig = _read_stochastic(t, kind)
    t.done()
    if bound is not None and sig.bound > bound:
        if math.isinf(sig.bound):
            key = "bound" if kind == "random_walk" else "kind"
            raise t.error(key, f"a {kind} is unbounded, but |{name}| must stay <= {bound} "
                          "(eq. 6: FᵀF <= I): use random_walk with bound <= 1, random_steps "
                          "or random_pulses")
        key = "bound" if kind == "random_walk" else "amplitude"
        raise t.error(key, f"|{name}| must stay <= {bound} (eq. 6: FᵀF <= I), got {sig.bound}")
    return sig


def _read_stochastic(t: Table, kind: str) -> Signal:
    """The parameters of a stochastic kind (model/stochastic.py defines the processes)."""
    if kind == "white_noise":
        return Signal(kind=kind, amplitude=t.float("std", nonnegative=True),
                      hold_s=t.float("hold_s", 0.0, positive=True) if t.has("hold_s") else 0.0)
    if kind == "colored_noise":
        return Signal(kind=kind, amplitude=t.float("std", nonnegative=True),
                      time_constant_s=t.float("time_constant_s", positive=True))
    if kind == "random_walk":
        std = t.float("std_per_sqrt_s", nonnegative=True)
        b = t.optional_float("bound", positive=True)
        return Signal(kind=kind, amplitude=std, walk_bound=0.0 if b is None else b)
    rate = t.float("rate_per_s", positive=True)
    amp = t.float("amplitude", nonnegative=True)
    if kind == "random_steps":
        return Signal(kind=kind, amplitude=amp, rate_per_s=rate)
    return Signal(kind=kind, amplitude=amp, rate_per_s=rate,
                  width_s=t.float("width_s", positive=True))


#: The nonlinearities f(x) a scenario can name, and their codes in the compiled loops. The
#: first four take no parameters (the bare string form ``f = "x1_sin_x2"``); the parametric
#: ones are tables, ``f = { kind = "cogging", amplitude_nm = ..., cycles_per_rev = ... }``.
NONLINEARITIES = ("x1_sin_x2", "zero", "x1_squared", "sin_x1", "cogging", "friction")
PARAMETRIC = {
    # kind: its parameters, in the order of the compiled parameter vector
    "cogging": ("amplitude_nm", "cycles_per_rev", "phase_rad"),
    "friction": ("coulomb_nm", "velocity_scale_rad_s"),
}
#: Length of the parameter vector handed to the compiled loops (one layout for every kind).
N_PARAMS = 3


@njit(cache=True)
def nonlinearity(code: int, x1: float, x2: float, p) -> float:
    """f(x) by code (index into NONLINEARITIES) with the parameter vector ``p`` (float64,
    N_PARAMS; unused by the parameter-free kinds): the one definition, used by every plant.

    cogging (4): p = (A N·m, N cycles/rev, φ rad), f = A sin(N x1 + φ) — a position-periodic
    torque (permanent-magnet cogging, gear-mesh ripple): N periods per revolution of the joint.
    friction (5): p = (c N·m, v rad/s), f = −c tanh(x2 / v) — Coulomb friction smoothed over
    |x2| ≲ v (a state-dependent torque, not a MuJoCo frictionloss constraint).
    """
    if code == 0:
        return x1 * math.sin(x2)
    if code == 2:
        return x1 * x1
    if code == 3:
        return math.sin(x1)
    if code == 4:
        return p[0] * math.sin(p[1] * x1 + p[2])
    if code == 5:
        return -p[0] * math.tanh(x2 / p[1])
    return 0.0


@dataclass(frozen=True)
class Nonlinearity:
    """The unknown smooth f(x) of eq. (1), torque units (N·m) on the arm; x is (..., n).

    ``params`` holds the parametric kinds' values in :data:`PARAMETRIC` order (empty for the
    others)."""

    kind: str = "x1_sin_x2"
    params: tuple[float, ...] = ()

    @property
    def code(self) -> int:
        return NONLINEARITIES.index(self.kind)

    @property
    def param_array(self) -> np.ndarray:
        """The parameter vector of the compiled loops: float64, length N_PARAMS, zero-padded."""
        p = np.zeros(N_PARAMS)
        p[: len(self.params)] = self.params
        return p

    @property
    def bound(self) -> float | None:
        """sup_x |f(x)| in N·m where it is finite (the parametric kinds), else None."""
        return abs(self.params[0]) if self.kind in PARAMETRIC else None

    def __call__(self, x: np.ndarray) -> float | np.ndarray:
        x = np.asarray(x, dtype=float)
        p = self.param_array
        if x.ndim == 1:
            return nonlinearity(self.code, x[0], x[1] if x.shape[0] > 1 else 0.0, p)
        flat = x.reshape(-1, x.shape[-1])
        out = np.array([nonlinearity(self.code, r[0], r[1] if len(r) > 1 else 0.0, p)
                        for r in flat])
        return out.reshape(x.shape[:-1])


def read_nonlinearity(parent: Table, name: str = "f", default: str = "x1_sin_x2"
                      ) -> Nonlinearity:
    """Read ``f = "kind"`` (a parameter-free kind) or ``f = { kind = ..., ... }``."""
    raw = parent.data.get(name, default)
    parent._used.add(name)
    if isinstance(raw, str):
        if raw in PARAMETRIC:
            fields = ", ".join(f"{k} = ..." for k in PARAMETRIC[raw])
            raise parent.error(name, f"{raw!r} takes parameters: write it as a table, "
                                     f"{{ kind = \"{raw}\", {fields} }}")
        plain = tuple(k for k in NONLINEARITIES if k not in PARAMETRIC)
        if raw not in plain:
            raise parent.error(name, f"must be one of {', '.join(plain)} (or a table for "
                                     f"{', '.join(PARAMETRIC)}); got {raw!r}")
        return Nonlinearity(raw)
    if not isinstance(raw, dict):
        raise parent.error(name, f"must be a string or a table, got {type(raw).__name__}")
    t = Table(raw, parent.source, parent.key(name))
    kind = t.str("kind", choices=NONLINEARITIES)
    params: tuple[float, ...] = ()
    if kind == "cogging":
        params = (t.float("amplitude_nm"), t.float("cycles_per_rev", positive=True),
                  t.float("phase_rad", 0.0))
    elif kind == "friction":
        params = (t.float("coulomb_nm", nonnegative=True),
                  t.float("velocity_scale_rad_s", positive=True))
    t.done()
    return Nonlinearity(kind, params)


@dataclass(frozen=True)
class Disturbances:
    d1: Signal | None  # None on the arm: d1 = sin(x1) is gravity, physics not a signal
    d2: Signal
    F: Signal
    f: Nonlinearity
    #: Load torque at the joint (N·m), applied with the matched torque through MuJoCo's
    #: ``qfrc_applied``; in no design model and seen by no controller.
    load: Signal = Signal()

    @property
    def load_posed(self) -> bool:
        """True when the scenario poses a load torque (its column and topic are logged)."""
        return self.load.kind != "zero"


def read_disturbances(t: Table, *, d1_is_gravity: bool) -> Disturbances:
    d1 = None
    if d1_is_gravity:
        if t.has("d1"):
            raise t.error("d1", "on the arm d1 = sin(x1) is MuJoCo's gravity; it cannot be set")
    else:
        d1 = read_signal(t, "d1")
    d2 = read_signal(t, "d2")
    F = read_signal(t, "F", bound=1.0)
    f = read_nonlinearity(t, "f")
    load = read_signal(t, "load")
    t.done()
    return Disturbances(d1=d1, d2=d2, F=F, f=f, load=load)
