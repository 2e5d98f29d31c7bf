"""``ParticleBelief.update`` is a transaction: when it raises anything (bad readings, a grasp that
is not a Grasp, models that fail, NaN likelihoods, a KeyboardInterrupt in the middle of the MH
moves), the belief is exactly as it was: particles, weights, attempts, proposal scale and its
random generator. A later update then behaves as if the failed one had never been tried."""

import copy
import math

import pytest
import torch

from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.gp.prediction import Prediction, Readings, SensorParams
from probgrasp.inference.target import Target
from probgrasp.likelihood import GraspLikelihood
from probgrasp.pose import Grasp
from probgrasp.priors import gaussian_prior, mixture_prior

D = torch.float64
NOISE = 0.01


class ToyModels:
    """Joints 0 and 1 read the relative position with Gaussian noise; nothing else informs.
    ``fail_on``: the predict call (1-based) from which on it raises ``error``; ``nan``: predict NaN."""

    object_name = "toy"

    def __init__(self, fail_on: int | None = None, error: BaseException | None = None, nan: bool = False):
        self.calls, self.fail_on, self.error, self.nan = 0, fail_on, error, nan

    def predict(self, r, grasp_type, heads=None, skip=frozenset()):
        self.calls += 1
        if self.fail_on is not None and self.calls >= self.fail_on:
            raise self.error
        b = r.shape[:-1]
        full = lambda v, w: torch.full(b + (w,), v, dtype=D)  # noqa: E731
        mean = torch.zeros(b + (6,), dtype=D)
        mean[..., 0], mean[..., 1] = r[..., 0], r[..., 1]
        if self.nan:
            mean = mean * math.nan
        return Prediction(toy_params(), joint_mean=mean, joint_scale=full(NOISE, 6), closed_prob=full(0.0, 3), pad_prob=full(0.5, 7),
                          approach_free_prob=torch.full(b, 0.5, dtype=D), approach_mean=torch.zeros(b, dtype=D),
                          approach_scale=torch.ones(b, dtype=D), stable_prob=torch.full(b, 0.5, dtype=D),
                          epsilon_mean=torch.zeros(b, dtype=D), epsilon_var=torch.ones(b, dtype=D))


def toy_params():
    return SensorParams(joint_df=torch.full((6,), 1e6, dtype=D), approach_df=torch.tensor(5.0, dtype=D), closed_mean=torch.full((6,), 2.4, dtype=D),
                        closed_scale=torch.full((6,), 0.01, dtype=D), tied=False, tie_scale=torch.full((2,), 0.01, dtype=D),
                        free_mean=torch.tensor(0.0, dtype=D), free_scale=torch.tensor(1.0, dtype=D), reading_corr=torch.eye(7, dtype=D))


def reading(zx, zy):
    return Readings(torch.tensor([zx, zy, 0, 0, 0, 0], dtype=D), torch.zeros(7, dtype=D), torch.tensor(0.0, dtype=D), torch.tensor(0.0, dtype=D))


def make_belief(prior=None):
    """A belief with one attempt behind it that resamples and rejuvenates on every update."""
    belief = ParticleBelief.from_prior(prior or gaussian_prior(sigma_xy=0.02, kappa=20.0), 200, seed=3, models=ToyModels(),
                                       config=BeliefConfig(ess_threshold=1.0, mcmc_steps=4))
    belief.update(Grasp(0.0, 0.0, 0.0), reading(0.004, -0.003))
    return belief


def use(belief, models):
    """Swap the belief's models (and so its likelihood, which the update calls) for ``models``."""
    belief.models, belief.likelihood = models, GraspLikelihood(models)


def snapshot(belief):
    return {"dict": copy.deepcopy(belief.to_dict()), "attempts": list(belief.attempts), "scale": belief.scale.clone(),
            "generator": belief.generator.get_state().clone(), "values": {k: v.clone() for k, v in belief.values.items()},
            "log_weights": belief.log_weights.clone(), "models": belief.models, "likelihood": belief.likelihood}


def restore_models(belief, before):
    belief.models, belief.likelihood = before["models"], before["likelihood"]


