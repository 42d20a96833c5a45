"""Telemetry: a columnar per-tick recorder, MCAP and Rerun writers, and log reading."""
