"""Tests that every bad URDF is refused with a :class:`armrl.URDFError`.

What is cross-checked
---------------------
Each case is a small mutation of one valid two-link URDF (:data:`VALID`, which is
checked to load).  For every case :func:`armrl.load_arm` must raise
:class:`armrl.URDFError` -- a :class:`ValueError` -- and nothing else, and the
message must name the file and contain a word that tells the fault: missing file,
malformed XML, wrong root, non-planar axes (also a z axis turned away by the origin),
unsupported joint types, missing or empty limits, massless moving links, negative
mass, non-finite numbers anywhere, ``<capsule>``, branching trees, two roots,
duplicate names, a link with two parents, XML entity bombs (which must fail fast:
within 10 s on a loaded machine, where unprotected parsing runs for minutes), and
visual meshes outside the URDF's folder or missing.  Two hypothesis fuzzes check
that damaged files load as a planar arm or raise ``URDFError``, never anything
else: one edits characters, the other elements and attributes (drops, duplicates
and renames elements; drops, duplicates and corrupts attributes; puts extreme and
non-finite numbers into numeric ones).
"""

from __future__ import annotations

import os
import re
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armrl import URDFError, load_arm

INERTIA = '<inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0105" iyz="0" izz="0.0105"/>'
CYLINDER = '<geometry><cylinder radius="0.03" length="0.5"/></geometry>'
VALID = f"""<?xml version="1.0"?>
<robot name="two_link">
  <link name="base">
    <visual><geometry><cylinder radius="0.06" length="0.08"/></geometry></visual>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="100" velocity="50"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      {INERTIA}
    </inertial>
    <collision><origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>{CYLINDER}</collision>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" effort="100" velocity="50"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      {INERTIA}
    </inertial>
    <collision><origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>{CYLINDER}</collision>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0.5 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
"""

J1 = '<joint name="joint1" type="revolute">'
J2 = '<joint name="joint2" type="revolute">'
J1_ORIGIN = '<origin xyz="0 0 0" rpy="0 0 0"/>\n    <axis xyz="0 0 1"/>'
J2_ORIGIN = '<origin xyz="0.5 0 0" rpy="0 0 0"/>\n    <axis xyz="0 0 1"/>'
J1_LIMIT = '<limit lower="-2.8" upper="2.8" effort="100" velocity="50"/>'
L1_INERTIAL = (
    '<inertial>\n      <origin xyz="0.25 0 0" rpy="0 0 0"/>\n      <mass value="0.5"/>\n'
    f"      {INERTIA}\n    </inertial>"
)
L1_MASS = '<mass value="0.5"/>'
BASE_VISUAL = '<geometry><cylinder radius="0.06" length="0.08"/></geometry>'
TIP = '<link name="tip"/>'
END = "</robot>"
LINK3 = f'<link name="link3"><inertial><mass value="0.2"/>{INERTIA}</inertial></link>'
JOINT3 = (
    '<joint name="joint3" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
    '<origin xyz="0.5 0 0"/><axis xyz="0 0 1"/>'
    '<limit lower="-1" upper="1" effort="10" velocity="10"/></joint>'
)


def mutate(*edits: tuple[str, str]) -> str:
    """``VALID`` with each ``(old, new)`` edit applied once; each ``old`` must be there."""
    text = VALID
    for old, new in edits:
        assert old in text, f"mutation does not apply: {old!r}"
        text = text.replace(old, new, 1)
    assert text != VALID
    return text


def write(tmp_path: Path, text: str | bytes, name: str = "arm.urdf") -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def refused(path: Path, word: str, **kwargs) -> str:
    """Load ``path``, expect a ``URDFError`` naming it and containing ``word`` (a regex),
    with no numerical warning on the way."""
    with warnings.catch_warnings(), pytest.raises(URDFError) as info:
        warnings.simplefilter("error", RuntimeWarning)
        load_arm(path, **kwargs)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert type(info.value) is URDFError
    assert str(path) in message, message
    assert re.search(word, message, flags=re.IGNORECASE), message
    return message


def test_valid_loads(tmp_path: Path) -> None:
    arm = load_arm(write(tmp_path, VALID))
    assert arm.joint_names == ["joint1", "joint2"]
    np.testing.assert_allclose(arm.end_effector(np.zeros(2)), [1.0, 0.0])


def test_urdf_error_is_a_value_error() -> None:
    assert issubclass(URDFError, ValueError)