def assert_unchanged(belief, before):
    assert belief.to_dict() == before["dict"]
    assert len(belief.attempts) == len(before["attempts"]) and all(a is b for a, b in zip(belief.attempts, before["attempts"]))
    assert torch.equal(belief.scale, before["scale"])
    assert torch.equal(belief.generator.get_state(), before["generator"])
    assert sorted(belief.values) == sorted(before["values"])
    assert all(torch.equal(belief.values[k], v) for k, v in before["values"].items())
    assert torch.equal(belief.log_weights, before["log_weights"])


def assert_later_update_unaffected(belief, models):
    """After the failure, an update gives what it gives on a belief that never saw the failure."""
    twin = make_belief()
    use(belief, models)
    use(twin, models)
    belief.update(Grasp(0.0, 0.0, math.pi / 2), reading(-0.002, 0.001))
    twin.update(Grasp(0.0, 0.0, math.pi / 2), reading(-0.002, 0.001))
    assert belief.to_dict() == twin.to_dict()


def test_snapshot_sees_a_successful_update():
    # The comparison is strong enough to notice any change an update makes.
    belief = make_belief()
    before = snapshot(belief)
    belief.update(Grasp(0.0, 0.0, 0.0), reading(0.001, 0.0))
    with pytest.raises(AssertionError):
        assert_unchanged(belief, before)


class NaNResult:
    joint_angles = [0.0, math.nan, 0.0, 0.0, 0.0, 0.0]
    pad_contacts = [False] * 7
    approach_shortfall = 0.0
    stable = False


@pytest.mark.parametrize("result", [NaNResult(), "readings", None, 3.0], ids=["nan-result", "string", "none", "number"])
def test_readings_refused_before_anything_changes(result):
    belief = make_belief()
    before = snapshot(belief)
    with pytest.raises((TypeError, ValueError)):
        belief.update(Grasp(0.0, 0.0, 0.0), result)
    assert_unchanged(belief, before)


def _readings_changed_after_construction(kind):
    z = reading(0.0, 0.0)
    if kind == "nan":
        z.joint_angles = torch.tensor([math.nan] * 6, dtype=D)
    elif kind == "shape":
        z.joint_angles = torch.zeros(5, dtype=D)
    else:
        z.pads = torch.full((7,), 0.5, dtype=D)
    return z


@pytest.mark.parametrize("kind", ["nan", "shape", "pads"])
def test_readings_broken_after_construction_leave_the_belief_as_it_was(kind):
    belief = make_belief()
    before = snapshot(belief)
    with pytest.raises((TypeError, ValueError)):
        belief.update(Grasp(0.0, 0.0, 0.0), _readings_changed_after_construction(kind))
    assert_unchanged(belief, before)
    assert_later_update_unaffected(belief, ToyModels())


@pytest.mark.parametrize("grasp", [(0.0, 0.0, 0.0), {"x": 0.0, "y": 0.0, "psi": 0.0}, None], ids=["tuple", "dict", "none"])
def test_a_grasp_that_is_not_a_grasp_leaves_the_belief_as_it_was(grasp):
    belief = make_belief()
    before = snapshot(belief)
    with pytest.raises((TypeError, ValueError, AttributeError)):
        belief.update(grasp, reading(0.0, 0.0))
    assert_unchanged(belief, before)
    assert_later_update_unaffected(belief, ToyModels())


@pytest.mark.parametrize("fail_on", [1, 2, 4], ids=["reweight", "rejuvenation-start", "mid-moves"])
@pytest.mark.parametrize("error", [RuntimeError("GP blew up"), KeyboardInterrupt()], ids=["error", "ctrl-c"])
def test_models_that_raise_inside_leave_the_belief_as_it_was(fail_on, error):
    belief = make_belief()
    before = snapshot(belief)
    use(belief, ToyModels(fail_on=fail_on, error=error))
    with pytest.raises(type(error)):
        belief.update(Grasp(0.0, 0.0, 0.0), reading(0.001, 0.0))
    assert belief.models.calls >= fail_on  # it really failed where intended
    restore_models(belief, before)
    assert_unchanged(belief, before)
    assert_later_update_unaffected(belief, ToyModels())


