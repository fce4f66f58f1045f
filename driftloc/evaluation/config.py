"""What determines an evaluation: :class:`EvaluationConfig` (a frozen record of every knob, the
one way to configure :func:`~driftloc.evaluation.run_evaluation`; ``driftloc evaluate``'s flags
map onto it).

The names in :attr:`EvaluationConfig.truth` and :attr:`EvaluationConfig.methods` refer to truth
settings (:mod:`driftloc.evaluation.truth`) and methods (:mod:`driftloc.evaluation.methods`);
the runner checks them against the built-ins and any plugins it is given.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

EXPERIMENTS: tuple[str, ...] = ("length", "region", "start")
#: the built-in methods, in report order (the default of :attr:`EvaluationConfig.methods`)
METHODS: tuple[str, ...] = (
    "hmm",
    "hmm_neighbourhood",
    "hmm_uniform",
    "hmm_end",
    "hmm_mean",
    "hmm_map",
    "hmm_end_mean",
    "dead_reckoning",
    "dead_reckoning_end",
    "particle_filter",
    "particle_smoother",
    "straight_line",
)
#: the truth settings evaluated by default
DEFAULT_TRUTHS: tuple[str, ...] = ("heading", "heading-mismatch", "chain", "rk4-perturbed")
#: the settings of the headline numbers: forecast error and a compass read from the continuous
#: truth with a noise model that is not the HMM's
HEADLINE_TRUTHS: tuple[str, ...] = ("heading", "heading-mismatch")


@dataclass(frozen=True)
class EvaluationConfig:
    """Everything that determines an evaluation (units in the names or the docs).

    Attributes:
        runs: drifters per log length (experiment ``length``).
        steps: log lengths (number of compass readings) of experiment ``length``.
        region_steps, region_runs: log length and drifters per region (experiment ``region``).
        start_steps, start_runs: log length and drifters (experiment ``start``).
        truth: truth settings to evaluate (names of :class:`~driftloc.evaluation.truth.Setting`;
            like ``experiments`` and ``methods``, a sequence or one comma-separated string).
        experiments: experiments to run (subset of :data:`EXPERIMENTS`).
        seed: base seed of every run's generator.
        diffusivity: truth diffusivity K in m^2/s (``rk4*`` settings).
        perturbation: RMS speed in m/s of the ``rk4-perturbed`` perturbation.
        perturbation_km: its length scale (Gaussian smoothing standard deviation) in km.
        truth_record: record of ``truth_layer`` used by ``rk4-layer``.
        truth_offset_h: hours after the model's start time at which the drifts of ``later-day``
            start (through the records of ``truth_layer``, a series that must cover them).
        substep_s: RK4 sub-step in seconds (truth, dead reckoning, particle filter).
        boundary: ``"stop"`` or ``"reflect"`` at walls.
        particles: particle-filter particles.
        pf_diffusivity: particle-filter diffusivity in m^2/s (``None``: the chain's own spread,
            :func:`driftloc.evaluation.methods.chain_diffusivity`).
        q: the HMM's (and particle filter's) compass accuracy, :class:`~driftloc.hmm.Emission`
            ``q``.
        compass_q: the simulated sector compass's accuracy (the truth's noise of the
            ``chain``, ``rk4*`` settings).
        heading_sigma_deg, heading_bias_deg, declination_error_deg, heading_missing: the
            heading compass of setting ``heading``
            (:class:`~driftloc.evaluation.truth.headings.HeadingNoise`: wrapped normal sigma,
            constant bias, per-drifter declination error bound, share of missing readings).
        mismatch_sigma_deg, mismatch_bias_deg, mismatch_missing: the same for
            ``heading-mismatch``, a compass much worse than the HMM's ``q`` assumes.
        smoother_particles: particles of the particle smoother's backward pass (O(M^2) per step).
        ring: neighbourhood start: cells within ``ring`` grid steps of the start cell.
        end_sigma_km: soft end-fix sigma of ``hmm_end`` (``None``: one cell size).
        min_region_cells: smallest region evaluated in experiment ``region``.
        max_regions: at most this many regions (attractors first, then by size).
        start_record: chain / field record of the first interval.
        methods: methods to estimate (names of :class:`~driftloc.evaluation.methods.Method`,
            must include ``"hmm"``: the report compares the others with it).
    """

    runs: int = 50
    steps: tuple[int, ...] = (20, 40, 60, 80, 100)
    region_steps: int = 40
    region_runs: int = 20
    start_steps: int = 50
    start_runs: int = 50
    truth: tuple[str, ...] = DEFAULT_TRUTHS
    experiments: tuple[str, ...] = EXPERIMENTS
    seed: int = 0
    diffusivity: float = 10.0
    perturbation: float = 0.1
    perturbation_km: float = 25.0
    truth_record: int = 0
    truth_offset_h: float = 24.0
    substep_s: float = 3600.0
    boundary: str = "stop"
    particles: int = 1000
    pf_diffusivity: float | None = None
    q: float = 0.8
    compass_q: float = 0.8
    heading_sigma_deg: float = 20.0
    heading_bias_deg: float = 5.0
    declination_error_deg: float = 3.0
    heading_missing: float = 0.1
    mismatch_sigma_deg: float = 45.0
    mismatch_bias_deg: float = 15.0
    mismatch_missing: float = 0.25
    smoother_particles: int = 200
    ring: int = 1
    end_sigma_km: float | None = None
    min_region_cells: int = 3
    max_regions: int = 10
    start_record: int = 0
    methods: tuple[str, ...] = METHODS

    def __post_init__(self) -> None:
        for name in ("truth", "experiments", "methods"):  # a comma-separated string is its names
            names = getattr(self, name)
            if isinstance(names, str):
                names = [n.strip() for n in names.split(",") if n.strip()]
            object.__setattr__(self, name, tuple(names))
        object.__setattr__(self, "steps", tuple(int(n) for n in self.steps))
        for name in ("runs", "region_runs", "start_runs", "region_steps", "start_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.steps or min(self.steps) < 1:
            raise ValueError(f"steps must be positive log lengths, got {self.steps}")
        if not self.truth:
            raise ValueError("truth must name at least one truth setting")
        bad = [e for e in self.experiments if e not in EXPERIMENTS]
        if bad or not self.experiments:
            raise ValueError(f"unknown experiment(s) {bad}; choose from {list(EXPERIMENTS)}")
        if not (self.truth_offset_h >= 0 and self.truth_offset_h < float("inf")):
            raise ValueError(f"truth_offset_h must be >= 0 hours, got {self.truth_offset_h}")
        if self.particles < 1:
            raise ValueError(f"particles must be >= 1, got {self.particles}")
        if "hmm" not in self.methods:
            raise ValueError(f"methods must include 'hmm' (the report compares the others with it), got {self.methods}")

    @classmethod
    def quick(cls, **overrides: Any) -> EvaluationConfig:
        """A small configuration for smoke tests and ``--quick`` (seconds, not minutes)."""
        base: dict[str, Any] = dict(
            runs=5,
            steps=(10, 20),
            region_steps=20,
            region_runs=3,
            start_steps=20,
            start_runs=5,
            particles=200,
        )
        base.update(overrides)
        return cls(**base)

    @property
    def longest_log(self) -> int:
        """The most readings of any log the configured experiments draw."""
        lengths = {"length": max(self.steps), "region": self.region_steps, "start": self.start_steps}
        return max(lengths[e] for e in self.experiments)

    @property
    def middle_steps(self) -> str:
        """The middle log length of experiment ``length`` (its configuration label): where the
        example drifters come from."""
        return str(sorted(self.steps)[len(self.steps) // 2])


def describe(template: str, cfg: EvaluationConfig) -> str:
    """``template`` with the configuration's values filled in (:meth:`str.format`).

    Placeholders: ``{cfg.<field>}`` (any :class:`EvaluationConfig` field, with a format spec if
    wanted, e.g. ``{cfg.diffusivity:g}``), ``{ring}`` (the neighbourhood square, ``"3 × 3"``)
    and ``{end_sigma}`` (the soft end fix's width, ``"one cell"`` or ``"2 km"``).
    """
    side = 2 * int(cfg.ring) + 1
    sigma = "one cell" if cfg.end_sigma_km is None else f"{cfg.end_sigma_km:g} km"
    return template.format(cfg=cfg, ring=f"{side} × {side}", end_sigma=sigma)
