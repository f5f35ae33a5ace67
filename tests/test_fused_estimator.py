"""The per-frame regressor and the fused estimator: the pose maths, learning a pose that the
current reading determines, pulling a drifting estimate back, files and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from baselines.hand_regressors import ConstantPose
from kopt_gym import quaternion as Q
from kopt_gym.envs.shadow_hand.kinematics import shadow_palm
from kopt_gym.envs.shadow_hand.pairs import PairDataset, PairMetadata, PairWriter
from kopt_gym.errors import InvalidArgumentError, NotFittedError
from predictors.frame_regressor import (
    FrameRegressor,
    nearest_equivalent,
    pull_towards,
    symmetry_rotations,
)
from predictors.fused_estimator import GAINS, FusedEstimator
from predictors.hand_evaluation import held_out_episodes, track_episodes
from predictors.pose_estimator import HandReading, load_estimator

torch.set_num_threads(1)
AXIS = (0.0, 0.0, 1.0)


def determined_pairs(n_episodes: int, steps: int = 40, seed: int = 0, group: str | None = None):
    """Joint walks where the object's palm-frame pose is a smooth function of the current
    joints (its position within 1 cm of a resting place, its axis tilted up to ~30 deg), so the
    current reading fixes it; the wrist joints carry it through the world. With ``group`` each
    episode's object is also turned (body side) by one of the group's rotations, drawn per
    episode: the reading then fixes the rotation only up to the group, as a cube's."""
    rng = np.random.default_rng(seed)
    c = np.random.default_rng(99).normal(size=(24, 5)) * 0.8
    kin = shadow_palm()
    rest = np.array([0.03, 0.0, 0.05])

    def local(j):
        h = np.tanh(j @ c)
        turn = Rotation.from_rotvec(np.r_[0.5 * h[:2], 0.0]).as_quat(scalar_first=True)
        return np.r_[turn, rest + 0.01 * np.r_[h[2:], 0.0][:3]]

    rows: dict[str, list] = {k: [] for k in ("joints_prev", "joints", "object_prev", "object",
                                            "episode", "step", "velocities_prev", "velocities",
                                            "targets")}  # fmt: skip
    symmetries = symmetry_rotations(group) if group else np.array([[1.0, 0, 0, 0]])
    for e in range(n_episodes):
        j, v = rng.uniform(-0.3, 0.3, 24), np.zeros(24)
        g = np.r_[symmetries[rng.integers(len(symmetries))], 0.0, 0.0, 0.0]

        def world(joints, g=g):
            return Q.compose(Q.compose(kin.pose(joints), local(joints)), g)

        for t in range(steps):
            jn = np.clip(j + rng.normal(size=24) * 0.04, -0.6, 0.6)
            vn = (jn - j) / 0.04
            values = (j, jn, world(j), world(jn), e, t, v, vn,
                      np.delete(jn, [5, 9, 13, 18]))  # fmt: skip
            for k, val in zip(rows, values, strict=True):
                rows[k].append(val)
            j, v = jn, vn
    return {k: np.asarray(val) for k, val in rows.items()}


def _write(path, data: dict, n_episodes: int):
    with PairWriter(path, PairMetadata("synthetic", seed=0), chunk_rows=256) as w:
        for e in range(n_episodes):
            sel = data["episode"] == e
            w.append(**{k: v[sel] for k, v in data.items()})
            w.end_episode()
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = _write(tmp_path_factory.mktemp("fused") / "pairs.h5", determined_pairs(60), 60)
    with PairDataset.open(path) as ds:
        yield ds


@pytest.fixture(scope="module")
def cube_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("fused") / "cube.h5"
    with PairDataset.open(_write(path, determined_pairs(60, group="O"), 60)) as ds:
        yield ds


