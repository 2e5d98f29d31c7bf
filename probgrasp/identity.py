"""The object's identity as a latent site: several objects' models, and one likelihood over
particles that each carry their own object.

A prior with an ``object`` site (``probgrasp.priors.unknown_object``) gives every particle an
object index ``k`` into a list of known objects. ``ObjectModels`` holds those objects' learned
models in the same order; ``ObjectLikelihood`` their likelihoods (``probgrasp.likelihood``), and
scores every particle under its own object's: each object's likelihood on its own particles
(one batched call per object present), scattered back. No loop over particles anywhere.

The objects' likelihoods are compared with each other (which object is it?), so an update
counts every object's readings with one learning rate per grasp type, the smallest of theirs:
a tempered likelihood's scale is its power, and each object's own would favour the objects
believed most.

>>> likelihood = ObjectLikelihood.load(["box", "cylinder"])                 # doctest: +SKIP
>>> likelihood.log_likelihood(attempts, poses, labels).shape                 # doctest: +SKIP
torch.Size([1000])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from probgrasp.gp.prediction import Readings
from probgrasp.likelihood import LIKELIHOOD_HEADS, NextAttempt, NextAttempts, grasp_type, likelihood_for

OBJECT_SITE = "object"


def object_groups(labels: torch.Tensor, num_objects: int) -> list[tuple[int, torch.Tensor]]:
    """``(k, index (N_k,))`` for every object ``k`` with at least one particle among ``labels (N,)``."""
    labels = torch.as_tensor(labels).long()
    groups = []
    for k in range(num_objects):
        index = (labels == k).nonzero().reshape(-1)
        if len(index):
            groups.append((k, index))
    return groups


class ObjectModels:
    """The learned models of the objects ``names``, in the order of the prior's ``object`` site:
    particle label ``k`` is ``names[k]``. ``grasp_types`` are the types every object has (a
    candidate grasp is scored against every particle's object)."""

    def __init__(self, models: Sequence):
        models = tuple(models)
        if not models:
            raise ValueError("ObjectModels needs the models of at least one object")
        for m in models:
            if not callable(getattr(m, "predict", None)) or not isinstance(getattr(m, "object_name", None), str):
                raise TypeError(f"ObjectModels needs learned models with predict and object_name (load_models(NAME)), got {type(m).__name__}")
        self.names = tuple(m.object_name for m in models)
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"ObjectModels got the same object twice: {list(self.names)}")
        self.models = models
        types = [t for t in models[0].grasp_types if all(t in m.grasp_types for m in models[1:])]
        if not types:
            raise ValueError(f"the objects {list(self.names)} have no grasp type in common")
        self.grasp_types = tuple(types)
        self.object_name = None  # no single object: see names

    @classmethod
    def load(cls, names: Sequence[str], models_dir=None) -> "ObjectModels":
        """Every object's checkpoint (``probgrasp.gp.checkpoint.load_models``), in order."""
        from probgrasp.gp.checkpoint import load_models

        return cls([load_models(name, models_dir=models_dir) for name in names])

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"ObjectModels({list(self.names)})"

    def index(self, name: str) -> int:
        """The label of the object ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"object {name!r} is not among these models' objects {list(self.names)}") from None

    def of(self, name_or_index) -> object:
        """One object's models, by name or label."""
        return self.models[self.index(name_or_index) if isinstance(name_or_index, str) else int(name_or_index)]


