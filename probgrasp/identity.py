"""The object's identity as a latent site: the learned models of several objects, and their
predictions for particles that each carry their own object.

A prior with an ``object`` site (``probgrasp.priors.unknown_object``) gives every particle an
object index ``k`` into a list of known objects. ``ObjectModels`` holds those objects' learned
models in the same order; ``ObjectModels.for_particles(labels)`` binds them to the particles'
labels ``(N,)``, and its ``predict(r (*B, N, 3), ...)`` asks each object's models for its own
particles only (one batched call per object present) and returns an ``ObjectPrediction``: the
per-object predictions with the particle indices to scatter them back. Consumers that mix over
particles (the Pyro model's sites, expected stability and entropy) read the assembled
``(*B, N, ...)`` tensors or work per object and scatter; no loop over particles anywhere.

>>> models = ObjectModels.load(["box", "cylinder"])                        # doctest: +SKIP
>>> pred = models.for_particles(torch.tensor([0, 1, 1])).predict(torch.zeros(5, 3, 3), "side")  # doctest: +SKIP
>>> pred.stable_prob.shape                                                 # doctest: +SKIP
torch.Size([5, 3])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from probgrasp.gp.prediction import Prediction
from probgrasp.sensing import common_learning_rate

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
    """The learned models of the objects ``names`` (``probgrasp.model.GraspModels`` each), in the
    order of the prior's ``object`` site: particle label ``k`` is ``names[k]``.

    ``grasp_types`` are the types every object has (a candidate grasp is scored against every
    particle's object). ``predict`` needs the particles' labels: use ``for_particles``."""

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

    @property
    def bridged(self) -> bool:
        """Whether every object's models were calibrated for bridged beliefs (``LearnedGraspModels.bridged``).
        One belief holds every object; an object's stretch fitted on unbridged beliefs would read
        wider than calibrated in a bridged one, while a bridged object's calibration does not carry
        over anyway: over several objects every likelihood counts with the smallest rate
        (``learning_rate``), not its own."""
        return all(getattr(m, "bridged", False) for m in self.models)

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

    def learning_rate(self, grasp_type: str):
        """The learning rate of an update over these objects with a grasp of ``grasp_type``: the
        smallest of theirs (``sensing.common_learning_rate``), whatever objects the particles
        hold. Which objects still have particles must not change the likelihood: the Gibbs move
        scores a particle under each object in turn (all particles set to it), and the weights
        of one update and the next are compared."""
        return common_learning_rate([m.types[grasp_type].params for m in self.models])

    def for_particles(self, labels: torch.Tensor) -> "ParticleObjectModels":
        """These models bound to particles whose objects are ``labels (N,)`` (ints in ``[0, K)``)."""
        return ParticleObjectModels(self, labels)

    def predict(self, r, grasp_type, heads=None):
        raise TypeError("ObjectModels.predict needs to know each particle's object: predict with "
                        "models.for_particles(belief.values['object']) (expected_stability and expected_entropy do this)")


class ParticleObjectModels:
    """``ObjectModels`` bound to ``N`` particles' labels; ``predict`` over ``(*B, N, 3)``."""

    def __init__(self, models: ObjectModels, labels: torch.Tensor):
        labels = torch.as_tensor(labels)
        if labels.ndim != 1 or (labels.is_floating_point() and not (labels == labels.round()).all()):
            raise ValueError(f"labels must be (N,) object indices, got shape {tuple(labels.shape)}")
        labels = labels.long()
        if len(labels) and (labels.min() < 0 or labels.max() >= len(models)):
            raise ValueError(f"labels must lie in [0, {len(models)}) (objects {list(models.names)}), got {labels.unique().tolist()}")
        self.objects, self.labels = models, labels
        self.names, self.grasp_types, self.object_name = models.names, models.grasp_types, None
        self.groups = object_groups(labels, len(models))

    def predict(self, r: torch.Tensor, grasp_type: str, heads: tuple[str, ...] | None = None) -> "ObjectPrediction":
        """``r (*B, N, 3)`` relative poses, the last batch dimension the particles: each object's
        models on its own particles' poses."""
        return self._per_object(r, grasp_type, lambda m, sub: m.predict(sub, grasp_type) if heads is None else m.predict(sub, grasp_type, heads=heads))

    def predict_shifted(self, r: torch.Tensor, grasp_type: str, heads: tuple[str, ...] | None = None) -> "ObjectPrediction":
        """``predict`` as an attempt's likelihood needs it: each object's ``predict_shifted``
        (with its own pose offset, if it has one)."""
        def one(m, sub):
            predict = getattr(m, "predict_shifted", m.predict)
            return predict(sub, grasp_type) if heads is None else predict(sub, grasp_type, heads=heads)

        return self._per_object(r, grasp_type, one)

    def _per_object(self, r: torch.Tensor, grasp_type: str, predict) -> "ObjectPrediction":
        if r.shape[-2] != len(self.labels):
            raise ValueError(f"r has {r.shape[-2]} particles in its last batch dimension, the labels {len(self.labels)}")
        parts = [(k, index, predict(self.objects.models[k], r.index_select(-2, index))) for k, index in self.groups]
        return ObjectPrediction(parts, self.labels, self.objects.learning_rate(grasp_type))


@dataclass
class ObjectPrediction:
    """Predictions of batch ``(*B, N)`` whose particle ``n`` comes from its own object's models:
    ``parts`` lists ``(k, index (N_k,), Prediction of batch (*B, N_k))`` per object present,
    ``labels (N,)`` each particle's object. Reading a ``Prediction`` field (``stable_prob``...)
    gives it assembled, ``(*B, N, ...)``. ``map(fn)`` applies ``fn`` to every part, so ``fn``
    may index the leading dimensions ``B`` but not the particles (use ``select_particles``).
    ``learning_rate``: an update's with these readings (``ObjectModels.learning_rate``)."""

    parts: list[tuple[int, torch.Tensor, Prediction]]
    labels: torch.Tensor
    learning_rate: torch.Tensor | float

    @property
    def num_particles(self) -> int:
        return len(self.labels)

    @property
    def batch_shape(self) -> torch.Size:
        return self.parts[0][2].batch_shape[:-1] + torch.Size([self.num_particles])

    def __getattr__(self, name: str):
        if name in Prediction.TENSORS:
            return self.assemble(lambda p: getattr(p, name))
        raise AttributeError(name)

    def assemble(self, fn) -> torch.Tensor | None:
        """``fn(part) -> (*B, N_k, ...)`` of every part scattered into ``(*B, N, ...)``
        (``None`` where the parts have no such head)."""
        values = [fn(p) for _, _, p in self.parts]
        if values[0] is None:
            return None
        first = values[0]
        dim = len(self.parts[0][2].batch_shape) - 1  # the particles' dimension, the last of the batch
        shape = list(first.shape)
        shape[dim] = self.num_particles
        out = first.new_empty(shape)
        for (_, index, _), v in zip(self.parts, values):
            out.index_copy_(dim, index, v)
        return out

    def map(self, fn) -> "ObjectPrediction":
        return ObjectPrediction([(k, index, p.map(fn)) for k, index, p in self.parts], self.labels, self.learning_rate)

    def to(self, dtype: torch.dtype) -> "ObjectPrediction":
        return ObjectPrediction([(k, index, p.to(dtype)) for k, index, p in self.parts], self.labels, self.learning_rate)
