"""LocalizeOptions checks its fields once, naming the bad one; localize() is its three steps."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from driftloc.analysis import Groups
from driftloc.cellmap import Chain
from driftloc.cli import main
from driftloc.hmm import CompassHMM, LocalizeOptions, decode, fix_weights, forward_backward, localize, summarise
from tests.hmm.models import make_log, simulate


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"start": "everywhere"}, "LocalizeOptions.start"),
        ({"end": "maybe"}, "LocalizeOptions.end: unknown end mode"),
        ({"validity": "ignore"}, "LocalizeOptions.validity"),
        ({"method": "fast"}, "LocalizeOptions.method"),
        ({"level": 0.0}, "LocalizeOptions.level"),
        ({"level": 1.5}, "LocalizeOptions.level"),
        ({"start_radius_km": -1.0}, "LocalizeOptions.start_radius_km"),
        ({"start_radius_km": float("nan")}, "LocalizeOptions.start_radius_km"),
        ({"start_ring": -1}, "LocalizeOptions.start_ring"),
        ({"start_ring": 1.5}, "LocalizeOptions.start_ring"),
        ({"start_radius_km": 2.0, "start_ring": 1}, "start_radius_km or start_ring, not both"),
        ({"end_sigma_km": 0.0}, "LocalizeOptions.end_sigma_km"),
        ({"end_radius_km": -0.1}, "LocalizeOptions.end_radius_km"),
        ({"max_offset_km": 0.0}, "LocalizeOptions.max_offset_km"),
        ({"compass_sigma_deg": -5.0}, "LocalizeOptions.compass_sigma_deg"),
        ({"threads": 0}, "LocalizeOptions.threads"),
    ],
)
def test_a_bad_option_is_refused_naming_its_field(fields: dict[str, Any], named: str) -> None:
    with pytest.raises(ValueError, match=named.replace(".", r"\.")):
        LocalizeOptions(**fields)


def test_good_options_are_kept_as_given() -> None:
    opts = LocalizeOptions(start="neighbourhood", start_ring=np.int64(2), level=np.float64(0.5), threads=2)
    assert (opts.start_ring, opts.level, opts.threads) == (2, 0.5, 2)
    assert LocalizeOptions() == LocalizeOptions(end="fix", level=0.9)  # frozen values, comparable


def test_the_cli_names_a_bad_option_before_reading_anything(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["localize", "--model", "no-such-model", "--log", "no-such-log", "--radius-km", "-1"])
    assert code == 2
    assert "start_radius_km" in capsys.readouterr().err


def test_the_steps_compose_to_localize(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    """fix_weights -> decode -> summarise is localize(); decode's likelihood and final marginal
    are those of forward_backward on the same start and end weights."""
    chain, groups, hmm = wcofs
    path, obs = simulate(chain, 900, 10, seed=4)
    log = make_log(chain, path, obs)
    options = LocalizeOptions(end="soft", end_sigma_km=5.0, region_cells=True)
    fixes = fix_weights(chain.grid, log, options)
    assert fixes.start.shape == (chain.n,) and fixes.end_log is not None
    decoded = decode(hmm, log, fixes, options)
    post = forward_backward(hmm, obs, fixes.start, end_log=fixes.end_log)
    assert decoded.log_likelihood == pytest.approx(post.log_likelihood, rel=1e-12)
    np.testing.assert_allclose(decoded.final, post.final, rtol=1e-10, atol=1e-300)
    assert decoded.end_fix is not None and decoded.end_fix.reachable
    track = summarise(log, decoded, options, groups=groups)
    assert track.to_geojson() == localize(hmm, log, options, groups=groups).to_geojson()
    assert track.credible.cells is not None and len(track.credible.cells) == obs.size + 1
