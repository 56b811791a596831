"""Mesh, box and sphere collision geometry (issue 14), checked by coal on the Pinocchio
backend, the fallback of ``BatchSim(backend="auto")`` for arms the compiled planar backend
cannot represent (it has in-plane cylinders only).

The mesh arm is a generated two-link arm whose collision cylinders are replaced by STL
meshes of them (:func:`armrl.model.urdfgen.write_mesh_collision`): each is the prism
inscribed in its cylinder (``sides`` rim vertices on the circle).  Obstacles are prisms
extruded along the plane normal, so a contact decision depends only on the link's
footprint in the plane: the cylinder's is its rectangle, the mesh's lies inside it by
at most the sagitta ``r (1 - cos(pi / sides))`` (0.14 mm for r = 3 cm and 32 sides; with
``sides`` a multiple of 4 a rim vertex lies on each side and the footprints coincide).
Hence the tolerance of the comparison, :func:`band`: coal's answers on the mesh arm must
equal the exact planar answers of the cylinder arm wherever the cylinder's signed
distance lies outside ``[-sagitta - SIGN_BAND, SIGN_BAND]``, where ``SIGN_BAND`` is
coal's GJK tolerance (``tests/test_collision.py``).  Boxes and spheres are exact shapes,
held to ``SIGN_BAND`` alone.

example-robot-data's ``double_pendulum.urdf`` has ``package://`` STL meshes as collision
geometry: it loads, a scene on it steps, and coal's contact decisions on it agree with
python-fcl's (a second FCL binding, reading the STL files with this module's own reader).
"""

from __future__ import annotations

import re
import struct
import sysconfig
import warnings
from pathlib import Path

import fcl
import numpy as np
import pinocchio as pin
import pytest

import armrl
from armrl.cli import main
from armrl.errors import PlanarModelError, URDFError
from armrl.model.collision import OBSTACLE_HEIGHT, CollisionChecker, Obstacle
from armrl.model.scene import scene_from_table
from armrl.model.urdfgen import write_cylinder_stl, write_mesh_collision, write_planar_arm
from armrl.sim import BatchSim
from armrl.sim.events import COLLISION, NONE
from armrl.sim.planar import PlanarModel

from chains import exact_distances, point_rect_signed, random_obstacles, rectangle

LENGTHS, MASSES, RADIUS = (0.5, 0.5), (0.5, 0.5), 0.03
SIGN_BAND = 2e-6  # coal declares contact below its GJK tolerance (tests/test_collision.py)
FCL_SKIP = 5e-3  # python-fcl's GJK is accurate to ~2e-3 m (tests/test_collision.py)
DOUBLE_PENDULUM = (
    Path(sysconfig.get_paths()["purelib"])
    / "cmeel.prefix/share/example-robot-data/robots/double_pendulum_description/urdf"
    / "double_pendulum.urdf"
)


def sagitta(sides: int, radius: float = RADIUS) -> float:
    """How far inside its cylinder the inscribed prism of ``sides`` facets lies, at most."""
    return radius * (1 - np.cos(np.pi / sides))


def band(sides: int) -> tuple[float, float]:
    """The cylinder distances (m) between which the mesh arm may decide either way."""
    return -sagitta(sides) - SIGN_BAND, SIGN_BAND


def read_stl(path: Path) -> np.ndarray:
    """The triangles ``(T, 3, 3)`` of a binary STL file."""
    raw = path.read_bytes()
    (count,) = struct.unpack("<I", raw[80:84])
    assert len(raw) == 84 + 50 * count, f"{path} is not a binary STL"
    rows = np.frombuffer(raw[84:], dtype=np.dtype([("f", "<f4", 12), ("a", "<u2")]))
    return rows["f"][:, 3:].reshape(count, 3, 3).astype(float)


@pytest.fixture(scope="module")
def arms(tmp_path_factory) -> dict[int | str, armrl.Arm]:
    """The cylinder arm (``"cylinder"``) and its mesh copies by number of sides."""
    folder = tmp_path_factory.mktemp("arms")
    write_planar_arm(folder / "arm.urdf", LENGTHS, MASSES, RADIUS)
    out: dict[int | str, armrl.Arm] = {"cylinder": armrl.load_arm(folder / "arm.urdf")}
    for sides in (32, 30):
        (folder / str(sides)).mkdir()
        out[sides] = armrl.load_arm(
            write_mesh_collision(folder / "arm.urdf", folder / str(sides), sides)
        )
    return out


