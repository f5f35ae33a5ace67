"""Predictors under K contact links (issue 12): the K = 1 push path is unchanged, K = 3 works.

No simulator runs here: the push data come from a scripted kinematic rule and the lift data from
a box held by three links (each a fingertip and a proximal sphere), so the reference numbers do
not depend on the MuJoCo version.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kopt_gym import geometry
from kopt_gym.collision import CollisionChecker, LinkSpheres, SurfacePoints
from kopt_gym.dataset import Trajectory
from kopt_gym.envs.push.env import TABLE_HEIGHT, make_push_checker
from kopt_gym.errors import CheckpointError, InvalidArgumentError
from kopt_gym.metrics import pose_l1_error
from predictors.base import as_link_poses
from predictors.kde import KDEConfig, KDEPredictor
from predictors.kinematic import KinematicConfig, KinematicOptimizer
from predictors.reference import ConstantPredictor, ConstantVelocityPredictor

FIXED = {"bandwidth": "fixed", "bandwidth_scale": 0.7, "labels": "tracked"}


# ------------------------------------------------------------------------------ push, K = 1


def synthetic_pushes(object_name="polyflap", n=6, frames=90, seed=0) -> list[Trajectory]:
    """Pushes made by a scripted kinematic rule, no simulator: the finger moves in a straight
    line at 4 mm per frame; while it touches the object (checker clearance below 1 mm) the
    object slides 0.85x the finger's step and turns 0.02 rad per frame; tracked poses add
    0.5 mm / 0.5 deg Gaussian noise."""
    checker = make_push_checker(object_name)
    rest_z = TABLE_HEIGHT - checker.surface.points[:, 2].min()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        yaw = rng.uniform(-np.pi, np.pi)
        heading = rng.uniform(-np.pi, np.pi)
        turn = rng.choice([-1.0, 1.0]) * 0.02
        d = np.array([np.cos(heading), np.sin(heading), 0.0])
        obj = np.concatenate([Rotation.from_euler("z", yaw).as_quat(scalar_first=True),
                              [0.0, 0.0, rest_z]])  # fmt: skip
        finger = np.array([0.0, 0.0, rest_z]) - 0.09 * d + rng.normal(0, 0.01, 3) * [1, 1, 0]
        poses, fingers, contact = [], [], []
        for _ in range(frames):
            poses.append(obj.copy())
            fingers.append(np.concatenate([[1.0, 0, 0, 0], finger]))
            clear = checker.check(obj, finger[None]).finger_clearance[0]
            touching = clear < 0.001
            contact.append(bool(clear < checker.contact_margin))
            step = 0.004 * d
            finger = finger + step
            if touching:
                rot = Rotation.from_euler("z", turn) * Rotation.from_quat(
                    obj[:4], scalar_first=True
                )
                obj = np.concatenate([rot.as_quat(scalar_first=True), obj[4:] + 0.85 * step])
        poses = np.array(poses)
        noise_rot = Rotation.from_rotvec(rng.normal(0, np.deg2rad(0.5), (frames, 3)))
        tracked_rot = noise_rot * Rotation.from_quat(poses[:, :4], scalar_first=True)
        tracked = np.column_stack(
            [
                tracked_rot.as_quat(scalar_first=True),
                poses[:, 4:] + rng.normal(0, 0.0005, (frames, 3)),
            ]
        )
        out.append(Trajectory(np.array(fingers), poses, tracked, np.array(contact),
                              object_name, seed=i))  # fmt: skip
    return out


# Predicted poses at frames 10, 40, 60, 89 of push 5 (fitted on pushes 0-4), and the sum of the
# whole rollout, from main cbbf42c (before the K-link interface).
# OpenBLAS picks its kernels by CPU (DYNAMIC_ARCH), so the same code rounds differently in the
# last bits on another machine (measured: 6e-9 relative on an AMD EPYC against the machine
# that recorded these): the numbers are compared to 1e-6, which any change of behaviour exceeds.
REL = 1e-6
REFERENCE = {
    "ours": [
        [
            0.710955870810191,
            0.0014422417203398701,
            -0.0031400073526441715,
            -0.7032281351404881,
            0.0026588354914293495,
            -0.01718799824464919,
            0.4500819164703811,
        ],
        [
            0.49523981577907994,
            0.002521575912571343,
            -0.0013463595874330563,
            -0.8687516065239141,
            -0.004241378742190192,
            -0.11078246268959535,
            0.4501705575927513,
        ],
        [
            0.42206171099893086,
            0.004491561332886853,
            -0.01090361896729516,
            -0.9064904020886619,
            -0.015735645397774053,
            -0.13019609397261006,
            0.45087274832992463,
        ],
        [
            0.40592820236984045,
            -0.005756239918904247,
            0.00047682715739223345,
            -0.9138867177383901,
            -0.016771955593631784,
            -0.12863321105713807,
            0.44939278730289584,
        ],
    ],
    "ours_sum": 2.474917680180276,
    "paper_sum": 5.405889780752684,
    "cleaned_sum": 4.137660165154419,
    "ours_opt_sum": 1.3069087458066093,
    "ours_opt_corrections": 80,
    "clean_sum": 81.61519024306904,
}


@pytest.fixture(scope="module")
def pushes():
    return synthetic_pushes()


@pytest.mark.parametrize(
    "name, config",
    [
        ("ours", KDEConfig(**FIXED)),
        ("paper", KDEConfig.paper(**FIXED)),
        ("cleaned", KDEConfig(bandwidth="fixed", bandwidth_scale=0.7)),
    ],
)
def test_push_predictions_equal_main_for_both_finger_layouts(name, config, pushes):
    """The K-link interface changed nothing for push: the same numbers as main cbbf42c, and
    ``(T, 7)`` and ``(T, 1, 7)`` finger poses give bit-identical rollouts."""
    predictor = KDEPredictor("polyflap", config).fit(pushes[:5])
    assert predictor.n_links == 1 and predictor.features.blocks[2] == "finger"
    test = pushes[5]
    flat = predictor.rollout(test.tracked_object_pose[:2], test.finger_pose)
    links = predictor.rollout(test.tracked_object_pose[:2], test.link_poses)
    np.testing.assert_array_equal(flat, links)
    assert flat.sum() == pytest.approx(REFERENCE[f"{name}_sum"], rel=REL, abs=1e-9)
    if name == "ours":
        np.testing.assert_allclose(flat[[10, 40, 60, 89]], REFERENCE["ours"], rtol=0, atol=1e-8)


def test_push_optimiser_and_cleaning_equal_main(pushes):
    predictor = KDEPredictor("polyflap", KDEConfig(**FIXED)).fit(pushes[:5])
    optimizer = KinematicOptimizer(predictor.checker, rng=0)
    test = pushes[5]
    with_opt = predictor.with_optimizer(optimizer)
    rolled = with_opt.rollout(test.tracked_object_pose[:2], test.link_poses)
    assert rolled.sum() == pytest.approx(REFERENCE["ours_opt_sum"], rel=REL, abs=1e-9)
    assert len(with_opt.corrections) == REFERENCE["ours_opt_corrections"]
    # the same optimiser (its swarm's generator has moved on) through the link interface
    cleaned = optimizer.clean_track_links(test.tracked_object_pose, test.link_poses)
    assert cleaned.sum() == pytest.approx(REFERENCE["clean_sum"], rel=REL, abs=1e-9)


def test_reference_predictors_take_either_layout(pushes):
    test = pushes[5]
    for cls in (ConstantPredictor, ConstantVelocityPredictor):
        predictor = cls().fit(pushes[:5])
        np.testing.assert_array_equal(
            predictor.rollout(test.tracked_object_pose[:2], test.finger_pose),
            predictor.rollout(test.tracked_object_pose[:2], test.link_poses),
        )
        with pytest.raises(InvalidArgumentError, match=r"\(T, 7\) or \(T, 1, 7\)"):
            predictor.rollout(test.tracked_object_pose[:2], np.tile(test.link_poses, (1, 3, 1)))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda p, t: p.reset(t.tracked_object_pose[0], t.finger_pose[:2]), r"object_start"),
        (lambda p, t: p.reset(t.tracked_object_pose[:2], t.finger_pose[:2, 4:]),
         r"finger_start must be \(2, 7\) or \(2, 1, 7\).*got shape \(2, 3\)"),
        (lambda p, t: p.reset(t.tracked_object_pose[:2], np.tile(t.link_poses[:2], (1, 3, 1))),
         r"finger_start must be .*one finger.*got shape \(2, 3, 7\)"),
        (lambda p, t: p.reset(t.tracked_object_pose[:2], t.finger_pose[:3]), r"\(2, 7\)"),
        (lambda p, t: p.rollout(t.tracked_object_pose[:2], t.finger_pose[:1]), r"T >= 2"),
        (lambda p, t: p.rollout(t.tracked_object_pose[:2], t.finger_pose[:, :6]), r"\(T, 7\)"),
    ],
)  # fmt: skip
def test_wrong_shapes_raise_errors_naming_the_expected_shape(call, match, pushes):
    predictor = KDEPredictor("polyflap", KDEConfig(**FIXED)).fit(pushes[:5])
    with pytest.raises(InvalidArgumentError, match=match):
        call(predictor, pushes[5])
    predictor.reset(pushes[5].tracked_object_pose[:2], pushes[5].finger_pose[:2])
    for bad in (pushes[5].finger_pose[2, 4:], np.zeros((2, 7)), np.zeros((1, 1, 7))):
        with pytest.raises(InvalidArgumentError, match=r"finger_next must be \(7,\) or \(1, 7\)"):
            predictor.predict(bad)


def test_as_link_poses_normalises_and_validates():
    one = np.arange(7.0)
    assert as_link_poses(one, "f").shape == (1, 7)
    assert as_link_poses(np.zeros((3, 7)), "f").shape == (3, 7)
    assert as_link_poses(np.zeros((5, 7)), "f", frames="T").shape == (5, 1, 7)
    assert as_link_poses(np.zeros((5, 3, 7)), "f", frames="T", n_links=3).shape == (5, 3, 7)
    with pytest.raises(InvalidArgumentError, match=r"f must be \(5, 3, 7\) \(the model was fit"):
        as_link_poses(np.zeros((5, 2, 7)), "f", frames=5, n_links=3)
    with pytest.raises(InvalidArgumentError, match="finite"):
        as_link_poses(np.full(7, np.nan), "f")
    with pytest.raises(InvalidArgumentError, match=r"\(K, 7\)"):
        as_link_poses(np.zeros((0, 7)), "f")


def test_version_2_push_checkpoints_still_load(pushes, tmp_path):
    """A checkpoint of the push KDE written before K links (version 2: no n_links) loads as
    K = 1 and predicts the same; an unknown version names the fix."""
    from predictors.checkpoint import load_checkpoint, save_checkpoint

    predictor = KDEPredictor("polyflap", KDEConfig(**FIXED)).fit(pushes[:5])
    config, arrays = load_checkpoint(predictor.save(tmp_path / "v3.npz"), "kde", 3)
    del config["n_links"]
    old = save_checkpoint(tmp_path / "v2.npz", "kde", 2, config, arrays)
    loaded = KDEPredictor.load(old)
    test = pushes[5]
    assert loaded.n_links == 1
    np.testing.assert_array_equal(
        loaded.rollout(test.tracked_object_pose[:2], test.finger_pose[:30]),
        predictor.rollout(test.tracked_object_pose[:2], test.finger_pose[:30]),
    )
    save_checkpoint(tmp_path / "v9.npz", "kde", 9, config, arrays)
    with pytest.raises(CheckpointError, match=r"version 9, this code reads version 2 or 3.*fit"):
        KDEPredictor.load(tmp_path / "v9.npz")


# ------------------------------------------------------------------------------ lift, K = 3

HALF = np.array([0.075, 0.02, 0.02])  # m, half sizes of a stapler-like box
R_TIP, R_PROXIMAL = 0.008, 0.009  # m
# Each link: its fingertip sphere at the link origin, a proximal sphere 2.5 cm back along the
# link's z axis (which points away from the object), and one r = 0 padding row.
SPHERES = np.array([[[0, 0, 0, R_TIP], [0, 0, 0.025, R_PROXIMAL], [0, 0, 0, 0]]] * 3)


@pytest.fixture(scope="module")
def box_checker() -> CollisionChecker:
    xml = (
        '<mujoco><worldbody><body name="object"><freejoint/><geom type="box" '
        f'size="{HALF[0]} {HALF[1]} {HALF[2]}"/></body></worldbody></mujoco>'
    )
    surface = SurfacePoints.from_body(mujoco.MjModel.from_xml_string(xml), "object",
                                      spacing=0.004, rng=0)  # fmt: skip
    return CollisionChecker(surface, R_TIP, TABLE_HEIGHT)


def link_pose(tip: np.ndarray, outward: np.ndarray) -> np.ndarray:
    """A link pose with its fingertip sphere at ``tip`` (world) and its z axis ``outward``."""
    rot, _ = Rotation.align_vectors([outward], [[0.0, 0.0, 1.0]])
    return np.concatenate([rot.as_quat(scalar_first=True), tip])


def along_the_face(obj: np.ndarray) -> np.ndarray:
    """A link lying along the -y face of the box at ``obj``, its fingertip beyond the box's -x
    end (1.5 cm clear) and its proximal sphere touching the face."""
    return link_pose(obj[4:] + [-HALF[0] - 0.015, -(HALF[1] + R_PROXIMAL), 0.0], [1.0, 0, 0])


def grasp(obj: np.ndarray, x: float = 0.0, gap: float = 0.0) -> np.ndarray:
    """``(3, 7)`` links pinching an axis-aligned box at ``obj`` across y: a thumb on the +y face
    at ``x``, two fingers on the -y face at ``x +- 3 cm``, fingertips ``gap`` (m) off the faces."""
    centre = obj[4:]
    side = HALF[1] + R_TIP + gap
    return np.stack([
        link_pose(centre + [x, side, 0.0], [0.0, 1.0, 0.0]),
        link_pose(centre + [x + 0.03, -side, 0.0], [0.0, -1.0, 0.0]),
        link_pose(centre + [x - 0.03, -side, 0.0], [0.0, -1.0, 0.0]),
    ])  # fmt: skip


def synthetic_lifts(checker, n=5, seed=0) -> list[Trajectory]:
    """Reach-close-lift-hold trajectories of 100 frames (3.3 s): the links descend open over the
    box resting on the table (frames 0-29), close (30-44), lift it rigidly by 8-12 cm (45-79) and
    hold (80-99). Tracked poses add 0.5 mm / 0.5 deg Gaussian noise."""
    rng = np.random.default_rng(seed)
    links_spheres = LinkSpheres(SPHERES)
    out = []
    for i in range(n):
        rest = np.array([1.0, 0, 0, 0, *rng.uniform(-0.05, 0.05, 2), TABLE_HEIGHT + HALF[2]])
        x, height = rng.uniform(-0.02, 0.02), rng.uniform(0.08, 0.12)
        gap = np.concatenate([np.full(30, 0.03), np.linspace(0.03, 0.0, 15), np.zeros(55)])
        lift = np.concatenate([np.zeros(45), height * np.sin(np.linspace(0, np.pi / 2, 35)) ** 2,
                               np.full(20, height)])  # fmt: skip
        above = np.concatenate([np.linspace(0.05, 0.0, 30), np.zeros(70)])
        poses, links = np.tile(rest, (100, 1)), []
        for t in range(100):
            poses[t, 6] += lift[t]
            frame = poses[t].copy()
            frame[6] += above[t]
            links.append(grasp(frame, x, gap[t]))
        links = np.array(links)
        contact = links_spheres.per_link(
            checker.check_links(poses, links, links_spheres).finger_contact
        ).any(axis=1)
        noise = Rotation.from_rotvec(rng.normal(0, np.deg2rad(0.5), (100, 3)))
        tracked = np.column_stack([noise.as_quat(scalar_first=True),
                                   poses[:, 4:] + rng.normal(0, 0.0005, (100, 3))])  # fmt: skip
        out.append(Trajectory(links, poses, tracked, contact, "box", {"mass": 0.3}, seed=i))
    return out


@pytest.fixture(scope="module")
def lifts(box_checker):
    return synthetic_lifts(box_checker)


@pytest.fixture(scope="module")
def lift_kde(box_checker, lifts):
    config = KDEConfig(**FIXED, velocity_windows=None)
    return KDEPredictor("box", config, checker=box_checker, links=LinkSpheres(SPHERES)).fit(
        lifts[:4]
    )


def test_three_link_kde_fits_and_predicts_the_lift(lift_kde, lifts):
    """Eq. (4) with N = 3: three finger-object transforms and three finger motions, each link a
    block with its own bandwidth; the held-out lift is predicted better than by a constant pose
    (the object is lifted 8-12 cm)."""
    feats = lift_kde.features
    assert lift_kde.n_links == 3
    assert [b for b in feats.collision_input if b.startswith("finger")] == [
        "finger_0", "finger_1", "finger_2", "finger_motion_0", "finger_motion_1",
        "finger_motion_2"]  # fmt: skip
    assert lift_kde.collision.inputs.shape[1] == 3 + 1 + 9 + 6 + 9
    test = lifts[4]
    predicted = lift_kde.rollout(test.tracked_object_pose[:2], test.finger_pose)
    assert predicted.shape == (100, 7) and np.isfinite(predicted).all()
    lifted = test.object_pose[-1, 6] - test.object_pose[0, 6]
    final_error = abs(predicted[-1, 6] - test.object_pose[-1, 6])
    # a constant pose is off by all of it. Measured: 4.9 of 9.5 cm at this bandwidth scale (0.7),
    # 0.6 cm at 0.35: the broad kernels lag behind the lift, the latency the paper saw (sec. V)
    assert final_error < 0.6 * lifted
    # and before the grasp closes the box stays on the table
    assert np.abs(predicted[:30, 6] - test.object_pose[:30, 6]).max() < 0.005


def test_carried_output_follows_a_lifting_hand_the_object_output_lags(box_checker, lifts):
    """``collision_output="carried"``: the collision model predicts the object's motion relative
    to being carried by the links, so a held box rises with the hand; the paper's object-frame
    output averages its neighbours' lifts and lags (4.9 of 9.5 cm, see above)."""
    test = lifts[4]
    lifted = test.object_pose[-1, 6] - test.object_pose[0, 6]
    final = {}
    for output in ("carried", "object"):
        config = KDEConfig(**FIXED, velocity_windows=None, collision_output=output)
        kde = KDEPredictor("box", config, checker=box_checker, links=LinkSpheres(SPHERES))
        predicted = kde.fit(lifts[:4]).rollout(test.tracked_object_pose[:2], test.finger_pose)
        final[output] = abs(predicted[-1, 6] - test.object_pose[-1, 6])
        if output == "carried":
            assert np.abs(predicted[:30, 6] - test.object_pose[:30, 6]).max() < 0.005
    assert final["carried"] < 0.1 * lifted  # measured 0.51 mm of 94.5 mm (object: 47.9 mm)
    assert final["carried"] < 0.25 * final["object"]


