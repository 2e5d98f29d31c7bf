"""Bad input at every public boundary ends in a clear error (``TypeError`` or ``ValueError``
naming the argument), before any work is done, and leaves beliefs and files as they were.

Property-based (Hypothesis) over random bad values of each kind, plus the specific cases of
issue 13. The transactional belief update is tested in ``test_transactional_update.py``.
"""

import copy
import json
import math
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pyro
import pyro.distributions as dist
import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from probgrasp import Grasp, Pose2D, run_episode
from probgrasp.belief import BeliefConfig, ParticleBelief
from probgrasp.gp.prediction import Readings
from probgrasp.planning import make_planner
from probgrasp.pose import SPREAD_LIMIT, as_pose2d
from probgrasp.priors import gaussian_prior, large_uncertainty, mixture_prior, uniform_prior

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
CLEAR = (TypeError, ValueError)

# -- strategies ------------------------------------------------------------------------------
non_finite = st.sampled_from([math.nan, math.inf, -math.inf])
not_a_number = st.one_of(st.booleans(), st.text(max_size=4), st.none(), st.lists(st.floats(-1, 1), min_size=2, max_size=3),
                         st.dictionaries(st.text(max_size=2), st.integers(), max_size=2))
bad_real = st.one_of(non_finite, not_a_number)
negative = st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False)
bad_count = st.one_of(st.integers(max_value=0), st.floats(0.5, 100.0), st.booleans(), st.text(max_size=3), st.none())


