"""Hidden Markov model of a compass log over a cell-mapping chain: Viterbi, forward-backward and
:func:`localize`.

Model
-----
Hidden state ``x_t`` (t = 0..T) is the water cell at the t-th log time; ``x_{t+1}`` follows the
chain's transition matrix for interval t (``chain.transition(t, start_record)``: one matrix per
record of a time-varying chain). Reading ``o_t`` (t = 0..T-1) is the compass symbol of interval t.
The joint probability of a path and the readings is::

    pi(x_0) * prod_t P_t[x_t, x_{t+1}] * Q[s_t(x_t, x_{t+1}), o_t] * e(x_T)

where ``Q[s, o]`` (an :class:`Emission`, rows summing to 1 over the 9 symbols) is the
probability of reading ``o`` when the "true symbol" is ``s`` (that of the move, or of the local
flow: :mod:`driftloc.hmm.emission`), and ``e`` an optional end-fix weight.

All probabilities are natural; ``log`` is the natural logarithm; distances are metres unless a
name ends in ``_km``; areas in ``_km2`` are km^2.

Where each part lives
---------------------
============================  ===================================================================
``emission``                  :class:`Emission`: the confusion matrix Q and the true symbols
``packing``                   the uint32 entry code ``cell | symbol << 24``
``structures``                packed per-record structures (predecessors, links, successors),
                              :class:`CompassHMM` that builds and keeps them
``decoding``                  :func:`viterbi`, :func:`path_log_probability`,
                              :func:`forward_backward`
``posterior``                 the forward-backward passes (fused, checkpointed)
``restricted``                the fused path's exact Viterbi restricted by the posterior
``workspace``                 per-thread buffers of the fused passes
``credible``                  :func:`credible_region`, :func:`credible_summary`, per-step summaries
``fixes``                     start and end fixes, the log's start record and interval
``headings``                  a log's own emission table: heading logs (degrees), magnetic north,
                              readings spanning k model steps
``surfacing``                 the end fix as the track's end, the warnings, strict mode
``options``                   :class:`LocalizeOptions`: how :func:`localize` runs, checked once
``localization``              :func:`localize` and its steps: :func:`fix_weights`, :func:`decode`
                              (one chain), :func:`summarise`
``track``                     :class:`Track` (its parts :class:`Credible`, :class:`Regions`,
                              :class:`Outside`, :class:`EndFix`) and its GeoJSON
``inputs``, ``results``       argument checks and errors; :class:`ViterbiResult`, :class:`Posterior`
``kernels/``                  the numba kernels (Viterbi, forward-backward, credible summaries)
============================  ===================================================================

The names below are the public API. Tuning constants (``FUSED_MAX_ENTRIES``,
``PARALLEL_MIN_ENTRIES``, ...) are re-exported for reading; they are read at call time from the
module that defines them, so set them there.
"""

from driftloc.hmm.credible import credible_region, credible_summary
from driftloc.hmm.decoding import (
    BLOCK_STEPS,
    CHUNK_CELLS,
    MAX_DENSE_ENTRIES,
    PARALLEL_MIN_ENTRIES,
    forward_backward,
    path_log_probability,
    viterbi,
)
from driftloc.hmm.emission import Emission, EmissionKind
from driftloc.hmm.fixes import (
    MAX_OFFSET_CELLS,
    StartMode,
    cell_size_m,
    check_interval,
    end_log_weights,
    record_for_time,
    start_distribution,
)
from driftloc.hmm.headings import DEFAULT_COMPASS_SIGMA_DEG, HeadingEmission, log_inputs
from driftloc.hmm.localization import Decoded, Fixes, decode, fix_weights, localize, summarise
from driftloc.hmm.options import EndMode, LocalizeOptions
from driftloc.hmm.packing import CELL_MASK, MAX_CELLS, SYM_SHIFT, pack
from driftloc.hmm.posterior import FUSED_MAX_ENTRIES, PosteriorMethod
from driftloc.hmm.results import Posterior, ViterbiResult
from driftloc.hmm.structures import (
    WEIGHT_TABLE_MAX_BYTES,
    WEIGHT_TABLES_TOTAL_BYTES,
    CompassHMM,
    Links,
    Predecessors,
    Successors,
    build_links,
    build_predecessors,
)
from driftloc.hmm.surfacing import END_P_THRESHOLD
from driftloc.hmm.track import Credible, EndFix, Outside, Regions, Track
from driftloc.hmm.workspace import WORKSPACE_MAX_BYTES

__all__ = [
    "BLOCK_STEPS",
    "CELL_MASK",
    "DEFAULT_COMPASS_SIGMA_DEG",
    "END_P_THRESHOLD",
    "CHUNK_CELLS",
    "FUSED_MAX_ENTRIES",
    "MAX_CELLS",
    "MAX_DENSE_ENTRIES",
    "MAX_OFFSET_CELLS",
    "PARALLEL_MIN_ENTRIES",
    "SYM_SHIFT",
    "WEIGHT_TABLES_TOTAL_BYTES",
    "WEIGHT_TABLE_MAX_BYTES",
    "WORKSPACE_MAX_BYTES",
    "CompassHMM",
    "Credible",
    "Decoded",
    "Emission",
    "EmissionKind",
    "EndFix",
    "EndMode",
    "Fixes",
    "HeadingEmission",
    "Links",
    "LocalizeOptions",
    "Posterior",
    "PosteriorMethod",
    "Outside",
    "Predecessors",
    "Regions",
    "StartMode",
    "Successors",
    "Track",
    "ViterbiResult",
    "build_links",
    "build_predecessors",
    "cell_size_m",
    "check_interval",
    "credible_region",
    "credible_summary",
    "decode",
    "end_log_weights",
    "fix_weights",
    "forward_backward",
    "localize",
    "log_inputs",
    "pack",
    "path_log_probability",
    "record_for_time",
    "start_distribution",
    "summarise",
    "viterbi",
]
