"""Tests of the joint-angle MLP tracker: loss maths, learning, determinism, resume, checkpoints."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from kopt_gym import geometry
from kopt_gym.errors import CheckpointError, InvalidArgumentError, NotFittedError
from kopt_gym.hand_pairs import PairDataset, PairMetadata, PairWriter
from kopt_gym.metrics import position_error_mm, rotation_error_deg
from predictors.mlp import MLPPredictor, apply_update, smooth_l1, targets

ROOT = Path(__file__).resolve().parents[1]


def synthetic_pairs(n_episodes: int = 20, steps: int = 50, seed: int = 0) -> dict:
    """Random joint walks; the object's world-frame motion is a smooth nonlinear function of
    the joint change and the previous joints (a stand-in for fingers pushing it)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(24, 6)) * 0.5
    b = rng.normal(size=(24, 6)) * 0.3
    rows = {k: [] for k in ("joints_prev", "joints", "object_prev", "object", "episode", "step")}
    for e in range(n_episodes):
        j = rng.uniform(-0.5, 0.5, 24)
        q = rng.normal(size=4)
        obj = np.r_[q / np.linalg.norm(q), rng.normal(size=3) * 0.05]
        for t in range(steps):
            jn = np.clip(j + rng.normal(size=24) * 0.05, -1, 1)
            h = np.tanh((jn - j) @ a * 10 + j @ b)  # (6,)
            dq = Rotation.from_rotvec(0.05 * h[:3]).as_quat(scalar_first=True)
            nxt = geometry.compose(np.r_[dq, 0.0, 0.0, 0.0], obj)  # world-frame rotation
            nxt[4:] = obj[4:] + 0.01 * h[3:]  # world-frame shift, up to 1 cm
            for k, v in zip(rows, (j, jn, obj, nxt, e, t), strict=True):
                rows[k].append(v)
            j, obj = jn, nxt
    return {k: np.asarray(v) for k, v in rows.items()}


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
        model = MLPPredictor(device="cpu", seed=0)
        model.fit(ds, train, val_rows=val, iterations=600, eval_every=20)
    return model


# -- smooth L1 ---------------------------------------------------------------------------------


def test_smooth_l1_hand_values():
    # sigma = 0.3: threshold 1 / 0.09 = 11.11; 0.5 * 0.09 * 1 = 0.045; 20 - 0.5 / 0.09 = 14.444
    x = torch.tensor([1.0, -20.0], dtype=torch.float64)
    assert smooth_l1(x, 0.3).item() == pytest.approx((0.045 + (20 - 0.5 / 0.09)) / 2, rel=1e-12)
    # sigma = 1 is eq. (2): 0.5 x^2 inside |x| < 1, |x| - 0.5 outside
    x = torch.tensor([0.5, 2.0, -3.0, 0.0], dtype=torch.float64)
    assert smooth_l1(x, 1.0).item() == pytest.approx((0.125 + 1.5 + 2.5 + 0.0) / 4, rel=1e-12)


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


# -- targets and updates -----------------------------------------------------------------------


@pytest.mark.parametrize("update", ["add", "se3"])
def test_update_inverts_target(update):
    data = synthetic_pairs(n_episodes=2, steps=10)
    prev = data["object_prev"].copy()
    prev[::3, :4] *= -1  # q and -q are the same rotation
    delta = targets(prev, data["object"], update)
    nxt = apply_update(prev, delta, update)
    np.testing.assert_allclose(rotation_error_deg(data["object"], nxt), 0, atol=1e-6)
    np.testing.assert_allclose(position_error_mm(data["object"], nxt), 0, atol=1e-9)


# -- learning ----------------------------------------------------------------------------------


def test_training_lowers_val_loss_and_beats_zero_change(pairs, split, trained):
    hist = trained.history
    assert [h["iteration"] for h in hist] == list(range(20, 620, 20))
    assert hist[-1]["val_loss"] < 0.7 * hist[0]["val_loss"]
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    _, val = split
    with PairDataset.open(pairs) as ds:
        d = ds.read(val)
    pred = trained.predict_batch(d["joints_prev"], d["joints"], d["object_prev"])
    pos = position_error_mm(d["object"], pred).mean()
    rot = rotation_error_deg(d["object"], pred).mean()
    pos0 = position_error_mm(d["object"], d["object_prev"]).mean()  # constant-pose baseline
    rot0 = rotation_error_deg(d["object"], d["object_prev"]).mean()
    assert pos < 0.5 * pos0
    assert rot < 0.9 * rot0


def test_se3_mode_learns(pairs, split):
    train, val = split
    with PairDataset.open(pairs) as ds:
        model = MLPPredictor(update="se3", device="cpu").fit(
            ds, train, val_rows=val, iterations=200, eval_every=100
        )
        d = ds.read(val)
    pred = model.predict_batch(d["joints_prev"], d["joints"], d["object_prev"])
    assert np.allclose(np.linalg.norm(pred[:, :4], axis=1), 1.0)
    assert model.history[-1]["train_loss"] < model.history[0]["train_loss"]


def _same_weights(a: MLPPredictor, b: MLPPredictor) -> bool:
    pa, pb = a._net.state_dict(), b._net.state_dict()
    return pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)