def test_residual_scale_zero_carries_a_touched_object_rigidly_with_the_links(box_checker, lifts):
    """``residual_scale=0``: while a link touches, the next pose is the current one moved by the
    best rigid motion of the link sphere centres (Kabsch), exactly; free frames still use the
    free model."""
    config = KDEConfig(**FIXED, velocity_windows=None, collision_output="carried",
                       residual_scale=0.0)  # fmt: skip
    spheres = LinkSpheres(SPHERES)
    kde = KDEPredictor("box", config, checker=box_checker, links=spheres).fit(lifts[:4])
    test = lifts[4]
    kde.reset(test.tracked_object_pose[:2], test.finger_pose[:2])
    cur, models = test.tracked_object_pose[1], []
    for t in range(2, len(test.finger_pose)):
        nxt = kde.predict(test.finger_pose[t])
        models.append(kde.last_model)
        if kde.last_model == "collision":
            motion = geometry.fit_rigid_motion(
                spheres.centres(test.finger_pose[t - 1])[None],
                spheres.centres(test.finger_pose[t])[None],
            )
            np.testing.assert_allclose(nxt, geometry.compose(motion, cur[None])[0], atol=1e-9)
        cur = nxt
    assert "collision" in models and "free" in models
    lifted = test.object_pose[-1, 6] - test.object_pose[0, 6]
    assert abs(cur[6] - test.object_pose[-1, 6]) < 0.1 * lifted


