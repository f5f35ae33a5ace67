"""Particle swarm optimiser on test functions with known optima (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from kopt_gym.errors import InvalidArgumentError
from predictors.pso import PSOConfig, PSOResult, maximize, minimize


def _sphere(centre: np.ndarray):
    def f(x: np.ndarray) -> np.ndarray:  # (P, D) -> (P,)
        return np.sum((x - centre) ** 2, axis=1)

    return f


def _rosenbrock(x: np.ndarray) -> np.ndarray:
    return 100.0 * (x[:, 1] - x[:, 0] ** 2) ** 2 + (1.0 - x[:, 0]) ** 2


def _rastrigin(x: np.ndarray) -> np.ndarray:
    return 10.0 * x.shape[1] + np.sum(x**2 - 10.0 * np.cos(2.0 * np.pi * x), axis=1)


class _Recorder:
    """Wraps an objective and keeps a copy of every batch of points it was asked to score."""

    def __init__(self, objective):
        self.objective = objective
        self.batches: list[np.ndarray] = []

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.batches.append(x.copy())
        return self.objective(x)

    @property
    def points(self) -> np.ndarray:
        return np.concatenate(self.batches)


def _check_result(res: PSOResult, config: PSOConfig, n_dim: int) -> None:
    assert res.x.shape == (n_dim,)
    assert isinstance(res.fun, float)
    assert res.history.shape == (res.n_iter + 1,)
    assert res.n_evals == config.n_particles * (res.n_iter + 1)
    assert res.history[-1] == res.fun
    assert np.all(np.diff(res.history) <= 0.0)  # a global best never gets worse


# --------------------------------------------------------------------------------------------
# known optima


@pytest.mark.parametrize("n_dim", [2, 7])
def test_sphere_optimum_found(n_dim: int) -> None:
    centre = np.linspace(-0.5, 0.7, n_dim)
    config = PSOConfig(max_iter=200, tol=0.0)
    rec = _Recorder(_sphere(centre))
    res = minimize(rec, -2.0 * np.ones(n_dim), 2.0 * np.ones(n_dim), config, rng=0)
    _check_result(res, config, n_dim)
    np.testing.assert_allclose(res.x, centre, atol=1e-4)
    assert res.fun < 1e-8
    assert res.n_iter == config.max_iter
    assert len(rec.batches) == res.n_iter + 1
    assert rec.points.shape == (res.n_evals, n_dim)


def test_rosenbrock_2d() -> None:
    config = PSOConfig(max_iter=200, tol=0.0)
    res = minimize(_rosenbrock, [-2.0, -2.0], [2.0, 2.0], config, rng=1)
    _check_result(res, config, 2)
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-2)


def test_rastrigin_2d_global_minimum_with_larger_swarm() -> None:
    config = PSOConfig(n_particles=64, max_iter=100, tol=0.0)
    res = minimize(_rastrigin, [-5.12, -5.12], [5.12, 5.12], config, rng=3)
    _check_result(res, config, 2)
    # The nearest local minima are at |x| ~ 1 with value ~ 1, so this is the global one.
    np.testing.assert_allclose(res.x, [0.0, 0.0], atol=1e-4)
    assert res.fun < 1e-6


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_optimum_near_bound_found_and_bounds_respected(seed: int) -> None:
    # Regression: with absorbing walls (clip, zero velocity) the swarm piled up on x1 = -1.
    lower, upper = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 0.5])
    centre = np.array([0.98, -0.97, 0.45])
    rec = _Recorder(_sphere(centre))
    config = PSOConfig(max_iter=150, tol=0.0)
    res = minimize(rec, lower, upper, config, rng=seed)
    np.testing.assert_allclose(res.x, centre, atol=1e-4)
    pts = rec.points
    assert np.all(pts >= lower) and np.all(pts <= upper)


def test_optimum_outside_box_lands_on_bound() -> None:
    # Constrained optimum of |x - (1.5, 0.2)|^2 on [-1, 1]^2 is (1, 0.2): on the upper bound.
    rec = _Recorder(_sphere(np.array([1.5, 0.2])))
    config = PSOConfig(max_iter=100, tol=0.0)
    res = minimize(rec, [-1.0, -1.0], [1.0, 1.0], config, rng=5)
    np.testing.assert_allclose(res.x, [1.0, 0.2], atol=1e-4)
    assert np.all(np.abs(rec.points) <= 1.0)


def test_fixed_coordinate_when_lower_equals_upper() -> None:
    rec = _Recorder(_sphere(np.array([0.3, 0.0])))
    res = minimize(rec, [-1.0, 0.25], [1.0, 0.25], PSOConfig(max_iter=60, tol=0.0), rng=6)
    np.testing.assert_allclose(res.x, [0.3, 0.25], atol=1e-4)
    assert np.all(rec.points[:, 1] == 0.25)


def test_maximize_negates() -> None:
    centre = np.array([0.2, -0.1, 0.4])

    def density(x: np.ndarray) -> np.ndarray:
        return np.exp(-np.sum((x - centre) ** 2, axis=1))

    res = maximize(density, -np.ones(3), np.ones(3), PSOConfig(max_iter=100, tol=0.0), rng=7)
    np.testing.assert_allclose(res.x, centre, atol=1e-4)
    assert res.fun == pytest.approx(1.0, abs=1e-8)
    assert res.history[-1] == res.fun
    assert np.all(np.diff(res.history) >= 0.0)


# --------------------------------------------------------------------------------------------
# seeding, projection, determinism, stopping


def _needle(centre: np.ndarray):
    """A narrow well that random sampling of the box almost never hits."""

    def f(x: np.ndarray) -> np.ndarray:
        return -np.exp(-np.sum((x - centre) ** 2, axis=1) / 1e-6)

    return f


@pytest.mark.parametrize("two_d_seed", [False, True])
def test_x0_seed_is_never_lost(two_d_seed: bool) -> None:
    rng = np.random.default_rng(8)
    lower, upper = -np.ones(7), np.ones(7)
    optimum = rng.uniform(-0.9, 0.9, 7)
    f = _needle(optimum)
    x0 = np.stack([rng.uniform(-1, 1, 7), optimum]) if two_d_seed else optimum
    res = minimize(f, lower, upper, PSOConfig(max_iter=1), rng=9, x0=x0)
    assert res.n_iter == 1
    assert res.fun <= f(optimum[None])[0]
    # Without the seed the swarm does not find the needle.
    unseeded = minimize(f, lower, upper, PSOConfig(max_iter=1), rng=9)
    assert unseeded.fun > -0.5


def test_x0_outside_box_is_clipped() -> None:
    rec = _Recorder(_sphere(np.zeros(2)))
    minimize(rec, [-1.0, -1.0], [1.0, 1.0], PSOConfig(max_iter=0), rng=0, x0=[3.0, -0.5])
    np.testing.assert_array_equal(rec.batches[0][0], [1.0, -0.5])


def test_project_is_applied_to_every_evaluated_point() -> None:
    target = np.array([0.5, 0.5, 0.5, 0.5, 0.1, -0.2, 0.3])  # unit quaternion + position

    def project(x: np.ndarray) -> np.ndarray:
        x[:, :4] /= np.linalg.norm(x[:, :4], axis=1, keepdims=True)
        return x

    rec = _Recorder(_sphere(target))
    config = PSOConfig(max_iter=150, tol=0.0)
    res = minimize(rec, -np.ones(7), np.ones(7), config, rng=10, project=project)
    np.testing.assert_allclose(np.linalg.norm(rec.points[:, :4], axis=1), 1.0, atol=1e-12)
    assert np.linalg.norm(res.x[:4]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(res.x, target, atol=1e-3)


def test_project_returning_new_array() -> None:
    res = minimize(
        _sphere(np.array([0.4, 0.4])),
        [-1.0, -1.0],
        [1.0, 1.0],
        PSOConfig(max_iter=20),
        rng=11,
        project=lambda x: np.round(x, 1),  # a grid of feasible points
    )
    np.testing.assert_allclose(res.x, [0.4, 0.4], atol=1e-12)


def test_same_seed_identical_and_different_seed_differs() -> None:
    args = (_rosenbrock, [-2.0, -2.0], [2.0, 2.0], PSOConfig(max_iter=20))
    a = minimize(*args, rng=12)
    b = minimize(*args, rng=12)
    c = minimize(*args, rng=np.random.default_rng(12))
    d = minimize(*args, rng=13)
    for other in (b, c):
        np.testing.assert_array_equal(a.x, other.x)
        np.testing.assert_array_equal(a.history, other.history)
        assert a.fun == other.fun and a.n_iter == other.n_iter
    assert not np.array_equal(a.x, d.x)


def test_tolerance_stop_on_flat_function() -> None:
    config = PSOConfig(max_iter=30, patience=5)
    rec = _Recorder(lambda x: np.zeros(x.shape[0]))
    res = minimize(rec, -np.ones(3), np.ones(3), config, rng=14)
    assert res.n_iter == config.patience < config.max_iter
    _check_result(res, config, 3)
    assert len(rec.batches) == res.n_iter + 1


def test_tol_zero_runs_all_iterations() -> None:
    config = PSOConfig(max_iter=12, tol=0.0)
    res = minimize(lambda x: np.zeros(x.shape[0]), -np.ones(3), np.ones(3), config, rng=15)
    assert res.n_iter == 12
    _check_result(res, config, 3)


def test_max_iter_zero_only_evaluates_initial_swarm() -> None:
    config = PSOConfig(n_particles=8, max_iter=0)
    res = minimize(_sphere(np.zeros(2)), [-1.0, -1.0], [1.0, 1.0], config, rng=16)
    assert res.n_iter == 0 and res.n_evals == 8
    _check_result(res, config, 2)


def test_objective_gets_read_only_positions() -> None:
    def vandal(x: np.ndarray) -> np.ndarray:
        x[:] = 0.0
        return np.zeros(x.shape[0])

    with pytest.raises(ValueError, match="read-only"):
        minimize(vandal, [-1.0], [1.0], PSOConfig(max_iter=1), rng=0)


# --------------------------------------------------------------------------------------------
# non-finite values


def test_non_finite_values_are_never_best() -> None:
    def f(x: np.ndarray) -> np.ndarray:
        out = np.sum(x**2, axis=1)
        out[x[:, 0] < 0.1] = np.nan  # infeasible half-box, including the unconstrained optimum
        out[x[:, 1] < -0.5] = -np.inf  # -inf must not win either
        return out

    res = minimize(f, [-1.0, -1.0], [1.0, 1.0], PSOConfig(max_iter=100, tol=0.0), rng=17)
    assert np.isfinite(res.fun) and np.all(np.isfinite(res.history))
    np.testing.assert_allclose(res.x, [0.1, 0.0], atol=1e-4)


def test_maximize_treats_minus_inf_as_worst() -> None:
    def log_density(x: np.ndarray) -> np.ndarray:
        out = -np.sum(x**2, axis=1)
        out[x[:, 0] > 0.5] = -np.inf
        return out

    config = PSOConfig(max_iter=80, tol=0.0)
    res = maximize(log_density, [-1.0, -1.0], [1.0, 1.0], config, rng=18)
    assert np.isfinite(res.fun)
    np.testing.assert_allclose(res.x, [0.0, 0.0], atol=1e-4)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_all_non_finite_at_init_raises(bad: float) -> None:
    with pytest.raises(InvalidArgumentError, match="no finite value"):
        minimize(lambda x: np.full(x.shape[0], bad), [-1.0], [1.0], rng=0)


# --------------------------------------------------------------------------------------------
# bad arguments


def _ok(x: np.ndarray) -> np.ndarray:
    return np.sum(x**2, axis=1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lower": [1.0, 0.0], "upper": [0.0, 1.0]}, "lower > upper"),
        ({"lower": [0.0, 0.0], "upper": [1.0, 1.0, 1.0]}, "same shape"),
        ({"lower": [[0.0]], "upper": [[1.0]]}, r"shape \(D,\)"),
        ({"lower": [], "upper": []}, "D >= 1"),
        ({"lower": [0.0, -np.inf], "upper": [1.0, 1.0]}, "finite box"),
        ({"lower": ["a"], "upper": [1.0]}, "numeric"),
        ({"x0": np.zeros(3)}, r"x0 must have shape \(2,\)"),
        ({"x0": np.zeros((33, 2))}, "fewer seeds"),
        ({"x0": [np.nan, 0.0]}, "x0 contains NaN"),
        ({"objective": lambda x: np.sum(x**2, axis=1, keepdims=True)}, r"values \(P,\)"),
        ({"objective": lambda x: 0.0}, r"values \(P,\)"),
        ({"objective": lambda x: np.zeros(x.shape[0] - 1)}, r"values \(P,\)"),
        ({"objective": lambda x: ["a"] * x.shape[0]}, "numeric array"),
        ({"objective": "sphere"}, "callable"),
        ({"project": lambda x: x[:, :1]}, "same shape"),
        ({"project": 3}, "project must be None or callable"),
        ({"rng": 1.5}, "rng must be"),
        ({"config": {"n_particles": 8}}, "PSOConfig"),
    ],
)
def test_bad_arguments_raise(kwargs: dict, match: str) -> None:
    call = {"objective": _ok, "lower": [-1.0, -1.0], "upper": [1.0, 1.0], "rng": 0} | kwargs
    with pytest.raises(InvalidArgumentError, match=match):
        minimize(**call)


def test_maximize_checks_objective_shape() -> None:
    with pytest.raises(InvalidArgumentError, match=r"values \(P,\)"):
        maximize(lambda x: np.zeros((x.shape[0], 1)), [-1.0], [1.0], rng=0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_particles": 1},
        {"n_particles": 8.0},
        {"n_particles": True},
        {"max_iter": -1},
        {"patience": 0},
        {"inertia": 1.0},
        {"inertia": -0.1},
        {"cognitive": -1.0},
        {"social": np.nan},
        {"tol": -1e-3},
        {"velocity_clamp": 0.0},
        {"velocity_clamp": np.inf},
    ],
)
def test_bad_config_raises(kwargs: dict) -> None:
    with pytest.raises(InvalidArgumentError, match="PSOConfig"):
        PSOConfig(**kwargs)


def test_config_is_frozen_with_paper_defaults() -> None:
    config = PSOConfig()
    assert (config.n_particles, config.max_iter, config.patience) == (32, 30, 5)
    assert (config.inertia, config.cognitive, config.social) == (0.72, 1.49, 1.49)
    with pytest.raises(AttributeError):
        config.n_particles = 4  # type: ignore[misc]