def test_pull_towards_moves_the_share_asked_and_keeps_the_spin():
    q = Rotation.random(8, random_state=1).as_quat(scalar_first=True)
    state = np.concatenate([q, np.zeros((8, 3))], 1)
    axis = Rotation.random(8, random_state=2).apply([0, 0, 1.0])
    position = np.ones((8, 3)) * 0.01
    same = pull_towards(state, position, axis, 0.0, 0.0, AXIS)
    assert np.allclose(np.abs((same[:, :4] * q).sum(-1)), 1.0) and np.allclose(same[:, 4:], 0)
    full = pull_towards(state, position, axis, 1.0, 1.0, AXIS)
    got = Q.rotate(full[:, :4], np.array(AXIS))
    assert np.allclose(np.abs((got * axis).sum(-1)), 1.0, atol=1e-9)  # on the axis (either end)
    assert np.allclose(full[:, 4:], 0.01)
    before = np.degrees(Q.axis_angle_between(q, Q.canonical(full[:, :4]), AXIS))
    half = pull_towards(state, position, axis, 0.5, 0.5, AXIS)
    assert np.allclose(np.degrees(Q.axis_angle_between(q, half[:, :4], AXIS)), before / 2,
                       atol=1e-6)  # fmt: skip
    assert np.allclose(half[:, 4:], 0.005)
    # the smallest turn: the spin about the axis is kept (the turn is perpendicular to it)
    turn = Q.multiply(full[:, :4], Q.conjugate(q))
    old_axis = Q.rotate(q, np.array(AXIS))
    assert np.allclose((Q.to_rotvec(turn) * old_axis).sum(-1), 0, atol=1e-9)
    # full rotation: gain 1 gives the target quaternion
    target = Rotation.random(8, random_state=3).as_quat(scalar_first=True)
    got = pull_towards(state, position, target, 1.0, 1.0, None)
    assert np.allclose(np.abs((got[:, :4] * target).sum(-1)), 1.0, atol=1e-9)


def test_a_symmetry_group_picks_the_equivalent_nearest_to_the_state():
    group = symmetry_rotations("O")
    assert group.shape == (24, 4)  # the cube's rotations, the identity among them
    assert np.isclose(np.abs(group @ [1.0, 0, 0, 0]).max(), 1.0)
    q = Rotation.random(24, random_state=4).as_quat(scalar_first=True)
    # the state turned by each group element, plus a 10-deg perturbation
    noise = Rotation.random(24, random_state=5).as_rotvec()
    noise *= np.radians(10) / np.linalg.norm(noise, axis=1, keepdims=True)
    seen = Q.multiply(Q.multiply(Q.from_rotvec(noise), q), Q.conjugate(group))
    picked = nearest_equivalent(q, seen, group)
    assert np.allclose(np.degrees(Q.angle_between(q, picked)), 10.0, atol=1e-6)
    state = np.concatenate([q, np.zeros((24, 3))], 1)
    full = pull_towards(state, np.zeros((24, 3)), seen, 0.0, 1.0, None, group)
    assert np.allclose(np.degrees(Q.angle_between(q, full[:, :4])), 10.0, atol=1e-6)
    # without the group the same readings turn the state by up to 180 deg
    blind = pull_towards(state, np.zeros((24, 3)), seen, 0.0, 1.0, None)
    assert np.degrees(Q.angle_between(q, blind[:, :4])).max() > 90


def test_a_rotation_known_up_to_the_cube_group_is_tracked_in_full(cube_dataset):
    rows = np.flatnonzero(cube_dataset.episode_ids < 48)
    test = held_out_episodes(cube_dataset, np.flatnonzero(cube_dataset.episode_ids >= 48), 39)
    ok = test.lengths >= 39
    truth = test.poses[ok, 39, :4]
    const = np.median(np.degrees(Q.angle_between(truth, test.poses[ok, 0, :4])))

    def full_error(frame):
        estimate = track_episodes(frame.fit(cube_dataset, rows), test)[0]
        return np.median(np.degrees(Q.angle_between(truth, estimate[ok, 39, :4])))

    options = dict(hidden=(64, 64), iterations=1500, batch_size=256)
    with_group = full_error(FrameRegressor(None, "O", **options))
    blind = full_error(FrameRegressor(None, **options))
    assert with_group < 0.5 * const < blind  # measured 12.9 vs constant 34.0, blind 133.4 deg
    loaded = FrameRegressor.load(FrameRegressor(None, "O", hidden=(8,), iterations=5).fit(
        cube_dataset, rows[:200]).save(cube_dataset.path.parent / "cube.npz"))  # fmt: skip
    assert loaded.symmetry_group == "O" and loaded.symmetries.shape == (24, 4)


