"""hipcal: kinematics, error modelling, calibration and compensation of 2(3HUS+S) hip simulators.

The public API, by stage of the data flow (each name lives in the module shown;
they are imported on first use, so ``import hipcal`` stays light):

- machine: ``Machine``, ``default_machine``, ``read_machine``, ``write_machine``
- names / params / model: ``parameter_names``, ``ErrorParameters``, ``Model``, ``read_model``,
  ``write_model``
- transforms: ``matrices_from_euler``, ``euler_from_matrices``, ``rotation_log``, ``body_rates``
- kinematics / geometry: ``inverse_kinematics``, ``forward_kinematics``, ``ik_jacobians``,
  ``fk_jacobian``, ``leg_geometry``
- motion: ``gait_attitudes``, ``sample_times``, ``trajectory``, ``poses_from_spec``,
  ``register_gait_law``, ``interpolate_attitudes``
- data / simulate: ``read_dataset``, ``write_dataset``, ``random_errors``
- sensor / identify / estimators: ``sensor_model``, ``register_sensor_model``,
  ``identifiability``, ``attitude_residuals``, ``estimate``, ``register_estimator``
- latency (SPEC §12): ``attitude_rates``

``simulate``, ``validate`` and ``calibrate`` share their module's name, so they are
called as ``hipcal.simulate.simulate``, ``hipcal.validate.validate`` and
``hipcal.calibrate.calibrate``.
- compensate: ``command_modules``
- adjust (platform-2 slider shims, issue 14): ``adjust_sliders``, ``write_adjustment``
- limits / plan / predict: ``joint_usage``, ``check_trajectory``, ``check_poses``,
  ``candidate_pool``, ``plan_poses``, ``predict_accuracy``, ``predict_dynamic``
- report: ``write_report``, ``FigureWorkers``
"""

from __future__ import annotations

import importlib

from hipcal.errors import InputError, SolveError

__version__ = "0.1.0"

_WHERE = {
    "Machine": "machine", "default_machine": "machine", "read_machine": "machine",
    "write_machine": "machine",
    "ErrorParameters": "params", "Model": "model", "read_model": "model",
    "write_model": "model", "parameter_names": "names",
    "matrices_from_euler": "transforms", "euler_from_matrices": "transforms",
    "rotation_log": "transforms", "body_rates": "transforms",
    "inverse_kinematics": "kinematics", "forward_kinematics": "kinematics",
    "ik_jacobians": "kinematics", "fk_jacobian": "kinematics", "leg_geometry": "geometry",
    "gait_attitudes": "motion", "sample_times": "motion", "trajectory": "motion",
    "poses_from_spec": "motion", "register_gait_law": "motion",
    "interpolate_attitudes": "motion",
    "read_dataset": "data", "write_dataset": "data",
    "random_errors": "simulate",
    "sensor_model": "sensor", "register_sensor_model": "sensor",
    "identifiability": "identify", "attitude_residuals": "identify",
    "check_memory": "identify", "compiled_kernels": "backend",
    "estimate": "estimators", "register_estimator": "estimators", "fit_priors": "priors",
    "attitude_rates": "latency",
    "command_modules": "compensate",
    "adjust_sliders": "adjust", "write_adjustment": "adjust_report",
    "joint_usage": "limits", "check_trajectory": "limits", "check_poses": "limits",
    "combine_checks": "limits",
    "candidate_pool": "plan.pool", "plan_poses": "plan.selection", "predict_accuracy": "predict",
    "predict_dynamic": "predict",
    "write_report": "report", "FigureWorkers": "report.workers",
}

__all__ = ["InputError", "SolveError", "__version__", *_WHERE]


def __getattr__(name: str) -> object:
    if name in _WHERE:
        return getattr(importlib.import_module(f"hipcal.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hipcal' has no attribute {name!r}")
