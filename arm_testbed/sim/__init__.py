"""Simulation: one episode, batches of episodes, Monte Carlo, and the metrics computed from them."""