def per_pair(checker: CollisionChecker, q: np.ndarray) -> np.ndarray:
    """coal's contact decision of every pair of ``checker`` for one configuration."""
    gm, gd = checker.geometry_model, checker.geometry_data
    pin.computeCollisions(checker.arm.model, checker.arm.data, gm, gd, q, False)
    return np.array([r.isCollision() for r in gd.collisionResults])


def random_q(arm: armrl.Arm, rng: np.random.Generator, count: int) -> np.ndarray:
    return np.ascontiguousarray(rng.uniform(arm.lower, arm.upper, size=(count, arm.n_joints)))


# -- the mesh itself ----------------------------------------------------------------------------
def test_cylinder_stl_is_the_inscribed_prism(tmp_path: Path) -> None:
    """``4 sides`` triangles, closed (every edge shared by two), rim vertices on the circle,
    facet normals pointing outwards, within the cylinder's length."""
    tris = read_stl(write_cylinder_stl(tmp_path / "c.stl", 0.03, 0.4, sides=12))
    assert tris.shape == (48, 3, 3)
    radial = np.linalg.norm(tris[..., :2], axis=-1)
    assert np.all((np.abs(radial - 0.03) < 1e-7) | (radial < 1e-9))
    np.testing.assert_allclose(np.abs(tris[..., 2]), 0.2, atol=1e-7)
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    assert np.all(np.einsum("ij,ij->i", normal, tris.mean(axis=1)) > 0)
    edges = {}
    for tri in np.round(tris, 6):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            key = tuple(sorted((tuple(tri[a]), tuple(tri[b]))))
            edges[key] = edges.get(key, 0) + 1
    assert set(edges.values()) == {2}
    with pytest.raises(ValueError):
        write_cylinder_stl(tmp_path / "bad.stl", 0.03, 0.4, sides=2)


def test_mesh_arm_loads_as_coal_meshes(arms) -> None:
    """Collision meshes are coal BVH models of the STL's triangles, as big as the
    cylinders; the arm's kinematics and dynamics are the cylinder arm's."""
    cyl, mesh = arms["cylinder"], arms[32]
    shapes = [g.geometry for g in mesh.collision_model.geometryObjects]
    assert [type(s).__name__ for s in shapes] == ["BVHModelOBBRSS"] * 2
    assert [s.num_tris for s in shapes] == [128, 128] and mesh.cylinders == []
    for shape, length in zip(shapes, LENGTHS, strict=True):
        shape.computeLocalAABB()
        np.testing.assert_allclose(shape.aabb_local.max_, [RADIUS, RADIUS, length / 2], atol=1e-7)
    q = random_q(cyl, np.random.default_rng(0), 20)
    np.testing.assert_array_equal(mesh.end_effector(q), cyl.end_effector(q))
    assert mesh.reach() == cyl.reach()
    np.testing.assert_array_equal(mesh.forward_dynamics(q, q, q), cyl.forward_dynamics(q, q, q))


def write_obj(path: Path, tris: np.ndarray) -> Path:
    """Triangles ``(T, 3, 3)`` as a Wavefront OBJ file."""
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in tris.reshape(-1, 3)]
    lines += [f"f {3 * k + 1} {3 * k + 2} {3 * k + 3}" for k in range(len(tris))]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_dae(path: Path, tris: np.ndarray) -> Path:
    """Triangles ``(T, 3, 3)`` as a Collada (DAE) file, in metres, z up."""
    n = len(tris)
    floats = " ".join(repr(float(v)) for v in tris.ravel())
    xyz = "".join(f'<param name="{a}" type="float"/>' for a in "XYZ")
    path.write_text(
        '<?xml version="1.0" encoding="utf-8"?>\n'
        '<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
        '<asset><unit name="meter" meter="1"/><up_axis>Z_UP</up_axis></asset>'
        '<library_geometries><geometry id="m"><mesh><source id="p">'
        f'<float_array id="pa" count="{9 * n}">{floats}</float_array><technique_common>'
        f'<accessor source="#pa" count="{3 * n}" stride="3">{xyz}</accessor>'
        '</technique_common></source><vertices id="v"><input semantic="POSITION" source="#p"/>'
        f'</vertices><triangles count="{n}"><input semantic="VERTEX" source="#v" offset="0"/>'
        f"<p>{' '.join(map(str, range(3 * n)))}</p></triangles></mesh></geometry>"
        '</library_geometries><library_visual_scenes><visual_scene id="s"><node id="n">'
        '<instance_geometry url="#m"/></node></visual_scene></library_visual_scenes>'
        '<scene><instance_visual_scene url="#s"/></scene></COLLADA>\n'
    )
    return path


