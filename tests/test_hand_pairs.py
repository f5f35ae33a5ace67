"""Tests of the hand-pair HDF5 dataset: round trip, atomic and resumable writes, corrupt files."""

from __future__ import annotations

import pickle
import subprocess
import sys

import h5py
import numpy as np
import pytest

from kopt_gym.envs.shadow_hand.pairs import (
    BASE_FIELDS,
    EXTRA_FIELDS,
    FIELDS,
    FORMAT_VERSION,
    TOUCH_FIELD,
    PairDataset,
    PairMetadata,
    PairWriter,
    partial_path,
    sequence_starts,
    shuffled_order,
)
from kopt_gym.errors import DatasetError, InvalidArgumentError

META = PairMetadata(
    env_id="kopt_gym/ShadowHandEgg-v0",
    env_kwargs={"object": "egg", "bound": 1.0},
    dt=0.04,
    seed=3,
    created="2025-01-01T00:00:00+00:00",
)


def episode(rng: np.random.Generator, e: int, steps: int) -> dict[str, np.ndarray]:
    """Random rows of one episode with unit quaternions."""
    joints = rng.uniform(-1, 1, size=(steps + 1, 24))
    velocities = rng.normal(size=(steps + 1, 24))
    obj = rng.normal(size=(steps + 1, 7))
    obj[:, :4] /= np.linalg.norm(obj[:, :4], axis=1, keepdims=True)
    return dict(
        joints_prev=joints[:-1],
        joints=joints[1:],
        object_prev=obj[:-1],
        object=obj[1:],
        episode=np.full(steps, e),
        step=np.arange(steps),
        velocities_prev=velocities[:-1],
        velocities=velocities[1:],
        targets=rng.uniform(-1, 1, size=(steps, 20)),
    )


def write(path, episodes, chunk_rows=16, **kw) -> None:
    with PairWriter(path, META, chunk_rows=chunk_rows, **kw) as w:
        for ep in episodes:
            w.append(**ep)
            w.end_episode()


@pytest.fixture
def episodes():
    rng = np.random.default_rng(0)
    return [episode(rng, e, int(rng.integers(5, 40))) for e in range(8)]


def concat(episodes):
    return {k: np.concatenate([ep[k] for ep in episodes]) for k in episodes[0]}


@pytest.mark.parametrize("touch", [False, True], ids=["no_touch", "touch"])
def test_round_trip(tmp_path, episodes, touch):
    path = tmp_path / "pairs.h5"
    if touch:
        rng = np.random.default_rng(1)
        episodes = [dict(ep, touch=rng.exponential(size=(len(ep["step"]), 97))) for ep in episodes]
    write(path, episodes, extras=(*EXTRA_FIELDS, TOUCH_FIELD) if touch else EXTRA_FIELDS)
    assert not partial_path(path).exists()
    want = concat(episodes)
    with PairDataset.open(path) as ds:
        assert len(ds) == len(want["step"])
        assert ds.metadata == META
        assert ds.has_touch == touch and set(ds.fields) == set(want)
        np.testing.assert_array_equal(ds.episodes, np.arange(8))
        got = ds.read()
        for k in ds.fields:
            assert got[k].dtype == FIELDS[k][1]
            np.testing.assert_allclose(got[k], want[k].astype(FIELDS[k][1]))
        rows = np.array([40, 3, 3, 100, 0])
        sub = ds.read(rows)
        for k in ds.fields:
            np.testing.assert_array_equal(sub[k], got[k][rows])
        with h5py.File(path) as f:
            assert f["joints"].fletcher32 and f["joints"].chunks == (16, 24)


