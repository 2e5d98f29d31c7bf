"""Batched sparse variational GPs (GPyTorch) and their fast predictive path.

``BatchSVGP`` is ``O`` independent GPs in one module (GPyTorch batch mode): output ``o`` has its
own ``m`` inducing points, Matern-5/2 ARD kernel, scale and constant mean. Every learned model
of probgrasp is one of these with a Gaussian (regression) or Bernoulli-probit (classification)
likelihood.

``FastSVGP`` evaluates the same predictive mean and variance without the GPyTorch model call
(PITFALLS.md: the call slows down on large batches). With the whitened variational
distribution ``q(u) = N(m, S)`` over ``u = L^-1 f(Z)``, ``L L^T = K_ZZ + jitter I``:

    mean(x) = mu + K_xZ alpha,               alpha = L^-T m
    var(x)  = k_xx + jitter + rowsum((K_xZ B) * K_xZ),   B = L^-T (S - I) L^-1

both precomputed once per trained model; a prediction costs ``O(B m^2)`` per output.
"""

from __future__ import annotations

import math

import gpytorch
import torch
from tqdm.auto import tqdm


class BatchSVGP(gpytorch.models.ApproximateGP):
    """``O`` independent SVGPs; ``inducing_points``: ``(O, m, d)``.

    ``model(x)`` with ``x (n, d)`` or ``(O, n, d)`` returns a ``MultivariateNormal`` with batch
    shape ``(O,)`` and event shape ``(n,)``.
    """

    def __init__(self, inducing_points: torch.Tensor):
        num_outputs, num_inducing, dim = inducing_points.shape
        batch = torch.Size([num_outputs])
        distribution = gpytorch.variational.CholeskyVariationalDistribution(num_inducing, batch_shape=batch)
        strategy = gpytorch.variational.VariationalStrategy(self, inducing_points, distribution, learn_inducing_locations=True)
        super().__init__(strategy)
        self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.MaternKernel(nu=2.5, ard_num_dims=dim, batch_shape=batch), batch_shape=batch)
        self.num_outputs, self.num_inducing, self.input_dim = num_outputs, num_inducing, dim

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def make_likelihood(kind: str, num_outputs: int) -> gpytorch.likelihoods.Likelihood:
    """``"gaussian"`` (one learned noise per output) or ``"bernoulli"`` (probit)."""
    if kind == "gaussian":
        # Noise floor 1e-6 (variance): GPyTorch's default 1e-4 would cap joint precision at 0.01 rad.
        return gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([num_outputs]),
                                                       noise_constraint=gpytorch.constraints.GreaterThan(1e-6))
    if kind == "studentt":
        return gpytorch.likelihoods.StudentTLikelihood(batch_shape=torch.Size([num_outputs]),
                                                       noise_constraint=gpytorch.constraints.GreaterThan(1e-6))
    if kind == "bernoulli":
        return gpytorch.likelihoods.BernoulliLikelihood()
    raise ValueError(f"unknown likelihood {kind!r}; known: gaussian, studentt, bernoulli")


def initial_inducing_points(x: torch.Tensor, num_outputs: int, num_inducing: int, generator: torch.Generator) -> torch.Tensor:
    """``(O, m, d)``: the same random subset of the training inputs for every output."""
    index = torch.randperm(x.shape[0], generator=generator)[:num_inducing]
    return x[index].unsqueeze(0).expand(num_outputs, -1, -1).clone()


