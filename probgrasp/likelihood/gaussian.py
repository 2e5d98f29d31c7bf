"""The Gaussian of the warped residuals shared across readings and attempts: the pose kernel, the
joint covariance ``Sigma = C kron R``, and its log density in sequential factors for masks of
present readings (dense, Kronecker and grouped by mask)."""

from __future__ import annotations

import math

import torch

from probgrasp.gp.prediction import NUM_CONTINUOUS
from probgrasp.pose import wrap_angle

HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def pose_kernel(r1: torch.Tensor, r2: torch.Tensor, lengthscale: tuple[float, float, float], symmetry: int) -> torch.Tensor:
    """``(...)``: the squared-exponential kernel between relative poses ``r1, r2 (..., 3)``, the
    heading difference taken modulo the object's symmetry (``k`` turns of ``2 pi / k`` map it onto
    itself; none for ``k = 0``, a body of revolution)."""
    d = r1 - r2
    q = (d[..., 0] / lengthscale[0]) ** 2 + (d[..., 1] / lengthscale[1]) ** 2
    if symmetry >= 1:
        q = q + (wrap_angle(symmetry * d[..., 2]) / symmetry / lengthscale[2]) ** 2
    return torch.exp(-0.5 * q)


def joint_covariance(kernel: torch.Tensor, reading_corr: torch.Tensor, share: float) -> torch.Tensor:
    """``(*N, 7T, 7T)``: ``Sigma = C kron R`` of the module docstring for ``T`` attempts of one type,
    rows ordered attempt by attempt, from the pose kernel between the attempts ``kernel (*N, T, T)``,
    ``reading_corr (7, 7)`` and the shared fraction ``share``."""
    T = kernel.shape[-1]
    R = share * kernel + (1.0 - share) * torch.eye(T, dtype=kernel.dtype)  # (*N, T, T)
    sigma = R[..., :, None, :, None] * reading_corr.to(kernel.dtype)[:, None, :]  # (*N, T, 7, T, 7)
    return sigma.reshape(sigma.shape[:-4] + (T * NUM_CONTINUOUS, T * NUM_CONTINUOUS))