@pytest.fixture(scope="module")
def mixed_dataset(tmp_path_factory):
    """Pairs whose pose the reading fixes where the first joint is positive, and which carry a
    random 5 mm / 20 deg disturbance the reading cannot see where it is not."""
    data = determined_pairs(60, seed=1)
    rng = np.random.default_rng(7)
    blind = data["joints"][:, 0] <= 0
    turn = Rotation.random(int(blind.sum()), random_state=8).as_rotvec()
    turn *= np.radians(20) / np.linalg.norm(turn, axis=1, keepdims=True)
    offset = rng.normal(size=(int(blind.sum()), 3)) * 0.005
    disturbance = np.concatenate([Q.from_rotvec(turn), offset], 1)
    data["object"] = data["object"].copy()
    data["object"][blind] = Q.compose(data["object"][blind], disturbance)
    path = _write(tmp_path_factory.mktemp("fused") / "mixed.h5", data, 60)
    with PairDataset.open(path) as ds:
        yield ds


def test_the_predicted_precision_tells_readings_that_fix_the_pose_from_blind_ones(
    mixed_dataset, tmp_path
):
    rows = np.flatnonzero(mixed_dataset.episode_ids < 48)
    held = np.flatnonzero(mixed_dataset.episode_ids >= 48)
    frame = FrameRegressor(AXIS, hidden=(64, 64), iterations=1500, batch_size=256,
                           uncertainty=True).fit(mixed_dataset, rows)  # fmt: skip
    pairs = mixed_dataset.read(held)
    _, _, precision = frame.palm_estimate(HandReading.from_pairs(pairs), precision=True)
    sure = pairs["joints"][:, 0] > 0
    ratio = np.median(precision[sure], 0) / np.median(precision[~sure], 0)
    assert (ratio > 1.5).all()  # measured 2.4 (position), 2.6 (axis); 1 if it cannot tell
    # the fused estimate weighs each step by it, and keeps doing so through its file
    fused = FusedEstimator(ConstantPose(), frame, 0.1, 0.1).fit(mixed_dataset, rows)
    assert fused.weighted
    unweighted = FusedEstimator(ConstantPose(), frame, 0.1, 0.1, weighted=False)
    episodes = held_out_episodes(mixed_dataset, held, 20)
    start, hands = episodes.poses[:, 0], episodes.hands.take((slice(None), slice(0, 21)))
    track = fused.track(start, hands)
    assert not np.allclose(track, unweighted.fit(mixed_dataset, rows).track(start, hands))
    loaded = load_estimator(fused.save(tmp_path / "weighted.npz"))
    assert loaded.weighted and loaded.frame.uncertainty
    np.testing.assert_allclose(loaded.track(start, hands), track, atol=1e-12)


def _errors(episodes, estimate, t):
    ok = episodes.lengths >= t
    truth, est = episodes.poses[ok, t], estimate[ok, t]
    pos = np.linalg.norm(truth[:, 4:] - est[:, 4:], axis=1) * 1000
    rot = np.degrees(Q.axis_angle_between(truth[:, :4], est[:, :4], AXIS))
    return np.median(pos), np.median(rot)


def test_a_pose_the_reading_determines_is_learned_and_corrects_a_drifting_estimate(dataset):
    rows = np.flatnonzero(dataset.episode_ids < 48)
    test = held_out_episodes(dataset, np.flatnonzero(dataset.episode_ids >= 48), 39)
    frame = FrameRegressor(AXIS, hidden=(64, 64), iterations=1500, batch_size=256)
    fused = FusedEstimator(ConstantPose(), frame, horizon=39).fit(dataset, rows)
    assert frame.is_fitted and fused.is_fitted and len(fused.tuning) >= 2 * len(GAINS) - 1
    # a fixed point of the search: each gain the best on its own metric with the other fixed
    pg, rg = fused.position_gain, fused.rotation_gain
    same_pg = [r for r in fused.tuning if r["position_gain"] == pg]
    same_rg = [r for r in fused.tuning if r["rotation_gain"] == rg]
    assert min(same_pg, key=lambda r: (r["rot_sym_deg"], r["rotation_gain"]))["rotation_gain"] == rg
    assert min(same_rg, key=lambda r: (r["pos_mm"], r["position_gain"]))["position_gain"] == pg
    assert len(same_pg) == len(GAINS) and len(same_rg) == len(GAINS)
    assert fused.position_gain > 0 and fused.rotation_gain > 0
    const_pos, const_rot = _errors(test, track_episodes(ConstantPose(), test)[0], 39)
    frame_pos, frame_rot = _errors(test, track_episodes(frame, test)[0], 39)
    fused_pos, fused_rot = _errors(test, track_episodes(fused, test)[0], 39)
    # held-out episodes: the frame regressor and the fused estimate beat the drifting base
    assert frame_pos < 0.5 * const_pos and frame_rot < 0.5 * const_rot
    assert fused_pos < 0.5 * const_pos and fused_rot < 0.5 * const_rot
    # without a symmetry axis (the 6-D head): the full rotation is learned too
    full = FrameRegressor(None, hidden=(64, 64), iterations=1500, batch_size=256).fit(dataset, rows)
    estimate, ok = track_episodes(full, test)[0], test.lengths >= 39
    truth = test.poses[ok, 39]
    const_full = np.degrees(Q.angle_between(truth[:, :4], test.poses[ok, 0, :4]))
    full_rot = np.degrees(Q.angle_between(truth[:, :4], estimate[ok, 39, :4]))
    assert np.median(full_rot) < 0.5 * np.median(const_full)  # measured 6.8 vs 24.7 deg


