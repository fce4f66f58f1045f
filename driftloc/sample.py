"""The real ROMS sample shipped with driftloc (NOAA WCOFS, Oregon shelf; see data/README.md)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SAMPLE_NAME = "WCOFS_subset.nc"
#: sha256 of the shipped file, as published with its provenance
SAMPLE_SHA256 = "6a7e5296deb88d600e390364a375ae1365815a79a86fde5745b27ced572ddbe6"
#: defaults the demo, the tests and the service use to build the sample's model
SAMPLE_DT_S = 43200.0
SAMPLE_DEPTH_M = 0.0


def sample_path() -> Path:
    """Path of the shipped WCOFS surface-current sample (4 hourly records, 2024-10-17)."""
    return Path(str(resources.files("driftloc") / "data" / SAMPLE_NAME))