def fit_svgp(x: torch.Tensor, y: torch.Tensor, likelihood_kind: str, num_inducing: int = 64, iterations: int = 400,
             lr: float = 0.03, seed: int = 0, mask: torch.Tensor | None = None, progress: bool = False,
             desc: str = "fit") -> tuple[BatchSVGP, gpytorch.likelihoods.Likelihood, list[float]]:
    """Fit ``O`` independent SVGPs by full-batch Adam on the ELBO.

    ``x``: ``(n, d)`` inputs shared by all outputs; ``y``: ``(O, n)`` targets (0/1 for
    ``"bernoulli"``); ``mask``: optional ``(O, n)`` booleans, the points each output learns from
    (the ELBO of output ``o`` is ``(sum_i mask_oi E_q[log p(y_oi | f)] - KL_o) / n_o``). Returns
    the model and likelihood in eval mode and the loss history.
    """
    if x.ndim != 2 or y.ndim != 2 or y.shape[1] != x.shape[0]:
        raise ValueError(f"expected x (n, d) and y (O, n), got {tuple(x.shape)} and {tuple(y.shape)}")
    mask = torch.ones_like(y, dtype=torch.bool) if mask is None else mask.to(torch.bool)
    if mask.shape != y.shape or not mask.any(dim=1).all():
        raise ValueError(f"mask must have y's shape {tuple(y.shape)} and keep at least one point per output")
    generator = torch.Generator().manual_seed(seed)
    num_outputs = y.shape[0]
    model = BatchSVGP(initial_inducing_points(x, num_outputs, min(num_inducing, x.shape[0]), generator)).to(x.dtype)
    likelihood = make_likelihood(likelihood_kind, num_outputs).to(x.dtype)
    weight = mask.to(x.dtype)
    count = weight.sum(dim=1)
    if likelihood_kind in ("gaussian", "studentt"):
        # Start the mean at the data's and the noise at a tenth of its spread (the default noise,
        # 0.69, is huge in radians).
        mean = (weight * y).sum(1) / count
        spread = ((weight * (y - mean[:, None]) ** 2).sum(1) / count).sqrt()
        likelihood.noise = ((0.1 * spread.clamp_min(1e-2)) ** 2).reshape(num_outputs, 1)
        model.mean_module.constant.data = mean
    model.train()
    likelihood.train()
    optimiser = torch.optim.Adam(list(model.parameters()) + list(likelihood.parameters()), lr=lr)
    history = []
    for _ in tqdm(range(iterations), desc=desc, disable=not progress, leave=False):
        optimiser.zero_grad()
        expected = likelihood.expected_log_prob(y, model(x))  # (O, n)
        kl = model.variational_strategy.kl_divergence()  # (O,)
        loss = -(((weight * expected).sum(1) - kl) / count).sum()
        loss.backward()
        optimiser.step()
        history.append(loss.item())
    model.eval()
    likelihood.eval()
    return model, likelihood, history


@torch.no_grad()
def model_predict(model: BatchSVGP, x: torch.Tensor, batch_size: int = 2048) -> tuple[torch.Tensor, torch.Tensor]:
    """Latent predictive mean and variance through the GPyTorch model call: ``(O, n)`` each."""
    means, variances = [], []
    with gpytorch.settings.fast_pred_var(False):
        for chunk in torch.split(x, batch_size):
            out = model(chunk)
            means.append(out.mean)
            variances.append(out.variance)
    return torch.cat(means, dim=-1), torch.cat(variances, dim=-1)


def matern52(x: torch.Tensor, z: torch.Tensor, lengthscale: torch.Tensor, outputscale: torch.Tensor) -> torch.Tensor:
    """Matern-5/2 cross-covariance ``s^2 (1 + r + r^2/3) exp(-r)``, ``r = sqrt(5) |x - z| / l``.

    ``x (n, d)`` or ``(O, n, d)``, ``z (O, m, d)``, ``lengthscale (O, 1, d)``, ``outputscale (O,)``
    -> ``(O, n, m)``.
    """
    scale = math.sqrt(5.0) / lengthscale
    zs = z * scale
    return unit_matern52(x * scale, zs, (zs * zs).sum(-1)).mul_(outputscale[:, None, None])