@pytest.mark.parametrize("fmt", ["obj", "dae"])
def test_obj_and_dae_meshes_are_the_stl(arms, tmp_path: Path, fmt: str) -> None:
    """The STL meshes written as OBJ or Collada load (through assimp) as the same coal
    meshes and decide every contact as the STL arm does."""
    stl = arms[32]
    text = stl.path.read_text()
    for k in (1, 2):
        tris = read_stl(stl.path.parent / f"link{k}_collision0.stl")
        write = write_obj if fmt == "obj" else write_dae
        write(tmp_path / f"link{k}.{fmt}", tris)
        text = text.replace(f'"link{k}_collision0.stl"', f'"link{k}.{fmt}"')
    (tmp_path / "arm.urdf").write_text(text)
    arm = armrl.load_arm(tmp_path / "arm.urdf")
    for a, b in zip(
        arm.collision_model.geometryObjects, stl.collision_model.geometryObjects, strict=True
    ):
        assert Path(a.meshPath).suffix == f".{fmt}"
        assert (a.geometry.num_tris, a.geometry.num_vertices) == (
            b.geometry.num_tris,
            b.geometry.num_vertices,
        )
        for shape in (a.geometry, b.geometry):
            shape.computeLocalAABB()
        np.testing.assert_allclose(
            a.geometry.aabb_local.min_, b.geometry.aabb_local.min_, atol=1e-7
        )
        np.testing.assert_allclose(
            a.geometry.aabb_local.max_, b.geometry.aabb_local.max_, atol=1e-7
        )
    rng = np.random.default_rng(9)
    obstacles = random_obstacles(rng, 4, 4)
    qs = random_q(arm, rng, 300)
    ours, theirs = CollisionChecker(arm, obstacles), CollisionChecker(stl, obstacles)
    np.testing.assert_array_equal(ours.any_collision(qs), theirs.any_collision(qs))


def _with_scale(arms_folder: Path, scale: str) -> Path:
    path = arms_folder / "scaled.urdf"
    text = (arms_folder / "arm.urdf").read_text()
    path.write_text(
        text.replace(
            '<mesh filename="link1_collision0.stl"',
            f'<mesh filename="link1_collision0.stl" scale="{scale}"',
        )
    )
    return path


@pytest.fixture
def mesh_folder(arms) -> Path:
    return arms[32].path.parent


@pytest.mark.parametrize(
    ("scale", "factor"), [("0.5 0.5 0.5", 0.5), ("2 1 3", (2, 1, 3)), ("-1 1 1", 1)]
)
def test_mesh_scale_is_applied(mesh_folder: Path, scale: str, factor) -> None:
    """``<mesh scale>`` scales the collision mesh (a negative factor mirrors it)."""
    arm = armrl.load_arm(_with_scale(mesh_folder, scale))
    shape = arm.collision_model.geometryObjects[0].geometry
    shape.computeLocalAABB()
    want = np.array([RADIUS, RADIUS, LENGTHS[0] / 2]) * factor
    np.testing.assert_allclose(np.asarray(shape.aabb_local.max_), want, atol=1e-6)


@pytest.mark.parametrize("scale", ["1 1", "0 1 1", "1 inf 1", "1e9 1 1", "a b c", ""])
def test_bad_mesh_scale_is_refused(mesh_folder: Path, scale: str) -> None:
    with pytest.raises(URDFError, match=r"link 'link1' collision 0.*scale"):
        armrl.load_arm(_with_scale(mesh_folder, scale))


