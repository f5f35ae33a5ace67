"""The lift benchmark's pieces: the lag measure, and a small end-to-end lift prediction."""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import pytest

from kopt_gym import geometry
from kopt_gym.envs.lift.collect import collect_lifts
from kopt_gym.envs.lift.contact import LinkPenetrationProbe
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.scanner import densify_surface
from predictors.kde import KDEConfig
from predictors.lift_benchmark import (
    LiftBenchConfig,
    _clean_key,
    _score,
    clean_lift,
    goals,
    lag_seconds,
    learned_predictors,
    pooled_scores,
    run_object,
    surface_points,
)


def _path(shift_frames: int, n: int = 300) -> np.ndarray:
    t = np.arange(n)
    z = np.clip((t - 60 - shift_frames) / 60.0, 0, 1) - np.clip((t - 200 - shift_frames) / 60, 0, 1)
    poses = np.zeros((n, 7))
    poses[:, 0] = 1.0
    poses[:, 6] = 0.1 * z
    poses[:, 4] = 0.02 * np.sin(t / 40.0 - shift_frames / 40.0)
    return poses


def test_lag_seconds_recovers_a_known_delay_and_its_sign():
    reference = _path(0)
    assert lag_seconds(reference, _path(9)) == pytest.approx(9 / 30)
    assert lag_seconds(reference, _path(-6)) == pytest.approx(-6 / 30)
    assert lag_seconds(reference, reference) == 0.0


def test_config_refuses_unknown_names():
    with pytest.raises(InvalidArgumentError, match="valid conditions"):
        LiftBenchConfig(conditions=("kde", "oracle"))
    with pytest.raises(InvalidArgumentError, match="valid objects"):
        LiftBenchConfig(objects=("teapot",))
    with pytest.raises(InvalidArgumentError, match="splits"):
        LiftBenchConfig(splits=(12,))
    for bad in (0, 1.5, None):
        with pytest.raises(InvalidArgumentError, match="optimizer_seeds"):
            LiftBenchConfig(optimizer_seeds=bad)
    for bad in (-1, 2.0, None, True):
        with pytest.raises(InvalidArgumentError, match="optimizer_polish"):
            LiftBenchConfig(optimizer_polish=bad)
    for bad in (-0.001, float("nan"), None):
        with pytest.raises(InvalidArgumentError, match="surface_snap_distance"):
            LiftBenchConfig(surface_snap_distance=bad)
    for bad in (-1.0, float("inf"), True, "25"):
        with pytest.raises(InvalidArgumentError, match="optimizer_c_quaternion"):
            LiftBenchConfig(optimizer_c_quaternion=bad)


def test_the_optimisers_rotation_weight_can_follow_each_objects_grasp_width():
    """The default weight is the push's 25 for every object; per object (None) a rotation that
    moves the finger contacts (the grasp half-width from the origin) by d costs as much as a
    translation by d. On a recorded bottle lift the cleaner with the bottle's weight (60) turns
    the tracked poses far less than with 25, and moves them a little more instead."""
    names = ("stapler", "box", "bottle")
    assert [LiftBenchConfig().rotation_weight(name) for name in names] == [25.0] * 3
    per_object = LiftBenchConfig(optimizer_c_quaternion=None)
    weights = {name: per_object.rotation_weight(name) for name in names}
    assert weights == pytest.approx({"stapler": 36.0, "box": 45.0, "bottle": 60.0})
    episode = collect_lifts("bottle", 1, seed=0, physics="hidden")[0]
    tracked = episode.trajectory.tracked_object_pose
    turned, moved = {}, {}
    for weight in (None, 25.0):
        cleaned = clean_lift(episode, LiftBenchConfig(optimizer_c_quaternion=weight))
        turned[weight] = np.degrees(np.mean(geometry.rotation_error(tracked, cleaned)))
        moved[weight] = 1e3 * np.mean(np.linalg.norm(cleaned[:, 4:] - tracked[:, 4:], axis=1))
    assert turned[None] < 0.5 * turned[25.0], turned  # measured 0.32 vs 1.38 deg
    assert moved[25.0] < moved[None] < 2 * moved[25.0], moved  # 1.82 vs 2.34 mm
    # cleaned labels are cached per process: a changed weight must not reuse them, a changed
    # condition list or number of swarm seeds may
    assert _clean_key("bottle", per_object) != _clean_key("bottle", LiftBenchConfig())
    assert _clean_key("bottle", LiftBenchConfig()) == _clean_key(
        "bottle", LiftBenchConfig(conditions=("kde",), optimizer_seeds=3)
    )


