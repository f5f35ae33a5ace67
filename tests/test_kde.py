"""The conditional KDE predictor: density maths on synthetic data, switching, persistence."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kopt_gym.dataset import TrajectoryDataset
from kopt_gym.envs.push.collection import collect_pushes
from kopt_gym.errors import CheckpointError, InvalidArgumentError, NotFittedError
from kopt_gym.geometry import align_quaternion_sign
from kopt_gym.metrics import pose_l1_error
from predictors import kde as kde_module
from predictors.kde import BLOCKS, ConditionalKDE, KDEConfig, KDEPredictor, MotionFeatures
from predictors.pso import PSOConfig

PSO = PSOConfig(n_particles=24, max_iter=30)


def _mixture(n: int, seed: int = 0):
    """y = 2x + 0.5 for 70 % of samples, else y = -1: the conditional mode is 2x + 0.5."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 1))
    main = rng.random(n) < 0.7
    y = np.where(main[:, None], 2 * x + 0.5, -1.0) + rng.normal(0, 0.05, (n, 1))
    return x, y


@pytest.mark.parametrize("x", [-0.1, 0.3, 0.8])
def test_argmax_recovers_the_known_conditional_mode(x):
    inputs, outputs = _mixture(4000)
    kde = ConditionalKDE(inputs, outputs, scale=0.5, neighbours=None)
    mode = kde.argmax(np.array([x]), PSO, np.random.default_rng(0))
    assert mode[0] == pytest.approx(2 * x + 0.5, abs=0.08)


def test_truncated_kernel_sum_agrees_with_the_exact_one():
    inputs, outputs = _mixture(4000, seed=1)
    exact = ConditionalKDE(inputs, outputs, scale=0.5, neighbours=None)
    # 1000 of 4000 neighbours cover about +-3.5 input bandwidths here: the dropped samples have
    # weights below exp(-6), so the conditional density (normalised over y) must agree.
    truncated = ConditionalKDE(inputs, outputs, scale=0.5, neighbours=1000)
    grid = np.linspace(-2, 2, 81)[:, None]
    for x in (-0.5, 0.1, 0.7):
        a = exact.log_density(grid, np.array([x]))
        b = truncated.log_density(grid, np.array([x]))
        a, b = a - a.max(), b - b.max()
        near_mode = a > -3.0  # where the density matters for the argmax
        np.testing.assert_allclose(b[near_mode], a[near_mode], atol=0.05)
        rng = np.random.default_rng(0)
        assert truncated.argmax(np.array([x]), PSO, rng)[0] == pytest.approx(
            exact.argmax(np.array([x]), PSO, np.random.default_rng(0))[0], abs=0.03
        )


@pytest.mark.parametrize("neighbours, d_in", [(None, 3), (16, 3), (16, 12)])
def test_many_inputs_at_once_give_each_input_s_mean_shift(neighbours, d_in, monkeypatch):
    """The batched maximum (the selections' rollouts) equals one input at a time, bit for bit,
    for the exact sum, the tree and the brute-force neighbours, also in memory-bounded chunks."""
    rng = np.random.default_rng(3)
    kde = ConditionalKDE(rng.normal(size=(500, d_in)), rng.normal(size=(500, 2)),
                         neighbours=neighbours)  # fmt: skip
    x = rng.normal(size=(9, d_in))
    one_by_one = np.stack([kde.mean_shift(row, 4, 20) for row in x])
    np.testing.assert_array_equal(kde.mean_shift_many(x, 4, 20), one_by_one)
    monkeypatch.setattr(kde_module, "_MAX_DIFF_ELEMENTS", 1)  # one input per chunk
    np.testing.assert_array_equal(kde.mean_shift_many(x, 4, 20), one_by_one)
    assert len(set(map(tuple, one_by_one))) > 1


def test_bad_density_inputs_raise():
    with pytest.raises(InvalidArgumentError, match="non-empty"):
        ConditionalKDE(np.zeros((0, 2)), np.zeros((0, 1)))
    with pytest.raises(InvalidArgumentError, match="orientation"):
        KDEConfig(orientation="euler")
    with pytest.raises(InvalidArgumentError, match="frame"):
        KDEConfig(frame="heading", change="quaternion")
    with pytest.raises(InvalidArgumentError, match="velocity_window"):
        KDEConfig(velocity_window=0)


@pytest.fixture(scope="module")
def pushes(tmp_path_factory):
    path = tmp_path_factory.mktemp("kde") / "push_polyflap.h5"
    collect_pushes(path, "polyflap", episodes=6, seed=11, workers=2, progress=False)
    with TrajectoryDataset.open(path) as dataset:
        return list(dataset)


FIXED = {"bandwidth": "fixed", "bandwidth_scale": 0.7, "labels": "tracked"}


@pytest.fixture(scope="module")
def fitted(pushes):
    return KDEPredictor("polyflap", KDEConfig(**FIXED)).fit(pushes[:5])


@pytest.mark.parametrize("config", [KDEConfig(**FIXED), KDEConfig.paper(**FIXED)],
                         ids=["ours", "paper"])  # fmt: skip
def test_collision_model_is_used_exactly_when_the_finger_touches(config, pushes):
    predictor = KDEPredictor("polyflap", config).fit(pushes[:5])
    test = pushes[5]
    predictor.reset(test.tracked_object_pose[:2], test.finger_pose[:2])
    checker = predictor.checker
    used = set()
    for t in range(2, len(test)):
        previous = predictor._history[-1]
        finger = predictor._links[0, 4:]  # the current finger centre (link 0 of K = 1)
        predictor.predict(test.finger_pose[t])
        fingers = np.stack([finger, test.finger_pose[t, 4:]])
        touching = bool(checker.check(previous, fingers).finger_contact.any())
        assert predictor.last_model == ("collision" if touching else "free")
        used.add(predictor.last_model)
    assert used == {"free", "collision"}


