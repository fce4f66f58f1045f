"""The HMM with forecast-error members (:mod:`driftloc.members`) as evaluation methods.

:func:`member_methods` makes four methods that share one set of members and one posterior per
log: the Viterbi path of the most probable member (``<prefix>``, and with the soft end fix
``<prefix>_end``), and the posterior mean of the mixture with its 90 % credible regions
(``<prefix>_mean``, ``<prefix>_end_mean``). The members are perturbed chains of the model's own
field (:func:`driftloc.members.perturbed_members_of_chain`), built once per evaluation; the
member is persistent (``switch=None``: the mixture) or switches with probability ``switch`` per
step (the block chain). As the single-chain methods do, the posterior methods condition on
staying in the domain (no outside state) and the Viterbi paths decode with the outside state.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from driftloc.evaluation.methods.base import Estimate, Estimator, LastLog, Method, MethodContext, log_fixes
from driftloc.evaluation.methods.posterior import COVERAGE_LEVEL
from driftloc.evaluation.methods.viterbi import viterbi_track
from driftloc.hmm import CompassHMM
from driftloc.log import CompassLog
from driftloc.members import Members, Perturbation, perturbed_members_of_chain
from driftloc.members.mixture import MemberPosterior, member_input, mixture_posterior
from driftloc.members.switching import switching_posterior


@dataclass(frozen=True)
class MemberSpec:
    """The members of an evaluation: ``k`` chains (the model's and ``k - 1`` perturbed,
    :class:`~driftloc.members.Perturbation` ``amplitude`` m/s at ``length_km``), seed ``seed``;
    ``switch`` the probability per step of drawing the member afresh (``None``: persistent)."""

    k: int
    amplitude: float
    length_km: float
    seed: int = 0
    switch: float | None = None

    def describe(self) -> str:
        kind = "persistent member" if self.switch is None else f"member switching with p = {self.switch:g} per step"
        return (
            f"1 + {self.k - 1} members (perturbed {self.amplitude:g} m/s at {self.length_km:g} km), "
            f"mixture over a {kind}"
        )


class _Shared:
    """The members (one set per evaluation context) and the last log's posteriors."""

    def __init__(self, spec: MemberSpec) -> None:
        self.spec = spec
        self._members: weakref.WeakKeyDictionary[MethodContext, tuple[Members, list[CompassHMM]]] = (
            weakref.WeakKeyDictionary()
        )
        self.memo = {False: LastLog(), True: LastLog()}  # without / with the end fix

    def members(self, ctx: MethodContext) -> tuple[Members, list[CompassHMM]]:
        hit = self._members.get(ctx)
        if hit is None:
            s = self.spec
            m = perturbed_members_of_chain(
                ctx.chain, s.k, Perturbation(s.amplitude, s.length_km), seed=s.seed, substep_s=ctx.config.substep_s
            )
            hmms = [ctx.hmm] + [CompassHMM(c, ctx.emission) for c in m.chains[1:]]
            hit = self._members[ctx] = (m, hmms)
        return hit

    def posterior(self, ctx: MethodContext, log: CompassLog, use_end: bool) -> MemberPosterior:
        got: MemberPosterior | None = self.memo[use_end].get(log, self.spec)
        if got is not None:
            return got
        m, hmms = self.members(ctx)
        pi, end = log_fixes(ctx, log, "deterministic", use_end)
        inputs = [member_input(h, log, pi, end, outside=False) for h in hmms]
        rec = ctx.config.start_record
        if self.spec.switch is None:
            got = mixture_posterior(inputs, m.prior, m.n, start_record=rec, level=COVERAGE_LEVEL)
        else:
            got = switching_posterior(inputs, m.prior, m.n, self.spec.switch, start_record=rec, level=COVERAGE_LEVEL)
        self.memo[use_end].put(log, self.spec, got)
        return got


def _point_estimator(shared: _Shared, ctx: MethodContext, use_end: bool) -> Estimator:
    grid = ctx.chain.grid

    def estimate(log: CompassLog, rng: np.random.Generator) -> Estimate:
        post = shared.posterior(ctx, log, use_end)
        x, y = post.mean_xy(grid)
        lon, lat = grid.projection.inverse(x, y)
        return Estimate(
            lon=np.asarray(lon, dtype=np.float64),
            lat=np.asarray(lat, dtype=np.float64),
            x=x,
            y=y,
            credible=post.credible_regions(COVERAGE_LEVEL),
        )

    return estimate


def _viterbi_estimator(shared: _Shared, ctx: MethodContext, use_end: bool) -> Estimator:
    def estimate(log: CompassLog, rng: np.random.Generator) -> Estimate:
        post = shared.posterior(ctx, log, use_end)
        _, hmms = shared.members(ctx)
        pi, end = log_fixes(ctx, log, "deterministic", use_end)
        return viterbi_track(hmms[post.best], log, pi, end, ctx.config.start_record)

    return estimate


def member_methods(spec: MemberSpec, prefix: str = "hmm_members") -> tuple[Method, ...]:
    """The four member methods of ``spec`` named ``prefix``, ``prefix_end``, ``prefix_mean`` and
    ``prefix_end_mean`` (plugins of :func:`driftloc.evaluation.run_evaluation`)."""
    if spec.k < 1:
        raise ValueError(f"members need k >= 1, got {spec.k}")
    shared = _Shared(spec)
    about = spec.describe()
    return (
        Method(
            name=prefix,
            label="HMM members",
            prepare=lambda ctx: _viterbi_estimator(shared, ctx, False),
            colour="#d62728",
            uses="start fix, readings",
            how=f"Viterbi path of the most probable member; {about}",
        ),
        Method(
            name=f"{prefix}_end",
            label="HMM members + end fix",
            prepare=lambda ctx: _viterbi_estimator(shared, ctx, True),
            uses_end_fix=True,
            colour="#ff9896",
            uses="both fixes, readings",
            how=f"as {prefix}, with the soft end fix (σ = {{end_sigma}})",
        ),
        Method(
            name=f"{prefix}_mean",
            label="HMM members posterior mean",
            prepare=lambda ctx: _point_estimator(shared, ctx, False),
            colour="#e377c2",
            uses="start fix, readings",
            how=f"mean of the mixture's marginals, 90 % regions of the mixture; {about}",
        ),
        Method(
            name=f"{prefix}_end_mean",
            label="HMM members + end fix, posterior mean",
            prepare=lambda ctx: _point_estimator(shared, ctx, True),
            uses_end_fix=True,
            colour="#f7b6d2",
            uses="both fixes, readings",
            how=f"as {prefix}_mean, with the soft end fix (σ = {{end_sigma}})",
        ),
    )
