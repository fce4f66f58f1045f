"""The HMM's track, the Viterbi path (:func:`driftloc.hmm.viterbi`, the cells that
:func:`driftloc.hmm.localize` returns), under four choices of start and end.

``hmm``: all start mass on the start fix's cell, end fix ignored; ``hmm_neighbourhood``: start
uniform over the cells within ``config.ring`` grid steps (the paper's "probabilistic" start);
``hmm_uniform``: start uniform over all water; ``hmm_end``: deterministic start plus the soft
end fix (Gaussian, ``config.end_sigma_km``). Calling ``viterbi`` directly skips the
forward-backward summaries the evaluation does not use. An open chain is decoded with its
"left the domain" state (:meth:`CompassHMM.with_outside`); a path that leaves is placed where
it crossed the edge.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from driftloc.evaluation.methods.base import Estimate, Estimator, Method, MethodContext, log_fixes
from driftloc.hmm import CompassHMM, viterbi
from driftloc.log import CompassLog


def viterbi_estimator(ctx: MethodContext, start: str, use_end: bool) -> Estimator:
    """The Viterbi track with start distribution ``start`` (``"deterministic"``,
    ``"neighbourhood"`` or ``"uniform"``) and, when ``use_end``, the soft end fix."""
    cfg = ctx.config
    ring = cfg.ring if start == "neighbourhood" else None

    def estimate(log: CompassLog, rng: np.random.Generator) -> Estimate:
        pi, end = log_fixes(ctx, log, start, use_end, ring=ring)
        return viterbi_track(ctx.hmm, log, pi, end, cfg.start_record)

    return estimate


def viterbi_track(
    hmm: CompassHMM, log: CompassLog, pi: NDArray[np.float64], end: NDArray[np.float64] | None, start_record: int
) -> Estimate:
    """The Viterbi path of ``log`` on ``hmm`` from the ``(N,)`` start distribution and end-fix
    log-weights (``None``: no end fix); an open chain is decoded with its "left the domain"
    state, as localize() decodes it, and a path that leaves is placed where it crossed the edge."""
    wo, model = hmm.with_outside() if hmm.chain.leaks else (None, hmm)
    if wo is not None:
        pi = wo.embed(pi / pi.sum(), 0.0)
        end = None if end is None else wo.embed(end, -np.inf)
    path = viterbi(model, log.observations, pi, end_log=end, start_record=start_record).path
    states = model.chain.grid
    return Estimate(
        lon=states.lon[path].astype(np.float64),
        lat=states.lat[path].astype(np.float64),
        x=states.x[path].astype(np.float64),
        y=states.y[path].astype(np.float64),
    )


HMM = Method(
    name="hmm",
    label="HMM",
    prepare=lambda ctx: viterbi_estimator(ctx, "deterministic", False),
    colour="#1f77b4",
    uses="start fix, readings",
    how="Viterbi path (`driftloc.hmm.viterbi`, what `localize` returns), π on the start cell",
)
HMM_NEIGHBOURHOOD = Method(
    name="hmm_neighbourhood",
    label="HMM, neighbourhood start",
    prepare=lambda ctx: viterbi_estimator(ctx, "neighbourhood", False),
    colour="#17becf",
    uses="start fix, readings",
    how='π uniform over the {ring} ring (the paper\'s "probabilistic" start)',
)
HMM_UNIFORM = Method(
    name="hmm_uniform",
    label="HMM, uniform start",
    prepare=lambda ctx: viterbi_estimator(ctx, "uniform", False),
    colour="#9467bd",
    uses="readings",
    how="π uniform over all water (baseline: what the start fix is worth)",
)
HMM_END = Method(
    name="hmm_end",
    label="HMM + end fix",
    prepare=lambda ctx: viterbi_estimator(ctx, "deterministic", True),
    uses_end_fix=True,
    colour="#2ca02c",
    uses="both fixes, readings",
    how="Viterbi with the soft end fix (Gaussian, σ = {end_sigma})",
)
