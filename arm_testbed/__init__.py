"""arm-testbed: a MuJoCo testbed for composite anti-disturbance control of Markovian jump systems.

Implements Wei, Liu, Zong, Shen, "Composite anti-disturbance control for uncertain Markovian
jump systems with actuator saturation based disturbance observer and adaptive neural network",
J. Franklin Inst. 356 (2019) 6926-6945, on a physical single-link arm stepped in MuJoCo.
"""

__version__ = "0.1.0"

from arm_testbed import compile_cache as _compile_cache

_compile_cache.configure()  # before any module imports numba
