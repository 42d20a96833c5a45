"""The Rerun recording's columns (telemetry/rerun_columns.py) are the arrays the SDK's own
archetypes (``rr.Scalars``, ``rr.Transform3D``, ``rr.Ellipsoids3D``) build from the same rows:
same entities, descriptors, Arrow types and values, for a real episode's blocks written in
several calls and sent as one batch."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from arm_testbed.commands import runner
from arm_testbed.sim.episode import run_episode
from arm_testbed.telemetry.outputs import arm_geometry
from arm_testbed.telemetry.rerun_columns import RowBatch, arrow_kinds
from arm_testbed.telemetry.rerun_log import TIMELINE, RerunLog, mode_colour

RHO = 2.0


def sdk_chunks(rr, cols: dict, a: int, b: int, radii: np.ndarray) -> dict[str, tuple]:
    """What the SDK's archetypes make of ticks [a, b): entity -> (times, {descriptor: array})."""
    ns = np.rint(cols["t"][a:b] * 1e9).astype(np.int64)
    times = rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]")).as_arrow_array()
    out: dict[str, tuple] = {}

    def put(path, ts, columns):
        out[path] = (ts, {str(c.component_descriptor()): c.as_arrow_array() for c in columns})

    def scalars(path, values):
        put(path, times, rr.Scalars.columns(scalars=np.ascontiguousarray(values)))

    x = cols["x"][a:b]
    for i in range(x.shape[1]):
        scalars(f"signals/x/x{i + 1}", x[:, i])
    for i in range(cols["x_ref"].shape[1]):
        scalars(f"signals/x/x{i + 1}/ref", cols["x_ref"][a:b, i])
    mode = cols["mode"][a:b]
    scalars("signals/mode", np.stack((mode, cols["sigma"][a:b]), axis=1).astype(np.float64))
    scalars("signals/d0", np.stack((cols["d0"][a:b], cols["d0_hat"][a:b]), axis=1))
    scalars("signals/f", np.stack((cols["f"][a:b], cols["nn"][a:b]), axis=1))
    scalars("signals/u/u", np.stack((cols["u"][a:b], cols["sat_u"][a:b]), axis=1))
    scalars("signals/theta_norm", cols["theta_norm"][a:b])
    scalars("signals/d3", cols["d3"][a:b])
    scalars("signals/disturbance", np.stack((cols["d1"][a:b], cols["d2"][a:b], cols["F"][a:b]), axis=1))
    scalars("signals/load", cols["d_load"][a:b])
    for name in ("theta", "z", "omega", "omega_hat"):
        scalars(f"signals/{name}", cols[name][a:b])
    ends = [0, b - a - 1] if b - a > 1 else [0]
    rho_t = rr.TimeColumn(TIMELINE, duration=ns[ends].astype("timedelta64[ns]")).as_arrow_array()
    put("signals/u/rho", rho_t, rr.Scalars.columns(scalars=np.tile([RHO, -RHO], (len(ends), 1))))
    q = cols["link_quat"][a:b]
    put("world/link", times, rr.Transform3D.columns(
        translation=np.zeros((b - a, 3)), quaternion=np.ascontiguousarray(q[:, [1, 2, 3, 0]])))
    m = np.clip(mode, 1, len(radii)) - 1
    colours = np.array([mode_colour(i + 1) for i in range(len(radii))], dtype=np.uint8)[m]
    put("world/payload", times, rr.Ellipsoids3D.columns(
        centers=np.ascontiguousarray(cols["payload_pos"][a:b]),
        half_sizes=np.repeat(radii[m][:, None], 3, axis=1), colors=colours))
    return out


@pytest.fixture(scope="module")
def blocks():
    """A real episode's blocks (2.3 s: blocks of 1000, 1000 and 300 ticks; a mode switch)."""
    sc, params = runner.load_setup("example2", None)
    got = []
    run_episode(sc, params, seed=4, duration_s=2.3,
                on_block=lambda r, c: got.append({k: np.array(v) for k, v in c.items()}))
    return sc, got


def test_batched_columns_equal_the_sdk_archetypes(blocks):
    import rerun as rr

    sc, got = blocks
    geometry = arm_geometry(sc)
    radii = np.asarray(geometry["payload_radius_m"], dtype=np.float64)
    log = RerunLog(None, geometry=geometry, rho=RHO, n_states=2, recording_name="t",
                   reference=True)
    writes = [(got[0], 0, 1000), (got[1], 0, 1), (got[1], 1, 1000), (got[2], 0, len(got[2]["t"]))]
    entities = log._entities(got[0])
    batch = RowBatch(entities, arrow_kinds(rr, radii, [mode_colour(i + 1) for i in range(len(radii))]),
                     got[0], 10_000)
    for cols, a, b in writes:
        batch.add(cols, a, b)
    mine = {path: (idx[0].as_arrow_array(), {str(c.component_descriptor()): c.as_arrow_array()
                                             for c in columns})
            for path, idx, columns in batch.chunks(RHO, TIMELINE)}
    sdk = [sdk_chunks(rr, cols, a, b, radii) for cols, a, b in writes]
    assert set(mine) == set(sdk[0])
    assert "signals/x/x1/ref" in mine and "signals/load" in mine
    for path, (times, comps) in mine.items():
        want_t = pa.concat_arrays([s[path][0] for s in sdk])
        assert times.type == want_t.type and times.equals(want_t), path
        assert set(comps) == set(sdk[0][path][1]), path
        for d, arr in comps.items():
            want = pa.concat_arrays([s[path][1][d] for s in sdk])
            assert arr.type == want.type and arr.equals(want), (path, d)
    log.close()