def test_nan_likelihoods_leave_the_belief_as_it_was():
    belief = make_belief()
    before = snapshot(belief)
    use(belief, ToyModels(nan=True))
    with pytest.raises(ValueError):
        belief.update(Grasp(0.0, 0.0, 0.0), reading(0.001, 0.0))
    restore_models(belief, before)
    assert_unchanged(belief, before)
    assert_later_update_unaffected(belief, ToyModels())


@pytest.mark.parametrize("target", ["mh_target", "attempt_log_likelihoods"])
@pytest.mark.parametrize("nth", [1, 3])
def test_keyboard_interrupt_during_rejuvenation_leaves_the_belief_as_it_was(monkeypatch, target, nth):
    belief = make_belief()
    before = snapshot(belief)
    calls = {"n": 0}
    if target == "mh_target":
        original = Target.__call__

        def interrupted(self, *args, **kwargs):
            calls["n"] += 1
            if calls["n"] == nth:
                raise KeyboardInterrupt
            return original(self, *args, **kwargs)

        monkeypatch.setattr(Target, "__call__", interrupted)
    else:  # the likelihood's rows, which the reweighting and every MH move call
        original = GraspLikelihood.attempt_log_likelihoods

        def interrupted(self, *args, **kwargs):
            calls["n"] += 1
            if calls["n"] == nth:
                raise KeyboardInterrupt
            return original(self, *args, **kwargs)

        monkeypatch.setattr(GraspLikelihood, "attempt_log_likelihoods", interrupted)
    with pytest.raises(KeyboardInterrupt):
        belief.update(Grasp(0.0, 0.0, 0.0), reading(0.001, 0.0))
    assert calls["n"] == nth
    monkeypatch.undo()
    assert_unchanged(belief, before)
    assert_later_update_unaffected(belief, ToyModels())


def test_failure_in_recovery_leaves_the_belief_as_it_was():
    # Readings no particle can explain send the update into recovery (a fresh broadened prior,
    # reweighted by every attempt); the models fail there.
    belief = make_belief()
    before = snapshot(belief)
    use(belief, ToyModels(fail_on=2, error=RuntimeError("GP blew up in recovery")))
    with pytest.raises(RuntimeError, match="recovery"), pytest.warns(RuntimeWarning):
        belief.update(Grasp(0.0, 0.0, 0.0), reading(1.3, 1.3))  # 1.3 m away: every likelihood far below the threshold
    restore_models(belief, before)
    assert_unchanged(belief, before)


def test_mixture_prior_belief_is_restored_with_its_discrete_site():
    belief = make_belief(mixture_prior([(-0.02, 0.0, 0.0), (0.02, 0.0, 0.0)], sigma_xy=0.01, kappa=20.0))
    before = snapshot(belief)
    use(belief, ToyModels(fail_on=3, error=KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        belief.update(Grasp(0.0, 0.0, 0.0), reading(0.001, 0.0))
    restore_models(belief, before)
    assert_unchanged(belief, before)


def test_update_without_models_changes_nothing():
    belief = ParticleBelief.from_prior(gaussian_prior(), 50, seed=1)
    before = snapshot(belief)
    with pytest.raises(ValueError, match="models"):
        belief.update(Grasp(0.0, 0.0, 0.0), reading(0.0, 0.0))
    assert_unchanged(belief, before)


def test_physical_mode_failure_keeps_the_transition():
    # After a move the target involves the saved transition; a failing update keeps it as it was.
    belief = make_belief()
    belief.propagate(torch.zeros(3, dtype=D), torch.tensor([0.004, 0.004, 0.04], dtype=D))
    before = snapshot(belief)
    use(belief, ToyModels(fail_on=2, error=KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        belief.update(Grasp(0.0, 0.0, 0.0), reading(0.001, 0.0))
    restore_models(belief, before)
    assert_unchanged(belief, before)
    assert belief.transition is not None and belief.to_dict()["transition"] == before["dict"]["transition"]