# -- coal on the mesh arm against the cylinder arm's exact planar distances -------------------
@pytest.mark.parametrize("sides", [32, 30])
@pytest.mark.parametrize("seed", [1, 2])
def test_mesh_contacts_agree_with_the_cylinder_arm(arms, sides: int, seed: int) -> None:
    """Pair by pair and configuration by configuration, away from :func:`band`; inside it,
    the mesh (inside the cylinder) never touches where the cylinder is clear."""
    cyl, mesh = arms["cylinder"], arms[sides]
    rng = np.random.default_rng(seed)
    obstacles = random_obstacles(rng, 4, 4)
    checker = CollisionChecker(mesh, obstacles)
    assert checker.pairs == [(j, o) for j in range(2) for o in range(8)]
    qs = random_q(cyl, rng, 600)
    want = np.array([exact_distances(cyl, obstacles, q) for q in qs])  # cylinder-major
    got = np.array([per_pair(checker, q) for q in qs])
    lo, hi = band(sides)
    sure = (want < lo) | (want > hi)
    np.testing.assert_array_equal(got[sure], want[sure] < 0)
    assert not (got & (want > hi)).any()
    assert 100 < (want < 0).any(axis=1).sum() < len(qs) - 100
    clear = (want > hi).all(axis=1) | (want < lo).any(axis=1)
    np.testing.assert_array_equal(checker.any_collision(qs)[clear], (want < lo).any(axis=1)[clear])
    for i in np.flatnonzero((want < lo).any(axis=1))[:30]:
        joint, obstacle = checker.first_contact(qs[i])
        assert got[i, checker.pairs.index((joint, obstacle))]


@pytest.mark.parametrize("sides", [32, 30])
def test_boundary_is_within_the_band(arms, sides: int) -> None:
    """Bisected onto the boundary of the mesh arm's contact, the cylinder arm's distance
    lies inside :func:`band`: the band is the tolerance, not a guess."""
    cyl, mesh = arms["cylinder"], arms[sides]
    rng = np.random.default_rng(7)
    obstacles = random_obstacles(rng, 3, 3)
    checker = CollisionChecker(mesh, obstacles)
    qs = random_q(cyl, rng, 400)
    hit = checker.any_collision(qs)
    lo, hi = band(sides)
    found = 0
    for a, b in zip(qs[hit][:25], qs[~hit][:25], strict=False):
        for _ in range(40):
            mid = np.ascontiguousarray((a + b) / 2)
            if checker.any_collision(mid[None])[0]:
                a = mid
            else:
                b = mid
        d = exact_distances(cyl, obstacles, a).min()
        assert lo - 1e-9 <= d <= hi + 1e-9, d
        found += 1
    assert found >= 20


# -- boxes and spheres --------------------------------------------------------------------------
def _shape_arm(folder: Path, shape: str) -> Path:
    """The two-link arm with link 2's collision cylinder replaced by ``shape``."""
    folder.mkdir(exist_ok=True)
    path = folder / "arm.urdf"
    write_planar_arm(path, LENGTHS, MASSES, RADIUS)
    text, count = re.subn(
        r'(<collision name="link2">.*?<geometry>\s*)<cylinder[^>]*/>',
        rf"\1{shape}",
        path.read_text(),
        flags=re.S,
    )
    assert count == 1
    path.write_text(text)
    return path


def test_box_link_is_exact(arms, tmp_path: Path) -> None:
    """A box ``L x 2r x 2r`` along the link has the cylinder's footprint exactly."""
    length, cyl = LENGTHS[1], arms["cylinder"]
    box = armrl.load_arm(_shape_arm(tmp_path, f'<box size="{2 * RADIUS} {2 * RADIUS} {length}"/>'))
    assert [c.name for c in box.cylinders] == [cyl.cylinders[0].name]
    rng = np.random.default_rng(3)
    obstacles = random_obstacles(rng, 4, 4)
    checker = CollisionChecker(box, obstacles)
    qs = random_q(cyl, rng, 400)
    want = np.array([exact_distances(cyl, obstacles, q) for q in qs])
    got = np.array([per_pair(checker, q) for q in qs])
    sure = np.abs(want) > SIGN_BAND
    assert sure.mean() > 0.99
    np.testing.assert_array_equal(got[sure], want[sure] < 0)