# -- one mutation of VALID per case: (edits, word in the message) ---------------------------------
NUMBER_FIELDS = {  # id: (element, its text with {} where a number goes)
    "joint-xyz": (J1_ORIGIN, J1_ORIGIN.replace('xyz="0 0 0"', 'xyz="0 {} 0"')),
    "joint-rpy": (J2_ORIGIN, J2_ORIGIN.replace('rpy="0 0 0"', 'rpy="0 0 {}"')),
    "axis": (J1_ORIGIN, J1_ORIGIN.replace('axis xyz="0 0 1"', 'axis xyz="0 0 {}"')),
    "mass": (L1_MASS, '<mass value="{}"/>'),
    "inertia": (INERTIA, INERTIA.replace('izz="0.0105"', 'izz="{}"')),
    "inertial-xyz": (L1_INERTIAL, L1_INERTIAL.replace('xyz="0.25 0 0"', 'xyz="{} 0 0"')),
    "limit-lower": (J1_LIMIT, J1_LIMIT.replace('lower="-2.8"', 'lower="{}"')),
    "limit-upper": (J1_LIMIT, J1_LIMIT.replace('upper="2.8"', 'upper="{}"')),
    "limit-effort": (J1_LIMIT, J1_LIMIT.replace('effort="100"', 'effort="{}"')),
    "limit-velocity": (J1_LIMIT, J1_LIMIT.replace('velocity="50"', 'velocity="{}"')),
    "cylinder": (CYLINDER, CYLINDER.replace('radius="0.03"', 'radius="{}"')),
}
NON_FINITE = [
    pytest.param([(old, new.format(value))], "non-finite", id=f"{name}-{value}")
    for value in ("nan", "inf", "-inf", "NaN", "infinity")
    for name, (old, new) in NUMBER_FIELDS.items()
]

