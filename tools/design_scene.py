"""Measure how demanding a scene is (the numbers quoted in docs/scene.md).

Usage: python tools/design_scene.py [SCENE.toml] [--starts N] [--path-starts N]
       [--path-samples N] [--dynamics] [--sigma NM] [--torque-trials N]

It first prints the arm's reach, the destination's distance from the base and the
obstacles.  For a two-link arm it then reports, for random collision-free starts, the
share from which the straight joint-space path to each inverse-kinematics solution of
the destination collides (and to both), whether both solutions are collision-free, and
how many control steps a planner-guided PD controller needs (a shortest collision-free
grid path in joint space, followed with position commands of at most 0.4 rad per step).
For more links, whose solutions form families, it reports the families within the
limits (the grid of :func:`armrl.tools.scenemake.solution_set`) and the share of each
that is collision-free, and for ``--path-starts`` of the starts the straight paths to 60
sampled collision-free goal configurations.  ``--dynamics`` adds the inverse mass
matrix, the time step that Eq. 7 allows, and how trials under random torques
``N(0, sigma)`` (each joint, each control step) end.
"""

from __future__ import annotations

import argparse
import heapq

import numpy as np

from armrl.model.scene import load_scene
from armrl.sim import BatchSim, sample_starts
from armrl.sim.events import EVENT_NAMES, JOINT_LIMIT
from armrl.tools.report import ik_solutions
from armrl.tools.scenemake import Chain, solution_set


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


def n_link_report(
    sim, rng, starts: np.ndarray, per_start: int = 60, samples: int = 40
) -> tuple[float, float]:
    """Blocked straight paths from each start to ``per_start`` sampled goal configurations
    (``samples`` points a path); returns the share of starts whose paths all collide and
    the mean share of colliding paths."""
    goals = sampled_goal_configurations(sim, rng)
    all_blocked, share = [], []
    for q0 in starts:
        chosen = goals[rng.choice(len(goals), per_start)]
        hit = np.array([straight_path_collides(sim, q0[None], g, samples)[0] for g in chosen])
        all_blocked.append(hit.all())
        share.append(hit.mean())
    print(
        f"{len(goals)} collision-free goal configurations sampled; from "
        f"{np.mean(all_blocked):.1%} of {len(starts)} starts the straight paths to all "
        f"{per_start} sampled ones collide; {np.mean(share):.1%} of such paths collide "
        f"({samples} points a path)"
    )
    return float(np.mean(all_blocked)), float(np.mean(share))


def describe_scene(scene) -> None:
    """The arm's reach, the destination and the obstacles, measured from the first joint."""
    arm, base = scene.arm, scene.arm.base_xy
    inner, outer = arm.reach()
    goal = np.asarray(scene.goal)
    r = float(np.linalg.norm(goal - base))
    print(
        f"{arm.n_joints} joints, limits {np.round(arm.upper, 3).tolist()} rad; reach "
        f"{inner:.3f} to {outer:.3f} m; destination {goal.tolist()} at {r:.3f} m "
        f"({(r - inner) / (outer - inner):.2f} of the annulus), tolerance "
        f"{scene.config.goal.tolerance} m"
    )
    for o in scene.obstacles:
        c = np.asarray(o.center)
        shape = f"radius {o.radius}" if o.kind == "circle" else f"size {list(o.size)}"
        print(
            f"  obstacle {o.name}: {o.kind} at {c.tolist()}, {shape}, centre "
            f"{np.linalg.norm(c - base):.3f} m from the base, "
            f"{np.linalg.norm(c - goal):.3f} m from the destination"
        )


