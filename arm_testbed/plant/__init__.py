"""Plants: the MuJoCo arm, the analytic model of eq. (51) and the scipy ODE reference."""
