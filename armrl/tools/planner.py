"""A planner-guided reference for the steps per trial (issue 15).

For the starts an evaluation draws, :func:`reference` plans the shortest collision-free
joint-space path to the destination with a probabilistic roadmap (PRM), smooths it by
shortcuts, and follows it through the scene's PD controller (position commands, Eq. 7)
in a :class:`~armrl.sim.batch.BatchSim`, every start a lane, counting the control steps
until the goal event.  The learners' steps per trial are to be held against it.

The pieces
----------
:func:`evaluation_starts`
    The starts lane ``lane`` of :func:`armrl.train.trainer.evaluate` meets, in order.
:func:`goal_configurations`
    Free configurations with the tip within the goal tolerance: random inverse
    kinematics (damped least squares from random configurations onto random points of
    the goal disc), the free ones kept.
:class:`Roadmap`
    Free samples and goal configurations joined to their ``k`` nearest neighbours by
    straight joint-space edges checked densely (:func:`segments_free`), with every node's
    cost to go (Dijkstra from all goal nodes at once).
:func:`plan`
    Each start joined to the roadmap, its path read off, then shortened by greedy
    shortcuts (:func:`shortcut`).
:func:`execute`
    The paths followed through the PD controller, all lanes at once.

The metric is the max-norm over the joints, ``|dq|_inf``: a position command moves
every joint by at most ``max_delta`` per control step, so the joint with the farthest
to go sets the time a straight segment takes.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np

from armrl.model.arm import Arm
from armrl.model.scene import Scene
from armrl.sim import BatchSim, StartSampler
from armrl.sim.events import EVENT_NAMES, GOAL, NONE
from armrl.sim.starts import SCREEN_BAND
from armrl.train.trainer import evaluation_rng

CHUNK = 200_000  # configurations per batched collision call
CLEARANCE = 0.03  # m: the planned paths keep this far from the obstacles


def evaluation_starts(scene: Scene, count: int, seed: int = 12345, lane: int = 0) -> np.ndarray:
    """The first ``count`` starts ``(count, n)`` that lane ``lane`` of
    :func:`armrl.train.trainer.evaluate` (with ``seed``) meets, in order.

    They are drawn as ``evaluate`` draws them: a :class:`~armrl.sim.starts.StartSampler`
    whose lane takes :func:`~armrl.train.trainer.evaluation_rng`.  A lane's starts depend
    on its own generator alone, so one lane reproduces lane ``lane`` of any batch.
    """
    sim = BatchSim(scene, 1)
    sampler = StartSampler(sim, [evaluation_rng(seed, lane)])
    out = np.empty((count, sim.n))
    for i in range(count):
        sampler.reset(np.zeros(1, dtype=np.int64))
        out[i] = sim.q[0]
    return out


def joint_step(arm: Arm, resolution: float) -> float:
    """The largest joint-space step ``|dq|_inf`` (rad) that moves no point of any collision
    cylinder farther than ``resolution`` (m).

    A point of a cylinder on joint ``k`` lies at most ``R_jk = sum_{j<=i<k} l_i + e_c`` from
    joint ``j``'s axis (``l_i``: the distance of joint ``i + 1`` from joint ``i``, ``e_c``:
    the farther end of the cylinder's axis from joint ``k`` plus its radius), and moves by
    at most ``sum_j R_j |dq_j| <= |dq|_inf sum_j R_j`` (``R_j``: the largest ``R_jk``).
    """
    _, pos = arm.joint_frames(np.zeros(arm.n_joints))
    tip = arm.end_effector(np.zeros(arm.n_joints))
    n = arm.n_joints
    link = [float(np.linalg.norm(pos[i + 1] - pos[i])) for i in range(n - 1)] + [0.0]
    ext = np.zeros(n)  # farthest cylinder point from its own joint
    for c in arm.cylinders:
        ends = max(np.linalg.norm(c.start), np.linalg.norm(c.end))
        ext[c.joint] = max(ext[c.joint], ends + c.radius)
    if not arm.cylinders:  # the skeleton: joint to joint, on to the tip
        ext[-1] = float(np.linalg.norm(tip - pos[-1, :2]))
    cum = np.concatenate([[0.0], np.cumsum(link)])
    reach = np.array([max(cum[k] - cum[j] + ext[k] for k in range(j, n)) for j in range(n)])
    return resolution / float(reach.sum())


def planning_box(sim: BatchSim) -> tuple[np.ndarray, np.ndarray]:
    """The planning box: the joint limits less the start margin (``[-pi, pi]`` for a joint
    without limits, not wrapped)."""
    arm, margin = sim.arm, sim.scene.config.sim.start_margin
    lo = np.where(arm.continuous, -np.pi, arm.lower + margin)
    hi = np.where(arm.continuous, np.pi, arm.upper - margin)
    return lo, hi


def blocked(sim: BatchSim, q: np.ndarray, clearance: float | np.ndarray = CLEARANCE) -> np.ndarray:
    """Which configurations ``(K, n)`` the planner avoids: outside the planning box
    (:func:`planning_box`), or nearer an obstacle than ``clearance`` (m, one for all or
    one per configuration).

    With the compiled planar model (``sim.stepper``) the exact planar distances answer,
    and coal (:meth:`BatchSim.in_collision`) only for configurations within
    :data:`~armrl.sim.starts.SCREEN_BAND` of contact, as :func:`armrl.sim.starts.valid_starts`
    does; otherwise coal alone (and ``clearance`` is not applied).
    """
    q = np.ascontiguousarray(q, dtype=float)
    lo, hi = planning_box(sim)
    out = np.empty(len(q), dtype=bool)
    clear = np.broadcast_to(np.asarray(clearance, dtype=float), (len(q),))
    for s in range(0, len(q), CHUNK):
        part, c = q[s : s + CHUNK], clear[s : s + CHUNK]
        bad = ((part < lo - 1e-12) | (part > hi + 1e-12)).any(axis=1)
        checker = sim.stepper.checker if sim.stepper is not None else None
        if checker is None or not checker.pairs:
            bad |= sim.in_collision(part)
        else:
            d = checker.distances(part).min(axis=1)
            unsure = ~bad & (d >= c) & (d < SCREEN_BAND)
            bad |= d < c
            if unsure.any():
                bad[unsure] = sim.in_collision(part[unsure])
        out[s : s + CHUNK] = bad
    return out


def clearance_of(sim: BatchSim, q: np.ndarray) -> np.ndarray:
    """The distance (m) of every configuration ``(K, n)`` from the nearest obstacle by the
    planar model, ``inf`` without it or without obstacles."""
    checker = sim.stepper.checker if sim.stepper is not None else None
    if checker is None or not checker.pairs:
        return np.full(len(q), np.inf)
    return checker.distances(np.ascontiguousarray(q, dtype=float)).min(axis=1)


def path_free(sim: BatchSim, path: np.ndarray, step: float) -> bool:
    """Whether a path ``(m, n)`` stays inside the joint limits and clear of the obstacles
    by coal alone (:meth:`BatchSim.in_collision`) at its waypoints and at points no more
    than ``step`` apart (max-norm) along its segments: the check every planned path
    passes."""
    a, b = path[:-1], path[1:]
    counts = np.maximum(1, np.ceil(np.abs(b - a).max(axis=1) / step)).astype(np.int64)
    seg = np.repeat(np.arange(len(a)), counts)
    t = (np.arange(len(seg)) - np.repeat(np.cumsum(counts) - counts, counts)) / counts[seg]
    points = np.concatenate([a[seg] + t[:, None] * (b[seg] - a[seg]), path[-1:]])
    return not sim.in_collision(points).any()


def segments_free(
    sim: BatchSim,
    a: np.ndarray,
    b: np.ndarray,
    step: float,
    clearance: float | np.ndarray = CLEARANCE,
) -> np.ndarray:
    """Which straight joint-space segments ``a[e] -> b[e]`` ``(E, n)`` are free, ``(E,)``:
    checked at both ends and at points no more than ``step`` apart in max-norm."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    counts = np.maximum(1, np.ceil(np.abs(b - a).max(axis=1) / step)).astype(np.int64)
    edge = np.repeat(np.arange(len(a)), counts + 1)
    first = np.repeat(np.cumsum(counts + 1) - (counts + 1), counts + 1)
    t = (np.arange(len(edge)) - first) / counts[edge]
    hit = np.zeros(len(a), dtype=bool)
    clear = np.broadcast_to(np.asarray(clearance, dtype=float), (len(a),))
    for s in range(0, len(edge), CHUNK):
        e, tt = edge[s : s + CHUNK], t[s : s + CHUNK, None]
        bad = blocked(sim, a[e] + tt * (b[e] - a[e]), clear[e])
        hit[e[bad]] = True
    return ~hit


