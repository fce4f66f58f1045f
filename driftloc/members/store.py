"""Members in a model artifact: the files beside the model's own chain (member 0).

Member k >= 1 is stored as its matrices ``member_KK_P_RRR.npz`` (CSR, one per step, as the
model's ``P_RRR.npz``) and one ``members.npz`` with every extra member's ``(K - 1, M, N)``
velocities and exit probabilities; ``model.json`` holds :meth:`Members.summary` under
``members``. The grid, times and build settings are the model chain's. Models without members
have none of these files and load as before.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from driftloc.cellmap import Chain
from driftloc.members.ensemble import Members
from driftloc.members.perturb import Perturbation

MEMBERS_FILE = "members.npz"


def member_matrix_file(k: int, record: int) -> str:
    return f"member_{k:02d}_P_{record:03d}.npz"


def save_members(members: Members, directory: Path) -> tuple[list[str], dict[str, Any]]:
    """Write members 1..K-1 into ``directory``; returns the file names written and the
    ``model.json`` entry."""
    names = []
    extra = members.chains[1:]
    for k, chain in enumerate(extra, start=1):
        for r, P in enumerate(chain.P):
            name = member_matrix_file(k, r)
            sp.save_npz(directory / name, sp.csr_matrix(P), compressed=True)
            names.append(name)
    if extra:
        m, n = len(members.chains[0].P), members.n
        exits = np.stack([np.stack(c.exit) if c.exit else np.zeros((m, n)) for c in extra])
        np.savez_compressed(
            directory / MEMBERS_FILE,
            u=np.stack([c.u for c in extra]),
            v=np.stack([c.v for c in extra]),
            exit=exits,
        )
        names.append(MEMBERS_FILE)
    return names, members.summary()


def load_members(directory: Path, doc: dict[str, Any], chain: Chain) -> Members:
    """The members of a saved model, member 0 being its ``chain``."""
    k = int(doc["k"])
    chains = [chain]
    if k > 1:
        with np.load(directory / MEMBERS_FILE) as arrays:
            u, v, exits = arrays["u"], arrays["v"], arrays["exit"]
        for i in range(1, k):
            mats = tuple(sp.load_npz(directory / member_matrix_file(i, r)).tocsr() for r in range(len(chain.P)))
            ex = tuple(np.asarray(e, dtype=np.float64) for e in exits[i - 1]) if chain.exit else ()
            chains.append(replace(chain, P=mats, u=u[i - 1], v=v[i - 1], exit=ex))
    pert = doc.get("perturbation")
    return Members(
        chains=tuple(chains),
        prior=np.asarray(doc["prior"], dtype=np.float64),
        source=str(doc["source"]),
        labels=tuple(doc["labels"]),
        perturbation=None if pert is None else Perturbation(**pert),
        seed=doc.get("seed"),
    )