MUTATIONS = [
    # an axis whose normalisation would overflow (urdfdom would make it zero)
    pytest.param(
        [(J1_ORIGIN, J1_ORIGIN.replace('axis xyz="0 0 1"', 'axis xyz="0 0 1e308"'))],
        "too large to normalise",
        id="axis-1e308",
    ),
    # a joint origin beyond any arm (norms of it would overflow)
    pytest.param(
        [(J2_ORIGIN, J2_ORIGIN.replace('xyz="0.5 0 0"', 'xyz="0.5 1e308 0"'))],
        "m from its frame",
        id="joint-origin-1e308",
    ),
    # not planar
    pytest.param(
        [(J1_ORIGIN, J1_ORIGIN.replace("0 0 1", "1 0 0"))], "not about z|planar", id="axis-x"
    ),
    pytest.param(
        [(J2_ORIGIN, J2_ORIGIN.replace("0 0 1", "0 1 0"))], "not about z|planar", id="axis-y"
    ),
    pytest.param(
        [(J2_ORIGIN, J2_ORIGIN.replace("0 0 1", "0 0.001 1"))],
        "not about z|planar",
        id="axis-slightly-tilted",
    ),
    pytest.param(
        [(J2_ORIGIN, J2_ORIGIN.replace('rpy="0 0 0"', 'rpy="0 0.2 0"'))],
        "not about z|planar",
        id="axis-z-pitched-by-rpy",
    ),
    pytest.param(
        [(J1_ORIGIN, J1_ORIGIN.replace('\n    <axis xyz="0 0 1"/>', ""))],
        "not about z|planar",
        id="axis-missing-defaults-to-x",
    ),
    pytest.param([(J1_ORIGIN, J1_ORIGIN.replace("0 0 1", "0 0 0"))], "zero axis", id="axis-zero"),
    # joint types
    *[
        pytest.param(
            [(J2, J2.replace("revolute", kind))], f"type '{kind}'", id=f"type-{kind or 'empty'}"
        )
        for kind in ("prismatic", "floating", "planar", "spherical", "")  # continuous loads
    ],
    pytest.param([(J2, '<joint name="joint2">')], "type 'None'", id="type-missing"),
    # limits
    pytest.param([(J1_LIMIT, "")], "without <limit>", id="limit-missing"),
    pytest.param(
        [(J1_LIMIT, J1_LIMIT.replace('lower="-2.8"', 'lower="3"'))],
        "not below",
        id="limit-reversed",
    ),
    pytest.param([(J1_LIMIT, J1_LIMIT.replace('lower="-2.8" ', ""))], "lower", id="limit-no-lower"),
    pytest.param(
        [(J1_LIMIT, J1_LIMIT.replace('effort="100"', 'effort="-1"'))],
        "effort",
        id="limit-negative-effort",
    ),
    pytest.param(
        [(J1_LIMIT, J1_LIMIT.replace('velocity="50"', 'velocity="-1"'))],
        "velocity",
        id="limit-negative-velocity",
    ),
    pytest.param(
        [(J1_LIMIT, J1_LIMIT.replace(' effort="100"', ""))],
        "missing attribute 'effort'",
        id="limit-no-effort",
    ),
    pytest.param(
        [(J1_LIMIT, J1_LIMIT.replace(' velocity="50"', ""))],
        "missing attribute 'velocity'",
        id="limit-no-velocity",
    ),
    # mass and inertia
    pytest.param([(L1_INERTIAL, "")], "no mass", id="moving-link-without-inertial"),
    pytest.param([(L1_MASS, '<mass value="0"/>')], "no mass", id="moving-link-zero-mass"),
    pytest.param([(L1_MASS, '<mass value="-0.5"/>')], r"mass -0.5 is outside", id="negative-mass"),
    pytest.param([(L1_MASS, '<mass value="1e308"/>')], r"mass 1e\+308 is outside", id="mass-1e308"),
    pytest.param(
        [(INERTIA, INERTIA.replace('izz="0.0105"', 'izz="1e308"'))],
        "inertia component exceeds",
        id="inertia-1e308",
    ),
    pytest.param([(L1_MASS, "")], "without <mass>", id="inertial-without-mass"),
    pytest.param([(L1_MASS, "<mass/>")], "missing attribute 'value'", id="mass-without-value"),
    pytest.param([(INERTIA, "")], "without <inertia>", id="inertial-without-inertia"),
    pytest.param(
        [(INERTIA, INERTIA.replace('ixx="0.0002"', 'ixx="-0.0002"'))],
        "positive semi-definite",
        id="inertia-negative",
    ),
    pytest.param(
        [(INERTIA, INERTIA.replace('ixy="0"', 'ixy="0.5"'))],
        "positive semi-definite",
        id="inertia-indefinite",
    ),
    pytest.param(
        [
            (
                L1_INERTIAL,
                L1_INERTIAL.replace('xyz="0.25 0 0"', 'xyz="0 0 0.1"').replace(
                    INERTIA, '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>'
                ),
            )
        ],
        "inertia about its axis",
        id="point-mass-on-the-axis",
    ),
    # numbers
    *NON_FINITE,
    pytest.param([(L1_MASS, '<mass value="heavy"/>')], "not a list of numbers", id="mass-text"),
    pytest.param(
        [(J1_ORIGIN, J1_ORIGIN.replace('xyz="0 0 0"', 'xyz="0 0"'))],
        "expected 3",
        id="xyz-two-numbers",
    ),
    pytest.param(
        [(J1_ORIGIN, J1_ORIGIN.replace('xyz="0 0 0"', 'xyz="0,0,0"'))],
        "not a list of numbers",
        id="xyz-commas",
    ),
    # geometry
    pytest.param(
        [(CYLINDER, '<geometry><capsule radius="0.03" length="0.5"/></geometry>')],
        "capsule",
        id="capsule",
    ),
    pytest.param(
        [(BASE_VISUAL, '<geometry><capsule radius="0.06" length="0.08"/></geometry>')],
        "capsule",
        id="capsule-visual",
    ),
    pytest.param(
        [(CYLINDER, '<geometry><cone radius="0.03" length="0.5"/></geometry>')],
        "unknown shape",
        id="unknown-shape",
    ),
    pytest.param(
        [(CYLINDER, '<geometry><sphere radius="0.1"/><box size="1 1 1"/></geometry>')],
        "exactly one shape",
        id="two-shapes",
    ),
    pytest.param([(CYLINDER, "")], "exactly one shape", id="no-geometry"),
    pytest.param(
        [(CYLINDER, CYLINDER.replace('length="0.5"', 'length="0"'))],
        "must be > 0",
        id="cylinder-zero-length",
    ),
    pytest.param(
        [(CYLINDER, '<geometry><box size="0.5 0 0.1"/></geometry>')], "must be > 0", id="box-flat"
    ),
    pytest.param(
        [(CYLINDER, '<geometry><sphere radius="-1"/></geometry>')],
        "must be > 0",
        id="sphere-negative",
    ),
    pytest.param(
        [(CYLINDER, '<geometry><mesh filename="link.stl"/></geometry>')],
        "collision 0: mesh file 'link.stl' not found",
        id="mesh-collision-missing",
    ),
    pytest.param(
        [(CYLINDER, '<geometry><mesh filename="link.stl" scale="1 0 1"/></geometry>')],
        r"mesh scale \[1.0, 0.0, 1.0\]: every factor must be nonzero",
        id="mesh-scale-zero",
    ),
    pytest.param(
        [(BASE_VISUAL, "<geometry><mesh/></geometry>")],
        "without filename",
        id="mesh-without-filename",
    ),
    pytest.param(
        [(BASE_VISUAL, '<geometry><mesh filename="package://arm/base.stl"/></geometry>')],
        "no package 'arm' holding 'base.stl'",
        id="mesh-package-uri-unresolved",
    ),
    pytest.param(
        [(BASE_VISUAL, '<geometry><mesh filename="http://x.org/b.stl"/></geometry>')],
        "not supported",
        id="mesh-http-uri",
    ),
    pytest.param(
        [(BASE_VISUAL, '<geometry><mesh filename="base.stl"/></geometry>')],
        "not found",
        id="mesh-missing",
    ),
    pytest.param(
        [(BASE_VISUAL, '<geometry><mesh filename="file://meshes/base.stl"/></geometry>')],
        "not found",
        id="mesh-file-uri-missing",
    ),
    # tree structure
    pytest.param(
        [(TIP, TIP + LINK3 + JOINT3.format(parent="link1", child="link3"))],
        "branches",
        id="branching",
    ),
    pytest.param(
        [(TIP, TIP + LINK3 + JOINT3.format(parent="base", child="link3"))],
        "branches",
        id="branching-at-root",
    ),
    pytest.param([(TIP, TIP + LINK3)], "root", id="two-roots"),
    pytest.param(
        [
            (
                TIP,
                TIP
                + LINK3
                + LINK3.replace("link3", "link4")
                + JOINT3.format(parent="link3", child="link4")
                + JOINT3.format(parent="link4", child="link3").replace("joint3", "j4"),
            )
        ],
        "not connected to the root",
        id="detached-loop",
    ),
    pytest.param([(TIP, TIP + '<link name="tip"/>')], "duplicate link 'tip'", id="duplicate-link"),
    pytest.param(
        [(TIP, TIP + JOINT3.format(parent="base", child="link2"))],
        "child of two joints",
        id="link-with-two-parents",
    ),
    pytest.param(
        [(TIP, TIP + JOINT3.format(parent="link2", child="base").replace("joint3", "joint2"))],
        "duplicate joint",
        id="duplicate-joint",
    ),
    pytest.param(
        [
            (
                TIP,
                TIP + '<joint name="back" type="fixed"><parent link="tip"/><child link="base"/>'
                "</joint>",
            )
        ],
        "found 0",
        id="cycle",
    ),
    pytest.param(
        [('<parent link="link1"/>', '<parent link="link9"/>')],
        "does not exist",
        id="unknown-parent",
    ),
    pytest.param([('<child link="link2"/>', "")], "needs <parent> and <child>", id="no-child"),
    pytest.param([('<link name="tip"/>', "<link/>")], "without a name", id="link-without-name"),
    pytest.param(
        [(J1, J1.replace("revolute", "fixed")), (J2, J2.replace("revolute", "fixed"))],
        "nothing moves",
        id="all-fixed",
    ),
]