def path_length(path: np.ndarray) -> float:
    """A path's joint-space length: the sum of its segments' max-norms (rad)."""
    return float(np.abs(np.diff(path, axis=0)).max(axis=1).sum()) if len(path) > 1 else 0.0


def goal_configurations(
    sim: BatchSim, rng: np.random.Generator, count: int, fraction: float = 0.6,
    clearance: float = CLEARANCE, iterations: int = 40,
) -> np.ndarray:  # fmt: skip
    """Up to ``count`` free configurations ``(G, n)`` with the tip within ``fraction`` of
    the goal tolerance of the destination, inside the planning box.

    Random configurations are carried onto random points of that disc by damped least
    squares on the tip position (finite-difference Jacobian); the converged, free ones
    inside the box are kept (``count`` at most, from up to eight rounds of ``2 * count``
    draws).
    """
    arm, scene = sim.arm, sim.scene
    lo, hi = planning_box(sim)
    radius = fraction * scene.config.goal.tolerance
    out = np.empty((0, sim.n))
    eps = 1e-6
    for _ in range(8):
        m = 2 * count
        q = rng.uniform(lo, hi, (m, sim.n))
        ang, r = rng.uniform(0, 2 * np.pi, m), radius * np.sqrt(rng.uniform(0, 1, m))
        target = scene.goal + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        for _ in range(iterations):
            tip = arm.end_effector(q)
            jac = np.stack(
                [(arm.end_effector(q + eps * np.eye(sim.n)[j]) - tip) / eps for j in range(sim.n)],
                axis=2,
            )  # (m, 2, n)
            err = target - tip
            jjt = jac @ jac.transpose(0, 2, 1) + 1e-4 * np.eye(2)
            dq = (jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, err[..., None]))[..., 0]
            dq *= np.minimum(1.0, 0.5 / np.maximum(np.abs(dq).max(axis=1), 1e-300))[:, None]
            q = q + dq
        near = np.linalg.norm(arm.end_effector(q) - scene.goal, axis=1) <= radius + 1e-9
        inside = ((q >= lo) & (q <= hi)).all(axis=1)
        q = q[near & inside]
        out = np.concatenate([out, q[~blocked(sim, q, clearance)]])
        if len(out) >= count:
            break
    return out[:count]


