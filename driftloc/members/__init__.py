"""Forecast error inside the model: K member chains over the same cells
(:mod:`~driftloc.members.ensemble`), perturbed currents (:mod:`~driftloc.members.perturb`), and
localization exact over the member (:mod:`~driftloc.members.mixture`: a mixture over persistent
members; :mod:`~driftloc.members.switching`: a member that switches slowly)."""

from driftloc.members.ensemble import (
    Members,
    chain_settings,
    ensemble_members,
    lagged_layers,
    lagged_members,
    layer_of_chain,
    members_of,
    perturbed_members,
    perturbed_members_of_chain,
)
from driftloc.members.perturb import Perturbation, perturbation_velocity, perturbed_layer

__all__ = [
    "Members",
    "Perturbation",
    "chain_settings",
    "ensemble_members",
    "lagged_layers",
    "lagged_members",
    "layer_of_chain",
    "members_of",
    "perturbation_velocity",
    "perturbed_layer",
    "perturbed_members",
    "perturbed_members_of_chain",
]
