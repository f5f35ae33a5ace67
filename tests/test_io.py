"""Files written through ``kopt_gym.io.atomic_path`` are complete and readable by others."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import numpy as np
import pytest

from kopt_gym.io import _umask, atomic_path


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask():
    """Run the test under umask 022 (others may read), restoring the caller's afterwards."""
    old = os.umask(0o022)
    yield 0o022
    os.umask(old)


def test_new_file_gets_the_mode_of_a_plain_open(tmp_path, umask):
    with atomic_path(tmp_path / "data.npz", suffix=".npz") as tmp:
        np.savez(tmp, x=np.arange(3))
    with open(tmp_path / "plain.txt", "w") as f:
        f.write("x")
    assert _mode(tmp_path / "data.npz") == _mode(tmp_path / "plain.txt") == 0o644
    assert np.load(tmp_path / "data.npz")["x"].tolist() == [0, 1, 2]


def test_umask_is_respected(tmp_path):
    old = os.umask(0o077)
    try:
        with atomic_path(tmp_path / "private.json") as tmp:
            tmp.write_text("{}")
    finally:
        os.umask(old)
    assert _mode(tmp_path / "private.json") == 0o600


def test_replacing_a_file_keeps_its_mode(tmp_path, umask):
    path = tmp_path / "table.csv"
    path.write_text("old")
    os.chmod(path, 0o664)
    with atomic_path(path, suffix=".csv") as tmp:
        tmp.write_text("new")
    assert path.read_text() == "new"
    assert _mode(path) == 0o664


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "result.json"
    path.write_text("complete")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert path.read_text() == "complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_umask_is_read_without_changing_it():
    code = "import os; from kopt_gym.io import _umask; os.umask(0o027); print(oct(_umask()))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "0o27"
    assert _umask() == os.umask(_umask())  # the current mask, unchanged by reading it
