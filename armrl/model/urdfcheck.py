"""The URDF checked as XML, before Pinocchio sees it: :func:`parse_xml`,
:func:`check_structure` and :func:`unlimit`, for :class:`armrl.model.arm.Arm`.

Every fault a user can make in a file gets a :class:`~armrl.errors.URDFError` naming
the file and the element: entity declarations (an XML bomb fails at once), joint types
other than ``revolute``, ``continuous`` and ``fixed``, a branching chain or a loop,
missing limits, non-finite numbers and numbers no arm has, moving links without mass,
``<capsule>`` tags (urdfdom silently drops them), and mesh files that no path or
``package://`` URI resolves (:mod:`armrl.model.packages`).
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from armrl.errors import URDFError
from armrl.model import packages

MAX_URDF_BYTES = 5_000_000
# beyond these a URDF describes no arm, and the numbers would overflow on the way
MAX_OFFSET = 1e3  # metres from an origin's frame
MAX_MASS = 1e6  # kg per link
MAX_INERTIA = 1e6  # kg m^2, each component of a link's inertia tensor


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


def parse_xml(path: Path) -> ET.Element:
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
            "tensor as written; MuJoCo refuses such a link",
            stacklevel=4,
        )
    return mass


def check_structure(root: ET.Element, path: Path, dirs: Sequence[Path] = ()) -> None:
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


def unlimit(root: ET.Element, path: Path) -> list[str]:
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