def test_residual_scale_is_chosen_on_held_out_lifts_and_saved(box_checker, lifts, tmp_path):
    config = KDEConfig(**FIXED, velocity_windows=None, collision_output="carried",
                       residual_scales=(0.0, 1.0), selection_pushes=1, selection_folds=2,
                       selection_horizon=60)  # fmt: skip
    kde = KDEPredictor("box", config, checker=box_checker, links=LinkSpheres(SPHERES))
    kde.fit(lifts)
    rollout = kde.selection["residual_rollout_l1"]
    assert set(rollout) == {"0", "1"} and all(np.isfinite(v) for v in rollout.values())
    assert kde.residual_scale == float(min(rollout, key=rollout.get))
    loaded = KDEPredictor.load(kde.save(tmp_path / "kde.npz"), checker=box_checker)
    assert loaded.residual_scale == kde.residual_scale
    test = lifts[0]
    np.testing.assert_allclose(
        loaded.rollout(test.tracked_object_pose[:2], test.finger_pose),
        kde.rollout(test.tracked_object_pose[:2], test.finger_pose),
    )


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"residual_scale": 0.5}, "collision_output"),
        ({"residual_scales": (0.0, 1.0)}, "collision_output"),
        ({"collision_output": "carried", "residual_scale": -0.1}, "residual_scale"),
        ({"collision_output": "carried", "residual_scales": ()}, "residual_scales"),
        ({"collision_output": "carried", "residual_scales": (0.0, np.nan)}, "residual_scale"),
        (
            {
                "collision_output": "carried",
                "frame": "object",
                "change": "quaternion",
                "residual_scales": (0.0, 1.0),
            },
            "rotation-vector",
        ),  # fmt: skip
    ],
)
def test_bad_residual_scales_raise(changes, match):
    with pytest.raises(InvalidArgumentError, match=match):
        KDEConfig(**changes)


