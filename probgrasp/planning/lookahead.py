"""The two-attempt lookahead value of candidate grasps: this attempt, and the best next one after
a failure's readings.

For a candidate ``g`` with ``p_i = P(stable | r_i(g))`` at particle ``i`` of weight ``w_i``:

    V(g) = P(S | g) + (1 - P(S | g)) * E_{z ~ p(z | fail, g)} [ max_{g'} sum_i w'_i(z) p_i(g') ]

with ``P(S | g) = sum_i w_i p_i``, the failure's posterior ``w_i (1 - p_i) / (1 - P(S | g))``,
readings ``z`` drawn from it (a particle, then a reading from the sensor model there) and
``w'_i(z) ∝ w_i [(1 - p_i) p(z | r_i(g), earlier attempts)]^lambda`` the belief after failing
at ``g`` and reading ``z``, tempered by the learning rate ``lambda`` as the belief's own update is
(readings are drawn from the untempered predictive: ``GraspLikelihood.next_attempt``). The shake
outcome enters once, as the failure; the readings are the sensor heads (joints, pads, where the
approach stopped), as in ``expected_entropy``.

Shapes: ``G`` candidates, ``N`` particles, ``K`` simulated readings per candidate, ``M`` next
grasps. The next grasps are a subset of the candidates (``next_grasp_set``), so their
stability ``(M, N)`` is rows of the candidates' own: nothing is predicted twice. The value is
batched as ``(G, K, N)`` likelihoods in chunks of candidates, then ``(G, K, N) @ (N, M)``.
"""

from __future__ import annotations

import torch

from probgrasp.likelihood import NextAttempts, bernoulli_log_prob
from probgrasp.planning.expected import likelihood_chunk


def next_grasp_set(stable_prob: torch.Tensor, weights: torch.Tensor, num_next: int) -> torch.Tensor:
    """Indices ``(M,)``, ``M = min(num_next, G)``, of the candidates a second attempt may use, from
    their stability ``stable_prob (G, N)`` at particles of ``weights (N,)``: the ``ceil(M / 2)`` of
    highest expected stability, then the candidates that are the most stable grasp for the most
    probability mass (a particle's vote, by its weight, goes to its own best candidate: after an
    informative failure the belief may sit where no grasp of high expected stability now
    reaches), then more by expected stability up to ``M``."""
    num_grasps = stable_prob.shape[0]
    if num_next >= num_grasps:
        return torch.arange(num_grasps)
    expected = stable_prob @ weights
    by_stability = torch.argsort(expected, descending=True)
    chosen = by_stability[: (num_next + 1) // 2]
    votes = torch.zeros(num_grasps, dtype=weights.dtype).index_add_(0, stable_prob.argmax(0), weights)
    votes[chosen] = -1.0
    voted = torch.argsort(votes, descending=True)[: num_next - len(chosen)]
    chosen = torch.cat([chosen, voted[votes[voted] > 0]])
    rest = by_stability[~torch.isin(by_stability, chosen)]
    return torch.cat([chosen, rest[: num_next - len(chosen)]])


def failure_draws(log_fail: torch.Tensor, uniforms: torch.Tensor) -> torch.Tensor:
    """Particle indices ``(G, K)`` drawn from each candidate's failure posterior ``log_fail (G, N)``
    (normalised log-weights) by inverse CDF at the stratified ``uniforms (K,)``, the same for
    every candidate (common random numbers)."""
    cdf = torch.cumsum(torch.exp(log_fail.to(torch.float64)), -1)
    cdf = cdf / cdf[:, -1:]
    index = torch.searchsorted(cdf, uniforms.to(torch.float64).expand(len(cdf), -1).contiguous())
    return index.clamp(max=log_fail.shape[-1] - 1)


def lookahead_values(predictive: NextAttempts, log_weights: torch.Tensor, num_samples: int = 16, seed: int = 0, num_next: int = 40,
                     max_elements: int = 400_000, dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """``(G,)`` lookahead values ``V(g)`` (module docstring) and the next-grasp indices ``(M,)``.

    ``predictive``: the likelihood's predictive of an attempt at every candidate (stability and
    sensor heads) at the particles of normalised ``log_weights (N,)``. ``K = num_samples``
    readings per candidate, drawn stratified from its failure posterior with uniforms and reading
    noise seeded by ``seed`` alone; ``num_next``: the size ``M`` of the second attempt's
    candidate set (``next_grasp_set``); likelihoods in chunks of at most ``max_elements``, in ``dtype``.
    """
    weights = torch.exp(log_weights)
    stable = predictive.scatter_rows(lambda part: part.stable_prob, len(log_weights))  # (G, N)
    next_index = next_grasp_set(stable, weights, num_next)
    next_stable = stable[next_index].to(dtype)  # (M, N)
    g = torch.Generator().manual_seed(seed + 3)
    uniforms = (torch.arange(num_samples, dtype=torch.float64) + torch.rand(num_samples, generator=g, dtype=torch.float64)) / num_samples
    log_w = log_weights.to(dtype)
    chunk = likelihood_chunk(max_elements, num_samples * len(log_w))

    def value_of(part) -> torch.Tensor:
        part = part.to(dtype)
        log_failure = bernoulli_log_prob(torch.zeros((), dtype=dtype), part.stable_prob)  # (G_t, N) log(1 - p_i)
        log_fail = log_w + log_failure
        fail_mass = torch.logsumexp(log_fail, -1)  # (G_t,) log P(fail | g)
        index = failure_draws(log_fail - fail_mass[:, None], uniforms)
        readings = part.sample(index, seed, dtype)  # (G_t, K)
        log_updated = log_w + part.rate * log_failure  # the belief after the failure, before the readings
        second = torch.empty(len(fail_mass), dtype=dtype)
        for start in range(0, len(second), chunk):
            sl = slice(start, start + chunk)
            ll = part.rows(sl).log_prob(readings.map(lambda t: t[sl]), include_stable=False)  # (g, K, N), tempered
            posterior = torch.softmax(log_updated[sl, None, :] + ll, -1)
            second[sl] = (posterior @ next_stable.T).amax(-1).mean(-1)
        now = part.stable_prob @ weights.to(dtype)  # (G_t,) P(S | g)
        return now + (1 - now) * second

    return predictive.scatter(value_of), next_index