def test_rollouts_on_several_swarm_seeds_pool_to_medians_and_the_deepest_penetration():
    def score(err, pen_max, curve):
        return {"final_pos_mm": 10 * err, "mean_err": err, "penetration_mm": pen_max / 2,
                "penetration_max_mm": pen_max, "pos_mm_curve": curve}  # fmt: skip

    scores = [score(0.05, 1.2, [0.0, 1.0]), score(0.20, 3.0, [0.0, 5.0]),
              score(0.07, 1.0, [0.0, 2.0])]  # fmt: skip
    pooled = pooled_scores(scores)
    assert pooled["mean_err"] == 0.07 and pooled["final_pos_mm"] == pytest.approx(0.7)
    assert pooled["penetration_mm"] == 0.6  # the median of the medians
    assert pooled["penetration_max_mm"] == 3.0  # the deepest of any rollout, not its median
    assert pooled["pos_mm_curve"] == [0.0, 2.0]
    assert pooled["swarm_mean_err"] == [0.05, 0.20, 0.07]  # the first: the config's seed


# The small run: one box split (train on 3 lifts, predict the 4th), every kind of condition,
# the object model as scanned (surface_subdivisions=1: no densified splats, so the optimiser
# scores ~9x fewer points; the densified model is tested in test_the_object_model_snaps...).
SMALL = LiftBenchConfig(
    objects=("box",), episodes=4, splits=(0,), lag_scales=(), surface_subdivisions=1,
    conditions=("constant", "rigid_grasp", "physics_default", "kde", "kde_opt", "kde_object"),
)  # fmt: skip


def _learned_cleaning_once(name, train, test, config, wanted, clean_cache):
    """``learned_predictors`` with the training tracks cleaned once per process, in the cache it
    keeps when given none (keyed by the object, the seed and the object model; cleaning is
    deterministic), not once per ``run_object`` call: the cleaning is most of a small run."""
    return learned_predictors(name, train, test, config, wanted)


# "Under a minute": CPU seconds of the whole run (collection, cleaning, fitting, six rollouts
# and scoring), so the machine's other load does not count. Measured Dec 24 on an AMD EPYC
# (Zen 1, KVM) alone: 30.0 s; the densified model (the benchmark's default) took 67-74 s there
# and 90.5 s on CI, where a budget scaled by a reference workload (raw mj_step, small matmuls)
# failed: that workload ran only 1.08x slower on CI while the run ran 1.35x slower. Beside
# another busy test worker the CPU time grows ~1.3x (shared caches), so the tests of this
# fixture are marked ``alone``: `make test` runs them after the parallel suite, on their own.
_CPU_BUDGET_S = 60.0


@pytest.fixture(scope="module")
def small_run():
    cpu = time.process_time()
    result = run_object("box", SMALL, learned=_learned_cleaning_once, log=lambda _: None)
    return result, time.process_time() - cpu


@pytest.mark.slow
@pytest.mark.alone
def test_a_small_end_to_end_lift_prediction_runs_in_under_a_minute(small_run):
    config = SMALL
    result, cpu_s = small_run
    assert cpu_s < _CPU_BUDGET_S, cpu_s
    assert [s["test_index"] for s in result["splits"]] == [0]
    for name in config.conditions:
        summary = result["conditions"][name]
        for key in ("final_pos_mm", "final_rot_deg", "mean_err", "lag_s", "penetration_mm"):
            assert np.isfinite(summary[key]), (name, key)
        assert (summary["held_s"] is None) == (name != "physics_default")
        assert len(result["curves"][name]) == 451
    # the constant prediction is off by the whole carry; the learned one follows the lift
    cond = result["conditions"]
    assert cond["kde"]["mean_err"] < cond["constant"]["mean_err"]
    # predicting the motion relative to the carrying links beats the paper's object-frame output
    assert cond["kde"]["mean_err"] < cond["kde_object"]["mean_err"]
    rows = goals({"box": result})
    assert any("2 mm" in g["goal"] for g in rows)


