"""``package://`` mesh URIs (issue 14): resolved from ``--package-dir``, a scene's
``package_dirs``, ``ROS_PACKAGE_PATH`` and installed description packages
(example-robot-data), as ROS and Pinocchio resolve them; Pinocchio loads the very files
armrl checked; an unresolvable URI names the package and every folder searched."""

from __future__ import annotations

import contextlib
import importlib.metadata
import io
import json
import os
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from armrl import load_arm, load_scene
from armrl.cli import main
from armrl.errors import SceneError, URDFError
from armrl.model import packages
from armrl.model.packages import package_dirs, resolve_package_uri, split_package_uri
from armrl.model.urdfgen import write_planar_arm
from armrl.train.runs import load_run

URI = "package://mypkg/meshes/link.stl"


def write_stl(path: Path) -> Path:
    """A binary STL of a tetrahedron at ``path`` (its folders made)."""
    corners = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    data = b"armrl test mesh".ljust(80, b" ") + struct.pack("<I", len(faces))
    for face in faces:
        data += struct.pack("<3f", 0, 0, 0)
        data += b"".join(struct.pack("<3f", *corners[i]) for i in face) + b"\0\0"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def write_arm(path: Path, uri: str = URI) -> Path:
    """A two-link planar arm at ``path`` whose visuals (base and links) are the mesh
    ``uri``; its collision geometry stays cylinders."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_planar_arm(path, [0.5, 0.5], [0.5, 0.5])
    text, count = re.subn(
        r'(<visual name="(?:base|link\d)">\s*<geometry>\s*)<cylinder[^>]*/>',
        rf'\1<mesh filename="{uri}" scale="0.1 0.1 0.1"/>',
        path.read_text(),
    )
    assert count == 3
    path.write_text(text)
    return path


@pytest.fixture
def no_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """No ROS environment: only explicit folders and installed packages are searched."""
    for name in packages.ENV_VARS:
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def workspace(tmp_path: Path, no_env) -> Path:
    """``tmp_path/ws/src/repo/mypkg/meshes/link.stl`` (a catkin workspace) and the arm
    ``tmp_path/arm/arm.urdf`` that names it as ``package://mypkg/...``."""
    write_stl(tmp_path / "ws" / "src" / "repo" / "mypkg" / "meshes" / "link.stl")
    write_arm(tmp_path / "arm" / "arm.urdf")
    return tmp_path


def run(*argv: str) -> tuple[int, str]:
    """``armrl ARGV`` in this process: exit status and standard error."""
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exit_:  # argparse: usage errors
            code = exit_.code
    return code, err.getvalue()


# -- the search list and the resolution rules ---------------------------------------------------
def test_package_dirs_order(tmp_path: Path, no_env, monkeypatch) -> None:
    """Explicit folders, then ROS_PACKAGE_PATH's entries, then AMENT_PREFIX_PATH's share,
    then the installed share folders; each once; relative ones made absolute."""
    monkeypatch.chdir(tmp_path)
    ros = [tmp_path / "ros1", tmp_path / "ros2"]
    empty = os.pathsep * 2  # an empty entry names no folder
    monkeypatch.setenv("ROS_PACKAGE_PATH", f"{ros[0]}{empty}{ros[1]}")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "prefix"))
    dirs = package_dirs(["given", tmp_path / "ros1"])
    installed = packages.installed_share_dirs()
    assert dirs == [tmp_path / "given", *ros, tmp_path / "prefix" / "share", *installed]


def test_installed_share_dirs_are_cmeel_prefixes() -> None:
    """Pinocchio itself is a cmeel wheel: its prefix's share folder is found."""
    shares = packages.installed_share_dirs()
    assert shares, "no cmeel.prefix/share although pin is installed"
    assert all(p.is_dir() and p.parts[-2:] == ("cmeel.prefix", "share") for p in shares)
    assert package_dirs(environ={})[-len(shares) :] == shares


@pytest.mark.parametrize(
    "folder",
    ["ws/src/repo", "ws/src/repo/mypkg", "ws/src", "ws"],
    ids=["holds-it", "is-it", "one-level-down", "two-levels-down"],
)
def test_resolution_rules(workspace: Path, folder: str) -> None:
    """A folder that holds the package (Pinocchio's rule), is it (a ROS_PACKAGE_PATH
    entry may be), or holds it a few levels down (a workspace's src)."""
    found = resolve_package_uri(URI, [workspace / folder])
    assert found == workspace / "ws/src/repo/mypkg/meshes/link.stl"