def test_touch_needs_its_writer_and_the_extras(tmp_path, episodes):
    touch = np.zeros((len(episodes[0]["step"]), 97))
    with PairWriter(tmp_path / "a.h5", META) as w:  # the default extras store no touch
        with pytest.raises(InvalidArgumentError, match="touch is given"):
            w.append(**episodes[0], touch=touch)
    with PairWriter(tmp_path / "b.h5", META, extras=(*EXTRA_FIELDS, TOUCH_FIELD)) as w:
        with pytest.raises(InvalidArgumentError, match="touch is missing"):
            w.append(**episodes[0])
        with pytest.raises(InvalidArgumentError, match="touch has shape"):
            w.append(**episodes[0], touch=touch[:, :90])
    with pytest.raises(InvalidArgumentError, match="extras="):
        PairWriter(tmp_path / "c.h5", META, extras=(TOUCH_FIELD,))
    bare = [{k: ep[k] for k in BASE_FIELDS} for ep in episodes[:1]]
    write(tmp_path / "d.h5", bare, extras=())
    with h5py.File(tmp_path / "d.h5", "a") as f:  # touch without the arrays it comes with
        f.create_dataset(TOUCH_FIELD, data=np.zeros((len(touch), 97), np.float32))
    with pytest.raises(DatasetError, match="touch"):
        PairDataset.open(tmp_path / "d.h5")


def test_append_validates(tmp_path, episodes):
    with PairWriter(tmp_path / "x.h5", META) as w:
        bad = dict(episodes[0], joints=episodes[0]["joints"][:, :23])
        with pytest.raises(InvalidArgumentError, match="joints"):
            w.append(**bad)
        nan = dict(episodes[0], object=np.full_like(episodes[0]["object"], np.nan))
        with pytest.raises(InvalidArgumentError, match="NaN"):
            w.append(**nan)


def test_interrupted_writer_leaves_no_file_and_resume_continues(tmp_path, episodes):
    path = tmp_path / "pairs.h5"
    with pytest.raises(KeyboardInterrupt):
        with PairWriter(path, META, chunk_rows=16) as w:
            for ep in episodes[:5]:
                w.append(**ep)
                w.end_episode()
            w.append(**episodes[5])  # half an episode, never ended
            raise KeyboardInterrupt
    assert not path.exists() and partial_path(path).is_file()
    with pytest.raises(DatasetError, match="resume=True"):
        PairDataset.open(path)
    with PairWriter(path, META, chunk_rows=16, resume=True) as w:
        assert w.completed_episodes == 5
        assert w.completed_rows == sum(len(ep["step"]) for ep in episodes[:5])
        for ep in episodes[w.completed_episodes :]:
            w.append(**ep)
            w.end_episode()
    assert not partial_path(path).exists()
    fresh = tmp_path / "fresh.h5"
    write(fresh, episodes)
    with PairDataset.open(path) as a, PairDataset.open(fresh) as b:
        ra, rb = a.read(), b.read()
        for k in a.fields:
            np.testing.assert_array_equal(ra[k], rb[k])


def test_resume_rejects_other_metadata(tmp_path, episodes):
    path = tmp_path / "pairs.h5"
    with pytest.raises(RuntimeError):
        with PairWriter(path, META) as w:
            w.append(**episodes[0])
            w.end_episode()
            raise RuntimeError("crash")
    other = PairMetadata(env_id="other", created=META.created)
    with pytest.raises(InvalidArgumentError, match="metadata"):
        with PairWriter(path, other, resume=True):
            pass


def test_missing_file(tmp_path):
    with pytest.raises(DatasetError, match=r"not found.*PairWriter"):
        PairDataset.open(tmp_path / "nope.h5")


def test_not_hdf5_and_truncated(tmp_path, episodes):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"this is not hdf5" * 100)
    with pytest.raises(DatasetError, match="corrupt"):
        PairDataset.open(junk)
    path = tmp_path / "pairs.h5"
    write(path, episodes)
    data = path.read_bytes()
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError):
        with PairDataset.open(trunc) as ds:
            ds.read()