def unit_matern52(xs: torch.Tensor, zs: torch.Tensor, zz: torch.Tensor) -> torch.Tensor:
    """``(1 + r + r^2/3) exp(-r)`` with ``r = |xs - zs|``, inputs already scaled by
    ``sqrt(5) / l``: ``xs (O, n, d)``, ``zs (O, m, d)``, ``zz = |zs|^2 (O, m)`` -> ``(O, n, m)``.
    Squared distances by one batched matmul and the rest in place, in as few passes over the
    ``(O, n, m)`` block as the formula allows: this is the planners' hot loop."""
    r = torch.baddbmm(zz[:, None, :], xs, zs.mT, alpha=-2.0).add_((xs * xs).sum(-1, keepdim=True))
    r = r.clamp_min_(0.0).sqrt_()
    k = (r + 1.0).addcmul_(r, r, value=1.0 / 3.0)
    return k.mul_(r.neg_().exp_())


class FastSVGP:
    """Precomputed predictive of a trained ``BatchSVGP`` (see the module docstring).

    ``predict(x)`` takes ``x (n, d)`` and returns latent ``mean, var`` of shape ``(O, n)``,
    equal to ``model_predict`` up to floating-point error (tested). The precomputation is in
    float64; predictions run in ``dtype`` (float32 by default: twice as fast, and agreeing with
    the float64 model call to a few 1e-5 absolute).
    """

    def __init__(self, model: BatchSVGP, dtype: torch.dtype = torch.float32):
        strategy = model.variational_strategy
        with torch.no_grad():
            z = strategy.inducing_points.detach().to(torch.float64)
            kernel = model.covar_module
            lengthscale = kernel.base_kernel.lengthscale.detach().to(torch.float64)  # (O, 1, d)
            outputscale = kernel.outputscale.detach().to(torch.float64)  # (O,)
            jitter = strategy.jitter_val
            K_zz = matern52(z, z, lengthscale, outputscale)
            K_zz = (K_zz + K_zz.mT) / 2
            L = torch.linalg.cholesky(K_zz + jitter * torch.eye(z.shape[-2], dtype=torch.float64))
            q = strategy.variational_distribution
            m = q.mean.detach().to(torch.float64)  # (O, m)
            S = q.covariance_matrix.detach().to(torch.float64)  # (O, m, m)
            eye = torch.eye(z.shape[-2], dtype=torch.float64)
            L_inv = torch.linalg.solve_triangular(L, eye.expand_as(L), upper=False)  # (O, m, m)
            alpha = (L_inv.mT @ m.unsqueeze(-1)).squeeze(-1)
            middle = L_inv.mT @ (S - eye) @ L_inv
            # The kernel's scales folded into the inputs and the weights, so that a prediction
            # evaluates the unit kernel only: K = s^2 k(x scale, z scale).
            scale = math.sqrt(5.0) / lengthscale  # (O, 1, d)
            zs = z * scale
            s2 = outputscale[:, None]
        self.dtype = dtype
        self.scale = scale.to(dtype)
        self.zs = zs.to(dtype)  # (O, m, d)
        self.zz = (zs * zs).sum(-1).to(dtype)  # (O, m)
        self.alpha = (s2 * alpha).to(dtype)  # (O, m)
        self.middle = (s2[..., None] ** 2 * middle).to(dtype)  # (O, m, m)
        self.constant = model.mean_module.constant.detach().to(dtype)  # (O,)
        self.outputscale = outputscale.to(dtype)  # (O,)
        self.prior_var = (outputscale + jitter).to(dtype)  # k(x, x) + jitter

    _FIELDS = ("scale", "zs", "zz", "alpha", "middle", "constant", "outputscale", "prior_var")

    @classmethod
    def concat(cls, parts: list["FastSVGP"]) -> "FastSVGP":
        """Stack several predictors (same inducing count, input size and dtype) along the output
        axis, so that one batched kernel evaluation serves all of them."""
        fused = cls.__new__(cls)
        fused.dtype = parts[0].dtype
        for name in cls._FIELDS:
            setattr(fused, name, torch.cat([getattr(p, name) for p in parts]))
        return fused

    def select(self, outputs: torch.Tensor) -> "FastSVGP":
        """The predictor of a subset of the outputs (indices ``(O',)``), so that a decision that
        needs one head computes one head's kernel matrices."""
        part = FastSVGP.__new__(FastSVGP)
        part.dtype = self.dtype
        for name in self._FIELDS:
            setattr(part, name, getattr(self, name)[outputs])
        return part

    @property
    def num_outputs(self) -> int:
        return self.zs.shape[0]

    def predict(self, x: torch.Tensor, var_outputs: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (n, d)`` -> latent ``mean (O, n)``, ``var (V, n)``: the variances of the first
        ``V = var_outputs`` outputs only (all by default; the variance costs ``m`` times the
        mean, so outputs whose variance nobody uses go last and are left out)."""
        K = unit_matern52(x.to(self.dtype) * self.scale, self.zs, self.zz)  # (O, n, m), unit outputscale
        mean = self.constant[:, None] + torch.bmm(K, self.alpha.unsqueeze(-1)).squeeze(-1)
        V = self.num_outputs if var_outputs is None else var_outputs
        var = self.prior_var[:V, None] + (torch.bmm(K[:V], self.middle[:V]) * K[:V]).sum(-1)
        return mean, var.clamp_min(1e-12)

    def mean_gradient(self, x: torch.Tensor) -> torch.Tensor:
        """``(O, n, d)``: the gradient of each output's predictive mean with respect to the inputs
        ``x (n, d)``. With scaled inputs ``u = x sqrt(5) / l`` and ``rho = |u - z|`` the unit Matern-5/2
        kernel's derivative is ``-(1 + rho) exp(-rho) (u - z) / 3``, so the gradient is
        ``-(u W - W Z) / 3`` times the scales, ``W = (1 + rho) exp(-rho) alpha``: no ``(O, n, m, d)`` tensor."""
        xs = x.to(self.dtype) * self.scale  # (O, n, d)
        rho = torch.baddbmm(self.zz[:, None, :], xs, self.zs.mT, alpha=-2.0).add_((xs * xs).sum(-1, keepdim=True)).clamp_min_(0.0).sqrt_()
        w = (rho + 1.0).mul_(torch.exp(-rho)).mul_(self.alpha[:, None, :])  # (O, n, m)
        grad_u = -(xs * w.sum(-1, keepdim=True) - torch.bmm(w, self.zs)) / 3.0
        return grad_u * self.scale

    def paired_covariance(self, x1: torch.Tensor, x2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The latent posterior's variances at paired inputs ``x1, x2 (n, d)`` and their
        covariance, each output's: ``var(f(x1_i))``, ``var(f(x2_i))``, ``cov(f(x1_i), f(x2_i))``,
        ``(O, n)`` each. ``cov = s^2 k(x1, x2) + K_1Z B K_Z2`` (the module docstring's ``B``), so
        ``cov`` at ``x1 = x2`` is the variance without the jitter."""
        xs1, xs2 = x1.to(self.dtype) * self.scale, x2.to(self.dtype) * self.scale  # (O, n, d)
        K1, K2 = unit_matern52(xs1, self.zs, self.zz), unit_matern52(xs2, self.zs, self.zz)  # (O, n, m)
        r = (xs1 - xs2).norm(dim=-1)  # (O, n)
        prior = self.outputscale[:, None] * (1.0 + r + r * r / 3.0) * torch.exp(-r)
        K1B = torch.bmm(K1, self.middle)
        jitter = (self.prior_var - self.outputscale)[:, None]
        var1 = (jitter + self.outputscale[:, None] + (K1B * K1).sum(-1)).clamp_min(1e-12)
        var2 = (jitter + self.outputscale[:, None] + (torch.bmm(K2, self.middle) * K2).sum(-1)).clamp_min(1e-12)
        return var1, var2, prior + (K1B * K2).sum(-1)
