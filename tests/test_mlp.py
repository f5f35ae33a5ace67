"""Tests of the in-hand MLP: loss maths, encodings, noise injection and unrolled training,
determinism, resume, the batch-1 path, checkpoints and scripts/train_mlp.py."""

from __future__ import annotations

import importlib.util
import itertools
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from kopt_gym import quaternion as Q
from kopt_gym.envs.shadow_hand.kinematics import shadow_palm
from kopt_gym.envs.shadow_hand.pairs import PairDataset, PairMetadata, PairWriter
from kopt_gym.errors import CheckpointError, InvalidArgumentError, NotFittedError
from kopt_gym.metrics import position_error_mm, rotation_error_deg, symmetric_rotation_error_deg
from predictors.hand_encoding import INPUTS, UPDATES, Encoding
from predictors.mlp import (
    MLPPredictor,
    apply_update,
    huber_beta,
    rotation_residuals,
    smooth_l1,
    targets,
)
from predictors.pose_estimator import HandReading

ROOT = Path(__file__).resolve().parents[1]
# Small-batch training is fastest on one thread, and several threads fight over a busy CI box.
torch.set_num_threads(1)
PALM = dict(inputs="palm", update="rotvec", loss="geodesic", sigma="auto")
SMALL = dict(hidden=(128, 128), device="cpu")  # the report's 500-500 is 15x the compute


