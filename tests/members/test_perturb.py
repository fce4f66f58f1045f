"""The perturbed currents of forecast-error members (driftloc.members.perturb): divergence-free,
of the requested rms speed, correlated over the requested length scale and time, all measured
on the generated velocities with finite differences and sample correlations, independently of
how the generator draws them."""

from __future__ import annotations

import numpy as np
import pytest

from driftloc.members import Perturbation, perturbation_velocity

L_KM = 20.0


def plane(n: int, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """``(n, n)`` x (east, along axis 1) and y (north, along axis 0) in metres."""
    c = np.arange(n, dtype=np.float64) * spacing_m
    x, y = np.meshgrid(c, c)
    return x, y


def test_divergence_free_by_finite_differences() -> None:
    h = 1000.0 * L_KM / 10
    x, y = plane(64, h)
    water = np.ones(x.shape, dtype=bool)
    u, v = perturbation_velocity(x, y, water, Perturbation(0.2, L_KM), np.random.default_rng(0))
    u, v = u[0], v[0]
    # centred differences in metres: axis 1 is x, axis 0 is y
    div = np.gradient(u, h, axis=1) + np.gradient(v, h, axis=0)
    vort = np.gradient(v, h, axis=1) - np.gradient(u, h, axis=0)
    inner = (slice(2, -2), slice(2, -2))
    ratio = np.sqrt(np.mean(div[inner] ** 2)) / np.sqrt(np.mean(vort[inner] ** 2))
    assert ratio < 0.01  # a rotational field, no sources or sinks (~1e-3: the differences' error)


def test_net_flux_through_closed_boxes_vanishes() -> None:
    """The outflow through the boundary of boxes of 10 x 10 cells (trapezoid on the faces)."""
    h = 1000.0 * L_KM / 8
    x, y = plane(41, h)
    u, v = perturbation_velocity(x, y, np.ones(x.shape, bool), Perturbation(0.1, L_KM), np.random.default_rng(5))
    u, v = u[0], v[0]
    fluxes, scale = [], []
    for i0 in range(0, 30, 10):
        for j0 in range(0, 30, 10):
            i1, j1 = i0 + 10, j0 + 10
            east = np.trapezoid(u[i0 : i1 + 1, j1], dx=h) - np.trapezoid(u[i0 : i1 + 1, j0], dx=h)
            north = np.trapezoid(v[i1, j0 : j1 + 1], dx=h) - np.trapezoid(v[i0, j0 : j1 + 1], dx=h)
            fluxes.append(east + north)
            scale.append(
                np.trapezoid(np.abs(u[i0 : i1 + 1, j1]), dx=h) + np.trapezoid(np.abs(v[i1, j0 : j1 + 1]), dx=h)
            )
    assert np.max(np.abs(fluxes)) < 0.02 * np.mean(scale)


@pytest.mark.parametrize("amplitude", [0.05, 0.3])
def test_rms_speed_over_the_water_is_the_amplitude(amplitude: float) -> None:
    x, y = plane(50, 3000.0)
    rng = np.random.default_rng(1)
    water = rng.random(x.shape) < 0.6
    u, v = perturbation_velocity(x, y, water, Perturbation(amplitude, 25.0), rng)
    rms = np.sqrt(np.mean(u[0][water] ** 2 + v[0][water] ** 2))
    assert rms == pytest.approx(amplitude, rel=1e-12)


def test_correlation_length() -> None:
    """Pooled sample correlation of the velocity at separations r along both axes against the
    Gaussian streamfunction's ``(1 - r^2 / 2L^2) exp(-r^2 / 2L^2)``; a field of twice the length
    scale is told apart."""
    h = 1000.0 * L_KM / 4
    x, y = plane(48, h)
    water = np.ones(x.shape, dtype=bool)
    lags = np.array([2, 4, 6, 8])  # r = 0.5 L, L, 1.5 L, 2 L

    def measured(length_km: float, draws: int) -> np.ndarray:
        num = np.zeros(lags.size)
        den = 0.0
        for seed in range(draws):
            u, v = perturbation_velocity(x, y, water, Perturbation(0.1, length_km), np.random.default_rng(seed))
            u, v = u[0], v[0]
            den += np.sum(u * u + v * v)
            for i, lag in enumerate(lags):
                a = np.sum(u[:, :-lag] * u[:, lag:] + v[:, :-lag] * v[:, lag:]) / u[:, :-lag].size
                b = np.sum(u[:-lag] * u[lag:] + v[:-lag] * v[lag:]) / u[:-lag].size
                num[i] += 0.5 * (a + b) * u.size
        return num / den

    r = lags * h / (1000.0 * L_KM)
    expected = (1 - r**2 / 2) * np.exp(-(r**2) / 2)
    got = measured(L_KM, 24)
    assert np.allclose(got, expected, atol=0.06), (got, expected)
    assert got[2] < 0.0  # past sqrt(2) L the flow has turned round
    wide = measured(2 * L_KM, 6)
    assert wide[1] > expected[1] + 0.3  # twice the length: far more correlated at r = L


def test_persistent_or_correlated_in_time() -> None:
    x, y = plane(20, 7000.0)
    water = np.ones(x.shape, dtype=bool)
    hours = np.array([0.0, 6.0, 12.0, 24.0])
    same_u, _ = perturbation_velocity(x, y, water, Perturbation(0.1, 20.0), np.random.default_rng(2), 3600 * hours)
    assert same_u.shape == (4, 20, 20)
    assert np.array_equal(same_u[0], same_u[3])  # no correlation time: one persistent error
    tau = 12.0
    corr = np.zeros(3)
    for seed in range(40):
        u, v = perturbation_velocity(
            x, y, water, Perturbation(0.1, 20.0, correlation_h=tau), np.random.default_rng(seed), 3600 * hours
        )
        for i, t in enumerate((1, 2, 3)):
            corr[i] += np.sum(u[0] * u[t] + v[0] * v[t]) / np.sqrt(
                np.sum(u[0] ** 2 + v[0] ** 2) * np.sum(u[t] ** 2 + v[t] ** 2)
            )
    corr /= 40
    assert np.allclose(corr, np.exp(-hours[1:] / tau), atol=0.08), corr


def test_bad_perturbation_is_refused() -> None:
    with pytest.raises(ValueError, match="amplitude"):
        Perturbation(-0.1, 10.0)
    with pytest.raises(ValueError, match="length scale"):
        Perturbation(0.1, 0.0)
    with pytest.raises(ValueError, match="correlation time"):
        Perturbation(0.1, 10.0, correlation_h=0.0)
