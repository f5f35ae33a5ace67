"""The lift's reference predictors: the kinematically driven physics baseline and the rigid
grasp, on a recorded lift (no learning needed, so no Trajectory files)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import kopt_gym  # noqa: F401  (registers the envs)
from kopt_gym import geometry
from kopt_gym.envs.lift.contact import LinkPenetrationProbe
from kopt_gym.errors import InvalidArgumentError
from predictors.lift_physics import LiftPhysicsPredictor, held_seconds
from predictors.rigid_grasp import RigidGraspPredictor


@pytest.fixture(scope="module")
def lift():
    env = gym.make("kopt_gym/MultiContactLift-v0", object="stapler").unwrapped
    _, info = env.reset(seed=11)
    infos = [info]
    for _ in range(450):
        infos.append(env.step(np.zeros(7))[-1])
    return {
        "links": np.stack([i["finger_pose"] for i in infos]),
        "true": np.stack([i["object_pose"] for i in infos]),
        "tracked": np.stack([i["tracked_object_pose"] for i in infos]),
        "contacts": np.stack([i["link_contacts"] for i in infos]),
        "reference": info["reference"],
        "scan": info["object_scan"],
        "spheres": info["link_spheres"],
    }


def test_held_seconds_is_the_longest_all_links_run():
    contacts = np.zeros((10, 3), dtype=bool)
    contacts[1:3] = True  # 2 frames
    contacts[4:9] = True  # 5 frames
    contacts[6, 1] = False  # ... broken into 2 and 2
    assert held_seconds(contacts, 0.5) == pytest.approx(1.0)
    assert held_seconds(np.zeros((4, 3), dtype=bool), 0.1) == 0.0


def test_physics_baseline_drives_the_hand_along_the_links_and_leaves_the_object_at_rest(lift):
    predictor = LiftPhysicsPredictor("stapler")
    predictor._fitted = True  # no tuning: nothing to fit
    links, true = lift["links"], lift["true"]
    predictor.reset(true[:2], links[:2])
    grasp = int(lift["reference"].grasp_time * 30) - 15  # before the fingers reach the object
    for t in range(2, grasp):
        pose = predictor.predict(links[t])
        data, idx = predictor.data, predictor.index
        replayed = np.concatenate([data.xquat[idx.link_bodies], data.xpos[idx.link_bodies]], 1)
        assert geometry.position_error(replayed, links[t]).max() < 5e-4
        assert geometry.rotation_error(replayed, links[t]).max() < 1e-2
    assert geometry.position_error(pose, true[1]) < 1e-3  # untouched object stays put
    # the whole rollout: the grasp is recorded, the object is lifted at first
    pred = predictor.rollout(lift["tracked"][:2], links)
    assert pred.shape == (451, 7) and np.isfinite(pred).all()
    assert predictor.link_contacts.shape == (450, 3)
    assert predictor.held_seconds > 0.3
    lifted = int(lift["reference"].phase_ends[3] * 30) - 20  # during the lift
    assert pred[:lifted, 6].max() > true[0, 6] + 0.01


def test_rigid_grasp_carries_the_object_with_the_wrist_between_closing_and_opening(lift):
    predictor = RigidGraspPredictor(lift["scan"].points, lift["spheres"])
    predictor._fitted = True
    pred = predictor.rollout(lift["tracked"][:2], lift["links"])
    true = lift["true"]
    ref = lift["reference"]
    grasp = int(ref.grasp_time * 30)
    still = pred[1 : grasp - 15]  # before the grasp the object stays at its start pose
    np.testing.assert_allclose(still, np.repeat(lift["tracked"][1:2], len(still), 0), atol=1e-12)
    error_mm = geometry.position_error(pred, true) * 1000
    assert error_mm[grasp:].max() < 30 and error_mm[-1] < 15
    # the exact probe: the true poses overlap the links by the soft contacts' < 1.5 mm
    probe = LinkPenetrationProbe("stapler")
    assert probe.measure(true, lift["links"]).max() < 1.5
    assert probe.measure(true, lift["links"])[: grasp - 15].max() == 0.0


def test_bad_shapes_are_refused_with_the_expected_shape(lift):
    physics = LiftPhysicsPredictor("stapler")
    physics._fitted = True
    with pytest.raises(InvalidArgumentError, match=r"\(2, 3, 7\)"):
        physics.reset(lift["true"][:2], lift["links"][:2, :2])
    with pytest.raises(InvalidArgumentError, match=r"\(T, 3, 7\)"):
        physics.rollout(lift["true"][:2], lift["links"][:, 0])
    physics.reset(lift["true"][:2], lift["links"][:2])
    with pytest.raises(InvalidArgumentError, match=r"\(3, 7\)"):
        physics.predict(lift["links"][5, 0])
    with pytest.raises(InvalidArgumentError, match="valid objects"):
        LiftPhysicsPredictor("teapot")
    rigid = RigidGraspPredictor(lift["scan"].points, lift["spheres"])
    rigid._fitted = True
    with pytest.raises(InvalidArgumentError, match=r"\(T, 3, 7\)"):
        rigid.rollout(lift["true"][:2], lift["links"][:, :2])
    with pytest.raises(InvalidArgumentError, match=r"\(3, S, 4\)"):
        RigidGraspPredictor(lift["scan"].points, lift["spheres"][:2])
