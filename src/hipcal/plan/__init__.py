"""Calibration experiment design: which poses to measure (issue 4; SPEC §7.3, §7.4, §7.7).

Which poses a lab measures decides how accurate the calibrated machine can be.
This package plans them; :mod:`hipcal.predict` predicts the result without any
measured data and :func:`monte_carlo_accuracy` checks the prediction.

- :mod:`hipcal.plan.pool`: feasible candidate poses (:func:`candidate_pool`).
- :mod:`hipcal.plan.criteria`: per-pose information and the criteria d, a, e, o1,
  o3 (:func:`pose_information`, :func:`design_scores`).
- :mod:`hipcal.plan.selection`: greedy selection and Fedorov exchange
  (:func:`select_poses`), the whole plan (:func:`plan_poses`, :class:`Plan`).
- :mod:`hipcal.plan.montecarlo`: simulated calibrations on a design
  (:func:`monte_carlo_accuracy`).

The design itself (:class:`hipcal.design.Design`) and its predicted accuracy
(:func:`hipcal.predict.predict_accuracy`) have their own modules; their names are
re-exported here too. Names are imported on first use (as in :mod:`hipcal`), so
:mod:`hipcal.predict` can use :mod:`hipcal.plan.pool` without importing the rest.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "DEFAULT_POOL": "plan.pool", "PAPER_PLAN": "plan.pool", "PAPER_LAW": "plan.pool",
    "REJECTION_REASONS": "plan.pool", "Pool": "plan.pool", "candidate_pool": "plan.pool",
    "CRITERIA": "plan.criteria", "CRITERION_NAMES": "plan.criteria",
    "Information": "plan.criteria", "pose_information": "plan.criteria",
    "DesignScores": "plan.criteria", "design_scores": "plan.criteria",
    "Progress": "plan.selection", "Selection": "plan.selection",
    "select_poses": "plan.selection", "Plan": "plan.selection", "plan_poses": "plan.selection",
    "check_pool_size": "plan.selection", "PLAN_MEMORY_BYTES": "plan.selection",
    "MonteCarloAccuracy": "plan.montecarlo", "monte_carlo_accuracy": "plan.montecarlo",
    "REFERENCE_SIGMA_DEG": "design", "PLAN_SENSORS": "design",
    "DEFAULT_EVALUATION": "predict", "EVALUATION_SEED": "predict",
    "PoseSetAccuracy": "predict", "Prediction": "predict", "predict_accuracy": "predict",
    "predicted_for_dataset": "predict",
}

__all__ = list(_WHERE)


def __getattr__(name: str) -> object:
    if name in _WHERE:
        return getattr(importlib.import_module(f"hipcal.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hipcal.plan' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
