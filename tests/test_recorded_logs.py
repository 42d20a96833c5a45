"""Logs recorded on another machine re-simulate bit for bit here.

tests/data/recorded/ holds logs written by `arm-testbed run` on one machine (its platform
fingerprint is inside each log; tests/data/recorded/README.md names it). Every machine that runs
the suite — CI, a user's laptop, a cluster node — re-simulates them with `replay --verify`, so a
pass there is the portability issue's "a log made on one machine verifies on another". The logs
also stand for "existing logs still read": a change that makes them unreadable or changes the
simulated bits fails here, and they are then regenerated with the commands in the README.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from arm_testbed import platform_fingerprint as pf
from tests.conftest import cli

RECORDED = Path(__file__).parent / "data" / "recorded"
LOGS = sorted(RECORDED.glob("*.mcap"))


def test_the_recorded_logs_are_there():
    assert [p.name for p in LOGS] == ["example2_realistic_seed2_1s.mcap",
                                      "example2_seed2_1s.mcap"]


@pytest.mark.parametrize("log", LOGS, ids=[p.stem for p in LOGS])
def test_a_log_recorded_elsewhere_verifies_bit_for_bit_here(log: Path, tmp_path: Path):
    """`replay --verify` of the stored log: every tick identical; where this machine's platform
    differs from the recording's, the report names the fields (and still compares)."""
    copy = tmp_path / log.name  # replay writes nothing next to the log, but keep data read-only
    copy.write_bytes(log.read_bytes())
    out = cli("replay", str(copy), "--verify", "--json", timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout)
    assert got["complete"] and got["metrics_match_run"] is True
    assert got["ticks"] == 1000 and got["log_stride"] == 1
    assert got["verify"] == {"identical": True, "compared_ticks": 1000, "first_difference": None,
                             "outcome": "identical", "resimulated_ticks": 1000}
    recorded = got["platform"]
    assert recorded["cpu_model"] and recorded["numba_cpu"]
    assert got["platform_differs"] == pf.differences(recorded, pf.fingerprint())
    if got["platform_differs"]:
        assert "written on another platform" in out.stderr
    print(f"{log.name}: recorded on {recorded['cpu_model']} ({recorded['numba_cpu']}), "
          f"verified on {pf.fingerprint()['cpu_model']}; differing: {got['platform_differs']}")
