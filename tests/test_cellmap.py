"""Cell mapping: perfect images, row sums (property-based), rules and boundary handling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driftloc import fields
from driftloc.analysis import analyze
from driftloc.cellmap import RULES, build_chain, grid_from_layer, perfect_images
from tests.support.hypothesis_profiles import examples


def test_perfect_image_of_uniform_drift_is_the_shifted_cell():
    layer = fields.uniform_drift(ny=10, nx=20, u=0.5, v=0.0, cell_m=1000.0)
    grid = grid_from_layer(layer, littoral=0)
    img = perfect_images(grid, layer, 0, dt=4000.0, edges="closed")[:, 0]  # 2 km east = 2 cells, snapped
    ix_img = grid.ix[img]
    expected = np.minimum(grid.ix + 2, 19)
    assert (ix_img == expected).all()
    assert (grid.iy[img] == grid.iy).all()


def test_curvilinear_nearest_cell_uses_metres(wcofs_layer):
    grid = grid_from_layer(wcofs_layer)
    img = perfect_images(grid, wcofs_layer, 0, dt=1.0)[:, 0]  # 1 s: no cell moves
    assert (img == np.arange(grid.n)).all()


@settings(max_examples=examples(40), deadline=None)
@given(
    seed=st.integers(0, 10_000),
    r=st.floats(0.0, 1.0),
    rule=st.sampled_from(RULES),
    boundary=st.sampled_from(["flow", "uniform"]),
    samples=st.integers(1, 4),
    dt=st.floats(60.0, 86400.0),
    edges=st.sampled_from(["open", "closed"]),
    integrator=st.sampled_from(["rk4", "euler"]),
)
def test_rows_sum_to_one_minus_the_exit(seed, r, rule, boundary, samples, dt, edges, integrator):
    rng = np.random.default_rng(seed)
    ny, nx = rng.integers(3, 12, size=2)
    u = rng.normal(0, 0.3, (ny, nx))
    v = rng.normal(0, 0.3, (ny, nx))
    land = rng.random((ny, nx)) < 0.2
    land[0, 0] = False
    layer = fields.regular_layer(u, v, 2000.0, land=land)
    chain = build_chain(
        layer, dt=dt, r=r, rule=rule, boundary=boundary, samples=samples, littoral=0, edges=edges, integrator=integrator
    )
    P = chain.P[0]
    exit_p = chain.exit_probability(0)
    assert P.shape == (chain.n, chain.n) and exit_p.shape == (chain.n,) and exit_p.dtype == np.float64
    np.testing.assert_allclose(np.asarray(P.sum(axis=1)).ravel(), 1.0 - exit_p, atol=1e-12)
    assert (P.data >= 0).all() and ((exit_p >= 0) & (exit_p <= 1)).all()
    if edges == "closed":
        assert not exit_p.any()
    else:
        # only cells that can reach the grid's edge within one step (or touch it, uniform rule) leak
        reach = np.hypot(u, v).max() * dt / 2000.0 + 1.5
        ny_, nx_ = chain.grid.shape
        dist = np.minimum.reduce([chain.grid.iy, ny_ - 1 - chain.grid.iy, chain.grid.ix, nx_ - 1 - chain.grid.ix])
        assert not exit_p[dist > reach].any()
    # only neighbours of the source (literal) or of images can be reached: at most 9 * samples^2
    assert np.diff(P.indptr).max() <= 9 * samples**2 + 9


def test_literal_rule_merges_every_water_body_into_one_class(wcofs_layer):
    chain = build_chain(wcofs_layer, dt=43200, rule="neighbors", edges="closed")
    g = analyze(chain.P[0])
    assert g.n_attractors == 1 and not g.transient_groups


def test_structure_preserving_rules_find_several_attractors_on_the_real_sample(wcofs_layer):
    # the configurations docs/model.md tabulates: Euler sampling at 12 h, RK4 flow map at 24 h
    for integrator, dt in (("euler", 43200.0), ("rk4", 86400.0)):
        g = analyze(build_chain(wcofs_layer.select_record(0), dt=dt, integrator=integrator).P[0])
        assert g.n_attractors >= 2, integrator
        assert any(t.kind == "boundary" for t in g.transient_groups), integrator


def test_rk4_flow_map_follows_curved_flow():
    # solid-body rotation, a quarter turn per dt: the flow map stays on the circle, Euler leaves it
    layer = fields.vortex(ny=41, nx=41, omega=2e-5, cell_m=1000.0)
    dt = (np.pi / 2) / 2e-5
    grid = grid_from_layer(layer, littoral=0)
    start = grid.id_map[20, 30]  # 10 km east of the centre
    radius = {}
    for integrator in ("rk4", "euler"):
        chain = build_chain(layer, dt=dt, r=1.0, rule="image", integrator=integrator, substep_s=600.0, littoral=0)
        img = int(chain.P[0][start].indices[np.argmax(chain.P[0][start].data)])
        radius[integrator] = np.hypot(grid.x[img], grid.y[img])
        if integrator == "rk4":
            assert (grid.iy[img], grid.ix[img]) == (30, 20)  # a quarter turn counter-clockwise: north
    assert abs(radius["rk4"] - 10_000) <= 1000 < radius["euler"] - 10_000


def test_uniform_boundary_rule_spreads_boundary_cells():
    layer = fields.uniform_drift(ny=6, nx=6, u=0.3)
    closed = build_chain(layer, dt=3600, boundary="uniform", littoral=0, edges="closed")
    corner = closed.grid.id_map[0, 0]
    # a corner touches 3 water cells and itself: 1/4 each
    P = closed.P[0].toarray()
    np.testing.assert_allclose(np.sort(P[corner][P[corner] > 0]), [0.25] * 4)
    # open edges: the 5 slots beyond the grid's edge are "outside": 1/9 each stays, 5/9 leaves
    opened = build_chain(layer, dt=3600, boundary="uniform", littoral=0, edges="open")
    P = opened.P[0].toarray()
    np.testing.assert_allclose(np.sort(P[corner][P[corner] > 0]), [1 / 9] * 4)
    assert opened.exit_probability(0)[corner] == pytest.approx(5 / 9)
    edge = opened.grid.id_map[0, 3]  # 3 slots beyond the edge
    assert opened.exit_probability(0)[edge] == pytest.approx(3 / 9)


def test_time_varying_chain_has_one_matrix_per_step():
    # 4 hourly records span 3 h: three 1 h steps, each between two records
    layer = fields.double_gyre(n_records=4, eps=0.3, period_s=6 * 3600.0, record_s=3600.0)
    chain = build_chain(layer, dt=3600, time_varying=True, littoral=0)
    assert len(chain.P) == 3 and chain.time_varying
    np.testing.assert_array_equal(chain.times, layer.times[:3])
    assert chain.covers == (layer.times[0], layer.times[3])
    assert (chain.P[0] != chain.P[1]).nnz > 0
    assert chain.transition(5, start_record=1) is chain.P[2]
    # 2 h steps over the same records: one step, whose velocity is the step's time mean
    two = build_chain(layer, dt=7200, time_varying=True, littoral=0)
    assert len(two.P) == 1
    mean = (0.5 * layer.u[0] + layer.u[1] + 0.5 * layer.u[2]) / 2
    np.testing.assert_allclose(two.u[0], mean.ravel()[two.grid.index])


def test_bad_parameters_are_rejected():
    layer = fields.uniform_drift()
    with pytest.raises(ValueError, match="dt"):
        build_chain(layer, dt=0)
    with pytest.raises(ValueError, match="r must be"):
        build_chain(layer, dt=60, r=1.5)
    with pytest.raises(ValueError, match="unknown rule"):
        build_chain(layer, dt=60, rule="magic")


def test_rk4_flow_map_equals_euler_step_in_uniform_flow():
    layer = fields.uniform_drift(ny=12, nx=30, u=0.2, v=0.0, cell_m=1000.0)
    rk4 = build_chain(layer, dt=5000.0, integrator="rk4", littoral=0)
    euler = build_chain(layer, dt=5000.0, integrator="euler", littoral=0)
    assert (rk4.P[0] != euler.P[0]).nnz == 0
    with pytest.raises(ValueError, match="unknown integrator"):
        build_chain(layer, dt=60, integrator="leapfrog")
