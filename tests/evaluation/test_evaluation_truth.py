"""Truth generators: the built-in oceans and compass, and new ones plugged in through a Setting."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from driftloc.compass import move_direction
from driftloc.evaluation import EvaluationConfig, run_evaluation
from driftloc.evaluation.methods import Estimate, Method, MethodContext
from driftloc.evaluation.truth import (
    SETTINGS,
    SectorCompass,
    Setting,
    TruthContext,
    chain_ocean,
    model_field_ocean,
    sector_compass,
)
from driftloc.evaluation.truth.oceans import layer_detail
from driftloc.flow import GridField
from driftloc.hmm import Emission
from driftloc.log import CompassLog
from driftloc.simulate import DEFAULT_START_TIME, TrueTrack


def test_builtin_settings_keep_their_seed_codes():
    """The codes pick every setting's drifters: renumbering one changes every published run."""
    assert {s.name: s.code for s in SETTINGS.values()} == {
        "heading": 5,
        "heading-mismatch": 6,
        "chain": 1,
        "rk4": 2,
        "rk4-perturbed": 3,
        "rk4-layer": 4,
        "rk4-forecast": 7,
        "later-day": 8,
    }


def _context(model, **cfg) -> TruthContext:
    chain = model.chain
    return TruthContext(chain, GridField.from_chain(chain), None, EvaluationConfig(**cfg), DEFAULT_START_TIME)


def test_sector_compass_reads_the_cell_moves(tiny_model):
    ctx = _context(tiny_model)
    track = chain_ocean(ctx).drift(40, 25, np.random.default_rng(0))
    exact = SectorCompass(tiny_model.chain.grid, Emission(q=1.0, p_idle=0.0, floor=0.0, q_idle=1.0))
    log = exact.read(track, np.random.default_rng(1))
    np.testing.assert_array_equal(
        log.observations, move_direction(tiny_model.chain.grid, track.cells[:-1], track.cells[1:])
    )
    assert (log.start.lon, log.start.lat) == (track.lon[0], track.lat[0])
    assert (log.end.lon, log.end.lat) == (track.lon[-1], track.lat[-1])
    assert log.interval_s == tiny_model.chain.dt
    # the default compass is noisy with the configuration's accuracy
    noisy = sector_compass(_context(tiny_model, compass_q=0.5)).read(track, np.random.default_rng(1))
    assert noisy.n_steps == 25 and not np.array_equal(noisy.observations, log.observations)


@dataclass(eq=False)
class IdleCompass:
    """A compass that always reads idle and remembers what it read."""

    tracks: list[TrueTrack] = field(default_factory=list)
    logs: list[CompassLog] = field(default_factory=list)

    def read(self, track: TrueTrack, rng: np.random.Generator) -> CompassLog:
        self.tracks.append(track)
        self.logs.append(track.compass_log(np.full(track.n_steps, 8), "idle", end=True))
        return self.logs[-1]


def test_a_new_compass_plugs_in_and_its_logs_reach_the_methods(tiny_model):
    compass = IdleCompass()
    seen: list[CompassLog] = []

    def watch(ctx: MethodContext):
        def estimate(log: CompassLog, rng: np.random.Generator) -> Estimate:
            seen.append(log)
            return Estimate(lon=np.full(log.n_steps + 1, log.start.lon), lat=np.full(log.n_steps + 1, log.start.lat))

        return estimate

    # the rk4 ocean with rk4's seed code: the same true drifters, read by another compass
    idle = Setting(
        "rk4-idle", SETTINGS["rk4"].code, "rk4 read by an idle compass", model_field_ocean, lambda c: compass
    )
    methods = ("hmm", "dead_reckoning", "watch")
    cfg = EvaluationConfig.quick(truth=("rk4", "rk4-idle"), methods=methods, experiments=("length",), particles=20)
    rep = run_evaluation(tiny_model, config=cfg, progress=False, plugins=[idle, Method("watch", "watch", watch)])
    runs = rep.select(setting="rk4-idle", method="hmm")
    assert len(compass.logs) == len(runs) == cfg.runs * len(cfg.steps)
    assert seen[-len(runs) :] == compass.logs  # the methods saw exactly the compass's logs
    assert all(set(log.compass) == {"idle"} for log in compass.logs)
    same = rep.select(setting="rk4", method="hmm")
    assert [(r.start_cell, r.end_cell, r.travel_km) for r in runs] == [
        (r.start_cell, r.end_cell, r.travel_km) for r in same
    ]
    # dead reckoning ignores the compass; the HMM does not
    dr = [r.final_km for r in rep.select(setting="rk4-idle", method="dead_reckoning")]
    assert dr == [r.final_km for r in rep.select(setting="rk4", method="dead_reckoning")]
    assert [r.final_km for r in runs] != [r.final_km for r in same]
    assert "rk4-idle: rk4 read by an idle compass" in "\n".join(f"{s}: {rep.description(s)}" for s in rep.settings())


