"""Compiled kernels of the planar model (:mod:`armrl.sim.planar`): dynamics, frames, contacts.

The planar articulated-body algorithm
-------------------------------------
Featherstone's ABA (*Rigid Body Dynamics Algorithms*, 2008, Table 7.1) in the
3-D planar spatial algebra of his section 2.16: motion vectors
``(omega, vx, vy)`` (``v`` the velocity of the frame's origin), force vectors
``(n, fx, fy)`` (``n`` the moment about the origin).  The transform from a
parent frame to a child at offset ``r`` turned by ``theta = angle + s q`` is::

    X = [[1,                   0,  0],
         [s_t rx - c_t ry,   c_t, s_t],      c_t = cos(theta), s_t = sin(theta)
         [c_t rx + s_t ry,  -s_t, c_t]]

forces go back to the parent by ``X^T``, a body of mass ``m`` with centre of
mass ``c`` and inertia ``I_c`` about it has the spatial inertia
``[[I_c + m |c|^2, -m c_y, m c_x], [-m c_y, m, 0], [m c_x, 0, m]]``, the motion
subspace of a joint is ``S = (s, 0, 0)``, the cross products are
``v x u = (0, v_y u_w - w u_y, w u_x - v_x u_w)`` and
``v x* f = (v_x f_y - v_y f_x, -w f_y, w f_x)``, and gravity ``g`` enters as the
base acceleration ``(0, -g_x, -g_y)``.  Three passes over the chain (velocities
out, articulated inertias in, accelerations out) cost ``O(n)`` with 3 x 3
matrices.

Pinocchio is the reference: ``tests/test_planar.py`` holds :func:`aba_batch`
against ``pin.aba`` to 1e-10 relative on the packaged arm and on generated
1..5-link arms with every oddity above (measured: at most 4e-14).

Collisions
----------
A link cylinder lies in the plane and obstacles are z-extruded prisms (see
:mod:`armrl.model.collision`), so a pair's signed distance is the planar one between
the cylinder's rectangular footprint (axis segment widened by the radius) and
the obstacle's outline: for a circle, the signed distance of its centre to the
rectangle less its radius; for a box, minus the smallest overlap of the
projections on the four edge normals when they overlap (separating-axis
theorem), else the smallest distance of a corner of either rectangle to the
other.  Contact is ``distance <= 0``.  ``tests/test_planar.py`` holds these
against coal's ``distances`` and ``any_collision``.
"""

from __future__ import annotations

import numpy as np

from armrl.jit import kernel
from armrl.sim.laws import tip_position

# -- packed layouts (columns) ---------------------------------------------------------------------
# body (n, 8): joint offset in the parent's planar frame, placement angle, axis sign, mass,
# mass * centre of mass (x, y), rotational inertia about the joint origin
B_DX, B_DY, B_ANGLE, B_SIGN, B_MASS, B_MCX, B_MCY, B_I0 = range(8)
# cyl (m, 7): joint, axis ends in the joint's planar frame, radius, bounding radius
C_JOINT, C_AX, C_AY, C_BX, C_BY, C_RADIUS, C_BOUND = range(7)
# obs (k, 9): kind, centre, circle radius, box half sizes, cos and sin of the box angle,
# bounding radius
O_KIND, O_CX, O_CY, O_RADIUS, O_HX, O_HY, O_COS, O_SIN, O_BOUND = range(9)
CIRCLE, BOX = 0, 1
_BOUND_SLACK = 1e-9  # the bounding-circle rejection stays conservative under rounding