def test_sphere_link_is_exact(arms, tmp_path: Path) -> None:
    """A sphere at the middle of link 2: its footprint is a disc."""
    rs, cyl = 0.08, arms["cylinder"]
    sphere = armrl.load_arm(_shape_arm(tmp_path, f'<sphere radius="{rs}"/>'))
    rng = np.random.default_rng(4)
    obstacles = random_obstacles(rng, 4, 4)
    checker = CollisionChecker(sphere, obstacles)
    assert checker.pairs[8:] == [(1, o) for o in range(8)]
    qs = random_q(cyl, rng, 400)
    centre = sphere.points(qs, 1, np.array([LENGTHS[1] / 2, 0.0, 0.0]))[:, :2]
    want = np.empty((len(qs), len(obstacles)))
    for k, o in enumerate(obstacles):
        if o.kind == "circle":
            want[:, k] = np.linalg.norm(centre - o.center, axis=1) - o.radius - rs
        else:
            box = rectangle(o.center, np.asarray(o.size) / 2, o.angle)
            want[:, k] = [point_rect_signed(c, box) - rs for c in centre]
    got = np.array([per_pair(checker, q)[8:] for q in qs])
    sure = np.abs(want) > SIGN_BAND
    assert 50 < (want < 0).any(axis=1).sum()
    np.testing.assert_array_equal(got[sure], want[sure] < 0)


def test_obstacles_rise_above_a_shape_far_from_the_plane(tmp_path: Path) -> None:
    """A sphere 1.5 m above the plane (beyond OBSTACLE_HEIGHT / 2) still meets the
    obstacles under it: their prisms are made taller for that arm, and only for it."""
    path = _shape_arm(tmp_path, '<sphere radius="0.1"/>')
    path.write_text(
        re.sub(
            r'(<collision name="link2">.*?<origin xyz=")0.25 0.0 0.0',
            r"\g<1>0.25 0.0 1.5",
            path.read_text(),
            flags=re.S,
        )
    )
    arm = armrl.load_arm(path)
    under = Obstacle("under", "circle", (0.75, 0.0), radius=0.05)  # below the sphere at q = 0
    checker = CollisionChecker(arm, (under,))
    assert checker.height == pytest.approx(2 * (1.6 + OBSTACLE_HEIGHT / 4))
    assert checker.any_collision(np.zeros((1, 2)))[0]
    assert checker.first_contact(np.zeros(2)) == (1, 0)
    assert not checker.any_collision(np.array([[0.0, 1.0]]))[0]  # the sphere swung away
    assert CollisionChecker(armrl.load_arm("two_link"), (under,)).height == OBSTACLE_HEIGHT


@pytest.mark.parametrize(
    ("shape", "name"),
    [
        ("mesh", "mesh"),
        ('<box size="0.06 0.06 0.5"/>', "box"),
        ('<sphere radius="0.05"/>', "sphere"),
    ],
)
def test_planar_backend_refuses_other_shapes(arms, tmp_path: Path, shape: str, name: str) -> None:
    """PlanarModelError names the geometry and what it is; coal still checks it."""
    arm = arms[32] if shape == "mesh" else armrl.load_arm(_shape_arm(tmp_path, shape))
    with pytest.raises(
        PlanarModelError, match=rf"collision geometry 'link\d_0' is a {name}, not a cylinder"
    ):
        PlanarModel.from_arm(arm)
    CollisionChecker(arm, random_obstacles(np.random.default_rng(0), 1, 1)).any_collision(
        np.zeros((1, 2))
    )


# -- the fallback of BatchSim(backend="auto") ----------------------------------------------------
PAPER = {  # the paper's scene (scenes/paper.toml) with the arm of the test
    "name": "mesh",
    "goal": {"position": [0.55, 0.45], "tolerance": 0.05},
    "obstacles": [
        {"name": "pillar", "kind": "circle", "center": [0.1, 0.55], "radius": 0.12},
        {"name": "block", "kind": "box", "center": [0.62, -0.05], "size": [0.2, 0.3], "angle": 0.3},
    ],
}


