"""The MuJoCo physics baseline: replay accuracy, parameter tuning, persistence and bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import kopt_gym  # noqa: F401  (registers the envs)
from baselines.random_push import RandomPushPolicy
from kopt_gym.envs.push.collection import PUSH_ENV_ID, episode_seed, record_push
from kopt_gym.errors import CheckpointError, InvalidArgumentError, NotFittedError
from kopt_gym.metrics import position_error_mm, rotation_error_deg
from predictors.checkpoint import save_checkpoint
from predictors.physics import PARAM_NAMES, PhysicsPredictor

# Hidden physics of the recorded data: heavier, grippier and off-centre compared with the
# polyflap's XML (0.08 kg, 0.5, com at the origin). The predictor is never told these.
HIDDEN = {"mass": 0.15, "friction": 0.8, "com": [0.01, -0.01, 0.0]}


def _pushes(n: int, seed: int, tracker_noise_scale: float, min_contact_frames: int = 10):
    """``n`` random polyflap pushes that touch the object for ``min_contact_frames`` frames."""
    env = gym.make(
        PUSH_ENV_ID, object="polyflap", physics=HIDDEN, tracker_noise_scale=tracker_noise_scale
    )
    pushes, episode = [], 0
    while len(pushes) < n:
        reset_seed = episode_seed(seed, episode)
        episode += 1
        push = record_push(env, RandomPushPolicy.for_env(env, seed=reset_seed), reset_seed)
        if push.contact.sum() >= min_contact_frames:
            pushes.append(push)
    env.close()
    return pushes


@pytest.fixture(scope="module")
def noisy_pushes():
    """Six polyflap pushes seen through the default (noisy) tracker."""
    return _pushes(6, seed=0, tracker_noise_scale=1.0)


@pytest.fixture(scope="module")
def long_pushes():
    """Six noiseless polyflap pushes with 100+ contact frames (short touches barely tell
    parameters apart: default and hidden physics differ by 0.002-0.04 in eq. (10) on them)."""
    return _pushes(6, seed=0, tracker_noise_scale=0.0, min_contact_frames=100)


@pytest.fixture(scope="module")
def tuned(long_pushes):
    """Tuned on three pushes with a small budget (about 8 s); three are held out."""
    predictor = PhysicsPredictor("polyflap", tune=True, tune_pushes=3, tune_max_evals=15)
    return predictor.fit(long_pushes[:3])


# --------------------------------------------------------------------------------------------
# replay


def test_true_physics_from_true_start_reproduces_the_recorded_push(noisy_pushes):
    predictor = PhysicsPredictor("polyflap", physics=HIDDEN).fit(noisy_pushes)
    mean_mm, mean_deg = [], []
    for push in noisy_pushes:
        predicted = predictor.rollout(push.object_pose[:2], push.finger_pose)
        assert predictor.finger_error < 1e-3  # the replayed finger follows within 1 mm
        mean_mm.append(position_error_mm(push.object_pose, predicted).mean())
        mean_deg.append(rotation_error_deg(push.object_pose, predicted).mean())
    print(f"replay error per push: {np.round(mean_mm, 2)} mm, {np.round(mean_deg, 2)} deg")
    # Same engine and parameters; only the start state (frame 1 with a finite-difference
    # velocity instead of the recorder's full state) and the servo replay differ. Typical pushes
    # stay within a millimetre and a degree. Some pushes sit at a bifurcation (the polyflap
    # tips or not): there a 0.1% change of the recorder's own friction moves the object 20 mm
    # and 97 deg on average, so the worst push gets a looser bound.
    assert np.median(mean_mm) < 1.0 and np.median(mean_deg) < 1.0
    assert max(mean_mm) < 5.0 and max(mean_deg) < 10.0


def test_reset_sets_the_finite_difference_velocity():
    pushes = _pushes(1, seed=1, tracker_noise_scale=0.0)
    predictor = PhysicsPredictor("polyflap").fit(pushes)
    dt = predictor.dt
    v = np.array([0.03, -0.02, 0.0])  # m/s, world
    w_body = np.array([0.0, 0.1, 0.5])  # rad/s, body frame
    q1 = Rotation.from_euler("z", 0.7)
    q0 = q1 * Rotation.from_rotvec(-w_body * dt)  # q1 = q0 exp(w dt), rotation in body frame
    p1 = np.array([0.05, 0.02, 0.45])
    start = np.stack(
        [
            np.concatenate([q0.as_quat(scalar_first=True), p1 - v * dt]),
            np.concatenate([q1.as_quat(scalar_first=True), p1]),
        ]
    )
    finger = np.tile([1.0, 0, 0, 0, 0.2, 0.0, 0.43], (2, 1))
    predictor.reset(start, finger)
    qvel = predictor._env.data.qvel[predictor._env._object_qvel :][:6]
    np.testing.assert_allclose(qvel[:3], v, atol=1e-9)
    np.testing.assert_allclose(qvel[3:], w_body, atol=1e-9)

    at_rest = PhysicsPredictor("polyflap", start_velocity="zero").fit(pushes)
    at_rest.reset(start, finger)
    assert not at_rest._env.data.qvel.any()


def test_finger_that_cannot_follow_warns(noisy_pushes):
    predictor = PhysicsPredictor("polyflap").fit(noisy_pushes)
    push = noisy_pushes[0]
    predictor.reset(push.object_pose[:2], push.finger_pose[:2])
    jump = push.finger_pose[1].copy()
    jump[4] += 0.05  # 5 cm in one frame; the servo moves at most 1 cm
    with pytest.warns(RuntimeWarning, match="finger"):
        predictor.predict(jump)
    assert predictor.finger_error > 0.03


# --------------------------------------------------------------------------------------------
# tuning


def test_tuning_lowers_training_and_held_out_error(tuned, long_pushes):
    result = tuned.tuning
    assert tuned.name == "physics_tuned"
    assert len(result.error) == 15 and result.params.shape == (15, len(PARAM_NAMES))
    np.testing.assert_allclose(result.params[0], tuned.default_params)  # starts at the XML
    np.testing.assert_allclose(tuned.params, result.params[result.best])
    low, high = tuned.bounds.T
    assert np.all((result.params >= low) & (result.params <= high))
    assert result.best_error < 0.5 * result.initial_error  # measured 0.129 -> 0.037

    held_out = long_pushes[3:]
    default = PhysicsPredictor("polyflap").fit(held_out)
    assert tuned.evaluate(held_out) < 0.5 * default.evaluate(held_out)  # measured 0.330 -> 0.077
    # Moved towards the hidden physics (friction 0.8 > 0.5, com y -1 cm).
    assert tuned.physics["friction"] > 0.55 and tuned.physics["com"][1] < -0.005


def test_fixed_bounds_keep_a_parameter_out_of_the_search():
    pushes = _pushes(1, seed=2, tracker_noise_scale=0.0)
    predictor = PhysicsPredictor(
        "polyflap", tune=True, tune_pushes=1, tune_max_evals=4, bounds={"mass": (0.08, 0.08)}
    ).fit(pushes)
    assert np.all(predictor.tuning.params[:, 0] == 0.08)
    assert len(np.unique(predictor.tuning.params[:, 1])) > 1


# --------------------------------------------------------------------------------------------
# persistence


def test_save_load_round_trip_gives_identical_rollouts(tuned, long_pushes, tmp_path):
    path = tuned.save(tmp_path / "physics.npz")
    loaded = PhysicsPredictor.load(path)
    assert loaded.name == "physics_tuned" and loaded.is_fitted
    np.testing.assert_array_equal(loaded.params, tuned.params)
    np.testing.assert_array_equal(loaded.tuning.params, tuned.tuning.params)
    np.testing.assert_array_equal(loaded.tuning.error, tuned.tuning.error)
    push = long_pushes[4]
    start = push.tracked_object_pose[:2]
    np.testing.assert_array_equal(
        loaded.rollout(start, push.finger_pose), tuned.rollout(start, push.finger_pose)
    )


def test_corrupt_or_foreign_checkpoint_raises(tuned, tmp_path):
    path = tuned.save(tmp_path / "physics.npz")
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2 : len(raw) // 2 + 16] = b"\xff" * 16
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError):
        PhysicsPredictor.load(path)
    with pytest.raises(CheckpointError, match="not found"):
        PhysicsPredictor.load(tmp_path / "missing.npz")
    other = save_checkpoint(tmp_path / "kde.npz", "kde", 1, {}, {})
    with pytest.raises(CheckpointError, match="kde"):
        PhysicsPredictor.load(other)
    bad = save_checkpoint(tmp_path / "bad.npz", "physics", 1, {"object_name": "polyflap"}, {})
    with pytest.raises(CheckpointError, match="invalid"):
        PhysicsPredictor.load(bad)


# --------------------------------------------------------------------------------------------
# bad input


def test_use_before_fit_or_reset_raises(noisy_pushes):
    predictor = PhysicsPredictor("polyflap")
    push = noisy_pushes[0]
    with pytest.raises(NotFittedError):
        predictor.predict(push.finger_pose[2])
    with pytest.raises(NotFittedError):
        predictor.rollout(push.object_pose[:2], push.finger_pose)
    with pytest.raises(NotFittedError):
        predictor.save("unused.npz")
    predictor.fit(noisy_pushes)
    with pytest.raises(InvalidArgumentError, match="reset"):
        predictor.predict(push.finger_pose[2])


def test_bad_arguments_raise(noisy_pushes):
    with pytest.raises(InvalidArgumentError, match="polyflap, cylinder, double_cylinder"):
        PhysicsPredictor("cube")
    with pytest.raises(InvalidArgumentError, match="empty"):
        PhysicsPredictor("polyflap").fit([])
    with pytest.raises(InvalidArgumentError, match="'cylinder'.*'polyflap'"):
        PhysicsPredictor("cylinder").fit(noisy_pushes)
    with pytest.raises(InvalidArgumentError, match="bounds"):
        PhysicsPredictor("polyflap", bounds={"inertia": (0, 1)})
    with pytest.raises(InvalidArgumentError, match="low <= high"):
        PhysicsPredictor("polyflap", bounds={"friction": (0.9, 0.1)})
    with pytest.raises(InvalidArgumentError, match="start_velocity"):
        PhysicsPredictor("polyflap", start_velocity="guess")
    with pytest.raises(InvalidArgumentError, match="physics"):
        PhysicsPredictor("polyflap", physics={"density": 1.0})
    predictor = PhysicsPredictor("polyflap").fit(noisy_pushes)
    push = noisy_pushes[0]
    with pytest.raises(InvalidArgumentError, match=r"\(2, 7\)"):
        predictor.reset(push.object_pose[:1], push.finger_pose[:2])
    predictor.reset(push.object_pose[:2], push.finger_pose[:2])
    with pytest.raises(InvalidArgumentError, match=r"\(7,\)"):
        predictor.predict(push.finger_pose[2, 4:])