def test_files_round_trip_and_the_interface_holds(dataset, tmp_path):
    rows = np.flatnonzero(dataset.episode_ids < 20)
    fused = FusedEstimator(ConstantPose(), FrameRegressor(AXIS, hidden=(16,), iterations=50),
                           position_gain=0.1, rotation_gain=0.2).fit(dataset, rows)  # fmt: skip
    episodes = held_out_episodes(dataset, np.flatnonzero(dataset.episode_ids >= 58), 20)
    track = fused.track(episodes.poses[:, 0], episodes.hands.take((slice(None), slice(0, 21))))
    assert track.shape == (2, 21, 7) and np.isfinite(track).all()
    loaded = load_estimator(fused.save(tmp_path / "fused.npz"))
    assert isinstance(loaded, FusedEstimator)
    assert (loaded.position_gain, loaded.rotation_gain) == (0.1, 0.2)
    again = loaded.track(episodes.poses[:, 0], episodes.hands.take((slice(None), slice(0, 21))))
    np.testing.assert_allclose(again, track, atol=1e-12)
    assert fused.tuned_on is None  # the gains were given
    # gains chosen on held-out rows: the regressor fits on every training row
    held = np.flatnonzero(dataset.episode_ids >= 50)
    tuned = FusedEstimator(ConstantPose(), FrameRegressor(AXIS, hidden=(16,), iterations=50),
                           horizon=20).fit(dataset, rows, tune_rows=held)  # fmt: skip
    assert tuned.tuned_on == "tune_rows" and len(tuned.tuning) >= 2
    assert load_estimator(tuned.save(tmp_path / "tuned.npz")).tuned_on == "tune_rows"
    frame = load_estimator(fused.frame.save(tmp_path / "frame.npz"))
    one = frame.track(episodes.poses[0, 0], episodes.hands.take((0, slice(0, 21))))
    np.testing.assert_allclose(
        one,
        fused.frame.track(episodes.poses[:1, 0], episodes.hands.take((slice(0, 1), slice(0, 21))))[
            0
        ],
        atol=1e-12,
    )
    # a block-like object (no symmetry): the 6-D head fits and returns unit quaternions
    block = FrameRegressor(None, hidden=(16,), iterations=30).fit(dataset, rows)
    position, quat = block.palm_estimate(HandReading.from_pairs(dataset.read(rows[:5])))
    assert position.shape == (5, 3) and np.allclose(np.linalg.norm(quat, axis=1), 1.0)