def test_auto_falls_back_to_pinocchio_with_a_warning(arms) -> None:
    """The warning says why (the mesh) and what it costs; the mesh arm then steps as the
    cylinder arm on the Pinocchio backend does, from the same starts with the same torques."""
    mesh_scene = scene_from_table(PAPER, urdf=arms[32].path)
    cyl_scene = scene_from_table(PAPER, urdf=arms["cylinder"].path)
    with pytest.warns(RuntimeWarning) as record:
        sim = BatchSim(mesh_scene, 64, "torque", backend="auto")
    message = str(record[0].message)
    assert "is a mesh, not a cylinder" in message
    assert "Pinocchio and coal" in message and "slower" in message and "armrl bench" in message
    assert sim.backend == "pinocchio" and sim.stepper is None
    with pytest.raises(PlanarModelError, match="use backend='pinocchio' or 'auto'"):
        BatchSim(mesh_scene, 1, backend="numba")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the cylinder arm: no warning
        ref = BatchSim(cyl_scene, 64, "torque", backend="pinocchio")
    rng = np.random.default_rng(5)
    q0 = random_q(cyl_scene.arm, rng, 400)
    q0 = q0[~ref.in_collision(q0)][:64]
    sim.set_state(slice(None), q0)
    ref.set_state(slice(None), q0)
    events = []
    for _ in range(30):
        tau = rng.uniform(-5, 5, size=(64, 2))
        a, b = sim.step(tau), ref.step(tau)
        np.testing.assert_array_equal(a.event, b.event)
        np.testing.assert_array_equal(a.hit_obstacle, b.hit_obstacle)
        np.testing.assert_array_equal(sim.q, ref.q)
        events.append(a.event)
    assert (np.array(events) == COLLISION).sum() >= 5 and (np.array(events) == NONE).any()


def test_train_a_mesh_arm(arms, tmp_path: Path, capsys) -> None:
    """``armrl train ahc-pos --urdf MESH_ARM --cycles 1 --trials 5`` warns and trains."""
    out = tmp_path / "run"
    args = ["train", "ahc-pos", "--urdf", str(arms[32].path), "--cycles", "1", "--trials", "5"]
    with pytest.warns(RuntimeWarning, match="is a mesh, not a cylinder"):
        assert main([*args, "--out", str(out)]) == 0
    assert (out / "config.toml").is_file()
    assert "trials" in capsys.readouterr().out + (out / "config.toml").read_text()


# -- example-robot-data's double pendulum -------------------------------------------------------
@pytest.fixture(scope="module")
def pendulum() -> armrl.Arm:
    if not DOUBLE_PENDULUM.is_file():
        pytest.skip(f"{DOUBLE_PENDULUM} is not installed")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # damping ignored; limits "0 0" taken as none
        return armrl.load_arm(DOUBLE_PENDULUM)


def test_double_pendulum_loads(pendulum: armrl.Arm) -> None:
    """Its package:// STL collision meshes load as coal meshes; the compiled backend
    refuses them."""
    shapes = {g.name: g for g in pendulum.collision_model.geometryObjects}
    assert set(shapes) == {"base_link_0", "link1_0", "link2_0"}
    meshes = DOUBLE_PENDULUM.parent.parent / "meshes"
    for name, g in shapes.items():
        assert type(g.geometry).__name__ == "BVHModelOBBRSS"
        assert Path(g.meshPath) == meshes / f"{name[:-2]}.stl"
        assert g.geometry.num_tris == len(read_stl(meshes / f"{name[:-2]}.stl"))
    assert pendulum.n_joints == 2 and pendulum.continuous.all()
    np.testing.assert_allclose(pendulum.plane[2], [1, 0, 0], atol=1e-12)  # normal: world x
    with pytest.raises(PlanarModelError, match="is a mesh"):
        PlanarModel.from_arm(pendulum)


