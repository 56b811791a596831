"""Planar serial arms loaded from URDF: :func:`load_arm` and :class:`Arm`.

The URDF is checked twice.  First as XML, before Pinocchio sees it, so that
every fault a user can make in a file gets a :class:`~armrl.errors.URDFError`
naming the file: entity declarations (an XML bomb fails at once), joint types
other than ``revolute`` and ``fixed``, a branching chain, missing limits,
non-finite numbers, moving links without mass, ``<capsule>`` tags (urdfdom
silently drops them), mesh paths that leave the URDF's folder, and ``package://``
URIs that no package folder resolves (:mod:`armrl.model.packages`: ``--package-dir``,
a scene's ``package_dirs``, ``ROS_PACKAGE_PATH``, installed description packages).
Pinocchio then loads the very mesh files checked: the URIs are rewritten to their
absolute paths in the XML it reads.  Then the
Pinocchio model is checked: every joint axis must be parallel to the world z
axis at the zero configuration, so the arm moves in the x-y plane.

Dynamics are Pinocchio's ABA (``pin.aba`` for one state,
``pin.abaInParallel`` for a batch); kinematics of a batch are evaluated with
numpy from the model's joint placements and agree with
``pin.forwardKinematics`` to rounding (see ``tests/test_arm.py``).
"""

from __future__ import annotations

import math
import os
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from armrl.errors import URDFError
from armrl.model import packages
from armrl.model.data import packaged_names, resolve
from armrl.model.plane import plane_of, to_plane_frame, world_axes

MAX_URDF_BYTES = 5_000_000
# beyond these a URDF describes no arm, and the numbers would overflow on the way
MAX_OFFSET = 1e3  # metres from an origin's frame
MAX_MASS = 1e6  # kg per link
MAX_INERTIA = 1e6  # kg m^2, each component of a link's inertia tensor
_AXIS_TOL = 1e-9
GRAVITY = (0.0, 0.0, -9.81)  # the world's, m/s^2


@dataclass(frozen=True)
class LinkCylinder:
    """A collision cylinder of a moving link, as seen in the arm's plane.

    Attributes
    ----------
    name
        The Pinocchio geometry object's name.
    joint
        Index (0-based, over the arm's joints) of the joint that moves it.
    start, end
        Ends of the cylinder's axis in the joint's frame, metres ``(3,)``.
    radius
        Cylinder radius in metres.
    """

    name: str
    joint: int
    start: np.ndarray
    end: np.ndarray
    radius: float


