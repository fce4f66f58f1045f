"""Calibration: fitting the HMM's motion certainty ``r`` and compass accuracy ``q`` to a fleet's
logs with surfacing fixes, by maximum likelihood over a grid.

=============  ==============================================================================
``fit``        :func:`calibrate_logs` and its :class:`LogFit`: the likelihood grid, the
               held-back logs' gain; the per-log pieces (:func:`log_likelihood`,
               :func:`final_miss_km`, :func:`split_logs`, :func:`unusable`)
``model``      :func:`calibrate_model`: a model's chain rebuilt from its ROMS source per ``r``,
               fitted, and the new model version carrying the fit (``driftloc calibrate``, the
               service's calibration job)
=============  ==============================================================================

The grid search on simulated drifters (:func:`driftloc.evaluation.calibrate`) is an evaluation
and lives there.
"""

from driftloc.calibration.fit import (
    HOLDOUT,
    Q_GRID,
    R_GRID,
    LogFit,
    calibrate_logs,
    chains_by_r,
    final_miss_km,
    log_likelihood,
    split_logs,
    unusable,
)
from driftloc.calibration.model import CalibratedModel, calibrate_model, fit_record

__all__ = [
    "HOLDOUT",
    "Q_GRID",
    "R_GRID",
    "CalibratedModel",
    "LogFit",
    "calibrate_logs",
    "calibrate_model",
    "chains_by_r",
    "final_miss_km",
    "fit_record",
    "log_likelihood",
    "split_logs",
    "unusable",
]