@pytest.mark.slow
@pytest.mark.alone
def test_the_scripts_parallel_jobs_give_the_same_numbers_and_resume(small_run, tmp_path):
    """bench_lift.py splits the run into jobs on 2 processes (collection, cleaning, physics,
    splits); each is seeded on its own, so the numbers equal run_object's in one process, and a
    rerun loads the saved splits instead of recomputing them."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import bench_lift

    class Bar:
        def __init__(self):
            self.n = 0

        def update(self, n=1):
            self.n += n

    key = {"test": 1}
    bar = Bar()
    parallel = bench_lift.run_objects(["box"], SMALL, 2, tmp_path, key, bar)["box"]
    expected, _ = small_run
    assert bar.n == 1
    for name in SMALL.conditions:
        assert parallel["splits"][0]["conditions"][name] == expected["splits"][0]["conditions"][
            name], name  # fmt: skip
    assert parallel["snapshot"]["predicted"] == expected["snapshot"]["predicted"]
    saved = tmp_path / "box_split0.json"
    assert saved.exists()
    # a rerun with the same key resumes: the split is read back, not recomputed
    row = json.loads(saved.read_text())
    row["result"]["conditions"]["kde"]["final_pos_mm"] = -1.0  # marks the saved copy
    saved.write_text(json.dumps(row))
    again = bench_lift.run_objects(["box"], SMALL, 1, tmp_path, key, Bar())["box"]
    assert again["splits"][0]["conditions"]["kde"]["final_pos_mm"] == -1.0
    assert bench_lift._load(saved, {"test": 2}) is None  # made with another config: redone


@pytest.mark.slow
@pytest.mark.alone
def test_more_swarm_seeds_keep_the_first_rollout_and_leave_unoptimised_conditions_alone(
    small_run,
):
    """optimizer_seeds = 2 adds a rollout on another swarm seed to each optimised condition:
    its first rollout is the one-seed run's, and the KDE without optimiser is unchanged."""
    config = dataclasses.replace(SMALL, conditions=("kde", "kde_opt"), optimizer_seeds=2)
    result = run_object("box", config, learned=_learned_cleaning_once, log=lambda _: None)
    once, _ = small_run
    two, one = result["splits"][0]["conditions"], once["splits"][0]["conditions"]
    assert two["kde"] == one["kde"] and "swarm_mean_err" not in two["kde"]
    errors = two["kde_opt"]["swarm_mean_err"]
    assert len(errors) == 2 and errors[0] == one["kde_opt"]["mean_err"]
    assert two["kde_opt"]["mean_err"] == pytest.approx(float(np.median(errors)))
    assert two["kde_opt"]["penetration_max_mm"] >= one["kde_opt"]["penetration_max_mm"]


def test_the_papers_method_is_its_object_output_optimised_without_the_height_term():
    """``kde_object_opt`` (on request) is ``kde_object``'s fitted densities with the optimiser
    of ``kde_opt``: height term off, the allowance and the shrink search kept; ``kde_object``
    itself stays raw."""
    episodes = collect_lifts("box", 3, seed=0, physics="hidden")
    config = LiftBenchConfig(objects=("box",), episodes=3,
                             kde=KDEConfig(collision_output="carried", residual_scale=0.5),
                             conditions=("kde_object", "kde_object_opt"),
                             optimizer_polish=2)  # fmt: skip
    cache = {e.trajectory.seed: e.trajectory.tracked_object_pose for e in episodes}
    out = learned_predictors("box", episodes[:2], episodes[2], config, {"kde_object_opt"}, cache)
    raw, optimised = out["kde_object"], out["kde_object_opt"]
    assert raw.optimizer is None
    assert optimised.config.collision_output == "object"
    assert optimised.collision is raw.collision and optimised.free is raw.free
    kinematic = optimised.optimizer.config
    assert not kinematic.height_term and kinematic.allowance == config.optimizer_allowance
    assert kinematic.polish == 2
    assert "kde_object_opt" not in LiftBenchConfig().conditions  # not in the default run


