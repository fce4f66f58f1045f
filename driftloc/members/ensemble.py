"""Forecast-error members: K cell-mapping chains over the same cells, each from one plausible
current field (:class:`Members`).

The members come from, in this order of preference:

1. an ensemble forecast: one :class:`~driftloc.layer.Layer` per ensemble member
   (:func:`ensemble_members`);
2. the overlapping cycles of a forecast series, a lagged ensemble (:func:`lagged_layers`: every
   cycle that holds a time is a member there, the newest cycle elsewhere);
3. perturbed currents when only one forecast exists (:func:`perturbed_members`: the forecast
   itself plus K smooth divergence-free random perturbations, :mod:`driftloc.members.perturb`).

Every member chain is built by :func:`driftloc.cellmap.build_chain` with the same settings, on
the same water cells (a member whose field leaves a cell without a velocity is refused).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from driftloc.cellmap import Chain, build_chain
from driftloc.layer import Layer, cell_sizes_from_positions
from driftloc.members.perturb import Perturbation, perturbed_layer

SOURCES: tuple[str, ...] = ("ensemble", "lagged", "perturbed")


@dataclass(frozen=True, eq=False)
class Members:
    """K member chains over the same N water cells.

    Attributes:
        chains: the K chains (same grid, ``dt``, depth; member 0 is the control: the forecast
            itself for perturbed members, the newest cycle for a lagged ensemble).
        prior: ``(K,)`` float64 prior probability of each member (sums to 1).
        source: ``"ensemble"``, ``"lagged"`` or ``"perturbed"``.
        labels: a name per member (``"control"``, ``"p01"``, a cycle time ...).
        perturbation: the perturbation of perturbed members (``None`` otherwise).
        seed: the seed the perturbations were drawn with (``None`` otherwise).
    """

    chains: tuple[Chain, ...]
    prior: NDArray[np.float64]
    source: str
    labels: tuple[str, ...]
    perturbation: Perturbation | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if not self.chains:
            raise ValueError("members need at least one chain")
        if self.source not in SOURCES:
            raise ValueError(f"unknown member source {self.source!r}; choose one of {SOURCES}")
        first = self.chains[0]
        for k, c in enumerate(self.chains[1:], start=1):
            if c.grid.shape != first.grid.shape or not np.array_equal(c.grid.index, first.grid.index):
                raise ValueError(f"member {k} has other water cells ({c.n}) than member 0 ({first.n})")
            if c.dt != first.dt or c.depth != first.depth:
                raise ValueError(
                    f"member {k} has dt {c.dt:g} s at {c.depth:g} m, member 0 dt {first.dt:g} s at {first.depth:g} m"
                )
        p = np.asarray(self.prior, dtype=np.float64)
        if p.shape != (len(self.chains),) or not np.all(np.isfinite(p)) or np.any(p < 0) or not p.sum() > 0:
            raise ValueError(f"prior must be {len(self.chains)} non-negative weights, got {self.prior}")
        object.__setattr__(self, "prior", p / p.sum())
        if len(self.labels) != len(self.chains):
            raise ValueError(f"{len(self.labels)} labels for {len(self.chains)} members")

    @property
    def k(self) -> int:
        """Number of members K."""
        return len(self.chains)

    @property
    def n(self) -> int:
        """Number of water cells N."""
        return self.chains[0].n

    @property
    def control(self) -> Chain:
        return self.chains[0]

    def summary(self) -> dict[str, Any]:
        """What the members are, for model metadata and reports."""
        return {
            "k": self.k,
            "source": self.source,
            "labels": list(self.labels),
            "prior": [float(p) for p in self.prior],
            "perturbation": None if self.perturbation is None else self.perturbation.to_dict(),
            "seed": self.seed,
        }


def members_of(
    chains: Sequence[Chain],
    *,
    source: str = "ensemble",
    prior: ArrayLike | None = None,
    labels: Sequence[str] | None = None,
    perturbation: Perturbation | None = None,
    seed: int | None = None,
) -> Members:
    """:class:`Members` of ready chains (equal prior unless given)."""
    k = len(chains)
    return Members(
        chains=tuple(chains),
        prior=np.full(k, 1.0 / max(k, 1)) if prior is None else np.asarray(prior, dtype=np.float64),
        source=source,
        labels=tuple(labels) if labels is not None else tuple(f"m{i:02d}" for i in range(k)),
        perturbation=perturbation,
        seed=seed,
    )


def _build(layer: Layer, build: dict[str, Any], water: NDArray[np.bool_] | None) -> Chain:
    """One member chain of ``layer``; with ``water`` its cells must be those."""
    chain = build_chain(layer, **build)
    if water is not None and not np.array_equal(chain.grid.id_map >= 0, water):
        raise ValueError(f"{layer.source}: its water cells differ from the first member's")
    return chain


def ensemble_members(layers: Sequence[Layer], *, labels: Sequence[str] | None = None, **build: Any) -> Members:
    """Members from an ensemble forecast: one chain per layer (an ensemble member each, all on
    one grid), built with the same :func:`~driftloc.cellmap.build_chain` settings ``build``
    (``dt``, ``r``, ...). The first layer is the control."""
    if not layers:
        raise ValueError("an ensemble needs at least one layer")
    first = build_chain(layers[0], **build)
    water = first.grid.id_map >= 0
    chains = [first] + [_build(lay, build, water) for lay in layers[1:]]
    return members_of(chains, source="ensemble", labels=labels)


def perturbed_members(
    layer: Layer,
    k: int,
    perturbation: Perturbation,
    *,
    seed: int = 0,
    control: bool = True,
    base: Chain | None = None,
    **build: Any,
) -> Members:
    """``k`` members of one forecast: its own chain (with ``control``) plus chains of the
    forecast with a random perturbation each (:func:`~driftloc.members.perturb.perturbed_layer`,
    drawn from ``numpy.random.default_rng([seed, i])`` for member i), all built with the
    :func:`~driftloc.cellmap.build_chain` settings ``build``. ``k`` counts every member, the
    control included (``k = 1 + 32``: the control and 32 perturbed). ``base``: the forecast's
    chain when already built with these settings (it is the control)."""
    if k < 1:
        raise ValueError(f"members need k >= 1, got {k}")
    first = build_chain(layer, **build) if base is None else base
    water = first.grid.id_map >= 0
    chains = [first] if control else []
    labels = ["control"] if control else []
    for i in range(1, k + 1 if not control else k):
        rng = np.random.default_rng([int(seed), i])
        chains.append(_build(perturbed_layer(layer, perturbation, rng, water), build, water))
        labels.append(f"p{i:02d}")
    return members_of(chains, source="perturbed", labels=labels, perturbation=perturbation, seed=int(seed))


def layer_of_chain(chain: Chain) -> Layer:
    """The current field a frozen chain was built from, as a :class:`~driftloc.layer.Layer` on
    its grid: the cells' velocities, every other point land (so ``build_chain(..., littoral=0)``
    finds the same cells). Rebuilding the chain from it with the chain's own settings gives the
    chain's matrices (the flow map only reads the water cells); perturbed members of a saved
    model are made from it."""
    if chain.time_varying:
        raise ValueError(
            "a time-varying chain keeps only step-mean velocities; build its members from the forecast's records"
        )
    if chain.outside is not None:
        raise ValueError("the chain has an outside state; use the model's own chain")
    g = chain.grid
    x, y = g.full_positions()
    lon, lat = g.full_lonlat()
    dx, dy = cell_sizes_from_positions(x, y)
    dx.ravel()[g.index] = g.dx
    dy.ravel()[g.index] = g.dy
    water = g.id_map >= 0
    u = np.full(g.shape, np.nan)
    v = np.full(g.shape, np.nan)
    u.ravel()[g.index] = chain.u[0]
    v.ravel()[g.index] = chain.v[0]
    return Layer(
        lon=np.asarray(lon, dtype=np.float64),
        lat=np.asarray(lat, dtype=np.float64),
        x=x,
        y=y,
        dx=dx,
        dy=dy,
        u=u[None],
        v=v[None],
        land=~water,
        times=np.asarray(chain.times[:1], dtype="datetime64[s]"),
        depth=chain.depth,
        projection=g.projection,
        source="model field",
    )


def chain_settings(chain: Chain) -> dict[str, Any]:
    """The :func:`~driftloc.cellmap.build_chain` settings that rebuild ``chain`` from
    :func:`layer_of_chain` (``littoral=0``: its cells are the layer's water)."""
    covers = chain.covers
    validity = 86400.0 if covers is None else float((covers[1] - covers[0]) / np.timedelta64(1, "s"))
    return {
        "dt": chain.dt,
        "r": chain.r,
        "rule": chain.rule,
        "boundary": chain.boundary,
        "samples": chain.samples,
        "littoral": 0,
        "integrator": chain.integrator,
        "edges": chain.edges,
        "validity_s": validity,
    }


def perturbed_members_of_chain(
    chain: Chain, k: int, perturbation: Perturbation, *, seed: int = 0, substep_s: float = 3600.0
) -> Members:
    """:func:`perturbed_members` of a frozen model's chain (:func:`layer_of_chain`), member 0 the
    chain itself."""
    return perturbed_members(
        layer_of_chain(chain), k, perturbation, seed=seed, base=chain, substep_s=substep_s, **chain_settings(chain)
    )


def lagged_layers(cycles: Sequence[Layer]) -> list[Layer]:
    """A lagged ensemble from the cycles of a forecast (one layer each, on one grid, oldest
    first): member i holds, at every time any cycle holds, cycle i's record where it has that
    time and the newest cycle's holding it elsewhere, so every member covers the same times
    and differs from the others where the cycles overlap. The last member is the best time
    series (:mod:`driftloc.roms.series`). Returned newest first (the control first)."""
    if not cycles:
        raise ValueError("a lagged ensemble needs at least one cycle")
    shape = cycles[0].shape
    for c in cycles[1:]:
        if c.shape != shape:
            raise ValueError(f"{c.source}: grid {c.shape} differs from {cycles[0].source}'s {shape}")
    stamps = [np.asarray(c.times, dtype="datetime64[s]") for c in cycles]
    if any(np.isnat(t).any() for t in stamps):
        raise ValueError("the cycles of a lagged ensemble need record times")
    times = np.unique(np.concatenate(stamps))
    # newest[t]: the newest cycle holding time t, and its record
    newest = np.full(times.size, -1, dtype=np.int64)
    for i, t in enumerate(stamps):
        newest[np.searchsorted(times, t)] = i
    land = np.logical_or.reduce([c.land for c in cycles])
    out = []
    for i in reversed(range(len(cycles))):
        own = np.isin(times, stamps[i])
        src = np.where(own, i, newest)
        u = np.empty((times.size, *shape))
        v = np.empty((times.size, *shape))
        for j, t in enumerate(times):
            c = cycles[int(src[j])]
            r = int(np.searchsorted(stamps[int(src[j])], t))
            u[j], v[j] = c.u[r], c.v[r]
        out.append(
            replace(
                cycles[i],
                u=np.where(land[None], np.nan, u),
                v=np.where(land[None], np.nan, v),
                land=land,
                times=times,
                source=f"lagged member: {cycles[i].source}",
            )
        )
    return out


def lagged_members(cycles: Sequence[Layer], **build: Any) -> Members:
    """Members of a lagged ensemble (:func:`lagged_layers`), the newest cycle first; ``build``
    as :func:`ensemble_members` (typically ``time_varying=True``)."""
    layers = lagged_layers(cycles)
    members = ensemble_members(layers, labels=[lay.source for lay in layers], **build)
    return replace(members, source="lagged")