@kernel(inline="always", error_model="numpy")
def aba_lane(body, gx, gy, q, dq, tau, ddq, xf, cb, ia, pa, uu, ud, tmp):  # pragma: no cover
    """Planar ABA of one state: ``ddq`` ``(n,)`` from ``q``, ``dq``, ``tau``.

    ``xf`` ``(n, 4)`` (cos, sin, rx, ry of each joint transform), ``cb`` ``(n, 3)`` (velocity
    product accelerations), ``ia`` ``(n, 3, 3)``, ``pa`` ``(n, 3)``, ``uu`` ``(n, 3)``,
    ``ud`` ``(n, 2)`` (``u``, ``D``) and ``tmp`` ``(3, 3)`` are workspace.
    """
    n = body.shape[0]
    vw = 0.0
    vx = 0.0
    vy = 0.0
    for i in range(n):  # pass 1: velocities, bias forces, rigid-body inertias
        sg = body[i, B_SIGN]
        th = body[i, B_ANGLE] + sg * q[i]
        c = np.cos(th)
        s = np.sin(th)
        rx = body[i, B_DX]
        ry = body[i, B_DY]
        xf[i, 0] = c
        xf[i, 1] = s
        xf[i, 2] = rx
        xf[i, 3] = ry
        tx = vx - vw * ry
        ty = vy + vw * rx
        vx = c * tx + s * ty
        vy = -s * tx + c * ty
        wj = sg * dq[i]
        vw = vw + wj
        cb[i, 0] = 0.0
        cb[i, 1] = vy * wj
        cb[i, 2] = -vx * wj
        m = body[i, B_MASS]
        mcx = body[i, B_MCX]
        mcy = body[i, B_MCY]
        i0 = body[i, B_I0]
        hx = -mcy * vw + m * vx
        hy = mcx * vw + m * vy
        pa[i, 0] = vx * hy - vy * hx  # v x* (I v); the angular momentum drops out
        pa[i, 1] = -vw * hy
        pa[i, 2] = vw * hx
        ia[i, 0, 0] = i0
        ia[i, 0, 1] = -mcy
        ia[i, 0, 2] = mcx
        ia[i, 1, 0] = -mcy
        ia[i, 1, 1] = m
        ia[i, 1, 2] = 0.0
        ia[i, 2, 0] = mcx
        ia[i, 2, 1] = 0.0
        ia[i, 2, 2] = m
    for i in range(n - 1, -1, -1):  # pass 2: articulated-body inertias and bias forces
        sg = body[i, B_SIGN]
        u0 = sg * ia[i, 0, 0]
        u1 = sg * ia[i, 1, 0]
        u2 = sg * ia[i, 2, 0]
        d = sg * u0
        u = tau[i] - sg * pa[i, 0]
        uu[i, 0] = u0
        uu[i, 1] = u1
        uu[i, 2] = u2
        ud[i, 0] = u
        ud[i, 1] = d
        if i == 0:
            break
        uud = u / d
        for r in range(3):  # tmp = Ia = IA - U U^T / D
            ur = uu[i, r]
            for k in range(3):
                tmp[r, k] = ia[i, r, k] - ur * uu[i, k] / d
        f0 = (
            pa[i, 0] + tmp[0, 0] * cb[i, 0] + tmp[0, 1] * cb[i, 1] + tmp[0, 2] * cb[i, 2] + u0 * uud
        )
        f1 = (
            pa[i, 1] + tmp[1, 0] * cb[i, 0] + tmp[1, 1] * cb[i, 1] + tmp[1, 2] * cb[i, 2] + u1 * uud
        )
        f2 = (
            pa[i, 2] + tmp[2, 0] * cb[i, 0] + tmp[2, 1] * cb[i, 1] + tmp[2, 2] * cb[i, 2] + u2 * uud
        )
        c = xf[i, 0]
        s = xf[i, 1]
        t1 = s * xf[i, 2] - c * xf[i, 3]
        t2 = c * xf[i, 2] + s * xf[i, 3]
        p = i - 1
        pa[p, 0] += f0 + t1 * f1 + t2 * f2  # X^T pa
        pa[p, 1] += c * f1 - s * f2
        pa[p, 2] += s * f1 + c * f2
        for r in range(3):  # tmp = Ia X
            a0 = tmp[r, 0]
            a1 = tmp[r, 1]
            a2 = tmp[r, 2]
            tmp[r, 0] = a0 + a1 * t1 + a2 * t2
            tmp[r, 1] = a1 * c - a2 * s
            tmp[r, 2] = a1 * s + a2 * c
        for k in range(3):  # IA_parent += X^T (Ia X)
            b0 = tmp[0, k]
            b1 = tmp[1, k]
            b2 = tmp[2, k]
            ia[p, 0, k] += b0 + t1 * b1 + t2 * b2
            ia[p, 1, k] += c * b1 - s * b2
            ia[p, 2, k] += s * b1 + c * b2
    aw = 0.0
    ax = -gx
    ay = -gy
    for i in range(n):  # pass 3: accelerations
        c = xf[i, 0]
        s = xf[i, 1]
        tx = ax - aw * xf[i, 3]
        ty = ay + aw * xf[i, 2]
        ax = c * tx + s * ty + cb[i, 1]
        ay = -s * tx + c * ty + cb[i, 2]
        qdd = (ud[i, 0] - (uu[i, 0] * aw + uu[i, 1] * ax + uu[i, 2] * ay)) / ud[i, 1]
        ddq[i] = qdd
        aw = aw + body[i, B_SIGN] * qdd


