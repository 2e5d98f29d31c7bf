"""The belief's settings (``BeliefConfig``, checked where they are made) and what one update did
(``UpdateInfo``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from probgrasp import checks


@dataclass(frozen=True)
class BeliefConfig:
    """SMC and MCMC settings.

    ``ess_threshold``: resample when ESS < this fraction of N (0.5, the usual choice).
    ``bridging``: an update whose ESS would fall below the threshold is taken in steps instead
    (adaptive likelihood tempering): powers ``0 < phi_1 < ... < 1`` of the attempt's likelihood,
    each chosen so that the conditional ESS of its step is the threshold, with resampling and
    rejuvenation (target: prior, or physical mode's transition, times the earlier attempts and
    the attempt's likelihood to ``phi_k``) between; at most
    ``max_bridges`` steps (the last takes what is left). A likelihood much sharper than the
    particles' spread then finds its peak instead of collapsing onto the few particles near it.
    ``mcmc_steps``: MH moves per rejuvenation. ``initial_scale``: proposal std of x, y (m) and
    theta (rad); it adapts by ``exp(adapt_rate * (acceptance - target_accept))`` after each move.
    """

    ess_threshold: float = 0.5
    bridging: bool = False
    max_bridges: int = 20
    mcmc_steps: int = 10
    initial_scale: tuple[float, float, float] = (0.004, 0.004, 0.04)
    target_accept: float = 0.3
    adapt_rate: float = 1.0
    min_scale: tuple[float, float, float] = (1e-4, 1e-4, 1e-3)
    max_scale: tuple[float, float, float] = (0.05, 0.05, 1.0)
    recovery_broadening: float = 2.0
    min_log_likelihood: float = -1e4

    def __post_init__(self):
        checks.real(self.ess_threshold, "BeliefConfig.ess_threshold", 0.0, 1.0)
        checks.integer(self.mcmc_steps, "BeliefConfig.mcmc_steps", 1, hint=" (ess_threshold=0 never resamples)")
        if not isinstance(self.bridging, bool):
            raise TypeError(f"BeliefConfig.bridging must be True or False, got {self.bridging!r}")
        checks.integer(self.max_bridges, "BeliefConfig.max_bridges", 1)
        scales = {}
        for name in ("initial_scale", "min_scale", "max_scale"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 3:
                raise ValueError(f"BeliefConfig.{name} must be 3 positive numbers (x, y, theta), got {value!r}")
            scales[name] = tuple(checks.real(v, f"BeliefConfig.{name}", 0.0, math.inf, open_low=True) for v in value)
            object.__setattr__(self, name, scales[name])
        low, start, high = scales["min_scale"], scales["initial_scale"], scales["max_scale"]
        if not all(lo <= s <= hi for lo, s, hi in zip(low, start, high)):
            raise ValueError(f"BeliefConfig needs min_scale <= initial_scale <= max_scale on every axis, got min_scale={low}, "
                             f"initial_scale={start}, max_scale={high}")
        checks.real(self.target_accept, "BeliefConfig.target_accept", 0.0, 1.0, open_low=True, open_high=True)
        checks.real(self.adapt_rate, "BeliefConfig.adapt_rate", 0.0, math.inf)
        checks.real(self.recovery_broadening, "BeliefConfig.recovery_broadening", 0.0, math.inf, open_low=True)
        # -inf: recover only when every likelihood is zero; +inf: always recover (tests use it).
        if isinstance(self.min_log_likelihood, bool) or not isinstance(self.min_log_likelihood, (int, float)) \
                or math.isnan(self.min_log_likelihood):
            raise ValueError(f"BeliefConfig.min_log_likelihood must be a number (not NaN), got {self.min_log_likelihood!r}")

    @classmethod
    def from_dict(cls, data: dict) -> "BeliefConfig":
        """From ``asdict(config)`` (lists for the scales are fine); unknown keys are refused."""
        if not isinstance(data, dict):
            raise TypeError(f"a BeliefConfig dict must be a dict, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise ValueError(f"unknown BeliefConfig field(s) {unknown}; known: {', '.join(sorted(known))}")
        return cls(**data)


@dataclass
class UpdateInfo:
    """What one ``update`` did."""

    ess_before_resampling: float  # of the whole update in one step, bridged or not
    resampled: bool
    acceptance: float | None  # mean MH acceptance over the moves, None when not rejuvenated
    proposal_scale: list[float]
    recovered: bool
    bridges: int = 1  # likelihood powers the update was taken in (BeliefConfig.bridging)
