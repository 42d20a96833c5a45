"""The compiled episode kernel gives the bits of the Python tick loop it replaced (stored
references: tests/data/kernel_reference.json, sweep_reference.json)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests import kernel_reference as ref


@pytest.mark.parametrize("case", ref.CASES, ids=[c[0] for c in ref.CASES])
def test_columns_bit_identical_to_reference(case):
    from arm_testbed.sim.episode import run_episode

    want = json.loads(ref.REFERENCE.read_text())[case[0]]
    sc, params, seed, duration = ref.case_setup(case)
    res = run_episode(sc, params, seed=seed, duration_s=duration, keep_columns=True)
    got = ref.describe(res.columns, res.stop_reason)
    assert got["rows"] == want["rows"] and got["stop_reason"] == want["stop_reason"]
    bad = [k for k in ref.COLUMNS if got["sha256"][k] != want["sha256"][k]]
    assert not bad, (bad, got["x_last"], want["x_last"])


def test_sweep_bit_identical_to_reference():
    from arm_testbed.sim.montecarlo import sweep

    want = json.loads(ref.SWEEP_REFERENCE.read_text())
    res = sweep("example2", None, {}, workers=1, **ref.SWEEP_KW)
    s = res.summary()
    for k, v in want["summary"].items():
        assert s[k] == v, k
    np.testing.assert_array_equal(res.ms_mean, want["ms_mean"])