@kernel
def aba_batch(body, gravity, q, dq, tau, out):  # pragma: no cover
    """Planar ABA of a batch: ``out`` ``(B, n)`` from ``q``, ``dq``, ``tau`` ``(B, n)``."""
    n = body.shape[0]
    xf, cb, ia = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3, 3))
    pa, uu, ud, tmp = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 2)), np.empty((3, 3))
    for b in range(q.shape[0]):
        aba_lane(
            body, gravity[0], gravity[1], q[b], dq[b], tau[b], out[b], xf, cb, ia, pa, uu, ud, tmp
        )


@kernel(inline="always")
def frames_lane(body, q, fr):  # pragma: no cover
    """World pose of every planar frame: ``fr[k] = (cos phi, sin phi, x, y, phi)``."""
    phi = 0.0
    c = 1.0
    s = 0.0
    x = 0.0
    y = 0.0
    for k in range(body.shape[0]):
        dx = body[k, B_DX]
        dy = body[k, B_DY]
        x += c * dx - s * dy
        y += s * dx + c * dy
        phi += body[k, B_ANGLE] + body[k, B_SIGN] * q[k]
        c = np.cos(phi)
        s = np.sin(phi)
        fr[k, 0] = c
        fr[k, 1] = s
        fr[k, 2] = x
        fr[k, 3] = y
        fr[k, 4] = phi


@kernel
def frames_batch(body, q, out):  # pragma: no cover
    """World poses ``out`` ``(B, n, 5)`` of the planar frames of a batch ``q`` ``(B, n)``."""
    for b in range(q.shape[0]):
        frames_lane(body, q[b], out[b])


@kernel
def points_batch(body, q, joint, x, y, out):  # pragma: no cover
    """World positions ``out`` ``(B, 2)`` of the point ``(x, y)`` of body ``joint`` (the end
    effector, or any other) for a batch ``q`` ``(B, n)``."""
    fr = np.empty((body.shape[0], 5))
    for b in range(q.shape[0]):
        frames_lane(body, q[b], fr)
        out[b, 0], out[b, 1] = tip_position(fr, joint, x, y)


@kernel(inline="always")
def _point_rect(px, py, cx, cy, ux, uy, hx, hy):  # pragma: no cover
    """Signed distance of a point to a rectangle (centre, unit x axis, half sizes)."""
    dx = px - cx
    dy = py - cy
    lx = abs(dx * ux + dy * uy) - hx
    ly = abs(-dx * uy + dy * ux) - hy
    ox = max(lx, 0.0)
    oy = max(ly, 0.0)
    return np.sqrt(ox * ox + oy * oy) + min(max(lx, ly), 0.0)


@kernel(inline="always")
def _rect_corners_to(cx, cy, ux, uy, hx, hy, ox, oy, vx, vy, gx, gy):  # pragma: no cover
    """Smallest distance of the corners of rectangle 1 to rectangle 2 (both given by centre,
    unit x axis and half sizes), assuming they do not overlap."""
    best = np.inf
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            px = cx + sx * hx * ux - sy * hy * uy
            py = cy + sx * hx * uy + sy * hy * ux
            d = _point_rect(px, py, ox, oy, vx, vy, gx, gy)
            if d < best:
                best = d
    return best


@kernel(inline="always")
def _pair_distance(ax, ay, bx, by, radius, obs, k, exact):  # pragma: no cover
    """Signed distance of the footprint of the cylinder ``a``-``b`` (world, radius ``radius``)
    to obstacle ``k``.  Contact is ``<= 0``; with ``exact`` false a positive value is only a
    lower bound (enough for contact tests)."""
    ex = bx - ax
    ey = by - ay
    length = np.sqrt(ex * ex + ey * ey)
    ux = ex / length
    uy = ey / length
    half = 0.5 * length
    cx = ax + 0.5 * ex
    cy = ay + 0.5 * ey
    if obs[k, O_KIND] == CIRCLE:
        return (
            _point_rect(obs[k, O_CX], obs[k, O_CY], cx, cy, ux, uy, half, radius) - obs[k, O_RADIUS]
        )
    vx = obs[k, O_COS]
    vy = obs[k, O_SIN]
    gx = obs[k, O_HX]
    gy = obs[k, O_HY]
    dx = obs[k, O_CX] - cx
    dy = obs[k, O_CY] - cy
    p = abs(ux * vx + uy * vy)  # |uA . uB| = |vA . vB|
    r = abs(-ux * vy + uy * vx)  # |uA . vB| = |vA . uB|
    ov = half + gx * p + gy * r - abs(dx * ux + dy * uy)
    ov = min(ov, radius + gx * r + gy * p - abs(-dx * uy + dy * ux))
    ov = min(ov, gx + half * p + radius * r - abs(dx * vx + dy * vy))
    ov = min(ov, gy + half * r + radius * p - abs(-dx * vy + dy * vx))
    if ov >= 0.0 or not exact:
        return -ov
    d1 = _rect_corners_to(cx, cy, ux, uy, half, radius, obs[k, O_CX], obs[k, O_CY], vx, vy, gx, gy)
    d2 = _rect_corners_to(obs[k, O_CX], obs[k, O_CY], vx, vy, gx, gy, cx, cy, ux, uy, half, radius)
    return min(d1, d2)