def test_corrupt_chunk_detected_by_checksum(tmp_path, episodes):
    path = tmp_path / "pairs.h5"
    write(path, episodes, compression=None)
    with h5py.File(path) as f:
        offset = f["joints"].id.get_chunk_info(0).byte_offset
    raw = bytearray(path.read_bytes())
    raw[offset + 10] ^= 0xFF
    path.write_bytes(bytes(raw))
    with PairDataset.open(path) as ds, pytest.raises(DatasetError, match="corrupt"):
        ds.read(slice(0, 16))


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda f: f.attrs.__setitem__("format_version", FORMAT_VERSION + 1), "format_version"),
        (lambda f: f.attrs.__setitem__("format", "something.else"), "format attribute"),
        (lambda f: f["step"].resize(3, axis=0), "shapes disagree"),
        (lambda f: f.__delitem__("object"), "lacks"),
        (lambda f: f.attrs.__delitem__("dt"), "metadata"),
    ],
)
def test_invalid_files(tmp_path, episodes, edit, match):
    path = tmp_path / "pairs.h5"
    write(path, episodes)
    with h5py.File(path, "a") as f:
        edit(f)
    with pytest.raises(DatasetError, match=match):
        PairDataset.open(path)


def test_split_by_episode(tmp_path, episodes):
    path = tmp_path / "pairs.h5"
    write(path, episodes)
    with PairDataset.open(path) as ds:
        train, val = ds.split_by_episode(0.25, seed=1)
        assert len(train) + len(val) == len(ds)
        assert not np.intersect1d(train, val).size
        ep = ds.episode_ids
        assert not np.intersect1d(ep[train], ep[val]).size
        assert len(np.unique(ep[val])) == 2
        t2, v2 = ds.split_by_episode(0.25, seed=1)
        np.testing.assert_array_equal(val, v2)


