"""arm-testbed: a MuJoCo testbed for composite anti-disturbance control of Markovian jump systems.

Implements Wei, Liu, Zong, Shen, "Composite anti-disturbance control for uncertain Markovian
jump systems with actuator saturation based disturbance observer and adaptive neural network",
J. Franklin Inst. 356 (2019) 6926-6945, on a physical single-link arm stepped in MuJoCo.

Python API (arm_testbed/api.py): ``load_scenario``, ``load_controller``, ``simulate``, ``sweep``,
``Result``; the controller protocol ``Controller`` (arm_testbed/control/protocol.py). The
Gymnasium environment ``arm_testbed/MarkovArm-v0`` is registered by ``import
arm_testbed.gym_env`` (or by importing arm_testbed after gymnasium); the id
``"arm_testbed.gym_env:arm_testbed/MarkovArm-v0"`` makes ``gym.make`` import it, in any process.
"""

import sys

from arm_testbed import compile_cache as _compile_cache
from arm_testbed.version import __version__

_compile_cache.configure()  # before any module imports numba

_API = {"load_scenario": "arm_testbed.api", "load_controller": "arm_testbed.api",
        "simulate": "arm_testbed.api", "sweep": "arm_testbed.api", "Result": "arm_testbed.api",
        "Controller": "arm_testbed.control.protocol"}
__all__ = ["Controller", "Result", "__version__", "load_controller", "load_scenario", "simulate",
           "sweep"]


def __getattr__(name: str):
    """The API is imported on first use, so that `arm-testbed --help` stays fast."""
    if name in _API:
        import importlib

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'arm_testbed' has no attribute {name!r}")


if "gymnasium" in sys.modules:  # gymnasium already loaded: register the env at no extra cost
    import arm_testbed.gym_env  # noqa: F401
