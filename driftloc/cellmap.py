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
``"flow"`` (default) treats them like interior cells, with images that fall on land or off the grid
snapped to the nearest water cell, so a coast does not become a conveyor belt connecting the
whole domain. Rows of P always sum to 1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy import ndimage

from driftloc.cells import CellGrid
from driftloc.layer import Layer

Rule = Literal["neighbors", "image", "sampling"]
Boundary = Literal["uniform", "flow"]
RULES: tuple[str, ...] = ("neighbors", "image", "sampling")
BOUNDARIES: tuple[str, ...] = ("uniform", "flow")
Integrator = Literal["euler", "rk4"]
INTEGRATORS: tuple[str, ...] = ("euler", "rk4")

Progress = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class Chain:
    """A cell-mapping Markov chain.

    Attributes:
        grid: the N water cells.
        P: one ``(N, N)`` CSR transition matrix per record (rows sum to 1); ``P[0]`` is the
            homogeneous (frozen-field) chain used for analysis.
        u, v: ``(n_records, N)`` east / north velocity in m/s at the cell centres.
        times: ``(n_records,)`` datetime64[s] of the records behind each ``P`` (NaT if unknown).
        dt: mapping time step in seconds (one compass interval).
        r: probability of the perfect-motion image.
        rule: uncertainty-set rule (see module docs); ``samples`` the k of ``k x k`` sampling.
        boundary: boundary-cell rule.
        depth: layer depth in metres (positive down).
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

    @property
    def n(self) -> int:
        return self.grid.n

    @property
    def time_varying(self) -> bool:
        return len(self.P) > 1

    def transition(self, step: int = 0, start_record: int = 0) -> sp.csr_matrix:
        """The matrix for interval ``step`` of a log starting at record ``start_record``: each
        interval uses the next record, the last record is held after the series ends."""
        return self.P[min(start_record + step, len(self.P) - 1)]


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
) -> NDArray[np.int64]:
    """Perfect-motion images: ``(N, samples**2)`` int64 ids of the water cell nearest to the Euler
    step ``p + dt * F(p)`` of each sample point ``p`` of each cell (``samples = 1``: the centre)."""
    u = layer.u[record].ravel()[grid.index]
    v = layer.v[record].ravel()[grid.index]
    if samples == 1:
        return grid.nearest(grid.x + dt * u, grid.y + dt * v)[:, None]
    off = _sample_offsets(samples)
    m = off.shape[0]
    ci = (grid.iy[:, None] + off[None, :, 0]).ravel()
    cj = (grid.ix[:, None] + off[None, :, 1]).ravel()
    coords = np.vstack([ci, cj])
    excluded_nan = np.full(layer.shape, np.nan)
    excluded_nan.ravel()[grid.index] = 0.0
    uf = layer.u[record] + excluded_nan
    vf = layer.v[record] + excluded_nan
    su = _masked_bilinear(uf, coords, np.repeat(u, m))
    sv = _masked_bilinear(vf, coords, np.repeat(v, m))
    sx = ndimage.map_coordinates(layer.x, coords, order=1, mode="nearest")
    sy = ndimage.map_coordinates(layer.y, coords, order=1, mode="nearest")
    return grid.nearest(sx + dt * su, sy + dt * sv).reshape(grid.n, m)


def _uniform_rows(
    neigh: NDArray[np.int64], rows: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """COO entries spreading each row in ``rows`` uniformly over its water neighbours + itself."""
    nb = neigh[rows]
    ok = nb >= 0
    cnt = ok.sum(axis=1)
    r_idx = np.repeat(rows, cnt)
    c_idx = nb[ok]
    w = np.repeat(1.0 / cnt, cnt)
    return r_idx, c_idx, w


def _distinct_images(images: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Collapse the ``(N, m)`` sample images to distinct (source, image) pairs with weights
    (fraction of the source's samples landing there), so the uncertainty spread is built once per
    distinct image instead of once per sample."""
    n, m = images.shape
    src = np.repeat(np.arange(n, dtype=np.int64), m)
    if m == 1:
        return src, images.ravel(), np.ones(n, dtype=np.float64)
    img = np.sort(images, axis=1).ravel()
    first = np.ones(img.size, dtype=bool)
    first[1:] = (img[1:] != img[:-1]) | (src[1:] != src[:-1])
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, img.size))
    return src[starts], img[starts], counts.astype(np.float64) / m


def transition_matrix(
    grid: CellGrid,
    images: NDArray[np.int64],
    r: float,
    rule: str,
    boundary: str,
) -> sp.csr_matrix:
    """Assemble the ``(N, N)`` CSR transition matrix from perfect-motion ``images`` ``(N, m)``.

    Each of the m samples of a row carries weight ``1/m``: ``r/m`` to its image and ``(1-r)/m``
    spread over the rule's uncertainty set. Duplicate entries are summed; rows sum to 1.
    """
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"r must be a probability in [0, 1], got {r}")
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; choose one of {RULES}")
    if boundary not in BOUNDARIES:
        raise ValueError(f"unknown boundary rule {boundary!r}; choose one of {BOUNDARIES}")
    n, m = images.shape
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
        br, bc, bw = _uniform_rows(neigh, np.flatnonzero(b).astype(np.int64))
        rows = np.concatenate([rows[keep], br])
        cols = np.concatenate([cols[keep], bc])
        vals = np.concatenate([vals[keep], bw])
    P = sp.csr_matrix((vals, (rows, cols)), shape=(n, n), dtype=np.float64)
    P.sum_duplicates()
    P.sort_indices()
    # exact row normalisation against rounding
    rs = np.asarray(P.sum(axis=1)).ravel()
    P = sp.csr_matrix(sp.diags(1.0 / rs) @ P)
    P.sort_indices()
    return P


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
        time_varying: one matrix per record of ``layer``; otherwise only record 0 is used.
        progress: called as ``progress(done, total)`` after each record.
        integrator: ``"rk4"`` (default: the flow map over ``dt``, RK4 sub-steps of ``substep_s``
            seconds through the bilinearly interpolated field, walls at excluded cells; see
            ``driftloc.flow``) or ``"euler"`` (the paper's single step ``p + dt F(p)``).

    Returns:
        A :class:`Chain` with ``P`` as a tuple of CSR matrices whose rows sum to 1.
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
    grid = grid_from_layer(layer, littoral)
    records = range(layer.n_records) if time_varying else range(1)
    mats = []
    for done, rec in enumerate(records, start=1):
        if integrator == "rk4":
            from driftloc.flow import GridField, flow_map_images

            field = GridField.from_layer(layer, grid, records=[rec])
            images = flow_map_images(field, dt, samples=k, substep_s=substep_s)
        else:
            images = perfect_images(grid, layer, rec, dt, k)
        mats.append(transition_matrix(grid, images, r, rule, boundary))
        if progress is not None:
            progress(done, len(records))
    idx = list(records)
    return Chain(
        grid=grid,
        P=tuple(mats),
        u=layer.u[idx].reshape(len(idx), -1)[:, grid.index],
        v=layer.v[idx].reshape(len(idx), -1)[:, grid.index],
        times=layer.times[idx],
        dt=float(dt),
        r=float(r),
        rule=str(rule),
        boundary=str(boundary),
        samples=int(k),
        depth=float(layer.depth),
        integrator=str(integrator),
    )
