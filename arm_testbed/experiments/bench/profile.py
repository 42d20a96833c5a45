"""`bench --profile`: where one `arm-testbed run` episode's time goes."""

from __future__ import annotations

import io
import tempfile

from arm_testbed.experiments.bench.common import SCENARIO, run_cli


def profile(duration_s: float = 10.0, top: int = 30) -> str:
    """Profile one `arm-testbed run` episode with full telemetry (pyinstrument if installed,
    else cProfile) and return the top of the profile as text."""
    import importlib.util

    with tempfile.TemporaryDirectory(prefix="arm-bench-prof-") as tmp:
        argv = ["run", "--scenario", SCENARIO, "--duration", f"{duration_s:g}", "--out", tmp,
                "--name", "prof", "--json", "--force", "--no-figure"]
        run_cli(["run", "--scenario", SCENARIO, "--duration", "0.1", "--out", tmp, "--name",
                  "warm", "--json", "--force", "--no-figure"])  # imports, first calls: not profiled
        if importlib.util.find_spec("pyinstrument") is not None:
            from pyinstrument import Profiler

            prof = Profiler(interval=0.0005)
            prof.start()
            js, _ = run_cli(argv)
            prof.stop()
            text = prof.output_text(unicode=True, color=False)
            head = f"pyinstrument, one {duration_s:g} s episode (wall {js['wall_s']:.2f} s)\n"
            return head + text
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
        js, total = run_cli(argv)
        prof.disable()
        buf = io.StringIO()
        st = pstats.Stats(prof, stream=buf)
        buf.write(f"cProfile (pyinstrument not installed), one {duration_s:g} s episode with "
                  f"MCAP + RRD: run_episode {js['wall_s']:.2f} s, `run` {total:.2f} s "
                  f"(profiler overhead included)\n\n== by own time ==\n")
        st.sort_stats("tottime").print_stats(top)
        buf.write("\n== by cumulative time ==\n")
        st.sort_stats("cumulative").print_stats(top)
        return buf.getvalue()