@dataclass(frozen=True, eq=False)
class StillOcean:
    """An ocean that does not move: the drifter stays at its start cell's centre."""

    ctx: TruthContext
    detail: str = "no current"

    def drift(self, start_cell: int, steps: int, rng: np.random.Generator) -> TrueTrack:
        g = self.ctx.chain.grid
        cells = np.full(steps + 1, start_cell, dtype=np.int64)
        return TrueTrack(
            lon=g.lon[cells],
            lat=g.lat[cells],
            x=g.x[cells],
            y=g.y[cells],
            cells=cells,
            interval_s=self.ctx.chain.dt,
            start_time=self.ctx.start_time,
        )


def test_a_new_ocean_plugs_in(tiny_model):
    still = Setting("still", 901, "a still ocean", StillOcean, sector_compass)
    cfg = EvaluationConfig.quick(truth=("still",), particles=20)
    rep = run_evaluation(tiny_model, config=cfg, progress=False, plugins=[still])
    assert rep.settings() == ["still"] and len(rep.records) > 0
    assert all(r.travel_km == 0.0 and r.end_cell == r.start_cell for r in rep.records)
    assert rep.model_info["truth_details"] == {"still": "no current"}
    # the straight line between two equal fixes is exact
    assert all(r.final_km < 1e-6 and r.summed_km < 1e-6 for r in rep.select(method="straight_line"))


def test_layer_ocean_needs_a_layer_and_says_which_record(tiny_model, wcofs_layer, wcofs_chain):
    with pytest.raises(ValueError, match="rk4-layer.*truth_layer"):
        run_evaluation(tiny_model, EvaluationConfig(runs=1, steps=(3,), truth="rk4-layer"), progress=False)
    # the model is built from record 0 of the sample: record 0 differs by nothing, 3 h later by something
    same = layer_detail(wcofs_layer, 0, wcofs_chain, 0)
    assert "record 0" in same and "+0 h" in same and "median difference 0.00 m/s" in same
    later = layer_detail(wcofs_layer, 3, wcofs_chain, 0)
    assert "record 3" in later and "+3 h" in later and "median difference 0.00 m/s" not in later


def _east_then_west():
    """Hourly records of a uniform current, 1 km cells: 3 cells per 12 h east for a day, then west."""
    from driftloc.fields import regular_layer

    t = np.arange(49, dtype=np.float64)
    u = (np.sign(24.0 - t) * 3000.0 / 43200.0)[:, None, None] * np.ones((49, 9, 60))
    times = np.datetime64("2024-01-01T00:00:00", "s") + (t * 3600).astype("timedelta64[s]")
    return regular_layer(u, np.zeros_like(u), 1000.0, times=times, name="east-then-west")