def present_covariance(R: torch.Tensor, reading_corr: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """``(*N, P, P)``: the rows and columns ``keep (P,)`` (indices in the attempt-major ``7T`` order)
    of ``Sigma = R kron C`` for ``R (*N, T, T)``, built without the whole ``(7T, 7T)`` matrix: the
    present readings are the same for every particle, so the factorisation need not carry the
    absent ones as identity rows."""
    a, c = keep // NUM_CONTINUOUS, keep % NUM_CONTINUOUS
    return R[..., a[:, None], a[None, :]] * reading_corr.to(R.dtype)[c[:, None], c[None, :]]


def masked_gaussian_terms(z: torch.Tensor, sigma: torch.Tensor, present: torch.Tensor, mean: torch.Tensor | None = None) -> torch.Tensor:
    """``(..., n)``: the terms of ``log N(z; mean, sigma)`` restricted to the ``present`` entries,
    in the sequential factorisation of the entries' order (entry ``i``'s term is
    ``log p(z_i | z_j, j < i present)``; absent entries 0). ``z (..., n)``, ``sigma (..., n, n)``,
    ``present (..., n)`` booleans, broadcast; ``mean`` 0 if ``None``."""
    both = present[..., :, None] & present[..., None, :]
    eye = torch.eye(sigma.shape[-1], dtype=sigma.dtype)
    masked = torch.where(both, sigma, eye)
    x = z if mean is None else z - mean
    x = torch.where(present, x, 0.0)
    L, info = torch.linalg.cholesky_ex(masked)
    if bool((info > 0).any()):  # rounding made a nearly singular Sigma indefinite: a little jitter
        L = torch.linalg.cholesky(masked + 1e-4 * eye)
    w = torch.linalg.solve_triangular(L, x[..., None], upper=False)[..., 0]
    terms = -0.5 * w * w - torch.log(torch.diagonal(L, dim1=-2, dim2=-1)) - HALF_LOG_2PI
    return torch.where(present, terms, 0.0)


def kronecker_gaussian_terms(z: torch.Tensor, R: torch.Tensor, C: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """``masked_gaussian_terms`` of ``z (*N, T, 7)`` under ``Sigma = R kron C`` (attempt-major), when
    every attempt has the same ``present (7,)`` readings: then ``Sigma_PP = R kron C_PP`` and its
    Cholesky factor ``L_R kron L_C``, so one ``T x T`` factor per particle and one ``7 x 7`` serve
    (``w = L_R^-1 Z L_C^-T``). Returns ``(*N, T, 7)``, 0 at absent readings."""
    keep = present.nonzero().reshape(-1)
    out = torch.zeros_like(z)
    if len(keep) == 0:
        return out
    L_C = torch.linalg.cholesky(C.to(z.dtype)[keep][:, keep])
    L_R, info = torch.linalg.cholesky_ex(R)
    if bool((info > 0).any()):
        L_R = torch.linalg.cholesky(R + 1e-6 * torch.eye(R.shape[-1], dtype=R.dtype))
    Z = z[..., keep]  # (*N, T, P)
    W = torch.linalg.solve_triangular(L_R, torch.linalg.solve_triangular(L_C, Z.mT, upper=False).mT, upper=False)
    log_diag = torch.log(torch.diagonal(L_R, dim1=-2, dim2=-1))[..., :, None] + torch.log(torch.diagonal(L_C))
    out[..., keep] = -0.5 * W * W - log_diag - HALF_LOG_2PI
    return out


def grouped_gaussian_log_prob(x: torch.Tensor, cov: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """``(G, K, N)``: ``log N(x_P; 0, cov_PP)`` over the present entries ``P`` of ``x (G, K, N, 7)``, with
    ``present (G, K, 7)`` the same for every particle and ``cov`` either ``(7, 7)`` for every grasp
    and particle or ``(G, N, 7, 7)``. A Cholesky factor per distinct pattern of present readings
    (per grasp, when ``cov`` varies), not per reading: the planners score thousands of simulated
    readings that share a handful of patterns."""
    n = x.shape[-1]
    codes = (present.long() << torch.arange(n)).sum(-1)  # (G, K)
    eye = torch.eye(n, dtype=x.dtype)
    if cov.ndim == 2:
        unique, inverse = torch.unique(codes, return_inverse=True)
        masks = ((unique[:, None] >> torch.arange(n)) & 1).bool()  # (U, 7)
        masked = torch.where(masks[:, :, None] & masks[:, None, :], cov.to(x.dtype), eye)  # (U, 7, 7)
        L = torch.linalg.cholesky(masked)
        inv = torch.linalg.solve_triangular(L, eye.expand_as(L), upper=False)
        logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (U,)
        w = torch.einsum("gkij,gknj->gkni", inv[inverse], x)
        half_logdet = logdet[inverse][..., None]  # (G, K, 1)
    else:
        G = x.shape[0]
        keys = torch.arange(G)[:, None] * (1 << n) + codes
        unique, inverse = torch.unique(keys, return_inverse=True)
        grasp, code = unique // (1 << n), unique % (1 << n)
        masks = ((code[:, None] >> torch.arange(n)) & 1).bool()  # (U, 7)
        both = (masks[:, :, None] & masks[:, None, :])[:, None]  # (U, 1, 7, 7)
        masked = torch.where(both, cov[grasp].to(x.dtype), eye)  # (U, N, 7, 7)
        L, info = torch.linalg.cholesky_ex(masked)
        if bool((info > 0).any()):
            L = torch.linalg.cholesky(masked + 1e-4 * eye)
        inv = torch.linalg.solve_triangular(L, eye.expand_as(L), upper=False)
        logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # (U, N)
        w = torch.einsum("gknij,gknj->gkni", inv[inverse], x)
        half_logdet = logdet[inverse]  # (G, K, N)
    count = present.sum(-1).to(x.dtype)[..., None]  # (G, K, 1)
    return -0.5 * (w * w).sum(-1) - half_logdet - count * HALF_LOG_2PI
