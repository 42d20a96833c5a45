"""Figures after the paper: Fig. 8 panels for Example 2 — (a) mode r(t), (b) f(x) − θ̂ᵀξ(x),
(c) d0 − d̂0, (d) x1, x2 — plus u vs sat(u); Figs. 2–7 analogues for Example 1; E‖x‖² bands.
Matplotlib with the Agg backend (headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: Pixels per inch of the saved PNGs. Figures are made at this dpi, so that the layout
#: (``tight_layout``) measures the same text the PNG draws, and matplotlib's text-layout cache
#: serves the drawing.
DPI = 110


def _save(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` (through a ``.part.png`` renamed into place) and close it.

    The layout is done by then (``tight_layout``): with no layout engine left on the figure,
    ``savefig`` draws it once, not a second time to lay it out again (the same pixels, about a
    third less drawing time)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.png")
    fig.set_layout_engine(None)
    fig.savefig(tmp, dpi=DPI)
    plt.close(fig)
    tmp.replace(path)
    return path


def fig8(cols: dict[str, np.ndarray], rho: float, path: Path, title: str = "",
         arm: bool = True) -> Path:
    """Fig. 8 of the paper (a)–(d) plus the actuator panel, one PNG."""
    t = cols["t"]
    fig, axes = plt.subplots(5, 1, figsize=(10, 12), sharex=True, dpi=DPI)
    ax = axes[0]
    ax.step(t, cols["mode"], where="post", color="k", lw=1, label="plant r(t)")
    believed = cols.get("sigma")
    if believed is not None and len(believed) == len(t) and np.any(believed != cols["mode"]):
        ax.step(t, believed, where="post", color="tab:red", lw=1, ls="--",
                label="believed σ(t)")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_ylabel("mode r(t)")
    ax.set_yticks(sorted(set(int(m) for m in np.unique(cols["mode"]))))
    ax.set_title("(a) mode")
    ax = axes[1]
    ax.plot(t, cols["f"] - cols["nn"], lw=1)
    ax.set_ylabel("f − θ̂ᵀξ  [N·m]" if arm else "f − θ̂ᵀξ")
    ax.set_title("(b) network approximation error")
    ax = axes[2]
    ax.plot(t, cols["d0"] - cols["d0_hat"], lw=1, color="tab:red")
    ax.set_ylabel("d0 − d̂0  [N·m]" if arm else "d0 − d̂0")
    ax.set_title("(c) disturbance observer error")
    ax = axes[3]
    x = cols["x"]
    ax.plot(t, x[:, 0], lw=1, label="x1 [rad]" if arm else "x1")
    ax.plot(t, x[:, 1], lw=1, label="x2 [rad/s]" if arm else "x2")
    if "x_ref" in cols:  # a tracking run: the reference beside the state
        xr = np.asarray(cols["x_ref"])
        ax.plot(t, xr[:, 0], lw=1, ls="--", color="tab:blue", label="r [rad]")
        if xr.shape[1] > 1:
            ax.plot(t, xr[:, 1], lw=1, ls="--", color="tab:orange", label="ṙ [rad/s]")
    ax.axhline(0, color="0.7", lw=0.5)
    ax.legend(loc="upper right")
    ax.set_ylabel("state")
    ax.set_title("(d) states")
    ax = axes[4]
    ax.plot(t, cols["u"], lw=0.8, color="0.6", label="u (commanded)")
    ax.plot(t, cols["sat_u"], lw=1, color="tab:green", label="sat(u) (applied)")
    for s in (rho, -rho):
        ax.axhline(s, color="tab:green", ls="--", lw=0.7)
    lim = max(3 * rho, float(np.percentile(np.abs(cols["u"]), 99)) if t.size else rho)
    ax.set_ylim(-1.1 * lim, 1.1 * lim)
    ax.legend(loc="upper right")
    ax.set_ylabel("torque [N·m]" if arm else "input")
    ax.set_title(f"(e) actuator, ±ρ = ±{rho:g}")
    ax.set_xlabel("time t [s]")
    for a in axes:
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def ms_band(t: np.ndarray, mean: np.ndarray, lo: np.ndarray, hi: np.ndarray, path: Path,
            title: str = "") -> Path:
    """E‖x(t)‖² with its confidence band (mean-square boundedness)."""
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.fill_between(t, lo, hi, alpha=0.3, label="95 % confidence band")
    ax.plot(t, mean, lw=1.2, label="E‖x(t)‖² (Monte Carlo mean)")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("E‖x‖²")
    ax.set_yscale("symlog", linthresh=1e-4)
    ax.grid(alpha=0.3)
    ax.legend()
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def example1_figures(runs: dict[str, dict[str, np.ndarray]], out: Path, prefix: str) -> list[Path]:
    """Analogues of Figs. 2–7: mode path, states without and with disturbances, NN error, z.

    ``runs`` maps labels ("no disturbance", "with disturbance") to columns.
    """
    paths = []
    first = next(iter(runs.values()))
    fig, ax = plt.subplots(figsize=(9, 2.8))
    ax.step(first["t"], first["mode"], where="post", color="k")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("mode r(t)")
    ax.set_title("Fig. 2 analogue: mode path")
    fig.tight_layout()
    paths.append(_save(fig, out / f"{prefix}_fig2_modes.png"))
    for label, cols in runs.items():
        fig, ax = plt.subplots(figsize=(9, 3.5))
        ax.plot(cols["t"], cols["x"][:, 0], label="x1")
        ax.plot(cols["t"], cols["x"][:, 1], label="x2")
        ax.plot(cols["t"], cols["omega"][:, 0] - cols["omega_hat"][:, 0], "--", label="e_ω1")
        ax.plot(cols["t"], cols["omega"][:, 1] - cols["omega_hat"][:, 1], "--", label="e_ω2")
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("states")
        ax.legend()
        ax.grid(alpha=0.3)
        ax.set_title(f"States {label}")
        fig.tight_layout()
        slug = label.replace(" ", "_")
        paths.append(_save(fig, out / f"{prefix}_states_{slug}.png"))
    cols = runs[list(runs)[-1]]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    a1.plot(cols["t"], cols["f"] - cols["nn"])
    a1.set_ylabel("f − θ̂ᵀξ")
    a1.set_title("NN approximation error")
    a2.plot(cols["t"], cols["z"])
    a2.set_ylabel("z")
    a2.set_xlabel("time t [s]")
    a2.set_title("controlled output z")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(_save(fig, out / f"{prefix}_nn_error_and_z.png"))
    return paths


def phase_plane(cols: dict[str, np.ndarray], K: np.ndarray | None, P1: np.ndarray | None,
                rho: float, path: Path, title: str = "", arm: bool = True,
                certified_set: np.ndarray | None = None) -> Path:
    """x1–x2 phase plane: the trajectory (coloured by mode) and the certified ellipsoids
    ε(P1i, c_i), c_i = ρ² / (K_i P1i⁻¹ K_iᵀ) (arm_testbed.synthesis.ellipsoid), one per mode.

    With ``certified_set`` (X, m×m, the saturation-aware set zᵀX⁻¹z ≤ 1 in z = (x, e_ω) of
    arm_testbed.synthesis.invariant_set) the set's x-projection xᵀ(X_xx)⁻¹x ≤ 1 is drawn
    instead (solid), and the share of ticks with V(z) > 1 is printed when the columns carry
    ω and ω̂ (else the share outside the projection)."""
    from arm_testbed.synthesis import ellipsoid

    x, mode = cols["x"], np.asarray(cols["mode"], dtype=int) - 1  # the log's mode is 1-based
    fig, ax = plt.subplots(figsize=(7, 6), dpi=DPI)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    modes = sorted(set(int(m) for m in np.unique(mode))) if mode.size else []
    n = x.shape[1] if x.ndim == 2 else 0
    if certified_set is not None and n and certified_set.shape[0] >= n:
        X = 0.5 * (certified_set + certified_set.T)
        Px = np.linalg.inv(X[:n, :n])
        b = ellipsoid.boundary(Px, 1.0)
        ax.plot(b[:, 0], b[:, 1], ls="-", lw=1.8, color="k",
                label="certified set (x-projection of z'X⁻¹z ≤ 1), every mode")
        if "omega" in cols and "omega_hat" in cols and x.size:
            z = np.hstack([x, np.asarray(cols["omega"]) - np.asarray(cols["omega_hat"])])
            v = np.einsum("ka,ab,kb->k", z, np.linalg.inv(X), z)
            what = f"V(z) > 1 (outside the set): {100 * float(np.mean(v > 1.0)):.1f} % of ticks"
        else:
            v = np.einsum("ka,ab,kb->k", x, Px, x) if x.size else np.zeros(0)
            what = (f"outside the set's x-projection: {100 * float(np.mean(v > 1.0)):.1f} % "
                    "of ticks")
        ax.text(0.02, 0.02, what, transform=ax.transAxes, fontsize=9)
    elif K is not None and P1 is not None:
        lv = ellipsoid.levels(K, P1, rho)
        for i in range(len(K)):
            if np.isfinite(lv[i]):
                b = ellipsoid.boundary(P1[i], float(lv[i]))
                ax.plot(b[:, 0], b[:, 1], ls="--", lw=1.2, color=colours[i % len(colours)],
                        label=f"ε(P1_{i + 1}, {lv[i]:.3g}): |K_{i + 1} x| ≤ ρ")
        inside = ellipsoid.inside(x, mode, P1, lv) if x.size else np.zeros(0, bool)
        left = float(np.mean(~inside)) if inside.size else 0.0
        ax.text(0.02, 0.02, f"outside its mode's ellipsoid: {100 * left:.1f} % of ticks",
                transform=ax.transAxes, fontsize=9)
    for m in modes:  # the trajectory, segment colours by the mode in force
        sel = np.where(mode == m, 1.0, np.nan)
        ax.plot(x[:, 0] * sel, x[:, 1] * sel, lw=0.9, color=colours[m % len(colours)],
                alpha=0.8, label=f"trajectory, mode {m + 1}")
    if x.size:
        ax.plot(x[0, 0], x[0, 1], "ko", ms=5, label="x(0)")
    ax.axhline(0, color="0.8", lw=0.5)
    ax.axvline(0, color="0.8", lw=0.5)
    ax.set_xlabel("x1 [rad]" if arm else "x1")
    ax.set_ylabel("x2 [rad/s]" if arm else "x2")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title or ("phase plane with the certified set" if certified_set is not None
                           else "phase plane with the certified ellipsoids"))
    fig.tight_layout()
    return _save(fig, path)


def degradation_curves(curves: list, path: Path, title: str = "") -> Path:
    """Robustness panels, four per row: each ``(label, unit, levels, metric, lines)`` with
    ``lines`` = {controller: [cell stats (mean/min/max) or None per level]}; the mean with the
    min–max band over seeds against the level index (tick labels: the levels), log y."""
    ncol = 4
    nrow = -(-len(curves) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    for ax, (label, unit, levels, metric, lines) in zip(axes.flat, curves, strict=False):
        idx = np.arange(len(levels))
        for name, stats in lines.items():
            mean = np.array([np.nan if s is None or s["mean"] is None else s["mean"]
                             for s in stats])
            lo = np.array([np.nan if s is None or s["min"] is None else s["min"] for s in stats])
            hi = np.array([np.nan if s is None or s["max"] is None else s["max"] for s in stats])
            line, = ax.plot(idx, mean, marker="o", lw=1.2, label=name)
            ax.fill_between(idx, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        ax.set_xticks(idx, ["ideal", *(f"{v:g}" for v in levels[1:])], fontsize=8)
        ax.set_xlabel(unit, fontsize=8)
        ax.set_title(f"{label}: {metric}", fontsize=9)
        lo_y, hi_y = ax.get_ylim()
        if lo_y > 0 and hi_y / lo_y > 20:  # log only where the curve spans decades
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(curves):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
