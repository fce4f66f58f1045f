"""Localization exact over a slowly switching member: an HMM on (cell, member) pairs.

Before every step the member switches with probability ``s`` to a member drawn from the prior
``rho`` (itself included), then the drifter moves by that member's chain:

    P[(i, k) -> (j, l)] = M[k, l] P_l[i, j],   M = (1 - s) I + s 1 rho^T

so a forecast error persists for about ``1 / s`` steps and then is drawn afresh (``s = 0`` is
the persistent mixture of :mod:`~driftloc.members.mixture`). The block chain has ``N K`` states
but is never formed: since ``M`` is a rank-one update of the identity, a step is the mixing
``alpha M = (1 - s) alpha + s (alpha 1) rho^T`` followed by one sparse product per member, so a
step costs K member steps (not ``K^2``).

The states are the water cells plus one outside state shared by the members (index N): each
member's ghost cells (:mod:`driftloc.outside`) are absorbing with the same emission, so they
lump into one state exactly. The sweeps are scaled forward-backward in numpy / scipy
(``(T + 1) (N + 1) K`` float64 forward vectors are kept).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from driftloc.hmm.inputs import check_level, impossible, unreachable_end
from driftloc.hmm.packing import cells_of, symbols_of
from driftloc.members.mixture import MemberInput, MemberPosterior


class _Steps:
    """One member's transitions over the common states (water cells + outside) per record,
    with the true symbol of every entry: ``W_t = P * Qt[o_t, sym]`` is formed per step."""

    def __init__(self, mi: MemberInput, n: int) -> None:
        self.mi = mi
        self.n = n
        s = mi.pi.size
        if mi.cell_of is None:
            common = np.arange(s, dtype=np.int64)
            keep_row = np.ones(s, dtype=bool)
        else:
            common = np.where(mi.cell_of >= 0, mi.cell_of, n).astype(np.int64)
            ghosts = np.flatnonzero(mi.cell_of < 0)
            keep_row = mi.cell_of >= 0
            if ghosts.size:
                keep_row[ghosts[0]] = True  # one ghost's row stands for the outside state
        self.common = common
        self.keep_row = keep_row
        self._cache: dict[int, tuple[NDArray[np.int64], NDArray[np.int32], NDArray[np.float64], NDArray[np.intp]]] = {}
        self._mats: dict[tuple[int, int], sp.csr_matrix] = {}
        self._mats_t: dict[tuple[int, int], sp.csr_matrix] = {}

    def entries(
        self, record: int
    ) -> tuple[NDArray[np.int64], NDArray[np.int32], NDArray[np.float64], NDArray[np.intp]]:
        """CSR ``(indptr, indices, p, sym)`` over the ``n + 1`` common states of ``record``."""
        hit = self._cache.get(record)
        if hit is not None:
            return hit
        lk = self.mi.hmm.links(record, "src")
        src = np.repeat(np.arange(lk.ptr.size - 1, dtype=np.int64), np.diff(lk.ptr))
        dst = cells_of(lk.code)
        keep = self.keep_row[src]
        rows = self.common[src[keep]]
        cols = self.common[dst[keep]]
        order = np.lexsort((cols, rows))
        rows, cols = rows[order], cols[order]
        p = lk.p[keep][order]
        sym = symbols_of(lk.code)[keep][order].astype(np.intp)
        indptr = np.zeros(self.n + 2, dtype=np.int64)
        np.add.at(indptr, rows + 1, 1)
        out = (np.cumsum(indptr), cols.astype(np.int32), p, sym)
        self._cache[record] = out
        return out

    def matrix(self, record: int, reading: int) -> sp.csr_matrix:
        """``W`` of one step: ``(n + 1, n + 1)`` CSR ``P_ij Q[sym_ij, o]`` (kept per record and
        reading: a log has few distinct pairs)."""
        key = (record, reading)
        hit = self._mats.get(key)
        if hit is None:
            indptr, indices, p, sym = self.entries(record)
            data = p * self.mi.hmm.Qt[reading][sym]
            hit = self._mats[key] = sp.csr_matrix((data, indices, indptr), shape=(self.n + 1, self.n + 1))
            self._mats_t[key] = sp.csr_matrix(hit.T)
        return hit

    def matrix_t(self, record: int, reading: int) -> sp.csr_matrix:
        """The transpose of :meth:`matrix`, as CSR (the forward product)."""
        self.matrix(record, reading)
        return self._mats_t[(record, reading)]


def _common_vector(
    mi: MemberInput, values: NDArray[np.float64], n: int, fill: float, ghost_value: str
) -> NDArray[np.float64]:
    """A member's ``(S,)`` vector over the ``n + 1`` common states (outside: sum or max of the
    ghosts' values, ``fill`` when there are none)."""
    if mi.cell_of is None:
        return np.append(values, fill)
    out = np.full(n + 1, fill)
    inside = mi.cell_of >= 0
    out[mi.cell_of[inside]] = values[inside]
    g = values[~inside]
    if g.size:
        out[n] = g.sum() if ghost_value == "sum" else g.max()
    return out


