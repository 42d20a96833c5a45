"""The composite anti-disturbance controller (eqs. 10, 11, 24) as a fixed-rate discrete system."""