def _nearest(a: np.ndarray, b: np.ndarray, k: int, skip_self: bool = False) -> tuple:
    """The ``k`` nearest rows of ``b`` to every row of ``a`` in max-norm: ``(index, dist)``,
    each ``(len(a), k)``, nearest first."""
    k = min(k, len(b) - int(skip_self))
    idx = np.empty((len(a), k), dtype=np.int64)
    dist = np.empty((len(a), k))
    rows = max(1, 4_000_000 // max(len(b) * a.shape[1], 1))
    for s in range(0, len(a), rows):
        d = np.abs(a[s : s + rows, None, :] - b[None, :, :]).max(axis=2)
        if skip_self:
            d[np.arange(len(d)), np.arange(s, s + len(d))] = np.inf
        part = np.argpartition(d, k - 1, axis=1)[:, :k]
        pd = np.take_along_axis(d, part, axis=1)
        order = np.argsort(pd, axis=1)
        idx[s : s + rows] = np.take_along_axis(part, order, axis=1)
        dist[s : s + rows] = np.take_along_axis(pd, order, axis=1)
    return idx, dist


@dataclass
class Roadmap:
    """A PRM of free configurations with every node's cost to go to the goal set.

    Attributes
    ----------
    nodes
        Configurations ``(N, n)``; the first ``goals`` are goal configurations.
    goals
        How many of the nodes are goal configurations.
    cost
        Each node's shortest joint-space length to a goal node (``inf``: none reachable).
    succ
        The next node on that path (-1 at a goal node or where none is reachable).
    edges
        The free edges ``(E, 2)`` (node indices).
    """

    nodes: np.ndarray
    goals: int
    cost: np.ndarray
    succ: np.ndarray
    edges: np.ndarray

    @classmethod
    def build(
        cls, sim: BatchSim, rng: np.random.Generator, samples: int, goals: int, k: int,
        step: float, clearance: float = CLEARANCE,
    ) -> Roadmap:  # fmt: skip
        """Sample ``samples`` free configurations and ``goals`` goal configurations, join
        each node to its ``k`` nearest neighbours (max-norm) by free straight edges, and
        run Dijkstra from all goal nodes at once."""
        g = goal_configurations(sim, rng, goals, clearance=clearance)
        lo, hi = planning_box(sim)
        free = np.empty((0, sim.n))
        while len(free) < samples:
            q = rng.uniform(lo, hi, (2 * samples, sim.n))
            free = np.concatenate([free, q[~blocked(sim, q, clearance)]])
        nodes = np.concatenate([g, free[:samples]])
        idx, _ = _nearest(nodes, nodes, k, skip_self=True)
        pairs = np.stack([np.repeat(np.arange(len(nodes)), idx.shape[1]), idx.ravel()], 1)
        pairs = np.unique(np.sort(pairs, axis=1), axis=0)
        ok = segments_free(sim, nodes[pairs[:, 0]], nodes[pairs[:, 1]], step, clearance)
        edges = pairs[ok]
        cost, succ = _dijkstra(nodes, edges, len(g))
        return cls(nodes, len(g), cost, succ, edges)


def _dijkstra(nodes: np.ndarray, edges: np.ndarray, goals: int) -> tuple:
    """Shortest max-norm lengths from every node to the nearest of nodes ``0..goals-1``."""
    n = len(nodes)
    w = np.abs(nodes[edges[:, 0]] - nodes[edges[:, 1]]).max(axis=1)
    both = np.concatenate([edges, edges[:, ::-1]])
    ww = np.concatenate([w, w])
    order = np.argsort(both[:, 0], kind="stable")
    src, dst, ww = both[order, 0], both[order, 1], ww[order]
    start = np.searchsorted(src, np.arange(n + 1))
    cost = np.full(n, np.inf)
    succ = np.full(n, -1, dtype=np.int64)
    cost[:goals] = 0.0
    heap = [(0.0, i) for i in range(goals)]
    dst_l, ww_l, start_l = dst.tolist(), ww.tolist(), start.tolist()
    cost_l = cost.tolist()
    succ_l = succ.tolist()
    while heap:
        c, i = heapq.heappop(heap)
        if c > cost_l[i]:
            continue
        for e in range(start_l[i], start_l[i + 1]):
            j, nc = dst_l[e], c + ww_l[e]
            if nc < cost_l[j]:
                cost_l[j], succ_l[j] = nc, i
                heapq.heappush(heap, (nc, j))
    return np.array(cost_l), np.array(succ_l, dtype=np.int64)


def shortcut(
    sim: BatchSim, paths: list[np.ndarray], step: float,
    clearance: float | np.ndarray = CLEARANCE, rounds: int = 3,
) -> list[np.ndarray]:  # fmt: skip
    """Shorten paths by greedy shortcuts: from each waypoint jump to the farthest later
    waypoint the straight segment reaches freely; then split every segment at its middle
    and repeat (``rounds`` times in all).  All paths advance together, one batched check
    per waypoint."""
    paths = [np.asarray(p, float) for p in paths]
    clearance = np.broadcast_to(np.asarray(clearance, dtype=float), (len(paths),))
    for r in range(rounds):
        if r:
            paths = [_split(p) for p in paths]
        paths = _greedy(sim, paths, step, clearance)
    return paths


def _split(path: np.ndarray) -> np.ndarray:
    """A path with the middle of every segment added."""
    mid = 0.5 * (path[1:] + path[:-1])
    out = np.empty((2 * len(path) - 1, path.shape[1]))
    out[0::2], out[1::2] = path, mid
    return out


def _greedy(sim: BatchSim, paths: list[np.ndarray], step: float, clearance: np.ndarray) -> list:
    """One pass of farthest-reachable shortcuts over all paths together: from its current
    waypoint each path tries the later waypoints from the last one back, one batched
    check of every live path's candidate segment per round, and jumps to the first free
    one (the next waypoint needs no check: it is an edge of the path)."""
    at = np.zeros(len(paths), dtype=np.int64)
    ends = np.array([len(p) - 1 for p in paths], dtype=np.int64)
    try_ = ends.copy()
    kept: list[list[int]] = [[0] for _ in paths]
    while (live := np.flatnonzero(at < ends)).size:
        near = live[try_[live] == at[live] + 1]
        far = live[try_[live] > at[live] + 1]
        a = np.array([paths[p][at[p]] for p in far]).reshape(-1, sim.n)
        b = np.array([paths[p][try_[p]] for p in far]).reshape(-1, sim.n)
        ok = segments_free(sim, a, b, step, clearance[far])
        jump = np.concatenate([near, far[ok]])
        for p in jump:
            kept[p].append(int(try_[p]))
        at[jump] = try_[jump]
        try_[jump] = ends[jump]
        try_[far[~ok]] -= 1
    return [p[k] for p, k in zip(paths, kept, strict=True)]


def plan(
    sim: BatchSim, roadmap: Roadmap, starts: np.ndarray, step: float, k: int = 30,
    clearance: float = CLEARANCE, rounds: int = 3,
) -> list[np.ndarray | None]:  # fmt: skip
    """Paths from every start to the goal set: the start joined to whichever of its ``k``
    nearest roadmap nodes (by free edges) gives the shortest total, then :func:`shortcut`.
    ``None`` for a start the roadmap cannot serve."""
    own = np.minimum(clearance, 0.5 * clearance_of(sim, starts))  # a start near an obstacle
    idx, dist = _nearest(starts, roadmap.nodes, k)
    total = dist + roadmap.cost[idx]
    order = np.argsort(total, axis=1)
    idx, total = np.take_along_axis(idx, order, 1), np.take_along_axis(total, order, 1)
    choice = np.full(len(starts), -1, dtype=np.int64)
    for r in range(idx.shape[1]):  # cheapest candidate first, checked only if needed
        todo = np.flatnonzero((choice < 0) & np.isfinite(total[:, r]))
        if not todo.size:
            break
        ok = segments_free(sim, starts[todo], roadmap.nodes[idx[todo, r]], step, own[todo])
        choice[todo[ok]] = idx[todo[ok], r]
    found = choice >= 0
    raw: list[np.ndarray] = []
    for s in np.flatnonzero(found):
        chain, node = [starts[s]], int(choice[s])
        while node >= 0:
            chain.append(roadmap.nodes[node])
            node = int(roadmap.succ[node])
        raw.append(np.array(chain))
    smooth = iter(shortcut(sim, raw, step, own[found], rounds))
    return [next(smooth) if f else None for f in found]


def _resample(path: np.ndarray, spacing: float) -> np.ndarray:
    """A path's waypoints with points added so that none is farther than ``spacing``
    (max-norm) from the next."""
    a, b = path[:-1], path[1:]
    counts = np.maximum(1, np.ceil(np.abs(b - a).max(axis=1) / spacing)).astype(np.int64)
    seg = np.repeat(np.arange(len(a)), counts)
    t = (np.arange(len(seg)) - np.repeat(np.cumsum(counts) - counts, counts)) / counts[seg]
    return np.concatenate([a[seg] + t[:, None] * (b[seg] - a[seg]), path[-1:]])


def _predictive(
    probe: BatchSim,
    sim: BatchSim,
    base: np.ndarray,
    target: np.ndarray,
    max_delta: float,
    eps: float = 1e-3,
    iterations: int = 30,
) -> np.ndarray:
    """The command within ``+-max_delta`` per joint whose predicted next angles come nearest
    ``target``: the one-step map ``a -> q'`` of every lane linearised about ``base`` by
    ``n + 1`` probe steps (finite differences), then box-constrained least squares by
    projected gradient."""
    batch, n = sim.q.shape
    trial = np.repeat(base[:, None, :], n + 1, axis=1)
    trial[:, 1:, :] += eps * np.eye(n)[None]
    probe.set_state(
        np.arange(batch * (n + 1)), np.repeat(sim.q, n + 1, 0), np.repeat(sim.dq, n + 1, 0)
    )
    probe.step(trial.reshape(-1, n))
    out = probe.q.reshape(batch, n + 1, n)
    f0 = out[:, 0, :]
    jac = ((out[:, 1:, :] - f0[:, None, :]) / eps).transpose(0, 2, 1)  # (B, n, n): dq'/da
    rhs = target - f0 + np.einsum("bij,bj->bi", jac, base)
    jtj = jac.transpose(0, 2, 1) @ jac
    jtr = np.einsum("bji,bj->bi", jac, rhs)
    rate = 1.0 / np.maximum(np.linalg.norm(jtj, axis=(1, 2)), 1e-12)
    a = np.clip(base, -max_delta, max_delta)
    for _ in range(iterations):
        grad = np.einsum("bij,bj->bi", jtj, a) - jtr
        a = np.clip(a - rate[:, None] * grad, -max_delta, max_delta)
    return a


def braking_rate(scene: Scene, max_delta: float = 0.4, samples: int = 64) -> float:
    """A joint speed change (rad/s^2) the PD controller can count on: from rest at
    ``samples`` configurations (fixed draws in the planning box) a command of ``max_delta``
    on one joint at a time, the speed that joint gains in one control step over the
    period; the median over configurations of the slowest joint's."""
    n = scene.arm.n_joints
    sim = BatchSim(scene, samples * n, "position")
    lo, hi = planning_box(sim)
    q = np.random.default_rng(0).uniform(lo, hi, (samples, n))
    sim.set_state(np.arange(samples * n), np.repeat(q, n, 0))
    action = np.tile(max_delta * np.eye(n), (samples, 1))
    sim.step(action)
    gain = (sim.dq * action).sum(axis=1).reshape(samples, n) / max_delta
    return float(np.median(gain.min(axis=1)) / scene.control_period)


def execute(
    scene: Scene, paths: list[np.ndarray], max_delta: float = 0.4, lookahead: float = 0.3,
    braking: float | None = None, spacing: float = 0.02, predictive: bool = True,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Follow every path through the PD controller, each a lane of one
    ``BatchSim(scene, len(paths), "position")`` started at rest at its first point.

    Each control step a lane finds where it is along its path (the nearest of the path's
    points, resampled every ``spacing`` rad, not behind the last step's) and aims at the
    point ``min(lookahead, T sqrt(2 braking r))`` farther on (``T`` the control period,
    ``r`` the length left: slow enough to stop at the end; ``braking`` defaults to half
    of :func:`braking_rate`).  With ``predictive`` the command is the one of
    :func:`_predictive` (nearest the aim point after the step, by the simulator's own
    one-step response); otherwise the change toward the aim point.  Either is clipped to
    ``max_delta`` per joint.

    Returns
    -------
    steps, events
        ``(B,)`` each: the control steps each trial took and the event that ended it.
    """
    rate = 0.5 * braking_rate(scene, max_delta) if braking is None else braking
    dense = [_resample(p, spacing) for p in paths]
    size = max(len(p) for p in dense)
    way = np.stack([np.concatenate([p, np.repeat(p[-1:], size - len(p), 0)]) for p in dense])
    arc = np.concatenate(
        [np.zeros((len(way), 1)), np.cumsum(np.abs(np.diff(way, axis=1)).max(axis=2), 1)], 1
    )
    total = arc[:, -1]
    batch, rows = len(paths), np.arange(len(paths))
    sim = BatchSim(scene, batch, "position")
    probe = BatchSim(scene, batch * (sim.n + 1), "position") if predictive else None
    sim.set_state(rows, way[:, 0])
    at = np.zeros(batch, dtype=np.int64)
    steps = np.zeros(batch, dtype=np.int64)
    events = np.full(batch, NONE, dtype=np.int64)
    live = np.ones(batch, dtype=bool)
    period = scene.control_period
    while live.any():
        gap = np.abs(way - sim.q[:, None, :]).max(axis=2)
        gap[(arc < arc[rows, at][:, None]) | (arc > arc[rows, at][:, None] + 4 * lookahead)] = (
            np.inf
        )
        at = gap.argmin(axis=1)
        here = arc[rows, at]
        go = np.minimum(lookahead, period * np.sqrt(2 * rate * np.maximum(total - here, 0)))
        aim = np.minimum(here + go, total)
        k = np.clip((arc < aim[:, None]).sum(axis=1), 1, size - 1)
        span = arc[rows, k] - arc[rows, k - 1]
        t = np.where(span > 0, (aim - arc[rows, k - 1]) / np.where(span > 0, span, 1), 1.0)
        target = way[rows, k - 1] + t[:, None] * (way[rows, k] - way[rows, k - 1])
        action = np.clip(target - sim.q, -max_delta, max_delta)
        if probe is not None:
            action = _predictive(probe, sim, action, target, max_delta)
        action[~live] = 0.0
        result = sim.step(action)
        ended = live & (result.event != NONE)
        steps[ended] = sim.steps[ended]
        events[ended] = result.event[ended]
        live &= ~ended
    return steps, events


@dataclass
class PlannerResult:
    """The planner-guided reference of one scene.

    Attributes
    ----------
    scene
        The scene's name.
    starts
        The starts ``(S, n)``.
    planned
        Whether a path was found (and passed coal's dense check), ``(S,)``.
    length
        Each path's joint-space length (rad, max-norm), ``nan`` where none, ``(S,)``.
    steps
        Control steps of each executed trial (0 where no path), ``(S,)``.
    events
        The event that ended each trial (:data:`armrl.sim.events.EVENT_NAMES`; ``NONE``
        where no path), ``(S,)``.
    paths
        The paths, ``None`` where none.
    seconds
        Wall-clock time of planning and of execution.
    settings
        The parameters used.
    """

    scene: str
    starts: np.ndarray
    planned: np.ndarray
    length: np.ndarray
    steps: np.ndarray
    events: np.ndarray
    paths: list[np.ndarray | None]
    seconds: dict[str, float] = field(default_factory=dict)
    settings: dict[str, float | int] = field(default_factory=dict)

    def summary(self) -> dict[str, float | int | str]:
        """Flat numbers for JSON or a CSV row: starts, planned, successes, mean (and median)
        steps over successful trials, the tally of ending events, the mean planned length,
        the times and the settings."""
        ok = self.events == GOAL
        out: dict[str, float | int | str] = {
            "scene": self.scene,
            "starts": len(self.starts),
            "planned": int(self.planned.sum()),
            "successes": int(ok.sum()),
            "mean_steps": float(self.steps[ok].mean()) if ok.any() else float("nan"),
            "median_steps": float(np.median(self.steps[ok])) if ok.any() else float("nan"),
            "mean_length": float(np.nanmean(self.length)) if self.planned.any() else float("nan"),
        }
        for code, name in enumerate(EVENT_NAMES):
            if name is not None:
                out[f"events_{name}"] = int((self.events[self.planned] == code).sum())
        out.update({f"seconds_{k}": round(v, 3) for k, v in self.seconds.items()})
        out.update(self.settings)
        return out


def reference(
    scene: Scene, starts: int = 1000, seed: int = 12345, lane: int = 0,
    max_delta: float = 0.4, rng_seed: int = 0, samples: int | None = None, goals: int = 300,
    k: int | None = None, resolution: float = 0.01, clearance: float = CLEARANCE,
    lookahead: float = 0.3,
) -> PlannerResult:  # fmt: skip
    """The planner-guided reference steps per trial of a scene.

    Parameters
    ----------
    scene
        The scene (:func:`armrl.model.scene.load_scene`).
    starts, seed, lane
        The evaluation starts: the first ``starts`` of lane ``lane`` of
        :func:`armrl.train.trainer.evaluate` with ``seed`` (:func:`evaluation_starts`).
    max_delta
        The largest position change per joint and control step (rad); Q-POS's largest
        action is 0.4.
    rng_seed
        Seeds the roadmap and the goal configurations: equal seeds, equal results.
    samples, goals, k
        Roadmap size (default ``1000`` for two joints, ``1500 n`` beyond), goal
        configurations, and neighbours per node (default ``5 n``; starts try ``3k``).
    resolution
        The farthest (m) any point of the arm moves between two checked configurations
        (:func:`joint_step`).
    clearance
        The distance (m) the planned paths keep from the obstacles (halved for a start that
        is nearer), room for the controller's tracking error.
    lookahead
        How far ahead along the path (rad, max-norm) the controller aims (:func:`execute`).
    """
    n = scene.arm.n_joints
    samples = (1000 if n <= 2 else 1500 * n) if samples is None else samples
    k = 5 * n if k is None else k
    sim = BatchSim(scene, 1, "position")
    step = joint_step(scene.arm, resolution)
    t0 = time.perf_counter()
    q0 = evaluation_starts(scene, starts, seed, lane)
    rng = np.random.default_rng(rng_seed)
    roadmap = Roadmap.build(sim, rng, samples, goals, k, step, clearance)
    paths = plan(sim, roadmap, q0, step, 3 * k, clearance)
    paths = [p if p is not None and path_free(sim, p, step) else None for p in paths]
    t1 = time.perf_counter()
    planned = np.array([p is not None for p in paths])
    length = np.array([path_length(p) if p is not None else np.nan for p in paths])
    steps = np.zeros(starts, dtype=np.int64)
    events = np.full(starts, NONE, dtype=np.int64)
    if planned.any():
        got = [p for p in paths if p is not None]
        steps[planned], events[planned] = execute(scene, got, max_delta, lookahead)
    settings = {"seed": seed, "lane": lane, "max_delta": max_delta, "rng_seed": rng_seed,
                "samples": samples, "goals": goals, "k": k, "resolution": resolution,
                "joint_step": step, "clearance": clearance, "lookahead": lookahead}  # fmt: skip
    seconds = {"plan": t1 - t0, "execute": time.perf_counter() - t1}
    return PlannerResult(
        scene.config.name, q0, planned, length, steps, events, paths, seconds, settings
    )
