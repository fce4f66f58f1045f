"""ROMS forecasts read from where they live: OPeNDAP (a local pydap server), HTTP and S3 (moto)
URLs of NetCDF files, fetched into the cache with their checksum and re-used while unchanged."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fsspec")
pytest.importorskip("s3fs")

from driftloc.build import build_model  # noqa: E402
from driftloc.errors import RomsError  # noqa: E402
from driftloc.roms import expand_sources, read_layer  # noqa: E402
from driftloc.roms.remote import fetch, is_opendap, opendap_digest  # noqa: E402
from tests.support.dataservers import (  # noqa: E402
    SAMPLE,
    dap_ready_sample,
    http_file_server,
    moto_s3,
    ofs_key,
    public_bucket,
    pydap_server,
    s3_client,
)


def _same_layer(a, b) -> None:
    assert a.u.shape == b.u.shape
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.land, b.land)
    np.testing.assert_allclose(a.u, b.u, equal_nan=True, rtol=0, atol=0)
    np.testing.assert_allclose(a.v, b.v, equal_nan=True, rtol=0, atol=0)


@pytest.fixture(scope="module")
def dap(tmp_path_factory):
    data = tmp_path_factory.mktemp("dap")
    local = dap_ready_sample(data / "WCOFS_subset.nc")
    with pydap_server(data) as base:
        yield base + "/WCOFS_subset.nc", local


def test_opendap_url_reads_the_records_the_file_holds(dap):
    url, local = dap
    assert is_opendap(url)
    remote = read_layer(url)
    assert remote.source == url
    _same_layer(remote, read_layer(local))


def test_build_cli_accepts_an_opendap_url(dap, tmp_path, monkeypatch, capsys):
    from driftloc.cli import main

    url, _ = dap
    out = tmp_path / "m"
    monkeypatch.setenv("DRIFTLOC_CACHE_DIR", str(tmp_path / "cache"))
    code = main(["build", "--roms", url, "--out", str(out), "--json"])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert Path(json.loads(printed.out)["path"]) == out
    meta = json.loads((out / "model.json").read_text())["meta"]
    assert meta["source"] == "WCOFS_subset.nc" and meta["name"] == "WCOFS_subset-0m"
    assert meta["source_sha256"] == opendap_digest(url)
    assert meta["valid_from"].startswith("2024-10-17T01:00")
    assert not (tmp_path / "cache").exists(), "an OPeNDAP dataset is read remotely, not downloaded"


def test_build_from_an_http_url_records_the_file_checksum(http_dir, tmp_path, monkeypatch):
    base, _ = http_dir
    monkeypatch.setenv("DRIFTLOC_CACHE_DIR", str(tmp_path / "cache"))
    model = build_model(f"{base}/wcofs.t03z.20241017.fields.n001.nc", out=tmp_path / "m", samples=1)
    assert model.meta.source == "wcofs.t03z.20241017.fields.n001.nc"
    assert model.meta.source_sha256 == hashlib.sha256(SAMPLE.read_bytes()).hexdigest()


def test_urls_are_not_paths():
    url = "s3://noaa-nos-ofs-pds/wcofs/netcdf/2025/01/02/wcofs.t03z.20250102.fields.n001.nc"
    assert expand_sources([url, "https://example.org/a//b.nc", url]) == [url, "https://example.org/a//b.nc"]


@pytest.fixture()
def http_dir(tmp_path):
    data = tmp_path / "www"
    data.mkdir()
    (data / "wcofs.t03z.20241017.fields.n001.nc").write_bytes(SAMPLE.read_bytes())
    with http_file_server(data) as base:
        yield base, data


def test_http_file_is_cached_with_its_checksum_and_reused(http_dir, tmp_path):
    base, data = http_dir
    url = f"{base}/wcofs.t03z.20241017.fields.n001.nc"
    cache = tmp_path / "cache"
    assert not is_opendap(url)
    first = fetch(url, cache=cache)
    assert first.path.name == "wcofs.t03z.20241017.fields.n001.nc"  # the cycle stays in the name
    assert first.sha256 == hashlib.sha256(SAMPLE.read_bytes()).hexdigest()
    stamp = first.path.stat().st_mtime_ns
    again = fetch(url, cache=cache)
    assert again.path == first.path and again.path.stat().st_mtime_ns == stamp, "unchanged: not downloaded again"

    # a damaged cached copy no longer matches its checksum: fetched again
    first.path.write_bytes(b"garbage")
    repaired = fetch(url, cache=cache)
    assert repaired.sha256 == first.sha256 and repaired.path.read_bytes() == SAMPLE.read_bytes()

    # the remote file changes (new size and time): the new content replaces the old
    changed = SAMPLE.read_bytes() + b"\0" * 16
    target = data / "wcofs.t03z.20241017.fields.n001.nc"
    target.write_bytes(changed)
    os.utime(target, (stamp / 1e9 + 5, stamp / 1e9 + 5))
    newer = fetch(url, cache=cache)
    assert newer.sha256 == hashlib.sha256(changed).hexdigest()


def test_http_url_reads_like_the_local_file(http_dir, tmp_path, monkeypatch):
    base, _ = http_dir
    monkeypatch.setenv("DRIFTLOC_CACHE_DIR", str(tmp_path / "cache"))
    layer = read_layer(f"{base}/wcofs.t03z.20241017.fields.n001.nc")
    _same_layer(layer, read_layer(SAMPLE))
    with pytest.raises(RomsError, match="no such remote file"):
        fetch(f"{base}/missing.nc", cache=tmp_path / "cache")


def test_s3_url_is_read_anonymously_from_a_local_s3(tmp_path, monkeypatch):
    with moto_s3() as endpoint:
        s3 = s3_client(endpoint)
        public_bucket(s3, "ofs")
        key = ofs_key("wcofs", "20241017", 3, "n", 1)
        s3.put_object(Bucket="ofs", Key=key, Body=SAMPLE.read_bytes(), ACL="public-read")
        monkeypatch.setenv("DRIFTLOC_S3_ENDPOINT_URL", endpoint)
        monkeypatch.setenv("DRIFTLOC_CACHE_DIR", str(tmp_path / "cache"))
        layer = read_layer(f"s3://ofs/{key}")
        assert layer.source == f"s3://ofs/{key}"
        _same_layer(layer, read_layer(SAMPLE))
        cached = fetch(f"s3://ofs/{key}")
        assert cached.path.is_relative_to(tmp_path / "cache")
        with pytest.raises(RomsError, match="s3://ofs/nope.nc"):
            read_layer("s3://ofs/nope.nc")