def test_first_folder_that_holds_the_file_wins(tmp_path: Path) -> None:
    first = write_stl(tmp_path / "a" / "mypkg" / "meshes" / "link.stl")
    write_stl(tmp_path / "b" / "mypkg" / "meshes" / "link.stl")
    (tmp_path / "c" / "mypkg").mkdir(parents=True)  # the package, without the file
    dirs = [tmp_path / "missing", tmp_path / "c", tmp_path / "a", tmp_path / "b"]
    assert resolve_package_uri(URI, dirs) == first
    assert resolve_package_uri(URI, dirs[::-1]) == tmp_path / "b/mypkg/meshes/link.stl"


def test_search_depth_and_hidden_folders(tmp_path: Path) -> None:
    write_stl(tmp_path / "a" / "b" / "c" / "d" / "mypkg" / "meshes" / "link.stl")
    write_stl(tmp_path / "h" / ".git" / "mypkg" / "meshes" / "link.stl")
    assert resolve_package_uri(URI, [tmp_path / "a" / "b"])  # mypkg 3 levels down
    for too_far in (tmp_path / "a", tmp_path / "h"):
        with pytest.raises(URDFError, match="no package 'mypkg'"):
            resolve_package_uri(URI, [too_far])


@pytest.mark.parametrize(
    ("uri", "expected"),
    [
        ("package://mypkg/meshes/link.stl", ("mypkg", "meshes/link.stl")),
        ("package:///mypkg/meshes//./link.stl", ("mypkg", "meshes/link.stl")),
        ("package://mypkg/meshes/../link.stl", ("mypkg", "link.stl")),
    ],
)
def test_split_package_uri(uri: str, expected: tuple[str, str]) -> None:
    """Slashes before the name are ignored (talos_data's URDFs have them, and Pinocchio
    reads them); the rest is normalised."""
    assert split_package_uri(uri) == expected


@pytest.mark.parametrize(
    ("uri", "word"),
    [
        ("package://", "no package name"),
        ("package://mypkg", "no file"),
        ("package://mypkg/", "no file"),
        ("package://mypkg/../other/link.stl", "leaves the package"),
        ("package://mypkg/a/../../x.stl", "leaves the package"),
    ],
)
def test_malformed_uris(uri: str, word: str) -> None:
    with pytest.raises(URDFError, match=word):
        split_package_uri(uri)


# -- loading an arm -----------------------------------------------------------------------------
def test_arm_from_package_dir(workspace: Path) -> None:
    """The meshes load as Pinocchio visual geometry from the files armrl resolved; the
    model is the same as that of the arm without meshes, and ``path`` is the file."""
    path = workspace / "arm" / "arm.urdf"
    arm = load_arm(path, package_dirs=[workspace / "ws"])
    mesh = workspace / "ws/src/repo/mypkg/meshes/link.stl"
    visuals = arm.visual_model.geometryObjects
    assert [Path(g.meshPath) for g in visuals] == [mesh] * 3
    assert all(g.geometry.num_vertices > 0 for g in visuals)
    assert np.allclose(visuals[0].meshScale, 0.1)
    assert arm.path == path and arm.package_dirs[0] == workspace / "ws"
    write_planar_arm(workspace / "plain.urdf", [0.5, 0.5], [0.5, 0.5])
    plain = load_arm(workspace / "plain.urdf")
    assert arm.joint_names == plain.joint_names
    for a, b in zip(arm.model.inertias, plain.model.inertias, strict=True):
        assert np.allclose(a.matrix(), b.matrix())
    for a, b in zip(arm.model.jointPlacements, plain.model.jointPlacements, strict=True):
        assert np.allclose(a.homogeneous, b.homogeneous)
    assert [c.name for c in arm.cylinders] == [c.name for c in plain.cylinders]
    assert np.allclose(arm.end_effector(np.array([0.3, -0.4])), plain.end_effector([0.3, -0.4]))


@pytest.mark.parametrize("entry", ["ws/src", "ws/src/repo/mypkg"], ids=["holds", "is"])
def test_arm_from_ros_package_path(workspace: Path, monkeypatch, entry: str) -> None:
    """An entry that holds the package (deeper down), or is the package folder itself,
    which Pinocchio's own package_dirs would not find."""
    entries = [str(workspace / "elsewhere"), str(workspace / entry)]
    monkeypatch.setenv("ROS_PACKAGE_PATH", os.pathsep.join(entries))
    arm = load_arm(workspace / "arm" / "arm.urdf")
    assert Path(arm.visual_model.geometryObjects[0].meshPath).is_file()