def _one_by_one(kde: KDEPredictor, segments) -> list[float]:
    """Eq. (10) errors of the segments rolled out by reset and predict, one at a time."""
    errors = []
    for history, finger, reference in segments:
        kde.reset(history, finger[:2])
        predicted = reference.copy()
        for t in range(2, len(reference)):
            predicted[t] = kde.predict(finger[t])
        errors.append(float(pose_l1_error(reference, predicted)))
    return errors


@pytest.mark.parametrize(
    "features",
    [{}, {"frame": "object"}, {"frame": "object", "change": "quaternion", "velocity_window": 1}],
)
def test_held_out_segments_rolled_out_at_once_equal_one_by_one(box_checker, lifts, pushes,
                                                               features):  # fmt: skip
    """The selections roll their held-out segments out all at once: the errors are those of
    reset and predict one segment at a time (bit for bit in the default heading frame; to
    rounding where scipy composes the body-frame changes of many rows), for three links with
    the carried output at three residual scales (0 skips the density maximum; the quaternion
    output has no residual scale) and for one push finger."""
    carried = {"collision_output": "carried"} if features.get("change") != "quaternion" else {}
    lift = KDEPredictor(
        "box", KDEConfig(**FIXED, velocity_windows=None, selection_horizon=40, **carried,
                         **features),
        checker=box_checker, links=LinkSpheres(SPHERES),
    ).fit(lifts[:4])  # fmt: skip
    push = KDEPredictor("polyflap", KDEConfig(**FIXED, selection_horizon=50, **features))
    push.fit(pushes[:5])
    lift_scales = (0.0, 0.5, 1.0) if carried else (1.0,)
    for kde, tracks, scales in ((lift, lifts, lift_scales), (push, pushes, (1.0,))):
        segments = [seg for _, held in kde.validation_folds(tracks) for seg in held]
        segments.append(segments[0][:1] + tuple(a[:17] for a in segments[0][1:]))  # shorter
        assert len({len(s[2]) for s in segments}) == 2 and len(segments) >= 3
        batched = kde.segment_errors(segments, scales)
        assert set(batched) == set(scales)
        for a in scales:
            kde.residual_scale = a
            one_by_one = _one_by_one(kde, segments)
            if not features:  # the default heading frame: the same operations row by row
                assert batched[a] == one_by_one
            np.testing.assert_allclose(batched[a], one_by_one, rtol=1e-9, atol=1e-9)
        assert len(set(batched[scales[0]])) > 1  # the segments differ
    assert batched[1.0] == push.segment_error(segments)