def switching_posterior(
    inputs: Sequence[MemberInput],
    prior: ArrayLike,
    n: int,
    switch: float,
    *,
    start_record: int = 0,
    level: float = 0.9,
) -> MemberPosterior:
    """The posterior of the switching-member HMM (module docs): ``inputs`` one per member (the
    same readings, start and end fix), ``prior`` ``(K,)``, ``n`` water cells, ``switch`` the
    probability per step of drawing the member afresh.

    Raises:
        ImpossibleLogError: no (cell, member) path explains the log.
    """
    if not 0.0 <= switch <= 1.0:
        raise ValueError(f"switch must be a probability in [0, 1], got {switch}")
    level = check_level(level)
    rho = np.asarray(prior, dtype=np.float64)
    rho = rho / rho.sum()
    K = len(inputs)
    if rho.shape != (K,):
        raise ValueError(f"prior has shape {rho.shape}, for {K} members")
    obs = np.asarray(inputs[0].obs)
    T = int(obs.size)
    steps = [_Steps(mi, n) for mi in inputs]
    recs = [mi.hmm.step_records(T, start_record) for mi in inputs]
    pi = np.stack([_common_vector(mi, mi.pi, n, 0.0, "sum") for mi in inputs], axis=1)  # (n+1, K)
    pi = pi / pi.sum(axis=0, keepdims=True)
    end_w = None
    if inputs[0].end_log is not None:
        ends = np.stack([_common_vector(mi, np.asarray(mi.end_log), n, -np.inf, "max") for mi in inputs], axis=1)
        end_w = np.exp(ends)
    alpha = np.empty((T + 1, n + 1, K))
    alpha[0] = pi * rho[None, :]
    scales = np.empty(T)
    for t in range(T):
        a = alpha[t]
        mixed = (1.0 - switch) * a + switch * a.sum(axis=1, keepdims=True) * rho[None, :]
        new = alpha[t + 1]
        for k, st in enumerate(steps):
            new[:, k] = st.matrix_t(int(recs[k][t]), int(inputs[k].obs[t])) @ mixed[:, k]
        c = float(new.sum())
        if not c > 0:
            raise impossible(obs, t)
        new /= c
        scales[t] = c
    last = alpha[T] if end_w is None else alpha[T] * end_w
    c_end = float(last.sum())
    if not c_end > 0:
        raise unreachable_end(T)
    log_lik = float(np.sum(np.log(scales)) + np.log(c_end))
    beta = np.ones((n + 1, K)) if end_w is None else end_w.copy()
    beta /= c_end
    marg = np.empty((T + 1, n + 1))
    g = alpha[T] * beta
    marg[T] = g.sum(axis=1)
    final_members = g.sum(axis=0)
    for t in range(T - 1, -1, -1):
        tmp = np.empty((n + 1, K))
        for k, st in enumerate(steps):
            tmp[:, k] = st.matrix(int(recs[k][t]), int(inputs[k].obs[t])) @ beta[:, k]
        beta = ((1.0 - switch) * tmp + switch * (tmp @ rho)[:, None]) / scales[t]
        marg[t] = (alpha[t] * beta).sum(axis=1)
    marg /= marg.sum(axis=1, keepdims=True)
    weights = final_members / final_members.sum()
    with np.errstate(divide="ignore"):
        rel = np.log(weights) - np.log(rho)
    return MemberPosterior(
        log_likelihood=log_lik,
        member_log_likelihood=rel,
        weights=weights,
        marginals=marg[:, :n],
        outside=marg[:, n],
        level=level,
    )
