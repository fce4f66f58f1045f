"""Evaluation: the paper's three experiments, with baselines, in several truth settings.

A drifter is simulated, its compass log is written as a real one would be, every method
localizes it from the log alone, and the errors against the truth are recorded. One module (or
package) per concept:

=========================  ==========================================================================
``config``                 :class:`EvaluationConfig`, every knob of an evaluation
``truth/``                 truth generators: an ocean (true motion) and a compass (the log), paired
                           by a named :class:`~driftloc.evaluation.truth.Setting`
``methods/``               the localization methods behind one :class:`~driftloc.evaluation.methods.Method`
                           interface: HMM (Viterbi, four start / end choices), dead reckoning,
                           particle filter, straight line
``metrics``                track errors (final, summed, mean km) and facts about a true track
``runner``                 the plan of drifters, their seeds, :func:`run_evaluation`
``results``                :class:`RunRecord` rows and the :class:`EvaluationReport`
``stats``                  paired comparisons, bootstrap intervals
``report/``                the tables and figures: ``summary.md`` and the report directory, and the
                           tables of ``docs/evaluation.md`` (``report.page``; the page is filled by
                           ``python docs/evaluation_page.py``)
``calibrate``              grid search over the HMM's ``r`` and ``q`` on held-out drifters (the fit
                           to real logs is :mod:`driftloc.calibration`)
``cli``                    ``driftloc evaluate``
``calibrate_cli``          ``driftloc calibrate`` (the fit is :func:`driftloc.calibration.calibrate_model`)
=========================  ==========================================================================

New truth settings and methods plug in through ``run_evaluation(..., plugins=[...])``.
"""

from driftloc.evaluation.calibrate import CalibrationResult, calibrate
from driftloc.evaluation.config import EXPERIMENTS, METHODS, EvaluationConfig
from driftloc.evaluation.methods import BUILTIN_METHODS, Estimate, Method, MethodContext
from driftloc.evaluation.metrics import METRICS, TrackErrors, track_errors
from driftloc.evaluation.report import summary_markdown, write_report
from driftloc.evaluation.results import CSV_FIELDS, EvaluationReport, ExampleTrack, RunRecord
from driftloc.evaluation.runner import evaluation_regions, run_evaluation, run_seed
from driftloc.evaluation.stats import Comparison, bootstrap_interval
from driftloc.evaluation.truth import SETTINGS, Compass, Ocean, Setting, TruthContext

__all__ = [
    "BUILTIN_METHODS",
    "CSV_FIELDS",
    "EXPERIMENTS",
    "METHODS",
    "METRICS",
    "SETTINGS",
    "CalibrationResult",
    "Comparison",
    "Compass",
    "Estimate",
    "EvaluationConfig",
    "EvaluationReport",
    "ExampleTrack",
    "Method",
    "MethodContext",
    "Ocean",
    "RunRecord",
    "Setting",
    "TrackErrors",
    "TruthContext",
    "bootstrap_interval",
    "calibrate",
    "evaluation_regions",
    "run_evaluation",
    "run_seed",
    "summary_markdown",
    "track_errors",
    "write_report",
]