def test_bandwidth_selection_sweeps_a_block_per_link(box_checker):
    """The held-out-rollout selection of the push KDE, generalised: each link's finger and
    finger-motion block is a coordinate of the sweep. Measured: it picks the global scale 0.35
    (of 0.35, 0.7) and the held-out lift ends 0.2 mm from the true height."""
    lifts = synthetic_lifts(box_checker, n=7)
    config = KDEConfig(labels="tracked", bandwidth_grid=(0.35, 0.7), velocity_windows=(1, 4),
                       selection_pushes=1, selection_horizon=60)  # fmt: skip
    predictor = KDEPredictor("box", config, checker=box_checker, links=LinkSpheres(SPHERES))
    predictor.fit(lifts[:6])
    tried = predictor.selection["tried"]
    assert set(predictor.scales) <= {"global", *predictor.features.blocks}
    for block in ("finger_2", "finger_motion_1"):
        assert any(f"{block}=2," in key or f"{block}=0.5," in key for key in tried), block
    test = lifts[6]
    predicted = predictor.rollout(test.tracked_object_pose[:2], test.finger_pose)
    lifted = test.object_pose[-1, 6] - test.object_pose[0, 6]
    assert abs(predicted[-1, 6] - test.object_pose[-1, 6]) < 0.25 * lifted