@pytest.mark.parametrize("group", [None, "O"])
def test_one_hand_on_the_batch_1_path_gets_the_batched_poses(group, dataset, cube_dataset):
    """A controller's loop (one hand, MuJoCo's pose functions) and the benchmark's batched
    evaluation give the same track, a lost reading included, for an MLP base and a weighted
    regressor with a symmetry axis (egg) or group (block)."""
    from predictors.mlp import MLPPredictor

    data = dataset if group is None else cube_dataset
    rows = np.flatnonzero(data.episode_ids < 30)
    base = MLPPredictor(inputs="palm", update="rotvec", extras=("velocities", "targets"),
                        hidden=(32,), iterations=200, device="cpu").fit(data, rows)  # fmt: skip
    frame = FrameRegressor(AXIS if group is None else None, group, hidden=(32, 32),
                           iterations=300, uncertainty=True)  # fmt: skip
    fused = FusedEstimator(base, frame, position_gain=0.2, rotation_gain=0.1).fit(data, rows)
    episodes = held_out_episodes(data, np.flatnonzero(data.episode_ids >= 56), 30)
    hands = episodes.hands.take((slice(None), slice(0, 31)))
    hands.joints[1, 20] = np.nan  # a lost reading: that track is NaN from there on
    batched = fused.track(episodes.poses[:, 0], hands)
    for i in range(len(batched)):
        one = fused.track(episodes.poses[i, 0], hands.take(i))
        np.testing.assert_array_equal(np.isnan(one), np.isnan(batched[i]))
        np.testing.assert_allclose(one, batched[i], atol=1e-6)  # float32 networks' rounding
    assert np.isnan(batched[1, 20:]).all() and np.isfinite(np.delete(batched, 1, 0)).all()
    # and the batched track is the teacher-forced step fed its own estimate
    pose = episodes.poses[:, 0]
    for t in range(1, 31):
        pose = fused.predict_batch(hands.take((slice(None), t - 1)), hands.take((slice(None), t)),
                                   pose)  # fmt: skip
    np.testing.assert_allclose(pose, batched[:, 30], atol=1e-12)


def test_bad_input_says_what_to_do(dataset):
    with pytest.raises(NotFittedError, match="fit"):
        FrameRegressor().palm_estimate(HandReading(np.zeros((1, 24)), np.zeros((1, 24)),
                                                   np.zeros((1, 20))))  # fmt: skip
    with pytest.raises(InvalidArgumentError, match="symmetry_axis"):
        FrameRegressor(symmetry_axis=(0, 0, 0))
    with pytest.raises(InvalidArgumentError, match="iterations"):
        FrameRegressor(iterations=0)
    with pytest.raises(InvalidArgumentError, match="symmetry_group='cube'.*'O'"):
        FrameRegressor(None, "cube")
    with pytest.raises(InvalidArgumentError, match="symmetry_axis=None with a group"):
        FrameRegressor((0, 0, 1), "O")
    plain = FrameRegressor(hidden=(4,), iterations=1).fit(dataset, np.arange(50))
    with pytest.raises(InvalidArgumentError, match="uncertainty=True"):
        plain.palm_estimate(HandReading.from_pairs(dataset.read(np.arange(2))), precision=True)
    with pytest.raises(InvalidArgumentError, match="uncertainty=True"):
        FusedEstimator(ConstantPose(), plain, weighted=True)
    with pytest.raises(InvalidArgumentError, match="position_gain"):
        FusedEstimator(ConstantPose(), FrameRegressor(), position_gain=1.5)
    with pytest.raises(InvalidArgumentError, match="FrameRegressor"):
        FusedEstimator(ConstantPose(), ConstantPose())
    from baselines.hand_regressors import LinearRegression

    with pytest.raises(NotFittedError, match="base"):
        FusedEstimator(LinearRegression(), FrameRegressor()).fit(dataset)
    with pytest.raises(InvalidArgumentError, match="PairDataset"):
        FusedEstimator(ConstantPose(), FrameRegressor()).fit({"joints": np.zeros((3, 24))})
    with pytest.raises(InvalidArgumentError, match="tune_rows share 1 episodes"):
        FusedEstimator(ConstantPose(), FrameRegressor()).fit(
            dataset, np.flatnonzero(dataset.episode_ids < 10),
            tune_rows=np.flatnonzero(dataset.episode_ids == 9))  # fmt: skip


def test_the_benchmark_tunes_on_held_out_episodes_it_does_not_test_on(dataset):
    from predictors.hand_benchmark import _evaluate_context, _tuning_rows

    job = {"data": str(dataset.path), "seed": 0, "episodes": 3, "object": "egg"}
    train, test, _ = _evaluate_context(job)
    tune = _tuning_rows(job, least=2)  # 60 episodes: 6 held out, the first 3 are tested
    held = np.unique(np.delete(dataset.episode_ids, train))
    assert len(held) == 6 and len(test) == 3  # held_out_episodes tests the first 3 of them
    np.testing.assert_array_equal(np.unique(dataset.episode_ids[tune]), held[3:])
    np.testing.assert_array_equal(tune, np.flatnonzero(np.isin(dataset.episode_ids, held[3:])))
    assert _tuning_rows(job) is None  # fewer than 20 spare episodes: the carve-out instead
    with pytest.raises(InvalidArgumentError, match="lack"):
        FrameRegressor().fit({"joints": np.zeros((3, 24))})
    with pytest.raises(InvalidArgumentError, match="reads velocities"):
        FrameRegressor(hidden=(4,), iterations=1).fit(dataset, np.arange(50)).palm_estimate(
            HandReading(np.zeros((1, 24))))  # fmt: skip