def synthetic_pairs(n_episodes: int = 20, steps: int = 50, seed: int = 0) -> dict:
    """Random joint walks with an object resting in the palm: its palm-frame pose moves as a
    smooth nonlinear function of the joint change and the previous joints (fingers pushing
    it), and the wrist carries it through the world. Velocities and targets are consistent."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(24, 6)) * 0.5
    b = rng.normal(size=(24, 6)) * 0.3
    kin = shadow_palm()
    fields = ("joints_prev", "joints", "object_prev", "object", "episode", "step",
              "velocities_prev", "velocities", "targets")  # fmt: skip
    rows = {k: [] for k in fields}
    rest = np.array([0.03, 0.0, 0.05])  # m, in the palm frame: where the object sits
    for e in range(n_episodes):
        j = rng.uniform(-0.3, 0.3, 24)
        v = np.zeros(24)
        q = rng.normal(size=4)
        local = np.r_[q / np.linalg.norm(q), rest + rng.normal(size=3) * 0.0005]
        for t in range(steps):
            jn = np.clip(j + rng.normal(size=24) * 0.03, -0.6, 0.6)
            vn = (jn - j) / 0.04
            h = np.tanh((jn - j) @ a * 10 + j @ b)  # (6,)
            turn = Rotation.from_rotvec(0.03 * h[:3]).as_quat(scalar_first=True)
            # it rolls and shifts a little, and the palm holds it near its resting place
            shift = 0.001 * h[3:] - 0.2 * (local[4:] - rest)
            nxt = np.r_[Q.multiply(turn, local[:4]), local[4:] + shift]
            world_prev = Q.compose(kin.pose(j), local)
            world = Q.compose(kin.pose(jn), nxt)
            target = np.delete(jn, [5, 9, 13, 18]) + 0.01 * h[0]
            values = (j, jn, world_prev, world, e, t, v, vn, target)
            for k, val in zip(fields, values, strict=True):
                rows[k].append(val)
            j, v, local = jn, vn, nxt
    return {k: np.asarray(val) for k, val in rows.items()}


@pytest.fixture(scope="module")
def pairs(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("pairs") / "pairs.h5"
    data = synthetic_pairs(n_episodes=40)
    with PairWriter(path, PairMetadata("synthetic", seed=0), chunk_rows=256) as w:
        for e in np.unique(data["episode"]):
            sel = data["episode"] == e
            w.append(**{k: v[sel] for k, v in data.items()})
            w.end_episode()
    return path


@pytest.fixture(scope="module")
def split(pairs):
    with PairDataset.open(pairs) as ds:
        return ds.split_by_episode(0.2, seed=0)


@pytest.fixture(scope="module")
def trained(pairs, split):
    train, val = split
    with PairDataset.open(pairs) as ds:
        model = MLPPredictor(**SMALL, seed=0)
        model.fit(ds, train, val_rows=val, iterations=600, eval_every=20)
    return model


@pytest.fixture(scope="module")
def trained_palm(pairs, split):
    train, val = split
    with PairDataset.open(pairs) as ds:
        model = MLPPredictor(**PALM, **SMALL, extras=("velocities", "targets"), seed=0,
                             noise=(0.003, 0.05), unroll=3, batch_size=32)  # fmt: skip
        model.fit(ds, train, val_rows=val, iterations=400, eval_every=100)
    return model


def readings(d: dict, rows=slice(None)) -> tuple[HandReading, HandReading]:
    return HandReading.from_pairs(d, "prev").take(rows), HandReading.from_pairs(d, "next").take(
        rows)  # fmt: skip


# -- smooth L1 ---------------------------------------------------------------------------------


def test_smooth_l1_hand_values():
    # sigma = 0.3: threshold 1 / 0.09 = 11.11; 0.5 * 0.09 * 1 = 0.045; 20 - 0.5 / 0.09 = 14.444
    x = torch.tensor([1.0, -20.0], dtype=torch.float64)
    assert smooth_l1(x, 0.3).item() == pytest.approx((0.045 + (20 - 0.5 / 0.09)) / 2, rel=1e-12)
    # sigma = 1 is eq. (2): 0.5 x^2 inside |x| < 1, |x| - 0.5 outside
    x = torch.tensor([0.5, 2.0, -3.0, 0.0], dtype=torch.float64)
    assert smooth_l1(x, 1.0).item() == pytest.approx((0.125 + 1.5 + 2.5 + 0.0) / 4, rel=1e-12)
    # a threshold per column
    x = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    beta = torch.tensor([1.0, 0.25], dtype=torch.float64)
    assert smooth_l1(x, beta=beta).item() == pytest.approx((0.125 + 0.375) / 2, rel=1e-12)


@pytest.mark.parametrize("sigma", [0.3, 1.0, 3.0])
def test_smooth_l1_is_continuous_and_c1_at_threshold(sigma):
    t = 1.0 / sigma**2
    eps = 1e-7 * t
    x = torch.tensor([t - eps, t + eps, -t - eps, -t + eps], dtype=torch.float64)
    x.requires_grad_(True)
    values = torch.stack([smooth_l1(v, sigma) for v in x])
    np.testing.assert_allclose(values.detach().numpy(), 0.5 / sigma**2, rtol=1e-6)
    grads = torch.autograd.grad(values.sum(), x)[0].numpy()
    np.testing.assert_allclose(grads, [1, 1, -1, -1], rtol=1e-6)


def test_smooth_l1_rejects_bad_sigma():
    with pytest.raises(InvalidArgumentError):
        smooth_l1(torch.zeros(3), 0.0)
    with pytest.raises(InvalidArgumentError, match="sigma"):
        MLPPredictor(sigma="huber")


def test_huber_threshold_is_1345_sigma_of_normal_residuals():
    r = torch.as_tensor(np.random.default_rng(0).normal(0, [1.0, 0.01], (200_000, 2)))
    np.testing.assert_allclose(huber_beta(r).numpy(), [1.345, 0.01345], rtol=0.02)


# -- encodings ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("inputs", "update"), list(itertools.product(INPUTS, UPDATES)))
def test_update_inverts_target_in_every_encoding(inputs, update):
    d = synthetic_pairs(n_episodes=2, steps=10)
    enc = Encoding(inputs, update)
    kin = shadow_palm()
    palm_prev, palm = kin.poses(d["joints_prev"]), kin.poses(d["joints"])
    prev = d["object_prev"].copy()
    prev[::3, :4] *= -1  # q and -q are the same rotation
    s_prev, s_next = enc.state(prev, palm_prev), enc.state(d["object"], palm)
    nxt = enc.world(enc.apply(s_prev, enc.targets(s_prev, s_next)), palm)
    np.testing.assert_allclose(rotation_error_deg(d["object"], nxt), 0, atol=1e-6)
    np.testing.assert_allclose(position_error_mm(d["object"], nxt), 0, atol=1e-9)
    assert enc.features(d, s_prev).shape == (20, enc.feature_dim)
    assert enc.targets(s_prev, s_next).shape == (20, enc.target_dim)


def test_world_helpers_are_the_report_encoding():
    d = synthetic_pairs(n_episodes=1, steps=10)
    for update in ("add", "se3"):
        delta = targets(d["object_prev"], d["object"], update)
        nxt = apply_update(d["object_prev"], delta, update)
        np.testing.assert_allclose(position_error_mm(d["object"], nxt), 0, atol=1e-9)
    with pytest.raises(InvalidArgumentError, match="update"):
        targets(d["object_prev"], d["object"], "rotvec")


def test_the_palm_input_does_not_jump_where_the_world_input_does():
    """A yaw sweep through 180 deg: qw changes sign, the world input jumps, the 6-D one not."""
    yaw = np.linspace(np.pi - 0.05, np.pi + 0.05, 11)
    quat = Rotation.from_euler("z", yaw[:, None]).as_quat(scalar_first=True)
    poses = np.concatenate([quat, np.zeros((11, 3))], axis=1)
    world = Encoding("world", "add").pose_input(poses)
    palm = Encoding("palm", "rotvec").pose_input(poses)
    assert np.abs(np.diff(world, axis=0)).max() > 1.0
    assert np.abs(np.diff(palm, axis=0)).max() < 0.02
    with pytest.raises(InvalidArgumentError, match="extras"):
        Encoding(extras=("forces",))


# -- learning ----------------------------------------------------------------------------------


def _one_step_errors(model, d) -> tuple[float, float]:
    prev, cur = readings(d)
    pred = model.predict_batch(prev, cur, d["object_prev"])
    return position_error_mm(d["object"], pred).mean(), rotation_error_deg(d["object"], pred).mean()


def test_training_lowers_val_loss_and_beats_zero_change(pairs, split, trained, trained_palm):
    hist = trained.history
    assert [h["iteration"] for h in hist] == list(range(20, 620, 20))
    assert hist[-1]["val_loss"] < 0.7 * hist[0]["val_loss"]
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    _, val = split
    with PairDataset.open(pairs) as ds:
        d = ds.read(val)
    pos0 = position_error_mm(d["object"], d["object_prev"]).mean()  # constant-pose baseline
    rot0 = rotation_error_deg(d["object"], d["object_prev"]).mean()
    for model in (trained, trained_palm):
        pos, rot = _one_step_errors(model, d)
        assert pos < 0.5 * pos0 and rot < 0.9 * rot0, model.config
    assert [h["iteration"] for h in trained_palm.history] == [100, 200, 300, 400]
    # the Huber thresholds adapted to the residuals (one per loss column: 3 position, 1 angle)
    sigma = trained_palm.sigma_effective
    assert sigma.shape == (4,) and np.isfinite(sigma).all() and (sigma != 0.3).all()


def test_noise_injection_teaches_the_model_to_pull_a_drifted_estimate_back(pairs, split):
    train, val = split
    with PairDataset.open(pairs) as ds:
        d = ds.read(val)
        models = {
            noise: MLPPredictor(**PALM, **SMALL, noise=(noise, 0.0), seed=0).fit(
                ds, train, iterations=500)
            for noise in (0.0, 0.006)
        }  # fmt: skip
    drift = np.random.default_rng(1).normal(0, 0.003, (len(d["object"]), 3))  # 3 mm per axis
    drifted = d["object_prev"].copy()
    drifted[:, 4:] += drift
    prev, cur = readings(d)
    err = {n: position_error_mm(d["object"], m.predict_batch(prev, cur, drifted)).mean()
           for n, m in models.items()}  # fmt: skip
    start = position_error_mm(d["object_prev"], drifted).mean()
    assert err[0.006] < 0.8 * start  # the drift shrinks in one step
    assert err[0.006] < 0.8 * err[0.0]  # the one-step model keeps it


def test_unrolled_loss_feeds_the_estimate_back_through_time(trained_palm, pairs, split):
    train, _ = split
    model = trained_palm
    with PairDataset.open(pairs) as ds:
        batch = next(ds.sequences(train, 3, 8, np.random.default_rng(0)))
    source_rows = {k: v for k, v in batch.items()}
    enc, kin = model.encoding, model.kinematics
    for side, j in (("state_prev", "joints_prev"), ("state", "joints")):
        source_rows[side] = enc.state(batch["object" + side[5:]], kin.poses(batch[j]))
    model._net.train()
    loss = model._sequence_loss(source_rows, None, update_beta=False)
    # by hand: step 2 and 3 start from the model's own estimate, not the truth
    t = model._tensors(source_rows)
    nm = model._norm
    est, losses = t["state_prev"][:, 0], []
    for s in range(3):
        step = {k: v[:, s] for k, v in t.items()}
        out = model._net((enc.features(step, est) - nm["x_mean"]) / nm["x_std"])
        shift = (t["state"][:, s, 4:] - est[:, 4:] - nm["y_mean"][:3]) / nm["y_std"][:3]
        est = enc.apply(est, out * nm["y_std"] + nm["y_mean"])
        angle = Q.angle_between(est[:, :4], t["state"][:, s, :4]) / nm["rot_scale"]
        losses.append(torch.cat([out[:, :3] - shift, angle[:, None]], dim=1))
    assert loss.item() == pytest.approx(model._weighted(torch.cat(losses), model._beta).item())
    # the first step's output gets gradient from the later steps' losses
    first = model._net((enc.features({k: v[:, 0] for k, v in t.items()}, t["state_prev"][:, 0])
                        - nm["x_mean"]) / nm["x_std"])  # fmt: skip
    assert first.requires_grad
    model._net.eval()


def test_symmetry_aware_loss_spares_the_spin_and_keeps_the_tilt():
    """With a symmetry axis, a spin about it costs only ``spin_weight`` of what a tilt of the
    same angle costs; without one, both cost the same."""
    axis = np.array([0.0, 0.0, 1.0])
    truth = torch.as_tensor(Rotation.random(64, random_state=3).as_quat(scalar_first=True))
    angle = 0.3  # rad
    spin = Q.multiply(truth, torch.as_tensor(Rotation.from_rotvec(angle * axis).as_quat(
        scalar_first=True)))  # fmt: skip
    tilt = Q.multiply(truth, torch.as_tensor(Rotation.from_rotvec([angle, 0, 0]).as_quat(
        scalar_first=True)))  # fmt: skip
    np.testing.assert_allclose(rotation_residuals(spin, truth, axis), [[0, angle]] * 64,
                               atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(rotation_residuals(tilt, truth, axis), [[angle, angle]] * 64,
                               atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(rotation_residuals(spin, truth), rotation_residuals(tilt, truth))
    model = MLPPredictor(**PALM, **SMALL, symmetry_axis=(0, 0, 2), spin_weight=0.1)
    assert model.config["symmetry_axis"] == [0.0, 0.0, 1.0]  # unit
    pos = torch.zeros(64, 3)
    losses = [model._weighted(torch.cat([pos, rotation_residuals(q, truth, axis)], 1),
                              torch.full((5,), 0.01)).item() for q in (spin, tilt)]  # fmt: skip
    assert losses[0] == pytest.approx(0.1 * 0.5 * (angle - 0.005))  # the L1 branch
    assert losses[1] == pytest.approx(1.1 * 0.5 * (angle - 0.005))
    with pytest.raises(InvalidArgumentError, match="symmetry_axis"):
        MLPPredictor(symmetry_axis=(0, 0, 1))  # the report's smooth-L1 has no angle to score
    with pytest.raises(InvalidArgumentError, match="symmetry_axis"):
        MLPPredictor(**PALM, symmetry_axis=(0, 0, 0))
    with pytest.raises(InvalidArgumentError, match="spin_weight"):
        MLPPredictor(**PALM, symmetry_axis=(0, 0, 1), spin_weight=-1)


def test_training_with_a_symmetry_axis_learns_and_round_trips(pairs, split, tmp_path):
    train, val = split
    with PairDataset.open(pairs) as ds:
        model = MLPPredictor(**PALM, **SMALL, seed=0, unroll=3, batch_size=32,
                             symmetry_axis=(0, 0, 1))  # fmt: skip
        model.fit(ds, train, val_rows=val, iterations=400, eval_every=100)
        d = ds.read(val)
    pred = model.predict_batch(*readings(d), d["object_prev"])
    axis = (0.0, 0.0, 1.0)
    tilt, tilt0 = (symmetric_rotation_error_deg(d["object"], p, axis).mean()
                   for p in (pred, d["object_prev"]))  # fmt: skip
    pos, pos0 = (position_error_mm(d["object"], p).mean() for p in (pred, d["object_prev"]))
    assert pos < 0.5 * pos0 and tilt < 0.9 * tilt0  # beats the constant pose
    loaded = MLPPredictor.load(model.save(tmp_path / "axis.pt"))
    assert loaded.config == model.config and loaded.config["symmetry_axis"] == [0.0, 0.0, 1.0]
    objects, hands = _episode(seed=4, steps=30)
    np.testing.assert_array_equal(model.track(objects[0], hands), loaded.track(objects[0], hands))


def _same_weights(a: MLPPredictor, b: MLPPredictor) -> bool:
    pa, pb = a._net.state_dict(), b._net.state_dict()
    return pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)


def test_same_seed_same_weights_and_streaming_equals_in_memory(pairs, split):
    train, _ = split
    cfg = dict(**PALM, **SMALL, noise=(0.002, 0.03), unroll=2, batch_size=16, seed=1)
    with PairDataset.open(pairs) as ds:
        a = MLPPredictor(**cfg).fit(ds, train, iterations=40)
        b = MLPPredictor(**cfg, in_memory_rows=0).fit(ds, train, iterations=40)
        arrays = ds.read()
    assert _same_weights(a, b)  # streamed from disk: the same batches as in memory
    c1 = MLPPredictor(**SMALL, seed=1).fit(arrays, train, iterations=60)
    c2 = MLPPredictor(**SMALL, seed=1).fit(arrays, train, iterations=60)
    assert _same_weights(c1, c2)
    assert not _same_weights(c1, MLPPredictor(**SMALL, seed=2).fit(arrays, train, iterations=60))


def test_resume_in_api_equals_uninterrupted(pairs, split, tmp_path):
    train, val = split
    # one-step warm-up until iteration 30, then unrolled: the resume at 40 is in phase two
    cfg = dict(**PALM, **SMALL, noise=(0.002, 0.03), unroll=2, unroll_from=30, batch_size=16)
    with PairDataset.open(pairs) as ds:
        full = MLPPredictor(**cfg).fit(ds, train, val_rows=val, iterations=90, eval_every=30)
        half = MLPPredictor(**cfg).fit(ds, train, val_rows=val, iterations=40, eval_every=30)
        half.save(tmp_path / "half.pt")
        resumed = MLPPredictor.load(tmp_path / "half.pt")
        resumed.fit(ds, train, val_rows=val, iterations=90, eval_every=30, resume=True)
        with pytest.raises(InvalidArgumentError, match="training rows"):
            MLPPredictor.load(tmp_path / "half.pt").fit(ds, val, iterations=50, resume=True)
    assert _same_weights(full, resumed)
    assert resumed.iteration == 90
    with pytest.raises(InvalidArgumentError, match="unroll"):
        MLPPredictor(unroll=0)


# -- prediction --------------------------------------------------------------------------------


def _episode(seed: int = 9, steps: int = 20) -> tuple[np.ndarray, HandReading]:
    d = synthetic_pairs(n_episodes=1, steps=steps, seed=seed)
    hands = HandReading(np.vstack([d["joints_prev"][:1], d["joints"]]),
                        np.vstack([d["velocities_prev"][:1], d["velocities"]]),
                        np.vstack([d["targets"][:1], d["targets"]]))  # fmt: skip
    return np.vstack([d["object_prev"][:1], d["object"]]), hands


@pytest.mark.parametrize("which", ["trained", "trained_palm", "se3"])
def test_one_hand_path_equals_the_batched_path(which, request, pairs, split):
    if which == "se3":
        with PairDataset.open(pairs) as ds:
            model = MLPPredictor(update="se3", **SMALL).fit(ds, split[0], iterations=50)
    else:
        model = request.getfixturevalue(which)
    objects, hands = _episode()
    single = model.track(objects[0], hands)  # (21, 7): MuJoCo pose functions
    batched = model.track(np.stack([objects[0]] * 3), hands.map(lambda a: np.stack([a] * 3)))
    assert single.shape == (21, 7) and batched.shape == (3, 21, 7)
    np.testing.assert_array_equal(single[0], objects[0])
    np.testing.assert_allclose(batched[1], single, atol=1e-9)
    # step by step equals track, and the first step equals one teacher-forced step
    model.reset(objects[0], hands.take(0))
    np.testing.assert_allclose(model.predict(hands.take(1)), single[1], atol=1e-12)
    one = model.predict_batch(hands.take(slice(0, 1)), hands.take(slice(1, 2)), objects[:1])
    np.testing.assert_allclose(one[0], single[1], atol=1e-9)


def test_touch_as_an_input_on_both_paths_and_a_clear_error_without_it():
    """extras with "touch" (contact flags of the 97 zones): the one-hand path builds the same
    features as the batched one; data without touch says how to get it."""
    d = synthetic_pairs(n_episodes=6, steps=30, seed=4)
    rng = np.random.default_rng(5)
    d["touch"] = rng.exponential(1.0, (len(d["joints"]), 97)) * (
        rng.random((len(d["joints"]), 97)) < 0.2
    )
    extras = ("velocities", "targets", "touch")
    model = MLPPredictor(inputs="palm", update="rotvec", extras=extras, **SMALL).fit(
        d, iterations=40
    )
    assert model.requires == extras and model.encoding.feature_dim == 57 + 48 + 20 + 97
    objects, hands = _episode(steps=12)
    hands = hands._replace(touch=rng.exponential(1.0, (13, 97)) * (rng.random((13, 97)) < 0.2))
    single = model.track(objects[0], hands)
    batched = model.track(np.stack([objects[0]] * 2), hands.map(lambda a: np.stack([a] * 2)))
    np.testing.assert_allclose(batched[1], single, atol=1e-9)
    # the flags, not the force: a harder press in the same zones gives the same track
    pressed = model.track(objects[0], hands._replace(touch=hands.touch * 3.0))
    np.testing.assert_array_equal(pressed, single)
    with pytest.raises(InvalidArgumentError, match="touch_sensors=True"):
        model.track(objects[0], hands._replace(touch=None))
    with pytest.raises(InvalidArgumentError, match="--touch"):
        MLPPredictor(extras=extras, **SMALL).fit({k: v for k, v in d.items() if k != "touch"})


def test_wrong_inputs_and_not_fitted(trained, trained_palm):
    z24, z7 = np.zeros((3, 24)), np.tile([1.0, 0, 0, 0, 0, 0, 0], (3, 1))
    with pytest.raises(InvalidArgumentError, match=r"joints has shape \(3, 23\)"):
        trained.predict_batch(z24, np.zeros((3, 23)), z7)
    with pytest.raises(InvalidArgumentError, match=r"\(B, 7\)"):
        trained.predict_batch(z24, z24, np.zeros((3, 6)))
    trained.reset(z7[0], z24[0])
    with pytest.raises(InvalidArgumentError, match=r"\(24,\)"):
        trained.predict(np.zeros(20))
    with pytest.raises(InvalidArgumentError, match="velocities"):
        trained_palm.reset(z7[0], z24[0])  # reads joint velocities and targets: none given
    fresh = MLPPredictor(device="cpu")
    assert not fresh.is_fitted
    with pytest.raises(NotFittedError):
        fresh.predict_batch(z24, z24, z7)
    with pytest.raises(NotFittedError):
        fresh.save("never.pt")
    with pytest.raises(InvalidArgumentError, match="update"):
        MLPPredictor(update="mul")


# -- checkpoints -------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["trained", "trained_palm"])
def test_save_load_round_trip(which, request, tmp_path):
    model = request.getfixturevalue(which)
    path = model.save(tmp_path / "m.pt")
    loaded = MLPPredictor.load(path)
    assert loaded.config == model.config and loaded.iteration == model.iteration
    assert loaded.history == model.history
    objects, hands = _episode(seed=4, steps=30)
    np.testing.assert_array_equal(model.track(objects[0], hands), loaded.track(objects[0], hands))
    assert not list(tmp_path.glob(".*tmp*"))  # no temp files left behind


def test_bad_checkpoints(trained, tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        MLPPredictor.load(tmp_path / "missing.pt")
    good = trained.save(tmp_path / "m.pt").read_bytes()
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        MLPPredictor.load(trunc)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00garbage" * 50)
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        MLPPredictor.load(junk)
    ckpt = torch.load(tmp_path / "m.pt", weights_only=True)
    for key, value, match in [("kind", "kde", "'kde' model"), ("version", 99, "version 99")]:
        torch.save({**ckpt, key: value}, tmp_path / "bad.pt")
        with pytest.raises(CheckpointError, match=match):
            MLPPredictor.load(tmp_path / "bad.pt")
    torch.save({**ckpt, "state_dict": {}}, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="malformed"):
        MLPPredictor.load(tmp_path / "bad.pt")


# -- scripts/train_mlp.py ----------------------------------------------------------------------


def _train_script():
    spec = importlib.util.spec_from_file_location("train_mlp", ROOT / "scripts" / "train_mlp.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("train_mlp", module)
    spec.loader.exec_module(module)
    return module


def test_train_script_resume_equals_uninterrupted(pairs, tmp_path):
    script = _train_script()
    common = ["--data", str(pairs), "--seed", "0", "--checkpoint-every", "100"]
    common += ["--eval-every", "50", "--device", "cpu", "--no-progress", "--inputs", "palm",
               "--update", "rotvec", "--loss", "geodesic", "--sigma", "auto", "--noise",
               "0.002", "0.03", "--unroll", "2", "--hidden", "128", "128",
               "--symmetry-axis", "0", "0", "1", "--batch-size", "16"]  # fmt: skip
    full = script.main([*common, "--out", str(tmp_path / "full"), "--iterations", "200"])
    out = tmp_path / "split"
    script.main([*common, "--out", str(out), "--iterations", "100"])
    assert MLPPredictor.load(out / "last.pt").iteration == 100
    assert full.config["symmetry_axis"] == [0.0, 0.0, 1.0]
    resumed = script.main([*common, "--out", str(out), "--iterations", "200", "--resume"])
    assert _same_weights(full, resumed)
    strip = [{k: h[k] for k in ("iteration", "train_loss", "val_loss")} for h in full.history]
    assert strip == [{k: h[k] for k in strip[0]} for h in resumed.history]
    for name in ("ckpt_iter100.pt", "ckpt_iter200.pt", "last.pt", "log.csv", "log.json",
                 "loss.png", "config.json"):  # fmt: skip
        assert (out / name).is_file(), name
    lines = (out / "log.csv").read_text().splitlines()
    assert lines[0].startswith("iteration,train_loss,val_loss,val_pos_mm") and len(lines) == 5
    with pytest.raises(InvalidArgumentError, match="other options"):
        script.main([*common[:-2], "--batch-size", "8", "--out", str(out), "--iterations", "300",
                     "--resume"])  # fmt: skip
