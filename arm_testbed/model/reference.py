"""The joint-angle reference r(t) of a tracking task, with ṙ(t) and r̈(t) (scenario ``[reference]``).

Kinds (angles rad, times s):

- ``zero`` (default): r = ṙ = r̈ = 0, the paper's regulation task; nothing is posed and a run
  computes the bits it always did;
- ``steps``: r(t) = ``setpoints_rad[k]`` from ``times_s[k]`` on (``initial_rad`` before the first);
  ṙ = r̈ = 0 (a set-point change the controller sees as an error step);
- ``sine``: r(t) = ``offset_rad`` + ``amplitude_rad`` sin(2π ``frequency_hz`` t + ``phase_rad``);
- ``min_jerk``: from ``times_s[k]`` a rest-to-rest minimum-jerk move from the previous set-point
  to ``setpoints_rad[k]``, r = r0 + D (10s³ − 15s⁴ + 6s⁵), s = (t − t_k)/T, with the shortest T
  that keeps |ṙ| ≤ ``max_velocity_rad_s`` (peak 1.875 |D|/T) and |r̈| ≤ ``max_acceleration_rad_s2``
  (peak 10/√3 |D|/T²);
- ``trapezoidal``: the same schedule with the time-optimal rest-to-rest profile under those
  limits: accelerate at a_max, cruise at v_max, decelerate (a triangle when |D| < v_max²/a_max).

Why closed form and not a trajectory library (ruckig, Reflexxes): every move here is 1-DoF and
rest-to-rest, for which both profiles have exact closed forms of a few lines; a library would add
a compiled dependency for what ten lines compute, and its numbers would come from its own
floating-point code, not the ``math`` module. Everything here is plain ``math`` arithmetic on
Python floats, so the samples are the same bits on every CPU (tests/test_portability.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arm_testbed.model.config import Table

KINDS = ("zero", "steps", "sine", "min_jerk", "trapezoidal")
MOVES = ("min_jerk", "trapezoidal")
#: Peak |ṙ| and |r̈| of a unit min-jerk move of unit duration.
MJ_PEAK_V, MJ_PEAK_A = 1.875, 10.0 / math.sqrt(3.0)


@dataclass(frozen=True)
class Reference:
    """A reference trajectory; ``posed`` is False for ``zero`` (no column, no feedforward)."""

    kind: str = "zero"
    setpoints_rad: tuple[float, ...] = ()
    times_s: tuple[float, ...] = ()
    initial_rad: float = 0.0
    max_velocity_rad_s: float = 0.0
    max_acceleration_rad_s2: float = 0.0
    amplitude_rad: float = 0.0
    frequency_hz: float = 0.0
    offset_rad: float = 0.0
    phase_rad: float = 0.0
    durations_s: tuple[float, ...] = ()  # per move (min_jerk, trapezoidal), derived

    @property
    def posed(self) -> bool:
        return self.kind != "zero"

    def step_times(self) -> tuple[float, ...]:
        """Times (s) at which the reference starts a new set-point (settle times count from)."""
        return self.times_s if self.kind in ("steps", *MOVES) else ()

    def at(self, t: float) -> tuple[float, float, float]:
        """(r rad, ṙ rad/s, r̈ rad/s²) at time t (s)."""
        if self.kind == "zero":
            return 0.0, 0.0, 0.0
        if self.kind == "sine":
            w = 2.0 * math.pi * self.frequency_hz
            ph = w * t + self.phase_rad
            a = self.amplitude_rad
            return (self.offset_rad + a * math.sin(ph), a * w * math.cos(ph),
                    -a * w * w * math.sin(ph))
        k = -1
        for i, ti in enumerate(self.times_s):
            if t >= ti:
                k = i
        if k < 0:
            return self.initial_rad, 0.0, 0.0
        r1 = self.setpoints_rad[k]
        if self.kind == "steps":
            return r1, 0.0, 0.0
        r0 = self.initial_rad if k == 0 else self.setpoints_rad[k - 1]
        tau, T = t - self.times_s[k], self.durations_s[k]
        if tau >= T:
            return r1, 0.0, 0.0
        D = r1 - r0
        if self.kind == "min_jerk":
            s = tau / T
            p = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
            dp = s * s * (30.0 + s * (-60.0 + 30.0 * s)) / T
            ddp = s * (60.0 + s * (-180.0 + 120.0 * s)) / (T * T)
            return r0 + D * p, D * dp, D * ddp
        return _trapezoid(r0, D, tau, T, self.max_velocity_rad_s, self.max_acceleration_rad_s2)

    def samples(self, k0: int, k1: int, period_s: float) -> np.ndarray:
        """(k1 − k0, 3) rows (r, ṙ, r̈) at the control ticks t_k = k·period_s."""
        out = np.zeros((max(0, k1 - k0), 3))
        for j, k in enumerate(range(k0, k1)):
            out[j] = self.at(k * period_s)
        return out


def _trapezoid(r0: float, D: float, tau: float, T: float, vmax: float, amax: float
               ) -> tuple[float, float, float]:
    """The rest-to-rest trapezoid of duration T at time tau ∈ [0, T) of the move."""
    sgn = 1.0 if D >= 0 else -1.0
    ta = min(vmax / amax, math.sqrt(abs(D) / amax))  # acceleration phase
    vp = amax * ta
    if tau < ta:
        return r0 + sgn * 0.5 * amax * tau * tau, sgn * amax * tau, sgn * amax
    if tau < T - ta:
        return r0 + sgn * (0.5 * amax * ta * ta + vp * (tau - ta)), sgn * vp, 0.0
    rem = T - tau
    return r0 + D - sgn * 0.5 * amax * rem * rem, sgn * amax * rem, -sgn * amax


def move_duration(kind: str, distance: float, vmax: float, amax: float) -> float:
    """Shortest duration (s) of a rest-to-rest move of ``distance`` rad under the limits."""
    d = abs(distance)
    if d == 0.0:
        return 0.0
    if kind == "min_jerk":
        return max(MJ_PEAK_V * d / vmax, math.sqrt(MJ_PEAK_A * d / amax))
    if d >= vmax * vmax / amax:
        return d / vmax + vmax / amax
    return 2.0 * math.sqrt(d / amax)


def read_reference(t: Table) -> Reference:
    """``[reference]`` (see the module docstring); bad input is an InputError naming the key."""
    kind = t.str("kind", "zero", choices=KINDS)
    keys = {"zero": (), "sine": ("amplitude_rad", "frequency_hz", "offset_rad", "phase_rad"),
            "steps": ("setpoints_rad", "times_s", "initial_rad")}
    keys.update({m: (*keys["steps"], "max_velocity_rad_s", "max_acceleration_rad_s2")
                 for m in MOVES})
    for key in sorted(set(t.data) - {"kind", *keys[kind]}):
        raise t.error(key, f"not used with kind = {kind!r}")
    if kind == "zero":
        t.done()
        return Reference()
    if kind == "sine":
        ref = Reference(kind=kind, amplitude_rad=t.float("amplitude_rad"),
                        frequency_hz=t.float("frequency_hz", nonnegative=True),
                        offset_rad=t.float("offset_rad", 0.0), phase_rad=t.float("phase_rad", 0.0))
        t.done()
        return ref
    pts = tuple(float(v) for v in t.array("setpoints_rad", (None,), max_abs=100.0))
    times = tuple(float(v) for v in t.array("times_s", (None,), nonnegative=True))
    if not pts:
        raise t.error("setpoints_rad", "needs at least one set-point")
    if len(times) != len(pts):
        raise t.error("times_s", f"needs one time per set-point ({len(pts)}), got {len(times)}")
    for i in range(1, len(times)):
        if times[i] <= times[i - 1]:
            raise t.error("times_s", f"must increase, got {times[i - 1]:g} then {times[i]:g}")
    initial = t.float("initial_rad", 0.0, max_abs=100.0)
    if kind == "steps":
        t.done()
        return Reference(kind=kind, setpoints_rad=pts, times_s=times, initial_rad=initial)
    vmax = t.float("max_velocity_rad_s", positive=True)
    amax = t.float("max_acceleration_rad_s2", positive=True)
    t.done()
    durs = []
    for i, p in enumerate(pts):
        T = move_duration(kind, p - (initial if i == 0 else pts[i - 1]), vmax, amax)
        if i + 1 < len(times) and times[i] + T > times[i + 1]:
            raise t.error("times_s", f"move {i + 1} takes {T:.4g} s under the limits but the "
                          f"next starts {times[i + 1] - times[i]:.4g} s after it")
        durs.append(T)
    return Reference(kind=kind, setpoints_rad=pts, times_s=times, initial_rad=initial,
                     max_velocity_rad_s=vmax, max_acceleration_rad_s2=amax,
                     durations_s=tuple(durs))