def test_kde_switches_to_the_collision_model_when_any_link_sphere_touches(lift_kde, lifts):
    test = lifts[4]
    spheres = LinkSpheres(SPHERES)
    checker = lift_kde.checker
    lift_kde.reset(test.tracked_object_pose[:2], test.finger_pose[:2])
    used = []
    for t in range(2, len(test)):
        current, links = lift_kde._history[-1], lift_kde._links
        lift_kde.predict(test.finger_pose[t])
        both = np.concatenate([spheres.centres(links), spheres.centres(test.finger_pose[t])])
        touching = checker.check(current, both, np.tile(spheres.radii, 2)).finger_contact.any()
        assert lift_kde.last_model == ("collision" if touching else "free")
        used.append(lift_kde.last_model)
    assert used[0] == "free" and "collision" in used

    # only link 2's proximal sphere (2.5 cm from its origin) touches: still the collision model
    obj = test.object_pose[0]
    far = grasp(obj, gap=0.05)
    touch = far.copy()
    touch[2] = along_the_face(obj)
    centres = spheres.centres(touch)
    assert checker.check(obj, centres[:4], spheres.radii[:4]).finger_contact.sum() == 0
    assert checker.check(obj, centres[5:], spheres.radii[5:]).finger_contact.all()
    for links, model in ((far, "free"), (touch, "collision")):
        lift_kde.reset(np.stack([obj, obj]), np.stack([links, links]))
        lift_kde.predict(links)
        assert lift_kde.last_model == model


def test_k_mismatch_and_one_finger_input_to_a_three_link_model_raise(lift_kde, lifts, pushes):
    test = lifts[4]
    with pytest.raises(InvalidArgumentError, match=r"\(T, 3, 7\) \(the model was fitted with K"):
        lift_kde.rollout(test.tracked_object_pose[:2], test.finger_pose[:, 0])
    with pytest.raises(InvalidArgumentError, match=r"finger_start must be \(2, 3, 7\)"):
        lift_kde.reset(test.tracked_object_pose[:2], test.finger_pose[:2, :2])
    lift_kde.reset(test.tracked_object_pose[:2], test.finger_pose[:2])
    with pytest.raises(InvalidArgumentError, match=r"finger_next must be \(3, 7\)"):
        lift_kde.predict(test.finger_pose[2, 0])
    with pytest.raises(InvalidArgumentError, match="different numbers of contact links"):
        KDEPredictor("polyflap").fit([pushes[0], test])
    with pytest.raises(InvalidArgumentError, match="links"):
        KDEPredictor("box", checker=lift_kde.checker, links=LinkSpheres(SPHERES[:2])).fit(lifts[:2])


def test_without_link_spheres_each_link_is_one_sphere_of_the_checker(box_checker, lifts):
    """links=None: one sphere per link origin, radius from the checker (one, or one per link)."""
    per_link = CollisionChecker(box_checker.surface, [R_TIP] * 3, TABLE_HEIGHT)
    for checker in (box_checker, per_link):
        predictor = KDEPredictor("box", KDEConfig(**FIXED), checker=checker).fit(lifts[:2])
        assert predictor.n_links == 3 and len(predictor.collision) > 0
    with pytest.raises(InvalidArgumentError, match="one radius per link"):
        KDEPredictor("box", KDEConfig(**FIXED), checker=per_link).fit(
            [Trajectory(t.finger_pose[:, :2], t.object_pose, t.tracked_object_pose, t.contact,
                        "box") for t in lifts[:2]]
        )  # fmt: skip


def test_three_link_checkpoint_round_trip(lift_kde, lifts, tmp_path):
    path = lift_kde.save(tmp_path / "lift.npz")
    loaded = KDEPredictor.load(path, checker=lift_kde.checker)
    assert loaded.n_links == 3
    np.testing.assert_array_equal(loaded.links.spheres, SPHERES)
    test = lifts[4]
    np.testing.assert_array_equal(
        loaded.rollout(test.tracked_object_pose[:2], test.finger_pose[:40]),
        lift_kde.rollout(test.tracked_object_pose[:2], test.finger_pose[:40]),
    )