def test_double_pendulum_scene_steps(pendulum: armrl.Arm, tmp_path: Path) -> None:
    """The scene of the issue (plane x = world y, y = world z), with an obstacle in reach:
    BatchSim(auto) falls back, warns, and steps under gravity without error."""
    table = {
        "urdf": str(DOUBLE_PENDULUM),
        "sim": {"max_torque": 2.0},
        "goal": {"position": [0.15, 0.1], "tolerance": 0.03},
        "obstacles": [{"name": "peg", "kind": "circle", "center": [-0.1, 0.16], "radius": 0.03}],
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        scene = scene_from_table(table, tmp_path / "s.toml")
        plain = scene_from_table(
            {k: v for k, v in table.items() if k != "obstacles"}, tmp_path / "s.toml"
        )
    assert scene.arm.effort.tolist() == [2.0, 2.0]
    for s in (plain, scene):
        with pytest.warns(RuntimeWarning, match="is a mesh"):
            sim = BatchSim(s, 16, "torque")
        rng = np.random.default_rng(6)
        q0 = rng.uniform(-np.pi, np.pi, size=(200, 2))
        sim.set_state(slice(None), q0[~sim.in_collision(q0)][:16])
        seen = set()
        for _ in range(40):
            result = sim.step(rng.uniform(-2, 2, size=(16, 2)))
            assert np.isfinite(sim.q).all() and np.isfinite(result.reward).all()
            seen |= set(result.event.tolist())
        assert np.all((-np.pi <= sim.q) & (sim.q < np.pi))
    assert COLLISION in seen  # the peg is hit


def _fcl_mesh(path: Path, scale: np.ndarray) -> fcl.BVHModel:
    tris = read_stl(path) * scale
    verts, index = np.unique(tris.reshape(-1, 3), axis=0, return_inverse=True)
    model = fcl.BVHModel()
    model.beginModel(len(verts), len(tris))
    model.addSubModel(verts, index.reshape(-1, 3).astype(np.int32))
    model.endModel()
    return model


def test_double_pendulum_coal_agrees_with_python_fcl(pendulum: armrl.Arm) -> None:
    """coal's decisions pair by pair against python-fcl's, both on the STL triangles (python-fcl
    reads them with :func:`read_stl`), placed by armrl's own kinematics."""
    arm, rng = pendulum, np.random.default_rng(8)
    base = arm.base_xy
    obstacles = []
    for k in range(8):
        r, phi = rng.uniform(0.05, 0.25), rng.uniform(-np.pi, np.pi)
        centre = (float(base[0] + r * np.cos(phi)), float(base[1] + r * np.sin(phi)))
        if k < 4:
            obstacles.append(
                Obstacle(f"c{k}", "circle", centre, radius=float(rng.uniform(0.01, 0.05)))
            )
        else:
            size = tuple(float(s) for s in rng.uniform(0.02, 0.1, size=2))
            obstacles.append(
                Obstacle(f"b{k}", "box", centre, size=size, angle=float(rng.uniform(-np.pi, np.pi)))
            )
    checker = CollisionChecker(arm, tuple(obstacles))
    links = [g for g in arm.collision_model.geometryObjects if g.parentJoint != 0]
    meshes = [_fcl_mesh(Path(g.meshPath), np.asarray(g.meshScale)) for g in links]
    prisms = []
    for o in obstacles:
        c, s = np.cos(o.angle), np.sin(o.angle)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        shape = (
            fcl.Cylinder(o.radius, checker.height)
            if o.kind == "circle"
            else fcl.Box(*o.size, checker.height)
        )
        prisms.append(
            fcl.CollisionObject(shape, fcl.Transform(rot, np.array([*o.center, arm.plane_z])))
        )
    qs = rng.uniform(-np.pi, np.pi, size=(300, 2))
    compared = hits = 0
    for q in qs:
        gap = checker.distances(q)
        got = per_pair(checker, q)
        rot, pos = arm.joint_frames(q)
        objects = []
        for g, model in zip(links, meshes, strict=True):
            k = g.parentJoint - 1
            r = rot[k] @ g.placement.rotation
            t = pos[k] + rot[k] @ g.placement.translation
            objects.append(fcl.CollisionObject(model, fcl.Transform(r, t)))
        for p, (joint, oi) in enumerate(checker.pairs):
            if abs(gap[p]) < FCL_SKIP and not got[p]:
                continue  # too close to call for python-fcl
            li = [g.parentJoint - 1 for g in links].index(joint)
            want = (
                fcl.collide(objects[li], prisms[oi], fcl.CollisionRequest(), fcl.CollisionResult())
                > 0
            )
            assert got[p] == want, (q, joint, oi, gap[p])
            compared += 1
            hits += want
    assert compared > 2000 and 50 < hits < compared - 50
