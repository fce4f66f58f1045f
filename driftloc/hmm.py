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
probability of reading ``o`` when the "true symbol" is ``s``, and ``e`` an optional end-fix
weight. Two choices of the true symbol ``s_t``:

``"move"`` (default)
    The symbol of the transition itself: the sector of the vector from the centre of ``x_t`` to
    the centre of ``x_{t+1}``, or ``idle`` when ``x_{t+1} == x_t``
    (:func:`driftloc.compass.move_direction`). This is what the compass measures (the direction
    the drifter moved) and it discriminates between the successors of a cell: a GCM row spreads
    ``1 - r`` over several neighbours, and an ``E`` reading tells the eastern successor from the
    western one. It is the default because with it the readings carry information beyond the
    model's own flow: under forecast error the real drifter does not follow the forecast flow, and
    the readings of its actual moves are what pulls the estimate back.
``"flow"`` (the paper's state emission)
    The symbol of the local flow at ``x_t`` for that record: the sector of ``(u, v)``, or
    ``idle`` when ``|F| dt`` is below ``idle_fraction`` (default half) of the cell size
    ``sqrt(dx dy)``. The emission depends on the state only, so it is an ordinary HMM (what
    hmmlearn can represent); it cannot tell apart the successors of a cell, and a reading only
    confirms or rejects the forecast direction at the current cell.

The default confusion distribution ``Q`` (see :class:`Emission`): for a true sector ``s`` the
reading is ``s`` with probability ``q`` (0.8), each of the two adjacent sectors ``s +- 45 deg``
with ``(1 - q - p_idle - 5 floor) / 2`` (0.0775), ``idle`` with ``p_idle`` (0.02) and each of the
5 other sectors with ``floor`` (0.005). For a true ``idle`` the reading is ``idle`` with
``q_idle`` (0.8) and any sector with ``(1 - q_idle) / 8`` (0.025). Every entry is positive, so a
single wrong reading never makes a log impossible; only the chain's sparsity (no transition) does.

Algorithms
----------
Per record the transition matrix is stored by destination (CSC, :class:`Predecessors`): for each
cell ``j`` its predecessors ``i``, ``log P_ij`` and the true symbol of ``i -> j``. A Viterbi step is
``delta'[j] = max_i delta[i] + log P_ij + log Q[sym_ij, o_t]`` over the <= a few dozen
predecessors of ``j``: O(T * nnz) time in a numba kernel, never a dense ``N x N`` array.
Back-pointers are the predecessor *slot* (position in ``j``'s list), ``(T, N)`` uint8 when
every in-degree is <= 255 (uint16 / uint32 otherwise), so memory is ``T * N`` bytes plus the
chain. Entries pack source and symbol in one uint32 and keep ``log P`` in float32: the pass is
memory bound, and this halves the bytes per entry (scores stay float64).

The Viterbi kernel runs in blocks of K steps (default 8). Cells are numbered row-major, so a
score moves at most ``halo`` ids per step (a few grid rows). Each of the ``threads`` parts of
the cell range computes, inside a block, a trapezoid that widens by ``halo`` per remaining
step, so parts never wait for each other inside a block: one barrier per K steps instead of one
per step, which matters on shared machines where a barrier can cost a scheduler time slice.
Inside a part the K steps advance as a wavefront over the cells, so the chain's entries are
read from memory about once per block instead of once per step.

Forward-backward is the scaled algorithm (each forward vector normalised to sum 1, the scale
factors give the log-likelihood), in one of two ways (``method=``, same results):

``"checkpointed"`` (large chains, several threads)
    To keep memory at ``O(sqrt(T) N)`` instead of ``O(T N)``, the forward pass keeps a
    checkpoint every ``K = ceil(sqrt(T + 1))`` steps and the backward pass recomputes each
    block's forward vectors from its checkpoint; :func:`localize` runs :func:`viterbi` first.
``"fused"`` (one thread and ``(T + 1) N <= FUSED_MAX_ENTRIES``: the service's models)
    Two sweeps over all T + 1 stored forward vectors in per-thread buffers reused across calls:
    the forward pass visits only the successors of the cells holding mass (pushing from them
    while they are few, pulling by destination once they fill the window), the backward pass
    turns each vector into its marginal and its summaries on the way. :func:`localize` then
    finds the Viterbi path with the max-product recursion restricted to the cells whose
    posterior marginal is at least ``P(path) / P(readings)`` for a known path: every cell of a
    most likely path passes that bound, so the path is :func:`viterbi`'s, bit for bit, while
    the recursion touches a tenth of the cells on the sample (see :func:`_fused`). The sums
    run in the order of the by-destination kernels, so the vectors equal theirs; per-record
    ``(9, E)`` tables of ``P_ij Q[sym_ij, o]`` (<= 32 MiB) spare the products.

Per-step summaries (marginal of a given path's cell, MAP cell, smallest credible region and
its area) are computed in the kernels without sorting every cell: the few largest values are
picked one by one (:func:`_summarise`), else only those near the top are sorted
(:func:`_credible_count`); the dense ``(T + 1, N)`` float32 marginals are returned only on
request.

All kernels release the GIL (``nogil``): threads of one process localize concurrently, each on
its own buffers. The parallel kernels use numba's threading layer (OpenMP here, thread-safe);
GNU OpenMP is not fork-safe, so start worker processes with "spawn"/"forkserver" after using
them.

All probabilities are natural; ``log`` is the natural logarithm; distances are metres unless a
name ends in ``_km``; areas in ``_km2`` are km^2.
"""

from __future__ import annotations

import math
import threading
import types
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC
from typing import Any, Literal, NamedTuple

import numba
import numpy as np
import scipy.sparse as sp
from numba import prange
from numpy.typing import ArrayLike, NDArray

from driftloc.analysis import Groups
from driftloc.cellmap import Chain
from driftloc.cells import CellGrid
from driftloc.compass import IDLE, N_SECTORS, N_SYMBOLS, SYMBOLS, direction_symbol, move_direction
from driftloc.errors import ImpossibleLogError, LogError
from driftloc.log import CompassLog

EmissionKind = Literal["move", "flow"]
StartMode = Literal["deterministic", "neighbourhood", "neighborhood", "uniform"]
EndMode = Literal["soft", "hard", "ignore"]
Method = Literal["auto", "fused", "checkpointed"]

#: a fix farther than this many cell sizes from the nearest water cell is rejected
MAX_OFFSET_CELLS = 3.0
#: default refusal threshold for dense marginals: (T + 1) * N float32 entries
MAX_DENSE_ENTRIES = 50_000_000


# ----------------------------------------------------------------------------------------------
# Emission model
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Emission:
    """Compass emission model (see the module docstring).

    Attributes:
        kind: ``"move"`` (true symbol of the transition, default) or ``"flow"`` (symbol of the
            local flow at the source cell: a state emission).
        q: probability of the correct sector when the true symbol is a sector.
        p_idle: probability of reading ``idle`` when the true symbol is a sector.
        floor: probability of each of the 5 non-adjacent sectors when the true symbol is a
            sector. The two adjacent sectors share the rest equally.
        q_idle: probability of reading ``idle`` when the true symbol is ``idle``; the 8 sectors
            share the rest equally.
        idle_fraction: ``"flow"`` only: a cell's flow symbol is ``idle`` when ``|F| * dt`` is at
            most this fraction of the cell size ``sqrt(dx * dy)``.
    """

    kind: EmissionKind = "move"
    q: float = 0.8
    p_idle: float = 0.02
    floor: float = 0.005
    q_idle: float = 0.8
    idle_fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in ("move", "flow"):
            raise ValueError(f"emission kind must be 'move' or 'flow', got {self.kind!r}")
        for name in ("q", "p_idle", "floor", "q_idle"):
            val = getattr(self, name)
            if not (math.isfinite(val) and 0.0 <= val <= 1.0):
                raise ValueError(f"emission {name} must be a probability in [0, 1], got {val}")
        if self.neighbour_probability < -1e-12:
            raise ValueError(
                f"emission q + p_idle + 5 * floor = {self.q + self.p_idle + 5 * self.floor:.6g} "
                "exceeds 1; lower q, p_idle or floor"
            )
        if not (math.isfinite(self.idle_fraction) and self.idle_fraction >= 0.0):
            raise ValueError(f"idle_fraction must be >= 0, got {self.idle_fraction}")

    @property
    def neighbour_probability(self) -> float:
        """Probability of each of the two sectors adjacent to a true sector."""
        return (1.0 - self.q - self.p_idle - 5.0 * self.floor) / 2.0

    def matrix(self) -> NDArray[np.float64]:
        """``(9, 9)`` float64 ``Q[true_symbol, reading]``; every row sums to 1."""
        Q = np.zeros((N_SYMBOLS, N_SYMBOLS), dtype=np.float64)
        nb = max(self.neighbour_probability, 0.0)
        for s in range(N_SECTORS):
            Q[s, :N_SECTORS] = self.floor
            Q[s, s] = self.q
            Q[s, (s + 1) % N_SECTORS] = nb
            Q[s, (s - 1) % N_SECTORS] = nb
            Q[s, IDLE] = self.p_idle
        Q[IDLE, :N_SECTORS] = (1.0 - self.q_idle) / N_SECTORS
        Q[IDLE, IDLE] = self.q_idle
        Q /= Q.sum(axis=1, keepdims=True)  # exact normalisation against rounding
        return Q

    def state_symbols(self, chain: Chain, record: int) -> NDArray[np.int8]:
        """``(N,)`` int8 flow symbol of every cell for ``record`` (used by ``kind="flow"``)."""
        g = chain.grid
        size = np.sqrt(g.dx * g.dy)
        return direction_symbol(chain.u[record] * chain.dt, chain.v[record] * chain.dt, self.idle_fraction * size)

    def edge_symbols(
        self, chain: Chain, record: int, src: NDArray[np.integer], dst: NDArray[np.integer]
    ) -> NDArray[np.int8]:
        """True symbol of each transition ``src[e] -> dst[e]`` (int8, shape of ``src``)."""
        if self.kind == "move":
            return move_direction(chain.grid, src, dst)
        return self.state_symbols(chain, record)[np.asarray(src, dtype=np.int64)]


# ----------------------------------------------------------------------------------------------
# Per-record sparse structures
# ----------------------------------------------------------------------------------------------


#: entries pack ``cell | symbol << SYM_SHIFT`` into one uint32 (cells < 2**28)
SYM_SHIFT = 28
CELL_MASK = (1 << SYM_SHIFT) - 1
MAX_CELLS = 1 << SYM_SHIFT


def pack(cells: NDArray[np.integer], symbols: NDArray[np.integer]) -> NDArray[np.uint32]:
    """Pack cell ids (< 2**28) and symbols 0..8 into uint32 entry codes."""
    return np.asarray(cells, dtype=np.uint32) | (np.asarray(symbols, dtype=np.uint32) << np.uint32(SYM_SHIFT))


@dataclass(frozen=True, eq=False)
class Predecessors:
    """One transition matrix stored by destination (CSC), E nonzero entries, for Viterbi.

    Attributes:
        ptr: ``(N + 1,)`` int64; the predecessors of cell ``j`` are entries ``ptr[j]:ptr[j+1]``.
        code: ``(E,)`` uint32 ``src | sym << 28``: source cell (ascending within a destination)
            and the true symbol of the transition ``src -> j``.
        logp: ``(E,)`` float32 ``log P[src, j]``. Single precision halves the bytes streamed per
            step (the Viterbi pass is memory bound); scores accumulate in float64 and the log-
            probability of the decoded path is recomputed exactly in float64.
        halo: ``max |src - j|`` over the entries, in cell ids: how far (in row-major order) a
            cell's score can travel in one step. Drives the blocked schedule.
    """

    ptr: NDArray[np.int64]
    code: NDArray[np.uint32]
    logp: NDArray[np.float32]
    halo: int = 0

    @property
    def src(self) -> NDArray[np.int64]:
        """``(E,)`` source cell of each entry."""
        return (self.code & np.uint32(CELL_MASK)).astype(np.int64)

    @property
    def sym(self) -> NDArray[np.int8]:
        """``(E,)`` true symbol of each entry."""
        return (self.code >> np.uint32(SYM_SHIFT)).astype(np.int8)

    @property
    def max_indegree(self) -> int:
        return int(np.diff(self.ptr).max(initial=0))

    @property
    def nbytes(self) -> int:
        return int(self.ptr.nbytes + self.code.nbytes + self.logp.nbytes)


@dataclass(frozen=True, eq=False)
class Links:
    """One transition matrix in compressed form for the forward-backward sums (float64).

    ``ptr`` ``(N + 1,)`` int64 offsets per cell; ``code`` ``(E,)`` uint32 ``other | sym << 28``
    where ``other`` is the source cell (by-destination storage, forward pass) or the
    destination cell (by-source storage, backward pass); ``p`` ``(E,)`` float64 probabilities;
    ``halo`` = ``max |src - dst|`` in cell ids.
    """

    ptr: NDArray[np.int64]
    code: NDArray[np.uint32]
    p: NDArray[np.float64]
    halo: int = 0


def _compressed(
    chain: Chain, record: int, emission: Emission, by: Literal["dst", "src"]
) -> tuple[NDArray[np.int64], NDArray[np.uint32], NDArray[np.float64]]:
    """``(ptr, code, p)`` of ``chain.P[record]`` stored by destination (CSC) or source (CSR)."""
    P = chain.P[record]
    fmt = sp.csc_matrix if by == "dst" else sp.csr_matrix
    M = fmt(P, dtype=np.float64, copy=True)  # never modify the chain's matrices
    M.eliminate_zeros()
    M.sort_indices()
    ptr = M.indptr.astype(np.int64)
    other = M.indices.astype(np.int64)
    own = np.repeat(np.arange(M.shape[0], dtype=np.int64), np.diff(ptr))
    src, dst = (other, own) if by == "dst" else (own, other)
    sym = emission.edge_symbols(chain, record, src, dst)
    return ptr, pack(other, sym), M.data.astype(np.float64)


def build_predecessors(chain: Chain, record: int, emission: Emission) -> Predecessors:
    """The :class:`Predecessors` of ``chain.P[record]`` under ``emission`` (vectorised)."""
    ptr, code, p = _compressed(chain, record, emission, "dst")
    return Predecessors(ptr=ptr, code=code, logp=np.log(p).astype(np.float32), halo=_halo(ptr, code))


def build_links(chain: Chain, record: int, emission: Emission, by: Literal["dst", "src"]) -> Links:
    """The :class:`Links` of ``chain.P[record]``: by destination (forward) or source (backward)."""
    ptr, code, p = _compressed(chain, record, emission, by)
    return Links(ptr=ptr, code=code, p=p, halo=_halo(ptr, code))


@dataclass(frozen=True, eq=False)
class Successors:
    """One transition matrix stored by source (CSR) for the fused single-thread passes of
    :func:`localize`: the backward :class:`Links` (``ptr``, ``code`` = ``dst | sym << 28``,
    ``p``) plus ``logp`` ``(E,)`` float32 ``log P`` (the same float32 values as
    :class:`Predecessors`, so scores equal the blocked Viterbi's bit for bit)."""

    ptr: NDArray[np.int64]
    code: NDArray[np.uint32]
    p: NDArray[np.float64]
    logp: NDArray[np.float32]
    logp_error: float = 0.0  #: ``max |logp - log P|`` (the float32 rounding)
    p_min: float = 1.0  #: smallest ``P`` entry
    #: ``(9, E)`` float64 ``w[o, e] = p[e] * Q[sym_e, o]``, the factor of entry e for reading o
    #: (the products the kernels would form, precomputed); ``(9, 0)`` above
    #: :data:`WEIGHT_TABLE_MAX_BYTES`
    w: NDArray[np.float64] = field(default_factory=lambda: np.empty((N_SYMBOLS, 0)))


#: largest ``(9, E)`` weight table kept per record (:class:`Successors`,
#: :meth:`CompassHMM.pull_weights`), and the most all tables of one :class:`CompassHMM` may hold
#: (records past that budget run with the products formed in the kernels: same results)
WEIGHT_TABLE_MAX_BYTES = 32 * 2**20
WEIGHT_TABLES_TOTAL_BYTES = 256 * 2**20


def _halo(ptr: NDArray[np.int64], code: NDArray[np.uint32]) -> int:
    """``max |own - other|`` over the entries of a compressed matrix, in cell ids."""
    other = (code & np.uint32(CELL_MASK)).astype(np.int64)
    own = np.repeat(np.arange(ptr.size - 1, dtype=np.int64), np.diff(ptr))
    return int(np.abs(other - own).max(initial=0))


class CompassHMM:
    """A chain plus an emission model, with the per-record sparse structures built on demand.

    Build one per (chain, emission) and reuse it for many logs: the structures cost about as
    much as one Viterbi pass over a few dozen steps. Caching is per instance, nothing global.
    """

    def __init__(self, chain: Chain, emission: Emission | None = None) -> None:
        if chain.n >= MAX_CELLS:
            raise ValueError(f"chains of {chain.n} cells are not supported (limit {MAX_CELLS})")
        self.chain = chain
        self.emission = emission if emission is not None else Emission()
        self.Q = self.emission.matrix()
        with np.errstate(divide="ignore"):
            self.logQ = np.log(self.Q)
        self.Qt = np.ascontiguousarray(self.Q.T)  #: ``Qt[reading, true_symbol]`` for the kernels
        self.logQt = np.ascontiguousarray(self.logQ.T)
        self._pred: dict[int, Predecessors] = {}
        self._links: dict[tuple[int, str], Links] = {}
        self._succ: dict[int, Successors] = {}
        self._pull_w: dict[int, NDArray[np.float64]] = {}
        self._plans: dict[int, _FusedPlan] = {}
        self._table_bytes = 0  # held by the weight tables
        self._lock = threading.Lock()

    @property
    def n(self) -> int:
        return self.chain.n

    def predecessors(self, record: int) -> Predecessors:
        """Viterbi structure of ``chain.P[record]`` (built once, cached on this instance)."""
        if record not in self._pred:
            self._pred[record] = build_predecessors(self.chain, record, self.emission)
        return self._pred[record]

    def links(self, record: int, by: Literal["dst", "src"]) -> Links:
        """Forward (``by="dst"``) or backward (``by="src"``) structure, cached."""
        key = (record, by)
        if key not in self._links:
            self._links[key] = build_links(self.chain, record, self.emission, by)
        return self._links[key]

    def successors(self, record: int) -> Successors:
        """Structure of the fused passes (by source, with ``log P``), cached."""
        if record not in self._succ:
            lk = self.links(record, "src")
            exact = np.log(lk.p)
            logp = exact.astype(np.float32)
            err = float(np.abs(logp - exact).max(initial=0.0))
            w = self._weight_table(lk)
            self._succ[record] = Successors(
                ptr=lk.ptr, code=lk.code, p=lk.p, logp=logp, logp_error=err, p_min=float(lk.p.min(initial=1.0)), w=w
            )
        return self._succ[record]

    def pull_weights(self, record: int) -> NDArray[np.float64]:
        """``(9, E)`` float64 weight table of :meth:`predecessors` order (by destination):
        ``P_ij * Q[sym_ij, o]`` for reading o, as :class:`Successors` has by source; ``(9, 0)``
        above :data:`WEIGHT_TABLE_MAX_BYTES`. Cached."""
        if record not in self._pull_w:
            self._pull_w[record] = self._weight_table(self.links(record, "dst"))
        return self._pull_w[record]

    def fused_plan(self, used: Sequence[int]) -> _FusedPlan:
        """The structures of the records ``used`` stacked for the fused passes
        (:func:`_fused_plan`); kept per record for single-record logs, whose stacks are views
        (a log spanning several records gets fresh concatenated copies each call)."""
        if len(used) != 1:
            return _fused_plan(self, used)
        plan = self._plans.get(used[0])
        if plan is None:
            plan = self._plans[used[0]] = _fused_plan(self, used)
        return plan

    def _weight_table(self, lk: Links) -> NDArray[np.float64]:
        """``(9, E)`` ``P * Q[sym, o]`` of a structure, within the size limits (else ``(9, 0)``)."""
        size = N_SYMBOLS * 8 * lk.p.size
        with self._lock:
            if size > WEIGHT_TABLE_MAX_BYTES or self._table_bytes + size > WEIGHT_TABLES_TOTAL_BYTES:
                return np.empty((N_SYMBOLS, 0), dtype=np.float64)
            self._table_bytes += size
        sym = (lk.code >> np.uint32(SYM_SHIFT)).astype(np.intp)
        return np.ascontiguousarray(lk.p[None, :] * self.Qt[:, sym])

    def step_records(self, n_steps: int, start_record: int = 0) -> NDArray[np.int64]:
        """``(n_steps,)`` record index of the matrix used for each interval (as
        :meth:`Chain.transition`: the next record each step, the last one held)."""
        n_rec = len(self.chain.P)
        if not 0 <= start_record < n_rec:
            raise ValueError(f"start_record must be in [0, {n_rec}), got {start_record}")
        return np.minimum(start_record + np.arange(n_steps, dtype=np.int64), n_rec - 1)


def _as_hmm(model: CompassHMM | Chain, emission: Emission | None) -> CompassHMM:
    if isinstance(model, CompassHMM):
        if emission is not None and emission != model.emission:
            raise ValueError("emission given together with a CompassHMM built for another one")
        return model
    return CompassHMM(model, emission)


def _plan(hmm: CompassHMM, n_steps: int, start_record: int) -> tuple[list[int], NDArray[np.int64]]:
    """Distinct records used by a log and the per-step block index into that list."""
    if len(hmm.chain.P) == 1:
        hmm.step_records(n_steps, start_record)  # checks start_record
        return [0], np.zeros(n_steps, dtype=np.int64)
    recs = hmm.step_records(n_steps, start_record)
    used, blk = np.unique(recs, return_inverse=True)
    return [int(r) for r in used], blk.astype(np.int64).ravel()


class _FusedPlan(NamedTuple):
    """The per-record structures of :func:`_fused` for the records of one log, stacked as
    :func:`_stack` does (``B`` records, ``E`` entries in all)."""

    ptr: NDArray[np.int64]  #: ``(B, N + 1)`` by-source offsets (:class:`Successors`)
    code: NDArray[np.uint32]  #: ``(E,)`` ``dst | sym << 28``
    p: NDArray[np.float64]  #: ``(E,)`` ``P``
    logp: NDArray[np.float32]  #: ``(E,)`` float32 ``log P``
    w: NDArray[np.float64]  #: ``(9, E)`` by-source weight table, or ``(9, 0)``
    ptr_d: NDArray[np.int64]  #: ``(B, N + 1)`` by-destination offsets (:class:`Predecessors`)
    code_d: NDArray[np.uint32]  #: ``(E,)`` ``src | sym << 28``
    logp_d: NDArray[np.float32]  #: ``(E,)`` float32 ``log P`` by destination
    w_d: NDArray[np.float64]  #: ``(9, E)`` by-destination weight table, or ``(9, 0)``
    halo: int  #: ``max |src - dst|`` over the records
    weight: float  #: smallest ``P`` entry times the smallest positive ``Q`` entry
    logp_error: NDArray[np.float64]  #: ``(B,)`` float32 rounding of ``log P`` per record


def _fused_plan(hmm: CompassHMM, used: Sequence[int]) -> _FusedPlan:
    """Stack the structures of records ``used`` for :func:`_fused`."""
    succ = [hmm.successors(r) for r in used]
    preds = [hmm.predecessors(r) for r in used]
    ptr, (code, p, logp) = _stack(succ, ("code", "p", "logp"))
    ptr_d, (code_d, logp_d) = _stack(preds, ("code", "logp"))
    return _FusedPlan(
        ptr=ptr,
        code=code,
        p=p,
        logp=logp,
        w=_stack_weights(succ),
        ptr_d=ptr_d,
        code_d=code_d,
        logp_d=logp_d,
        w_d=_stack_tables([hmm.pull_weights(r) for r in used]),
        halo=max(hmm.links(r, "src").halo for r in used),
        weight=min(sc.p_min for sc in succ) * float(hmm.Q[hmm.Q > 0].min()),
        logp_error=np.array([sc.logp_error for sc in succ], dtype=np.float64),
    )


def _stack(parts: Sequence[Any], names: Sequence[str]) -> tuple[NDArray[np.int64], list[Any]]:
    """Stack per-record CSR/CSC structures: ``(B, N + 1)`` int64 absolute offsets and the
    concatenated entry arrays named ``names`` (no copy for a single record)."""
    if len(parts) == 1:
        return parts[0].ptr[None, :], [getattr(parts[0], nm) for nm in names]
    offs = np.cumsum([0] + [int(p.ptr[-1]) for p in parts[:-1]], dtype=np.int64)
    ptr = np.stack([p.ptr + o for p, o in zip(parts, offs, strict=True)])
    return ptr, [np.concatenate([getattr(p, nm) for p in parts]) for nm in names]


# ----------------------------------------------------------------------------------------------
# numba kernels (entry codes: cell = code & CELL_MASK, symbol = code >> SYM_SHIFT)
# ----------------------------------------------------------------------------------------------


def _viterbi_blocks(
    buf, obs, blk, ptr, code, logp, logqt, back, halo, K, parts, chunk, alive
):  # pragma: no cover - compiled below
    """Max-product recursion in blocks of K steps, ``parts`` independent trapezoids per block.

    ``buf`` ``(K + 1, N)`` float64 rotating score rows: row ``t % (K + 1)`` holds the scores
    after t steps (row 0 = log pi on entry). ``back`` ``(T, N)`` receives predecessor slots,
    ``alive`` ``(parts, T)`` int64 zeros receives per-part counts of finite scores.

    Part q owns cells ``[lo, hi)``. Within a block, step s (1..K) of part q covers
    ``[lo - (K - s) halo, hi + (K - s) halo)``: exactly what step s + 1 reads, so the parts need
    no synchronisation inside a block (overlaps are computed twice, with identical results) and
    there is one barrier per K steps instead of one per step. Inside a part the K steps advance
    as a wavefront, step s trailing step s - 1 by ``halo`` cells, so each entry of the chain is
    read from memory about once per block instead of once per step.

    Returns the first step after which every score is -inf, or -1. Ties keep the lowest slot.
    """
    n = buf.shape[1]
    T = obs.size
    R = buf.shape[0]
    for t0 in range(0, T, K):
        kk = min(K, T - t0)
        for q in prange(parts):
            lo = q * n // parts
            hi = (q + 1) * n // parts
            los = np.empty(kk + 1, dtype=np.int64)
            his = np.empty(kk + 1, dtype=np.int64)
            done = np.empty(kk + 1, dtype=np.int64)
            for s in range(kk + 1):
                ext = (kk - s) * halo
                los[s] = max(0, lo - ext)
                his[s] = min(n, hi + ext)
                done[s] = los[s]
            done[0] = his[0]  # the block's input row is complete
            while done[kk] < his[kk]:
                for s in range(1, kk + 1):
                    if s == 1:
                        lim = min(his[1], done[1] + chunk)
                    elif done[s - 1] >= his[s - 1]:
                        lim = his[s]
                    else:
                        lim = min(his[s], done[s - 1] - halo)
                    if lim <= done[s]:
                        continue
                    t = t0 + s - 1
                    cur = buf[t % R]
                    nxt = buf[(t + 1) % R]
                    b = blk[t]
                    lq = logqt[obs[t]]
                    bt = back[t]
                    cnt = 0
                    for j in range(done[s], lim):
                        e0 = ptr[b, j]
                        e1 = ptr[b, j + 1]
                        best = -np.inf
                        arg = 0
                        for e in range(e0, e1):
                            c = code[e]
                            val = cur[c & 0x0FFFFFFF] + logp[e] + lq[c >> 28]
                            gt = val > best  # branch-free select: unpredictable comparison
                            best = val if gt else best
                            arg = (e - e0) if gt else arg
                        nxt[j] = best
                        bt[j] = arg
                        cnt += 1 if (best > -np.inf and j >= lo and j < hi) else 0
                    alive[q, t] += cnt
                    done[s] = lim
        for t in range(t0, t0 + kk):
            tot = 0
            for q in range(parts):
                tot += alive[q, t]
            if tot == 0:
                return t
    return -1


def _compiled(py_func: Any, suffix: str, **options: Any) -> Any:
    """``numba.njit(cache=True, nogil=True, **options)`` of a copy of ``py_func`` renamed with ``suffix``.

    Serial and parallel builds of one Python function must not share numba's on-disk cache
    entry (it is keyed by the function's qualified name and line, not by the options), or
    whichever was compiled first is silently loaded for both.
    """
    f = types.FunctionType(
        py_func.__code__, py_func.__globals__, py_func.__name__ + suffix, py_func.__defaults__, py_func.__closure__
    )
    f.__qualname__ = py_func.__qualname__ + suffix
    f.__doc__ = py_func.__doc__
    return numba.njit(cache=True, nogil=True, **options)(f)


_viterbi_parallel = _compiled(_viterbi_blocks, "_parallel", parallel=True)
_viterbi_serial = _compiled(_viterbi_blocks, "_serial")


@numba.njit(cache=True, nogil=True)
def _backtrack(last, back, blk, ptr, code):  # pragma: no cover - jit
    """Follow predecessor slots back from cell ``last`` at step T; ``(T + 1,)`` int64 path."""
    T = back.shape[0]
    path = np.empty(T + 1, dtype=np.int64)
    path[T] = last
    for t in range(T - 1, -1, -1):
        j = path[t + 1]
        path[t] = np.int64(code[ptr[blk[t], j] + np.int64(back[t, j])] & 0x0FFFFFFF)
    return path


def _forward_pass(buf, obs, blk, ptr, code, p, qt, every, store, scales, halo):  # pragma: no cover
    """Scaled forward recursion. ``buf`` (2, N): row 0 holds a normalised alpha_0 on entry and
    row 1 zeros; after step t the normalised alpha_{t+1} is in row (t + 1) % 2 and its
    pre-normalisation sum in ``scales[t]``. When ``(t + 1) % every == 0`` alpha_{t+1} is copied
    to ``store[(t + 1) // every]`` (whose rows must be zero outside the support).

    Only the window of cell ids that can hold mass is computed: the support of alpha_0 widened
    by ``halo`` ids per step (cells are row-major, so a deterministic start touches a few rows
    at first instead of the whole grid). Returns the first step with zero mass, or -1."""
    n = buf.shape[1]
    lo = n
    hi = 0
    a0 = buf[0]
    for j in range(n):
        if a0[j] != 0.0:
            lo = min(lo, j)
            hi = j + 1
    for t in range(obs.size):
        cur = buf[t % 2]
        nxt = buf[(t + 1) % 2]
        lo = max(0, lo - halo)
        hi = min(n, hi + halo)
        b = blk[t]
        qr = qt[obs[t]]
        total = 0.0
        for j in prange(lo, hi):
            acc = 0.0
            for e in range(ptr[b, j], ptr[b, j + 1]):
                c = code[e]
                acc += cur[c & 0x0FFFFFFF] * (p[e] * qr[c >> 28])
            nxt[j] = acc
            total += acc
        scales[t] = total
        if not (total > 0.0 and total < np.inf):
            return t
        inv = 1.0 / total
        keep = (t + 1) % every == 0
        k = (t + 1) // every
        for j in prange(lo, hi):
            nxt[j] *= inv
            if keep:
                store[k, j] = nxt[j]
    return -1


def _backward_block(out, alphas, obs, blk, ptr, code, p, qt, scales):  # pragma: no cover
    """Scaled backward recursion over K steps. ``out`` (K + 1, N): row K holds beta at the block
    end on entry; rows K-1..0 receive beta_t, set to 0 where ``alphas[k]`` (the forward vector)
    is 0 (such cells cannot carry posterior mass; this also keeps beta finite)."""
    n = out.shape[1]
    for k in range(obs.size - 1, -1, -1):
        nxt = out[k + 1]
        cur = out[k]
        a = alphas[k]
        b = blk[k]
        qr = qt[obs[k]]
        inv = 1.0 / scales[k]
        for i in prange(n):
            if a[i] > 0.0:
                acc = 0.0
                for e in range(ptr[b, i], ptr[b, i + 1]):
                    c = code[e]
                    acc += p[e] * qr[c >> 28] * nxt[c & 0x0FFFFFFF]
                cur[i] = acc * inv
            else:
                cur[i] = 0.0


_forward_parallel = _compiled(_forward_pass, "_parallel", parallel=True)
_forward_serial = _compiled(_forward_pass, "_serial")
_backward_parallel = _compiled(_backward_block, "_parallel", parallel=True)
_backward_serial = _compiled(_backward_block, "_serial")


# ----------------------------------------------------------------------------------------------
# Fused single-thread passes of localize (small and medium chains)
# ----------------------------------------------------------------------------------------------


_MASK = np.uint32(CELL_MASK)
_SHIFT = np.uint32(SYM_SHIFT)


#: a forward step pulls into every cell of its window (by destination) unless the live
#: sources are fewer than this fraction of the window's cells: then it pushes from them
_PUSH_FRACTION = 0.6


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _push_forward(
    obs, blk, ptr, code, p, qt, w, ptr_d, code_d, w_d, alphas, win, scales, act, halo
):  # pragma: no cover - jit
    """Scaled forward recursion over all T + 1 stored vectors.

    ``alphas`` ``(T + 1, N)``: row 0 holds the normalised start on entry; row t + 1 receives
    the normalised alpha_{t+1} (the whole row: a reused buffer is fine), ``scales[t]`` its
    pre-normalisation sum, ``win[t + 1] = [lo, hi)`` the cells that can hold mass (the
    successors of the cells holding mass at t). ``act`` ``(N,)`` scratch; ``halo`` at least
    ``max |src - dst|`` over the by-source entries (bounds the search for the window).

    A step either pushes each live cell's mass to its successors (by-source structure ``ptr``,
    ``code``, weight table ``w``) or, once the live cells fill most of the window, pulls into
    each cell of the window from its predecessors (by-destination ``ptr_d``, ``code_d``,
    ``w_d``): tight loops with no read-modify-write. Either way every cell sums its terms
    ``alpha_t[i] * (P_ij * Q[sym_ij, o_t])`` in ascending source order, as
    :func:`_forward_pass` does, so the vectors are the same bit for bit. An empty weight
    table (``(9, 0)``) means the products are formed here (and no pulling without ``w_d``).
    Unsigned indices spare numba's negative-index checks.

    Returns ``(first step with zero mass or -1, smallest positive normalised value seen)``.
    """
    n = alphas.shape[1]
    T = obs.size
    tables = w.shape[1] > 0
    can_pull = w_d.shape[1] > 0
    m = 0
    low = np.inf
    a0 = alphas[0]
    for j in range(n):
        if a0[j] > 0.0:
            act[m] = j
            m += 1
            low = min(low, a0[j])
    win[0, 0] = 0
    win[0, 1] = n
    for t in range(T):
        cur = alphas[t]
        nxt = alphas[t + 1]
        b = blk[t]
        pb = ptr[b]
        # the window: a source's successors lie within halo ids of it, so the lowest can
        # only come from the live cells below (lowest live) + 2 halo, the highest likewise
        lo = n
        hi = 0
        for k in range(m):  # destinations ascend within a source
            i = np.uint64(act[k])
            if np.int64(i) - halo >= lo:
                break
            e0 = pb[i]
            if pb[i + np.uint64(1)] > e0:
                lo = min(lo, np.int64(code[e0] & _MASK))
        for k in range(m - 1, -1, -1):
            i = np.uint64(act[k])
            if np.int64(i) + halo + 1 <= hi:
                break
            e1 = pb[i + np.uint64(1)]
            if e1 > pb[i]:
                hi = max(hi, np.int64(code[e1 - 1] & _MASK) + 1)
        hi = max(hi, lo)
        win[t + 1, 0] = lo
        win[t + 1, 1] = hi
        nxt[:lo] = 0.0
        nxt[hi:] = 0.0
        pd = ptr_d[b]
        total = 0.0
        if can_pull and m >= _PUSH_FRACTION * (hi - lo):
            wr = w_d[obs[t]]
            for j in range(np.uint64(lo), np.uint64(hi)):
                acc = 0.0
                for e in range(np.uint64(pd[j]), np.uint64(pd[j + np.uint64(1)])):
                    acc += cur[code_d[e] & _MASK] * wr[e]
                nxt[j] = acc
                total += acc
        else:
            nxt[lo:hi] = 0.0
            if tables:
                wr = w[obs[t]]
                for k in range(m):
                    i = np.uint64(act[k])
                    a = cur[i]
                    for e in range(np.uint64(pb[i]), np.uint64(pb[i + np.uint64(1)])):
                        nxt[code[e] & _MASK] += a * wr[e]
            else:
                qr = qt[obs[t]]
                for k in range(m):
                    i = np.uint64(act[k])
                    a = cur[i]
                    for e in range(np.uint64(pb[i]), np.uint64(pb[i + np.uint64(1)])):
                        c = code[e]
                        nxt[c & _MASK] += a * (p[e] * qr[c >> _SHIFT])
            for j in range(np.uint64(lo), np.uint64(hi)):
                total += nxt[j]
        scales[t] = total
        if not (total > 0.0 and total < np.inf):
            return t, low
        inv = 1.0 / total
        m = 0
        for j in range(np.uint64(lo), np.uint64(hi)):
            x = nxt[j] * inv
            nxt[j] = x
            act[m] = j  # kept when positive (branch-free)
            pos = x > 0.0
            m += 1 if pos else 0
            low = x if (pos and x < low) else low
    return -1, low


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _viterbi_within(obs, blk, ptr, code, logp, logqt, gam, theta, scores, seen, seen_ptr):  # pragma: no cover - jit
    """Max-product recursion pushing only from cells whose posterior marginal ``gam[t, i]`` is
    at least ``theta`` (``theta = 0``: every cell with a finite score, ``gam`` unused: the plain
    recursion).

    ``scores`` ``(T + 1, N)``: -inf except row 0 (log pi) and the cells listed in ``seen``
    (by a previous call; reset here); row t + 1 receives the scores after step t,
    ``max_i scores[t, i] + log P_ij + log Q[sym_ij, o_t]`` over the pushing cells, with the
    float operations of :func:`_viterbi_blocks`. ``seen`` ``((T + 1) N,)`` and ``seen_ptr``
    ``(T + 2,)`` list the cells given a finite score at each step (step t's in
    ``seen[seen_ptr[t]:seen_ptr[t + 1]]``), so a step costs the cells reached, not N.

    With a ``theta`` below the posterior of every optimal path's cells, those cells get their
    exact scores and every other cell at most its exact score, which is all
    :func:`_backtrack_scores` needs (see :func:`_fused`). Returns the first step after which
    every score is -inf, or -1."""
    n = scores.shape[1]
    T = obs.size
    for t in range(1, T + 1):  # forget the previous call
        row = scores[t]
        for k in range(seen_ptr[t], seen_ptr[t + 1]):
            row[seen[k]] = -np.inf
    q = 0
    for j in range(n):
        if scores[0, j] > -np.inf:
            seen[q] = j
            q += 1
    seen_ptr[0] = 0
    seen_ptr[1] = q
    every = not theta > 0.0
    for t in range(T):
        cv = scores[t]
        nv = scores[t + 1]
        g = gam[t]
        b = blk[t]
        lq = logqt[obs[t]]
        pb = ptr[b]
        for k in range(np.uint64(seen_ptr[t]), np.uint64(seen_ptr[t + 1])):
            i = np.uint64(seen[k])
            if every or g[i] >= theta:
                v = cv[i]
                for e in range(np.uint64(pb[i]), np.uint64(pb[i + np.uint64(1)])):
                    c = code[e]
                    j = c & _MASK
                    old = nv[j]
                    new = max(old, v + logp[e] + lq[c >> _SHIFT])
                    if old == -np.inf and new > -np.inf:
                        seen[q] = j
                        q += 1
                    nv[j] = new
        seen_ptr[t + 2] = q
        if q == seen_ptr[t + 1]:
            for u in range(t + 2, T + 2):
                seen_ptr[u] = q
            return t
    return -1


@numba.njit(cache=True, nogil=True)
def _greedy_path(gam, win, blk, ptr, code):  # pragma: no cover - jit
    """A path that follows the transitions: the most probable cell at step 0, then at each step
    the successor of the current cell with the highest posterior marginal (first on ties;
    ``gam`` rows are read inside their windows ``win`` only)."""
    T = gam.shape[0] - 1
    path = np.empty(T + 1, dtype=np.int64)
    path[0] = np.argmax(gam[0])
    for t in range(T):
        i = path[t]
        b = blk[t]
        g = gam[t + 1]
        lo = win[t + 1, 0]
        hi = win[t + 1, 1]
        best = -1.0
        arg = i
        for e in range(ptr[b, i], ptr[b, i + 1]):
            j = np.int64(code[e] & _MASK)
            x = g[j] if lo <= j < hi else 0.0
            if x > best:
                best = x
                arg = j
        path[t + 1] = arg
    return path


@numba.njit(cache=True, nogil=True)
def _backtrack_scores(last, scores, obs, blk, ptr, code, logp, logqt):  # pragma: no cover - jit
    """Viterbi path ending in cell ``last`` from the stored score rows (by-destination
    structure): the predecessor of ``j`` at step t is the first slot attaining
    ``max_i scores[t, i] + log P_ij + log Q[sym_ij, o_t]``, the same float operations and tie
    rule as the back-pointers of :func:`_viterbi_blocks`. ``(T + 1,)`` int64."""
    T = obs.size
    path = np.empty(T + 1, dtype=np.int64)
    path[T] = last
    for t in range(T - 1, -1, -1):
        j = path[t + 1]
        b = blk[t]
        cur = scores[t]
        lq = logqt[obs[t]]
        best = -np.inf
        arg = ptr[b, j]
        for e in range(ptr[b, j], ptr[b, j + 1]):
            c = code[e]
            val = cur[c & 0x0FFFFFFF] + logp[e] + lq[c >> 28]
            if val > best:
                best = val
                arg = e
        path[t] = np.int64(code[arg] & 0x0FFFFFFF)
    return path


@numba.njit(cache=True, nogil=True)
def _path_terms(path, blk, ptr, code, p):  # pragma: no cover - jit
    """``P[x_t, x_{t+1}]`` (0 when absent) and the true symbol (0 when absent) of each step of
    a path, looked up in the by-source structure."""
    T = path.size - 1
    pij = np.zeros(T, dtype=np.float64)
    sym = np.zeros(T, dtype=np.int64)
    for t in range(T):
        b = blk[t]
        i = path[t]
        j = path[t + 1]
        for e in range(ptr[b, i], ptr[b, i + 1]):
            if np.int64(code[e] & 0x0FFFFFFF) == j:
                pij[t] = p[e]
                sym[t] = np.int64(code[e] >> 28)
                break
    return pij, sym


#: supports of at most this many cells are sorted outright by :func:`_credible_count`
CRED_SORT_MAX = 32
#: :func:`_credible_count` lowers its cut by this factor per pass
_CRED_STEP = 2.0**-10
_EPS = float(np.finfo(np.float64).eps)


@numba.njit(cache=True, nogil=True)
def _credible_top(row, lo, hi, level, area, cut, total, top, pos):  # pragma: no cover - jit
    """The credible region of ``row[lo:hi]`` from its positive values ``>= cut`` only (every
    positive value for ``cut = 0``): those are sorted by decreasing value (stable: lowest cell
    first among ties) and summed in that order from the largest, which is exactly the start of
    :func:`credible_region`'s cumulative sum. The threshold is ``level`` times the sorted sum
    for ``cut = 0`` (as :func:`credible_region`), times ``total`` otherwise. ``top``/``pos``
    ``(N,)`` scratch. Returns ``(count, area, margin above, margin below)``: the cumulative
    sums at and before the crossing minus / from the threshold; ``count = -1`` when the values
    taken do not reach it."""
    q = 0
    for k in range(np.uint64(lo), np.uint64(hi)):
        v = row[k]
        if v > 0.0 and v >= cut:
            top[q] = v
            pos[q] = k
            q += 1
    order = np.argsort(-top[:q], kind="mergesort")
    if cut <= 0.0:
        total = 0.0
        for r in range(q):
            total += top[order[r]]
    thr = level * total * (1.0 - 1e-12)
    run = 0.0
    prev = 0.0
    count = -1
    for r in range(q):
        prev = run
        run += top[order[r]]
        if run >= thr:
            count = r + 1
            break
    if count < 0:
        if cut > 0.0:
            return -1, 0.0, 0.0, 0.0
        count = q  # rounding: the whole support
    a = 0.0
    for r in range(count):
        a += area[pos[order[r]]]
    return count, a, run - thr, thr - prev


@numba.njit(cache=True, nogil=True)
def _credible_count(row, lo, hi, level, area, total, vmax, m, top, pos):  # pragma: no cover - jit
    """Size and area of the smallest set of cells holding ``level`` of the mass of
    ``row[lo:hi]`` (``m`` positive values summing to ``total``, added in any order, the
    largest ``vmax``; zeros elsewhere) without sorting the whole support: the same answer as
    :func:`credible_region`.

    A branch-free pass sums the values above a cut (the largest value times
    :data:`_CRED_STEP`, lowered by that factor until the values above it hold the level of the
    mass with room to spare); only those are sorted, and their cumulative sum in sorted order is
    exactly the start of the full sorted sum. The one difference from sorting everything is the
    total that sets the threshold (summed in another order here, in sorted order there; any
    order of m terms rounds by less than ``2 (m - 1) eps`` of it): the answer is kept only when
    the cumulative sums around the crossing clear the threshold by more than that rounding
    (``4 (m + 2) eps`` of the total); otherwise the whole support is sorted.
    """
    if m == 0:
        return 0, 0.0
    if m > CRED_SORT_MAX:
        tol = 4.0 * (m + 2) * _EPS * total
        thr = level * total * (1.0 - 1e-12)
        cut = vmax
        while True:
            cut *= _CRED_STEP
            if cut < 1e-300:
                break
            s = 0.0
            for k in range(np.uint64(lo), np.uint64(hi)):
                v = row[k]
                s += v if v >= cut else 0.0
            if s >= thr + 2.0 * tol:
                count, a, above, below = _credible_top(row, lo, hi, level, area, cut, total, top, pos)
                if count > 0 and above > tol and below > tol:
                    return count, a
                break
    count, a, _, _ = _credible_top(row, lo, hi, level, area, 0.0, 0.0, top, pos)
    return count, a


#: :func:`_summarise` picks up to this many of the largest values of a marginal one by one
#: (the sample's 90 % regions hold ~5 cells) before it sorts (:func:`_credible_count`)
CRED_PICK = 24


@numba.njit(cache=True, nogil=True)
def _summarise(
    t, row, lo, hi, scale, area, level, map_cells, map_prob, cred_n, cred_area, top, pos
):  # pragma: no cover - jit
    """Divide ``row[lo:hi]`` by ``scale`` (the marginal's sum; 1 for a normalised one; zero
    outside the window) and store its per-step summaries: MAP cell (lowest id among ties, as
    ``np.argmax``), its probability, the credible region's size and area.

    After the division (its own loop, vectorised) one pass takes the sum, the number of positive
    values and the largest (four partial sums and maxima: no chain of dependent additions),
    and another collects the values within :data:`_CRED_STEP` of the largest (a dozen or so of
    the ~1,600 on the sample: a predictable branch beats writing every value). From these the
    largest is picked one at a time (lowest cell first among ties: the stable order of
    :func:`credible_region`), so the running sum is exactly the start of the fully sorted
    cumulative sum; the first pick is the MAP cell. When that sum crosses the level within
    :data:`CRED_PICK` picks, clearing the threshold on both sides by more than any rounding of
    the total can move it (the margins of :func:`_credible_count`: the order in which the total
    is summed does not matter), that is the region, its area summed in the same order;
    otherwise :func:`_credible_count` answers. ``top``/``pos`` ``(N,)`` scratch."""
    if scale != 1.0:  # x / 1 is x: skipped for normalised rows
        for k in range(np.uint64(lo), np.uint64(hi)):
            row[k] = row[k] / scale
    s0 = s1 = s2 = s3 = 0.0
    x0 = x1 = x2 = x3 = 0.0
    m = 0
    k = np.uint64(lo)
    stop = np.uint64(hi)
    while k + np.uint64(4) <= stop:
        v0 = row[k]
        v1 = row[k + np.uint64(1)]
        v2 = row[k + np.uint64(2)]
        v3 = row[k + np.uint64(3)]
        s0 += v0
        s1 += v1
        s2 += v2
        s3 += v3
        x0 = v0 if v0 > x0 else x0
        x1 = v1 if v1 > x1 else x1
        x2 = v2 if v2 > x2 else x2
        x3 = v3 if v3 > x3 else x3
        m += (1 if v0 > 0.0 else 0) + (1 if v1 > 0.0 else 0) + (1 if v2 > 0.0 else 0) + (1 if v3 > 0.0 else 0)
        k += np.uint64(4)
    while k < stop:
        v0 = row[k]
        s0 += v0
        x0 = v0 if v0 > x0 else x0
        m += 1 if v0 > 0.0 else 0
        k += np.uint64(1)
    total = (s0 + s1) + (s2 + s3)
    vmax = max(max(x0, x1), max(x2, x3))
    if m == 0:
        map_cells[t] = 0
        map_prob[t] = 0.0
        cred_n[t] = 0
        cred_area[t] = 0.0
        return
    cut = vmax * _CRED_STEP
    q = 0
    for k in range(np.uint64(lo), np.uint64(hi)):  # candidates, in cell order: a few (a branch)
        v = row[k]
        if v >= cut and v > 0.0:
            top[q] = v
            pos[q] = k
            q += 1
    tol = 4.0 * (m + 2) * _EPS * total
    thr = level * total * (1.0 - 1e-12)
    run = 0.0
    a = 0.0
    count = 0
    for r in range(min(q, CRED_PICK)):
        arg = 0
        best = -1.0
        for u in range(q):  # the first largest left: lowest cell among ties
            gt = top[u] > best
            best = top[u] if gt else best
            arg = u if gt else arg
        if r == 0:
            map_cells[t] = pos[arg]
            map_prob[t] = best
            if m <= CRED_SORT_MAX:
                break
        top[arg] = -1.0  # picked
        prev = run
        run += best
        a += area[pos[arg]]
        if run >= thr:
            if run - thr > tol and thr - prev > tol:
                count = r + 1
            break
    if count > 0:
        cred_n[t] = count
        cred_area[t] = a
        return
    cnt, a = _credible_count(row, lo, hi, level, area, total, vmax, m, top, pos)
    cred_n[t] = cnt
    cred_area[t] = a


@numba.njit(cache=True, nogil=True)
def _summarise_rows(gam, t0, area, level, map_cells, map_prob, cred_n, cred_area):  # pragma: no cover - jit
    """:func:`_summarise` of each row of ``gam`` (normalised marginals of steps t0, t0 + 1, ...)."""
    n = gam.shape[1]
    top = np.empty(n, dtype=np.float64)
    pos = np.empty(n, dtype=np.int64)
    for r in range(gam.shape[0]):
        _summarise(t0 + r, gam[r], 0, n, 1.0, area, level, map_cells, map_prob, cred_n, cred_area, top, pos)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _backward_summaries(
    obs, blk, ptr, code, p, qt, w, scales, alphas, win, beta, area, level, map_cells, map_prob, cred_n, cred_area
):  # pragma: no cover - jit
    """Scaled backward recursion from the stored forward vectors, turning each into its
    posterior marginal with the per-step summaries, in one sweep from step T down to 0.

    ``alphas`` ``(T + 1, N)`` normalised forward vectors in their windows ``win`` (what lies
    outside is ignored and left alone); on return each window holds the posterior marginal
    ``alpha_t beta_t`` over its sum. ``beta`` ``(2, N)`` holds beta_T in row ``T % 2`` (0 where
    alpha_T is 0). beta_t is computed only where alpha_t > 0 with the operations of
    :func:`_backward_block` (the products ``P_ij Q[sym_ij, o_t]`` from the weight table ``w``
    when it is not empty). Returns False when some marginal's sum was not a positive finite
    number (overflow), True otherwise."""
    T = obs.size
    tables = w.shape[1] > 0
    top = np.empty(alphas.shape[1], dtype=np.float64)
    pos = np.empty(alphas.shape[1], dtype=np.int64)
    ok = True
    for t in range(T, -1, -1):
        a = alphas[t]
        bc = beta[t % 2]
        lo = win[t, 0]
        hi = win[t, 1]
        s = 0.0
        if t < T:
            bn = beta[(t + 1) % 2]
            b = blk[t]
            qr = qt[obs[t]]
            wr = w[obs[t]]
            inv = 1.0 / scales[t]
            pb = ptr[b]
            for i in range(np.uint64(lo), np.uint64(hi)):
                if a[i] > 0.0:
                    acc = 0.0
                    if tables:
                        for e in range(np.uint64(pb[i]), np.uint64(pb[i + np.uint64(1)])):
                            acc += wr[e] * bn[code[e] & _MASK]
                    else:
                        for e in range(np.uint64(pb[i]), np.uint64(pb[i + np.uint64(1)])):
                            c = code[e]
                            acc += (p[e] * qr[c >> _SHIFT]) * bn[c & _MASK]
                    x = acc * inv
                    bc[i] = x
                    g = a[i] * x
                    a[i] = g
                    s += g
                else:
                    bc[i] = 0.0
        else:
            for i in range(np.uint64(lo), np.uint64(hi)):
                g = a[i] * bc[i] if a[i] > 0.0 else 0.0
                a[i] = g
                s += g
        if not (s > 0.0 and s < np.inf):
            ok = False
            s = 1.0
        _summarise(t, a, lo, hi, s, area, level, map_cells, map_prob, cred_n, cred_area, top, pos)
    return ok


#: below this many transition entries per step the serial kernels are used: a parallel region
#: costs microseconds on an idle machine and a scheduler time slice when cores are contended
PARALLEL_MIN_ENTRIES = 400_000
#: Viterbi block length (steps per barrier) and wavefront chunk (cells)
BLOCK_STEPS = 8
CHUNK_CELLS = 1024


def _threads(threads: int | None, entries: int) -> int:
    """Number of parallel parts: ``threads`` if given, else numba's thread count for large
    problems and 1 for small ones."""
    if threads is not None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        return int(threads)
    return 1 if entries < PARALLEL_MIN_ENTRIES else max(1, numba.get_num_threads())


def _block_steps(n: int, halo: int, parts: int, n_steps: int) -> int:
    """Steps per block: :data:`BLOCK_STEPS`, fewer when the trapezoid overlaps (about
    ``K * halo`` cells per part boundary) would exceed ~10 % of a part."""
    k = BLOCK_STEPS
    if parts > 1 and halo > 0:
        k = min(k, max(1, int(0.1 * (n / parts) / halo)))
    return max(1, min(k, n_steps))


# ----------------------------------------------------------------------------------------------
# Viterbi
# ----------------------------------------------------------------------------------------------


class ViterbiResult(NamedTuple):
    """Most likely path: ``path`` ``(T + 1,)`` int64 cell ids and its joint ``log_probability``
    (including the log of the end-fix weight when one was given)."""

    path: NDArray[np.int64]
    log_probability: float


def _check_obs(observations: ArrayLike) -> NDArray[np.int8]:
    obs = np.asarray(observations)
    if obs.ndim != 1 or obs.size == 0:
        raise ValueError(f"observations must be a non-empty 1-D array, got shape {obs.shape}")
    if not np.issubdtype(obs.dtype, np.integer):
        raise ValueError(f"observations must be integer symbol indices, got dtype {obs.dtype}")
    bad = np.flatnonzero((obs < 0) | (obs >= N_SYMBOLS))
    if bad.size:
        raise ValueError(f"observation {bad[0]} is {obs[bad[0]]}, not a symbol index in 0..8")
    return obs.astype(np.int8)


def _check_start(start_prob: ArrayLike, n: int) -> NDArray[np.float64]:
    pi = np.asarray(start_prob, dtype=np.float64)
    if pi.shape != (n,):
        raise ValueError(f"start distribution must have shape ({n},), got {pi.shape}")
    if not np.all(np.isfinite(pi)) or np.any(pi < 0):
        raise ValueError("start distribution must be finite and non-negative")
    tot = pi.sum()
    if tot <= 0:
        raise ValueError("start distribution has no mass")
    return pi / tot


def _check_end(end_log: ArrayLike | None, n: int) -> NDArray[np.float64] | None:
    if end_log is None:
        return None
    w = np.asarray(end_log, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"end log-weights must have shape ({n},), got {w.shape}")
    if np.any(np.isnan(w)) or np.any(w == np.inf):
        raise ValueError("end log-weights must be finite or -inf")
    return w


def _slot_dtype(max_indegree: int) -> type[np.unsignedinteger[Any]]:
    if max_indegree <= 255:
        return np.uint8
    if max_indegree <= 65535:
        return np.uint16
    return np.uint32


def _impossible_message(obs: NDArray[np.int8], step: int) -> str:
    return (
        f"compass log impossible under the model: no cell can explain readings 0..{step} "
        f"(reading {step} is {SYMBOLS[int(obs[step])]!r}); the probability vanishes at step {step}"
    )


def viterbi(
    model: CompassHMM | Chain,
    observations: ArrayLike,
    start_prob: ArrayLike,
    *,
    end_log: ArrayLike | None = None,
    start_record: int = 0,
    emission: Emission | None = None,
    threads: int | None = None,
    block_steps: int | None = None,
) -> ViterbiResult:
    """Most likely cell sequence for a compass log.

    Args:
        model: a :class:`CompassHMM` (reused structures) or a :class:`Chain` (wrapped with
            ``emission``, default :class:`Emission`).
        observations: ``(T,)`` symbol indices 0..8.
        start_prob: ``(N,)`` initial distribution (normalised here).
        end_log: optional ``(N,)`` log-weights of the final cell (0 = no penalty, -inf =
            forbidden), e.g. from :func:`end_log_weights`.
        start_record: chain record of the first interval (time-varying chains).
        threads: parallel parts (default: numba's thread count when the chain has at least
            :data:`PARALLEL_MIN_ENTRIES` entries, else 1).
        block_steps: steps per block K (default :func:`_block_steps`); a tuning knob, the result
            does not depend on it.

    Memory: ``T * N`` bytes of back-pointers (uint8 slots; 2 or 4 bytes when a cell has more
    than 255 / 65535 predecessors), ``(K + 1) * N`` float64 scores and the chain's structure.

    Returns:
        :class:`ViterbiResult` ``(path, log_probability)``; ties go to the lowest slot (lowest
        source id). The path is optimal for log P rounded to float32 (at most ~1e-7 relative per
        step from the exact optimum); the returned log-probability is that of the path, exactly
        in float64.

    Raises:
        ImpossibleLogError: no path has positive probability; ``step`` is the first reading
            after which no cell remains possible (``T - 1`` when only the end fix is to blame).
    """
    hmm = _as_hmm(model, emission)
    obs = _check_obs(observations)
    pi = _check_start(start_prob, hmm.n)
    end = _check_end(end_log, hmm.n)
    used, blk = _plan(hmm, obs.size, start_record)
    preds = [hmm.predecessors(r) for r in used]
    ptr, (code, logp) = _stack(preds, ("code", "logp"))
    max_in = max(pr.max_indegree for pr in preds)
    halo = max(pr.halo for pr in preds)
    parts = _threads(threads, int(code.size // len(preds)))
    K = _block_steps(hmm.n, halo, parts, int(obs.size)) if block_steps is None else block_steps
    if K < 1:
        raise ValueError(f"block_steps must be >= 1, got {block_steps}")
    back = np.empty((obs.size, hmm.n), dtype=_slot_dtype(max_in))
    buf = np.empty((K + 1, hmm.n), dtype=np.float64)
    with np.errstate(divide="ignore"):
        buf[0] = np.log(pi)
    logqt = hmm.logQt
    alive = np.zeros((parts, obs.size), dtype=np.int64)
    kernel = _viterbi_parallel if parts > 1 else _viterbi_serial
    dead = kernel(buf, obs, blk, ptr, code, logp, logqt, back, halo, K, parts, CHUNK_CELLS, alive)
    if dead >= 0:
        raise ImpossibleLogError(int(dead), _impossible_message(obs, int(dead)))
    final = buf[obs.size % (K + 1)]
    if end is not None:
        final = final + end
    last = int(np.argmax(final))
    if not np.isfinite(final[last]):
        step = obs.size - 1
        raise ImpossibleLogError(
            step,
            "compass log impossible under the model: no cell allowed by the end fix is "
            f"reachable after the last reading (step {step})",
        )
    path = _backtrack(last, back, blk, ptr, code)
    del back
    exact = _path_log_probability(hmm, obs, pi, path, end, start_record)
    return ViterbiResult(path=path, log_probability=exact)


def path_log_probability(
    model: CompassHMM | Chain,
    observations: ArrayLike,
    start_prob: ArrayLike,
    path: ArrayLike,
    *,
    end_log: ArrayLike | None = None,
    start_record: int = 0,
    emission: Emission | None = None,
) -> float:
    """Joint log-probability (float64) of one ``(T + 1,)`` path and the readings, ``-inf`` if
    impossible: the quantity :func:`viterbi` maximises."""
    hmm = _as_hmm(model, emission)
    obs = _check_obs(observations)
    pi = _check_start(start_prob, hmm.n)
    x = np.asarray(path, dtype=np.int64)
    if x.shape != (obs.size + 1,):
        raise ValueError(f"path must have T + 1 = {obs.size + 1} cells, got shape {x.shape}")
    if x.min() < 0 or x.max() >= hmm.n:
        raise ValueError(f"path cells must be in [0, {hmm.n})")
    return _path_log_probability(hmm, obs, pi, x, _check_end(end_log, hmm.n), start_record)


def _path_log_probability(
    hmm: CompassHMM,
    obs: NDArray[np.int8],
    pi: NDArray[np.float64],
    x: NDArray[np.int64],
    end: NDArray[np.float64] | None,
    start_record: int,
) -> float:
    recs = hmm.step_records(obs.size, start_record)
    src, dst = x[:-1], x[1:]
    pij = np.zeros(obs.size, dtype=np.float64)
    sym = np.zeros(obs.size, dtype=np.int8)
    for r in np.unique(recs):
        sel = np.flatnonzero(recs == r)
        pij[sel] = np.asarray(hmm.chain.P[int(r)][src[sel], dst[sel]]).ravel()
        sym[sel] = hmm.emission.edge_symbols(hmm.chain, int(r), src[sel], dst[sel])
    return _sum_path_terms(hmm, obs, pi, x, pij, sym, end)


def _sum_path_terms(
    hmm: CompassHMM,
    obs: NDArray[np.int8],
    pi: NDArray[np.float64],
    x: NDArray[np.int64],
    pij: NDArray[np.float64],
    sym: NDArray[np.integer],
    end: NDArray[np.float64] | None,
) -> float:
    """Joint log-probability of path ``x`` from its per-step ``P[x_t, x_{t+1}]`` and true
    symbols (a symbol is irrelevant where ``pij`` is 0)."""
    last = 0.0 if end is None else float(end[x[-1]])
    return float(_path_score(float(pi[x[0]]), pij, np.asarray(sym, dtype=np.int64), obs, hmm.logQ, last))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _path_score(pi0, pij, sym, obs, logq, last):  # pragma: no cover - jit
    """``log pi0 + sum_t log pij[t] + sum_t logQ[sym[t], obs[t]] + last``, summed in that
    order (``-inf`` when a factor is 0; the symbol of a step with ``pij = 0`` is not read)."""
    total = np.log(pi0)
    for t in range(pij.size):
        total += np.log(pij[t])
    emit = 0.0
    for t in range(pij.size):
        if pij[t] > 0.0:
            emit += logq[sym[t], obs[t]]
    return total + emit + last


# ----------------------------------------------------------------------------------------------
# Forward-backward
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Posterior:
    """Forward-backward result for a log of T readings over N cells.

    Attributes:
        log_likelihood: ``log p(readings [, end fix])`` summed over all paths.
        level: probability level of the credible regions.
        map_cells: ``(T + 1,)`` int64 cell of highest marginal at each step.
        map_prob: ``(T + 1,)`` float64 its marginal.
        path_prob: ``(T + 1,)`` float64 marginal of the given path's cell at each step (``None``
            when no path was given).
        credible_cells: ``(T + 1,)`` int64 size of the smallest set of cells holding at least
            ``level`` of the mass.
        credible_area_km2: ``(T + 1,)`` float64 area of that set.
        final: ``(N,)`` float64 marginal of the last state.
        marginals: ``(T + 1, N)`` float32 all marginals (only when requested).
    """

    log_likelihood: float
    level: float
    map_cells: NDArray[np.int64]
    map_prob: NDArray[np.float64]
    path_prob: NDArray[np.float64] | None
    credible_cells: NDArray[np.int64]
    credible_area_km2: NDArray[np.float64]
    final: NDArray[np.float64]
    marginals: NDArray[np.float32] | None = field(default=None)


def credible_region(marginal: ArrayLike, level: float = 0.9) -> NDArray[np.int64]:
    """Smallest set of cells whose marginal mass is at least ``level`` (of the total), as cell
    ids sorted by decreasing probability. ``marginal`` is ``(N,)``."""
    g = np.asarray(marginal, dtype=np.float64)
    if not 0.0 < level <= 1.0:
        raise ValueError(f"credible level must be in (0, 1], got {level}")
    nz = np.flatnonzero(g > 0)
    if nz.size == 0:
        return nz.astype(np.int64)
    vals = g[nz]
    order = np.argsort(-vals, kind="stable")
    cs = np.cumsum(vals[order])
    # a relative tolerance so that rounding in the cumulative sum cannot add one cell
    k = int(np.searchsorted(cs, level * cs[-1] * (1.0 - 1e-12), side="left")) + 1
    return nz[order[: min(k, nz.size)]].astype(np.int64)


def _check_level(level: float) -> float:
    if not 0.0 < level <= 1.0:
        raise ValueError(f"credible level must be in (0, 1], got {level}")
    return float(level)


def credible_summary(marginal: ArrayLike, level: float, area_km2: NDArray[np.float64]) -> tuple[int, float]:
    """Size and area of :func:`credible_region` in O(N) (no full sort; see
    :func:`_credible_count`). The size always equals the sorted one; the area is the same sum
    in another order.

    Args:
        marginal: ``(N,)`` probabilities.
        level: credible level in (0, 1].
        area_km2: ``(N,)`` cell areas.

    Returns:
        ``(number of cells, area in km^2)``.
    """
    g = np.ascontiguousarray(marginal, dtype=np.float64)
    _check_level(level)
    area = np.ascontiguousarray(area_km2, dtype=np.float64)
    out = (np.zeros(1, np.int64), np.zeros(1), np.zeros(1, np.int64), np.zeros(1))
    _summarise_rows(np.where(g > 0, g, 0.0)[None, :], 0, area, float(level), *out)
    return int(out[2][0]), float(out[3][0])


class _Summaries:
    """Per-step summaries of posterior marginals (filled by the numba kernels)."""

    def __init__(self, n_states: int, grid: CellGrid, level: float) -> None:
        self.map_cells = np.zeros(n_states, dtype=np.int64)
        self.map_prob = np.zeros(n_states, dtype=np.float64)
        self.path_prob: NDArray[np.float64] | None = None
        self.cred_n = np.zeros(n_states, dtype=np.int64)
        self.cred_area = np.zeros(n_states, dtype=np.float64)
        self.area_km2 = _area_km2(grid)
        self.level = level

    def outputs(self) -> tuple[Any, ...]:
        return (self.area_km2, self.level, self.map_cells, self.map_prob, self.cred_n, self.cred_area)

    def posterior(self, log_lik: float, final: NDArray[np.float64], dense: NDArray[np.float32] | None) -> Posterior:
        return Posterior(
            log_likelihood=log_lik,
            level=self.level,
            map_cells=self.map_cells,
            map_prob=self.map_prob,
            path_prob=self.path_prob,
            credible_cells=self.cred_n,
            credible_area_km2=self.cred_area,
            final=final,
            marginals=dense,
        )


_areas_km2: weakref.WeakKeyDictionary[CellGrid, NDArray[np.float64]] = weakref.WeakKeyDictionary()


def _area_km2(grid: CellGrid) -> NDArray[np.float64]:
    """``(N,)`` cell areas in km^2, computed once per grid (the kernels only read it)."""
    area = _areas_km2.get(grid)
    if area is None:
        area = _areas_km2[grid] = np.ascontiguousarray(grid.area_m2 / 1e6, dtype=np.float64)
    return area


def _normalise_rows(block: NDArray[np.float64]) -> NDArray[np.float64]:
    """Scale each row of a 2-D array to sum 1 (rows of zeros stay zero), in place."""
    s = block.sum(axis=1, keepdims=True)
    block /= np.where(s > 0, s, 1.0)
    return block


#: the fused passes keep all T + 1 forward vectors and (for the Viterbi) score rows, 8 bytes
#: each per cell and step, and a list of the cells the Viterbi reached (4 bytes each at most):
#: "auto" uses them up to this many ``(T + 1) * N`` entries (40 MB)
FUSED_MAX_ENTRIES = 2_000_000
#: each thread keeps the buffers of its last fused call up to this size for the next one
#: (allocating fresh ones costs a page fault per 4 KiB: ~1 ms for the sample model at T = 100)
WORKSPACE_MAX_BYTES = 16 * 2**20


def _use_fused(method: Method | str, parts: int, n: int, T: int) -> bool:
    if method == "auto":
        return parts == 1 and (T + 1) * n <= FUSED_MAX_ENTRIES
    if method in ("fused", "checkpointed"):
        return method == "fused"
    raise ValueError(f"unknown method {method!r}; choose auto, fused or checkpointed")


def _entries_per_step(hmm: CompassHMM, used: Sequence[int]) -> int:
    return int(sum(hmm.links(r, "src").code.size for r in used) // len(used))


class _Workspace:
    """Buffers of the fused passes for T + 1 <= ``rows`` steps over ``n`` cells. ``scores``
    holds -inf except the cells listed by ``seen``/``seen_ptr`` (see :func:`_viterbi_within`);
    the other buffers hold garbage outside what a call writes."""

    def __init__(self, rows: int, n: int) -> None:
        self.rows, self.n = rows, n
        self.alphas = np.empty((rows, n), dtype=np.float64)
        self.scores = np.full((rows, n), -np.inf)
        self.seen = np.empty(rows * n, dtype=np.int32)
        self.seen_ptr = np.zeros(rows + 1, dtype=np.int64)
        self.win = np.empty((rows, 2), dtype=np.int64)
        self.beta = np.empty((2, n), dtype=np.float64)
        self.act = np.empty(n, dtype=np.int64)

    @property
    def nbytes(self) -> int:
        return int(self.alphas.nbytes + self.scores.nbytes + self.seen.nbytes)

    def clear_scores(self) -> None:
        """Reset the score cells a call left (so views of other lengths may reuse them)."""
        s, ptr = self.scores, self.seen_ptr
        for t in range(1, self.rows):
            if ptr[t + 1] > ptr[t]:
                s[t, self.seen[ptr[t] : ptr[t + 1]]] = -np.inf
        ptr[:] = 0


_local = threading.local()


def _workspace(T: int, n: int) -> _Workspace:
    """This thread's buffers for T + 1 steps over n cells (kept for the next call up to
    :data:`WORKSPACE_MAX_BYTES`; a thread keeps one set, for the last shape it used)."""
    ws: _Workspace | None = getattr(_local, "workspace", None)
    if ws is not None and ws.n == n and ws.rows == T + 1:
        return ws
    new = _Workspace(T + 1, n)
    _local.workspace = new if new.nbytes <= WORKSPACE_MAX_BYTES else None
    return new


#: the restricted Viterbi of :func:`_fused` trusts posterior marginals down to this value
_MIN_TRUSTED_POSTERIOR = 1e-250
#: ... when no normalised forward value (times the smallest transition weight) fell below this
#: one, so no product underflowed on the way
_MIN_TRUSTED_PRODUCT = 1e-290
#: first threshold tried when the greedy path's bound is lower (most paths clear it)
_THETA_FIRST = 1e-2


def _fused(
    hmm: CompassHMM,
    obs: NDArray[np.int8],
    pi: NDArray[np.float64],
    end: NDArray[np.float64] | None,
    used: list[int],
    blk: NDArray[np.int64],
    *,
    do_viterbi: bool,
    path: NDArray[np.int64] | None,
    level: float,
    marginals: bool,
) -> tuple[ViterbiResult | None, Posterior]:
    """Forward-backward with its summaries in two single-thread sweeps over all T + 1 stored
    forward vectors (:func:`_push_forward`, :func:`_backward_summaries`), then, with
    ``do_viterbi``, the Viterbi path restricted to the cells its posterior allows; the
    summaries then report the marginal of that path (else of ``path``). ``O(T N)`` memory in
    per-thread buffers reused across calls, no per-step Python.

    Why the restriction is exact: the posterior marginal of a cell is at least the posterior
    probability of any single path through it, so every cell of a most likely path x* has
    ``gamma_t(x*_t) >= P(x*, readings) / P(readings) >= exp(V - log L)`` for any path of
    log-probability V (the path following the highest marginals, :func:`_greedy_path`, or the
    best path found among the cells above :data:`_THETA_FIRST`). The max-product recursion
    pushing only from cells above that bound (halved against rounding, and lowered by the
    float32 rounding of log P that the Viterbi optimises) gives every cell of every most
    likely path its exact score and every other cell a score no higher than its exact one, so
    the final argmax and the back-pointers, ties included, are those of :func:`viterbi`: the
    same path, bit for bit. Posteriors this small are trusted only above
    :data:`_MIN_TRUSTED_POSTERIOR` and when no product underflowed in the forward pass;
    otherwise (and for impossible logs) the plain recursion runs."""
    n, T = hmm.n, int(obs.size)
    plan = hmm.fused_plan(used)
    ptr, code, p, w = plan.ptr, plan.code, plan.p, plan.w
    ws = _workspace(T, n)
    win = ws.win
    # the dense marginals must be zero outside the windows: a fresh buffer
    alphas = np.zeros((T + 1, n), dtype=np.float64) if marginals else ws.alphas
    alphas[0] = pi
    scales = np.empty(T, dtype=np.float64)
    fdead, low = _push_forward(
        obs, blk, ptr, code, p, hmm.Qt, w, plan.ptr_d, plan.code_d, plan.w_d, alphas, win, scales, ws.act, plan.halo
    )
    vit = _Restricted(hmm, obs, pi, end, blk, plan, alphas, ws) if do_viterbi else None
    if fdead >= 0:
        if vit is not None:  # the Viterbi's error comes first (as viterbi() before forward_backward())
            vit.run(0.0)
        raise ImpossibleLogError(int(fdead), _impossible_message(obs, int(fdead)))
    lo, hi = win[T]
    alpha_T = np.zeros(n, dtype=np.float64)  # the row holds stale values outside its window
    alpha_T[lo:hi] = alphas[T, lo:hi]
    beta_T, log_c_end = _end_beta(alpha_T, end, T)  # the Viterbi's end-fix error, same words
    log_lik = float(np.sum(np.log(scales)) + log_c_end)
    ws.beta[T % 2] = beta_T
    summ = _Summaries(T + 1, hmm.chain.grid, level)
    ok = _backward_summaries(obs, blk, ptr, code, p, hmm.Qt, w, scales, alphas, win, ws.beta, *summ.outputs())
    final = alpha_T
    final[lo:hi] = alphas[T, lo:hi]
    vres = None
    if vit is not None:  # alphas now holds the marginals
        if ok and low * plan.weight >= _MIN_TRUSTED_PRODUCT:
            slack = math.log(2.0) + 2.0 * float(plan.logp_error[blk].sum())

            def bound(v: float) -> float:  # posterior of a path of log-probability v, lowered
                b = v - log_lik - slack
                return math.exp(b) if np.isfinite(b) and b >= math.log(_MIN_TRUSTED_POSTERIOR) else 0.0

            theta = bound(vit.score(_greedy_path(alphas, win, blk, ptr, code)))
            if theta < _THETA_FIRST:  # try the cells above a guess: exact if its path clears it
                trial = vit.run(_THETA_FIRST)
                if trial is not None and bound(trial.log_probability) >= _THETA_FIRST:
                    vres = trial
                elif trial is not None:
                    theta = max(theta, bound(trial.log_probability))
            if vres is None and theta > 0.0:
                vres = vit.run(theta)
        if vres is None:
            vres = vit.run(0.0)
        assert vres is not None
        path = vres.path
    if path is not None:
        summ.path_prob = _path_marginals(alphas, win, path)
    dense = alphas.astype(np.float32) if marginals else None
    return vres, summ.posterior(log_lik, final, dense)


@numba.njit(cache=True, nogil=True)
def _path_marginals(gam, win, path):  # pragma: no cover - jit
    """``(T + 1,)`` float64 ``gam[t, path[t]]``, 0 where the cell lies outside the row's
    window ``win[t]`` (the rows hold stale values there)."""
    out = np.zeros(path.size, dtype=np.float64)
    for t in range(path.size):
        j = path[t]
        if win[t, 0] <= j < win[t, 1]:
            out[t] = gam[t, j]
    return out


def _stack_weights(succ: Sequence[Successors]) -> NDArray[np.float64]:
    """The weight tables of the records, concatenated like :func:`_stack` (``(9, 0)`` unless
    every record has one)."""
    if any(sc.w.shape[1] != sc.p.size for sc in succ):
        return np.empty((N_SYMBOLS, 0), dtype=np.float64)
    return _stack_tables([sc.w for sc in succ])


def _stack_tables(tables: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    """``(9, E)`` tables concatenated like :func:`_stack` (``(9, 0)`` if one is empty)."""
    if any(tb.shape[1] == 0 for tb in tables):
        return np.empty((N_SYMBOLS, 0), dtype=np.float64)
    return tables[0] if len(tables) == 1 else np.concatenate(tables, axis=1)


class _Restricted:
    """The Viterbi recursion of :func:`_fused` over its stacked by-source structure, restricted
    to the cells whose posterior marginal (``gam``) is at least a threshold; score rows in the
    workspace (left all -inf past row 0 when done, for the next call)."""

    def __init__(
        self,
        hmm: CompassHMM,
        obs: NDArray[np.int8],
        pi: NDArray[np.float64],
        end: NDArray[np.float64] | None,
        blk: NDArray[np.int64],
        plan: _FusedPlan,
        gam: NDArray[np.float64],
        ws: _Workspace,
    ) -> None:
        self.hmm, self.obs, self.pi, self.blk, self.plan, self.gam, self.ws = hmm, obs, pi, blk, plan, gam, ws
        self.end = np.empty(0, dtype=np.float64) if end is None else end  #: ``(0,)``: no end fix
        with np.errstate(divide="ignore"):
            self.log_pi = np.log(pi)

    def score(self, path: NDArray[np.int64]) -> float:
        """Exact joint log-probability of a path (``-inf`` if it is impossible)."""
        pl = self.plan
        return float(_score_path(path, self.blk, pl.ptr, pl.code, pl.p, self.pi, self.end, self.obs, self.hmm.logQ))

    def run(self, theta: float) -> ViterbiResult | None:
        """Most likely path among those through cells of marginal ``>= theta`` (``None`` if there
        is none); ``theta = 0`` is the plain recursion, with the errors of :func:`viterbi`."""
        hmm, obs, T, ws, pl = self.hmm, self.obs, int(self.obs.size), self.ws, self.plan
        scores = ws.scores
        try:
            scores[0] = self.log_pi
            dead, path, logp = _restricted_viterbi(
                obs,
                self.blk,
                pl.ptr,
                pl.code,
                pl.p,
                pl.logp,
                pl.ptr_d,
                pl.code_d,
                pl.logp_d,
                hmm.logQt,
                hmm.logQ,
                self.gam,
                theta,
                scores,
                ws.seen,
                ws.seen_ptr,
                self.pi,
                self.end,
            )
            if dead != -1:
                if theta > 0.0:
                    return None
                if dead >= 0:
                    raise ImpossibleLogError(int(dead), _impossible_message(obs, int(dead)))
                raise ImpossibleLogError(
                    T - 1,
                    "compass log impossible under the model: no cell allowed by the end "
                    f"fix is reachable after the last reading (step {T - 1})",
                )
        except BaseException:
            ws.clear_scores()
            raise
        return ViterbiResult(path=path, log_probability=float(logp))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _score_path(path, blk, ptr, code, p, pi, end, obs, logq):  # pragma: no cover - jit
    """Exact joint log-probability of ``path`` (:func:`_path_terms` in the by-source
    structure, then :func:`_path_score`, as :func:`_sum_path_terms`); ``end`` ``(0,)`` for no
    end fix."""
    pij, sym = _path_terms(path, blk, ptr, code, p)
    last = end[path[path.size - 1]] if end.size > 0 else 0.0
    return _path_score(pi[path[0]], pij, sym, obs, logq, last)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _restricted_viterbi(
    obs, blk, ptr, code, p, logp, ptr_d, code_d, logp_d, logqt, logq, gam, theta, scores, seen, seen_ptr, pi, end
):  # pragma: no cover - jit
    """:func:`_viterbi_within`, then the best final cell (``scores[T] + end``, the first of the
    largest, as ``np.argmax``; ``end`` ``(0,)`` for no end fix), :func:`_backtrack_scores`
    from it and the path's exact log-probability (:func:`_score_path`), in one call.

    Returns ``(status, path, log-probability)``: status -1 when a path was found, else the
    step after which every score is -inf, or -2 when no final cell is allowed by the end fix
    (path empty)."""
    dead = _viterbi_within(obs, blk, ptr, code, logp, logqt, gam, theta, scores, seen, seen_ptr)
    none = np.empty(0, dtype=np.int64)
    if dead >= 0:
        return dead, none, -np.inf
    T = obs.size
    row = scores[T]
    best = -np.inf
    last = 0
    if end.size > 0:
        for j in range(row.size):
            f = row[j] + end[j]
            if f > best:
                best = f
                last = j
    else:
        for j in range(row.size):
            f = row[j]
            if f > best:
                best = f
                last = j
    if not best > -np.inf:
        return -2, none, -np.inf
    path = _backtrack_scores(last, scores, obs, blk, ptr_d, code_d, logp_d, logqt)
    return -1, path, _score_path(path, blk, ptr, code, p, pi, end, obs, logq)


def forward_backward(
    model: CompassHMM | Chain,
    observations: ArrayLike,
    start_prob: ArrayLike,
    *,
    end_log: ArrayLike | None = None,
    start_record: int = 0,
    path: ArrayLike | None = None,
    level: float = 0.9,
    marginals: bool = False,
    max_dense: int = MAX_DENSE_ENTRIES,
    emission: Emission | None = None,
    threads: int | None = None,
    method: Method | str = "auto",
) -> Posterior:
    """Posterior marginals of the cell at every step (scaled forward-backward).

    Args:
        model, observations, start_prob, end_log, start_record, emission, threads: as
            :func:`viterbi` (one parallel region per step: parallel only for large chains).
        path: optional ``(T + 1,)`` cells whose marginal is reported per step (the Viterbi path).
        level: credible-region probability (0.9 = smallest set holding >= 90 %).
        marginals: also return the dense ``(T + 1, N)`` float32 marginals; refused (ValueError)
            above ``max_dense`` entries, use the summaries instead.
        method: ``"fused"``: two single-thread sweeps keeping all T + 1 forward vectors
            (``8 (T + 1) N`` bytes; :func:`_fused`); ``"checkpointed"``: forward vectors kept
            every ``~sqrt(T)`` steps and recomputed per block (``O(sqrt(T) N)`` memory, parallel
            kernels); ``"auto"`` (default): fused for a single thread up to
            :data:`FUSED_MAX_ENTRIES` entries, else checkpointed. Same results either way.

    Each marginal sums to 1.

    Raises:
        ImpossibleLogError: as :func:`viterbi`.
    """
    hmm = _as_hmm(model, emission)
    obs = _check_obs(observations)
    pi = _check_start(start_prob, hmm.n)
    end = _check_end(end_log, hmm.n)
    level = _check_level(level)
    n, T = hmm.n, int(obs.size)
    p_arr = None if path is None else np.ascontiguousarray(path, dtype=np.int64)
    if p_arr is not None and p_arr.shape != (T + 1,):
        raise ValueError(f"path must have T + 1 = {T + 1} cells, got shape {p_arr.shape}")
    if marginals and (T + 1) * n > max_dense:
        raise ValueError(
            f"dense marginals would hold {(T + 1) * n:,} values (> {max_dense:,}); "
            "use the per-step summaries (marginals=False)"
        )
    used, blk = _plan(hmm, T, start_record)
    parts = _threads(threads, _entries_per_step(hmm, used))
    if _use_fused(method, parts, n, T):
        return _fused(hmm, obs, pi, end, used, blk, do_viterbi=False, path=p_arr, level=level, marginals=marginals)[1]
    return _checkpointed(hmm, obs, pi, end, used, blk, parts, p_arr, level, marginals)


def _checkpointed(
    hmm: CompassHMM,
    obs: NDArray[np.int8],
    pi: NDArray[np.float64],
    end: NDArray[np.float64] | None,
    used: list[int],
    blk: NDArray[np.int64],
    parts: int,
    path: NDArray[np.int64] | None,
    level: float,
    marginals: bool,
) -> Posterior:
    """Forward-backward in ``O(sqrt(T) N)`` memory: the forward pass keeps a checkpoint every
    ``K = ceil(sqrt(T + 1))`` steps, the backward pass recomputes each block's forward vectors
    from its checkpoint; parallel kernels when ``parts > 1``."""
    n, T = hmm.n, int(obs.size)
    dense = np.zeros((T + 1, n), dtype=np.float32) if marginals else None
    fwd_links = [hmm.links(r, "dst") for r in used]
    halo = max(lk.halo for lk in fwd_links)
    ptr_f, (code_f, p_f) = _stack(fwd_links, ("code", "p"))
    ptr_b, (code_b, p_b) = _stack([hmm.links(r, "src") for r in used], ("code", "p"))
    qt = hmm.Qt
    fwd = _forward_parallel if parts > 1 else _forward_serial
    bwd = _backward_parallel if parts > 1 else _backward_serial

    K = max(1, math.isqrt(T + 1) + (0 if math.isqrt(T + 1) ** 2 == T + 1 else 1))
    n_ck = T // K + 1
    store = np.zeros((n_ck, n), dtype=np.float64)
    store[0] = pi
    buf = np.zeros((2, n), dtype=np.float64)
    buf[0] = pi
    scales = np.empty(T, dtype=np.float64)
    dead = fwd(buf, obs, blk, ptr_f, code_f, p_f, qt, K, store, scales, halo)
    if dead >= 0:
        raise ImpossibleLogError(int(dead), _impossible_message(obs, int(dead)))
    alpha_T = buf[T % 2].copy()
    beta_T, log_c_end = _end_beta(alpha_T, end, T)
    log_lik = float(np.sum(np.log(scales)) + log_c_end)

    summ = _Summaries(T + 1, hmm.chain.grid, level)
    path_prob = None if path is None else np.zeros(T + 1, dtype=np.float64)
    gamma_T = _normalise_rows((alpha_T * beta_T)[None, :])[0]
    _summarise_rows(gamma_T[None, :], T, *summ.outputs())
    if path_prob is not None and path is not None:
        path_prob[T] = gamma_T[path[T]]
    if dense is not None:
        dense[T] = gamma_T
    beta_next = beta_T
    for k in range(n_ck - 1, -1, -1):
        s = k * K
        if s >= T:
            continue
        e = min(s + K, T)
        m = e - s  # states s..e-1
        alphas = np.zeros((m, n), dtype=np.float64)
        alphas[0] = store[k]
        if m > 1:
            buf2 = np.zeros((2, n), dtype=np.float64)
            buf2[0] = store[k]
            sc = np.empty(m - 1, dtype=np.float64)
            fwd(buf2, obs[s : e - 1], blk[s : e - 1], ptr_f, code_f, p_f, qt, 1, alphas, sc, halo)
        out = np.empty((m + 1, n), dtype=np.float64)
        out[m] = beta_next
        bwd(out, alphas, obs[s:e], blk[s:e], ptr_b, code_b, p_b, qt, scales[s:e])
        beta_next = out[0].copy()
        np.multiply(alphas, out[:m], out=alphas)  # posterior marginals, in place
        del out
        gam = _normalise_rows(alphas)
        _summarise_rows(gam, s, *summ.outputs())
        if path_prob is not None and path is not None:
            path_prob[s:e] = gam[np.arange(m), path[s:e]]
        if dense is not None:
            dense[s:e] = gam
    summ.path_prob = path_prob
    return summ.posterior(log_lik, gamma_T, dense)


def _end_beta(
    alpha_T: NDArray[np.float64], end: NDArray[np.float64] | None, T: int
) -> tuple[NDArray[np.float64], float]:
    """Scaled beta at the last step and ``log c_end = log sum_j alpha_T[j] e(j)``, in log space
    so that a sharp soft end fix cannot underflow."""
    if end is None:
        return np.where(alpha_T > 0, 1.0, 0.0), 0.0
    alive = alpha_T > 0
    with np.errstate(divide="ignore"):
        s = np.where(alive, np.log(np.where(alive, alpha_T, 1.0)) + end, -np.inf)
    mx = float(s.max())
    if not np.isfinite(mx):
        raise ImpossibleLogError(
            T - 1,
            "compass log impossible under the model: no cell allowed by the end fix is "
            f"reachable after the last reading (step {T - 1})",
        )
    log_c = mx + float(np.log(np.exp(s - mx).sum()))
    with np.errstate(over="ignore"):
        beta = np.where(alive, np.exp(np.minimum(end - log_c, 700.0)), 0.0)
    return beta, log_c


# ----------------------------------------------------------------------------------------------
# Start distribution and end fix
# ----------------------------------------------------------------------------------------------


_cell_sizes: weakref.WeakKeyDictionary[CellGrid, float] = weakref.WeakKeyDictionary()


def cell_size_m(grid: CellGrid) -> float:
    """Typical cell size in metres: median of ``sqrt(dx * dy)`` (kept per grid)."""
    size = _cell_sizes.get(grid)
    if size is None:
        size = _cell_sizes[grid] = float(np.median(np.sqrt(grid.dx * grid.dy)))
    return size


def _snap(grid: CellGrid, lon: float, lat: float, what: str, max_offset_km: float | None) -> tuple[int, float, float]:
    """Nearest water cell of a fix and the fix on the local plane; LogError if too far."""
    if not (np.isfinite(lon) and np.isfinite(lat)):
        raise LogError(f"{what} fix must have finite coordinates, got lat={lat}, lon={lon}")
    x, y = grid.projection.forward(lon, lat)
    dist, cell = grid.tree.query([float(x), float(y)])  # as grid.locate, on this thread only
    limit_m = MAX_OFFSET_CELLS * cell_size_m(grid) if max_offset_km is None else 1000.0 * max_offset_km
    d = float(dist)
    if d > limit_m:
        raise LogError(
            f"{what} fix (lat {lat:.5f}, lon {lon:.5f}) is {d / 1000:.1f} km from the nearest "
            f"water cell of the model (limit {limit_m / 1000:.1f} km): it is on land or outside "
            "the model grid"
        )
    return int(cell), float(x), float(y)


def start_distribution(
    grid: CellGrid,
    lon: float,
    lat: float,
    mode: StartMode | str = "deterministic",
    *,
    radius_km: float | None = None,
    ring: int | None = None,
    max_offset_km: float | None = None,
) -> NDArray[np.float64]:
    """Initial distribution ``(N,)`` float64 for a start fix in degrees.

    ``mode``:
        ``"deterministic"``: all mass on the water cell nearest the fix.
        ``"neighbourhood"``: uniform over the cells whose centre lies within ``radius_km`` of the
            fix (always including the nearest cell), or, with ``ring=k`` (default ``k = 1`` when
            neither is given), over the cells within ``k`` grid steps of the nearest cell.
        ``"uniform"``: uniform over all water cells (the fix is still checked).

    Raises:
        LogError: the fix is more than ``max_offset_km`` (default :data:`MAX_OFFSET_CELLS`
            cells) from every water cell: on land or outside the grid.
    """
    cell, x, y = _snap(grid, lon, lat, "start", max_offset_km)
    pi = np.zeros(grid.n, dtype=np.float64)
    if mode == "deterministic":
        pi[cell] = 1.0
    elif mode in ("neighbourhood", "neighborhood"):
        if radius_km is not None and ring is not None:
            raise ValueError("give either radius_km or ring for a neighbourhood start, not both")
        if radius_km is not None:
            if not (np.isfinite(radius_km) and radius_km >= 0):
                raise ValueError(f"radius_km must be >= 0, got {radius_km}")
            near = grid.tree.query_ball_point([x, y], 1000.0 * radius_km)
            pi[np.asarray(near, dtype=np.int64)] = 1.0
            pi[cell] = 1.0
        else:
            k = 1 if ring is None else int(ring)
            if k < 0:
                raise ValueError(f"ring must be >= 0, got {ring}")
            pi[grid.ring(cell, k)] = 1.0
        pi /= pi.sum()
    elif mode == "uniform":
        pi[:] = 1.0 / grid.n
    else:
        raise ValueError(f"unknown start mode {mode!r}; choose deterministic, neighbourhood or uniform")
    return pi


def end_log_weights(
    grid: CellGrid,
    lon: float,
    lat: float,
    mode: Literal["soft", "hard"] | str = "soft",
    *,
    sigma_km: float | None = None,
    radius_km: float | None = None,
    max_offset_km: float | None = None,
) -> NDArray[np.float64]:
    """Log-weights ``(N,)`` of the final cell given an end fix in degrees.

    ``"soft"``: Gaussian ``-d^2 / (2 sigma^2)`` in the distance ``d`` from the fix to the cell
    centre (0 at the fix; ``sigma_km`` defaults to one cell size). ``"hard"``: 0 for cells whose
    centre is within ``radius_km`` (default one cell size) of the fix, and for the nearest cell,
    ``-inf`` elsewhere. Raises :class:`LogError` when the fix is on land or off the grid.
    """
    cell, x, y = _snap(grid, lon, lat, "end", max_offset_km)
    size_km = cell_size_m(grid) / 1000.0
    d_m = np.hypot(grid.x - x, grid.y - y)
    if mode == "soft":
        sig = size_km if sigma_km is None else float(sigma_km)
        if not (np.isfinite(sig) and sig > 0):
            raise ValueError(f"sigma_km must be > 0, got {sigma_km}")
        return -0.5 * (d_m / (1000.0 * sig)) ** 2
    if mode == "hard":
        rad = size_km if radius_km is None else float(radius_km)
        if not (np.isfinite(rad) and rad >= 0):
            raise ValueError(f"radius_km must be >= 0, got {radius_km}")
        w = np.where(d_m <= 1000.0 * rad, 0.0, -np.inf)
        w[cell] = 0.0
        return w
    raise ValueError(f"unknown end mode {mode!r}; choose soft, hard or ignore")


def record_for_time(chain: Chain, when: Any) -> int:
    """Index of the chain record nearest to ``when`` (0 for a frozen chain or unknown times)."""
    if not chain.time_varying:
        return 0
    times = np.asarray(chain.times, dtype="datetime64[s]")
    if np.any(np.isnat(times)):
        return 0
    if hasattr(when, "tzinfo") and when.tzinfo is not None:
        when = when.astimezone(UTC).replace(tzinfo=None)
    t = np.datetime64(when, "s")
    return int(np.argmin(np.abs((times - t).astype(np.int64))))


# ----------------------------------------------------------------------------------------------
# Track and localize
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Track:
    """A localized drifter track of T + 1 points.

    Attributes:
        log_id: the log's identifier.
        times: ``(T + 1,)`` datetime64[s] UTC.
        cells: ``(T + 1,)`` int64 Viterbi cells.
        lon, lat: ``(T + 1,)`` float64 degrees of the cell centres.
        posterior: ``(T + 1,)`` float64 posterior marginal of the Viterbi cell at each step.
        credible_area_km2: ``(T + 1,)`` float64 area of the smallest region holding
            ``credible_level`` of the posterior mass.
        credible_cells: ``(T + 1,)`` int64 number of cells in that region.
        credible_level: probability of the credible regions (0.9).
        log_probability: joint log-probability of the Viterbi path (with the end-fix term).
        log_likelihood: log-likelihood of the readings summed over all paths.
        regions: per-point region labels (``B_i``, ``B(j)``, ``B(i,j)``) when groups were given.
        final_region: region label of the last point, when groups were given.
        absorption: ``(g,)`` float64 probability that the drifter ends in each attractor: the
            final posterior marginal times ``groups.absorption``; ``None`` without groups.
        attractor_labels: labels ``B_1..B_g`` matching ``absorption``.
    """

    log_id: str
    times: NDArray[np.datetime64]
    cells: NDArray[np.int64]
    lon: NDArray[np.float64]
    lat: NDArray[np.float64]
    posterior: NDArray[np.float64]
    credible_area_km2: NDArray[np.float64]
    credible_cells: NDArray[np.int64]
    credible_level: float
    log_probability: float
    log_likelihood: float
    regions: tuple[str, ...] | None = None
    final_region: str | None = None
    absorption: NDArray[np.float64] | None = None
    attractor_labels: tuple[str, ...] | None = None

    @property
    def n_points(self) -> int:
        return int(self.cells.size)

    def to_geojson(self) -> dict[str, Any]:
        """RFC 7946 Feature: LineString of ``[lon, lat]`` with per-point properties (arrays
        aligned with the coordinates, times as ISO 8601 UTC strings in ``datetimes`` as in OGC
        Moving Features)."""
        coords = [[float(a), float(b)] for a, b in zip(self.lon, self.lat, strict=True)]
        props: dict[str, Any] = {
            "log_id": self.log_id,
            "datetimes": [_iso(t) for t in self.times],
            "cells": [int(c) for c in self.cells],
            "posterior": [float(p) for p in self.posterior],
            "credible_level": float(self.credible_level),
            "credible_area_km2": [float(a) for a in self.credible_area_km2],
            "credible_cells": [int(c) for c in self.credible_cells],
            "log_probability": float(self.log_probability),
            "log_likelihood": float(self.log_likelihood),
            "regions": None if self.regions is None else list(self.regions),
            "final_region": self.final_region,
            "absorption": None if self.absorption is None else [float(a) for a in self.absorption],
            "attractors": None if self.attractor_labels is None else list(self.attractor_labels),
        }
        return {"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords}, "properties": props}


def _iso(t: np.datetime64) -> str:
    return str(np.datetime_as_string(np.datetime64(t, "s"), unit="s")) + "Z"


class _GroupTables(NamedTuple):
    labels: NDArray[np.object_]  #: ``(N,)`` region label of every cell (``Groups.label_of``)
    absorption_t: Any  #: ``(g, N)`` CSR transpose of ``Groups.absorption``, or None


_group_tables: weakref.WeakKeyDictionary[Groups, _GroupTables] = weakref.WeakKeyDictionary()


def _tables_of(groups: Groups) -> _GroupTables:
    """Per-cell labels and the transposed absorption matrix of an analysis, kept per analysis."""
    tables = _group_tables.get(groups)
    if tables is None:
        g = groups.n_attractors
        names = np.array([f"B_{a + 1}" for a in range(g)] + [tg.label for tg in groups.transient_groups], dtype=object)
        which = np.where(groups.attractor >= 0, groups.attractor, g + groups.group).astype(np.int64)
        absorption_t = None if groups.absorption is None else sp.csr_matrix(groups.absorption.T)
        tables = _group_tables[groups] = _GroupTables(names[which], absorption_t)
    return tables


def _region_labels(groups: Groups, cells: NDArray[np.int64]) -> tuple[str, ...]:
    return tuple(_tables_of(groups).labels[cells].tolist())


def check_interval(chain: Chain, log: CompassLog) -> None:
    """LogError unless the log's interval equals the chain's time step."""
    if not math.isclose(log.interval_s, chain.dt, rel_tol=1e-9, abs_tol=1e-6):
        raise LogError(
            f"log {log.log_id!r} has readings every {log.interval_s:g} s but the model was built "
            f"for a {chain.dt:g} s step; build a model with dt = {log.interval_s:g} s"
        )


def localize(
    model: CompassHMM | Chain,
    log: CompassLog,
    *,
    emission: Emission | None = None,
    start: StartMode | str | ArrayLike = "deterministic",
    radius_km: float | None = None,
    ring: int | None = None,
    end: EndMode | str = "soft",
    end_sigma_km: float | None = None,
    end_radius_km: float | None = None,
    groups: Groups | None = None,
    start_record: int | None = None,
    level: float = 0.9,
    max_offset_km: float | None = None,
    threads: int | None = None,
    method: Method | str = "auto",
) -> Track:
    """Localize a drifter from its compass log: Viterbi track plus posterior summaries.

    Args:
        model: chain (wrapped with ``emission``) or a prepared :class:`CompassHMM`.
        log: the compass log; ``log.interval_s`` must equal ``chain.dt``.
        start: ``"deterministic"``, ``"neighbourhood"`` (``radius_km`` or ``ring``),
            ``"uniform"`` or an ``(N,)`` vector of initial probabilities.
        end: with an end fix in the log, ``"soft"`` (Gaussian, ``end_sigma_km``), ``"hard"``
            (only cells within ``end_radius_km``) or ``"ignore"``.
        groups: analysis of the chain, for region labels and attractor probabilities.
        start_record: record of the first interval; default the record nearest to
            ``log.start_time`` (time-varying chains) or 0.
        level: credible-region probability.
        max_offset_km: farthest a fix may lie from water (default 3 cell sizes).
        threads: parallel parts for the kernels (default: automatic, see :func:`viterbi`).
        method: ``"fused"`` (Viterbi and the forward pass in one single-thread sweep, the
            backward pass with the summaries in another, all forward vectors kept),
            ``"checkpointed"`` (:func:`viterbi` then :func:`forward_backward`, bounded memory,
            parallel for large chains) or ``"auto"`` (see :func:`forward_backward`). Same
            track either way.

    Raises:
        LogError: interval mismatch, fix on land or outside the grid, bad options.
        ImpossibleLogError: the log has zero probability under the model.
    """
    hmm = _as_hmm(model, emission)
    chain = hmm.chain
    grid = chain.grid
    check_interval(chain, log)
    if isinstance(start, str):
        pi = start_distribution(
            grid, log.start.lon, log.start.lat, start, radius_km=radius_km, ring=ring, max_offset_km=max_offset_km
        )
    else:
        pi = _check_start(start, grid.n)
    end_log = None
    if log.end is not None and end != "ignore":
        end_log = end_log_weights(
            grid,
            log.end.lon,
            log.end.lat,
            end,
            sigma_km=end_sigma_km,
            radius_km=end_radius_km,
            max_offset_km=max_offset_km,
        )
    elif end not in ("soft", "hard", "ignore"):
        raise ValueError(f"unknown end mode {end!r}; choose soft, hard or ignore")
    rec = record_for_time(chain, log.start_time) if start_record is None else int(start_record)
    obs = log.observations
    level = _check_level(level)
    used, blk = _plan(hmm, obs.size, rec)
    parts = _threads(threads, _entries_per_step(hmm, used))
    if _use_fused(method, parts, grid.n, int(obs.size)):
        fused, post = _fused(
            hmm,
            obs,
            _check_start(pi, grid.n),  # normalised once more, as viterbi() does: the same bits
            _check_end(end_log, grid.n),
            used,
            blk,
            do_viterbi=True,
            path=None,
            level=level,
            marginals=False,
        )
        assert fused is not None
        vit = fused
    else:
        vit = viterbi(hmm, obs, pi, end_log=end_log, start_record=rec, threads=threads)
        post = forward_backward(
            hmm,
            obs,
            pi,
            end_log=end_log,
            start_record=rec,
            path=vit.path,
            level=level,
            threads=threads,
            method="checkpointed",
        )
    assert post.path_prob is not None
    regions = final_region = absorption = labels = None
    if groups is not None:
        if groups.attractor.size != grid.n:
            raise ValueError(f"groups cover {groups.attractor.size} cells, the chain {grid.n}")
        regions = _region_labels(groups, vit.path)
        final_region = regions[-1]
        labels = tuple(f"B_{i + 1}" for i in range(groups.n_attractors))
        if groups.absorption is not None:
            absorption = _tables_of(groups).absorption_t @ post.final  # = final @ absorption
    return Track(
        log_id=log.log_id,
        times=log.times.astype("datetime64[s]"),
        cells=vit.path,
        lon=grid.lon[vit.path].astype(np.float64),
        lat=grid.lat[vit.path].astype(np.float64),
        posterior=post.path_prob,
        credible_area_km2=post.credible_area_km2,
        credible_cells=post.credible_cells,
        credible_level=level,
        log_probability=vit.log_probability,
        log_likelihood=post.log_likelihood,
        regions=regions,
        final_region=final_region,
        absorption=absorption,
        attractor_labels=labels,
    )
