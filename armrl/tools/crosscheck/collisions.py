"""The collision part: armrl's coal checks against PyBullet's ``getClosestPoints``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from armrl.model.collision import CollisionChecker, Obstacle
from armrl.model.scene import Scene
from armrl.tools.crosscheck.engines import Bullet, Perturbation
from armrl.tools.crosscheck.inputs import random_obstacles, sample_q

QUERY_DISTANCE = 10.0  # m: getClosestPoints reports pairs closer than this


def _bullet_obstacle(p, client, o: Obstacle, arm, shift: float, height: float) -> int:
    """An obstacle in PyBullet's world: its pose in the arm's plane frame turned back into
    world coordinates (``arm.plane``, :mod:`armrl.model.plane`), as tall as coal's
    (``height``: :func:`armrl.model.collision.obstacle_height`)."""
    if o.kind == "circle":
        shape = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=o.radius, height=height, physicsClientId=client
        )
    else:
        half = [o.size[0] / 2, o.size[1] / 2, height / 2]
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    to_world = arm.plane.T
    c, s = np.cos(o.angle), np.sin(o.angle)
    turn = to_world @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return p.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=shape,
        basePosition=(to_world @ [o.center[0] + shift, o.center[1], arm.plane_z]).tolist(),
        baseOrientation=pin.Quaternion(turn).coeffs().tolist(),  # x, y, z, w as PyBullet's
        physicsClientId=client,
    )


def check_collisions(scene: Scene, configurations: int, band: float, rng, perturb) -> dict:
    """Contact decisions and distances of coal against PyBullet's on ``configurations``
    random states (the scene's obstacles, or random ones if it has none), leaving out
    states within ``band`` m of contact; the report's ``collisions`` part."""
    arm = scene.arm
    obstacles, generated = scene.obstacles, False
    if not obstacles:
        obstacles, generated = random_obstacles(arm, rng), True
    checker = CollisionChecker(arm, obstacles)
    gm = checker.geometry_model
    frames = arm.model.frames
    # the checker's pairs: every link geometry (in model order) times every obstacle
    links = [frames[g.parentFrame].name for g in gm.geometryObjects if g.parentJoint != 0]
    pair_keys = [(link, oi) for link in links for oi in range(len(obstacles))]
    assert len(pair_keys) == len(checker.pairs)
    keys = sorted(set(pair_keys))  # PyBullet's link = the union of its collision shapes
    group = np.array([keys.index(key) for key in pair_keys])
    q = sample_q(arm, rng, configurations)
    hit = checker.any_collision(np.ascontiguousarray(q))
    ours = np.full((configurations, len(keys)), np.inf)
    for k in range(configurations):
        np.minimum.at(ours[k], group, checker.distances(q[k]))
    bullet = Bullet(arm.path, arm, 0.01, (0.0, 0.0, 0.0), Perturbation())
    p, c = bullet.p, bullet.client
    try:
        bodies = [
            _bullet_obstacle(p, c, o, arm, perturb.obstacle_shift, checker.height)
            for o in obstacles
        ]
        theirs = np.full_like(ours, QUERY_DISTANCE)
        for k in range(configurations):
            bullet.set_state(q[k])
            for i, (link, oi) in enumerate(keys):
                points = p.getClosestPoints(
                    bullet.body,
                    bodies[oi],
                    QUERY_DISTANCE,
                    linkIndexA=bullet.link_index[link],
                    physicsClientId=c,
                )
                if points:
                    theirs[k, i] = min(pt[8] for pt in points)
    finally:
        bullet.close()
    near_ours, near_theirs = ours.min(axis=1), theirs.min(axis=1)
    skip = (np.abs(near_ours) < band) | (np.abs(near_theirs) < band)
    disagree = ~skip & (hit != (near_theirs <= 0.0))
    separated = (ours > 0) & (theirs > 0)
    penetrating = (ours < 0) & (theirs < 0)
    return {
        "obstacles": [dataclasses.asdict(o) for o in obstacles],
        "generated_obstacles": generated,
        "configurations": configurations,
        "pairs": len(keys),
        "in_contact": int(hit.sum()),
        "skipped": int(skip.sum()),
        "band": band,
        "disagreements": int(disagree.sum()),
        "fcl_any_vs_distances": int((~skip & (hit != (near_ours <= 0.0))).sum()),
        "max_distance_error": float(np.abs(ours - theirs)[separated].max(initial=0.0)),
        "max_depth_error": float(np.abs(ours - theirs)[penetrating].max(initial=0.0)),
        # PyBullet's rounded edges can only push its surfaces away: expect [~0, 8.3e-4] m
        "signed_error_range": [
            float((theirs - ours)[separated | penetrating].min(initial=0.0)),
            float((theirs - ours)[separated | penetrating].max(initial=0.0)),
        ],
    }