def raises_naming(name, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` raises ``TypeError``/``ValueError`` whose message names ``name``."""
    with pytest.raises(CLEAR) as info:
        fn(*args, **kwargs)
    assert name in str(info.value), f"{name!r} not named in: {info.value}"
    return info.value


# -- Grasp and Pose2D ------------------------------------------------------------------------
@FAST
@given(field=st.sampled_from(["x", "y", "psi", "spread"]), value=bad_real)
def test_grasp_refuses_non_numbers(field, value):
    kwargs = {"x": 0.0, "y": 0.0, "psi": 0.0, "spread": 0.0, field: value}
    raises_naming(f"Grasp.{field}", Grasp, **kwargs)


def test_grasp_refuses_bools():
    raises_naming("Grasp.x", Grasp, True, 0, 0)


@FAST
@given(spread=st.one_of(negative, st.floats(min_value=SPREAD_LIMIT + 1e-9, allow_nan=False, allow_infinity=False)))
def test_grasp_spread_outside_the_joint_limits(spread):
    raises_naming("Grasp.spread", Grasp, 0.0, 0.0, 0.0, spread=spread)


@FAST
@given(x=st.floats(-0.5, 0.5), psi=st.floats(-20, 20), spread=st.floats(0.0, SPREAD_LIMIT), approach=st.sampled_from(["side", "top"]))
def test_good_grasps_round_trip(x, psi, spread, approach):
    grasp = Grasp(x, -x, psi, approach, spread)
    assert -math.pi < grasp.psi <= math.pi and Grasp.from_dict(grasp.to_dict()) == grasp


def test_spread_limit_matches_the_hand():
    from probgrasp.sim import hand

    assert SPREAD_LIMIT == hand.SPREAD_LIMIT


@pytest.mark.parametrize("data, name", [({"x": 0, "y": 0}, "psi"), ({"x": 0, "y": 0, "psi": 0, "speed": 1}, "speed"),
                                        ([0, 0, 0], "dict"), ({"x": 0, "y": 0, "psi": 0, "approach": "under"}, "approach")])
def test_grasp_from_dict_refuses(data, name):
    raises_naming(name, Grasp.from_dict, data)


@FAST
@given(field=st.sampled_from(["x", "y", "theta"]), value=not_a_number.filter(lambda v: not isinstance(v, list)))
def test_pose2d_refuses_non_numbers(field, value):
    kwargs = {"x": 0.0, "y": 0.0, "theta": 0.0, field: value}
    raises_naming(f"Pose2D.{field}", Pose2D, **kwargs)


def test_pose2d_refuses_shapes_that_do_not_broadcast():
    raises_naming("broadcast", Pose2D, torch.zeros(2), torch.zeros(3), 0.0)


@FAST
@given(value=st.one_of(st.lists(st.floats(-1, 1), max_size=6).filter(lambda v: len(v) != 3), st.lists(non_finite, min_size=3, max_size=3),
                       st.text(max_size=3), st.none(), st.fixed_dictionaries({"x": st.floats(-1, 1), "y": st.floats(-1, 1)})))
def test_as_pose2d_refuses(value):
    raises_naming("true_pose", as_pose2d, value, "true_pose")


# -- GraspResult parsing ---------------------------------------------------------------------
def valid_result_dict():
    return {"object": "box", "grasp": Grasp(0.0, 0.0, 0.0).to_dict(), "object_pose": [0.0, 0.01, 0.2], "joint_angles": [0.5] * 6,
            "pad_contacts": [False, True, False, True, False, True, False],
            "contacts": {"links": ["f1_prox"], "points": [[0.0, 0.0, 0.07]], "normals": [[1.0, 0.0, 0.0]], "forces": [1.5]},
            "epsilon": 0.1, "stable": True, "object_pose_after": [0.0, 0.01, 0.2], "object_upright_after": True, "approach_depth": 0.3,
            "palm_pose": [0.0, 0.0, 0.07, 0.0, 0.0, 0.0, 1.0], "num_steps": 900, "approach_stop": "object",
            "trajectory": []}


BAD_RESULT_FIELDS = {
    "stable": st.one_of(st.sampled_from(["False", "True", 1.5, 0, 1, None]), st.floats()),
    "object_upright_after": st.sampled_from(["yes", 2, None]),
    "joint_angles": st.one_of(st.just("abc"), st.lists(st.floats(-1, 1), max_size=8).filter(lambda v: len(v) != 6),
                              st.lists(st.one_of(non_finite, st.text(max_size=2), st.booleans()), min_size=6, max_size=6)),
    "pad_contacts": st.one_of(st.lists(st.booleans(), max_size=9).filter(lambda v: len(v) != 7),
                              st.lists(st.sampled_from(["False", 0.5, None]), min_size=7, max_size=7)),
    "epsilon": st.one_of(bad_real, negative),
    "object_pose": st.one_of(st.lists(st.floats(-1, 1), max_size=5).filter(lambda v: len(v) != 3), st.lists(non_finite, min_size=3, max_size=3)),
    "palm_pose": st.lists(st.floats(-1, 1), max_size=9).filter(lambda v: len(v) != 7),
    "num_steps": st.one_of(st.integers(max_value=-1), st.floats(0, 10), st.booleans()),
    "approach_stop": st.one_of(st.text(max_size=4), st.none(), st.integers()),
    "object": st.one_of(st.integers(), st.none()),
    "contacts": st.one_of(st.none(), st.just({"links": ["f1_prox"]}),
                          st.just({"links": ["f1_prox"], "points": [], "normals": [[1.0, 0.0, 0.0]], "forces": [1.0]})),
}


@FAST
@given(data=st.data(), field=st.sampled_from(sorted(BAD_RESULT_FIELDS)))
def test_grasp_result_from_dict_refuses_bad_fields(data, field):
    bad = {**valid_result_dict(), field: data.draw(BAD_RESULT_FIELDS[field])}
    raises_naming(f"GraspResult.{field}", _parse, bad)


def _parse(d):
    from probgrasp.sim import GraspResult

    return GraspResult.from_json(json.dumps(d))


@pytest.mark.parametrize("stable", ["False", 1.5, "true"])
def test_stable_must_be_a_boolean(stable):
    # issue 13: "False" was counted as stable, and 1.5 accepted
    raises_naming("GraspResult.stable", _parse, {**valid_result_dict(), "stable": stable})


def test_grasp_result_missing_unknown_and_not_json():
    d = valid_result_dict()
    del d["epsilon"]
    raises_naming("epsilon", _parse, d)
    raises_naming("colour", _parse, {**valid_result_dict(), "colour": "red"})
    from probgrasp.sim import GraspResult

    raises_naming("JSON", GraspResult.from_json, "{not json")
    raises_naming("Grasp.spread", _parse, {**valid_result_dict(), "grasp": {"x": 0, "y": 0, "psi": 0, "spread": -5}})
    good = GraspResult.from_dict(valid_result_dict())
    assert GraspResult.from_json(good.to_json()) == good


# -- Readings --------------------------------------------------------------------------------
@FAST
@given(joints=st.one_of(st.lists(st.floats(-1, 1), max_size=8).filter(lambda v: len(v) != 6),
                        st.lists(st.one_of(st.floats(-1, 1), non_finite), min_size=6, max_size=6).filter(lambda v: not all(map(math.isfinite, v)))))
def test_readings_refuse_bad_joint_angles(joints):
    raises_naming("joint_angles", Readings, joints, [0.0] * 7, 0.0, 0.0)


@FAST
@given(pads=st.lists(st.floats(-2, 2), min_size=7, max_size=7).filter(lambda v: any(p not in (0.0, 1.0) for p in v)),
       stable=st.floats(-2, 2).filter(lambda s: s not in (0.0, 1.0)))
def test_readings_refuse_pads_and_outcomes_other_than_0_or_1(pads, stable):
    raises_naming("Readings.pads", Readings, [0.0] * 6, pads, 0.0, 0.0)
    raises_naming("Readings.stable", Readings, [0.0] * 6, [0.0] * 7, 0.0, stable)


@FAST
@given(approach=st.one_of(non_finite, st.lists(st.floats(0, 1), min_size=1, max_size=3), st.text(max_size=2)))
def test_readings_refuse_a_bad_approach_reading(approach):
    raises_naming("approach", Readings, [0.0] * 6, [0.0] * 7, approach, 0.0)


def test_readings_refuse_mismatched_batches_and_non_numbers():
    raises_naming("batch shape", Readings, torch.zeros(2, 6), torch.zeros(2, 7), torch.zeros(2), torch.zeros(3))
    raises_naming("joint_angles", Readings, "abc", [0.0] * 7, 0.0, 0.0)
    raises_naming("pads", Readings, [0.0] * 6, torch.ones(7, dtype=torch.bool), 0.0, 0.0)


# -- BeliefConfig and priors -----------------------------------------------------------------
BAD_CONFIG = {
    "ess_threshold": st.one_of(bad_real, negative, st.floats(1.0001, 10)),
    "mcmc_steps": bad_count,
    "initial_scale": st.one_of(st.tuples(negative, st.just(0.004), st.just(0.04)), st.just((0.004, 0.004)), st.just("abc"),
                               st.tuples(st.just(0.004), non_finite, st.just(0.04))),
    "min_scale": st.tuples(st.floats(0.1, 1.0), st.just(1e-4), st.just(1e-3)),  # above max_scale's x
    "max_scale": st.tuples(st.just(0.05), st.just(0.05), st.floats(1e-6, 1e-4)),  # below initial_scale's theta
    "target_accept": st.one_of(bad_real, st.floats(1.0, 10.0), st.floats(-10.0, 0.0)),
    "adapt_rate": st.one_of(bad_real, negative),
    "recovery_broadening": st.one_of(bad_real, st.floats(-10, 0)),
    "min_log_likelihood": st.one_of(st.just(math.nan), not_a_number),
    "bridging": st.one_of(st.integers(), st.text(max_size=3), st.floats(), st.none()),  # True or False only
    "max_bridges": bad_count,
}


@FAST
@given(data=st.data(), field=st.sampled_from(sorted(BAD_CONFIG)))
def test_belief_config_refuses_bad_fields(data, field):
    value = data.draw(BAD_CONFIG[field])
    message = str(raises_naming("BeliefConfig", BeliefConfig, **{field: value}))
    assert field in message or (field in ("min_scale", "max_scale", "initial_scale") and "min_scale <= initial_scale" in message)


@pytest.mark.parametrize("kwargs", [dict(initial_scale=(-0.004, 0.004, 0.04)), dict(target_accept=5), dict(min_scale=(1.0, 1.0, 1.0)),
                                    dict(mcmc_steps=0)])
def test_belief_config_issue_cases(kwargs):
    raises_naming("BeliefConfig", BeliefConfig, **kwargs)


@pytest.mark.parametrize("field, value", [("kernel", "nuts"), ("nuts_warmup", 5), ("nuts_samples", 5)])
def test_a_saved_config_with_a_removed_field_is_refused_naming_it(field, value):
    # NUTS was removed: a config saved with its fields names them instead of loading half of it.
    raises_naming(field, BeliefConfig.from_dict, {**BeliefConfig().__dict__, field: value})


@FAST
@given(which=st.sampled_from(["sigma_xy", "kappa"]), value=st.one_of(bad_real, negative, st.just(0.0)))
def test_priors_refuse_bad_scales(which, value):
    if not (which == "kappa" and value == 0.0):  # gaussian_prior's kappa=0 is the uniform heading
        raises_naming(which, gaussian_prior, **{which: value})
    raises_naming(which, mixture_prior, [(0, 0, 0)], **{which: value})


@FAST
@given(mean=st.one_of(st.lists(st.floats(-1, 1), max_size=5).filter(lambda v: len(v) != 3), st.lists(non_finite, min_size=3, max_size=3),
                      st.just((True, 0, 0)), st.text(max_size=3)))
def test_priors_refuse_bad_means(mean):
    raises_naming("mean", gaussian_prior, mean)


def test_uniform_and_mixture_priors_refuse():
    raises_naming("low < high", uniform_prior, (0, 0, 0), (1, 1, -1))
    raises_naming("high", uniform_prior, (0, 0, 0), (1, 1, "x"))
    raises_naming("weights", mixture_prior, [(0, 0, 0), (1, 0, 0)], weights=[1, -1])


# -- ParticleBelief construction and from_dict -----------------------------------------------
class ToyModels:
    object_name = "box"

    def predict(self, r, grasp_type, heads=None, skip=frozenset()):  # never called in these tests
        raise AssertionError("no inference expected")


@FAST
@given(n=bad_count)
def test_from_prior_refuses_bad_particle_counts(n):
    raises_naming("num_particles", ParticleBelief.from_prior, gaussian_prior(), n)


def test_from_prior_refuses_a_prior_with_an_infinite_scale_and_bad_arguments():
    def infinite():
        pyro.sample("x", dist.Normal(0.0, math.inf, validate_args=False))
        pyro.sample("y", dist.Normal(0.0, 0.01))
        pyro.sample("theta", dist.VonMises(0.0, 4.0))

    raises_naming("non-finite values for x", ParticleBelief.from_prior, infinite, 10)
    raises_naming("config", ParticleBelief.from_prior, gaussian_prior(), 10, config={"ess_threshold": 0.5})
    raises_naming("models", ParticleBelief.from_prior, gaussian_prior(), 10, models="box")
    raises_naming("seed", ParticleBelief.from_prior, gaussian_prior(), 10, seed=-1)


def saved_belief():
    prior = mixture_prior([(0, 0, 0), (0.02, 0, 0)])
    belief = ParticleBelief.from_prior(prior, 20, seed=1)
    belief.attempts.append((Grasp(0.0, 0.0, 0.0), Readings([0.1] * 6, [0.0] * 7, 0.02, 0.0)))
    return prior, belief


def _corrupt(data, draw):
    kind = draw(st.sampled_from(["nan-log-weight", "short-log-weights", "all-minus-inf", "nan-value", "short-values", "missing-key",
                                 "unknown-site", "bad-config", "bad-attempt", "bad-scale", "bad-seed", "string-weights", "bad-transition"]))
    n = len(data["log_weights"])
    i = draw(st.integers(0, n - 1))
    if kind == "nan-log-weight":
        data["log_weights"][i] = math.nan
    elif kind == "short-log-weights":
        data["log_weights"] = data["log_weights"][:i]
    elif kind == "all-minus-inf":
        data["log_weights"] = [-math.inf] * n
    elif kind == "nan-value":
        data["values"][draw(st.sampled_from(["x", "y", "theta"]))][i] = draw(non_finite)
    elif kind == "short-values":
        data["values"]["y"] = data["values"]["y"][:i]
    elif kind == "missing-key":
        del data[draw(st.sampled_from(sorted(k for k in data if k != "transition")))]  # transition is optional
    elif kind == "unknown-site":
        data["values"]["bogus"] = [0.0] * n
    elif kind == "bad-config":
        data["config"]["target_accept"] = draw(st.sampled_from([5, -1, math.nan, "x"]))
    elif kind == "bad-attempt":
        data["attempts"][0]["joint_angles"] = draw(st.sampled_from([[math.nan] * 6, [0.0] * 5, "abc"]))
    elif kind == "bad-scale":
        data["scale"] = draw(st.sampled_from([[0.0, 0.1, 0.1], [0.1, 0.1], [math.nan] * 3]))
    elif kind == "bad-seed":
        data["seed"] = draw(st.sampled_from([-1, 1.5, "0", True]))
    elif kind == "bad-transition":
        good = {"ancestors": [[0.0, 0.0, 0.0]] * n, "mean": [0.0] * 3, "std": [0.01] * 3, "since": 1}
        key, value = draw(st.sampled_from([("ancestors", [[0.0, 0.0, 0.0]] * (n - 1)), ("std", [-0.01] * 3), ("mean", [math.nan] * 3),
                                           ("since", 5), ("since", -1), ("std", "abc")]))
        data["transition"] = {**good, key: value}
    else:
        data["log_weights"] = ["0"] * n
    return kind


@FAST
@given(data=st.data())
def test_from_dict_refuses_corrupt_beliefs_and_changes_nothing(data):
    prior, belief = saved_belief()
    saved = belief.to_dict()
    corrupt = copy.deepcopy(saved)
    _corrupt(corrupt, data.draw)
    given_copy = copy.deepcopy(corrupt)
    with pytest.raises(CLEAR):
        ParticleBelief.from_dict(corrupt, prior)
    assert json.dumps(corrupt, sort_keys=True) == json.dumps(given_copy, sort_keys=True)  # the input is not mutated
    assert belief.to_dict() == saved
    assert ParticleBelief.from_dict(saved, prior).to_dict() == saved  # the good one still loads


# -- planners and episodes -------------------------------------------------------------------
BAD_OPTIONS = {"num_grasps": bad_count, "num_samples": bad_count, "tau": st.one_of(bad_real, negative)}


@FAST
@given(data=st.data(), option=st.sampled_from(sorted(BAD_OPTIONS)))
def test_planner_options_are_checked(data, option):
    raises_naming(option, make_planner, "informative", **{option: data.draw(BAD_OPTIONS[option])})


def test_hybrid_lambda_is_checked():
    raises_naming("lam", make_planner, "hybrid", lam=math.nan)


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if an episode loads models, plans or simulates: refusals come first."""
    import probgrasp.gp.checkpoint as checkpoint
    from probgrasp.planning.planners import Planner
    from simulators import world_class

    def work(*args, **kwargs):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(checkpoint, "load_models", work)
    monkeypatch.setattr(Planner, "decide", work)
    monkeypatch.setattr(world_class(), "execute", work)


class OtherObjectModels(ToyModels):
    object_name = "cylinder"


EPISODE_CASES = [
    (dict(num_particles=0), "num_particles"), (dict(num_particles=2.5), "num_particles"), (dict(method="best"), "method"),
    (dict(object="teapot"), "object"), (dict(models=OtherObjectModels()), "cylinder"), (dict(attempts=True), "attempts"),
    (dict(true_pose=(0.0, 0.0)), "true_pose"), (dict(true_pose={"x": 0.0}), "true_pose"), (dict(true_pose=(0.0, math.nan, 0.0)), "true_pose"),
    (dict(true_pose=Pose2D(0.9, 0.0, 0.0), models=ToyModels()), "off the table"), (dict(planner_options={"num_grasps": 0}), "num_grasps"),
    (dict(planner_options={"num_samples": -1}), "num_samples"), (dict(planner_options={"tau": math.nan}), "tau"),
    (dict(planner_options={"grasps": 10}), "grasps"), (dict(planner_options={"seed": 1}), "seed"), (dict(planner_options=[1]), "planner_options"),
    (dict(seed=-3), "seed"), (dict(belief_config={"ess_threshold": 0.5}), "belief_config"), (dict(progress="yes"), "progress"),
    (dict(prior="large"), "prior"), (dict(recording=7), "recording"),
]


@pytest.mark.parametrize("kwargs, name", EPISODE_CASES, ids=[name for _, name in EPISODE_CASES])
def test_run_episode_refuses_before_any_work(no_work, kwargs, name):
    args = {"prior": large_uncertainty(), "object": "box", "method": "informative", "attempts": 2, **kwargs}
    raises_naming(name, run_episode, **args)


def test_recording_into_a_directory_is_refused_first_and_leaves_nothing(no_work, tmp_path):
    target = tmp_path / "episode.rrd"
    target.mkdir()
    raises_naming("directory", run_episode, large_uncertainty(), "box", recording=target)
    blocker = tmp_path / "file"
    blocker.write_text("keep")
    raises_naming("is a file", run_episode, large_uncertainty(), "box", recording=blocker / "episode.rrd")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["episode.rrd", "file"] and blocker.read_text() == "keep"


# -- the simulator's entry -------------------------------------------------------------------
@pytest.fixture(scope="module")
def world():
    from simulators import world_class

    with world_class()("box", seed=0) as w:
        yield w


@FAST
@given(distance=st.floats(0.35, 1e4), angle=st.floats(-math.pi, math.pi), psi=st.floats(-math.pi, math.pi),
       approach=st.sampled_from(["side", "top"]))
def test_grasps_beyond_reach_or_off_the_table_are_refused(world, distance, angle, psi, approach):
    # 0.35 m is beyond the hand's reach of the box (~0.26 m). A top grasp is refused when its grasp
    # point is that far; a side grasp when its whole approach is: here it runs square to the line
    # to the object, so the grasp point is the approach's closest point.
    grasp = Grasp(distance * math.cos(angle), distance * math.sin(angle), psi, approach)
    if approach == "side":
        grasp = Grasp(grasp.x, grasp.y, angle + math.pi / 2, approach)  # approach passes by, never towards the object
    with pytest.raises(ValueError, match="reach|off the table"):
        world.check_grasp(grasp, (0.0, 0.0, 0.0))


@FAST
@given(dx=st.floats(-0.05, 0.05), dy=st.floats(-0.05, 0.05), psi=st.floats(-math.pi, math.pi), approach=st.sampled_from(["side", "top"]))
def test_grasps_near_the_object_are_accepted(world, dx, dy, psi, approach):
    world.check_grasp(Grasp(dx, dy, psi, approach), (0.0, 0.0, 0.0))


def test_a_grasp_beyond_the_object_along_its_approach_is_accepted(world):
    # The hand passes through the object's place on its way: the guarded approach stops on it.
    world.check_grasp(Grasp(0.25, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_execute_refuses_far_grasps_non_grasps_and_bad_poses_before_simulating(world):
    raises_naming("reach", world.execute, Grasp(0.4, 0.0, math.pi / 2), (0.0, -0.3, 0.0))
    raises_naming("grasp", world.execute, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    raises_naming("object_pose", world.execute, Grasp(0.0, 0.0, 0.0), (0.0, 0.0))
    raises_naming("object_pose", world.execute, Grasp(0.0, 0.0, 0.0), {"x": 0.0, "y": 0.0})
    raises_naming("trace_every", world.execute, Grasp(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), trace_every=-1)


def test_a_kilometre_away_is_refused_and_a_closed_world_says_so():
    from simulators import world_class

    w = world_class()("box")
    raises_naming("off the table", w.execute, Grasp(1000.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))
    w.close()
    with pytest.raises(RuntimeError, match="closed"):
        w.execute(Grasp(0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


# -- files -----------------------------------------------------------------------------------
def test_recorder_leaves_nothing_behind_on_an_exception(tmp_path):
    from probgrasp.record import EpisodeRecorder

    with pytest.raises(KeyError):
        with EpisodeRecorder(tmp_path / "out" / "episode.rrd", "box"):
            raise KeyError("boom")
    assert [p.name for p in (tmp_path / "out").iterdir()] == []
    with EpisodeRecorder(tmp_path / "out" / "episode.rrd", "box"):
        pass
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["episode.rrd"]


def test_recorder_refuses_a_directory_or_a_file_parent(tmp_path):
    from probgrasp.record import EpisodeRecorder

    raises_naming("directory", EpisodeRecorder, tmp_path, "box")
    (tmp_path / "f").write_text("x")
    raises_naming("is a file", EpisodeRecorder, tmp_path / "f" / "e.rrd", "box")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_sigterm_during_a_recording_leaves_no_partial_file(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        from probgrasp.record import EpisodeRecorder
        from probgrasp.runner import sigterm_as_exit
        with sigterm_as_exit(), EpisodeRecorder({str(tmp_path / 'episode.rrd')!r}, "box"):
            print("recording", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=Path(__file__).parents[1])
    try:
        assert proc.stdout.readline().strip() == "recording"
        assert any(tmp_path.iterdir())  # the partial file exists while recording
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A valid (untrained) box checkpoint of the current format: every head at its inducing
    points' initial values. Built, not trained, so that the test needs no simulation."""
    from probgrasp.gp.checkpoint import save_models
    from probgrasp.gp.models import HEAD_LIKELIHOOD, HEAD_OUTPUTS, HEADS, GraspTypeModels, LearnedGraspModels, TrainConfig
    from probgrasp.gp.svgp import BatchSVGP, make_likelihood

    d = torch.float64
    heads = {h: (BatchSVGP(torch.randn(HEAD_OUTPUTS[h], 4, 4, dtype=d)).to(d), make_likelihood(HEAD_LIKELIHOOD[h], HEAD_OUTPUTS[h]).to(d))
             for h in HEADS}
    constants = {"closed_mean": torch.full((6,), 1.0, dtype=d), "closed_scale": torch.full((6,), 0.02, dtype=d), "tied": False,
                 "tie_scale": torch.full((2,), 0.01, dtype=d), "free_mean": torch.tensor(0.0, dtype=d),
                 "free_scale": torch.tensor(0.01, dtype=d), "joint_df": torch.full((6,), 5.0, dtype=d), "approach_df": torch.tensor(5.0, dtype=d),
                 "reading_corr": torch.eye(7, dtype=d), "joint_logscale_centre": torch.zeros(6, dtype=d),
                 "approach_logscale_centre": torch.tensor(0.0, dtype=d)}
    models = LearnedGraspModels("box", {"side": GraspTypeModels(heads, constants, TrainConfig(num_inducing=4))}, {"seed": 0})
    return save_models(models, tmp_path_factory.mktemp("ckpt") / "models.pt")


def _resaved(tmp_path, source, change):
    """``source`` with ``change(payload)`` applied and a sidecar whose hash matches the new file."""
    import hashlib

    from probgrasp.gp.checkpoint import sidecar_path

    payload = torch.load(source, weights_only=True)
    change(payload)
    path = tmp_path / "models.pt"
    torch.save(payload, path)
    sidecar = json.loads(sidecar_path(source).read_text())
    sidecar["checkpoint_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    sidecar_path(path).write_text(json.dumps(sidecar))
    return path


def _nan_mean(p):
    p["types"]["side"]["heads"]["joints"]["model"]["variational_strategy._variational_distribution.variational_mean"][0, 0] = math.nan


def _short_points(p):
    head = p["types"]["side"]["heads"]["pads"]["model"]
    head["variational_strategy.inducing_points"] = head["variational_strategy.inducing_points"][:, :2]


def _wrong_outputs(p):
    head = p["types"]["side"]["heads"]["closed"]["model"]
    head["mean_module.raw_constant"] = torch.zeros(5, dtype=torch.float64)


def _bad_scale(p):
    p["types"]["side"]["constants"]["closed_scale"] = -p["types"]["side"]["constants"]["closed_scale"]


def _nan_constant(p):
    p["types"]["side"]["constants"]["free_mean"] = torch.tensor(math.nan, dtype=torch.float64)


def _bad_df(p):
    p["types"]["side"]["constants"]["joint_df"] = torch.zeros(6, dtype=torch.float64)


def _no_corr(p):
    del p["types"]["side"]["constants"]["reading_corr"]


def _asymmetric_corr(p):
    corr = torch.eye(7, dtype=torch.float64)
    corr[0, 1] = 0.5
    p["types"]["side"]["constants"]["reading_corr"] = corr


def _indefinite_corr(p):
    corr = torch.full((7, 7), -0.5, dtype=torch.float64)  # symmetric, unit diagonal, not positive definite
    corr.fill_diagonal_(1.0)
    p["types"]["side"]["constants"]["reading_corr"] = corr


def _no_head(p):
    del p["types"]["side"]["heads"]["stable"]


def _unchanged(p):
    pass


@pytest.mark.parametrize("change, named", [(_nan_mean, "side.joints.model"), (_short_points, "side.pads inducing points"),
                                           (_wrong_outputs, "closed head has 3 output"), (_bad_scale, "closed_scale"),
                                           (_nan_constant, "free_mean"), (_bad_df, "joint_df"), (_no_corr, "reading_corr"),
                                           (_asymmetric_corr, "reading_corr"), (_indefinite_corr, "reading_corr"), (_no_head, "stable"),
                                           (_unchanged, None)])
def test_checkpoint_with_a_matching_hash_but_bad_tensors_is_refused(tmp_path, tiny_checkpoint, change, named):
    from probgrasp.gp.checkpoint import CheckpointError, load_models

    path = _resaved(tmp_path, tiny_checkpoint, change)
    if named is None:  # the control: the same round trip without a change loads
        assert load_models(path, expected_object="box").grasp_types == ("side",)
        return
    with pytest.raises(CheckpointError, match=named.replace(".", r"\.")):
        load_models(path, expected_object="box")


@pytest.mark.parametrize("module, argv, option", [
    ("belief_accuracy", ["--particles", "0"], "--particles"), ("belief_accuracy", ["--attempts", "0"], "--attempts"),
    ("belief_accuracy", ["--cases", "gaussian,teapot"], "--cases"), ("belief_accuracy", ["--repeats", "-1"], "--repeats"),
    ("benchmark_planning", ["--grasps", "0"], "--grasps"), ("benchmark_planning", ["--particles", "10,x"], "--particles"),
    ("benchmark_belief", ["--repeats", "0"], "--repeats"), ("benchmark_sim", ["--workers", "0"], "--workers"),
    ("benchmark_sim", ["--object", "teapot"], "--object"), ("model_accuracy", ["--object", "box", "--grasps", "0"], "--grasps"),
    ("calibration", ["--poses", "0"], "--poses"), ("calibration", ["--particles", "0"], "--particles"),
    ("calibration", ["--uncertainty", "huge"], "--uncertainty"),
    ("calibration", ["--methods", "stability,psychic"], "--methods"), ("calibration", ["--objects", "teapot"], "--objects"),
])
def test_experiment_arguments_are_checked_first(tmp_path, capsys, module, argv, option):
    import importlib

    main = importlib.import_module(f"experiments.{module}").main
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(argv + ["--out", str(out)])
    assert info.value.code == 2 and option in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("module", ["belief_accuracy", "benchmark_planning", "model_accuracy"])
def test_experiment_output_directory_that_is_a_file(tmp_path, capsys, module):
    import importlib

    blocker = tmp_path / "results"
    blocker.write_text("keep")
    main = importlib.import_module(f"experiments.{module}").main
    with pytest.raises(SystemExit):
        main(["--object", "box", "--out", str(blocker)] if module == "model_accuracy" else ["--out", str(blocker)])
    assert "is a file" in capsys.readouterr().err and blocker.read_text() == "keep"


# -- properties: any input is refused with nothing changed, or gives a sound belief ----------
any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
some_float = st.one_of(any_float, st.floats(-3.0, 3.0))  # wild values, and plausible ones often enough


def _sound(belief) -> None:
    """Finite particles (every site) and finite weights summing to one."""
    assert all(torch.isfinite(torch.as_tensor(v)).all() for v in belief.values.values())
    assert torch.isfinite(belief.weights).all() and abs(float(belief.weights.sum()) - 1.0) < 1e-9


def _refused_or_sound(belief, change) -> None:
    before, rng = belief.to_dict(), belief.generator.get_state()
    try:
        change()
    except CLEAR:
        assert belief.to_dict() == before and torch.equal(belief.generator.get_state(), rng)
    else:
        _sound(belief)


@FAST
@given(joints=st.lists(st.one_of(any_float, st.floats(0.0, 0.8)), min_size=5, max_size=7), approach=st.one_of(any_float, st.floats(0.0, 0.3)),
       pads=st.lists(st.sampled_from([0.0, 1.0, 0.5, math.nan]), min_size=7, max_size=7), stable=st.sampled_from([0.0, 1.0, 2.0, math.nan]))
def test_update_refuses_or_gives_a_sound_belief(joints, pads, approach, stable):
    from test_transactional_update import ToyModels

    belief = ParticleBelief.from_prior(gaussian_prior(sigma_xy=0.02, kappa=20.0), 20, seed=0, models=ToyModels())
    _refused_or_sound(belief, lambda: belief.update(Grasp(0.0, 0.0, 0.0), Readings(joints, pads, approach, stable)))


@FAST
@given(mean=st.lists(some_float, min_size=2, max_size=4), std=st.lists(st.one_of(any_float, st.floats(0.0, 0.05)), min_size=2, max_size=4))
@example(mean=[0.0, 0.0, 0.0], std=[0.0, 0.0, 8.909500629965444e307])  # once drew infinite headings
def test_propagate_refuses_or_gives_a_sound_belief(mean, std):
    belief = ParticleBelief.from_prior(large_uncertainty(), 20, seed=0)
    _refused_or_sound(belief, lambda: belief.propagate(torch.tensor(mean, dtype=torch.float64), torch.tensor(std, dtype=torch.float64)))


@FAST
@given(mean=st.lists(some_float, min_size=3, max_size=3), sigma_xy=st.one_of(any_float, st.floats(1e-4, 1.0)),
       kappa=st.one_of(any_float, st.floats(0.0, 1e3)), weights=st.lists(st.one_of(any_float, st.floats(0.0, 1e308)), min_size=2, max_size=2))
@example(mean=[0.0, 0.0, 0.0], sigma_xy=0.01, kappa=5e-324, weights=[1.0, 1.0])  # a subnormal kappa: torch's sampler never returned
def test_priors_are_refused_or_draw_sound_beliefs(mean, sigma_xy, kappa, weights):
    for make in (lambda: gaussian_prior(mean, sigma_xy, kappa), lambda: mixture_prior([mean, (0, 0, 0)], weights, sigma_xy, max(kappa, 1e-3))):
        try:
            prior = make()
        except CLEAR:
            continue
        _sound(ParticleBelief.from_prior(prior, 10, seed=0))


@FAST
@given(x=some_float, y=some_float, theta=some_float, psi=st.one_of(any_float, st.floats(-2e3, 2e3)))
def test_poses_and_grasps_are_refused_or_finite(x, y, theta, psi):
    try:
        pose = Pose2D(x, y, theta)
    except CLEAR:
        assert not all(map(math.isfinite, (x, y, theta)))
    else:
        assert bool(pose.is_finite()) and -math.pi < float(pose.theta) <= math.pi
    try:
        grasp = Grasp(x, y, psi)
    except CLEAR:
        assert not all(map(math.isfinite, (x, y, psi))) or abs(psi) > 1000
    else:
        assert -math.pi < grasp.psi <= math.pi and math.isfinite(grasp.x)


@FAST
@given(size=st.integers(0, 4), approach=st.lists(st.sampled_from(["side", "top", "under", 3]), max_size=5))
def test_grasp_sets_are_refused_or_consistent(size, approach):
    from probgrasp.pose import GraspSet

    try:
        grasps = GraspSet(Pose2D(torch.zeros(size), torch.zeros(size), torch.zeros(size)), approach)
    except CLEAR:
        assert len(approach) != size or not set(approach) <= {"side", "top"}
    else:
        assert len(grasps) == size and all(grasps.grasp(i).approach == approach[i] for i in range(size))