class ObjectLikelihood:
    """The likelihood of particles that each carry their object's label: the objects'
    ``GraspLikelihood`` s (``likelihoods``, in label order), every method taking the particles'
    ``labels (N,)`` beside their poses."""

    def __init__(self, likelihoods: Sequence):
        self.likelihoods = tuple(likelihoods)
        self.names = tuple(lik.object_name for lik in self.likelihoods)
        self.models = ObjectModels([lik.models for lik in self.likelihoods])
        self.grasp_types = self.models.grasp_types
        self.object_name = None

    @classmethod
    def for_models(cls, models: ObjectModels) -> "ObjectLikelihood":
        """Each object's likelihood with its own calibration record (``likelihood_for``)."""
        return cls([likelihood_for(m) for m in models.models])

    @classmethod
    def load(cls, names: Sequence[str], models_dir=None) -> "ObjectLikelihood":
        return cls.for_models(ObjectModels.load(names, models_dir))

    def __repr__(self) -> str:
        return f"ObjectLikelihood({list(self.names)})"

    def of(self, name_or_index):
        """One object's likelihood, by name or label."""
        return self.likelihoods[self.models.index(name_or_index) if isinstance(name_or_index, str) else int(name_or_index)]

    def rate(self, kind: str) -> float:
        """The learning rate of an update with a grasp of ``kind``: the smallest of the objects',
        whatever objects the particles hold (which objects still have particles must not change
        the likelihood: the Gibbs move scores a particle under each object in turn)."""
        return min(lik.rate(kind) for lik in self.likelihoods)

    def _check(self, poses: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        labels = torch.as_tensor(labels)
        if labels.shape != poses.shape[:1]:
            raise ValueError(f"labels must be ({poses.shape[0]},) object indices, one per pose, got shape {tuple(labels.shape)}")
        labels = labels.long()
        if len(labels) and (labels.min() < 0 or labels.max() >= len(self.names)):
            raise ValueError(f"labels must lie in [0, {len(self.names)}) (objects {list(self.names)}), got {labels.unique().tolist()}")
        return labels

    def attempt_log_likelihoods(self, attempts: list, poses: torch.Tensor, labels: torch.Tensor, tempered: bool = True,
                                include_stable: bool = True) -> torch.Tensor:
        """``(T, N)``: ``GraspLikelihood.attempt_log_likelihoods``, particle ``n`` under its object's
        likelihood, tempered with the common rates."""
        poses = torch.as_tensor(poses, dtype=torch.float64)
        labels = self._check(poses, labels)
        out = torch.zeros(len(attempts), len(poses), dtype=torch.float64)
        for k, index in object_groups(labels, len(self.names)):
            out[:, index] = self.likelihoods[k].attempt_log_likelihoods(attempts, poses[index], tempered=False, include_stable=include_stable)
        if tempered and attempts:
            out = out * torch.tensor([self.rate(grasp_type(g)) for g, _ in attempts], dtype=torch.float64)[:, None]
        return out

    def log_likelihood(self, attempts: list, poses: torch.Tensor, labels: torch.Tensor, tempered: bool = True) -> torch.Tensor:
        return self.attempt_log_likelihoods(attempts, poses, labels, tempered).sum(0)

    def stable_prob(self, grasps, poses: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """``(G, N)``: each particle's own object's probability that the shake test holds."""
        poses = torch.as_tensor(poses, dtype=torch.float64)
        labels = self._check(poses, labels)
        out = torch.empty(len(grasps), len(poses), dtype=torch.float64)
        for k, index in object_groups(labels, len(self.names)):
            out[:, index] = self.likelihoods[k].stable_prob(grasps, poses[index])
        return out

    def next_attempt(self, attempts: list, grasps, poses: torch.Tensor, labels: torch.Tensor,
                     heads: tuple[str, ...] = LIKELIHOOD_HEADS) -> NextAttempts:
        """``GraspLikelihood.next_attempt`` with each particle under its own object: per candidate
        type an ``ObjectNextAttempt``."""
        poses = torch.as_tensor(poses, dtype=torch.float64)
        labels = self._check(poses, labels)
        groups = object_groups(labels, len(self.names))
        per_object = [(k, index, self.likelihoods[k].next_attempt(attempts, grasps, poses[index], heads)) for k, index in groups]
        parts = []
        for i, (index, _) in enumerate(per_object[0][2].parts):
            kind = grasps.approach[int(index[0])]
            parts.append((index, ObjectNextAttempt([(k, ix, nxt.parts[i][1]) for k, ix, nxt in per_object], labels, self.rate(kind))))
        return NextAttempts(parts, len(grasps))


@dataclass
class ObjectNextAttempt:
    """``NextAttempt`` over particles of several objects: ``parts`` lists ``(k, index (N_k,),
    NextAttempt over those particles)``, ``labels (N,)`` each particle's object, ``rate`` the
    objects' common learning rate. The same interface as ``NextAttempt``."""

    parts: list[tuple[int, torch.Tensor, NextAttempt]]
    labels: torch.Tensor
    rate: float

    @property
    def num_grasps(self) -> int:
        return self.parts[0][2].num_grasps

    @property
    def num_particles(self) -> int:
        return len(self.labels)

    def _assemble(self, values: list[torch.Tensor]) -> torch.Tensor:
        """Per-object ``(..., N_k)`` tensors scattered into ``(..., N)``."""
        out = values[0].new_empty(values[0].shape[:-1] + (self.num_particles,))
        for (_, index, _), v in zip(self.parts, values):
            out[..., index] = v
        return out

    @property
    def stable_prob(self) -> torch.Tensor:
        return self._assemble([p.stable_prob for _, _, p in self.parts])

    def rows(self, index) -> "ObjectNextAttempt":
        return ObjectNextAttempt([(k, ix, p.rows(index)) for k, ix, p in self.parts], self.labels, self.rate)

    def to(self, dtype: torch.dtype) -> "ObjectNextAttempt":
        return ObjectNextAttempt([(k, ix, p.to(dtype)) for k, ix, p in self.parts], self.labels, self.rate)

    def log_prob(self, readings: Readings, include_stable: bool = True, tempered: bool = True) -> torch.Tensor:
        """``(G, K, N)``: each particle's own object's conditional density of the readings."""
        out = self._assemble([p.log_prob(readings, include_stable, tempered=False) for _, _, p in self.parts])
        return out * self.rate if tempered else out

    def sample(self, particle_index: torch.Tensor, seed: int, dtype: torch.dtype = torch.float64) -> Readings:
        """Readings ``(G, K)`` at the particles ``particle_index`` (``(K,)`` or ``(G, K)``), each from
        its own object's model, with the same random numbers for every object (seeded by ``seed``)."""
        G = self.num_grasps
        index = particle_index.expand(G, particle_index.shape[-1])
        labels = self.labels[index]  # (G, K)
        out = None
        for k, members, p in self.parts:
            position = torch.zeros(self.num_particles, dtype=torch.long)
            position[members] = torch.arange(len(members))
            readings = p.sample(position[index], seed, dtype)
            if out is None:
                out = readings
                continue
            mine = labels == k
            out = Readings(*(torch.where(mine[(...,) + (None,) * (getattr(readings, n).dim() - 2)], getattr(readings, n), getattr(out, n))
                             for n in ("joint_angles", "pads", "approach", "stable")))
        return out
