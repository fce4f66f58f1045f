"""Every forecast family end to end: ``driftloc build`` (README's one-line example) picks the reader
from the file and says which, the model records it, a demo-style drifter (RK4 in a perturbed field,
read by a noisy heading compass) is localized on it; the same through a local OPeNDAP server.

Real files: MET Norway Arctic-20 km (CF, projected grid) and the CROCO Benguela pair
(tests/data/README.md). The CROCO run is at rest in record 0, so its model is built at record 1.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from driftloc.cli import main
from driftloc.model import load_model

DATA = Path(__file__).resolve().parent / "data"
ARCTIC = DATA / "cf_grid" / "Arctic20_1to5Feb_2016_top100m.nc"
HIS, GRD = DATA / "croco" / "croco_his.nc", DATA / "croco" / "croco_grd.nc"
ORIGIN = "2000-01-01T00:00:00"

ROOT = Path(__file__).resolve().parents[1]


def _readme_builds() -> dict[str, list[str]]:
    """README's one-line ``driftloc build`` examples on the shipped test files, by reader family
    (the arguments after ``build``, paths made absolute, ``--out`` left for the test)."""
    import shlex

    out = {}
    for line in (ROOT / "README.md").read_text().splitlines():
        if not line.startswith("driftloc build --roms tests/data/"):
            continue
        args = shlex.split(line.split("#", 1)[0])[2:]
        k = args.index("--out")
        args = args[:k] + args[k + 2 :]
        args = [str(ROOT / a) if a.startswith("tests/data/") else a for a in args]
        out["croco" if "--grid" in args else "cf"] = args
    return out


#: README's one-line build examples, one per family
FAMILIES = _readme_builds()


def test_readme_has_a_build_line_per_family():
    assert sorted(FAMILIES) == ["cf", "croco"]


def _build(args: list[str], out: Path, capsys) -> tuple[dict, str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["build", *args, "--samples", "1", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out), captured.err


def _localize_demo_style(model, seed: int = 3):
    from driftloc.demo import _drifter
    from driftloc.evaluation.metrics import track_errors
    from driftloc.flow import GridField
    from driftloc.hmm import localize

    rng = np.random.default_rng(seed)
    field = GridField.from_chain(model.chain)
    truth, log = _drifter(model, field, 8, 0.02, rng, 0)
    track = localize(model.chain, log, groups=model.groups)
    return truth, track, track_errors(truth.lon, truth.lat, track.lon, track.lat)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_build_picks_the_reader_and_a_drifter_is_localized(family, tmp_path, capsys):
    summary, err = _build(FAMILIES[family], tmp_path / family, capsys)
    assert f"reader {family} (" in err, err
    model = load_model(summary["path"])
    assert model.meta.forecast["reader"] == family
    assert model.meta.forecast["velocity"] == "u/v"
    if family == "croco":
        assert model.meta.forecast["grid_file"] == "croco_grd.nc"
        assert model.meta.valid_from.startswith("2000-01-04")
    else:
        assert model.meta.forecast["grid"] == "projected" and model.meta.valid_from.startswith("2016-02-01T12")
    truth, track, errors = _localize_demo_style(model)
    assert track.n_points == truth.lon.size
    size_km = float(np.median(np.sqrt(model.chain.grid.dx * model.chain.grid.dy))) / 1000.0
    # with the surfacing fix the track ends in the fix's cell neighbourhood
    assert errors.final_km < 2.0 * size_km, (errors, size_km)


def test_reader_option_overrides_detection(tmp_path, capsys):
    code = main(["build", "--roms", str(ARCTIC), "--reader", "roms", "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err
    assert code == 2 and "missing 'lon_rho'" in err
    code = main(["build", "--roms", str(ARCTIC), "--reader", "nemo", "--out", str(tmp_path / "m")])
    assert code == 2 and "unknown reader 'nemo'; readers: croco, roms, cf" in capsys.readouterr().err


def test_croco_build_without_time_origin_names_the_option(tmp_path, capsys):
    code = main(["build", "--roms", str(HIS), "--out", str(tmp_path / "m")])
    assert code == 2 and "--time-origin" in capsys.readouterr().err


def _dap_copy(src: Path, dest: Path) -> Path:
    """``src`` as pydap 3.5 can serve it: its server fails on scalar variables and its DAS
    output of long or duplicated global attributes is rejected by netCDF-C
    (docs/model.md), so scalars become 1-element variables (CROCO's hc and Vtransform are also
    global attributes, which the reader uses) and only short global attributes are kept."""
    with xr.open_dataset(src, decode_times=False) as ds:
        ds = ds.load()
    keep = ("Conventions", "title", "type", "institution", "hc", "Vtransform")
    ds.attrs = {k: v for k, v in ds.attrs.items() if k in keep and k not in ds.variables}
    for name in [n for n in ds.variables if ds[n].ndim == 0]:
        var = ds[name]
        ds = ds.drop_vars(name)
        if name not in ("hc", "Vtransform"):
            ds[name] = (("one",), np.zeros(1, dtype="i4"), dict(var.attrs))
    ds.to_netcdf(dest)
    return dest


@pytest.fixture(scope="module")
def dap(tmp_path_factory):
    from tests.support.dataservers import pydap_server

    data = tmp_path_factory.mktemp("dap")
    for src in (ARCTIC, HIS, GRD):
        _dap_copy(src, data / src.name)
    with pydap_server(data) as base:
        yield base


def test_every_family_builds_through_opendap(dap, tmp_path, capsys):
    from driftloc.readers import read_layer

    for family, args in FAMILIES.items():
        remote = [a.replace(str(DATA / ("cf_grid" if family == "cf" else "croco")), dap) for a in args]
        assert remote != args
        summary, err = _build(remote, tmp_path / family, capsys)
        assert f"reader {family} (" in err
        model = load_model(summary["path"])
        truth, track, errors = _localize_demo_style(model)
        assert track.n_points == truth.lon.size
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        remote = read_layer(f"{dap}/{ARCTIC.name}", depth=10.0)
        local = read_layer(ARCTIC, depth=10.0)
    # pydap's DAS prints scale_factor with 6 digits: 0.000305222 for 0.00030522235 (1e-6 relative)
    np.testing.assert_allclose(remote.u, local.u, rtol=1e-5, atol=1e-7, equal_nan=True)
    np.testing.assert_array_equal(remote.land, local.land)