# ------------------------------------------------------------------------------ optimiser


HELD = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, TABLE_HEIGHT + 0.15])  # 15 cm above the table


@pytest.mark.parametrize("link", [0, 1, 2])
def test_the_optimiser_removes_a_penetration_by_any_of_the_links(box_checker, link):
    """The held box, tracked 1.5 mm into link ``link`` (its fingertip, or for link 2 its
    proximal sphere): the corrected pose is free of every link sphere."""
    spheres = LinkSpheres(SPHERES)
    links = grasp(HELD)
    if link == 2:
        links[2] = along_the_face(HELD)
    direction = {0: [0.0, 1.0, 0.0], 1: [0.0, -1.0, 0.0], 2: [0.0, -1.0, 0.0]}[link]
    pose = HELD.copy()
    pose[4:] += 0.0015 * np.array(direction)
    before = box_checker.check_links(pose, links, spheres)
    pen_links = spheres.per_link(before.finger_clearance < 0)
    assert pen_links[link] and before.max_finger_depth > 0.001
    optimizer = KinematicOptimizer(box_checker, KinematicConfig(height_term=False), rng=0,
                                   links=spheres)  # fmt: skip
    result = optimizer.correct_links(pose, links)
    after = box_checker.check_links(result.pose, links, spheres)
    assert result.optimized and result.depth_after < 1e-5 and after.max_finger_depth < 1e-5
    assert abs(result.pose[6] - pose[6]) < 1e-4  # a horizontal problem, a horizontal answer


def test_the_optimiser_without_the_height_term_does_not_pull_a_held_object_down(box_checker):
    """The paper (sec. IV) drops eq. (9)'s height term for multi-finger contact: with it the
    optimiser prefers motion along gravity, and the robot loses the object.

    The box is held 15 cm above the table by three links; the thumb presses on its upper +y edge
    from 40 deg above the horizontal, and the tracked pose is 1.5 mm too far towards it (0.43 mm
    deep into the thumb). Sliding the box back along -y or lowering it both free the edge.
    Without the height term the optimiser slides it back (measured: y -0.57 mm, z unchanged);
    with it, lowering costs only (c_position - c_height) / c_position = 0.7 of a sideways move,
    and it lowers the box (measured: z -0.30 mm, y -0.31 mm). Repeated at every frame the hand
    is tracked or predicted into the object, that is a steady pull out of the grasp.
    """
    spheres = LinkSpheres(SPHERES)
    normal = np.array([0.0, np.cos(np.deg2rad(40)), np.sin(np.deg2rad(40))])
    edge = HELD[4:] + [0.0, HALF[1], HALF[2]]
    links = grasp(HELD)
    links[0] = link_pose(edge + R_TIP * normal, normal)
    assert box_checker.check_links(HELD, links, spheres).max_finger_depth == 0.0  # held
    pose = HELD.copy()
    pose[5] += 0.0015
    assert box_checker.check_links(pose, links, spheres).max_finger_depth > 0.0003
    moved = {}
    for height_term in (False, True):
        optimizer = KinematicOptimizer(box_checker, KinematicConfig(height_term=height_term),
                                       rng=0, links=spheres)  # fmt: skip
        result = optimizer.correct_links(pose, links)
        assert result.depth_after < 1e-5  # freed either way
        moved[height_term] = result.pose[4:] - pose[4:]
    # without the height term: z does not drop at all (< 1 um), the box slides back
    assert abs(moved[False][2]) < 1e-6 and moved[False][1] < -0.0004
    # with it: the box is lowered out of the thumb, and slides back less
    assert moved[True][2] < -0.0002 and moved[True][1] > moved[False][1] + 0.0001


def test_an_allowance_keeps_a_squeezed_object_in_the_grasp_and_removes_only_the_excess(
    box_checker,
):
    """A squeezing hand sinks into what it holds: the three links press 1 mm into both faces of
    the held box (``gap = -1 mm``). Without an allowance the optimiser must push the box out of
    the pinch (it cannot leave both faces); with a 1 mm allowance the pose is left as is, and a
    pose tracked 1.5 mm towards the thumb is moved back by the excess only."""
    spheres = LinkSpheres(SPHERES)
    links = grasp(HELD, gap=-0.001)
    assert box_checker.check_links(HELD, links, spheres).max_finger_depth > 0.0009
    config = KinematicConfig(height_term=False, allowance=0.001)
    optimizer = KinematicOptimizer(box_checker, config, rng=0, links=spheres)
    held = optimizer.correct_links(HELD, links)
    assert not held.optimized and held.depth_before < 1e-4
    np.testing.assert_array_equal(held.pose, HELD)
    pushed = KinematicOptimizer(box_checker, KinematicConfig(height_term=False), rng=0,
                                links=spheres).correct_links(HELD, links)  # fmt: skip
    assert pushed.optimized and pushed.depth_before > 0.0009
    pose = HELD.copy()
    pose[5] += 0.0015  # into the thumb on +y: 2.5 mm deep there
    result = optimizer.correct_links(pose, links)
    assert result.optimized and result.depth_after < 1e-5  # nothing beyond the allowance
    depth = box_checker.check_links(result.pose, links, spheres).max_finger_depth
    assert 0.0008 < depth < 0.0011  # the allowance is kept, not pushed to zero
    assert -0.0017 < result.pose[5] - pose[5] < -0.0013  # moved back by the excess, ~1.5 mm


