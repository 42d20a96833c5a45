"""Experiments built on the simulator: ablation, the reproduction report, figures and benchmarks."""