def test_same_seed_same_weights_and_streaming_equals_in_memory(pairs, split):
    train, _ = split
    with PairDataset.open(pairs) as ds:
        a = MLPPredictor(device="cpu", seed=1).fit(ds, train, iterations=60)
        b = MLPPredictor(device="cpu", seed=1, in_memory_rows=0).fit(ds, train, iterations=60)
        arrays = ds.read()
    assert _same_weights(a, b)  # streamed from disk: the same batches as in memory
    c1 = MLPPredictor(device="cpu", seed=1).fit(arrays, train, iterations=60)
    c2 = MLPPredictor(device="cpu", seed=1).fit(arrays, train, iterations=60)
    assert _same_weights(c1, c2)
    assert not _same_weights(
        c1, MLPPredictor(device="cpu", seed=2).fit(arrays, train, iterations=60)
    )


def test_resume_in_api_equals_uninterrupted(pairs, split, tmp_path):
    train, val = split
    with PairDataset.open(pairs) as ds:
        full = MLPPredictor(device="cpu").fit(ds, train, val_rows=val, iterations=90, eval_every=30)
        half = MLPPredictor(device="cpu").fit(ds, train, val_rows=val, iterations=40, eval_every=30)
        half.save(tmp_path / "half.pt")
        resumed = MLPPredictor.load(tmp_path / "half.pt", device="cpu")
        resumed.fit(ds, train, val_rows=val, iterations=90, eval_every=30, resume=True)
        with pytest.raises(InvalidArgumentError, match="training rows"):
            MLPPredictor.load(tmp_path / "half.pt").fit(ds, val, iterations=50, resume=True)
    assert _same_weights(full, resumed)
    assert resumed.iteration == 90


# -- prediction --------------------------------------------------------------------------------


def test_rollout_matches_step_by_step(trained):
    d = synthetic_pairs(n_episodes=1, steps=20, seed=9)
    joints = np.vstack([d["joints_prev"][:1], d["joints"]])  # (21, 24)
    objects = np.vstack([d["object_prev"][:1], d["object"]])
    out = trained.rollout(objects[:2], joints)
    assert out.shape == (21, 7)
    np.testing.assert_array_equal(out[:2], objects[:2])
    trained.reset(objects[:2], joints[:2])
    np.testing.assert_allclose(trained.predict(joints[2]), out[2])
    one = trained.predict_batch(joints[1:2], joints[2:3], objects[1:2])[0]
    np.testing.assert_allclose(one, out[2])


def test_wrong_widths_and_not_fitted(trained):
    z24, z7 = np.zeros((3, 24)), np.tile(geometry.IDENTITY_POSE, (3, 1))
    with pytest.raises(InvalidArgumentError, match=r"\(B, 24\).*\(3, 23\)"):
        trained.predict_batch(z24, np.zeros((3, 23)), z7)
    with pytest.raises(InvalidArgumentError, match=r"\(B, 7\)"):
        trained.predict_batch(z24, z24, np.zeros((3, 6)))
    trained.reset(z7[:2], z24[:2])
    with pytest.raises(InvalidArgumentError, match=r"\(24,\)"):
        trained.predict(np.zeros(20))
    with pytest.raises(InvalidArgumentError, match=r"joints_start"):
        trained.reset(z7[:2], np.zeros((2, 20)))
    fresh = MLPPredictor(device="cpu")
    assert not fresh.is_fitted
    with pytest.raises(NotFittedError):
        fresh.predict_batch(z24, z24, z7)
    with pytest.raises(NotFittedError):
        fresh.save("never.pt")
    with pytest.raises(InvalidArgumentError, match="update"):
        MLPPredictor(update="mul")


# -- checkpoints -------------------------------------------------------------------------------


def test_save_load_round_trip(trained, tmp_path):
    path = trained.save(tmp_path / "m.pt")
    loaded = MLPPredictor.load(path, device="cpu")
    assert loaded.config == trained.config and loaded.iteration == trained.iteration
    assert loaded.history == trained.history
    d = synthetic_pairs(n_episodes=1, steps=30, seed=4)
    a = trained.predict_batch(d["joints_prev"], d["joints"], d["object_prev"])
    b = loaded.predict_batch(d["joints_prev"], d["joints"], d["object_prev"])
    np.testing.assert_array_equal(a, b)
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
    common += ["--eval-every", "50", "--device", "cpu", "--no-progress"]
    full = script.main([*common, "--out", str(tmp_path / "full"), "--iterations", "200"])
    out = tmp_path / "split"
    script.main([*common, "--out", str(out), "--iterations", "100"])
    assert MLPPredictor.load(out / "last.pt").iteration == 100
    resumed = script.main([*common, "--out", str(out), "--iterations", "200", "--resume"])
    assert _same_weights(full, resumed)
    strip = [{k: h[k] for k in ("iteration", "train_loss", "val_loss")} for h in full.history]
    assert strip == [{k: h[k] for k in strip[0]} for h in resumed.history]
    for name in (
        "ckpt_iter100.pt",
        "ckpt_iter200.pt",
        "last.pt",
        "log.csv",
        "log.json",
        "loss.png",
    ):
        assert (out / name).is_file(), name
    lines = (out / "log.csv").read_text().splitlines()
    assert lines[0] == "iteration,train_loss,val_loss,seconds" and len(lines) == 5
    last = MLPPredictor.load(out / "last.pt")
    a = last.predict_batch(np.zeros((1, 24)), np.full((1, 24), 0.1), geometry.IDENTITY_POSE[None])
    b = full.predict_batch(np.zeros((1, 24)), np.full((1, 24), 0.1), geometry.IDENTITY_POSE[None])
    np.testing.assert_array_equal(a, b)
