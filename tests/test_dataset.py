"""Tests of the HDF5 trajectory dataset: round trip, atomic writes and corrupt-file detection."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from kopt_gym.dataset import (
    FORMAT_VERSION,
    DatasetMetadata,
    Trajectory,
    TrajectoryDataset,
    TrajectoryWriter,
    write_trajectories,
)
from kopt_gym.errors import DatasetError, InvalidArgumentError

META = DatasetMetadata(
    env_id="kopt_gym/Push-v0",
    env_version="0.1.0",
    env_kwargs={"tracker_noise": 0.002, "object": "box", "shape": [1, 2]},
    created="2025-01-01T00:00:00+00:00",
    extra={"note": "test", "nested": {"a": 1}},
)


def make_traj(rng: np.random.Generator, t: int, seed: int = 0, **physics) -> Trajectory:
    poses = rng.normal(size=(3, t, 7))
    return Trajectory(
        finger_pose=poses[0],
        object_pose=poses[1],
        tracked_object_pose=poses[2],
        contact=rng.random(t) < 0.5,
        object_name=f"box_{seed}_é",
        physics=physics or {"mass": rng.random(), "com": rng.normal(size=3)},
        seed=seed,
        terminated=bool(seed % 2),
    )


def assert_traj_equal(a: Trajectory, b: Trajectory) -> None:
    for name in ("finger_pose", "object_pose", "tracked_object_pose", "contact"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.contact.dtype == np.bool_ == b.contact.dtype
    assert (a.object_name, a.seed, a.terminated) == (b.object_name, b.seed, b.terminated)
    assert a.physics.keys() == b.physics.keys()
    for k in a.physics:
        np.testing.assert_array_equal(a.physics[k], b.physics[k])
        assert type(a.physics[k]) is type(b.physics[k])


@pytest.fixture
def trajs() -> list[Trajectory]:
    rng = np.random.default_rng(0)
    return [make_traj(rng, t, seed=i) for i, t in enumerate((5, 1, 12))]


def leftovers(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


@pytest.mark.parametrize("compression", ["lzf", "gzip", None])
def test_round_trip(tmp_path, trajs, compression):
    path = write_trajectories(
        tmp_path / "d.h5", trajs, META, compression=compression, chunk_steps=4
    )
    with TrajectoryDataset.open(path) as ds:
        assert len(ds) == 3 and ds.metadata == META
        np.testing.assert_array_equal(ds.lengths, [5, 1, 12])
        assert ds.object_names == [t.object_name for t in trajs]
        assert set(ds.physics_keys) == {"mass", "com"}
        for a, b in zip(trajs, ds, strict=True):
            assert_traj_equal(a, b)
        assert_traj_equal(ds[-1], trajs[2])
        [x, y] = ds.select([2, 0])
        assert_traj_equal(x, trajs[2])
        assert_traj_equal(y, trajs[0])
        col = ds.column("object_pose")  # (N, 7)
        np.testing.assert_array_equal(col, np.concatenate([t.object_pose for t in trajs]))
        assert ds.column("contact").shape == (18,)
        with pytest.raises(IndexError):
            ds[3]
        with pytest.raises(InvalidArgumentError, match="unknown column"):
            ds.column("velocity")
    with pytest.raises(DatasetError, match="closed"):
        ds[0]
    assert leftovers(tmp_path) == []


def test_empty_dataset(tmp_path):
    with TrajectoryDataset.open(write_trajectories(tmp_path / "e.h5", [], META)) as ds:
        assert len(ds) == 0 and list(ds) == [] and ds.column("finger_pose").shape == (0, 7)


def test_interrupted_writer_leaves_no_file(tmp_path, trajs):
    path = tmp_path / "d.h5"
    with pytest.raises(KeyboardInterrupt), TrajectoryWriter(path, META) as w:
        w.append(trajs[0])
        raise KeyboardInterrupt
    assert not path.exists() and list(tmp_path.iterdir()) == []


def test_failed_rewrite_keeps_previous_file(tmp_path, trajs):
    path = write_trajectories(tmp_path / "d.h5", trajs, META)
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="boom"), TrajectoryWriter(path, META) as w:
        w.append(trajs[1])
        raise RuntimeError("boom")
    assert path.read_bytes() == before and leftovers(tmp_path) == []
    with TrajectoryDataset.open(path) as ds:
        assert len(ds) == 3


def test_inconsistent_physics_keys(tmp_path, trajs):
    rng = np.random.default_rng(1)
    path = tmp_path / "d.h5"
    for other in ({"mass": 1.0}, {"mass": 1.0, "com": np.zeros(2)}):
        with (
            pytest.raises(InvalidArgumentError, match="same keys"),
            TrajectoryWriter(path, META) as w,
        ):
            w.append(trajs[0])
            w.append(make_traj(rng, 3, **other))
    assert list(tmp_path.iterdir()) == []


def test_missing_file(tmp_path):
    path = tmp_path / "runs" / "nope.h5"
    with pytest.raises(DatasetError, match="not found") as info:
        TrajectoryDataset.open(path)
    assert str(path) in str(info.value) and "collect.py" in str(info.value)


def test_truncated_file(tmp_path, trajs):
    path = write_trajectories(tmp_path / "d.h5", trajs, META)
    data = path.read_bytes()
    bad = tmp_path / "half.h5"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="corrupt or truncated") as info:
        TrajectoryDataset.open(bad)
    assert str(bad) in str(info.value)


def test_not_hdf5(tmp_path):
    path = tmp_path / "d.h5"
    path.write_text("finger_pose,object_pose\n1,2\n")
    with pytest.raises(DatasetError, match="corrupt or truncated"):
        TrajectoryDataset.open(path)


def test_wrong_format_version(tmp_path, trajs):
    path = write_trajectories(tmp_path / "d.h5", trajs, META)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(DatasetError, match="99") as info:
        TrajectoryDataset.open(path)
    assert f"format_version {FORMAT_VERSION}" in str(info.value)
    with h5py.File(path, "r+") as f:
        f.attrs["format"] = "something.else"
    with pytest.raises(DatasetError, match="something.else"):
        TrajectoryDataset.open(path)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda f: f.__delitem__("trajectories/seed"), "lacks"),
        (lambda f: f["trajectories/offsets"].__setitem__(-1, 7), "offsets"),
        (lambda f: f["trajectories/terminated"].resize((2,)), "shapes disagree"),
        (lambda f: f["trajectories/physics/com"].resize((4, 3)), "shapes disagree"),
        (lambda f: f.attrs.__setitem__("env_kwargs", "{not json"), "metadata"),
    ],
)
def test_inconsistent_structure(tmp_path, trajs, edit, match):
    path = write_trajectories(tmp_path / "d.h5", trajs, META)
    with h5py.File(path, "r+") as f:
        edit(f)
    with pytest.raises(DatasetError, match=match):
        TrajectoryDataset.open(path)


def test_invalid_values_in_file(tmp_path, trajs):
    path = write_trajectories(tmp_path / "d.h5", trajs, META)
    with h5py.File(path, "r+") as f:
        f["steps/object_pose"][5] = np.nan  # the one step of trajectory 1
    with TrajectoryDataset.open(path) as ds:
        assert_traj_equal(ds[0], trajs[0])
        with pytest.raises(DatasetError, match="invalid values"):
            ds[1]


def test_flipped_data_byte_fails_checksum(tmp_path):
    t = 500
    known = np.random.default_rng(2).normal(size=(t, 7))
    other = np.zeros((t, 7))
    traj = Trajectory(known, other, other, np.zeros(t, bool), "box", {"mass": 0.1})
    path = write_trajectories(tmp_path / "d.h5", [traj], META, compression=None)
    data = bytearray(path.read_bytes())
    start = data.find(known.tobytes())
    assert start >= 0, "uncompressed chunk not found in the file"
    # One byte: Fletcher-32 sums 16-bit words mod 65535, so flipping a 0x0000 word to 0xFFFF
    # would go unseen, but any single-byte change is caught.
    data[start + known.nbytes // 2] ^= 0xFF
    bad = tmp_path / "flipped.h5"
    bad.write_bytes(bytes(data))
    with TrajectoryDataset.open(bad) as ds:
        with pytest.raises(DatasetError, match="corrupt") as info:
            ds[0]
        assert str(bad) in str(info.value)
        with pytest.raises(DatasetError, match="checksum"):
            ds.column("finger_pose")
        np.testing.assert_array_equal(ds.column("object_pose"), other)  # other chunks still read


@pytest.mark.parametrize(
    "change, match",
    [
        ({"finger_pose": np.full((4, 7), np.nan)}, "NaN"),
        ({"object_pose": np.zeros((4, 6))}, "shape"),
        ({"tracked_object_pose": np.zeros((3, 7))}, "steps"),
        ({"contact": np.zeros(5, bool)}, "contact"),
        ({"contact": np.full(4, 2)}, "contact"),
        ({"finger_pose": np.zeros((0, 7)), "object_pose": np.zeros((0, 7))}, "T >= 1"),
        ({"object_name": ""}, "object_name"),
        ({"physics": {"com": [0.0, np.inf, 0.0]}}, "finite"),
        ({"physics": {"a/b": 1.0}}, "valid name"),
        ({"seed": 1.5}, "seed"),
    ],
)
def test_trajectory_validation(change, match):
    ok = dict(
        finger_pose=np.zeros((4, 7)),
        object_pose=np.zeros((4, 7)),
        tracked_object_pose=np.zeros((4, 7)),
        contact=np.zeros(4, bool),
        object_name="box",
    )
    assert len(Trajectory(**ok)) == 4
    with pytest.raises(InvalidArgumentError, match=match):
        Trajectory(**{**ok, **change})


def test_metadata_validation():
    with pytest.raises(InvalidArgumentError, match="JSON"):
        DatasetMetadata(env_id="kopt_gym/Push-v0", extra={"x": object()})
    with pytest.raises(InvalidArgumentError, match="dt"):
        DatasetMetadata(env_id="kopt_gym/Push-v0", dt=0.0)


def make_link_traj(rng: np.random.Generator, t: int, k: int, seed: int = 0) -> Trajectory:
    poses = rng.normal(size=(2, t, 7))
    return Trajectory(
        finger_pose=rng.normal(size=(t, k, 7)),
        object_pose=poses[0],
        tracked_object_pose=poses[1],
        contact=rng.random(t) < 0.5,
        object_name="stapler",
        physics={"mass": 0.3, "friction": 0.8},
        seed=seed,
    )


def test_one_finger_trajectory_has_one_link_and_a_link_view():
    traj = make_traj(np.random.default_rng(3), 6)
    assert traj.n_links == 1 and traj.finger_pose.shape == (6, 7)
    assert traj.link_poses.shape == (6, 1, 7)
    assert np.shares_memory(traj.link_poses, traj.finger_pose)  # a view, not a copy
    np.testing.assert_array_equal(traj.link_poses[:, 0], traj.finger_pose)


def test_link_trajectories_round_trip_and_record_k(tmp_path):
    rng = np.random.default_rng(4)
    trajs = [make_link_traj(rng, t, 3, seed=i) for i, t in enumerate((5, 1, 9))]
    assert trajs[0].n_links == 3 and trajs[0].link_poses is trajs[0].finger_pose
    path = write_trajectories(tmp_path / "lift.h5", trajs, META, chunk_steps=4)
    with h5py.File(path) as f:
        assert f.attrs["format_version"] == FORMAT_VERSION == 2 and f.attrs["n_links"] == 3
    with TrajectoryDataset.open(path) as ds:
        assert ds.n_links == 3 and ds.format_version == 2
        for a, b in zip(trajs, ds, strict=True):
            assert_traj_equal(a, b)
            assert b.finger_pose.shape == (len(a), 3, 7)
        assert ds.column("finger_pose").shape == (15, 3, 7)


def test_one_finger_files_stay_version_1(tmp_path, trajs):
    """Push data are written exactly as before K-link support, so older readers read them."""
    path = write_trajectories(tmp_path / "d.h5", trajs, META)
    with h5py.File(path) as f:
        assert f.attrs["format_version"] == 1 and "n_links" not in f.attrs
        assert f["steps/finger_pose"].shape == (18, 7)
    with TrajectoryDataset.open(path) as ds:
        assert ds.n_links == 1 and ds[0].finger_pose.shape == (5, 7)


def test_mixed_link_counts_in_one_file_raise(tmp_path):
    rng = np.random.default_rng(5)
    for first, second in ((make_traj(rng, 3), make_link_traj(rng, 3, 2)),
                          (make_link_traj(rng, 3, 3), make_link_traj(rng, 3, 2)),
                          (make_link_traj(rng, 3, 1), make_traj(rng, 3))):  # fmt: skip
        with (
            pytest.raises(InvalidArgumentError, match=r"same number of links") as info,
            TrajectoryWriter(tmp_path / "m.h5", META) as w,
        ):
            w.append(first)
            w.append(second)
        assert "trajectory 1" in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_bad_n_links_attribute_raises(tmp_path):
    path = write_trajectories(tmp_path / "l.h5", [make_link_traj(np.random.default_rng(6), 4, 3)],
                              META)  # fmt: skip
    with h5py.File(path, "r+") as f:
        f.attrs["n_links"] = 2
    with pytest.raises(DatasetError, match="shapes disagree"):
        TrajectoryDataset.open(path)
    with h5py.File(path, "r+") as f:
        del f.attrs["n_links"]
    with pytest.raises(DatasetError, match="n_links"):
        TrajectoryDataset.open(path)


@pytest.mark.parametrize(
    "finger, match",
    [
        (np.zeros((4, 3, 6)), r"\(T, K, 7\)"),
        (np.zeros((4, 0, 7)), "K >= 1"),
        (np.zeros((4, 2, 3, 7)), r"\(T, 7\) array \(one finger\)"),
        (np.zeros(7), r"has shape \(7,\)"),
        (np.zeros((3, 2, 7)), "steps"),
    ],
)
def test_link_pose_validation(finger, match):
    ok = dict(object_pose=np.zeros((4, 7)), tracked_object_pose=np.zeros((4, 7)),
              contact=np.zeros(4, bool), object_name="box")  # fmt: skip
    assert Trajectory(finger_pose=np.zeros((4, 2, 7)), **ok).n_links == 2
    with pytest.raises(InvalidArgumentError, match=match):
        Trajectory(finger_pose=finger, **ok)
