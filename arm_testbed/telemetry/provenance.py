"""What is needed to reproduce a run: inputs' contents, seed, the rate completion used,
package versions, physics and control steps."""

from __future__ import annotations

import platform
from datetime import UTC, datetime
from pathlib import Path

from arm_testbed import paths
from arm_testbed.control.params import ControllerParams
from arm_testbed.model.scenario import Scenario
from arm_testbed.platform_fingerprint import fingerprint, package_version
from arm_testbed.version import __version__

PACKAGES = ("mujoco", "numpy", "numba", "scipy", "cvxpy", "clarabel", "rerun-sdk", "mcap")


def versions() -> dict[str, str]:
    out = {"arm-testbed": __version__, "python": platform.python_version()}
    for name in PACKAGES:
        out[name] = package_version(name)
    return out


def portable_spec(spec: str | None) -> str | None:
    """A plug-in spec ``path/to/file.py:Class`` with its path made portable (relative to the
    project, else the file's name); a ``module:Class`` spec as it is."""
    if not spec or ":" not in spec:
        return spec
    target, cls = spec.rsplit(":", 1)
    if not target.endswith(".py"):
        return spec
    p = Path(target).expanduser()
    name = paths.portable(p)
    return f"{name.split(' (sha256 ')[0]}:{cls}"


def portable_plugin(rec: dict) -> dict:
    """A plug-in's record (``PluginSpec.record()``) with every path made portable."""
    out = dict(rec)
    out["spec"] = portable_spec(rec.get("spec"))
    for key in ("target", "source_path", "params_path"):
        v = rec.get(key)
        if v and (key != "target" or str(v).endswith(".py")):
            out[key] = paths.portable(v)
    return out


def run_record(sc: Scenario, params: ControllerParams, seed: int, duration_s: float,
               generator, rates_drawn: bool, overrides: dict | None = None) -> dict:
    """A JSON-serialisable record; replay --verify re-simulates from it alone."""
    out = {
        "format": "arm-testbed-run/1",
        "scenario_name": sc.name,
        # files named relative to the project, else by name and SHA-256 (paths.portable): a
        # log names no absolute path of the machine that wrote it
        "scenario_path": paths.portable(sc.path),
        "scenario_toml": sc.text,
        "mode_table_toml": sc.mode_table_text,
        "mjcf": sc.model_path.read_text() if sc.model_path else "",
        "controller_path": paths.portable(params.path) if params.path else "",
        "controller_toml": params.text,
        "controller_overrides": overrides or {},
        # a plug-in: its spec, its file's SHA-256 and its arguments (replay --verify imports
        # it only when the user names it again with --controller)
        "controller_plugin": portable_plugin(params.record()) if params.is_plugin else None,
        "seed": int(seed),
        "duration_s": float(duration_s),
        "physics_dt_s": sc.physics_dt_s,
        "control_dt_s": params.period_s,
        "torque_limit": sc.system.torque_limit,
        "transition_rates": [[float(v) for v in row] for row in generator],
        "rates_drawn_from_seed": bool(rates_drawn),
        "versions": versions(),
        # CPU, ISA features, OS, libc, BLAS (replay --verify names what differs)
        "platform": fingerprint(),
        "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    if getattr(sc, "randomize", None) is not None:  # the true plant's distributions (additive)
        out["randomize"] = sc.randomize.as_dict()
    return out
