"""Signals sent at a named phase of the real CLI (``ARM_TESTBED_PHASES=1`` announces each phase on
stderr), so a test's signal lands where it means to on a fast or a loaded machine."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

from arm_testbed import paths


def _phases_env() -> dict:
    return dict(os.environ, ARM_TESTBED_PHASES="1")


def signal_at_phase(argv: list[str], phase: str, sig: int, timeout: float = 180,
                    after_s: float = 0.0, after_phase: str | None = None
                    ) -> tuple[int, float, str, str]:
    """Start the real CLI, send ``sig`` as soon as it announces ``phase`` on stderr; returns
    (exit code, seconds from the signal to the process's end, stdout, stderr). ``after_s`` waits
    that long after the announcement (the phase's work is under way), not a guess at start-up;
    with ``after_phase``, only an announcement of ``phase`` after that one counts."""
    proc = subprocess.Popen([sys.executable, "-m", "arm_testbed.cli", *argv], cwd=paths.ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_phases_env())
    lines: queue.Queue = queue.Queue()

    def pump() -> None:
        for line in proc.stderr:
            lines.put(line)
        lines.put(None)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    seen: list[str] = []
    armed = after_phase is None
    try:
        while True:
            line = lines.get(timeout=timeout)
            assert line is not None, f"ended before phase {phase!r}: {''.join(seen)}"
            seen.append(line)
            armed |= line.strip() == f"arm-testbed: phase: {after_phase}"
            if armed and line.strip() == f"arm-testbed: phase: {phase}":
                break
        time.sleep(after_s)
        assert proc.poll() is None, f"ended during phase {phase!r}: {''.join(seen)}"
        sent = time.monotonic()
        proc.send_signal(sig)
        proc.wait(timeout=60)
        elapsed = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(10)
    while not lines.empty():
        line = lines.get()
        if line:
            seen.append(line)
    return proc.returncode, elapsed, proc.stdout.read(), "".join(seen)


def wait_for_part(proc: subprocess.Popen, part: Path, size: int = 900_000) -> None:
    """Wait until the running ``proc`` has written more than ``size`` bytes to ``part`` (its
    episode is under way); AssertionError when it ended or stalled for 120 s before that."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if part.exists() and part.stat().st_size > size:
            return
        time.sleep(0.02)
    raise AssertionError("the run ended or stalled before the signal could be sent")
