"""scripts/bench_track.py end to end on tiny settings: every stage runs and the JSON keeps its
documented shape."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))


@pytest.mark.slow
def test_cli_collects_trains_evaluates_and_writes_the_documented_json(tmp_path, capsys):
    import bench_track

    from predictors import hand_benchmark as hb

    report = bench_track.main([
        "--quick", "--objects", "egg", "--pairs", "egg=1500", "--iterations", "20",
        "--scaling", "0", "--workers", "1", "--out", str(tmp_path),
        "--json", str(tmp_path / "out.json"),
    ])  # fmt: skip
    saved = json.loads((tmp_path / "out.json").read_text())
    models = saved["models"]
    # the 8k-pair size is more than the data: skipped; the file it collected holds touch
    assert set(models) == {*hb.MLP_CONDITIONS, *hb.FUSED, hb.TOUCH_MLP, *hb.TOUCH, *hb.BASELINES}
    assert saved["collection"]["egg"]["touch"] is True
    assert saved["collection"]["egg"]["collection_seed"] == 0
    assert "mlp_fused_touch vs mlp_fused (rot_sym deg)" in saved["paired_tests"]
    assert f"{hb.TOUCH_MLP} vs {hb.BEST}" in saved["paired_tests"]
    assert saved["best"] not in hb.TOUCH  # goals are judged on proprioception alone
    assert len(saved["fused_touch_gains"]["egg"]) == 2
    # touch is compared with the baselines beside the goals, never in them
    touch_lines = [g["goal"] for g in saved["touch_goals"]]
    assert all("mlp_fused_touch" in t for t in touch_lines) and len(touch_lines) == 5
    assert not any("touch" in g["goal"] for g in saved["goals"])
    gains = saved["fused_gains"]["egg"]
    assert len(gains) == 2 and all(0 <= g <= 1 for g in gains)
    assert f"mlp_fused vs {hb.BEST} (rot_sym deg)" in saved["paired_tests"]
    for name, m in models.items():
        for metric in ("pos_mm", "rot_deg", "rot_sym_deg", "adds_mm"):
            assert set(m[metric]) == {"1", "10", "50", "100"}, (name, metric)
        at = m["pos_mm"]["100"]
        assert "values" not in at and at["n"] >= 1
    assert set(saved["latency_ms"]) == set(models) and saved["env_step_ms"] > 0
    lat = saved["latency"][saved["best"]]
    assert lat["iqr"][0] <= lat["median"] <= lat["iqr"][1] and len(lat["run_medians"]) == 3
    assert saved["pairs"] == report["pairs"] >= 1500 and saved["scaling"] is None
    assert [g["met"] for g in saved["goals"] if g["goal"].startswith("10 M")] == [False]
    out = capsys.readouterr().out
    assert "## Goals" in out and "### data-size curve" in out
    assert (tmp_path / "quick" / "seed0" / "tracking_error.png").is_file()


@pytest.mark.slow
def test_cli_runs_without_the_egg_and_gives_the_block_its_symmetry_group(tmp_path, capsys):
    import bench_track

    from kopt_gym.envs.shadow_hand.collection import collect_hand_pairs
    from predictors import hand_benchmark as hb
    from predictors.frame_regressor import FrameRegressor

    # a pair file made before touch sensing (or without it): the touch rows are skipped
    collect_hand_pairs(tmp_path / "quick" / "data" / "pairs_block.h5", pairs=1500,
                       object_name="block", workers=1, progress=False)  # fmt: skip
    report = bench_track.main([
        "--quick", "--objects", "block", "--pairs", "block=1500", "--iterations", "20",
        "--scaling", "0", "--workers", "1", "--out", str(tmp_path),
    ])  # fmt: skip
    assert set(report["models"]) == {"mlp_report", hb.BEST, *hb.FUSED, *hb.BASELINES}
    assert set(report["latency_ms"]) == set(report["models"]) and report["data_size"] == {}
    assert f"block: mlp_fused vs {hb.BEST} (rot_sym deg)" in report["paired_tests"]
    goals = [g["goal"] for g in report["goals"]]
    assert sum(g.startswith("block: ") for g in goals) == 2  # position and rotation
    assert not any("egg" in g for g in goals)
    frame = FrameRegressor.load(tmp_path / "quick" / "seed0" / "block" / hb.BEST /
                                "frame_regressor.npz")  # fmt: skip
    assert frame.symmetry_group == "O" and frame.symmetry_axis is None and frame.uncertainty
    out = capsys.readouterr().out
    assert "## Goals" in out and "### data-size curve" not in out
    assert "holds no touch sensors: the touch rows are skipped" in out