@kernel(inline="always")
def _cyl_world(cyl, i, fr):  # pragma: no cover
    """World ends ``(ax, ay, bx, by)`` of cylinder ``i`` given the frames ``fr``."""
    j = int(cyl[i, C_JOINT])
    ax, ay = tip_position(fr, j, cyl[i, C_AX], cyl[i, C_AY])
    bx, by = tip_position(fr, j, cyl[i, C_BX], cyl[i, C_BY])
    return ax, ay, bx, by


@kernel(inline="always")
def _apart(cyl, obs, i, k, ax, ay, bx, by, slack):  # pragma: no cover
    """Whether the bounding circles of cylinder ``i`` (axis ``a``-``b``) and obstacle
    ``k`` are more than ``slack`` apart: the broad phase before :func:`_pair_distance`."""
    dx = obs[k, O_CX] - 0.5 * (ax + bx)
    dy = obs[k, O_CY] - 0.5 * (ay + by)
    reach = cyl[i, C_BOUND] + obs[k, O_BOUND] + slack
    return dx * dx + dy * dy > reach * reach


@kernel(inline="always")
def first_contact_lane(cyl, obs, fr):  # pragma: no cover
    """Index (cylinder-major) of the first touching pair, or -1."""
    nobs = obs.shape[0]
    for i in range(cyl.shape[0]):
        ax, ay, bx, by = _cyl_world(cyl, i, fr)
        for k in range(nobs):
            if _apart(cyl, obs, i, k, ax, ay, bx, by, _BOUND_SLACK):
                continue
            if _pair_distance(ax, ay, bx, by, cyl[i, C_RADIUS], obs, k, False) <= 0.0:
                return i * nobs + k
    return -1


@kernel
def distances_batch(body, cyl, obs, q, out):  # pragma: no cover
    """Signed distances ``out`` ``(B, m * k)`` of every pair, cylinder-major."""
    fr = np.empty((body.shape[0], 5))
    nobs = obs.shape[0]
    for b in range(q.shape[0]):
        frames_lane(body, q[b], fr)
        for i in range(cyl.shape[0]):
            ax, ay, bx, by = _cyl_world(cyl, i, fr)
            for k in range(nobs):
                out[b, i * nobs + k] = _pair_distance(
                    ax, ay, bx, by, cyl[i, C_RADIUS], obs, k, True
                )


@kernel
def first_contact_batch(body, cyl, obs, q, out):  # pragma: no cover
    """First touching pair ``out`` ``(B,)`` of every configuration (-1: none)."""
    fr = np.empty((body.shape[0], 5))
    for b in range(q.shape[0]):
        frames_lane(body, q[b], fr)
        out[b] = first_contact_lane(cyl, obs, fr)


@kernel
def screen_starts(
    body, cyl, obs, tip_joint, tip, goal, far, band, q, ok, unsure
):  # pragma: no cover
    """Start-state screening of a batch ``q`` ``(B, n)``: ``ok[b]`` when the arm is clear of
    every obstacle and its tip farther than ``far`` from ``goal``; ``unsure[b]`` (and ``ok``
    undecided) when the arm is within ``band`` of contact or the tip within ``band`` of
    ``far``, where the answer is left to the reference checks."""
    fr = np.empty((body.shape[0], 5))
    nobs = obs.shape[0]
    for b in range(q.shape[0]):
        frames_lane(body, q[b], fr)
        tx, ty = tip_position(fr, tip_joint, tip[0], tip[1])
        ex = tx - goal[0]
        ey = ty - goal[1]
        r = np.sqrt(ex * ex + ey * ey)
        closest = np.inf
        for i in range(cyl.shape[0]):
            ax, ay, bx, by = _cyl_world(cyl, i, fr)
            for k in range(nobs):
                if _apart(cyl, obs, i, k, ax, ay, bx, by, band):
                    continue
                d = _pair_distance(ax, ay, bx, by, cyl[i, C_RADIUS], obs, k, True)
                closest = min(closest, d)
        unsure[b] = abs(closest) <= band or abs(r - far) <= band
        ok[b] = closest > 0.0 and r > far