def test_the_score_splits_eq10_into_position_and_rotation_and_forgives_a_spin_on_the_bottle():
    """A prediction that spins the bottle 10 deg about its axis is off by 10 deg of rotation and
    not at all without the spin (its symmetry axis); the same spin of the box is not forgiven."""
    for name, forgiven in (("bottle", True), ("box", False)):
        episode = collect_lifts(name, 1, seed=0, physics="hidden")[0]
        true = episode.trajectory.object_pose
        turn = [np.cos(np.radians(5.0)), 0.0, 0.0, np.sin(np.radians(5.0)), 0.0, 0.0, 0.0]
        pred = geometry.compose(true, np.array(turn))  # the same pose turned about its body z
        score = _score(episode, pred, LinkPenetrationProbe(name))
        assert score["mean_pos_mm"] == pytest.approx(0.0, abs=1e-9)
        assert score["mean_rot_deg"] == pytest.approx(10.0, abs=1e-6)
        assert score["mean_rot_sym_deg"] == pytest.approx(0.0 if forgiven else 10.0, abs=1e-4)
        assert score["mean_err"] > 0.05  # eq. (10) counts the spin either way


def test_the_object_model_snaps_edge_points_unless_told_not_to():
    """``surface_points`` builds the checker's model with the config's snap distance; 0 keeps
    the points along edges as measured (fewer splats), and the config key (the script's cache)
    tells the two apart."""
    episode = collect_lifts("box", 1, seed=0, physics="hidden")[0]
    snapped = surface_points(episode, LiftBenchConfig())
    kept = surface_points(episode, LiftBenchConfig(surface_snap_distance=0.0))
    np.testing.assert_array_equal(snapped, densify_surface(episode.scan.points, 0.005))
    np.testing.assert_array_equal(
        kept, densify_surface(episode.scan.points, 0.005, snap_distance=None)
    )
    assert len(snapped) > len(kept)
    assert dataclasses.asdict(LiftBenchConfig()) != dataclasses.asdict(
        LiftBenchConfig(surface_snap_distance=0.0)
    )


def test_the_goal_lines_test_the_papers_output_against_its_optimised_form():
    """The optimisation goal is judged per object on paired splits, for our carried output
    (kde -> kde_opt) and for the paper's (kde_object -> kde_object_opt) alike."""
    errors = {"kde_object": [0.13, 0.12, 0.15, 0.11, 0.14, 0.10],
              "kde_object_opt": [0.06, 0.07, 0.05, 0.08, 0.06, 0.07]}  # fmt: skip
    splits = [{"conditions": {c: {"mean_err": v[i]} for c, v in errors.items()}} for i in range(6)]
    result = {"conditions": {c: {"mean_err": float(np.median(v)), "final_pos_mm": 10.0,
                                 "penetration_max_mm_all": 1.5} for c, v in errors.items()},
              "splits": splits}  # fmt: skip
    lines = {g["goal"]: g for g in goals({"box": result})}
    line = lines["optimisation lowers the error: kde_object -> kde_object_opt (paired Wilcoxon, "
                 "splits)"]  # fmt: skip
    assert line["met"] and "lower in 100%" in line["detail"] and "p 0.031" in line["detail"]
    worse = {"box": {**result, "splits": [{"conditions": {
        "kde_object": s["conditions"]["kde_object_opt"],
        "kde_object_opt": s["conditions"]["kde_object"]}} for s in splits]}}  # fmt: skip
    assert not next(g for g in goals(worse) if "kde_object_opt" in g["goal"])["met"]
