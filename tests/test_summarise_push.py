"""scripts/summarise_push.py pools bench_push.py runs over seeds."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from kopt_gym.errors import DatasetError

_SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "summarise_push.py"
_spec = importlib.util.spec_from_file_location("summarise_push", _SCRIPT)
summarise_push = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(summarise_push)


def _run(path: Path, seed: int, kde: list[float], opt: list[float]) -> Path:
    def condition(errors):
        return {"err_true_median": float(np.median(errors)), "per_push": {"err_true": errors}}

    run = {
        "protocol": "paper",
        "tracker": "default",
        "seed": seed,
        "worlds": {"matched": {"objects": {"polyflap": {"conditions": {
            "kde": condition(kde), "kde_clean_opt": condition(opt)}}}}},
    }  # fmt: skip
    path.write_text(json.dumps(run))
    return path


def test_pools_test_pushes_of_all_seeds_and_pairs_them(tmp_path):
    a = _run(tmp_path / "a.json", 0, [0.4, 0.5, 0.6], [0.3, 0.4, 0.5])
    b = _run(tmp_path / "b.json", 1, [0.7, 0.8, 0.9], [0.6, 0.7, 0.8])
    out = tmp_path / "out"
    assert summarise_push.main([str(a), str(b), "--out", str(out)]) == 0
    result = json.loads((out / "push_seeds.json").read_text())
    kde = result["worlds"]["matched"]["polyflap"]["conditions"]["kde"]
    assert kde["seed_medians"] == [0.5, 0.8]
    assert kde["pooled_median"] == pytest.approx(0.65)
    assert kde["pushes"] == 6
    test = result["worlds"]["matched"]["polyflap"]["comparisons"]["kde vs kde_clean_opt"]
    assert test["share_lower"] == 1.0 and test["median_difference"] == pytest.approx(-0.1)
    assert (out / "push_seeds.png").stat().st_size > 0


def test_bad_input_names_the_problem(tmp_path):
    a = _run(tmp_path / "a.json", 0, [0.4, 0.5], [0.3, 0.4])
    with pytest.raises(DatasetError, match="same seed"):
        summarise_push.load_runs([a, a])
    with pytest.raises(DatasetError, match="no such file"):
        summarise_push.load_runs([tmp_path / "missing.json"])
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(DatasetError, match="not valid JSON"):
        summarise_push.load_runs([tmp_path / "bad.json"])