def test_mean_shift_recovers_the_known_conditional_mode():
    inputs, outputs = _mixture(4000)
    kde = ConditionalKDE(inputs, outputs, scale=0.5, neighbours=200)
    for x in (-0.1, 0.3, 0.8):
        # the 70 % branch y = 2x + 0.5 is the mode, not the 30 % branch at -1 nor their mean
        assert kde.mean_shift(np.array([x]))[0] == pytest.approx(2 * x + 0.5, abs=0.08)


def test_features_ignore_where_the_push_happens_on_the_table(pushes):
    """Shifting and turning a whole push about the vertical leaves every input unchanged."""
    push = pushes[0]
    turn = Rotation.from_euler("z", 1.3)
    shift = np.array([0.07, -0.03, 0.0])

    def moved(poses):
        rot = turn * Rotation.from_quat(poses[:, :4], scalar_first=True)
        return np.column_stack([rot.as_quat(scalar_first=True), turn.apply(poses[:, 4:]) + shift])

    for config in (KDEConfig(**FIXED), KDEConfig(**FIXED, velocity_window=1)):
        features = MotionFeatures(config)
        finger = push.finger_pose[:, 4:]
        a = features.track(push.tracked_object_pose, finger)
        b = features.track(moved(push.tracked_object_pose), turn.apply(finger) + shift)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-9)


@pytest.mark.parametrize("frame", ["heading", "object"])
def test_an_output_feature_applied_to_the_pose_gives_the_next_pose(frame, pushes):
    config = KDEConfig(**FIXED, frame=frame) if frame == "heading" else KDEConfig.paper(**FIXED)
    features = MotionFeatures(config)
    poses = pushes[1].object_pose
    cur, nxt = poses[100:160], poses[101:161]
    out = features.encode_change(cur, nxt, features._frame(cur)[1])
    for c, o, n in zip(cur, out, nxt, strict=True):
        rebuilt = features.apply(c, o)
        np.testing.assert_allclose(align_quaternion_sign(rebuilt, n), n, atol=1e-9)


def test_reset_and_predict_reject_wrong_shapes(fitted, pushes):
    test = pushes[5]
    with pytest.raises(InvalidArgumentError, match="object_start"):
        fitted.reset(test.tracked_object_pose[0], test.finger_pose[:2])
    with pytest.raises(InvalidArgumentError, match="finger_start"):
        fitted.reset(test.tracked_object_pose[:2], test.finger_pose[:2, 4:])
    fitted.reset(test.tracked_object_pose[:2], test.finger_pose[:2])
    with pytest.raises(InvalidArgumentError, match="finger_next"):
        fitted.predict(test.finger_pose[2, 4:])
    with pytest.raises(InvalidArgumentError, match="finite"):
        fitted.predict(np.full(7, np.nan))


def test_bandwidth_selection_uses_only_training_pushes_and_is_recorded(pushes):
    config = KDEConfig(
        labels="tracked",
        bandwidth_grid=(0.5, 1.0),
        block_steps=(2.0,),
        velocity_windows=(1, 4),
        selection_pushes=1,
        selection_horizon=40,
    )
    predictor = KDEPredictor("polyflap", config).fit(pushes[:5])
    selection = predictor.selection
    assert selection["window"] in (1, 4) and predictor.features.window == selection["window"]
    assert selection["scales"]["global"] in (0.5, 1.0)
    # the chosen setting is one that was tried, within the 2 % gain a change must bring of the best
    assert selection["rollout_l1"] in selection["tried"].values()
    assert selection["rollout_l1"] <= min(selection["tried"].values()) / 0.98
    assert set(predictor.scales) <= {"global", *BLOCKS}


def test_rollout_beats_a_constant_pose_on_a_held_out_push(fitted, pushes):
    test = pushes[5]
    predicted = fitted.rollout(test.tracked_object_pose[:2], test.finger_pose)
    assert predicted.shape == test.object_pose.shape
    np.testing.assert_array_equal(predicted[:2], test.tracked_object_pose[:2])
    constant = np.repeat(test.tracked_object_pose[:1], len(test), axis=0)
    assert pose_l1_error(test.object_pose, predicted) < pose_l1_error(test.object_pose, constant)


def test_save_load_round_trip_gives_the_same_rollout(fitted, pushes, tmp_path):
    test = pushes[5]
    path = fitted.save(tmp_path / "kde.npz")
    loaded = KDEPredictor.load(path)
    a = fitted.rollout(test.tracked_object_pose[:2], test.finger_pose[:60])
    b = loaded.rollout(test.tracked_object_pose[:2], test.finger_pose[:60])
    np.testing.assert_array_equal(a, b)


def test_corrupt_or_missing_checkpoint_raises(tmp_path, fitted):
    with pytest.raises(CheckpointError, match="not found"):
        KDEPredictor.load(tmp_path / "missing.npz")
    path = fitted.save(tmp_path / "kde.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        KDEPredictor.load(path)


def test_predicting_before_fitting_and_bad_training_data_raise(pushes):
    predictor = KDEPredictor("polyflap")
    with pytest.raises(NotFittedError, match="fit"):
        predictor.rollout(pushes[0].tracked_object_pose[:2], pushes[0].finger_pose)
    with pytest.raises(InvalidArgumentError, match="empty"):
        predictor.fit([])
    with pytest.raises(InvalidArgumentError, match="cylinder"):
        KDEPredictor("cylinder").fit(pushes[:2])
    with pytest.raises(InvalidArgumentError, match="unknown push object"):
        KDEPredictor("teapot")
