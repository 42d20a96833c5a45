"""Joint limits of the arm (scenario ``[limits]``): a position range and a velocity limit.

- ``joint_range_rad = [lo, hi]``: set on every mode's compiled ``MjModel`` (``jnt_limited`` = 1,
  ``jnt_range``), so MuJoCo's limit constraint stops the joint physically (a soft constraint:
  the joint may enter the range's outside by a little, which the metrics measure). Not posed:
  the shipped MJCF's unlimited joint, bit for bit.
- ``max_velocity_rad_s``: a limit on |x2| that is measured (counted as a violation), not
  enforced: a real drive's velocity limit is the controller's duty, and MuJoCo has none.
- ``stop_on_violation = true``: the episode stops (reason ``limit_violation``) at the first tick
  outside either limit.

Controllers read the limits: the built-in law's episode has them in ``Scenario.limits``; a
plug-in gets them as an attribute ``limits`` (this object) set before ``reset`` when it
declares one (control/plugin.py).
"""

from __future__ import annotations

from dataclasses import dataclass

from arm_testbed.model.config import Table


@dataclass(frozen=True)
class Limits:
    """``joint_range_rad``: (lo, hi) rad or None; ``max_velocity_rad_s``: rad/s or None."""

    joint_range_rad: tuple[float, float] | None = None
    max_velocity_rad_s: float | None = None
    stop_on_violation: bool = False

    @property
    def posed(self) -> bool:
        return self.joint_range_rad is not None or self.max_velocity_rad_s is not None

    def violation(self, q: float, qd: float) -> float:
        """How far (q rad, qd rad/s) lies outside the limits: the angle's excess (rad), or, when
        only the velocity is outside, a positive number; 0.0 inside."""
        ex = 0.0
        if self.joint_range_rad is not None:
            lo, hi = self.joint_range_rad
            ex = max(lo - q, q - hi, 0.0)
        if ex == 0.0 and self.max_velocity_rad_s is not None and abs(qd) > self.max_velocity_rad_s:
            ex = abs(qd) - self.max_velocity_rad_s
        return ex


NO_LIMITS = Limits()


def read_limits(t: Table) -> Limits:
    """``[limits]``; bad input is an InputError naming the key."""
    rng = None
    if t.has("joint_range_rad"):
        a = t.array("joint_range_rad", (2,), max_abs=100.0)
        if not a[0] < a[1]:
            raise t.error("joint_range_rad", f"needs lo < hi, got [{a[0]:g}, {a[1]:g}]")
        rng = (float(a[0]), float(a[1]))
    vmax = t.optional_float("max_velocity_rad_s", positive=True)
    stop = t.bool("stop_on_violation", False)
    t.done()
    if stop and rng is None and vmax is None:
        raise t.error("stop_on_violation", "needs joint_range_rad or max_velocity_rad_s")
    return Limits(joint_range_rad=rng, max_velocity_rad_s=vmax, stop_on_violation=stop)
