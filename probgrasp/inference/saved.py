"""The belief's file format: a JSON-friendly dict of its particles, weights, attempts and
settings (the prior and the models are code and are given again on loading). Loading checks
every field before anything is built; a bad one raises naming it."""

from __future__ import annotations

import math
from dataclasses import asdict

import torch

from probgrasp import checks
from probgrasp import model as gm
from probgrasp.gp.prediction import Readings
from probgrasp.inference.config import BeliefConfig
from probgrasp.inference.target import POSE_SITES, Transition
from probgrasp.pose import Grasp

KEYS = ("values", "log_weights", "attempts", "config", "seed", "scale", "transition")
READING_KEYS = ("joint_angles", "pads", "approach", "stable")


def belief_dict(belief) -> dict:
    """``belief``'s state as lists and numbers (``ParticleBelief.to_dict``)."""
    t = belief.transition
    return {
        "values": {k: v.tolist() for k, v in belief.values.items()},
        "log_weights": belief.log_weights.tolist(),
        "attempts": [{"grasp": g.to_dict(), "joint_angles": z.joint_angles.tolist(), "pads": z.pads.tolist(),
                      "approach": float(z.approach), "stable": float(z.stable)} for g, z in belief.attempts],
        "config": asdict(belief.config),
        "seed": belief.seed,
        "scale": belief.scale.tolist(),
        "transition": None if t is None else {"ancestors": t.ancestors.tolist(), "mean": t.mean.tolist(),
                                              "std": t.std.tolist(), "since": t.since},
    }


def belief_state(data: dict, prior) -> dict:
    """The keyword arguments of ``ParticleBelief`` (all but the prior and the models) from a
    ``belief_dict``, checked against ``prior``'s sites."""
    if not isinstance(data, dict):
        raise TypeError(f"a belief dict must be a dict, got {type(data).__name__}")
    missing = [k for k in KEYS if k not in data and k != "transition"]  # older files have no transition
    unknown = sorted(str(k) for k in data if k not in KEYS)
    if missing or unknown:
        raise ValueError(f"a belief dict needs the keys {', '.join(KEYS)}; missing {missing}, unknown {unknown}")
    sites = gm.check_prior(prior)
    given = data["values"]
    if not isinstance(given, dict) or sorted(given) != sorted(sites):
        raise ValueError(f"belief values must be given for exactly the prior's sites {list(sites)}, got "
                         f"{sorted(given) if isinstance(given, dict) else type(given).__name__}")
    values = {k: _float_list(given[k], f"values[{k!r}]") if k in POSE_SITES else _tensor(given[k], f"values[{k!r}]")
              for k in sites}
    n = len(values["x"])
    if n < 1 or any(len(v) != n for v in values.values()):
        raise ValueError(f"belief values need the same number (>= 1) of particles per site, got "
                         f"{ {k: len(v) for k, v in values.items()} }")
    log_weights = _float_list(data["log_weights"], "log_weights", allow_neg_inf=True)
    if len(log_weights) != n:
        raise ValueError(f"log_weights must have one entry per particle ({n}), got {len(log_weights)}")
    if not torch.isfinite(log_weights).any():
        raise ValueError("log_weights are all -inf: no particle carries weight")
    attempts = _attempts(data["attempts"])
    scale = _float_list(data["scale"], "scale")
    if scale.shape != (3,) or not (scale > 0).all():
        raise ValueError(f"scale must be 3 positive numbers, got {data['scale']!r}")
    return {"values": values, "log_weights": log_weights, "config": BeliefConfig.from_dict(data["config"]),
            "attempts": attempts, "seed": checks.seed(data["seed"]), "scale": scale,
            "transition": _transition(data.get("transition"), n, len(attempts))}


def _attempts(saved) -> list:
    if not isinstance(saved, list):
        raise TypeError(f"attempts must be a list, got {type(saved).__name__}")
    attempts = []
    for t, a in enumerate(saved):
        if not isinstance(a, dict) or sorted(a) != sorted(("grasp",) + READING_KEYS):
            raise ValueError(f"attempts[{t}] must be a dict with keys grasp, joint_angles, pads, approach, stable, got {a!r}")
        try:
            attempts.append((Grasp.from_dict(a["grasp"]), Readings(*(_tensor(a[k], k, torch.float64) for k in READING_KEYS))))
        except (TypeError, ValueError) as e:
            raise type(e)(f"attempts[{t}]: {e}") from e
    return attempts


def _transition(saved, n: int, num_attempts: int) -> Transition | None:
    """The saved physical-mode transition: ``ancestors (N, 3)``, ``mean``/``std`` ``(3,)`` or
    ``(N, 3)`` finite (std >= 0), ``since`` an attempt index."""
    if saved is None:
        return None
    if not isinstance(saved, dict) or sorted(saved) != ["ancestors", "mean", "since", "std"]:
        raise ValueError(f"transition must be None or a dict with keys ancestors, mean, std, since, got {str(saved)[:80]}")
    parts = {k: _tensor(saved[k], f"transition[{k!r}]", torch.float64) for k in ("ancestors", "mean", "std")}
    if parts["ancestors"].shape != (n, 3) or any(parts[k].shape not in ((3,), (n, 3)) for k in ("mean", "std")):
        raise ValueError(f"transition needs ancestors ({n}, 3) and mean, std (3,) or ({n}, 3); got "
                         f"{ {k: tuple(v.shape) for k, v in parts.items()} }")
    if not all(torch.isfinite(v).all() for v in parts.values()) or (parts["std"] < 0).any():
        raise ValueError("transition tensors must be finite, with std >= 0")
    since = checks.integer(saved["since"], "transition['since']", 0)
    if since > num_attempts:
        raise ValueError(f"transition['since'] = {since} is beyond the {num_attempts} attempts")
    return Transition(parts["ancestors"], parts["mean"], parts["std"], since)


def _tensor(value, name: str, dtype: torch.dtype | None = None) -> torch.Tensor:
    if isinstance(value, (str, bytes, dict, bool)) or value is None:
        raise TypeError(f"{name} must be a list of numbers, got {type(value).__name__}: {value!r}")
    try:
        return torch.tensor(value, dtype=dtype)
    except (TypeError, ValueError, RuntimeError) as e:
        raise TypeError(f"{name} must be a list of numbers, got {value!r}") from e


def _float_list(value, name: str, allow_neg_inf: bool = False) -> torch.Tensor:
    """A flat list of finite numbers (``-inf`` too where allowed) as a float64 ``(N,)`` tensor."""
    if not isinstance(value, (list, tuple)) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise TypeError(f"{name} must be a list of numbers, got {str(value)[:80]}")
    t = torch.tensor(value, dtype=torch.float64).reshape(-1)
    ok = torch.isfinite(t) | ((t == -math.inf) if allow_neg_inf else False)
    if not ok.all():
        raise ValueError(f"{name} must be finite{' or -inf' if allow_neg_inf else ''}, got {t[~ok][:3].tolist()} among them")
    return t