def test_forecast_ocean_drifts_through_the_records_in_time():
    from driftloc.cellmap import build_chain
    from driftloc.evaluation.truth import forecast_ocean, layer_ocean
    from driftloc.model import make_model

    layer = _east_then_west()
    model = make_model(build_chain(layer, dt=43200.0, time_varying=True, littoral=0), name="ew")
    chain = model.chain
    start = DEFAULT_START_TIME.replace(year=2024, month=1, day=1)
    cfg = EvaluationConfig(steps=(4,), diffusivity=0.0, experiments=("length",))
    ctx = TruthContext(chain, GridField.from_chain(chain), layer, cfg, start)
    cell = int(chain.grid.id_map[4, 30])
    track = forecast_ocean(ctx).drift(cell, 4, np.random.default_rng(0))
    ix = chain.grid.ix[track.cells]
    assert ix[2] - ix[0] == 6 and abs(int(ix[4]) - int(ix[0])) <= 1  # out and back
    frozen = layer_ocean(ctx).drift(cell, 4, np.random.default_rng(0))  # record 0 frozen: east all along
    assert chain.grid.ix[frozen.cells[-1]] - ix[0] == 12
    with pytest.raises(ValueError, match="do not cover the drifts"):
        forecast_ocean(TruthContext(chain, ctx.model_field, layer, EvaluationConfig(steps=(4,)), start))  # 50
    with pytest.raises(ValueError, match="needs several records"):
        forecast_ocean(TruthContext(chain, ctx.model_field, layer.select_record(0), cfg, start))
    # the whole evaluation: the time-varying model follows its own time-varying ocean
    cfg = EvaluationConfig.quick(
        truth=("rk4-forecast",), steps=(2, 4), region_steps=4, start_steps=4, methods=("hmm", "dead_reckoning")
    )
    rep = run_evaluation(model, config=cfg, truth_layer=layer, progress=False)
    assert rep.settings() == ["rk4-forecast"]
    # the truth has the model's open edges: drifters carried out of the 60 cells are drawn again
    assert rep.model_info["redrawn"]["left_domain"] > 0
    assert all(0 <= r.end_cell < chain.n for r in rep.records)
    hmm = np.median([r.final_km for r in rep.select(method="hmm", experiment="length")])
    assert hmm < 3.0  # a few cells at most, on drifts of up to 6 km each way


def test_later_day_drifts_through_a_later_day_than_the_model():
    """later-day: the model is frozen from the first (eastward) day; the truth starts
    truth_offset_h later and drifts through the westward day, and its log says so."""
    from datetime import timedelta

    from driftloc.cellmap import build_chain
    from driftloc.evaluation.truth import later_ocean
    from driftloc.model import make_model

    layer = _east_then_west()
    model = make_model(build_chain(layer.select_record(0), dt=43200.0, littoral=0), name="ew-frozen")
    chain = model.chain
    start = DEFAULT_START_TIME.replace(year=2024, month=1, day=1)
    cfg = EvaluationConfig(steps=(2,), diffusivity=0.0, experiments=("length",), truth_offset_h=24.0)
    ctx = TruthContext(chain, GridField.from_chain(chain), layer, cfg, start)
    ocean = later_ocean(ctx)
    assert "24 h after the model's time" in ocean.detail
    cell = int(chain.grid.id_map[4, 30])
    track = ocean.drift(cell, 2, np.random.default_rng(0))
    ix = chain.grid.ix[track.cells]
    assert ix[-1] - ix[0] == -6  # west: the second day, not the model's eastward first
    assert track.start_time == start + timedelta(hours=24)
    log = SETTINGS["later-day"].compass(ctx).read(track, np.random.default_rng(1))
    assert log.start_time == start + timedelta(hours=24)
    with pytest.raises(ValueError, match="do not cover the drifts"):  # 24 h + 2 x 12 h > the 48 h of records
        later_ocean(
            TruthContext(chain, ctx.model_field, layer, EvaluationConfig(steps=(3,), experiments=("length",)), start)
        )
    with pytest.raises(ValueError, match="truth_offset_h"):
        EvaluationConfig(truth_offset_h=-1.0)
    cfg = EvaluationConfig.quick(
        truth=("later-day",), steps=(2,), experiments=("length",), methods=("hmm", "dead_reckoning")
    )
    rep = run_evaluation(model, config=cfg, truth_layer=layer, progress=False)
    assert rep.settings() == ["later-day"]
    # dead reckoning through the model's eastward field misses the westward truth by 12 cells
    dr = np.median([r.final_km for r in rep.select(method="dead_reckoning")])
    assert dr > 8.0
