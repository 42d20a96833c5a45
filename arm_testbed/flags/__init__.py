"""The command-line flags of each command, one module per command, each with
``register(subparsers)``.

These modules import nothing heavy (no numpy, MuJoCo, numba, scipy, cvxpy, Rerun or
matplotlib), so that ``arm-testbed --help`` and ``arm-testbed COMMAND --help`` answer at once;
each parser's ``func`` imports the command's body (``arm_testbed.commands.<name>``) only when
the command runs.
"""
