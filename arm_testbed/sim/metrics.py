"""Metrics of one episode, computed from the per-tick columns alone (so a replayed log gives
exactly the numbers the run printed)."""

from __future__ import annotations

import numpy as np

#: Window at the end of an episode over which x_final averages ‖x‖ (s).
FINAL_WINDOW_S = 5.0

METRIC_KEYS = (
    "x_rms", "x_final", "dob_err_rms", "nn_err_rms", "saturation_fraction", "u_max",
    "applied_max", "theta_norm_max", "mode_switches",
)


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def episode_metrics(cols: dict[str, np.ndarray], rho: float) -> dict[str, float | int]:
    """x_rms: RMS of ‖x‖; x_final: mean ‖x‖ over the last 5 s; dob_err_rms: RMS of d0 − d̂0;
    nn_err_rms: RMS of f − θ̂ᵀξ; saturation_fraction: ticks with |u| > ρ; u_max: max |u|;
    applied_max: max |sat(u)| as applied (≤ ρ); theta_norm_max: max ‖θ̂‖; mode_switches."""
    t = cols["t"]
    if t.size == 0:
        return {k: (0 if k == "mode_switches" else float("nan")) for k in METRIC_KEYS}
    xn = np.linalg.norm(cols["x"], axis=1)
    final = t >= t[-1] - FINAL_WINDOW_S + 1e-12
    modes = cols["mode"]
    return {
        "x_rms": _rms(xn),
        "x_final": float(np.mean(xn[final])),
        "dob_err_rms": _rms(cols["d0"] - cols["d0_hat"]),
        "nn_err_rms": _rms(cols["f"] - cols["nn"]),
        "saturation_fraction": float(np.mean(np.abs(cols["u"]) > rho)),
        "u_max": float(np.max(np.abs(cols["u"]))),
        "applied_max": float(np.max(np.abs(cols["sat_u"]))),
        "theta_norm_max": float(np.max(cols["theta_norm"])),
        "mode_switches": int(np.count_nonzero(np.diff(modes))),
    }
