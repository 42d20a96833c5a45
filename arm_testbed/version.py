"""The package's version (the root package re-exports it as ``arm_testbed.__version__``)."""

__version__ = "0.1.0"