def test_the_k_link_cost_on_sphere_point_pairs_equals_the_full_cost(box_checker):
    """With several spheres the optimiser scores only the (sphere, point) pairs that can meet
    within its box; anywhere in the box that is eq. (9) on every point."""
    spheres = LinkSpheres(SPHERES)
    links = grasp(HELD, gap=-0.002)
    links[2] = along_the_face(HELD)
    optimizer = KinematicOptimizer(box_checker, KinematicConfig(height_term=False), rng=0,
                                   links=spheres)  # fmt: skip
    rng = np.random.default_rng(1)
    corrections = rng.uniform(optimizer.lower, optimizer.upper, (64, 7))
    centres = spheres.centres(links)
    pred = np.array([1.0, 0.0, 0.0, 0.01, 0.0, 0.002, 0.0])
    pairs = optimizer.cost(HELD, centres, corrections, pred, preselect=True)
    full = optimizer.cost(HELD, centres, corrections, pred, preselect=False)
    assert np.any(full > 1.0)  # some corrections penetrate
    np.testing.assert_allclose(pairs, full, rtol=1e-12, atol=1e-9)


# Links as the lift hand's: 20 equal spheres (r = 9 mm) in a chain along 8 cm, i.e. capsules.
CHAIN = np.array([[[0.0, 0.0, z, 0.009] for z in np.linspace(0.0, 0.08, 20)]] * 3)


def _capsule_depths(points_world, links):
    """Depth (m, > 0 inside) of each point in each link's capsule, ``(K, P)``, exactly."""
    start = links[:, 4:]
    rot = Rotation.from_quat(links[:, :4], scalar_first=True).as_matrix()
    axis = rot[:, :, 2] * 0.08  # (K, 3) the chain runs along each link's z axis
    rel = points_world[None] - start[:, None]  # (K, P, 3)
    foot = np.clip(np.einsum("kpi,ki->kp", rel, axis) / 0.0064, 0.0, 1.0)
    dist = np.linalg.norm(rel - foot[..., None] * axis[:, None], axis=2)
    return 0.009 - dist


def test_chains_of_spheres_are_scored_as_their_capsules(box_checker):
    """Links whose spheres form a chain are scored as the capsule they approximate: eq. (9)
    with each point's depth in each capsule (distance to the segment), the same with the
    search-box preselection as over every point, and the optimiser frees a penetrating pose."""
    spheres = LinkSpheres(CHAIN)
    links = grasp(HELD, gap=0.009 - R_TIP - 0.002)  # the 9 mm capsules 2 mm into both faces
    optimizer = KinematicOptimizer(box_checker, KinematicConfig(height_term=False), rng=0,
                                   links=spheres)  # fmt: skip
    assert optimizer._capsules is not None  # noqa: SLF001 - the chain was recognised
    rng = np.random.default_rng(2)
    corrections = rng.uniform(optimizer.lower, optimizer.upper, (32, 7))
    corrections[0] = [1.0, 0, 0, 0, 0, 0, 0]
    corrections[:, :4] /= np.linalg.norm(corrections[:, :4], axis=1, keepdims=True)
    centres = spheres.centres(links)
    pairs = optimizer.cost(HELD, centres, corrections, preselect=True)
    full = optimizer.cost(HELD, centres, corrections, preselect=False)
    np.testing.assert_allclose(pairs, full, rtol=1e-12, atol=1e-9)
    cfg = optimizer.config
    points = box_checker.surface.points
    expected = []
    for x in corrections:  # O' = O T: body points p -> R_O (R_T p + t) + o
        rot_t = Rotation.from_quat(x[:4], scalar_first=True).as_matrix()
        world = (points @ rot_t.T + x[4:]) + HELD[4:]  # HELD has the identity rotation
        depth = _capsule_depths(world, links)
        stay = np.log1p(np.abs(x - [1.0, 0, 0, 0, 0, 0, 0])) @ ([cfg.c_quaternion] * 4
                                                               + [cfg.c_position] * 3)  # fmt: skip
        expected.append(cfg.c_penetration * depth[depth > 0].sum() / cfg.depth_scale + stay)
    np.testing.assert_allclose(full, expected, rtol=1e-9)
    assert full[0] > 100.0  # the identity penetrates
    # the links at the faces, the pose tracked 1.5 mm into the thumb: freed of every capsule
    links = grasp(HELD, gap=0.009 - R_TIP)
    pose = HELD.copy()
    pose[5] += 0.0015
    assert _capsule_depths(points + pose[4:], links).max() > 0.0014
    result = optimizer.correct_links(pose, links)
    world = points @ Rotation.from_quat(result.pose[:4], scalar_first=True).as_matrix().T
    assert result.optimized and _capsule_depths(world + result.pose[4:], links).max() < 1e-4
