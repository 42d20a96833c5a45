"""A columnar recorder fed once per control tick (never per physics step).

Columns are preallocated numpy arrays (one row per tick) so recording costs a few array
stores per tick; writers (MCAP, Rerun) consume whole columns or chunks of rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def column_shapes(n: int, r: int, n_basis: int, p: int) -> dict[str, tuple[int, ...]]:
    """Per-row shape of every column: (), or (width,)."""
    return {
        "t": (),  # s, t_k = k T_c
        "mode": (),  # 1-based mode r(t_k)
        "x": (n,),  # sampled plant state (x1 rad, x2 rad/s on the arm)
        "mode_believed": (),  # 1-based mode σ(t_k) the controller used (= mode when exact)
        "x_measured": (n,),  # the state as the controller measured it (plant/sensing.py)
        "omega": (r,),  # exosystem state ω
        "omega_hat": (r,),  # observer estimate ω̂
        "d0": (),  # matched disturbance d0 = V ω (N·m)
        "d0_hat": (),  # its estimate V ω̂
        "f": (),  # unknown nonlinearity f(x_k)
        "nn": (),  # network output θ̂ᵀ ξ(x_k)
        "u": (),  # commanded torque u_k
        "sat_u": (),  # applied torque sat(u_k), as the actuator applied it
        "d3": (),  # sat(u) − u
        "theta_norm": (),  # ‖θ̂_k‖
        "theta": (n_basis,),  # θ̂_k
        "v": (r,),  # observer internal state v_k
        "z": (p,),  # performance output C1 x + C2 e_ω
        "d1": (),
        "d2": (),
        "F": (),  # uncertainty signal F(t)
        "payload_pos": (3,),  # world position of the payload centre (m)
        "link_quat": (4,),  # link orientation, quaternion w x y z
    }


INT_COLUMNS = ("mode", "mode_believed")


@dataclass
class Recorder:
    """Preallocated columns for ``capacity`` ticks; ``rows`` are filled."""

    shapes: dict[str, tuple[int, ...]]
    capacity: int
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    rows: int = 0
    events: list[dict] = field(default_factory=list)  # mode switches, stop reasons

    def __post_init__(self) -> None:
        for name, shape in self.shapes.items():
            dtype = np.int64 if name in INT_COLUMNS else np.float64
            self.columns[name] = np.zeros((self.capacity, *shape), dtype=dtype)

    def view(self) -> dict[str, np.ndarray]:
        """The filled rows of every column."""
        return {k: v[: self.rows] for k, v in self.columns.items()}
