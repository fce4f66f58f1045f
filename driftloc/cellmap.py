"""Generalized cell mapping (GCM): a layer's current field as a sparse Markov chain over cells.

For every water cell ``z`` the "perfect motion" image is where the flow carries it in ``dt``
seconds. ``integrator="euler"`` is the paper's single Euler step ``z + dt * F(z)`` with the
nearest water cell (Euclidean, in metres on the curvilinear grid, via a KD-tree);
``integrator="rk4"`` (default) follows the flow map with RK4 sub-steps through the bilinearly
interpolated field (``driftloc.flow``), which stays on curved flow lines when ``dt * |F|`` spans
several cells (over 12 h in an eddying shelf flow a single Euler step overshoots: see
docs/model.md and docs/evaluation.md). With
probability ``r`` the drifter takes the image; the remaining ``1 - r`` goes to the uncertainty set
``A(z)``, chosen by ``rule``:

``"neighbors"``
    The paper read literally: ``A(z)`` = the 8 neighbours and the idle move of ``z`` itself (water
    ones, minus the image). Every cell can then reach each of its neighbours, so every connected
    water body is one strongly connected class: one attractor, no transient cells, whatever the
    flow. Kept as an option for comparison.
``"image"``
    Spread around the image: ``A(z)`` = the water neighbours of the image cell. The uncertainty
    follows the flow instead of undoing it, so sinks and separatrices survive when the step
    ``dt * |F|`` exceeds about one cell.
``"sampling"`` (default)
    Hsu's sampling method: ``k x k`` sample points spread evenly inside each cell, each advected
    with the bilinearly interpolated velocity at its own position; the fraction of samples landing
    in a cell is its probability. The ``r`` / ``1 - r`` split is applied per sample (image /
    neighbours of that sample's image), so ``r = 1`` gives Hsu's pure method. Sub-cell motion is
    resolved, so structure survives even when ``dt * |F|`` is below a cell.

Boundary cells (touching an excluded cell or the domain edge) follow ``boundary``: ``"uniform"``
spreads their mass uniformly over their water neighbours and themselves (the paper's rule);
``"flow"`` (default) treats them like interior cells, with images that fall on land snapped to
the nearest water cell, so a coast does not become a conveyor belt connecting the whole domain.

Walls and open edges: land (and the littoral band) is a wall; the grid's own edge is open water
(``edges="open"``, default): a sample whose flow map crosses it has left the domain and its
weight goes to no cell. ``P`` is then substochastic: row ``i`` sums to ``1 - exit[i]``, and
``exit`` (:meth:`Chain.exit_probability`, stored exactly) is the probability of leaving the
domain during the step, the transition into an absorbing "outside" state the analysis and the
HMM add. ``edges="closed"`` snaps such images to the nearest water cell (the behaviour of models
built before open edges: outflow then collects in "exit attractors" along the edge). Under
``"uniform"`` the neighbour slots beyond an open edge count as outside.

Forecast time (:mod:`driftloc.timeline`): a time-varying chain has one matrix per step of
``dt`` from the first record, each the flow map through the records inside the step
interpolated in time; a frozen chain one matrix of its single record.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy import ndimage

from driftloc import timeline
from driftloc.cells import NEIGHBOUR_OFFSETS, CellGrid
from driftloc.flow import GridField, flow_map_images, inverse_jacobian, off_grid
from driftloc.layer import Layer

Rule = Literal["neighbors", "image", "sampling"]
Boundary = Literal["uniform", "flow"]
RULES: tuple[str, ...] = ("neighbors", "image", "sampling")
BOUNDARIES: tuple[str, ...] = ("uniform", "flow")
Integrator = Literal["euler", "rk4"]
INTEGRATORS: tuple[str, ...] = ("euler", "rk4")
Edges = Literal["open", "closed"]
EDGES: tuple[str, ...] = ("open", "closed")

Progress = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class Chain:
    """A cell-mapping Markov chain.

    Attributes:
        grid: the N water cells.
        P: one ``(N, N)`` CSR transition matrix per *step* (:mod:`driftloc.timeline`): matrix
            ``k`` maps the water from ``times[k]`` to ``times[k] + dt``. Rows sum to ``1 -
            exit[k]``: the missing mass left the domain through an open edge. ``P[0]`` is the
            chain used for the long-term analysis.
        u, v: ``(M, N)`` east / north velocity in m/s at the cell centres: the mean over each
            step of the records interpolated in time (the frozen record for a frozen chain).
        times: ``(M,)`` datetime64[s] start of each matrix's step (for a frozen chain the time
            of its record or time-mean window; NaT if unknown).
        dt: mapping time step in seconds (one compass interval).
        r: probability of the perfect-motion image.
        rule: uncertainty-set rule (see module docs); ``samples`` the k of ``k x k`` sampling.
        boundary: boundary-cell rule.
        depth: layer depth in metres (positive down).
        integrator: ``"rk4"`` flow map or the paper's ``"euler"`` step.
        edges: ``"open"`` (default: images beyond the grid's edge leave the domain) or
            ``"closed"`` (snapped to the nearest water cell, as models built before open edges
            did); a chain built by hand with row-stochastic matrices says ``"closed"``.
        exit: one ``(N,)`` float64 per matrix: the probability of leaving the domain during
            the step from each cell (``()``: none, a closed chain).
        valid_until: end of the time the chain covers (exclusive); NaT: ``times[-1] + dt``.
        outside: ``(N,)`` bool: cells standing for the absorbing "left the domain" state (the
            ghost cells of :func:`driftloc.outside.with_outside`; ``None`` for water only).
    """

    grid: CellGrid
    P: tuple[sp.csr_matrix, ...]
    u: NDArray[np.float64]
    v: NDArray[np.float64]
    times: NDArray[np.datetime64]
    dt: float
    r: float
    rule: str
    boundary: str
    samples: int
    depth: float
    integrator: str = "rk4"
    edges: str = "open"
    exit: tuple[NDArray[np.float64], ...] = ()
    valid_until: np.datetime64 = field(default_factory=lambda: np.datetime64("NaT", "s"))
    outside: NDArray[np.bool_] | None = None

    @property
    def n(self) -> int:
        return self.grid.n

    @property
    def time_varying(self) -> bool:
        return len(self.P) > 1

    def exit_probability(self, step: int = 0) -> NDArray[np.float64]:
        """``(N,)`` float64 probability that the water of each cell leaves the domain during the
        step of matrix ``step`` (``P[step]``'s row deficit, stored exactly); zeros for a closed
        chain. The long-term analysis uses ``exit_probability(0)``."""
        if not 0 <= step < len(self.P):
            raise ValueError(f"step must be in [0, {len(self.P)}), got {step}")
        if not self.exit:
            return np.zeros(self.n, dtype=np.float64)
        return self.exit[step]

    @property
    def leaks(self) -> bool:
        """Whether any matrix lets water leave the domain."""
        return any(bool(np.any(e > 0)) for e in self.exit)

    @property
    def covers(self) -> tuple[np.datetime64, np.datetime64] | None:
        """``(start, end)`` datetime64[s] of the time the chain covers, ``None`` without times
        (see :mod:`driftloc.timeline`)."""
        t = np.asarray(self.times, dtype="datetime64[s]")
        if t.size == 0 or np.isnat(t).any():
            return None
        end = self.valid_until if not np.isnat(self.valid_until) else t[-1] + np.timedelta64(int(round(self.dt)), "s")
        return (t[0], np.datetime64(end, "s"))

    def matrix_at(self, when: object) -> int:
        """Index of the matrix serving a step that starts at ``when`` (datetime, aware or UTC;
        or datetime64): the step start nearest to it (0 for a frozen chain or unknown times)."""
        return int(timeline.nearest_step(self.times, timeline.as_datetime64(when)))

    def schedule(self, n_steps: int, first: int = 0) -> NDArray[np.int64]:
        """``(n_steps,)`` int64 matrix of each step of a log whose first step uses matrix
        ``first`` (:func:`driftloc.timeline.schedule`: by time; the last matrix held after the
        chain's steps)."""
        return timeline.schedule(self.times, self.dt, n_steps, first)

    def transition(self, step: int = 0, start_record: int = 0) -> sp.csr_matrix:
        """The matrix for interval ``step`` of a log whose first interval uses matrix
        ``start_record`` (see :meth:`schedule`)."""
        return self.P[int(self.schedule(step + 1, start_record)[step])]


def grid_from_layer(layer: Layer, littoral: int = 1) -> CellGrid:
    """Number the water cells of ``layer`` (land, littoral band and NaN-velocity cells excluded)."""
    excluded = layer.excluded(littoral)
    flat = np.flatnonzero(~excluded.ravel()).astype(np.int64)
    if flat.size == 0:
        raise ValueError(
            f"{layer.source}: no water cells left after excluding land and a littoral band of {littoral} cells"
        )
    return CellGrid(
        shape=layer.shape,
        index=flat,
        lon=layer.lon.ravel()[flat],
        lat=layer.lat.ravel()[flat],
        x=layer.x.ravel()[flat],
        y=layer.y.ravel()[flat],
        dx=layer.dx.ravel()[flat],
        dy=layer.dy.ravel()[flat],
        projection=layer.projection,
        grid_x=layer.x,
        grid_y=layer.y,
    )


def _sample_offsets(k: int) -> NDArray[np.float64]:
    """``(k*k, 2)`` fractional (d_eta, d_xi) offsets of evenly spread sample points in a cell."""
    f = (np.arange(k, dtype=np.float64) + 0.5) / k - 0.5
    a, b = np.meshgrid(f, f, indexing="ij")
    return np.column_stack([a.ravel(), b.ravel()])


def _masked_bilinear(
    field: NDArray[np.float64], coords: NDArray[np.float64], own: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Bilinear interpolation of a ``(ny, nx)`` field with NaNs at fractional ``coords`` (2, M);
    only finite corners count; ``own`` (M,) is used where no corner is finite."""
    finite = np.isfinite(field)
    num = ndimage.map_coordinates(np.where(finite, field, 0.0), coords, order=1, mode="nearest")
    den = ndimage.map_coordinates(finite.astype(np.float64), coords, order=1, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    return np.where(den > 1e-9, out, own)


def perfect_images(
    grid: CellGrid,
    layer: Layer,
    record: int,
    dt: float,
    samples: int = 1,
    *,
    edges: Edges | str = "open",
    velocity: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> NDArray[np.int64]:
    """Perfect-motion images: ``(N, samples**2)`` int64 ids of the water cell nearest to the Euler
    step ``p + dt * F(p)`` of each sample point ``p`` of each cell (``samples = 1``: the centre).

    ``F`` is record ``record`` of ``layer``, or ``velocity`` ``(u, v)``, ``(ny, nx)`` m/s (e.g. a
    step's time mean). With ``edges="open"`` a step ending beyond the grid's edge (the step
    carried to index space by the local inverse Jacobian at ``p``) has image -1: it left."""
    uf_full, vf_full = velocity if velocity is not None else (layer.u[record], layer.v[record])
    u = uf_full.ravel()[grid.index]
    v = vf_full.ravel()[grid.index]
    if samples == 1:
        ci, cj = grid.iy.astype(np.float64), grid.ix.astype(np.float64)
        sx, sy, su, sv = grid.x, grid.y, u, v
    else:
        off = _sample_offsets(samples)
        m = off.shape[0]
        ci = (grid.iy[:, None] + off[None, :, 0]).ravel()
        cj = (grid.ix[:, None] + off[None, :, 1]).ravel()
        coords = np.vstack([ci, cj])
        excluded_nan = np.full(layer.shape, np.nan)
        excluded_nan.ravel()[grid.index] = 0.0
        su = _masked_bilinear(uf_full + excluded_nan, coords, np.repeat(u, m))
        sv = _masked_bilinear(vf_full + excluded_nan, coords, np.repeat(v, m))
        sx = ndimage.map_coordinates(layer.x, coords, order=1, mode="nearest")
        sy = ndimage.map_coordinates(layer.y, coords, order=1, mode="nearest")
    images = grid.nearest(sx + dt * su, sy + dt * sv)
    if edges == "open":
        jinv = inverse_jacobian(layer.x, layer.y)
        ny, nx = layer.shape
        jac = jinv[np.clip(np.rint(ci), 0, ny - 1).astype(np.int64), np.clip(np.rint(cj), 0, nx - 1).astype(np.int64)]
        de = jac[:, 0, 0] * dt * su + jac[:, 0, 1] * dt * sv
        dx = jac[:, 1, 0] * dt * su + jac[:, 1, 1] * dt * sv
        images = np.where(off_grid(layer.shape, ci + de, cj + dx), -1, images)
    return np.asarray(images, dtype=np.int64).reshape(grid.n, samples * samples)


def _uniform_rows(
    grid: CellGrid, rows: NDArray[np.int64], edges: str
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """COO entries spreading each row in ``rows`` uniformly over its water neighbours + itself,
    and ``(len(rows),)`` exit shares: with open edges the neighbour slots beyond the grid's edge
    count as "outside" and their shares leave the domain."""
    nb = grid.neighbours[rows]
    ok = nb >= 0
    if edges == "open":
        ny, nx = grid.shape
        pi = grid.iy[rows][:, None] + NEIGHBOUR_OFFSETS[None, :, 0]
        pj = grid.ix[rows][:, None] + NEIGHBOUR_OFFSETS[None, :, 1]
        n_off = ((pi < 0) | (pi >= ny) | (pj < 0) | (pj >= nx)).sum(axis=1)
    else:
        n_off = np.zeros(rows.size, dtype=np.int64)
    cnt = ok.sum(axis=1)
    share = 1.0 / (cnt + n_off)
    r_idx = np.repeat(rows, cnt)
    c_idx = nb[ok]
    w = np.repeat(share, cnt)
    return r_idx, c_idx, w, n_off * share


def _distinct_images(images: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Collapse the ``(N, m)`` sample images to distinct (source, image) pairs with weights
    (fraction of the source's samples landing there), so the uncertainty spread is built once per
    distinct image instead of once per sample. Images -1 (left the domain) are dropped."""
    n, m = images.shape
    src = np.repeat(np.arange(n, dtype=np.int64), m)
    if m == 1:
        keep = images.ravel() >= 0
        return src[keep], images.ravel()[keep], np.ones(int(keep.sum()), dtype=np.float64)
    img = np.sort(images, axis=1).ravel()
    first = np.ones(img.size, dtype=bool)
    first[1:] = (img[1:] != img[:-1]) | (src[1:] != src[:-1])
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, img.size))
    keep = img[starts] >= 0
    return src[starts][keep], img[starts][keep], counts[keep].astype(np.float64) / m


def transition_matrix(
    grid: CellGrid,
    images: NDArray[np.int64],
    r: float,
    rule: str,
    boundary: str,
    edges: Edges | str = "open",
) -> sp.csr_matrix:
    """The ``(N, N)`` CSR transition matrix of :func:`transition_with_exit`."""
    return transition_with_exit(grid, images, r, rule, boundary, edges)[0]


def transition_with_exit(
    grid: CellGrid,
    images: NDArray[np.int64],
    r: float,
    rule: str,
    boundary: str,
    edges: Edges | str = "open",
) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Assemble the ``(N, N)`` CSR transition matrix from perfect-motion ``images`` ``(N, m)``
    and the ``(N,)`` float64 probability of leaving the domain.

    Each of the m samples of a row carries weight ``1/m``: ``r/m`` to its image and ``(1-r)/m``
    spread over the rule's uncertainty set; a sample whose image is -1 (it left through an open
    edge) leaves with its whole weight. Duplicate entries are summed; row ``i`` sums to ``1 -
    exit[i]``, exactly up to rounding (``exit`` is a count of samples over m, or the off-grid
    share of a ``"uniform"`` boundary row).
    """
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"r must be a probability in [0, 1], got {r}")
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; choose one of {RULES}")
    if boundary not in BOUNDARIES:
        raise ValueError(f"unknown boundary rule {boundary!r}; choose one of {BOUNDARIES}")
    if edges not in EDGES:
        raise ValueError(f"unknown edges {edges!r}; choose one of {EDGES}")
    n, m = images.shape
    exit_p = (images < 0).sum(axis=1).astype(np.float64) / m
    neigh = grid.neighbours
    src, img, w_img = _distinct_images(images)
    parts_r = [src]
    parts_c = [img]
    parts_w = [r * w_img]
    if r < 1.0:
        # uncertainty set: neighbours of the source (literal rule) or of the image, image excluded
        centre = src if rule == "neighbors" else img
        cand = neigh[centre]
        ok = (cand >= 0) & (cand != img[:, None])
        cnt = ok.sum(axis=1)
        lonely = cnt == 0  # no other candidate: the mass stays on the image
        rr = np.repeat(src, cnt)
        cc = cand[ok]
        ww = np.repeat((1.0 - r) * w_img / np.maximum(cnt, 1), cnt)
        parts_r += [rr, src[lonely]]
        parts_c += [cc, img[lonely]]
        parts_w += [ww, (1.0 - r) * w_img[lonely]]
    rows = np.concatenate(parts_r)
    cols = np.concatenate(parts_c)
    vals = np.concatenate(parts_w)
    if boundary == "uniform":
        b = grid.boundary
        keep = ~b[rows]
        b_rows = np.flatnonzero(b).astype(np.int64)
        br, bc, bw, b_exit = _uniform_rows(grid, b_rows, str(edges))
        rows = np.concatenate([rows[keep], br])
        cols = np.concatenate([cols[keep], bc])
        vals = np.concatenate([vals[keep], bw])
        exit_p[b_rows] = b_exit
    P = sp.csr_matrix((vals, (rows, cols)), shape=(n, n), dtype=np.float64)
    P.sum_duplicates()
    P.sort_indices()
    # exact row normalisation against rounding: rows sum to the probability of staying
    rs = np.asarray(P.sum(axis=1)).ravel()
    stay = 1.0 - exit_p
    scale = np.divide(stay, rs, out=np.zeros(n, dtype=np.float64), where=rs > 0)
    P = sp.csr_matrix(sp.diags(scale) @ P)
    P.eliminate_zeros()
    P.sort_indices()
    exit_p[rs <= 0] = 1.0
    return P, exit_p


def _step_records(times: NDArray[np.datetime64], start: np.datetime64, dt: float) -> NDArray[np.int64]:
    """Indices of the records whose linear interpolant serves ``[start, start + dt]``: from the
    last record at or before ``start`` to the first at or after the end."""
    end = start + np.timedelta64(int(round(dt)), "s")
    i0 = max(int(np.searchsorted(times, start, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(times, end, side="left")), times.size - 1)
    return np.arange(i0, i1 + 1, dtype=np.int64)


def build_chain(
    layer: Layer,
    dt: float,
    r: float = 0.8,
    rule: Rule | str = "sampling",
    boundary: Boundary | str = "flow",
    samples: int = 3,
    littoral: int = 1,
    time_varying: bool = False,
    progress: Progress | None = None,
    integrator: Integrator | str = "rk4",
    substep_s: float = 3600.0,
    edges: Edges | str = "open",
    validity_s: float = 86400.0,
) -> Chain:
    """Build the GCM Markov chain of a layer.

    Args:
        layer: currents of one depth layer (one record, or a series for ``time_varying``).
        dt: time step in seconds (the compass log interval).
        r: probability of the perfect motion, in [0, 1].
        rule: ``"sampling"`` (default), ``"image"`` or ``"neighbors"`` (see module docs).
        boundary: ``"flow"`` (default) or ``"uniform"`` (the paper's boundary rule).
        samples: k of the k x k sample points per cell for ``rule="sampling"``.
        littoral: width in cells of the excluded band next to land.
        time_varying: one matrix per step of ``dt`` from the first record while the records
            last (:func:`driftloc.timeline.step_starts`), its flow map integrated through the
            records interpolated in time; otherwise only record 0 is used, frozen.
        progress: called as ``progress(done, total)`` after each matrix.
        integrator: ``"rk4"`` (default: the flow map over ``dt``, RK4 sub-steps of ``substep_s``
            seconds through the bilinearly interpolated field, walls at excluded cells; see
            ``driftloc.flow``) or ``"euler"`` (the paper's single step ``p + dt F(p)``, with the
            step's time-mean velocity for a time-varying chain).
        edges: ``"open"`` (default: images beyond the grid's edge leave the domain, the row
            deficit is the exit probability) or ``"closed"`` (snapped to the nearest water cell).
        validity_s: seconds a frozen chain's field stands for after its record time (the end
            of :attr:`Chain.covers`); a time-varying chain covers exactly its steps.

    Returns:
        A :class:`Chain` with ``P`` as a tuple of CSR matrices whose rows sum to ``1 - exit``.

    Raises:
        RomsError: ``time_varying`` and the records cannot serve ``dt`` (no times, fewer than
            one step, gaps longer than a step), naming the source.
    """
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; choose one of {RULES}")
    k = samples if rule == "sampling" else 1
    if k < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; choose one of {INTEGRATORS}")
    if edges not in EDGES:
        raise ValueError(f"unknown edges {edges!r}; choose one of {EDGES}")
    if not (np.isfinite(validity_s) and validity_s >= 0):
        raise ValueError(f"validity_s must be >= 0 seconds, got {validity_s}")
    times = np.asarray(layer.times, dtype="datetime64[s]")
    starts = timeline.step_starts(times, dt, layer.source) if time_varying else times[:1]
    grid = grid_from_layer(layer, littoral)
    mats, exits, us, vs = [], [], [], []
    for done, start in enumerate(starts, start=1):
        recs = _step_records(times, start, dt) if time_varying else np.zeros(1, dtype=np.int64)
        w = timeline.step_mean_weights(times[recs], start, dt) if time_varying else np.ones(1)
        u_mean = np.tensordot(w, layer.u[recs], axes=1)
        v_mean = np.tensordot(w, layer.v[recs], axes=1)
        if integrator == "rk4":
            field = GridField.from_layer(layer, grid, records=recs)
            images = flow_map_images(
                field,
                dt,
                samples=k,
                substep_s=substep_s,
                start_time=start if field.times is not None else None,
                open_edges=edges == "open",
            )
        else:
            images = perfect_images(grid, layer, int(recs[0]), dt, k, edges=edges, velocity=(u_mean, v_mean))
        P, exit_p = transition_with_exit(grid, images, r, rule, boundary, edges)
        mats.append(P)
        exits.append(exit_p)
        us.append(u_mean.ravel()[grid.index])
        vs.append(v_mean.ravel()[grid.index])
        if progress is not None:
            progress(done, len(starts))
    step = np.timedelta64(int(round(dt)), "s")
    end = starts[-1] + step if time_varying else starts[0] + np.timedelta64(int(round(validity_s)), "s")
    return Chain(
        grid=grid,
        P=tuple(mats),
        u=np.stack(us),
        v=np.stack(vs),
        times=np.asarray(starts, dtype="datetime64[s]"),
        dt=float(dt),
        r=float(r),
        rule=str(rule),
        boundary=str(boundary),
        samples=int(k),
        depth=float(layer.depth),
        integrator=str(integrator),
        edges=str(edges),
        exit=tuple(exits),
        valid_until=end,
    )