def test_unresolved_uri_names_the_package_and_every_folder(workspace: Path, monkeypatch) -> None:
    path = workspace / "arm" / "arm.urdf"
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(workspace / "ros"))
    (workspace / "ros").mkdir()
    given = [workspace / "nowhere", workspace / "arm"]
    with pytest.raises(URDFError) as info:
        load_arm(path, package_dirs=given)
    message = str(info.value)
    assert message.startswith(f"{path}: link 'base' visual 0: mesh '{URI}'"), message
    assert "no package 'mypkg' holding 'meshes/link.stl'" in message
    assert f"{workspace / 'nowhere'} (missing)" in message
    for folder in (workspace / "arm", workspace / "ros", *packages.installed_share_dirs()):
        assert str(folder) in message
    assert "--package-dir" in message and "ROS_PACKAGE_PATH" in message


def test_package_without_the_file_is_named(workspace: Path) -> None:
    path = write_arm(workspace / "arm2" / "arm.urdf", "package://mypkg/meshes/other.stl")
    with pytest.raises(URDFError, match="package folders without that file: .*mypkg"):
        load_arm(path, package_dirs=[workspace / "ws"])


def test_file_uri_is_read_from_the_urdf_folder(tmp_path: Path, no_env, monkeypatch) -> None:
    """``file://meshes/link.stl`` is relative to the URDF, as armrl checks it, from any
    working directory (Pinocchio alone would read it from the working directory)."""
    write_stl(tmp_path / "arm" / "meshes" / "link.stl")
    path = write_arm(tmp_path / "arm" / "arm.urdf", "file://meshes/link.stl")
    monkeypatch.chdir(tmp_path)
    arm = load_arm(path)
    assert Path(arm.visual_model.geometryObjects[0].meshPath) == (
        tmp_path / "arm" / "meshes" / "link.stl"
    )


def test_crosscheck_gives_pybullet_the_resolved_meshes(workspace: Path) -> None:
    """PyBullet resolves no package:// URI: it reads a copy with absolute mesh paths."""
    from armrl.tools.crosscheck import run_crosscheck

    report = run_crosscheck(
        urdf=workspace / "arm" / "arm.urdf",
        package_dirs=[workspace / "ws"],
        trajectories=2,
        seconds=0.05,
        configurations=20,
        use_mujoco=False,
    )
    assert report["failures"] == []


# -- scenes and the command line ----------------------------------------------------------------
def write_scene(folder: Path, urdf: str, dirs: list[str]) -> Path:
    listed = ", ".join(f'"{d}"' for d in dirs)
    text = f'name = "meshes"\nurdf = "{urdf}"\npackage_dirs = [{listed}]\n'
    text += "[goal]\nposition = [0.6, 0.3]\n"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.toml").write_text(text)
    return folder / "scene.toml"


def test_scene_package_dirs_are_relative_to_the_scene(workspace: Path, monkeypatch) -> None:
    scene_file = write_scene(workspace / "scenes", "../arm/arm.urdf", ["../ws/src"])
    monkeypatch.chdir(workspace / "arm")
    scene = load_scene(scene_file)
    assert scene.package_dirs == (workspace / "scenes" / "../ws/src",)
    assert Path(scene.arm.visual_model.geometryObjects[0].meshPath).is_file()
    # --package-dir comes first
    other = write_stl(workspace / "first" / "mypkg" / "meshes" / "link.stl")
    scene = load_scene(scene_file, package_dirs=[workspace / "first"])
    assert Path(scene.arm.visual_model.geometryObjects[0].meshPath) == other


def test_scene_package_dir_that_is_missing(workspace: Path) -> None:
    scene_file = write_scene(workspace / "scenes", "../arm/arm.urdf", ["../ws", "../nope"])
    with pytest.raises(SceneError, match=r"package_dirs\[1\]: .*nope is not a directory"):
        load_scene(scene_file)


def test_info_with_package_dir(workspace: Path, monkeypatch) -> None:
    monkeypatch.chdir(workspace)
    assert run("info", "--urdf", "arm/arm.urdf", "--package-dir", "ws")[0] == 0
    code, err = run("info", "--urdf", "arm/arm.urdf")
    assert code == 2 and err.startswith("armrl info: error: ") and "no package 'mypkg'" in err
    code, err = run("info", "--urdf", "arm/arm.urdf", "--package-dir", "nope")
    assert code == 2 and "--package-dir: not a directory: 'nope'" in err


