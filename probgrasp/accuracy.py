"""Held-out accuracy of the learned models on simulated grasps (numpy/scipy; not a hot path):
shake AUC and Brier, joint and approach coverage, pad accuracy, and the held-out negative log
predictive density of whole attempts under the likelihood (``probgrasp.likelihood``)."""

from __future__ import annotations

import numpy as np
import torch
from scipy import stats

from probgrasp.gp import warping
from probgrasp.gp.prediction import Prediction
from probgrasp.likelihood import attempt_log_prob


def roc_auc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney, ties counted half); NaN with one class only."""
    labels = np.asarray(labels).astype(bool)
    ranks = stats.rankdata(scores)
    positives, negatives = labels.sum(), (~labels).sum()
    if positives == 0 or negatives == 0:
        return float("nan")
    return float((ranks[labels].sum() - positives * (positives + 1) / 2) / (positives * negatives))


def brier(labels: np.ndarray, probs: np.ndarray) -> float:
    return float(np.mean((np.asarray(probs) - np.asarray(labels)) ** 2))


def r2(y: np.ndarray, prediction: np.ndarray) -> float:
    y = np.asarray(y)
    return float(1.0 - np.sum((y - prediction) ** 2) / max(np.sum((y - y.mean()) ** 2), 1e-300))


def rmse(y: np.ndarray, prediction: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(y) - prediction) ** 2)))


def _np(t) -> np.ndarray:
    return t.detach().cpu().numpy()


def joint_pit(pred: Prediction, joint_angles: np.ndarray) -> np.ndarray:
    """Probability integral transform: the predictive CDF of each joint at its reading, ``(n, 6)``.

    The marginal of joint ``j`` of finger ``f`` is ``c_f N(closed) + (1 - c_f) W(stopped)``, ``W`` the
    warped Gaussian of a stopped finger's joints (``probgrasp.gp.warping``).
    A reading lies inside the central 95% predictive interval iff its PIT is in [0.025, 0.975].
    """
    c = np.repeat(np.clip(_np(pred.closed_prob), 1e-6, 1 - 1e-6), 2, axis=-1)
    par = pred.params
    closed = stats.norm.cdf(joint_angles, _np(par.closed_mean), _np(par.closed_scale))
    e = (np.asarray(joint_angles) - _np(pred.joint_mean)) / _np(pred.joint_scale)
    stopped = stats.norm.cdf(_np(warping.warp(torch.as_tensor(e), par.joint_df)))
    return c * closed + (1 - c) * stopped


def approach_pit(pred: Prediction, shortfall: np.ndarray) -> np.ndarray:
    """The predictive CDF of the approach shortfall at its reading, ``(n,)``: the mixture of the
    free Normal and the stopped warped Gaussian."""
    a = np.clip(_np(pred.approach_free_prob), 1e-6, 1 - 1e-6)
    par = pred.params
    free = stats.norm.cdf(shortfall, float(par.free_mean), float(par.free_scale))
    e = (np.asarray(shortfall) - _np(pred.approach_mean)) / _np(pred.approach_scale)
    stopped = stats.norm.cdf(_np(warping.warp(torch.as_tensor(e), par.approach_df)))
    return a * free + (1 - a) * stopped


def joint_point_prediction(pred: Prediction) -> np.ndarray:
    """The most likely regime's mean, ``(n, 6)``: the limit if ``closed_prob > 0.5``, else the GP mean."""
    closed = np.repeat(_np(pred.closed_prob) > 0.5, 2, axis=-1)
    return np.where(closed, _np(pred.params.closed_mean), _np(pred.joint_mean))


def per_grasp(pred: Prediction, data) -> dict:
    """Per-grasp quantities of the held-out metrics for a ``Prediction`` over a ``GraspDataset``
    of one grasp type (arrays over its ``n`` grasps)."""
    # A finger's pad probabilities are given that it was stopped: marginalise over the regime.
    stopped = np.repeat(1 - _np(pred.closed_prob), 2, axis=-1)
    pad_p = _np(pred.pad_prob).copy()
    pad_p[:, 1:] *= stopped
    readings = data.readings()
    return {"stable": data.stable, "stable_p": _np(pred.stable_prob), "epsilon": data.epsilon, "epsilon_mean": _np(pred.epsilon_mean),
            "joints": data.joint_angles, "joint_hat": joint_point_prediction(pred), "pit": joint_pit(pred, data.joint_angles),
            "pads": data.pads, "pad_p": pad_p, "approach_pit": approach_pit(pred, data.approach_shortfall),
            "free": ~_np(pred.params.approach_stopped(torch.as_tensor(data.approach_shortfall))), "free_p": _np(pred.approach_free_prob),
            "nlpd": -_np(single_attempt_log_prob(pred, readings))}


def single_attempt_log_prob(pred: Prediction, readings) -> "torch.Tensor":
    """``(n,)``: each grasp's readings' log density under its own prediction ``(n,)``, the grasps
    taken one at a time (``probgrasp.likelihood``: discrete terms, the continuous readings'
    Jacobian and their Gaussian within the attempt)."""
    return attempt_log_prob(pred, readings)


def accuracy_report(pred: Prediction | list, data=None) -> dict:
    """The held-out metrics of ``model_accuracy``: for one ``Prediction`` over a ``GraspDataset``,
    or pooled over a list of ``(prediction, dataset)`` pairs (one per grasp type)."""
    pairs = pred if isinstance(pred, list) else [(pred, data)]
    parts = [per_grasp(p, d) for p, d in pairs]
    a = {k: np.concatenate([part[k] for part in parts]) for k in parts[0]}
    pit, approach = a["pit"], a["approach_pit"]
    return {
        "shake_auc": roc_auc(a["stable"], a["stable_p"]),
        "shake_accuracy": float(np.mean((a["stable_p"] > 0.5) == a["stable"].astype(bool))),
        "shake_brier": brier(a["stable"], a["stable_p"]),
        "stable_fraction": float(np.mean(a["stable"])),
        "epsilon_r2": r2(a["epsilon"], a["epsilon_mean"]),
        "epsilon_rmse": rmse(a["epsilon"], a["epsilon_mean"]),
        "joint_rmse": rmse(a["joints"], a["joint_hat"]),
        "joint_rmse_per_joint": [rmse(a["joints"][:, j], a["joint_hat"][:, j]) for j in range(a["joints"].shape[1])],
        "joint_coverage95": float(np.mean((pit >= 0.025) & (pit <= 0.975))),
        "joint_coverage95_per_joint": np.mean((pit >= 0.025) & (pit <= 0.975), axis=0).tolist(),
        "pad_accuracy": float(np.mean((a["pad_p"] > 0.5) == a["pads"].astype(bool))),
        "pad_accuracy_per_pad": np.mean((a["pad_p"] > 0.5) == a["pads"].astype(bool), axis=0).tolist(),
        "pad_brier": brier(a["pads"], a["pad_p"]),
        "approach_coverage95": float(np.mean((approach >= 0.025) & (approach <= 0.975))),
        "approach_free_accuracy": float(np.mean((a["free_p"] > 0.5) == a["free"])),
        # Held-out negative log predictive density of a whole attempt's readings and outcome
        # (nats per grasp): the measure by which the sensor model's structure is chosen.
        "nlpd": float(np.mean(a["nlpd"])),
    }