@pytest.mark.parametrize("window_blocks", [1, 3, 100])
def test_batches_cover_rows_once(tmp_path, episodes, window_blocks):
    path = tmp_path / "pairs.h5"
    write(path, episodes, chunk_rows=16)
    with PairDataset.open(path) as ds:
        rows, _ = ds.split_by_episode(0.25, seed=0)
        full = ds.read()
        batches = list(ds.batches(rows, 10, np.random.default_rng(5), window_blocks=window_blocks))
        assert [len(b["step"]) for b in batches[:-1]] == [10] * (len(batches) - 1)
        assert len(batches) == -(-len(rows) // 10)
        key = np.concatenate([b["episode"] * 1000 + b["step"] for b in batches])
        want = full["episode"][rows] * 1000 + full["step"][rows]
        np.testing.assert_array_equal(np.sort(key), np.sort(want))
        assert not np.array_equal(key, np.sort(key))  # shuffled
        for b in batches:  # every field of a row stays together
            i = b["episode"] * 1000 + b["step"]
            pos = np.searchsorted(full["episode"] * 1000 + full["step"], i)
            np.testing.assert_array_equal(b["joints"], full["joints"][pos])
        skipped = list(
            ds.batches(rows, 10, np.random.default_rng(5), window_blocks=window_blocks, start=3)
        )
        assert len(skipped) == len(batches) - 3
        for a, b in zip(batches[3:], skipped, strict=True):
            np.testing.assert_array_equal(a["object"], b["object"])


def test_shuffled_order_is_a_permutation():
    rows = np.arange(0, 1000, 3)
    order = shuffled_order(rows, 64, 2, np.random.default_rng(0))
    np.testing.assert_array_equal(np.sort(order), rows)


def test_hard_kill_keeps_episodes_up_to_the_last_full_chunk(tmp_path, episodes):
    """A killed process (no exception handling) leaves a partial file that resumes cleanly."""
    path = tmp_path / "pairs.h5"
    (tmp_path / "eps.pkl").write_bytes(pickle.dumps((META, episodes)))
    code = f"""
import os, pickle
from kopt_gym.envs.shadow_hand.pairs import PairWriter
meta, episodes = pickle.loads(open({str(tmp_path / "eps.pkl")!r}, "rb").read())
w = PairWriter({str(path)!r}, meta, chunk_rows=16).__enter__()
for ep in episodes[:6]:
    w.append(**ep)
    w.end_episode()
os._exit(0)
"""
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    assert not path.exists() and partial_path(path).is_file()
    with PairWriter(path, META, chunk_rows=16, resume=True) as w:
        done = w.completed_episodes
        assert 0 < done <= 6
        assert w.completed_rows == sum(len(ep["step"]) for ep in episodes[:done])
        for ep in episodes[done:]:
            w.append(**ep)
            w.end_episode()
    fresh = tmp_path / "fresh.h5"
    write(fresh, episodes)
    with PairDataset.open(path) as a, PairDataset.open(fresh) as b:
        ra, rb = a.read(), b.read()
        for k in a.fields:
            np.testing.assert_array_equal(ra[k], rb[k])


def test_files_without_extras_and_format_1_files_are_read(tmp_path, episodes):
    base = [{k: ep[k] for k in BASE_FIELDS} for ep in episodes]
    path = tmp_path / "v1.h5"
    write(path, base, extras=())
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = 1  # what the first collector wrote
    with PairDataset.open(path) as ds:
        assert ds.fields == BASE_FIELDS and not ds.has_extras and ds.format_version == 1
        np.testing.assert_array_equal(ds.read()["step"], concat(base)["step"])
        with pytest.raises(InvalidArgumentError, match="re-collect"):
            ds.read(slice(0, 5), fields=("velocities",))
    with (
        PairWriter(tmp_path / "x.h5", META) as w,
        pytest.raises(InvalidArgumentError, match="velocities"),
    ):
        w.append(**base[0])  # the default writer stores the extras: they must be given
    with (
        PairWriter(tmp_path / "y.h5", META, extras=()) as w,
        pytest.raises(InvalidArgumentError, match="extras=()"),
    ):
        w.append(**episodes[0])


def test_a_file_with_only_some_extras_is_rejected(tmp_path, episodes):
    path = tmp_path / "pairs.h5"
    write(path, episodes)
    with h5py.File(path, "a") as f:
        del f["targets"]
    with pytest.raises(DatasetError, match="only some"):
        PairDataset.open(path)


@pytest.mark.parametrize("length", [1, 4])
def test_sequences_are_consecutive_steps_of_one_episode_each_once(tmp_path, episodes, length):
    path = tmp_path / "pairs.h5"
    write(path, episodes, chunk_rows=16)
    with PairDataset.open(path) as ds:
        rows, _ = ds.split_by_episode(0.25, seed=0)
        starts = sequence_starts(ds.episode_ids, ds.steps, rows, length)
        full = ds.read()
        batches = list(ds.sequences(rows, length, 7, np.random.default_rng(3), window_blocks=2))
        assert sum(len(b["step"]) for b in batches) == len(starts)
        for b in batches:
            assert b["joints"].shape[1:] == (length, 24)
            assert (b["episode"] == b["episode"][:, :1]).all()
            np.testing.assert_array_equal(np.diff(b["step"], axis=1), 1)
            if length > 1:  # each step's "previous" is the step before's "next"
                np.testing.assert_allclose(b["joints_prev"][:, 1:], b["joints"][:, :-1])
        first = np.concatenate([b["episode"][:, 0] * 1000 + b["step"][:, 0] for b in batches])
        key = full["episode"] * 1000 + full["step"]
        np.testing.assert_array_equal(np.sort(first), key[starts])  # every start once
        skipped = list(ds.sequences(rows, length, 7, np.random.default_rng(3), window_blocks=2,
                                    start=2))  # fmt: skip
        for a, b in zip(batches[2:], skipped, strict=True):
            np.testing.assert_array_equal(a["object"], b["object"])