def test_a_run_records_its_package_dirs(workspace: Path, monkeypatch) -> None:
    """``armrl train --package-dir`` writes the folders, made absolute, into the run's
    configuration, so that ``evaluate`` and ``view`` load the same arm from anywhere; the
    run cannot be resumed with other folders."""
    monkeypatch.chdir(workspace)
    out = workspace / "run"
    argv = ["train", "ahc-pos", "--urdf", "arm/arm.urdf", "--package-dir", "ws/src"]
    assert run(*argv, "--cycles", "1", "--trials", "2", "--out", str(out))[0] == 0
    monkeypatch.chdir(workspace / "ws")
    config, scene, _ = load_run(out)
    assert config.package_dirs == (str(workspace / "ws" / "src"),)
    assert Path(scene.arm.visual_model.geometryObjects[0].meshPath).is_file()
    code, err = run("train", "--resume", str(out), "--package-dir", ".")
    assert code == 2 and "--package-dir cannot be given" in err
    assert run("evaluate", str(out), "--trials", "2")[0] == 0


def test_a_checkpoint_from_before_package_dirs_resumes(tmp_path: Path) -> None:
    """A run written before ``package_dirs`` existed (no such key in its checkpoint and
    its config.toml) resumes: a missing key is no package folder."""
    out = tmp_path / "run"
    assert run("train", "ahc-pos", "--cycles", "1", "--trials", "2", "--out", str(out))[0] == 0
    checkpoint = out / "checkpoint.npz"
    with np.load(checkpoint, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    config = json.loads(str(arrays["config"]))
    assert config.pop("package_dirs") == []
    arrays["config"] = np.array(json.dumps(config))
    np.savez(checkpoint, **arrays)
    toml = (out / "config.toml").read_text()
    (out / "config.toml").write_text(toml.replace("package_dirs = []\n", ""))
    assert "package_dirs" not in (out / "config.toml").read_text()
    code, err = run("train", "--resume", str(out), "--cycles", "2")
    assert code == 0, err


# -- example-robot-data: a real description package, installed from the registry ---------------
def _erd_robots() -> Path:
    try:
        importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install example-robot-data)")
    for share in packages.installed_share_dirs():
        if (share / "example-robot-data" / "robots").is_dir():
            return share / "example-robot-data" / "robots"
    pytest.fail("example-robot-data is installed but its share folder is not found")


def test_example_robot_data_uris_resolve_without_options(no_env) -> None:
    """Every ``package://`` URI of every example-robot-data URDF resolves from the
    installed share folder alone, to a file of that package."""
    robots = _erd_robots()
    dirs = package_dirs()
    urdfs = sorted(robots.rglob("*.urdf"))
    assert len(urdfs) > 50
    uris = {u for f in urdfs for u in re.findall(r'"(package://[^"]+)"', f.read_text())}
    assert len(uris) > 500
    for uri in uris:
        assert resolve_package_uri(uri, dirs).is_relative_to(robots.parent.parent)


@pytest.mark.parametrize("name", ["double_pendulum", "double_pendulum_continuous"])
def test_example_robot_data_double_pendulums(no_env, name: str) -> None:
    """Their meshes, ``package://example-robot-data/.../meshes/*.stl``, resolve to the
    installed files; what still refuses them (axes along x, continuous joints, effort 0,
    mesh collision geometry) is never the URI."""
    folder = _erd_robots() / "double_pendulum_description"
    path = folder / "urdf" / f"{name}.urdf"
    uris = set(re.findall(r'filename="(package://[^"]+)"', path.read_text()))
    assert {Path(u).name for u in uris} == {"base_link.stl", "link1.stl", "link2.stl"}
    for uri in uris:
        assert resolve_package_uri(uri, package_dirs()).parent == folder / "meshes"
    try:
        arm = load_arm(path)
    except URDFError as exc:
        assert "package://" not in str(exc) and "URI" not in str(exc), str(exc)
    else:  # once the other refusals are lifted
        meshes = {Path(g.meshPath) for g in arm.visual_model.geometryObjects}
        assert meshes == {folder / "meshes" / f"{n}.stl" for n in ("base_link", "link1", "link2")}


def test_example_robot_data_dae_visual(tmp_path: Path, no_env) -> None:
    """A Collada (DAE) mesh of an installed package as a generated arm's visual."""
    robots = _erd_robots()
    dae = "package://example-robot-data/robots/ur_description/meshes/ur5/visual/base.dae"
    assert resolve_package_uri(dae, package_dirs()).is_file()
    arm = load_arm(write_arm(tmp_path / "arm.urdf", dae))
    visual = arm.visual_model.geometryObjects[0]
    assert Path(visual.meshPath).is_relative_to(robots) and visual.geometry.num_vertices > 100