def families(q: np.ndarray, radius: float) -> np.ndarray:
    """Connected components of the points ``q`` ``(K, n)`` joined within ``radius``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(q).query_pairs(radius, output_type="ndarray").reshape(-1, 2)
    ones = np.ones(len(pairs))
    adj = coo_matrix((ones, (pairs[:, 0], pairs[:, 1])), shape=(len(q), len(q)))
    return connected_components(adj, directed=False)[1]


def solution_families(sim, cells: int = 100_000, keep: int = 20_000) -> None:
    """The destination's solution families within the limits (the exact grid of
    :func:`armrl.tools.scenemake.solution_set`), the share of each that is
    collision-free, and into how many families the collision-free ones fall when grid
    points within a radius are joined.  The last count holds only at a radius where all
    solutions joined so give the grid's own count: on a coarse grid (five links: 46
    points per free angle) no radius joins the grid's two sheets, which meet only where
    the two longest links align, and the counts are too high."""
    chain = Chain.from_arm(sim.arm, 1.0, 1.0)
    q, label = solution_set(chain, np.asarray(sim.scene.goal, float), cells)
    q, label = q[label >= 0], label[label >= 0]
    sizes = np.bincount(label)
    big = [b for b in np.argsort(-sizes) if sizes[b] >= 0.01 * sizes.sum()]
    free = ~sim.in_collision(q)
    parts = [f"{sizes[b]} ({free[label == b].mean():.1%} free)" for b in big]
    print(
        f"{len(q)} grid solutions within the limits in {len(big)} families of at least 1 %: "
        + ", ".join(parts)
    )
    sub = np.random.default_rng(0).permutation(len(q))[: 4 * keep]
    for radius in (0.2, 0.3, 0.4, 0.5):
        pick = sub[free[sub]][:keep]
        lab = families(q[pick], radius)
        s = np.bincount(lab)
        s = np.sort(s[s >= 0.01 * len(pick)])[::-1]
        whole = families(q[sub[:keep]], radius)
        w = np.bincount(whole)
        print(
            f"  joined within {radius} rad ({keep} points each): all solutions "
            f"{int((w >= 0.01 * keep).sum())} families, the collision-free ones "
            f"{len(s)} families of at least 1 % ({', '.join(str(x) for x in s)})"
        )


def dynamics_report(scene, sigma: float, trials: int, configurations: int = 400) -> None:
    """The inverse mass matrix over random configurations (and the stretched arm), the
    semi-implicit Euler bounds on dt for Eq. 7's gains, and how ``trials`` trials under
    random torques ``N(0, sigma)`` from random collision-free starts end."""
    import pinocchio as pin

    arm, rng = scene.arm, np.random.default_rng(1)
    data = arm.model.createData()
    qs = np.vstack(
        [np.zeros(arm.n_joints), rng.uniform(arm.lower, arm.upper, (configurations, arm.n_joints))]
    )
    diag, eig = [], []
    for x in qs:
        m = pin.crba(arm.model, data, x)
        inv = np.linalg.inv(np.triu(m) + np.triu(m, 1).T)
        diag.append(np.diag(inv))
        eig.append(np.linalg.eigvalsh(inv)[[0, -1]])
    diag, eig = np.array(diag), np.array(eig)
    k1, k2, dt = scene.config.pd.k1, scene.config.pd.k2, scene.config.sim.dt
    mu_max, mu_min = eig[:, 1].max(), eig[:, 0].min()
    w2, c = k1 * mu_max, k2 * mu_max
    damped = (np.sqrt(c * c + 4 * w2) - c) / w2
    print(
        f"M^-1 diagonal, mean of {len(qs)} configurations: {np.round(diag.mean(0), 1).tolist()} "
        f"1/(kg m^2); eigenvalues {mu_min:.3f} to {mu_max:.1f} (largest at the stretched arm: "
        f"{bool(np.argmax(eig[:, 1]) == 0)}); Eq. 7 (k1 {k1}, k2 {k2}) stable for dt < "
        f"{damped:.5f} s (undamped {2 / np.sqrt(w2):.5f} s), the scene's dt {dt}"
    )
    hold = BatchSim(scene, batch=1, mode="position")
    stretched = np.zeros((64, arm.n_joints))
    stretched[:, 0] = np.linspace(arm.lower[0] + 0.1, arm.upper[0] - 0.1, 64)
    q0 = stretched[np.flatnonzero(~hold.in_collision(stretched))[0]]  # clear of obstacles
    hold.set_state(np.arange(1), q0[None], np.full((1, arm.n_joints), 0.1))
    fastest, events = 0.0, set()
    for _ in range(20):
        events.add(int(hold.step(np.zeros((1, arm.n_joints))).event[0]))
        fastest = max(fastest, float(np.abs(hold.dq).max()))
    print(
        f"Eq. 7 holding the stretched arm (joint 1 at {q0[0]:.3f} rad, 0.1 rad/s on every "
        f"joint, zero commands, 20 control steps): fastest joint {fastest:.3f} rad/s, at the "
        f"end {float(np.abs(hold.dq).max()):.3f} rad/s, events {sorted(events)}"
    )
    sim = BatchSim(scene, batch=trials, mode="torque")
    sim.set_state(np.arange(trials), sample_starts(sim, np.random.default_rng(2), trials))
    event = np.zeros(trials, dtype=int)
    joint = np.full(trials, -1)
    steps = np.zeros(trials, dtype=int)
    for t in range(scene.config.sim.max_steps):
        out = sim.step(rng.normal(0.0, sigma, (trials, arm.n_joints)))
        new = (event == 0) & (out.event != 0)
        event[new], joint[new], steps[new] = out.event[new], out.hit_joint[new], t + 1
        if (event != 0).all():
            break
    counts = {EVENT_NAMES[e]: int((event == e).sum()) for e in np.unique(event) if e}
    limit = event == JOINT_LIMIT
    per_joint = [int((limit & (joint == j)).sum()) for j in range(arm.n_joints)]
    print(
        f"random torques N(0, {sigma} Nm), {trials} trials of at most "
        f"{scene.config.sim.max_steps} steps: {counts}; at the limit of joint 1..n: "
        f"{per_joint}; mean steps to a joint limit "
        f"{steps[limit].mean() if limit.any() else float('nan'):.1f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", nargs="?")
    ap.add_argument("--starts", type=int, default=2000)
    ap.add_argument("--path-starts", type=int, default=300, help="starts for n > 2 links")
    ap.add_argument("--path-samples", type=int, default=40, help="points a path, n > 2")
    ap.add_argument("--dynamics", action="store_true", help="M^-1, dt bound, random torques")
    ap.add_argument("--sigma", type=float, default=0.5, help="random torque (Nm)")
    ap.add_argument("--torque-trials", type=int, default=300)
    args = ap.parse_args()
    scene = load_scene(args.scene)
    sim = BatchSim(scene, batch=1)
    rng = np.random.default_rng(0)
    starts = sample_starts(sim, rng, args.starts)
    describe_scene(scene)
    if args.dynamics:
        dynamics_report(scene, args.sigma, args.torque_trials)
    if scene.arm.n_joints != 2:
        solution_families(sim)
        n_link_report(sim, rng, starts[: args.path_starts], samples=args.path_samples)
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
