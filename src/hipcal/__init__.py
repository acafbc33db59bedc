"""hipcal: kinematics, error modelling, calibration and compensation of 2(3HUS+S) hip simulators."""

from hipcal.errors import InputError, SolveError

__all__ = ["InputError", "SolveError"]
__version__ = "0.1.0"
