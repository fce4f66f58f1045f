"""The paper's classification of a cell-mapping chain: attractors, domains of attraction, boundary regions.

Method, all in O(N + E) except the absorption solve:

1. Strongly connected components (SCCs) of the graph of ``P`` (``scipy.sparse.csgraph``).
2. The condensation DAG (one node per SCC); closed SCCs (no edge leaving them) are the persistent
   groups, i.e. attractors ``B_1..B_g`` (numbered by decreasing size). Every other cell is
   transient.
3. Domiciles: a bitset per SCC, OR-ed from its successors in reverse topological order of the DAG
   (a numba loop), never a dense transitive closure. Transient cells with one domicile form the
   domain of attraction ``B(j)``; with several, the boundary region ``B(i,j,...)``.
4. Absorption probabilities and expected time to absorption, solved SCC by SCC in reverse
   topological order with the domicile sets as sparsity pattern (see ``driftloc.analysis.absorption``).

Open edges (``exit``, :meth:`driftloc.cellmap.Chain.exit_probability`): the water that leaves
the domain goes to one absorbing "outside" state. The analysis runs on the chain plus that
state, which is then taken out of the attractors again: a class that leaks is transient, a cell
that can leave has "out" among its domiciles (``B(out)``: it can only leave; ``B(1,out)``: it
ends in B_1 or leaves), ``absorption`` rows sum to the probability of staying,
:attr:`Groups.exit_probability` is the probability of ever leaving and :attr:`Groups.exit_time`
the expected steps until leaving, given that the drifter leaves (the expected absorption time
of the chain conditioned on leaving: ``P_ij a_j / a_i``, Doob's h-transform).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from driftloc.analysis.absorption import absorption_probabilities
from driftloc.cells import CellGrid

if TYPE_CHECKING:  # xarray only for groups_dataset: loading a model and the HMM go without it
    import xarray as xr

KIND_EXCLUDED, KIND_ATTRACTOR, KIND_DOMAIN, KIND_BOUNDARY = 0, 1, 2, 3
#: exit probabilities at or below this are rounding, not leaving (no exit time is given)
EXIT_RESOLUTION = 1e-12
KIND_NAMES = {KIND_EXCLUDED: "excluded", KIND_ATTRACTOR: "attractor", KIND_DOMAIN: "domain", KIND_BOUNDARY: "boundary"}


@dataclass(frozen=True)
class TransientGroup:
    """Transient cells sharing one domicile set. ``domiciles`` are 0-based attractor indices."""

    domiciles: tuple[int, ...]
    cells: int
    #: the cells can also leave the domain ("out" is one of their domiciles)
    leaves: bool = False

    @property
    def label(self) -> str:
        return "B(" + ",".join([str(d + 1) for d in self.domiciles] + (["out"] if self.leaves else [])) + ")"

    @property
    def n_domiciles(self) -> int:
        """Attractors it can end in, counting the outside."""
        return len(self.domiciles) + int(self.leaves)

    @property
    def kind(self) -> str:
        return "domain" if self.n_domiciles == 1 else "boundary"


@dataclass(frozen=True, eq=False)
class Groups:
    """Result of :func:`analyze` for a chain with N cells and g attractors.

    Attributes:
        attractor: ``(N,)`` int32, attractor index of persistent cells, -1 for transient cells.
        group: ``(N,)`` int32, index into ``transient_groups`` for transient cells, -1 otherwise.
        attractor_sizes: ``(g,)`` int64 cells per attractor.
        transient_groups: the domain and boundary groups, sorted by domicile set.
        domiciles: ``(N, words)`` uint64 bitsets (bit a of word a//64 = attractor a reachable).
        absorption: ``(N, g)`` CSR float64 probability of ending in each attractor (rows sum
            to 1; one-hot for persistent cells; pattern = domiciles). ``None`` if not computed.
        time_to_absorption: ``(N,)`` float64 expected steps before reaching an attractor
            (0 for persistent cells) or leaving the domain. ``None`` if not computed.
        n_scc: number of strongly connected components.
        exit_probability: ``(N,)`` float64 probability of ever leaving the domain (open edges;
            ``absorption`` rows sum to one minus it); ``None`` for a closed chain.
        exit_time: ``(N,)`` float64 expected steps until leaving, given that the drifter
            leaves; NaN where it cannot leave; ``None`` for a closed chain.
    """

    attractor: NDArray[np.int32]
    group: NDArray[np.int32]
    attractor_sizes: NDArray[np.int64]
    transient_groups: tuple[TransientGroup, ...]
    domiciles: NDArray[np.uint64]
    absorption: sp.csr_matrix | None
    time_to_absorption: NDArray[np.float64] | None
    n_scc: int
    exit_probability: NDArray[np.float64] | None = None
    exit_time: NDArray[np.float64] | None = None

    @property
    def n_attractors(self) -> int:
        return int(self.attractor_sizes.size)

    @cached_property
    def kind(self) -> NDArray[np.int8]:
        """``(N,)`` int8: 1 attractor, 2 domain of attraction, 3 boundary region."""
        k = np.full(self.attractor.size, KIND_ATTRACTOR, dtype=np.int8)
        multi = np.array([g.n_domiciles > 1 for g in self.transient_groups], dtype=bool)
        t = self.group >= 0
        k[t] = np.where(multi[self.group[t]], KIND_BOUNDARY, KIND_DOMAIN) if multi.size else KIND_DOMAIN
        return k

    def label_of(self, cell: int) -> str:
        """Region label of a cell: ``B_i`` (attractor), ``B(j)`` (domain) or ``B(i,j)`` (boundary)."""
        a = int(self.attractor[cell])
        if a >= 0:
            return f"B_{a + 1}"
        return self.transient_groups[int(self.group[cell])].label

    def kind_of(self, cell: int) -> str:
        return KIND_NAMES[int(self.kind[cell])]

    def summary(self) -> dict[str, object]:
        """JSON-ready summary: ``attractors`` (each with ``cells``) and ``transient_groups`` (each
        with ``domiciles`` as 1-based attractor numbers and ``cells``)."""
        return {
            "n_cells": int(self.attractor.size),
            "n_scc": self.n_scc,
            "attractors": [
                {"index": i + 1, "label": f"B_{i + 1}", "cells": int(s)} for i, s in enumerate(self.attractor_sizes)
            ],
            "transient_groups": [
                {
                    "label": g.label,
                    "kind": g.kind,
                    "domiciles": [d + 1 for d in g.domiciles],
                    "cells": g.cells,
                    "leaves": g.leaves,
                }
                for g in self.transient_groups
            ],
            "transient_cells": int((self.attractor < 0).sum()),
            **({"leaving": self.leaving_summary()} if self.exit_probability is not None else {}),
        }

    def leaving_summary(self) -> dict[str, float | int | None]:
        """Open edges: how many cells can leave the domain, how many leave almost surely
        (probability >= 0.99), the mean probability of leaving over all cells and the median
        expected steps until leaving of the cells that leave more likely than not (``None`` when
        no cell does: JSON has no NaN, and PostgreSQL's JSONB refuses it)."""
        a = self.exit_probability if self.exit_probability is not None else np.zeros(self.attractor.size)
        t = self.exit_time if self.exit_time is not None else np.full(a.size, np.nan)
        likely = a > 0.5
        return {
            "cells_that_can_leave": int((a > 0).sum()),
            "cells_that_leave_surely": int((a >= 0.99).sum()),
            "mean_exit_probability": float(a.mean()) if a.size else 0.0,
            "median_exit_steps": float(np.median(t[likely])) if likely.any() else None,
        }


@numba.njit(cache=True)
def _topological_order(n: int, indptr: NDArray[np.int64], indices: NDArray[np.int64]) -> NDArray[np.int64]:
    """Kahn's algorithm on a DAG in CSR form; sources first."""
    indeg = np.zeros(n, dtype=np.int64)
    for e in range(indices.size):
        indeg[indices[e]] += 1
    order = np.empty(n, dtype=np.int64)
    head = 0
    tail = 0
    for i in range(n):
        if indeg[i] == 0:
            order[tail] = i
            tail += 1
    while head < tail:
        s = order[head]
        head += 1
        for e in range(indptr[s], indptr[s + 1]):
            t = indices[e]
            indeg[t] -= 1
            if indeg[t] == 0:
                order[tail] = t
                tail += 1
    return order[:tail]


@numba.njit(cache=True)
def _propagate_bits(
    order: NDArray[np.int64],
    indptr: NDArray[np.int64],
    indices: NDArray[np.int64],
    own_bit: NDArray[np.int64],
    words: int,
) -> NDArray[np.uint64]:
    """Domicile bitsets per DAG node, OR-ed from successors in reverse topological order."""
    n = order.size
    bits = np.zeros((n, words), dtype=np.uint64)
    for p in range(n - 1, -1, -1):
        s = order[p]
        b = own_bit[s]
        if b >= 0:
            bits[s, b // 64] |= np.uint64(1) << np.uint64(b % 64)
        for e in range(indptr[s], indptr[s + 1]):
            t = indices[e]
            for w in range(words):
                bits[s, w] |= bits[t, w]
    return bits


@numba.njit(cache=True)
def _dag_edges(
    n_scc: int, indptr: NDArray[np.int32], indices: NDArray[np.int32], labels: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """CSR (indptr, indices) of the condensation DAG: one entry per cross-SCC edge of P
    (duplicates kept; every consumer below tolerates them)."""
    n = indptr.size - 1
    count = np.zeros(n_scc + 1, dtype=np.int64)
    for i in range(n):
        a = labels[i]
        for e in range(indptr[i], indptr[i + 1]):
            if labels[indices[e]] != a:
                count[a + 1] += 1
    for s in range(n_scc):
        count[s + 1] += count[s]
    out = np.empty(count[n_scc], dtype=np.int64)
    fill = count[:-1].copy()
    for i in range(n):
        a = labels[i]
        for e in range(indptr[i], indptr[i + 1]):
            b = labels[indices[e]]
            if b != a:
                out[fill[a]] = b
                fill[a] += 1
    return count, out


def condensation(P: sp.csr_matrix) -> tuple[int, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """SCC labels of P's graph and the condensation DAG as CSR ``(indptr, indices)`` (no self
    loops; an SCC with no out-edge is closed)."""
    n_scc, labels = connected_components(P, directed=True, connection="strong")
    labels = labels.astype(np.int64)
    dag_ptr, dag_idx = _dag_edges(int(n_scc), P.indptr.astype(np.int32), P.indices.astype(np.int32), labels)
    return int(n_scc), labels, dag_ptr, dag_idx


def analyze(P: sp.csr_matrix, absorption: bool = True, exit: NDArray[np.float64] | None = None) -> Groups:
    """Classify the cells of a Markov chain with ``(N, N)`` CSR transition matrix ``P``.

    Args:
        P: row-stochastic sparse matrix (only its nonzero pattern matters for the classes), or
            substochastic with ``exit``.
        absorption: also compute absorption probabilities and expected time to absorption (and,
            with ``exit``, the expected time until leaving).
        exit: ``(N,)`` probability of leaving the domain in one step (open edges: the row
            deficit of ``P``); the leaving water is absorbed "outside" (see the module docs).
    """
    P = P if sp.isspmatrix_csr(P) or isinstance(P, sp.csr_array) else sp.csr_matrix(P)
    if exit is not None:
        e = np.asarray(exit, dtype=np.float64)
        if e.shape != (P.shape[0],) or not np.all((e >= 0) & (e <= 1)):
            raise ValueError(f"exit must be ({P.shape[0]},) probabilities, got shape {e.shape}")
        if e.any():
            return _open_analysis(P, e, absorption)
        closed = analyze(P, absorption)  # open edges the water never reaches: nothing leaves
        return replace(
            closed,
            exit_probability=np.zeros(P.shape[0]) if absorption else None,
            exit_time=np.full(P.shape[0], np.nan) if absorption else None,
        )
    n = P.shape[0]
    n_scc, labels, dag_ptr, dag_idx = condensation(P)
    closed = np.diff(dag_ptr) == 0
    closed_ids = np.flatnonzero(closed)
    sizes = np.bincount(labels, minlength=n_scc)
    # number attractors by decreasing size, ties by first cell
    first_cell = np.full(n_scc, n, dtype=np.int64)
    np.minimum.at(first_cell, labels, np.arange(n, dtype=np.int64))
    ordr = np.lexsort((first_cell[closed_ids], -sizes[closed_ids]))
    closed_ids = closed_ids[ordr]
    g = closed_ids.size
    own_bit = np.full(n_scc, -1, dtype=np.int64)
    own_bit[closed_ids] = np.arange(g, dtype=np.int64)
    words = max(1, (g + 63) // 64)
    order = _topological_order(n_scc, dag_ptr, dag_idx)
    if order.size != n_scc:
        raise RuntimeError("condensation graph has a cycle; SCC labelling is inconsistent")
    bits_scc = _propagate_bits(order, dag_ptr, dag_idx, own_bit, words)
    attractor = own_bit[labels].astype(np.int32)
    domiciles = bits_scc[labels]

    transient = attractor < 0
    group = np.full(n, -1, dtype=np.int32)
    tgroups: list[TransientGroup] = []
    if transient.any():
        if words == 1:  # 1-D unique is far cheaper than the row-wise one
            u1, inv, counts = np.unique(domiciles[transient, 0], return_inverse=True, return_counts=True)
            uniq = u1[:, None]
        else:
            uniq, inv, counts = np.unique(domiciles[transient], axis=0, return_inverse=True, return_counts=True)
        doms = [tuple(_bits_to_list(row)) for row in uniq]
        # order: single-domicile groups first, then by domicile tuple
        key = sorted(range(len(doms)), key=lambda i: (len(doms[i]), doms[i]))
        remap = np.empty(len(doms), dtype=np.int32)
        remap[key] = np.arange(len(doms), dtype=np.int32)
        group[transient] = remap[inv.ravel()]
        tgroups = [TransientGroup(domiciles=doms[i], cells=int(counts[i])) for i in key]

    absorb = tta = None
    if absorption:
        absorb, tta = absorption_probabilities(P, attractor, domiciles, g, labels, order)
    return Groups(
        attractor=attractor,
        group=group,
        attractor_sizes=sizes[closed_ids].astype(np.int64),
        transient_groups=tuple(tgroups),
        domiciles=domiciles,
        absorption=absorb,
        time_to_absorption=tta,
        n_scc=int(n_scc),
    )


def with_outside_state(P: sp.csr_matrix, exit: NDArray[np.float64]) -> sp.csr_matrix:
    """``(N + 1, N + 1)`` CSR: ``P`` plus an absorbing last state receiving ``exit`` ``(N,)``."""
    n = P.shape[0]
    leak = np.flatnonzero(exit > 0)
    extra = sp.csr_matrix(
        (np.append(exit[leak], 1.0), (np.append(leak, n), np.full(leak.size + 1, n))), shape=(n + 1, n + 1)
    )
    A = sp.csr_matrix(sp.block_diag([P, sp.csr_matrix((1, 1))], format="csr") + extra)
    A.sort_indices()
    return A


def _drop_bit(bits: NDArray[np.uint64], bit: int, words: int) -> tuple[NDArray[np.uint64], NDArray[np.bool_]]:
    """Bitsets ``(N, W)`` without bit ``bit`` (the bits above it move down one) in ``words``
    words, and whether each row had it."""
    w, b = divmod(bit, 64)
    had = ((bits[:, w] >> np.uint64(b)) & np.uint64(1)).astype(bool)
    out = bits.copy()
    word = bits[:, w]
    low = word & np.uint64((1 << b) - 1)
    high = (word >> np.uint64(b + 1)) << np.uint64(b) if b < 63 else np.zeros_like(word)
    out[:, w] = low | high
    for k in range(w + 1, bits.shape[1]):
        out[:, k - 1] |= (bits[:, k] & np.uint64(1)) << np.uint64(63)
        out[:, k] = bits[:, k] >> np.uint64(1)
    return np.ascontiguousarray(out[:, :words]), had


def _open_analysis(P: sp.csr_matrix, exit: NDArray[np.float64], absorption: bool) -> Groups:
    """:func:`analyze` of a chain that leaks ``exit`` through open edges: analysed with an
    absorbing outside state, which is then taken out of the attractors (module docs)."""
    n = P.shape[0]
    full = analyze(with_outside_state(P, exit), absorption)
    out = int(full.attractor[n])
    g = full.n_attractors - 1
    attractor = full.attractor[:n].copy()
    attractor[attractor > out] -= 1
    domiciles, _ = _drop_bit(full.domiciles[:n], out, max(1, (g + 63) // 64))

    def renumber(doms: tuple[int, ...]) -> tuple[int, ...]:
        return tuple(d - (d > out) for d in doms if d != out)

    tgroups = tuple(
        TransientGroup(domiciles=renumber(t.domiciles), cells=t.cells, leaves=out in t.domiciles)
        for t in full.transient_groups
    )
    absorb = tta = exit_p = exit_t = None
    if absorption and full.absorption is not None:
        X = full.absorption[:n]
        keep = np.flatnonzero(np.arange(g + 1) != out)
        exit_p = np.asarray(X[:, [out]].toarray()).ravel()
        absorb = sp.csr_matrix(X[:, keep])
        tta = np.asarray(full.time_to_absorption)[:n].copy()
        exit_t = _exit_time(P, exit, exit_p)
    return Groups(
        attractor=attractor.astype(np.int32),
        group=full.group[:n].copy(),
        attractor_sizes=np.delete(full.attractor_sizes, out),
        transient_groups=tgroups,
        domiciles=domiciles,
        absorption=absorb,
        time_to_absorption=tta,
        n_scc=full.n_scc - 1,
        exit_probability=exit_p,
        exit_time=exit_t,
    )


def _exit_time(P: sp.csr_matrix, exit: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(N,)`` expected steps until leaving given that the drifter leaves: the expected
    absorption time of the chain conditioned on leaving (``P_ij a_j / a_i``, ``exit_i / a_i``
    to outside, on the cells with ``a > 0``), NaN where ``a = 0``."""
    n = P.shape[0]
    live = np.flatnonzero(a > EXIT_RESOLUTION)
    out = np.full(n, np.nan)
    if live.size == 0:
        return out
    sub = sp.csr_matrix(P[live][:, live])
    coo = sub.tocoo()
    al = a[live]
    h = sp.csr_matrix((coo.data * al[coo.col] / al[coo.row], (coo.row, coo.col)), shape=sub.shape)
    e = exit[live] / al
    # rows of the conditioned chain sum to 1 up to the solver's rounding: renormalise exactly
    # (a row with nothing left is a rounding artefact of a; it gets no time)
    total = np.asarray(h.sum(axis=1)).ravel() + e
    lost = total <= 0
    e = np.where(lost, 1.0, e)
    scale = 1.0 / np.where(lost, 1.0, total)
    h = sp.csr_matrix(sp.diags(scale) @ h)
    cond = analyze(with_outside_state(h, np.minimum(e * scale, 1.0)), absorption=True)
    assert cond.time_to_absorption is not None
    out[live] = np.where(lost, np.nan, cond.time_to_absorption[: live.size])
    return out


def _bits_to_list(row: NDArray[np.uint64]) -> list[int]:
    out = []
    for w, word in enumerate(row):
        word = int(word)
        while word:
            low = word & -word
            out.append(w * 64 + low.bit_length() - 1)
            word ^= low
    return out


def _scatter_words(grid: CellGrid, words: NDArray[np.uint64]) -> NDArray[np.uint64]:
    out = np.zeros((words.shape[1], grid.shape[0] * grid.shape[1]), dtype=np.uint64)
    out[:, grid.index] = words.T
    return out.reshape(words.shape[1], *grid.shape)


def groups_dataset(grid: CellGrid, groups: Groups, max_dense: int = 50_000_000) -> xr.Dataset:
    """The analysis on the ``(eta, xi)`` grid as an xarray Dataset.

    Variables: ``kind`` (0 excluded, 1 attractor, 2 domain, 3 boundary), ``attractor`` (index or
    -1), ``group`` (transient group index or -1), ``domiciles`` (bitmask words), ``absorption``
    (attractor, eta, xi; only when g x N <= ``max_dense``), ``likely_attractor`` and its
    probability, and ``time_to_absorption`` (steps).
    """
    import xarray as xr

    dims = ("eta", "xi")
    data = {
        "kind": (
            dims,
            grid.to_grid(groups.kind, fill=KIND_EXCLUDED).astype(np.int8),
            {"flag_values": [0, 1, 2, 3], "flag_meanings": "excluded attractor domain boundary"},
        ),
        "attractor": (dims, grid.to_grid(groups.attractor, fill=-1).astype(np.int32)),
        "group": (dims, grid.to_grid(groups.group, fill=-1).astype(np.int32)),
        "domiciles": (("word", *dims), _scatter_words(grid, groups.domiciles)),
    }
    if groups.absorption is not None:
        if groups.n_attractors * grid.n <= max_dense:
            dense = groups.absorption.toarray()
            data["absorption"] = (
                ("attractor_index", *dims),
                np.stack([grid.to_grid(dense[:, a]) for a in range(groups.n_attractors)])
                if groups.n_attractors
                else np.zeros((0, *grid.shape)),
            )
        best = groups.absorption.argmax(axis=1).A.ravel() if groups.n_attractors else np.zeros(grid.n, dtype=np.int64)
        data["likely_attractor"] = (dims, grid.to_grid(best, fill=-1).astype(np.int32))
        data["likely_attractor_probability"] = (
            dims,
            grid.to_grid(groups.absorption.max(axis=1).toarray().ravel() if groups.n_attractors else np.zeros(grid.n)),
        )
        data["time_to_absorption"] = (dims, grid.to_grid(groups.time_to_absorption), {"units": "steps"})
    if groups.exit_probability is not None:
        data["exit_probability"] = (dims, grid.to_grid(groups.exit_probability), {"units": "1"})
    if groups.exit_time is not None:
        data["exit_time"] = (dims, grid.to_grid(groups.exit_time), {"units": "steps"})
    return xr.Dataset(
        data,
        attrs={
            "n_attractors": groups.n_attractors,
            "transient_groups": ";".join(g.label for g in groups.transient_groups),
        },
    )