def _floats(text: str | None, count: int, what: str, path: Path) -> list[float]:
    try:
        values = [float(v) for v in (text or "").split()]
    except ValueError:
        raise URDFError(f"{path}: {what}: not a list of numbers: {text!r}") from None
    if len(values) != count:
        raise URDFError(f"{path}: {what}: expected {count} numbers, got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise URDFError(f"{path}: {what}: non-finite number in {text!r}")
    return values


def _number(elem: ET.Element, attr: str, what: str, path: Path) -> float:
    if attr not in elem.attrib:
        raise URDFError(f"{path}: {what}: missing attribute '{attr}'")
    return _floats(elem.attrib[attr], 1, f"{what} {attr}", path)[0]


def _parse_xml(path: Path) -> ET.Element:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise URDFError(f"{path}: file not found") from None
    except OSError as exc:
        raise URDFError(f"{path}: cannot read: {exc}") from None
    if size > MAX_URDF_BYTES:
        raise URDFError(f"{path}: file is {size} bytes, larger than the {MAX_URDF_BYTES} allowed")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise URDFError(f"{path}: cannot read: {exc}") from None
    if b"<!DOCTYPE" in raw.upper() or b"<!ENTITY" in raw.upper():
        raise URDFError(f"{path}: DOCTYPE and ENTITY declarations are not allowed in a URDF")
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as exc:
        raise URDFError(f"{path}: malformed XML: {exc}") from None
    if root.tag != "robot":
        raise URDFError(f"{path}: root element is <{root.tag}>, expected <robot>")
    return root


def _check_origin(elem: ET.Element, what: str, path: Path) -> None:
    origin = elem.find("origin")
    if origin is not None:
        xyz = _floats(origin.get("xyz", "0 0 0"), 3, f"{what} origin xyz", path)
        if max(map(abs, xyz)) > MAX_OFFSET:
            raise URDFError(
                f"{path}: {what} origin xyz: {xyz} is more than {MAX_OFFSET:g} m from its frame"
            )
        _floats(origin.get("rpy", "0 0 0"), 3, f"{what} origin rpy", path)


def _check_scale(mesh: ET.Element, what: str, path: Path) -> None:
    """A ``<mesh scale="sx sy sz">``: three finite factors, none 0 (a negative one mirrors
    the mesh, as in ROS) and none beyond :data:`MAX_OFFSET` (absent: ``1 1 1``)."""
    if "scale" not in mesh.attrib:
        return
    factors = _floats(mesh.get("scale"), 3, f"{what} mesh scale", path)
    if not all(0 < abs(f) <= MAX_OFFSET for f in factors):
        raise URDFError(
            f"{path}: {what}: mesh scale {factors}: every factor must be nonzero and at "
            f"most {MAX_OFFSET:g} in size"
        )


def _shape_centre(shape) -> np.ndarray:
    """The centre ``(3,)`` of a coal shape's bounding box in its own frame: the origin for
    a box, a sphere or a cylinder; for a mesh, wherever its vertices lie (a mesh exported
    with the link's frame as its origin, as example-robot-data's are)."""
    shape.computeLocalAABB()
    return (np.asarray(shape.aabb_local.min_) + np.asarray(shape.aabb_local.max_)) / 2


def _check_geometry(link: ET.Element, path: Path, dirs: Sequence[Path]) -> None:
    name = link.get("name")
    for tag in ("visual", "collision"):
        for k, item in enumerate(link.findall(tag)):
            what = f"link '{name}' {tag} {k}"
            _check_origin(item, what, path)
            geom = item.find("geometry")
            shapes = list(geom) if geom is not None else []
            if len(shapes) != 1:
                raise URDFError(f"{path}: {what}: <geometry> must hold exactly one shape")
            shape = shapes[0]
            if shape.tag == "capsule":
                raise URDFError(
                    f"{path}: {what}: <capsule> is not parsed by urdfdom (it would "
                    "silently vanish); use <cylinder>"
                )
            if shape.tag == "cylinder":
                for attr in ("radius", "length"):
                    if _number(shape, attr, f"{what} cylinder", path) <= 0:
                        raise URDFError(f"{path}: {what}: cylinder {attr} must be > 0")
            elif shape.tag == "sphere":
                if _number(shape, "radius", f"{what} sphere", path) <= 0:
                    raise URDFError(f"{path}: {what}: sphere radius must be > 0")
            elif shape.tag == "box":
                if min(_floats(shape.get("size"), 3, f"{what} box size", path)) <= 0:
                    raise URDFError(f"{path}: {what}: box sizes must be > 0")
            elif shape.tag == "mesh":
                # collision meshes too: coal checks them (armrl.model.collision)
                _check_scale(shape, what, path)
                packages.mesh_file(shape.get("filename"), what, path, dirs)
            else:
                raise URDFError(f"{path}: {what}: unknown shape <{shape.tag}>")


def _check_inertial(link: ET.Element, path: Path) -> float:
    """Validate ``<inertial>`` and return the link's mass (0 when absent)."""
    inertial = link.find("inertial")
    name = link.get("name")
    if inertial is None:
        return 0.0
    _check_origin(inertial, f"link '{name}' inertial", path)
    mass_el = inertial.find("mass")
    if mass_el is None:
        raise URDFError(f"{path}: link '{name}': <inertial> without <mass>")
    mass = _number(mass_el, "value", f"link '{name}' mass", path)
    if not 0 <= mass <= MAX_MASS:
        raise URDFError(f"{path}: link '{name}': mass {mass} is outside [0, {MAX_MASS:g}] kg")
    inertia = inertial.find("inertia")
    if inertia is None:
        raise URDFError(f"{path}: link '{name}': <inertial> without <inertia>")
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    ixx, ixy, ixz, iyy, iyz, izz = (
        _number(inertia, k, f"link '{name}' inertia", path) for k in keys
    )
    matrix = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if abs(matrix).max() > MAX_INERTIA:
        raise URDFError(
            f"{path}: link '{name}': an inertia component exceeds {MAX_INERTIA:g} kg m^2"
        )
    moments = np.linalg.eigvalsh(matrix)  # ascending
    if moments[0] < -1e-12 * max(1.0, abs(matrix).max()):
        raise URDFError(f"{path}: link '{name}': inertia matrix is not positive semi-definite")
    if moments[0] + moments[1] < moments[2] * (1 - 1e-9):
        warnings.warn(
            f"{path}: link '{name}': its principal moments of inertia "
            f"{np.round(moments, 9).tolist()} break the triangle inequality (the two smaller "
            "must add up to the largest): no rigid body has them. Pinocchio simulates the "
            "tensor as written; MuJoCo refuses it and PyBullet's dynamics differ from it",
            stacklevel=4,
        )
    return mass


def _check_structure(root: ET.Element, path: Path, dirs: Sequence[Path] = ()) -> None:
    links = {}
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise URDFError(f"{path}: <link> without a name")
        if name in links:
            raise URDFError(f"{path}: duplicate link '{name}'")
        links[name] = link
    if not links:
        raise URDFError(f"{path}: no <link> elements")
    masses = {name: _check_inertial(link, path) for name, link in links.items()}
    for link in links.values():
        _check_geometry(link, path, dirs)

    children: dict[str, list[tuple[str, str]]] = {name: [] for name in links}
    parent_of: dict[str, str] = {}
    joint_names = set()
    moved: list[tuple[str, str]] = []  # (joint, child link) of every revolute joint
    for joint in root.findall("joint"):
        name, kind = joint.get("name"), joint.get("type")
        if not name:
            raise URDFError(f"{path}: <joint> without a name")
        if name in joint_names:
            raise URDFError(f"{path}: duplicate joint '{name}'")
        joint_names.add(name)
        if kind not in ("revolute", "continuous", "fixed"):
            raise URDFError(
                f"{path}: joint '{name}' has type '{kind}'; armrl supports planar "
                "arms of 'revolute', 'continuous' and 'fixed' joints only"
            )
        kind = "fixed" if kind == "fixed" else "revolute"  # continuous: unlimited revolute
        par, chi = joint.find("parent"), joint.find("child")
        if par is None or chi is None:
            raise URDFError(f"{path}: joint '{name}' needs <parent> and <child>")
        p, c = par.get("link"), chi.get("link")
        for role, link in (("parent", p), ("child", c)):
            if link not in links:
                raise URDFError(f"{path}: joint '{name}': {role} link '{link}' does not exist")
        if c in parent_of:
            raise URDFError(f"{path}: link '{c}' is the child of two joints")
        parent_of[c] = p
        children[p].append((c, kind))
        _check_origin(joint, f"joint '{name}'", path)
        if kind == "revolute":
            axis = joint.find("axis")
            xyz = _floats(
                axis.get("xyz") if axis is not None else "1 0 0", 3, f"joint '{name}' axis", path
            )
            size = max(map(abs, xyz))  # not a norm: it would overflow on 1e308
            if size < 1e-9:
                raise URDFError(f"{path}: joint '{name}': zero axis")
            if size > 1e150:  # urdfdom's normalisation would overflow to a zero axis
                raise URDFError(f"{path}: joint '{name}': axis {xyz} is too large to normalise")
            limit = joint.find("limit")
            continuous = joint.get("type") == "continuous"
            if limit is None and not continuous:
                raise URDFError(f"{path}: joint '{name}': revolute joint without <limit>")
            if not continuous:
                lo = _number(limit, "lower", f"joint '{name}' limit", path)
                hi = _number(limit, "upper", f"joint '{name}' limit", path)
                if lo > hi:
                    raise URDFError(
                        f"{path}: joint '{name}': limit lower {lo} is not below upper {hi}"
                    )
            for attr in ("effort", "velocity") if limit is not None else ():
                # urdfdom requires both of a revolute joint; 0: none given
                if limit.get(attr) is None and continuous:
                    continue
                if _number(limit, attr, f"joint '{name}' limit", path) < 0:
                    raise URDFError(f"{path}: joint '{name}': limit {attr} must be >= 0")
            moved.append((name, c))
    roots = [name for name in links if name not in parent_of]
    if len(roots) != 1:
        raise URDFError(f"{path}: expected one root link, found {len(roots)}: {roots[:5]}")
    order = _tree_order(roots[0], children)
    if len(order) != len(links):
        loose = sorted(set(links) - set(order))
        raise URDFError(
            f"{path}: links {loose[:5]} are not connected to the root link "
            f"'{roots[0]}': their joints form a loop"
        )
    # only now is every fixed joint known, whatever the order of the file
    for name, c in moved:
        if _welded_mass(c, children, masses) <= 0:
            raise URDFError(
                f"{path}: joint '{name}' moves link '{c}', which has no mass "
                "(add an <inertial> with mass > 0)"
            )
    _check_chain(order, children, path)


def _unlimit(root: ET.Element, path: Path) -> list[str]:
    """Make every joint without limits a revolute joint of range ``[-pi, pi]``, in place;
    return their names.

    Those are ``continuous`` joints, and ``revolute`` ones whose limits give no range
    (``lower == upper``, as exporters write ``0 0`` for "none"), with a warning.  For
    Pinocchio they are then revolute joints with one coordinate, the angle (not its
    ``(cos, sin)`` pair), which armrl keeps in ``[-pi, pi)`` (:attr:`Arm.continuous`).
    """
    names = []
    for joint in root.findall("joint"):
        limit = joint.find("limit")
        if joint.get("type") == "revolute":
            if float(limit.get("lower")) != float(limit.get("upper")):
                continue
            warnings.warn(
                f"{path}: joint '{joint.get('name')}': its limits lower = upper = "
                f"{limit.get('lower')} give no range; it is taken as a joint without limits",
                stacklevel=4,
            )
        elif joint.get("type") != "continuous":
            continue
        if limit is None:
            limit = ET.SubElement(joint, "limit")
        joint.set("type", "revolute")
        limit.set("lower", repr(-math.pi))
        limit.set("upper", repr(math.pi))
        for attr in ("effort", "velocity"):
            limit.set(attr, limit.get(attr, "0"))
        names.append(joint.get("name"))
    return names


def _tree_order(root: str, children: dict[str, list[tuple[str, str]]]) -> list[str]:
    """The links of the tree below ``root``, every link before its children.

    Without recursion, so that long chains of fixed links cannot exhaust the stack;
    every link has at most one parent, so this visits each link once.
    """
    order, stack = [], [root]
    while stack:
        link = stack.pop()
        order.append(link)
        stack.extend(c for c, _ in children[link])
    return order


def _welded_mass(
    link: str, children: dict[str, list[tuple[str, str]]], masses: dict[str, float]
) -> float:
    """Mass of ``link`` and of every link welded to it by fixed joints."""
    total, stack = 0.0, [link]
    while stack:
        here = stack.pop()
        total += masses[here]
        stack.extend(c for c, kind in children[here] if kind == "fixed")
    return total


def _check_chain(order: list[str], children: dict[str, list[tuple[str, str]]], path: Path) -> None:
    moves: dict[str, bool] = {}  # whether a revolute joint hangs anywhere below the link
    for link in reversed(order):  # children first
        moves[link] = any(kind == "revolute" or moves[c] for c, kind in children[link])
    count = 0
    for link in order:
        moving = [c for c, kind in children[link] if kind == "revolute" or moves[c]]
        if len(moving) > 1:
            raise URDFError(
                f"{path}: link '{link}' branches into {len(moving)} moving chains; "
                "armrl supports a single serial chain"
            )
        count += sum(kind == "revolute" for _, kind in children[link])
    if count == 0:
        raise URDFError(f"{path}: no revolute joint: nothing moves")


class Arm:
    """A planar serial arm: Pinocchio model, collision geometry and kinematics.

    Parameters
    ----------
    path
        The URDF file.  Prefer :func:`load_arm`.
    gravity
        World gravity ``(3,)`` in m/s^2, world -z by default.  Its part in the arm's
        plane acts on the arm: none for an arm in the horizontal plane, all of it for an
        arm in a vertical one.
    tip_frame
        Name of the frame whose origin is the end effector.  By default the
        frame of a fixed leaf link on the last moving link farthest from the
        last joint; failing that, the far end of the last link's collision
        cylinder; failing that, the centre of its collision shape farthest from
        the last joint (a pendulum's bob).
    package_dirs
        Folders searched first for the packages of ``package://`` mesh URIs, before
        ``ROS_PACKAGE_PATH`` and the installed description packages
        (:func:`armrl.model.packages.package_dirs`).

    Attributes
    ----------
    model, collision_model, visual_model
        Pinocchio's kinematic model and geometry models, in the plane frame.
    plane
        The rotation ``(3, 3)`` from world to plane coordinates (:mod:`armrl.model.plane`):
        the identity for an arm whose axes are along world z.
    gravity
        World gravity ``(3,)``; ``model.gravity`` holds it in plane coordinates.
    n_joints, joint_names, lower, upper, effort, velocity_limit
        The moving joints and their URDF limits, as numpy arrays; an effort or velocity
        of 0 is one the URDF does not give (a scene fills in the effort: ``sim.max_torque``).
    continuous
        ``(n,)`` bool: joints without limits (``continuous``, or revolute with
        ``lower == upper``).  Their angles are kept in ``[-pi, pi)``, the range ``lower``
        and ``upper`` give them; they have no joint-limit events.
    cylinders
        The :class:`LinkCylinder` of every collision cylinder.
    package_dirs
        Every folder searched for ``package://`` URIs, in order.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        gravity=GRAVITY,
        tip_frame: str | None = None,
        package_dirs: Iterable[str | os.PathLike] = (),
    ) -> None:
        self.path = Path(path)
        self.package_dirs = packages.package_dirs(package_dirs)
        root = _parse_xml(self.path)
        _check_structure(root, self.path, self.package_dirs)
        unlimited = _unlimit(root, self.path)
        xml = packages.loadable_xml(root, self.path, self.package_dirs)
        if xml is None and unlimited:
            xml = ET.tostring(root, encoding="unicode")
        kinds = [pin.GeometryType.COLLISION, pin.GeometryType.VISUAL]
        try:
            if xml is None:
                model, collision, visual = pin.buildModelsFromUrdf(
                    str(self.path), str(self.path.parent), geometry_types=kinds
                )
            else:  # its mesh URIs written out as the files checked
                model = pin.buildModelFromXML(xml)
                collision, visual = (
                    pin.buildGeomFromUrdfString(
                        model, xml, kind, package_dirs=[str(self.path.parent)]
                    )
                    for kind in kinds
                )
        except Exception as exc:  # Pinocchio raises plain RuntimeError / ValueError
            raise URDFError(f"{self.path}: Pinocchio cannot load it: {exc}") from None
        self._check_joints(model)
        self.plane = plane_of(model, self.path)  # world -> plane coordinates (armrl.model.plane)
        to_plane_frame(model, [collision, visual], self.plane)
        self.gravity = np.asarray(gravity, dtype=float)  # in the world frame
        model.gravity.linear = self.plane @ self.gravity
        self.model, self.collision_model, self.visual_model = model, collision, visual
        self.data = model.createData()
        self.n_joints = model.nv
        self.joint_names = [model.names[j] for j in range(1, model.njoints)]
        self.lower = model.lowerPositionLimit.copy()
        self.upper = model.upperPositionLimit.copy()
        self.effort = model.effortLimit.copy()
        self.velocity_limit = model.velocityLimit.copy()
        self.continuous = np.array([name in unlimited for name in self.joint_names], dtype=bool)
        self._placements = [model.jointPlacements[j] for j in range(1, model.njoints)]
        self._rot0 = np.array([p.rotation for p in self._placements])
        self._pos0 = np.array([p.translation for p in self._placements])
        self._axes = self._check_planar()
        self.cylinders = self._cylinders()
        self.tip_joint, self.tip_local = self._tip(tip_frame)
        self.plane_z = float(self.joint_frames(np.zeros(self.n_joints))[1][0, 2])
        self._pool: pin.ModelPool | None = None
        if np.any(model.damping != 0) or np.any(model.friction != 0):
            warnings.warn(
                f"{self.path}: joint <dynamics> damping and friction are ignored "
                "(armrl simulates the rigid-body dynamics only)",
                stacklevel=3,
            )

    # -- model checks ---------------------------------------------------------------------------
    def _check_joints(self, model: pin.Model) -> None:
        """One degree of freedom per joint, in one chain (before the plane is found)."""
        if model.nq != model.nv or model.njoints - 1 != model.nv:
            raise URDFError(f"{self.path}: expected one degree of freedom per joint")
        for j in range(1, model.njoints):
            if model.parents[j] != j - 1:
                raise URDFError(f"{self.path}: joints do not form one chain")

    def _check_planar(self) -> np.ndarray:
        """The joints' local axes, checked to be along the plane frame's z; and that each
        joint moves mass with inertia about its axis."""
        model = self.model
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        axes = []
        for k, w in enumerate(world_axes(model)):
            if abs(abs(w[2]) - 1.0) > _AXIS_TOL or np.linalg.norm(w[:2]) > _AXIS_TOL:
                raise URDFError(  # plane_of has made every axis parallel to z: a bug if here
                    f"{self.path}: joint '{model.names[k + 1]}' turns about "
                    f"{np.round(w, 6).tolist()} in the plane frame, not about its z"
                )
            # the joint's local axis: the axis rotated back into the joint frame
            axes.append(data.oMi[k + 1].rotation.T @ w)
        inertias = model.inertias
        for j in range(1, model.njoints):
            # rotational inertia of the moved body about the joint's own axis: a point mass
            # off the axis counts, the COM inertia about the joint frame's z does not suffice
            a = axes[j - 1]
            about_axis = float(a @ inertias[j].matrix()[3:, 3:] @ a)
            if inertias[j].mass <= 0 or about_axis <= 1e-12 * inertias[j].mass:
                raise URDFError(
                    f"{self.path}: joint '{model.names[j]}' moves no mass or no "
                    "inertia about its axis"
                )
        return np.array(axes)

    def _cylinders(self) -> list[LinkCylinder]:
        out = []
        for g in self.collision_model.geometryObjects:
            if g.parentJoint == 0 or not hasattr(g.geometry, "halfLength"):
                continue
            half = g.geometry.halfLength
            rot, trans = g.placement.rotation, g.placement.translation
            out.append(
                LinkCylinder(
                    g.name,
                    g.parentJoint - 1,
                    trans - half * rot[:, 2],
                    trans + half * rot[:, 2],
                    float(g.geometry.radius),
                )
            )
        return out

    def _tip(self, tip_frame: str | None) -> tuple[int, np.ndarray]:
        model, last = self.model, self.model.njoints - 1
        if tip_frame is not None:
            if not model.existFrame(tip_frame):
                raise URDFError(f"{self.path}: tip frame '{tip_frame}' does not exist")
            frame = model.frames[model.getFrameId(tip_frame)]
            return frame.parentJoint - 1, frame.placement.translation.copy()
        parents = {f.parentFrame for f in model.frames}
        leaves = [
            f
            for i, f in enumerate(model.frames)
            if f.type == pin.FrameType.BODY
            and f.parentJoint == last
            and i not in parents
            and model.frames[f.parentFrame].type == pin.FrameType.FIXED_JOINT
        ]
        if leaves:
            best = max(leaves, key=lambda f: np.linalg.norm(f.placement.translation[:2]))
            return last - 1, best.placement.translation.copy()
        ends = [
            c.end if np.linalg.norm(c.end[:2]) >= np.linalg.norm(c.start[:2]) else c.start
            for c in self.cylinders
            if c.joint == last - 1
        ]
        if not ends:  # any other collision shape: its centre (a pendulum's bob)
            ends = [
                g.placement.act(_shape_centre(g.geometry))
                for g in self.collision_model.geometryObjects
                if g.parentJoint == last
            ]
        if not ends or max(np.linalg.norm(p[:2]) for p in ends) < 1e-9:
            raise URDFError(
                f"{self.path}: cannot find the end effector: add a fixed tip link "
                "or a collision shape off the last joint's axis to the last link"
            )
        return last - 1, max(ends, key=lambda p: np.linalg.norm(p[:2])).copy()

    # -- kinematics -----------------------------------------------------------------------------
    def joint_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotation ``(..., n, 3, 3)`` and origin ``(..., n, 3)`` of every joint frame.

        Parameters
        ----------
        q
            Joint angles, ``(n,)`` or ``(B, n)``.
        """
        q = np.asarray(q, dtype=float)
        batch = q.shape[:-1]
        c, s = np.cos(q), np.sin(q)
        rot = np.empty(batch + (self.n_joints, 3, 3))
        pos = np.empty(batch + (self.n_joints, 3))
        r_prev = np.broadcast_to(np.eye(3), batch + (3, 3))
        p_prev = np.zeros(batch + (3,))
        for k in range(self.n_joints):
            a = self._axes[k]
            skew = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            rq = (
                np.eye(3)
                + s[..., k, None, None] * skew
                + (1 - c[..., k, None, None]) * (skew @ skew)
            )
            p_prev = p_prev + np.einsum("...ij,j->...i", r_prev, self._pos0[k])
            r_prev = np.einsum("...ij,jk,...kl->...il", r_prev, self._rot0[k], rq)
            rot[..., k, :, :], pos[..., k, :] = r_prev, p_prev
        return rot, pos

    def points(self, q: np.ndarray, joint: int, local: np.ndarray) -> np.ndarray:
        """World positions ``(..., 3)`` of a point fixed in joint ``joint``'s frame."""
        rot, pos = self.joint_frames(q)
        return pos[..., joint, :] + np.einsum("...ij,j->...i", rot[..., joint, :, :], local)

    def end_effector(self, q: np.ndarray) -> np.ndarray:
        """End-effector position in the plane: ``(2,)`` for ``(n,)``, ``(B, 2)`` for ``(B, n)``."""
        return self.points(q, self.tip_joint, self.tip_local)[..., :2]

    def segments(self, q: np.ndarray) -> np.ndarray:
        """Ends of every collision cylinder's axis in the plane, ``(..., m, 2, 2)``."""
        rot, pos = self.joint_frames(q)
        out = []
        for cyl in self.cylinders:
            r, p = rot[..., cyl.joint, :, :], pos[..., cyl.joint, :]
            a = p + np.einsum("...ij,j->...i", r, cyl.start)
            b = p + np.einsum("...ij,j->...i", r, cyl.end)
            out.append(np.stack([a[..., :2], b[..., :2]], axis=-2))
        return np.stack(out, axis=-3)

    def reach(self) -> tuple[float, float]:
        """Inner and outer radius of the reachable annulus about the first joint (no limits)."""
        rot, pos = self.joint_frames(np.zeros(self.n_joints))
        tip = pos[self.tip_joint] + rot[self.tip_joint] @ self.tip_local
        lengths = [
            np.linalg.norm((pos[k + 1] if k + 1 < self.n_joints else tip)[:2] - pos[k, :2])
            for k in range(self.n_joints)
        ]
        outer = float(sum(lengths))
        inner = max(0.0, 2 * max(lengths) - outer)
        return inner, outer

    @property
    def base_xy(self) -> np.ndarray:
        """Position of the first joint in the plane, ``(2,)``."""
        return self._pos0[0, :2].copy()

    # -- dynamics -------------------------------------------------------------------------------
    def forward_dynamics(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, threads: int = 1
    ) -> np.ndarray:
        """Joint accelerations by Pinocchio's articulated-body algorithm (ABA).

        Parameters
        ----------
        q, dq, tau
            Angles (rad), velocities (rad/s) and torques (Nm), each ``(n,)`` or ``(B, n)``.
        threads
            Threads for ``pin.abaInParallel`` on a batch.

        Returns
        -------
        numpy.ndarray
            ``ddq`` of the same shape as ``q``.
        """
        q, dq, tau = (np.asarray(x, dtype=float) for x in (q, dq, tau))
        if q.ndim == 1:
            return pin.aba(self.model, self.data, q, dq, tau).copy()
        out = np.empty_like(q)
        self.aba_batch(
            np.ascontiguousarray(q),
            np.ascontiguousarray(dq),
            np.ascontiguousarray(tau),
            out,
            threads,
        )
        return out

    def aba_batch(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, out: np.ndarray, threads: int = 1
    ) -> None:
        """ABA on C-contiguous ``(B, n)`` arrays, written into ``out`` without copies."""
        if self._pool is None or self._pool.size() < threads:
            self._pool = pin.ModelPool(self.model, max(threads, 1))
        pin.abaInParallel(threads, self._pool, q.T, dq.T, tau.T, out.T)

    def kinetic_energy(self, q: np.ndarray, dq: np.ndarray) -> float:
        """Kinetic energy (J) of one state, by Pinocchio."""
        return float(
            pin.computeKineticEnergy(
                self.model, self.data, np.asarray(q, float), np.asarray(dq, float)
            )
        )

    def __repr__(self) -> str:
        return f"Arm({str(self.path)!r}, joints={self.joint_names})"


def load_arm(
    path: str | os.PathLike,
    gravity=GRAVITY,
    tip_frame: str | None = None,
    package_dirs: Iterable[str | os.PathLike] = (),
) -> Arm:
    """Load a planar serial arm from a URDF file, or a packaged arm by name
    (``"two_link"``, ``"three_link"``: :func:`armrl.model.data.packaged_names`).

    ``package://`` mesh URIs are looked up in ``package_dirs`` first, then in
    ``ROS_PACKAGE_PATH`` and the installed description packages (:class:`Arm`).

    Raises
    ------
    armrl.URDFError
        If the file is missing, malformed or not a planar serial arm, or holds numbers
        no arm has (non-finite ones, origins beyond :data:`MAX_OFFSET` m, masses beyond
        :data:`MAX_MASS` kg, inertias beyond :data:`MAX_INERTIA` kg m^2), or a mesh URI
        that no package folder resolves; the message names the file and the fault.
    """
    found = resolve("urdf", path)
    if not found.exists() and found.suffix == "":
        raise URDFError(
            f"{found}: file not found, and no packaged arm has that name "
            f"({', '.join(packaged_names('urdf'))})"
        )
    return Arm(found, gravity=gravity, tip_frame=tip_frame, package_dirs=package_dirs)
