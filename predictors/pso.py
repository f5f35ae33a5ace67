"""Vectorised global-best particle swarm optimisation (PSO) in a box.

Hand-written because pyswarms is unmaintained since 2021 and scipy.optimize has no PSO.

The paper uses PSO (its ref. [15], Kennedy and Eberhart, 1995) twice: to find the argmax of the
conditional kernel density of the next pose, eq. (8) (:func:`maximize`), and to minimise the
kinematic-optimisation cost over a 7-D pose correction, eq. (9) (:func:`minimize`).

The objective is batched, ``(P, D) -> (P,)``: one call scores the whole swarm, so the only Python
loop is over iterations. One call costs ``n_particles * (n_iter + 1)`` objective rows; the swarm
state lives in a few buffers allocated once per call, and an iteration runs about 25 small
NumPy operations, so the optimiser's own overhead is tens of microseconds per iteration.

Update rule (per particle ``i``, per coordinate, ``r1, r2 ~ U(0, 1)`` drawn afresh)::

    v_i <- w v_i + c1 r1 (p_i - x_i) + c2 r2 (g - x_i)      # p_i: personal best, g: global best
    v_i <- clip(v_i, -vmax, vmax),  vmax = velocity_clamp * (upper - lower)
    x_i <- project(reflect(x_i + v_i, lower, upper))
    v_i <- (new x_i) - (old x_i)                            # the step actually taken

Bounds: a particle that leaves the box is mirrored back in off the wall it crossed (then clipped,
which only binds when ``velocity_clamp > 1``), and its velocity becomes the step actually taken,
so it bounces inwards with reduced speed. Clipping onto the wall with zeroed velocity (absorbing
walls) was tried first and rejected: particles pile up exactly on a wall, their personal and
global bests share that coordinate, the pull in it vanishes, and the swarm stalls on the wall
when the optimum lies just inside it. Reflected particles approach a constrained optimum on a
wall arbitrarily closely instead. Every evaluated point lies in ``[lower, upper]`` unless
``project`` moves it out.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from kopt_gym.errors import InvalidArgumentError

__all__ = ["PSOConfig", "PSOResult", "minimize", "maximize"]

Objective = Callable[[np.ndarray], np.ndarray]
"""Batched objective: positions ``(P, D)`` (read-only) -> values ``(P,)``."""

Projection = Callable[[np.ndarray], np.ndarray]
"""Feasibility map applied to positions after each move: ``(P, D) -> (P, D)``."""


@dataclass(frozen=True)
class PSOConfig:
    """Swarm size, stopping rule and update coefficients of :func:`minimize`.

    Arguments:
        n_particles: swarm size ``P`` (>= 2).
        max_iter: most velocity/position updates after the initial evaluation (>= 0; 0 only
            evaluates the initial swarm).
        inertia: ``w`` in ``[0, 1)``. The default 0.72 and ``cognitive = social = 1.49`` are the
            Clerc-Kennedy constriction values (chi = 0.7298, c = chi * 2.05 = 1.4962; Clerc and
            Kennedy, "The particle swarm - explosion, stability, and convergence in a
            multidimensional complex space", IEEE Trans. Evol. Comput. 6(1):58-73, 2002).
        cognitive: ``c1`` >= 0, pull towards the particle's own best position.
        social: ``c2`` >= 0, pull towards the swarm's best position.
        tol: stop when the best value improves by less than ``tol`` (absolute, in objective
            units) for ``patience`` consecutive iterations; ``tol = 0`` disables early stopping.
        patience: number of consecutive stalled iterations that end the run (>= 1).
        velocity_clamp: largest speed per coordinate and iteration, as a fraction of the box
            width in that coordinate (> 0).
    """

    n_particles: int = 32
    max_iter: int = 30
    inertia: float = 0.72
    cognitive: float = 1.49
    social: float = 1.49
    tol: float = 1e-8
    patience: int = 5
    velocity_clamp: float = 0.5

    def __post_init__(self) -> None:
        for name, low in (("n_particles", 2), ("max_iter", 0), ("patience", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
                raise InvalidArgumentError(
                    f"PSOConfig.{name} must be an integer >= {low}, got {value!r}"
                )
        for name in ("inertia", "cognitive", "social", "tol", "velocity_clamp"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, numbers.Real)
                or not np.isfinite(value)
                or value < 0.0
            ):
                raise InvalidArgumentError(
                    f"PSOConfig.{name} must be a finite number >= 0, got {value!r}"
                )
        if self.inertia >= 1.0:
            raise InvalidArgumentError(
                f"PSOConfig.inertia must be < 1 or velocities never decay, got {self.inertia!r}; "
                "use the default 0.72"
            )
        if self.velocity_clamp == 0.0:
            raise InvalidArgumentError(
                "PSOConfig.velocity_clamp must be > 0 (0 freezes the swarm); use e.g. 0.5"
            )


class PSOResult(NamedTuple):
    """Outcome of one PSO run.

    Attributes:
        x: best position found ``(D,)``.
        fun: objective value at ``x``.
        n_iter: iterations run (<= ``max_iter``; fewer when the tolerance stop fired).
        n_evals: objective rows evaluated, ``n_particles * (n_iter + 1)``.
        history: best value after the initial evaluation and after each iteration
            ``(n_iter + 1,)``; non-increasing for :func:`minimize`, non-decreasing for
            :func:`maximize`.
    """

    x: np.ndarray
    fun: float
    n_iter: int
    n_evals: int
    history: np.ndarray


# --------------------------------------------------------------------------------------------
# validation helpers


def _bounds(lower, upper) -> tuple[np.ndarray, np.ndarray]:
    arrays = []
    for name, value in (("lower", lower), ("upper", upper)):
        try:
            arr = np.array(value, dtype=np.float64)  # a copy: the caller's array is never kept
        except (TypeError, ValueError) as exc:
            raise InvalidArgumentError(
                f"{name} must be a numeric array of shape (D,), got {type(value)!r}"
            ) from exc
        if arr.ndim != 1 or arr.size == 0:
            raise InvalidArgumentError(f"{name} must have shape (D,) with D >= 1, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InvalidArgumentError(
                f"{name} contains NaN or infinite values; PSO needs a finite box to sample from"
            )
        arrays.append(arr)
    lo, hi = arrays
    if lo.shape != hi.shape:
        raise InvalidArgumentError(
            f"lower and upper must have the same shape (D,), got {lo.shape} and {hi.shape}"
        )
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        raise InvalidArgumentError(
            f"lower > upper in coordinates {bad.tolist()}; swap them or fix the box "
            "(lower == upper is allowed and fixes that coordinate)"
        )
    return lo, hi


def _seeds(x0, n_dim: int, n_particles: int) -> np.ndarray:
    try:
        arr = np.asarray(x0, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(
            f"x0 must be a numeric array of shape (D,) or (M, D), got {type(x0)!r}"
        ) from exc
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != n_dim:
        raise InvalidArgumentError(
            f"x0 must have shape ({n_dim},) or (M, {n_dim}) to match lower/upper, "
            f"got {np.shape(x0)}"
        )
    if arr.shape[0] > n_particles:
        raise InvalidArgumentError(
            f"x0 has {arr.shape[0]} seed particles but the swarm has only {n_particles}; "
            "pass fewer seeds or raise PSOConfig.n_particles"
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidArgumentError("x0 contains NaN or infinite values; pass finite positions")
    return arr


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise InvalidArgumentError(
        f"rng must be None, an int seed or a np.random.Generator, got {rng!r}"
    )


def _values(out, n_particles: int) -> np.ndarray:
    try:
        f = np.asarray(out, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(
            f"objective must return a numeric array of shape ({n_particles},), got {type(out)!r}"
        ) from exc
    if f.shape != (n_particles,):
        raise InvalidArgumentError(
            f"objective must map positions (P, D) to values (P,) = ({n_particles},), "
            f"got shape {f.shape}; return one value per row"
        )
    return f


def _project(project: Projection, x: np.ndarray) -> None:
    """Apply ``project`` to the buffer ``x`` ``(P, D)`` in place."""
    out = project(x)
    if out is x:
        return
    out = np.asarray(out, dtype=np.float64)
    if out.shape != x.shape:
        raise InvalidArgumentError(
            f"project must map positions {x.shape} to the same shape, got {out.shape}"
        )
    x[...] = out


# --------------------------------------------------------------------------------------------
# optimiser


def minimize(
    objective: Objective,
    lower: ArrayLike,
    upper: ArrayLike,
    config: PSOConfig = PSOConfig(),  # noqa: B008 - frozen, so a shared default is safe
    rng: np.random.Generator | int | None = None,
    x0: ArrayLike | None = None,
    project: Projection | None = None,
) -> PSOResult:
    """Minimise a batched objective over the box ``[lower, upper]`` with global-best PSO.

    Arguments:
        objective: ``(P, D) -> (P,)``, ``P = config.n_particles``. It gets a read-only array
            and must not keep it (the buffer is reused). NaN and +-inf values are treated as
            +inf (never a best); a run whose initial swarm has no finite value raises.
        lower, upper: box bounds ``(D,)``, finite, ``lower <= upper`` (equal fixes a
            coordinate). Units are the objective's (e.g. m and quaternion units for eq. (9)).
        config: swarm size, stopping rule and coefficients, see :class:`PSOConfig`.
        rng: a Generator or an int seed; a given seed gives an identical result.
        x0: ``(D,)`` or ``(M, D)`` positions (``M <= P``) placed in the initial swarm, e.g. the
            previous solution or the predictor's output; clipped into the box. The other
            particles start uniformly in the box. The result is never worse than the best
            (projected) seed.
        project: ``(P, D) -> (P, D)`` applied to positions once they are inside the box, both
            to the initial swarm and after each move (e.g. renormalising a quaternion block). It
            may modify its argument in place and return it. Its output is evaluated as is, so it
            must keep points inside the box if the objective relies on that.

    Returns:
        :class:`PSOResult` with the best position, its value, iterations, evaluations and the
        best value per iteration.
    """
    if not callable(objective):
        raise InvalidArgumentError(f"objective must be callable (P, D) -> (P,), got {objective!r}")
    if project is not None and not callable(project):
        raise InvalidArgumentError(f"project must be None or callable, got {project!r}")
    if not isinstance(config, PSOConfig):
        raise InvalidArgumentError(f"config must be a PSOConfig, got {type(config)!r}")
    lo, hi = _bounds(lower, upper)
    gen = _rng(rng)
    n_part, n_dim = config.n_particles, lo.size
    seeds = None if x0 is None else _seeds(x0, n_dim, n_part)

    # Buffers, allocated once. Two position buffers are swapped each iteration, and each has a
    # read-only view for the objective so a buggy objective cannot corrupt the swarm.
    pos = np.empty((2, n_part, n_dim))  # current / next positions
    pos_ro = pos.view()
    pos_ro.flags.writeable = False
    attract = np.empty((2, n_part, n_dim))  # [personal bests, global best repeated]
    best_x = attract[0]  # (P, D) personal best positions
    diff = np.empty((2, n_part, n_dim))  # attractors - x, then scaled by c * r
    rand = np.empty((2, n_part, n_dim))
    step = np.empty((n_part, n_dim))  # scratch for the wall reflection
    coef = np.array([config.cognitive, config.social])[:, None, None]  # (2, 1, 1)
    vmax = config.velocity_clamp * (hi - lo)  # (D,)
    neg_vmax = -vmax
    finite = np.empty(n_part, dtype=bool)
    improved = np.empty(n_part, dtype=bool)
    improved_col = improved[:, None]  # (P, 1) view for row-wise copies
    history = np.empty(config.max_iter + 1)

    # Initial swarm: uniform in the box, seeds in the first rows, all passed through project.
    cur = 0
    x = pos[cur]
    gen.random(out=x)
    x *= hi - lo
    x += lo
    if seeds is not None:
        np.clip(seeds, lo, hi, out=x[: seeds.shape[0]])
    if project is not None:
        _project(project, x)
    vel = gen.uniform(neg_vmax, vmax, size=(n_part, n_dim))  # (P, D)

    f = _values(objective(pos_ro[cur]), n_part)
    np.isfinite(f, out=finite)
    if not finite.any():
        raise InvalidArgumentError(
            f"objective returned no finite value for any of the {n_part} initial particles; "
            "check it inside [lower, upper], narrow the box or pass a feasible x0"
        )
    best_f = np.where(finite, f, np.inf)  # (P,) personal best values
    best_x[...] = x
    g = int(best_f.argmin())
    g_f = float(best_f[g])
    attract[1] = x[g]
    history[0] = g_f

    stall = 0
    n_iter = 0
    for it in range(1, config.max_iter + 1):
        # Velocity: w v + c1 r1 (p - x) + c2 r2 (g - x), both pulls in one (2, P, D) pass.
        gen.random(out=rand)
        rand *= coef
        np.subtract(attract, x, out=diff)
        diff *= rand
        vel *= config.inertia
        vel += diff[0]
        vel += diff[1]
        np.minimum(vel, vmax, out=vel)
        np.maximum(vel, neg_vmax, out=vel)

        # Position: move, reflect into the box, project; velocity becomes the step taken.
        nxt = 1 - cur
        x_new = pos[nxt]
        np.add(x, vel, out=x_new)
        np.subtract(x_new, lo, out=step)  # reflect off the lower wall: lo + |x - lo|
        np.abs(step, out=step)
        np.add(lo, step, out=x_new)
        np.subtract(hi, x_new, out=step)  # and off the upper wall: hi - |hi - x|
        np.abs(step, out=step)
        np.subtract(hi, step, out=x_new)
        np.minimum(x_new, hi, out=x_new)  # only binds when velocity_clamp > 1 or by rounding
        np.maximum(x_new, lo, out=x_new)
        if project is not None:
            _project(project, x_new)
        np.subtract(x_new, x, out=vel)
        cur, x = nxt, x_new

        # Bests: only finite values can improve (NaN compares False; -inf is excluded).
        f = _values(objective(pos_ro[cur]), n_part)
        np.isfinite(f, out=finite)
        np.less(f, best_f, out=improved)
        improved &= finite
        np.copyto(best_f, f, where=improved)
        np.copyto(best_x, x, where=improved_col)
        g = int(best_f.argmin())
        new_g_f = float(best_f[g])
        if new_g_f < g_f:
            attract[1] = best_x[g]
        stall = stall + 1 if g_f - new_g_f < config.tol else 0
        g_f = new_g_f
        history[it] = g_f
        n_iter = it
        if stall >= config.patience:
            break

    return PSOResult(
        x=attract[1, 0].copy(),
        fun=g_f,
        n_iter=n_iter,
        n_evals=n_part * (n_iter + 1),
        history=history[: n_iter + 1].copy(),
    )


def maximize(
    objective: Objective,
    lower: ArrayLike,
    upper: ArrayLike,
    config: PSOConfig = PSOConfig(),  # noqa: B008 - frozen, so a shared default is safe
    rng: np.random.Generator | int | None = None,
    x0: ArrayLike | None = None,
    project: Projection | None = None,
) -> PSOResult:
    """Maximise a batched objective, e.g. the conditional density of eq. (8), with PSO.

    Same arguments as :func:`minimize`; NaN and -inf values count as the worst. ``fun`` and
    ``history`` are the objective's own (maximised) values.
    """
    if not callable(objective):
        raise InvalidArgumentError(f"objective must be callable (P, D) -> (P,), got {objective!r}")
    n_part = config.n_particles if isinstance(config, PSOConfig) else 0

    def negated(x: np.ndarray) -> np.ndarray:
        return np.negative(_values(objective(x), n_part))

    res = minimize(negated, lower, upper, config=config, rng=rng, x0=x0, project=project)
    return res._replace(fun=-res.fun, history=np.negative(res.history))
