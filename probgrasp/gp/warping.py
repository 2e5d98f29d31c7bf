"""The heavy-tailed marginal of a continuous reading, as a warped Gaussian.

A stopped finger's joint angles and the approach stop have heavy tails (a finger that catches
an edge reads far from the GP mean), so their standardised residual ``e = (y - mu) / s`` is not
Normal. Instead of a Student-t (whose CDF has no closed form in torch), each residual is warped
to a standard normal deviate by Wallace's (1959) normal approximation to Student's t with ``df``
degrees of freedom:

    z = g(e) = a sign(e) sqrt(df log(1 + e^2 / df)),        a = (8 df + 1) / (8 df + 3),

and the model says ``z ~ N(0, 1)``. ``g`` is a monotone bijection of the real line, so the
residual's density is ``phi(g(e)) g'(e)`` exactly (a warped Gaussian, Snelson et al. 2004),
within about 1% of Student's t in the body and with its power-law tails (``|e|^-(a^2 df + 1)``).
What the warp buys is that the readings of several attempts can be *jointly* Gaussian in ``z``
(``probgrasp.likelihood``) with closed-form density, conditionals and sampling.

Shapes: elementwise, ``e`` and ``df`` broadcast.
"""

from __future__ import annotations

import math

import torch

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def _slope_factor(df: torch.Tensor) -> torch.Tensor:
    return (8 * df + 1) / (8 * df + 3)


def warp(e: torch.Tensor, df: torch.Tensor) -> torch.Tensor:
    """``z = g(e)``: standardised residuals ``e`` to standard normal deviates."""
    df = torch.as_tensor(df, dtype=e.dtype)
    return _slope_factor(df) * torch.sign(e) * torch.sqrt(df * torch.log1p(e * e / df))


def unwarp(z: torch.Tensor, df: torch.Tensor) -> torch.Tensor:
    """``e = g^-1(z)``: the residual whose warp is ``z`` (for sampling readings)."""
    df = torch.as_tensor(df, dtype=z.dtype)
    a = _slope_factor(df)
    # Bounded so that a far draw stays finite in float32 (z beyond ~9 has probability < 1e-18).
    return torch.sign(z) * torch.sqrt(df * torch.expm1((z * z / (a * a * df)).clamp(max=80.0)))


def log_slope(e: torch.Tensor, df: torch.Tensor) -> torch.Tensor:
    """``log g'(e)``: ``log a + 0.5 log(u / log1p(u)) - log1p(u)`` with ``u = e^2 / df`` (its limit
    ``log a`` at ``e = 0``)."""
    df = torch.as_tensor(df, dtype=e.dtype)
    u = e * e / df
    ratio = torch.where(u > 1e-6, u / torch.log1p(u).clamp_min(1e-30), 1.0 + 0.5 * u)
    return torch.log(_slope_factor(df)) + 0.5 * torch.log(ratio) - torch.log1p(u)


def log_prob(e: torch.Tensor, df: torch.Tensor) -> torch.Tensor:
    """``log p(e)`` of a standardised residual under the warped Gaussian: ``log phi(g(e)) + log g'(e)``."""
    z = warp(e, df)
    return -0.5 * z * z - _HALF_LOG_2PI + log_slope(e, df)


SCALE_FACTORS = torch.exp(torch.linspace(math.log(0.1), math.log(3.0), 60, dtype=torch.float64))
DEGREES_OF_FREEDOM = torch.exp(torch.linspace(math.log(1.5), math.log(100.0), 30, dtype=torch.float64))


def fit_shape(e: torch.Tensor) -> tuple[float, float]:
    """The scale factor and degrees of freedom ``(k, df)`` maximising the likelihood of residuals
    ``e (n,)`` under ``e / k ~`` warped Gaussian(``df``), on the grid ``SCALE_FACTORS`` x
    ``DEGREES_OF_FREEDOM``; ``(1, 5)`` with fewer than 10 residuals."""
    if len(e) < 10:
        return 1.0, 5.0
    k = SCALE_FACTORS[:, None, None]
    df = DEGREES_OF_FREEDOM[None, :, None]
    e = e.to(torch.float64)[None, None, :]
    ll = (log_prob(e / k, df) - torch.log(k)).sum(-1)  # (K, D)
    best = int(torch.argmax(ll))
    return float(SCALE_FACTORS[best // len(DEGREES_OF_FREEDOM)]), float(DEGREES_OF_FREEDOM[best % len(DEGREES_OF_FREEDOM)])
