"""Configurations per second of Handover-v0's planner interfaces (``kopt_gym.envs.handover.arm``).

Batched forward kinematics (``ArmKinematics.forward``, compiled loops) and the batched collision
query (``ArmCollisionChecker.check`` against table, person's hand and the scanned object cloud)
at several batch sizes, against the reference measured in the same run: a Python loop of
``mujoco.mj_kinematics`` on one ``MjData`` reading the tool site (what a planner without the
batch would do). The grasp planner of the next issue needs thousands of configurations per
planning cycle at >= 30 Hz. Prints a markdown table; ``--json`` writes it.

Example:
    python scripts/bench_handover_arm.py --json runs/bench_handover_arm.json
"""

from __future__ import annotations

import os

# One BLAS thread: the query's GEMMs are small, and on a shared 2-core machine OpenBLAS's
# threads contend (measured 2x slower with them); a planner runs one query per core instead.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import kopt_gym  # noqa: E402, F401  (registers the envs)
from kopt_gym.io import atomic_path  # noqa: E402


def _rate(function, batch: int, seconds: float) -> float:
    """Best-of-5 configurations per second of ``function()`` handling ``batch`` of them."""
    function()  # warm up
    best = np.inf
    for _ in range(5):
        calls, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < seconds / 5 or calls == 0:
            function()
            calls += 1
        best = min(best, elapsed / calls)
    return batch / best


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--batches", nargs="+", type=int, default=[100, 1000, 4000, 10000])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--object", default="big_can")
    parser.add_argument("--quick", action="store_true", help="shorter measurements")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    seconds = 0.3 if args.quick else args.seconds

    env = gym.make("kopt_gym/Handover-v0", object=args.object).unwrapped
    env.reset(seed=args.seed)
    kinematics = env.arm_kinematics()
    checker = env.collision_checker()  # the scanned cloud, as a planner sees the object
    object_pose = env._object_pose()
    rng = np.random.default_rng(args.seed)
    low, high = kinematics.joint_limits.T

    model, data = env.model, mujoco.MjData(env.model)
    site = env._tool_site
    loop_q = rng.uniform(low, high, (1000, 7))

    def mj_loop():
        out = np.empty((len(loop_q), 3))
        for i, q in enumerate(loop_q):
            data.qpos[:7] = q
            mujoco.mj_kinematics(model, data)
            out[i] = data.site_xpos[site]
        return out

    reference = _rate(mj_loop, len(loop_q), seconds)
    rows = []
    for batch in args.batches:
        q = rng.uniform(low, high, (batch, 7))
        fk = _rate(lambda q=q: kinematics.forward(q, 0.068), batch, seconds)
        tool = _rate(lambda q=q: kinematics.tool_pose(q, 0.068), batch, seconds)
        check = _rate(lambda q=q: checker.check(q, object_pose, 0.068), batch, seconds)
        no_self = _rate(
            lambda q=q: checker.check(q, object_pose, 0.068, self_collision=False), batch, seconds
        )
        rows.append(
            {"batch": batch, "fk_per_s": fk, "tool_per_s": tool, "check_per_s": check,
             "check_no_self_per_s": no_self}
        )  # fmt: skip

    print(f"reference: mj_kinematics loop {reference:,.0f} configurations/s "
          f"(cloud of {len(checker.object_points)} points, {len(checker.spheres.radius)} link "
          f"spheres, {len(checker._pair_a)} self-collision sphere pairs)\n")  # fmt: skip
    print("| batch | FK configs/s | x loop | tool pose only configs/s | collision query "
          "configs/s | x loop | query ms per 3000 | query without self-collision configs/s |\n"
          "|---|---|---|---|---|---|---|---|")  # fmt: skip
    for r in rows:
        print(f"| {r['batch']} | {r['fk_per_s']:,.0f} | {r['fk_per_s'] / reference:.1f} | "
              f"{r['tool_per_s']:,.0f} | {r['check_per_s']:,.0f} | "
              f"{r['check_per_s'] / reference:.2f} | {3000 / r['check_per_s'] * 1000:.1f} | "
              f"{r['check_no_self_per_s']:,.0f} |")  # fmt: skip
    report = {
        "reference_mj_kinematics_loop_per_s": reference,
        "rows": rows,
        "object": args.object,
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
    }
    if args.json is not None:
        with atomic_path(args.json, suffix=".json") as tmp:
            tmp.write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    return report


if __name__ == "__main__":
    main()
