"""The mathematical model: the scenario, the Markov jump system and its mode process, the
disturbances and exosystem, and the readers of their data files."""
