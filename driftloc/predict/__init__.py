"""Forward prediction: where a drifter will be (or is, when overdue) from its last known state.

============  =====================================================================================
``forward``   the start (:func:`fix_start`, :func:`posterior_start`) and :func:`propagate`: the
              distribution through the chains' matrices on the forecast clock, mixed over members
``summary``   :class:`Prediction`: most likely cell, mean, 50 % / 90 % regions, outside, metastable
              region; :class:`Forecast` and its JSON / GeoJSON
``forecast``  :func:`predict`, :func:`predict_model`, :func:`track_start`
``cli``       ``driftloc predict``
``plot``      the PNG map of the regions over the coast
============  =====================================================================================
"""

from driftloc.predict.forecast import model_info, model_members, predict, predict_model, track_start
from driftloc.predict.forward import (
    PredictionTimeError,
    Propagated,
    Start,
    fix_start,
    posterior_start,
    propagate,
    requested_steps,
)
from driftloc.predict.summary import LEVELS, Forecast, Prediction, Region, region_of, summarise

__all__ = [
    "LEVELS",
    "Forecast",
    "Prediction",
    "PredictionTimeError",
    "Propagated",
    "Region",
    "Start",
    "fix_start",
    "model_info",
    "model_members",
    "posterior_start",
    "predict",
    "predict_model",
    "propagate",
    "region_of",
    "requested_steps",
    "summarise",
    "track_start",
]
