"""Shared fixtures: the shipped real ROMS sample and a model built from it."""

from __future__ import annotations

from pathlib import Path

import pytest

from driftloc.cellmap import Chain, build_chain
from driftloc.layer import Layer
from driftloc.model import Model, make_model, save_model
from driftloc.roms import read_layer
from driftloc.sample import sample_path
from tests.support import hypothesis_profiles

hypothesis_profiles.load()  # HYPOTHESIS_PROFILE: ci (default) or thorough

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def wcofs_path() -> Path:
    return sample_path()


@pytest.fixture(scope="session")
def wcofs_layer(wcofs_path: Path) -> Layer:
    return read_layer(wcofs_path)


@pytest.fixture(scope="session")
def wcofs_chain(wcofs_layer: Layer) -> Chain:
    return build_chain(wcofs_layer, dt=43200.0)


@pytest.fixture(scope="session")
def wcofs_model(wcofs_chain: Chain, tmp_path_factory: pytest.TempPathFactory) -> Model:
    out = tmp_path_factory.mktemp("models") / "wcofs"
    return save_model(make_model(wcofs_chain, name="wcofs-surface", source="WCOFS_subset.nc"), out)