@pytest.mark.parametrize("edits, word", MUTATIONS)
def test_mutation_is_refused(tmp_path: Path, edits, word: str) -> None:
    refused(write(tmp_path, mutate(*edits)), word)


# -- whole-file faults -----------------------------------------------------------------------------
def test_missing_file(tmp_path: Path) -> None:
    refused(tmp_path / "nowhere.urdf", "not found")


def test_directory(tmp_path: Path) -> None:
    folder = tmp_path / "arm.urdf"
    folder.mkdir()
    refused(folder, "cannot read")


@pytest.mark.parametrize(
    "text, word",
    [
        pytest.param("", "malformed", id="empty"),
        pytest.param(VALID[: len(VALID) // 2], "malformed", id="truncated"),
        pytest.param(VALID.replace("</link>", "</lnk>", 1), "malformed", id="mismatched-tag"),
        pytest.param(b"\xff\xfe\x00garbage\x80", "malformed", id="binary"),
        pytest.param("just some text", "malformed", id="not-xml"),
        pytest.param(VALID + "<robot/>", "malformed", id="two-roots-elements"),
        pytest.param(VALID.replace("robot", "sdf"), "expected <robot>", id="root-sdf"),
        pytest.param('<?xml version="1.0"?><model/>', "expected <robot>", id="root-model"),
        pytest.param(
            VALID.replace('<robot name="two_link">', '<robot xmlns="urn:x">'),
            "expected <robot>",
            id="root-namespaced",
        ),
        pytest.param('<robot name="empty"/>', "no <link>", id="no-links"),
    ],
)
def test_bad_file(tmp_path: Path, text, word: str) -> None:
    refused(write(tmp_path, text), word)


def test_too_large(tmp_path: Path) -> None:
    padding = "<!-- " + "x" * 5_100_000 + " -->"
    refused(write(tmp_path, VALID.replace(END, padding + END)), "larger than")


def test_missing_tip_frame(tmp_path: Path) -> None:
    refused(write(tmp_path, VALID), "tip frame 'hand'", tip_frame="hand")


def test_no_end_effector(tmp_path: Path) -> None:
    """No tip link and no collision cylinder on the last link: nothing marks the hand."""
    text = mutate(
        ('<joint name="tip_joint" type="fixed">', "<!--"),
        ('<link name="tip"/>', "-->"),
    )
    last = text.rindex("<collision>")
    text = text[:last] + text[text.index("</collision>", last) + len("</collision>") :]
    refused(write(tmp_path, text), "end effector")


# -- entity bombs ---------------------------------------------------------------------------------
def _laughs(levels: int = 10, fanout: int = 10) -> str:
    entities = ['<!ENTITY lol0 "lol">'] + [
        f'<!ENTITY lol{k} "{f"&lol{k - 1};" * fanout}">' for k in range(1, levels)
    ]
    return "<!DOCTYPE robot [" + "".join(entities) + "]>"


BOMB = VALID.replace('<robot name="two_link">', _laughs() + '<robot name="&lol9;">')
BOMBS = [
    pytest.param(BOMB, id="billion-laughs"),
    pytest.param(BOMB.replace("DOCTYPE", "doctype"), id="billion-laughs-lowercase"),
    pytest.param(
        BOMB.replace('<?xml version="1.0"?>', '<?xml version="1.0" encoding="UTF-16"?>').encode(
            "utf-16"
        ),
        id="billion-laughs-utf16",
    ),
    pytest.param(
        VALID.replace(
            '<robot name="two_link">',
            '<!DOCTYPE r [<!ENTITY x SYSTEM "file:///etc/passwd">]><robot name="&x;">',
        ),
        id="external-entity",
    ),
    pytest.param(
        VALID.replace('<robot name="two_link">', '<!DOCTYPE robot><robot name="two_link">'),
        id="plain-doctype",
    ),
]


@pytest.mark.parametrize("text", BOMBS)
def test_entity_bomb_fails_fast(tmp_path: Path, text) -> None:
    path = write(tmp_path, text)
    start = time.perf_counter()
    refused(path, "DOCTYPE|ENTITY|malformed|amplification")
    assert time.perf_counter() - start < 10.0  # unprotected, it would run for minutes


# -- meshes outside the URDF's folder --------------------------------------------------------------
STL = (
    "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
    "endloop\nendfacet\nendsolid t\n"
)


def _with_mesh(filename: str) -> str:
    return mutate((BASE_VISUAL, f'<geometry><mesh filename="{filename}"/></geometry>'))


@pytest.fixture
def arm_folder(tmp_path: Path) -> Path:
    """``tmp_path/arm/`` for the URDF, with an existing mesh just outside it."""
    (tmp_path / "outside.stl").write_text(STL)
    folder = tmp_path / "arm"
    folder.mkdir()
    return folder


def test_mesh_inside_folder_loads(arm_folder: Path) -> None:
    (arm_folder / "meshes").mkdir()
    (arm_folder / "meshes" / "base.stl").write_text(STL)
    arm = load_arm(write(arm_folder, _with_mesh("meshes/base.stl")))
    assert len(arm.visual_model.geometryObjects) == 1


@pytest.mark.parametrize(
    "filename",
    [
        "../outside.stl",
        "meshes/../../outside.stl",
        "file://../outside.stl",
        "ABSOLUTE",
        "file://ABSOLUTE",
    ],
)
def test_mesh_escaping_folder(arm_folder: Path, filename: str) -> None:
    outside = str((arm_folder.parent / "outside.stl").resolve())
    path = write(arm_folder, _with_mesh(filename.replace("ABSOLUTE", outside)))
    refused(path, "leaves the URDF's folder")


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="no symlinks")
def test_mesh_symlink_escaping_folder(arm_folder: Path) -> None:
    (arm_folder / "link.stl").symlink_to(arm_folder.parent / "outside.stl")
    refused(write(arm_folder, _with_mesh("link.stl")), "leaves the URDF's folder")


def test_mesh_absolute_path_inside_folder_is_refused_too(arm_folder: Path) -> None:
    (arm_folder / "base.stl").write_text(STL)
    inside = str((arm_folder / "base.stl").resolve())
    refused(write(arm_folder, _with_mesh(inside)), "leaves the URDF's folder")


# -- fuzz: damaged files raise URDFError and nothing else ----------------------------------------
def _loads_or_refuses(path: Path) -> None:
    """``path`` loads as a planar arm or raises ``URDFError`` naming it; nothing else, not
    even a numerical warning (an overflow on the way to the answer)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            arm = load_arm(path)
    except URDFError as exc:
        assert str(path) in str(exc)
    else:  # a harmless edit: still a planar arm
        assert arm.n_joints in (1, 2)
        assert arm.end_effector(np.zeros(arm.n_joints)).shape == (2,)


_EDIT = st.tuples(
    st.integers(0, len(VALID) - 1),
    st.sampled_from(["delete", "replace", "insert"]),
    st.sampled_from(list('<>/="-.0123456789eaxyz \n') + ["nan", "1e308", "-"]),
)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(edits=st.lists(_EDIT, min_size=1, max_size=3))
def test_damaged_file_raises_only_urdf_error(tmp_path: Path, edits) -> None:
    text = list(VALID)
    for pos, op, char in edits:
        pos = min(pos, len(text) - 1)
        if op == "delete":
            del text[pos]
        elif op == "replace":
            text[pos] = char
        else:
            text.insert(pos, char)
    _loads_or_refuses(write(tmp_path, "".join(text)))


# -- fuzz: damaged elements and attributes raise URDFError and nothing else --------------------
_TAGS = sorted({e.tag for e in ET.fromstring(VALID).iter()} | {"capsule", "mesh", "box", "sphere"})
_NUMBERS = ["nan", "-nan", "inf", "-inf", "1e308", "-1e308", "1e400", "1e-320", "-0", "0", "-1"]
_TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=8)
_TREE_EDIT = st.tuples(
    st.sampled_from(
        ["drop", "duplicate", "rename", "drop-attr", "duplicate-attr", "corrupt-attr", "number"]
    ),
    st.integers(0, 10**6),  # which element (modulo their number)
    st.integers(0, 10**6),  # which attribute, and which number of a list (modulo)
    st.one_of(st.sampled_from(_NUMBERS), st.sampled_from(_TAGS), _TEXT),  # new tag or value
    st.sampled_from(_NUMBERS),
)


def _edit_tree(root: ET.Element, edits) -> str:
    """Apply ``_TREE_EDIT`` edits to the tree of :data:`VALID`; return the damaged XML."""
    for k, (op, which, attr, value, number) in enumerate(edits):
        parents = {child: parent for parent in root.iter() for child in parent}
        elements = list(root.iter())
        element = elements[which % len(elements)]
        names = sorted(element.attrib)
        name = names[attr % len(names)] if names else None
        if op in ("drop", "duplicate") and element in parents:
            parent = parents[element]
            if op == "drop":
                parent.remove(element)
            else:
                parent.insert(list(parent).index(element), ET.fromstring(ET.tostring(element)))
        elif op == "rename":
            element.tag = value if re.fullmatch(r"[A-Za-z_][\w.-]*", value) else "x"
        elif name is None:
            continue
        elif op == "drop-attr":
            del element.attrib[name]
        elif op == "duplicate-attr":  # XML forbids it; ElementTree cannot hold it: a marker
            element.set(f"dup{k}-{name}", element.get(name))
        elif op == "corrupt-attr":
            element.set(name, value)
        else:  # one number of a numeric attribute made extreme or non-finite
            parts = element.get(name).split() or [""]
            parts[attr % len(parts)] = number
            element.set(name, " ".join(parts))
    return re.sub(r" dup\d+-([\w.-]+)=", r" \1=", ET.tostring(root, encoding="unicode"))


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(edits=st.lists(_TREE_EDIT, min_size=1, max_size=4))
def test_damaged_elements_and_attributes_raise_only_urdf_error(tmp_path: Path, edits) -> None:
    _loads_or_refuses(write(tmp_path, _edit_tree(ET.fromstring(VALID), edits)))
