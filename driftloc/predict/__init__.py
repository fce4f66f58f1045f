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

The public names below load their module on first use (PEP 562), so ``driftloc predict``'s
argument parser (``driftloc.predict.cli``) costs no scientific import.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_WHERE = {
    "LEVELS": "summary",
    "Forecast": "summary",
    "Prediction": "summary",
    "Region": "summary",
    "region_of": "summary",
    "summarise": "summary",
    "PredictionTimeError": "forward",
    "Propagated": "forward",
    "Start": "forward",
    "as_time": "forward",
    "fix_start": "forward",
    "posterior_start": "forward",
    "propagate": "forward",
    "requested_steps": "forward",
    "model_info": "forecast",
    "model_members": "forecast",
    "predict": "forecast",
    "predict_model": "forecast",
    "track_start": "forecast",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'driftloc.predict' has no attribute {name!r}")
    value = getattr(import_module(f"driftloc.predict.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
