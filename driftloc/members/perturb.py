"""Perturbed currents for forecast-error members: smooth divergence-free random velocity fields.

A perturbation is the rotated gradient of a random streamfunction, ``(u, v) = (-d psi / dy,
d psi / dx)``, so it moves water around without creating or destroying any. ``psi`` is a
stationary Gaussian random field on the local plane (metres) with the Gaussian covariance
``C(r) = s^2 exp(-r^2 / (2 L^2))``, ``L`` the **length scale**, drawn as a sum of random Fourier
waves (wave vectors ``k ~ N(0, I / L^2)``, Gaussian cosine and sine coefficients). The
derivatives are taken analytically, so the field is divergence-free at every point, whatever
the grid (curvilinear grids included). For this covariance the velocity's correlation at a
separation ``r`` is ``(1 - r^2 / (2 L^2)) exp(-r^2 / (2 L^2))`` (trace of the velocity
covariance over its value at 0): it crosses zero at ``r = sqrt(2) L``, as eddies of that size
turn the flow around.

Each member is scaled so that its root-mean-square speed over the water cells (first record) is
the **amplitude** in m/s. With a **correlation time** ``tau`` the wave coefficients follow an
AR(1) process over the record times (``rho = exp(-dt / tau)``, the same waves and scale), so the
forecast error of a time-varying layer changes on that time scale; without one the same
perturbation is added to every record (a persistent forecast error).

This is a different generator from the evaluation's truth perturbation
(:func:`driftloc.flow.smooth_perturbation`: white noise smoothed in index space): the members do
not reuse the process the truth is drawn from. Its smoothing standard deviation ``sigma``
corresponds to ``L = sqrt(2) sigma`` here (a Gaussian-smoothed white noise has the covariance
``exp(-r^2 / (4 sigma^2))``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from driftloc.layer import Layer

#: random Fourier waves per perturbation (the field's covariance is exact in the limit; 256
#: waves give correlations within a few per cent)
N_WAVES = 256
#: points evaluated at once (memory: a few (points, waves) float64 arrays)
CHUNK_POINTS = 16384


@dataclass(frozen=True)
class Perturbation:
    """How forecast-error members perturb the currents.

    Attributes:
        amplitude: root-mean-square speed of the perturbation over the water cells, m/s.
        length_km: length scale ``L`` of the streamfunction's Gaussian covariance, km.
        correlation_h: correlation time in hours of a perturbation that changes over the
            records of a time-varying layer; ``None``: persistent (the same on every record).
    """

    amplitude: float
    length_km: float
    correlation_h: float | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.amplitude) and self.amplitude >= 0):
            raise ValueError(f"perturbation amplitude must be >= 0 m/s, got {self.amplitude}")
        if not (np.isfinite(self.length_km) and self.length_km > 0):
            raise ValueError(f"perturbation length scale must be > 0 km, got {self.length_km}")
        if self.correlation_h is not None and not (np.isfinite(self.correlation_h) and self.correlation_h > 0):
            raise ValueError(f"perturbation correlation time must be > 0 hours, got {self.correlation_h}")

    def to_dict(self) -> dict[str, float | None]:
        return {"amplitude": self.amplitude, "length_km": self.length_km, "correlation_h": self.correlation_h}


@dataclass(frozen=True, eq=False)
class Waves:
    """The random Fourier waves of one streamfunction.

    Attributes:
        k: ``(M, 2)`` float64 wave vectors (kx, ky) in rad/m.
        a, b: ``(nt, M)`` float64 cosine and sine coefficients per record.
    """

    k: NDArray[np.float64]
    a: NDArray[np.float64]
    b: NDArray[np.float64]

    def velocity(
        self, x: NDArray[np.float64], y: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(nt, *x.shape)`` east / north velocity (unscaled) at points ``x, y`` in metres:
        ``u = -d psi / dy``, ``v = d psi / dx`` of ``psi = sum a cos(k.x) + b sin(k.x)``
        (in chunks of :data:`CHUNK_POINTS` points)."""
        px, py = np.ravel(x), np.ravel(y)
        nt = self.a.shape[0]
        u = np.empty((nt, px.size))
        v = np.empty((nt, px.size))
        norm = np.sqrt(self.k.shape[0])
        for lo in range(0, px.size, CHUNK_POINTS):
            hi = min(lo + CHUNK_POINTS, px.size)
            phase = np.outer(px[lo:hi], self.k[:, 0]) + np.outer(py[lo:hi], self.k[:, 1])  # (P, M)
            c, s = np.cos(phase), np.sin(phase)
            for t in range(nt):
                # d psi / d x_j = sum_m k_mj (-a_m sin + b_m cos)
                g = (s * -self.a[t] + c * self.b[t]) / norm
                u[t, lo:hi] = -(g @ self.k[:, 1])
                v[t, lo:hi] = g @ self.k[:, 0]
        shape = (nt, *np.shape(x))
        return u.reshape(shape), v.reshape(shape)

    def streamfunction(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(nt, *x.shape)`` streamfunction (unscaled)."""
        px, py = np.ravel(x), np.ravel(y)
        phase = np.outer(px, self.k[:, 0]) + np.outer(py, self.k[:, 1])
        psi = np.cos(phase) @ self.a.T + np.sin(phase) @ self.b.T  # (P, nt)
        return (psi.T / np.sqrt(self.k.shape[0])).reshape((self.a.shape[0], *np.shape(x)))


def draw_waves(
    length_m: float,
    rng: np.random.Generator,
    record_s: NDArray[np.float64] | None = None,
    correlation_s: float | None = None,
    n_waves: int = N_WAVES,
) -> Waves:
    """Random waves of a streamfunction with Gaussian covariance of length ``length_m`` metres;
    ``record_s`` ``(nt,)`` record times in seconds with ``correlation_s``: AR(1) coefficients
    over them (else one record, or the same coefficients on every record)."""
    k = rng.standard_normal((n_waves, 2)) / length_m
    nt = 1 if record_s is None else int(np.size(record_s))
    a = np.empty((nt, n_waves))
    b = np.empty((nt, n_waves))
    a[0], b[0] = rng.standard_normal(n_waves), rng.standard_normal(n_waves)
    for t in range(1, nt):
        if correlation_s is None:
            a[t], b[t] = a[0], b[0]
            continue
        assert record_s is not None
        rho = float(np.exp(-abs(float(record_s[t] - record_s[t - 1])) / correlation_s))
        s = np.sqrt(max(1.0 - rho * rho, 0.0))
        a[t] = rho * a[t - 1] + s * rng.standard_normal(n_waves)
        b[t] = rho * b[t - 1] + s * rng.standard_normal(n_waves)
    return Waves(k=k, a=a, b=b)


def perturbation_velocity(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    water: NDArray[np.bool_],
    perturbation: Perturbation,
    rng: np.random.Generator,
    record_s: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One random perturbation at the points ``x, y`` (metres, any shape ``S``): ``(nt, *S)``
    east / north velocity in m/s, scaled so that the rms speed over ``water`` (bool, shape
    ``S``) at the first record is ``perturbation.amplitude``.

    ``record_s`` ``(nt,)`` record times in seconds: one field per record (AR(1) over them with
    the perturbation's correlation time, else the same on all); ``None``: one record."""
    corr = None if perturbation.correlation_h is None else 3600.0 * perturbation.correlation_h
    waves = draw_waves(1000.0 * perturbation.length_km, rng, record_s if corr is not None else None, corr)
    du, dv = waves.velocity(x, y)
    nt = 1 if record_s is None else int(np.size(record_s))
    if du.shape[0] != nt:  # persistent: the same field on every record
        du, dv = np.repeat(du, nt, axis=0), np.repeat(dv, nt, axis=0)
    if perturbation.amplitude == 0 or not np.any(water):
        return np.zeros_like(du), np.zeros_like(dv)
    rms = float(np.sqrt(np.mean(du[0][water] ** 2 + dv[0][water] ** 2)))
    if not rms > 0:
        return np.zeros_like(du), np.zeros_like(dv)
    scale = perturbation.amplitude / rms
    return du * scale, dv * scale


def record_seconds(times: NDArray[np.datetime64]) -> NDArray[np.float64] | None:
    """``(nt,)`` record times in seconds from the first, ``None`` when a time is unknown."""
    t = np.asarray(times, dtype="datetime64[s]")
    if t.size == 0 or np.isnat(t).any():
        return None
    return (t - t[0]).astype(np.float64)


def perturbed_layer(
    layer: Layer, perturbation: Perturbation, rng: np.random.Generator, water: NDArray[np.bool_]
) -> Layer:
    """``layer`` with one random perturbation added to its currents (every record; AR(1) over
    the record times with a correlation time); ``water`` ``(ny, nx)`` the cells over which the
    rms is taken (the model's cells). Land stays NaN."""
    rec_s = record_seconds(layer.times) if layer.n_records > 1 else None
    if layer.n_records > 1 and rec_s is None:
        if perturbation.correlation_h is not None:
            raise ValueError(f"{layer.source}: a perturbation with a correlation time needs record times")
        rec_s = np.arange(layer.n_records, dtype=np.float64)  # persistent: the times do not matter
    du, dv = perturbation_velocity(layer.x, layer.y, water, perturbation, rng, rec_s)
    name = f"{layer.source} + perturbation {perturbation.amplitude:g} m/s, {perturbation.length_km:g} km"
    return replace(layer, u=layer.u + du, v=layer.v + dv, source=name)