@pytest.fixture(scope="module")
def touch_dataset(tmp_path_factory):
    """Pairs whose object sits 12 mm to one side or the other of where the joints put it, a side
    drawn per row that only one touch zone feels (the other zones: random contacts)."""
    from kopt_gym.envs.shadow_hand.pairs import EXTRA_FIELDS, TOUCH_FIELD

    data = determined_pairs(60, seed=3)
    rng = np.random.default_rng(11)
    side = rng.integers(0, 2, len(data["joints"]))
    shift = np.zeros((len(side), 7))
    shift[:, 0], shift[:, 4] = 1.0, np.where(side == 1, 0.012, -0.012)
    data["object"] = Q.compose(data["object"], shift)
    touch = rng.exponential(0.5, (len(side), 97)) * (rng.random((len(side), 97)) < 0.05)
    touch[:, 40] = side * rng.uniform(0.1, 2.0, len(side))  # zone 40 feels the shifted side
    data["touch"] = touch
    path = tmp_path_factory.mktemp("fused") / "touch.h5"
    with PairWriter(path, PairMetadata("synthetic", seed=0), chunk_rows=256,
                    extras=(*EXTRA_FIELDS, TOUCH_FIELD)) as w:  # fmt: skip
        for e in range(60):
            sel = data["episode"] == e
            w.append(**{k: v[sel] for k, v in data.items()})
            w.end_episode()
    with PairDataset.open(path) as ds:
        yield ds


def test_touch_tells_the_regressor_what_the_joints_cannot(touch_dataset, dataset, tmp_path):
    rows = np.flatnonzero(touch_dataset.episode_ids < 48)
    held = touch_dataset.read(np.flatnonzero(touch_dataset.episode_ids >= 48))
    reading = HandReading.from_pairs(held)
    assert reading.touch is not None and reading.touch.shape == (len(held["joints"]), 97)
    truth = Q.relative(shadow_palm().poses(held["joints"].astype(float)), held["object"])[:, 4:]
    errors = {}
    for touch in (False, True):
        frame = FrameRegressor(AXIS, hidden=(64, 64), iterations=1500, batch_size=256,
                               touch=touch).fit(touch_dataset, rows)  # fmt: skip
        position, _ = frame.palm_estimate(reading)
        errors[touch] = np.median(np.linalg.norm(position - truth, axis=1)) * 1000
    # without touch the side is a coin toss (~12 mm off); with it the regressor knows the side
    assert errors[True] < 0.5 * errors[False], errors  # measured 4.6 vs 12.4 mm
    # the file keeps the setting; a fused estimate with it runs one hand as it runs many
    loaded = load_estimator(frame.save(tmp_path / "touch.npz"))
    assert loaded.touch and loaded.requires == ("velocities", "targets", "touch")
    fused = FusedEstimator(ConstantPose(), loaded, position_gain=0.3, rotation_gain=0.1)
    episodes = held_out_episodes(touch_dataset, np.flatnonzero(touch_dataset.episode_ids >= 56), 20)
    hands = episodes.hands.take((slice(None), slice(0, 21)))
    batched = fused.track(episodes.poses[:, 0], hands)
    one = fused.track(episodes.poses[2, 0], hands.take(2))
    np.testing.assert_allclose(one, batched[2], atol=1e-6)
    # a reading or a file without touch says how to get it
    with pytest.raises(InvalidArgumentError, match="touch_sensors=True"):
        loaded.palm_estimate(reading._replace(touch=None))
    from kopt_gym.errors import DatasetError

    with pytest.raises(DatasetError, match="--touch"):
        FrameRegressor(AXIS, hidden=(8,), iterations=5, touch=True).fit(dataset)
