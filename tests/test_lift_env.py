"""MultiContactLift-v0 beyond the registry-wide checks: the lift works, the reference is
randomised and exposed, the info has the contract's shapes, bad input is refused."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import kopt_gym  # noqa: F401  (registers the envs)
from kopt_gym import geometry
from kopt_gym.envs.lift import LIFT_OBJECTS, PHASES, LiftEnv, LiftReference, link_spheres
from kopt_gym.envs.lift.hand import (
    FINGER_LENGTH,
    FINGER_RADIUS,
    N_LINKS,
    SPHERES_PER_LINK,
    sphere_dent,
)
from kopt_gym.envs.lift.scene import TABLE_HEIGHT
from kopt_gym.errors import InvalidArgumentError

ZERO = np.zeros(7, dtype=np.float32)


def _make(**kwargs) -> LiftEnv:
    return gym.make("kopt_gym/MultiContactLift-v0", **kwargs).unwrapped


def _run(env: LiftEnv, seed: int):
    obs, info = env.reset(seed=seed)
    infos = [info]
    for _ in range(450):
        obs, reward, terminated, truncated, info = env.step(ZERO)
        infos.append(info)
        assert not terminated
    return infos


@pytest.mark.slow
@pytest.mark.parametrize("name", list(LIFT_OBJECTS))
def test_the_scripted_reference_lifts_every_object_and_puts_it_down(name):
    env = _make(object=name)
    for seed in (0, 1):
        infos = _run(env, seed)
        ref = infos[0]["reference"]
        z = np.array([i["object_pose"][6] for i in infos]) - infos[0]["object_pose"][6]
        phases = [ref.phase(i["time"]) for i in infos]
        held = [k for k, p in enumerate(phases) if p in ("lift", "carry", "hold", "put_down")]
        hold = [k for k, p in enumerate(phases) if p == "hold"]
        # every link touches the object while it is carried, the object rises with the wrist
        lifted = [k for k, p in enumerate(phases) if p in ("carry", "hold")]
        assert all(infos[k]["link_contacts"].all() for k in lifted), (name, seed)
        assert z[hold].min() > 0.75 * ref.lift_height, (name, seed)
        # and stays within 2.5 cm of where a rigid grasp would carry it
        rigid = ref.rigid_object_poses(infos[0]["object_pose"])
        error = [np.linalg.norm(infos[k]["object_pose"][4:] - rigid[k, 4:]) for k in held]
        assert max(error) < 0.025, (name, seed, max(error))
        # back on the table at the end, released, never sunk into it
        assert abs(z[-1]) < 0.004 and not infos[-1]["contact"], (name, seed)
        assert env.data.warning.number.sum() == 0


def test_reference_is_randomised_per_seed_exposed_and_followed():
    env = _make(object="stapler")
    _, info = env.reset(seed=3)
    ref = info["reference"]
    assert isinstance(ref, LiftReference) and ref == env.reference
    assert ref.wrist_poses.shape == (451, 7) and ref.finger_targets.shape == (451, N_LINKS)
    assert list(np.argsort(ref.phase_ends)) == list(range(len(PHASES)))
    assert ref.phase_ends[-1] <= 15.0
    assert ref.phase(0.0) == "reach" and ref.phase(14.99) == "retreat"
    obs, _ = env.reset(seed=3)
    assert env.reference == ref  # same seed, same reference
    env.reset(seed=4)
    other = env.reference
    assert other.grasp_offset != ref.grasp_offset and other.lift_height != ref.lift_height
    assert not np.isclose(other.phase_ends, ref.phase_ends).all()
    # the zero action follows the reference: wrist within 3 mm / 1 deg (stiff weld), and the
    # observation's "reference" is the next frame's target
    env.reset(seed=3)
    for k in range(1, 200):
        target = env.step(ZERO)[0]["reference"]
        wrist = env.unwrapped._observe(env._object_pose())[1]["wrist_pose"]
        assert geometry.position_error(wrist, ref.wrist_poses[k]) < 0.003
        assert geometry.rotation_error(wrist, ref.wrist_poses[k]) < np.radians(1.0)
        np.testing.assert_array_equal(target[:7], ref.wrist_poses[k + 1])


def test_residual_action_moves_the_wrist_off_the_reference():
    env = _make(object="box", tracker_noise_scale=0.0)
    env.reset(seed=0)
    action = np.array([1.0, 0, 0, 0, 0, 0, 0], dtype=np.float32)
    for _ in range(10):
        _, _, _, _, info = env.step(action)
    offset = info["wrist_pose"][4:] - env.reference.wrist_poses[10, 4:]
    np.testing.assert_allclose(offset, [env.max_wrist_offset, 0, 0], atol=0.002)


def test_info_has_link_poses_spheres_true_and_tracked_object_pose():
    env = _make(object="stapler")
    _, info = env.reset(seed=0)
    assert info["object_pose"].shape == (7,) and info["tracked_object_pose"].shape == (7,)
    assert info["finger_pose"].shape == (N_LINKS, 7)
    assert info["link_spheres"].shape == (N_LINKS, SPHERES_PER_LINK, 4)
    assert set(info["physics"]) == {"mass", "friction"}
    # tracked pose: near the truth (a few mm), not equal to it
    gap = geometry.position_error(info["tracked_object_pose"], info["object_pose"])
    assert 0 < gap < 0.03
    clean = _make(object="stapler", tracker_noise_scale=0.0)
    _, info = clean.reset(seed=0)
    np.testing.assert_allclose(info["tracked_object_pose"], info["object_pose"], atol=1e-12)


def test_link_spheres_cover_the_finger_capsules():
    env = _make(object="stapler")
    env.reset(seed=0)
    for _ in range(70):  # fingers closing, links tilted
        _, _, _, _, info = env.step(ZERO)
    spheres = info["link_spheres"]
    for k, name in enumerate(("thumb", "first", "middle")):
        world = geometry.transform_points(info["finger_pose"][k], spheres[k, :, :3])
        gid = env.model.geom(f"{name}_collision").id
        centre = env.data.geom_xpos[gid]
        axis = env.data.geom_xmat[gid].reshape(3, 3)[:, 2]
        along = (world - centre) @ axis
        off = np.linalg.norm(world - centre - along[:, None] * axis, axis=1)
        np.testing.assert_allclose(off, 0.0, atol=1e-9)  # on the capsule's segment
        np.testing.assert_allclose(
            np.sort(along), np.linspace(-1, 1, SPHERES_PER_LINK) * FINGER_LENGTH / 2
        )
    np.testing.assert_allclose(spheres[..., 3], FINGER_RADIUS)
    # every point of the capsule's side lies within the dent of the spheres' union (the
    # checker cannot miss a link sunk deeper than that between two sphere centres)
    z = -np.linspace(0.0, FINGER_LENGTH, 801)
    side = np.stack([np.full_like(z, FINGER_RADIUS), np.zeros_like(z), z], axis=1)
    gap = np.linalg.norm(side[:, None] - spheres[0, None, :, :3], axis=2).min(axis=1)
    dent = sphere_dent(SPHERES_PER_LINK)
    assert dent <= 0.00025
    assert 0.9 * dent < (gap - FINGER_RADIUS).max() <= dent + 1e-12
    with pytest.raises(InvalidArgumentError, match="spheres_per_link"):
        link_spheres(1)


def test_physics_options_and_randomisation():
    env = _make(object="bottle", randomize_physics=True)
    default = env.default_physics["mass"]
    masses = {env.reset(seed=s)[1]["physics"]["mass"] for s in range(3)}
    assert len(masses) == 3 and all(0.7 * default <= m <= 1.3 * default for m in masses)
    _, info = env.reset(seed=0, options={"physics": {"mass": 0.5, "friction": 0.9}})
    assert info["physics"] == {"mass": 0.5, "friction": 0.9}
    assert env.model.body_mass[env.index.object_body] == 0.5
    pose = np.array([1.0, 0, 0, 0, 0.01, -0.01, TABLE_HEIGHT + 0.08])
    _, info = env.reset(seed=0, options={"object_pose": pose})
    np.testing.assert_allclose(info["object_pose"], pose)


def test_bad_arguments_name_the_problem_and_the_valid_values():
    with pytest.raises(InvalidArgumentError, match="valid objects: stapler, box, bottle"):
        _make(object="teapot")
    with pytest.raises(InvalidArgumentError, match="max_wrist_offset"):
        _make(max_wrist_offset=float("nan"))
    with pytest.raises(InvalidArgumentError, match="friction_range"):
        _make(friction_range=(1.0, 0.5))
    env = _make()
    with pytest.raises(InvalidArgumentError, match="unknown reset options"):
        env.reset(seed=0, options={"goal": [0, 0]})
    with pytest.raises(InvalidArgumentError, match="valid keys"):
        env.reset(seed=0, options={"physics": {"com": [0, 0, 0]}})
    with pytest.raises(InvalidArgumentError, match="object_pose must be 7"):
        env.reset(seed=0, options={"object_pose": [0, 0, 0]})
    env.reset(seed=0)
    with pytest.raises(InvalidArgumentError, match=r"shape \(7,\)"):
        env.step(np.zeros(3))
    with pytest.raises(InvalidArgumentError, match="finite"):
        env.step(np.full(7, np.inf))


def test_hand_state_from_links_inverts_the_hands_kinematics():
    from kopt_gym.envs.lift.hand import hand_state_from_links

    env = _make(object="bottle")
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    links, palms, angles = [], [], []
    for _ in range(90):  # random residuals: tilted wrist, any closing
        _, _, _, _, info = env.step(rng.uniform(-1, 1, 7))
        links.append(info["finger_pose"])
        palms.append(info["wrist_pose"])
        angles.append(env.data.qpos[env.index.finger_qpos].copy())
    palm, q = hand_state_from_links(np.array(links))  # batched over frames
    assert geometry.position_error(palm, np.array(palms)).max() < 1e-9
    assert geometry.rotation_error(palm, np.array(palms)).max() < 1e-9
    np.testing.assert_allclose(q, np.array(angles), atol=1e-9)
    with pytest.raises(InvalidArgumentError, match=r"\(\.\.\., 3, 7\)"):
        hand_state_from_links(np.zeros((4, 7)))
