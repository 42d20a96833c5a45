"""The measured child process of the memory and sweep rows: ``python -m
arm_testbed.experiments.bench --child OUT.json -- ARGV`` runs ``arm-testbed ARGV`` (with --json)
and writes its JSON object, wall time and peak RSS (of it and its worker processes) to OUT.json."""

from __future__ import annotations

import contextlib
import io
import json
import os
import resource
import threading
import time
from pathlib import Path


def tree_rss_kb(root: int) -> int:
    """Summed VmRSS (kB) of ``root`` and all its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        pid = int(entry.name)
        try:
            with open(f"/proc/{pid}/stat") as f:
                stat = f.read()
            ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
            children.setdefault(ppid, []).append(pid)
            with open(f"/proc/{pid}/statm") as f:
                rss[pid] = int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)
        except (OSError, ValueError, IndexError):
            continue
    total, stack = 0, [root]
    while stack:
        p = stack.pop()
        total += rss.get(p, 0)
        stack.extend(children.get(p, []))
    return total


class RssSampler(threading.Thread):
    """Samples :func:`tree_rss_kb` of this process every ``interval`` s; ``peak`` in kB."""

    def __init__(self, interval: float = 0.02) -> None:
        super().__init__(daemon=True)
        self.interval = interval
        self.peak = 0
        self.samples = 0
        self._stop_event = threading.Event()
        self.ok = Path("/proc").is_dir()

    def run(self) -> None:
        while self.ok and not self._stop_event.is_set():
            self.peak = max(self.peak, tree_rss_kb(os.getpid()))
            self.samples += 1
            self._stop_event.wait(self.interval)

    def stop(self) -> None:
        self._stop_event.set()
        self.join()


def main(out: str, argv: list[str]) -> int:
    """Run ``arm-testbed ARGV`` (a sweep, a run or a replay, with --json) and write its JSON,
    wall time (s) and peak RSS (kB) to ``out``."""
    from arm_testbed import cli

    start = tree_rss_kb(os.getpid()) if Path("/proc").is_dir() else 0
    sampler = RssSampler()
    sampler.start()
    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(argv)
    wall = time.perf_counter() - t0
    sampler.stop()
    ru_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ru_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    text = buf.getvalue().strip()
    summary = json.loads(text.splitlines()[-1]) if rc in (0, 3) and text else None
    peak = max(sampler.peak, ru_self)  # the sampler may miss a short peak of the parent
    Path(out).write_text(json.dumps({
        "rc": rc, "summary": summary, "wall_total_s": wall, "ru_self_kb": ru_self,
        "ru_children_kb": ru_children, "tree_peak_kb": peak, "sampled_peak_kb": sampler.peak,
        "rss_start_kb": start, "rss_samples": sampler.samples,
    }))
    return 0
