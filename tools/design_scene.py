"""Measure how demanding a two-link scene is (the numbers quoted in docs/scene.md).

Usage: python tools/design_scene.py [SCENE.toml] [--starts N]

For random collision-free starts it reports the share from which the straight
joint-space path to each inverse-kinematics solution of the destination collides
(and to both), whether both solutions are collision-free, and how many control
steps a planner-guided PD controller needs (a shortest collision-free grid path
in joint space, followed with position commands of at most 0.4 rad per step).
"""

from __future__ import annotations

import argparse
import heapq

import numpy as np

from armrl.model.scene import load_scene
from armrl.sim import BatchSim, sample_starts
from armrl.tools.report import ik_solutions


def straight_path_collides(sim, q0: np.ndarray, q1: np.ndarray, samples: int = 60) -> np.ndarray:
    """For starts ``q0 (K, n)``: does the straight joint path to ``q1`` touch anything?"""
    s = np.linspace(0, 1, samples)
    path = q0[:, None, :] + s[None, :, None] * (q1 - q0)[:, None, :]
    hit = sim.in_collision(path.reshape(-1, q0.shape[1])).reshape(len(q0), samples)
    return hit.any(axis=1)


def grid_planner(sim, res: int = 90):
    """Free-space grid of joint space and a Dijkstra distance-to-goal field over it."""
    arm = sim.arm
    g1 = np.linspace(arm.lower[0], arm.upper[0], res)
    g2 = np.linspace(arm.lower[1], arm.upper[1], res)
    grid = np.stack(np.meshgrid(g1, g2, indexing="ij"), -1).reshape(-1, 2)
    free = ~sim.in_collision(grid)
    ee = arm.end_effector(grid)
    goal = np.linalg.norm(ee - sim.scene.goal, axis=1) <= sim.scene.config.goal.tolerance
    dist = np.full(res * res, np.inf)
    heap = [(0.0, int(i)) for i in np.flatnonzero(goal & free)]
    for _, i in heap:
        dist[i] = 0.0
    heapq.heapify(heap)
    step = np.array([g1[1] - g1[0], g2[1] - g2[0]])
    while heap:
        d, i = heapq.heappop(heap)
        if d > dist[i]:
            continue
        a, b = divmod(i, res)
        for da in (-1, 0, 1):
            for db in (-1, 0, 1):
                na, nb = a + da, b + db
                if (da or db) and 0 <= na < res and 0 <= nb < res:
                    j = na * res + nb
                    nd = d + float(np.hypot(da * step[0], db * step[1]))
                    if free[j] and nd < dist[j]:
                        dist[j] = nd
                        heapq.heappush(heap, (nd, j))
    return grid, dist.reshape(res, res), (g1, g2)


def guided_steps(sim, starts, field, max_steps=100) -> np.ndarray:
    """Control steps a PD controller needs when it follows the distance field downhill."""
    grid, dist, (g1, g2) = field
    res = len(g1)
    sim.set_state(np.arange(len(starts)), starts)
    steps = np.full(len(starts), max_steps + 1)
    done = np.zeros(len(starts), bool)
    for t in range(max_steps):
        ia = np.clip(np.rint((sim.q[:, 0] - g1[0]) / (g1[1] - g1[0])).astype(int), 0, res - 1)
        ib = np.clip(np.rint((sim.q[:, 1] - g2[0]) / (g2[1] - g2[0])).astype(int), 0, res - 1)
        best = np.zeros((len(starts), 2))
        for k in range(len(starts)):
            a, b = ia[k], ib[k]
            win = dist[max(a - 4, 0) : a + 5, max(b - 4, 0) : b + 5]
            wa, wb = np.unravel_index(np.argmin(win), win.shape)
            target = np.array([g1[max(a - 4, 0) + wa], g2[max(b - 4, 0) + wb]])
            best[k] = np.clip(target - sim.q[k], -0.4, 0.4) * 0.5
        res_ = sim.step(best)
        newly = ~done & (res_.event == 1)
        steps[newly] = t + 1
        done |= res_.event != 0
    return steps


def sampled_goal_configurations(sim, rng, samples: int = 400_000, within: float = 0.03):
    """Collision-free configurations with the end effector within ``within`` m of the goal
    (for arms of any number of links, where the solutions form a family)."""
    arm = sim.arm
    q = rng.uniform(arm.lower, arm.upper, (samples, arm.n_joints))
    near = np.linalg.norm(arm.end_effector(q) - sim.scene.goal, axis=1) < within
    q = q[near]
    return q[~sim.in_collision(q)]


def n_link_report(sim, rng, starts: np.ndarray, per_start: int = 60) -> None:
    """Blocked straight paths from each start to ``per_start`` sampled goal configurations."""
    goals = sampled_goal_configurations(sim, rng)
    all_blocked, share = [], []
    for q0 in starts:
        chosen = goals[rng.choice(len(goals), per_start)]
        hit = np.array([straight_path_collides(sim, q0[None], g, 40)[0] for g in chosen])
        all_blocked.append(hit.all())
        share.append(hit.mean())
    print(
        f"{len(goals)} collision-free goal configurations sampled; from "
        f"{np.mean(all_blocked):.1%} of {len(starts)} starts the straight paths to all "
        f"{per_start} sampled ones collide; {np.mean(share):.1%} of such paths collide"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", nargs="?")
    ap.add_argument("--starts", type=int, default=2000)
    args = ap.parse_args()
    scene = load_scene(args.scene)
    sim = BatchSim(scene, batch=1)
    rng = np.random.default_rng(0)
    starts = sample_starts(sim, rng, args.starts)
    if scene.arm.n_joints != 2:
        n_link_report(sim, rng, starts[:300])
        return
    ik = ik_solutions(scene)
    print(
        "IK solutions (rad):",
        np.round(ik, 3).tolist(),
        "free:",
        (~sim.in_collision(ik)).tolist(),
        "end effector:",
        np.round(scene.arm.end_effector(ik), 4).tolist(),
    )
    c1 = straight_path_collides(sim, starts, ik[0])
    c2 = straight_path_collides(sim, starts, ik[1])
    print(
        f"straight path collides: to IK1 {c1.mean():.1%}, to IK2 {c2.mean():.1%}, "
        f"to both {(c1 & c2).mean():.1%} of {len(starts)} random free starts"
    )
    field = grid_planner(sim)
    k = min(200, len(starts))
    gsim = BatchSim(scene, batch=k, mode="position")
    steps = guided_steps(gsim, starts[:k], field)
    ok = steps <= 100
    print(
        f"planner-guided PD: reached {ok.mean():.1%} of {k} starts, control steps "
        f"median {np.median(steps[ok]):.0f}, mean {steps[ok].mean():.1f}, "
        f"90th percentile {np.percentile(steps[ok], 90):.0f}"
    )


if __name__ == "__main__":
    main()
