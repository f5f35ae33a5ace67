"""The lift benchmark's pieces: the lag measure, and a small end-to-end lift prediction."""

from __future__ import annotations

import time

import numpy as np
import pytest

from kopt_gym.errors import InvalidArgumentError
from predictors.lift_benchmark import (
    LiftBenchConfig,
    goals,
    lag_seconds,
    learned_predictors,
    run_object,
)


def _path(shift_frames: int, n: int = 300) -> np.ndarray:
    t = np.arange(n)
    z = np.clip((t - 60 - shift_frames) / 60.0, 0, 1) - np.clip((t - 200 - shift_frames) / 60, 0, 1)
    poses = np.zeros((n, 7))
    poses[:, 0] = 1.0
    poses[:, 6] = 0.1 * z
    poses[:, 4] = 0.02 * np.sin(t / 40.0 - shift_frames / 40.0)
    return poses


def test_lag_seconds_recovers_a_known_delay_and_its_sign():
    reference = _path(0)
    assert lag_seconds(reference, _path(9)) == pytest.approx(9 / 30)
    assert lag_seconds(reference, _path(-6)) == pytest.approx(-6 / 30)
    assert lag_seconds(reference, reference) == 0.0


def test_config_refuses_unknown_names():
    with pytest.raises(InvalidArgumentError, match="valid conditions"):
        LiftBenchConfig(conditions=("kde", "oracle"))
    with pytest.raises(InvalidArgumentError, match="valid objects"):
        LiftBenchConfig(objects=("teapot",))
    with pytest.raises(InvalidArgumentError, match="splits"):
        LiftBenchConfig(splits=(12,))


@pytest.mark.slow
def test_a_small_end_to_end_lift_prediction_runs_in_under_a_minute():
    config = LiftBenchConfig(
        objects=("box",), episodes=4, splits=(0,), lag_scales=(),
        conditions=("constant", "rigid_grasp", "physics_default", "kde", "kde_opt", "kde_object"),
    )  # fmt: skip
    cpu = time.process_time()
    result = run_object("box", config, learned=learned_predictors, log=lambda _: None)
    assert time.process_time() - cpu < 60.0  # CPU time: the machine's other load does not count
    assert [s["test_index"] for s in result["splits"]] == [0]
    for name in config.conditions:
        summary = result["conditions"][name]
        for key in ("final_pos_mm", "final_rot_deg", "mean_err", "lag_s", "penetration_mm"):
            assert np.isfinite(summary[key]), (name, key)
        assert (summary["held_s"] is None) == (name != "physics_default")
        assert len(result["curves"][name]) == 451
    # the constant prediction is off by the whole carry; the learned one follows the lift
    cond = result["conditions"]
    assert cond["kde"]["mean_err"] < cond["constant"]["mean_err"]
    # predicting the motion relative to the carrying links beats the paper's object-frame output
    assert cond["kde"]["mean_err"] < cond["kde_object"]["mean_err"]
    rows = goals({"box": result})
    assert any("2 mm" in g["goal"] for g in rows)
