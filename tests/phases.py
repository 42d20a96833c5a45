"""Signals sent at a named phase of the real CLI (``ARM_TESTBED_PHASES=1`` announces each phase on
stderr), so a test's signal lands where it means to on a fast or a loaded machine."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time

from arm_testbed import paths


def _phases_env() -> dict:
    return dict(os.environ, ARM_TESTBED_PHASES="1")


def signal_at_phase(argv: list[str], phase: str, sig: int, timeout: float = 180,
                    after_s: float = 0.0) -> tuple[int, float, str, str]:
    """Start the real CLI, send ``sig`` as soon as it announces ``phase`` on stderr; returns
    (exit code, seconds from the signal to the process's end, stdout, stderr). ``after_s`` waits
    that long after the announcement (the phase's work is under way), not a guess at start-up."""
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
    try:
        while True:
            line = lines.get(timeout=timeout)
            assert line is not None, f"ended before phase {phase!r}: {''.join(seen)}"
            seen.append(line)
            if line.strip() == f"arm-testbed: phase: {phase}":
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
