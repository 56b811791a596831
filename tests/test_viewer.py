"""Tests of the meshcat viewer: :mod:`armrl.viz`, ``armrl train --view`` and ``armrl view``.

* In a real browser (Debian's headless ``chromium`` driven by ``playwright``;
  these tests skip only where chromium is absent): the live page and the static
  HTML page show the arm's visual geometry in the three.js scene, a screenshot
  holds a plausible number of pixels of the URDF's orange, and the page makes no
  request outside ``127.0.0.1`` (the static page none at all: it opens offline
  from disk).  Frames streamed while training reach the page; closing the page
  does not disturb training.  A three-link arm draws as well as the two-link one.
* Mesh visuals (issue 14): an arm drawn by an STL, an OBJ and a DAE mesh (by path and
  by ``package://``), and example-robot-data's double pendulum (``package://`` STL, a
  vertical plane), show every mesh under the arm's node with the file's vertices (three
  per triangle) and bounds, placed as Pinocchio places them, on the live page, after a
  live frame and on the static page (also from ``armrl view --html``); a DAE's
  ``<unit>`` and ``<up_axis>`` are not applied, as coal does not apply them.  The
  camera shows the plane's x to the right and its y up the screen: the vertical
  pendulum stands upright.
* Safety: the server listens on ``127.0.0.1`` only; no server process is left
  after ``armrl view --html`` and ``armrl train --view`` end, after SIGTERM,
  Ctrl-C (SIGINT) and SIGKILL of a live ``armrl view``, or after
  :meth:`Viewer.close`.
* Training never fails because of the viewer: a killed or a stopped (SIGSTOP)
  server switches the view off with one warning and training goes on.
* Frames are throttled: their count is bounded by the wall time times ``fps``,
  and by the wall time over ``draw cost / budget`` when drawing is slow.
* The packed live frames are byte for byte what meshcat's own packer makes of
  Pinocchio's placements.
"""

from __future__ import annotations

import io
import ipaddress
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import time
import warnings
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest
import tomli_w

import armrl.viz.live as live_module
from armrl.cli import main
from armrl.model.scene import load_scene, scene_from_table
from armrl.model.urdfgen import write_cylinder_stl, write_planar_arm
from armrl.sim import BatchSim
from armrl.train.presets import preset
from armrl.train.trainer import Trainer
from armrl.viz import Viewer, ViewerError
from armrl.viz.live import TrainingView
from armrl.viz.record import Trial

from chains import HALF_PI

CHROMIUM = shutil.which("chromium") or (
    "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="Debian's chromium is not installed (apt-get install chromium): browser tests skipped",
)
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=gl-egl",
    "--ignore-gpu-blocklist",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
VIEWPORT = {"width": 960, "height": 640}
DOUBLE_PENDULUM = (  # example-robot-data's, with package:// STL visuals
    Path(sysconfig.get_paths()["purelib"])
    / "cmeel.prefix/share/example-robot-data/robots/double_pendulum_description/urdf"
    / "double_pendulum.urdf"
)

# How many meshes of the arm's visual geometry the page's three.js scene holds.
ARM_MESHES_JS = """
() => {
  const v = window.viewer;
  if (!v || !v.scene_tree) return -1;
  let node = v.scene_tree;
  for (const key of ["meshcat", "arm", "visuals"]) {
    node = node.children[key];
    if (!node) return 0;
  }
  let meshes = 0;
  for (const name in node.children) {
    const obj = node.children[name].children["<object>"];
    if (obj && obj.object && obj.object.isMesh) meshes++;
  }
  return meshes;
}
"""
SCENE_JS = """
() => {
  const scene = window.viewer.scene_tree.children["meshcat"].children["scene"];
  const count = (node) => node ? Object.keys(node.children).length : 0;
  const trail = scene.children["trail"];
  const obj = trail && trail.children["<object>"] && trail.children["<object>"].object;
  return {obstacles: count(scene.children["obstacles"]),
          goal: !!scene.children["goal"],
          trail: obj ? obj.type : null,
          replays: count(scene.children["replay"])};
}
"""
LINK_MATRIX_JS = """
(name) => Array.from(window.viewer.scene_tree.children["meshcat"].children["arm"]
    .children["visuals"].children[name].object.matrix.elements)
"""
TWO_FRAMES_JS = "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))"


# -- helpers -------------------------------------------------------------------------------------
def server_pids(parent: int) -> list[int]:
    """Running armrl meshcat servers of client process ``parent``."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            args = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"armrl.viz.server" not in args or b"--serve" not in args or b"--parent" not in args:
            continue
        if args[args.index(b"--parent") + 1] == str(parent).encode():
            out.append(int(entry.name))
    return out


def _decode(address: str, v6: bool) -> tuple[str, int]:
    host, port = address.split(":")
    raw = bytes.fromhex(host)
    if v6:  # four host-order 32-bit words
        raw = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
    else:
        raw = raw[::-1]
    return str(ipaddress.ip_address(raw)), int(port, 16)


def listening(pid: int) -> list[tuple[str, int]]:
    """``(address, port)`` of every TCP socket process ``pid`` listens on (from /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        match = re.fullmatch(r"socket:\[(\d+)\]", target)
        if match:
            inodes.add(match.group(1))
    out = []
    for name, v6 in (("tcp", False), ("tcp6", True)):
        path = Path(f"/proc/{pid}/net/{name}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                out.append(_decode(fields[1], v6))
    return out


def wait_gone(pids: list[int], seconds: float = 10.0) -> list[int]:
    """The processes of ``pids`` still alive after waiting up to ``seconds``."""
    deadline = time.monotonic() + seconds
    while True:
        alive = [p for p in pids if Path(f"/proc/{p}").exists() and _not_zombie(p)]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.1)


def _not_zombie(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def port_open(url: str) -> bool:
    parsed = urlparse(url)
    try:
        with socket.create_connection((parsed.hostname, parsed.port), timeout=1):
            return True
    except OSError:
        return False


def orange_pixels(png: bytes) -> tuple[int, int]:
    """Pixels of the URDF's orange (1.0 0.5 0.0, shaded) and the width they span."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    mask = (r > 140) & (g > 0.3 * r) & (g < 0.7 * r) & (b < 0.25 * r)
    xs = np.nonzero(mask)[1]
    return int(mask.sum()), int(xs.max() - xs.min()) if len(xs) else 0


def outside_loopback(urls: list[str]) -> list[str]:
    """The URLs that leave this machine's loopback (data: and blob: stay in the page)."""
    bad = []
    for url in urls:
        parsed = urlparse(url)
        if parsed.scheme in ("data", "blob", "about"):
            continue
        if parsed.scheme in ("http", "https", "ws", "wss") and parsed.hostname == "127.0.0.1":
            continue
        bad.append(url)
    return bad


def open_page(browser, url: str, meshes: int):
    """Load ``url``, record its requests, wait until the arm's meshes are in the scene."""
    page = browser.new_page(viewport=VIEWPORT)
    requests: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    page.on("websocket", lambda ws: requests.append(ws.url))
    page.goto(url)
    page.wait_for_function(f"({ARM_MESHES_JS})() >= {meshes}", timeout=60_000)
    page.evaluate(TWO_FRAMES_JS)
    return page, requests


def assert_arm_drawn(page) -> None:
    page.evaluate(TWO_FRAMES_JS)
    count, width = orange_pixels(page.screenshot())
    area = VIEWPORT["width"] * VIEWPORT["height"]
    # the two-link arm at this camera covers about 2500 px of 960 x 640 (measured)
    assert 500 < count < 0.05 * area, count
    assert width > 50, width


def run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``armrl ARGS`` run to its end; the result also carries the process's ``pid``."""
    with subprocess.Popen(
        [sys.executable, "-m", "armrl.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    ) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    done.pid = proc.pid
    return done


def servers_left(done: subprocess.CompletedProcess) -> list[int]:
    """Servers that the finished command ``done`` started and left running (servers of
    other processes on the machine, such as other test runs, do not count)."""
    return wait_gone(server_pids(parent=done.pid), seconds=5.0)


def default_sighup() -> None:
    """SIGHUP's default action in the view: a suite run under ``nohup`` hands its children
    SIGHUP ignored, which the view keeps (as it should), and which would hang the SIGHUP
    test."""
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


def start_live_view(run: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    """``armrl view RUN`` serving live; returns the process and the page's URL."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "armrl.cli", "view", str(run), "--trials", "1", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sighup,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 1.0)
        if ready:
            line = proc.stdout.readline()
            if not line:
                break
            match = re.search(r"viewer: (\S+)", line)
            if match:
                return proc, match.group(1)
    proc.kill()
    raise AssertionError(f"armrl view printed no URL: {proc.communicate()}")


def three_link_scene(folder: Path):
    urdf = folder / "three_link.urdf"
    write_planar_arm(urdf, [0.35, 0.35, 0.3], [0.4, 0.3, 0.2])
    table = {
        "name": "three",
        "urdf": str(urdf),
        "goal": {"position": [0.5, 0.4], "tolerance": 0.05},
        "obstacles": [
            {"name": "post", "kind": "circle", "center": [0.0, 0.6], "radius": 0.08},
            {
                "name": "wall",
                "kind": "box",
                "center": [-0.5, -0.3],
                "size": [0.1, 0.3],
                "angle": 0.4,
            },
        ],
    }
    return scene_from_table(table, base=folder)


# -- fixtures ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A tiny trained run."""
    out = tmp_path_factory.mktemp("run") / "ahc"
    assert main(["train", "ahc-pos", "--cycles", "1", "--trials", "30", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def scene():
    return load_scene()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright  # a test extra

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        yield chromium
        chromium.close()


# -- the live page -------------------------------------------------------------------------------
@needs_chromium
@pytest.mark.slow
def test_live_page_shows_the_arm_on_loopback_only(browser, scene):
    viewer = Viewer(scene)
    try:
        assert urlparse(viewer.url).hostname == "127.0.0.1"
        sockets = listening(viewer.server_pid)
        assert len(sockets) >= 2, sockets  # the web server and the ZeroMQ socket
        assert all(addr == "127.0.0.1" for addr, _ in sockets), sockets
        assert urlparse(viewer.url).port in {port for _, port in sockets}
        assert urlparse(viewer.zmq_url).port in {port for _, port in sockets}

        viewer.show([0.4, -0.8])
        viewer.set_trail(scene.arm.end_effector(np.linspace([0.0, 0.0], [0.4, -0.8], 20)))
        meshes = len(scene.arm.visual_model.geometryObjects)
        page, requests = open_page(browser, viewer.url, meshes)
        found = page.evaluate(SCENE_JS)
        assert found["obstacles"] == len(scene.obstacles)
        assert found["goal"] and found["trail"] == "LineSegments"
        assert_arm_drawn(page)
        assert requests and not outside_loopback(requests), outside_loopback(requests)
        page.close()
    finally:
        pid = viewer.server_pid
        viewer.close()
    assert not wait_gone([pid])
    assert not port_open(viewer.url)
    assert not viewer.alive()
    with pytest.raises(ViewerError):
        viewer.show([0.0, 0.0])


@needs_chromium
@pytest.mark.slow
def test_three_link_arm_and_its_replay(browser, tmp_path):
    scene = three_link_scene(tmp_path)
    assert scene.arm.n_joints == 3
    with Viewer(scene) as viewer:
        meshes = len(scene.arm.visual_model.geometryObjects)
        assert meshes == 4  # base and three links
        page, requests = open_page(browser, viewer.url, meshes)
        assert page.evaluate(SCENE_JS)["obstacles"] == 2
        assert_arm_drawn(page)
        q = np.linspace([0.0, 0.0, 0.0], [0.8, -0.9, 0.7], 15)
        viewer.animate([Trial(q, "timeout"), Trial(q[::-1].copy(), "goal")])
        html = viewer.static_html()
        page.close()
    assert "MeshCat.Viewer" in html
    path = tmp_path / "three.html"
    path.write_text(html)
    page, requests = open_page(browser, path.as_uri(), meshes)
    assert page.evaluate(SCENE_JS)["replays"] == 2
    assert_arm_drawn(page)
    assert not outside_loopback([u for u in requests if not u.startswith("file:")])
    page.close()


@needs_chromium
@pytest.mark.slow
def test_training_streams_to_the_page_and_survives_closing_it(browser, tmp_path):
    trainer = Trainer(preset("ahc-pos", trials=150))
    viewer = Viewer(trainer.scene)
    view = TrainingView(viewer, trainer.sim, fps=30)
    try:
        page, _ = open_page(browser, viewer.url, 3)
        before = page.evaluate(LINK_MATRIX_JS, "link2_0")
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            for _ in range(100):  # a cycle of 150 trials takes milliseconds: maybe no frame yet
                trainer.run_cycle(view.callback())
                if view.frames:
                    break
            assert view.frames > 0 and view.enabled
            moved = (
                f"(b) => ({LINK_MATRIX_JS})('link2_0').some((x, i) => Math.abs(x - b[i]) > 1e-6)"
            )
            page.wait_for_function(moved, arg=before, timeout=30_000)
            assert page.evaluate(SCENE_JS)["trail"] == "LineSegments"
            page.close()  # the browser goes away: training does not notice
            frames = view.frames
            for _ in range(100):  # cycles of 150 trials can fall between two frames
                trainer.run_cycle(view.callback())
                if view.frames > frames:
                    break
            assert view.enabled and view.frames > frames
    finally:
        view.close()
    assert not wait_gone([viewer.server_pid])


# -- the static page -----------------------------------------------------------------------------
@needs_chromium
@pytest.mark.slow
def test_view_html_is_self_contained_and_leaves_no_server(browser, run_dir, tmp_path):
    html = tmp_path / "replay.html"
    done = run_cli("view", str(run_dir), "--trials", "3", "--html", str(html), "--seed", "1")
    assert done.returncode == 0, done.stderr
    assert "3 trial(s)" in done.stdout and str(html) in done.stdout
    assert not servers_left(done)
    text = html.read_text()
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=", text)
    assert not [
        u for u in re.findall(r"(?:https?|wss?)://[A-Za-z0-9.-]+", text) if "w3.org" not in u
    ]
    page, requests = open_page(browser, html.as_uri(), 3)
    assert all(urlparse(u).scheme in ("file", "data", "blob") for u in requests), requests
    assert page.evaluate(SCENE_JS)["replays"] == 3
    assert_arm_drawn(page)
    page.close()


# -- mesh visuals (issue 14) ---------------------------------------------------------------------
# Every mesh under each of the arm's visual nodes: its vertex count, the bounds of its
# vertices as the file gives them (the geometry) and placed (in meshcat's world, that
# is the arm's plane frame: the scene's own turn of three.js's y up to z up taken out).
MESHES_JS = """
() => {
  const v = window.viewer;
  const visuals = v.scene_tree.children["meshcat"].children["arm"].children["visuals"];
  const unturn = v.scene.matrixWorld.clone().invert();
  const out = {};
  for (const name in visuals.children) {
    const node = visuals.children[name].children["<object>"];
    const meshes = [];
    if (node && node.object) {
      node.object.updateMatrixWorld(true);
      node.object.traverse((m) => {
        if (!m.isMesh) return;
        const pos = m.geometry.attributes.position, p = m.position.clone();
        const placed = unturn.clone().multiply(m.matrixWorld);
        const bounds = (matrix) => {
          const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
          for (let i = 0; i < pos.count; i++) {
            p.fromBufferAttribute(pos, i);
            if (matrix) p.applyMatrix4(matrix);
            const a = p.toArray();
            for (let j = 0; j < 3; j++) {
              lo[j] = Math.min(lo[j], a[j]);
              hi[j] = Math.max(hi[j], a[j]);
            }
          }
          return [lo, hi];
        };
        meshes.push({vertices: pos.count, geometry: bounds(null), placed: bounds(placed)});
      });
    }
    out[name] = meshes;
  }
  return out;
}
"""
# Points of meshcat's world (the plane frame) as the camera shows them: normalised
# device coordinates, x to the right and y up the screen, both from -1 to 1.
SCREEN_JS = """
(points) => {
  const v = window.viewer, p = v.camera.position.clone();
  v.camera.updateMatrixWorld(true);
  return points.map(([x, y, z]) => {
    p.set(x, y, z).applyMatrix4(v.scene.matrixWorld).project(v.camera);
    return [p.x, p.y];
  });
}
"""
MESH_SIDES = {"stl": 8, "obj": 12, "dae": 16}  # facets around: 4 * sides triangles each
STL_RECORD = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def stl_triangles(path: Path) -> np.ndarray:
    """The triangles ``(T, 3, 3)`` of a binary STL file."""
    raw = Path(path).read_bytes()
    count = int(np.frombuffer(raw, "<u4", 1, 80)[0])
    return np.frombuffer(raw, STL_RECORD, count, 84)["v"].astype(float)


def write_obj(path: Path, tris: np.ndarray) -> Path:
    """Triangles ``(T, 3, 3)`` as a Wavefront OBJ file (one vertex per corner)."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in tris.reshape(-1, 3).tolist()]
    lines += [f"f {3 * k + 1} {3 * k + 2} {3 * k + 3}" for k in range(len(tris))]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_dae(path: Path, tris: np.ndarray, meter: float = 1.0, up: str = "Z_UP") -> Path:
    """Triangles ``(T, 3, 3)`` as a minimal COLLADA 1.4.1 file: one triangle mesh, its
    ``<unit meter>`` and ``<up_axis>`` (default metres, z up)."""
    n = len(tris)
    floats = " ".join(map(repr, tris.ravel().tolist()))
    params = "".join(f'<param name="{a}" type="float"/>' for a in "XYZ")
    path.write_text(
        '<?xml version="1.0" encoding="utf-8"?>\n'
        '<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">\n'
        f'<asset><unit name="unit" meter="{meter!r}"/><up_axis>{up}</up_axis></asset>\n'
        '<library_geometries><geometry id="mesh"><mesh>\n'
        f'<source id="pos"><float_array id="pos-array" count="{9 * n}">{floats}</float_array>\n'
        f'<technique_common><accessor source="#pos-array" count="{3 * n}" stride="3">{params}'
        "</accessor></technique_common></source>\n"
        '<vertices id="verts"><input semantic="POSITION" source="#pos"/></vertices>\n'
        f'<triangles count="{n}"><input semantic="VERTEX" source="#verts" offset="0"/>'
        f"<p>{' '.join(map(str, range(3 * n)))}</p></triangles>\n"
        "</mesh></geometry></library_geometries>\n"
        '<library_visual_scenes><visual_scene id="scene"><node id="link">'
        '<instance_geometry url="#mesh"/></node></visual_scene></library_visual_scenes>\n'
        '<scene><instance_visual_scene url="#scene"/></scene>\n</COLLADA>\n'
    )
    return path


def mesh_arm_scene(folder: Path):
    """A horizontal three-link arm drawn by an STL, an OBJ and a DAE mesh, one per link
    (the OBJ widened by the visual's ``scale``): the STL by a path relative to the URDF,
    the others by ``package://`` URIs of a package in the scene's ``package_dirs``.  Each
    mesh is the STL cylinder of its link, along the link's x axis."""
    from chains import chain_urdf

    lengths = [0.35, 0.3, 0.25]
    text = chain_urdf(lengths, [0.4, 0.3, 0.2])
    (folder / "meshes").mkdir()
    (folder / "pkgs" / "armmeshes").mkdir(parents=True)
    for k, (fmt, length) in enumerate(zip(MESH_SIDES, lengths, strict=True)):
        stl = folder / "meshes" / f"link{k + 1}.stl"
        write_cylinder_stl(stl, 0.03, length, MESH_SIDES[fmt])
        if fmt == "stl":
            uri, scale = f"meshes/link{k + 1}.stl", ""
        elif fmt == "obj":
            obj = write_obj(folder / "pkgs" / "armmeshes" / "link2.obj", stl_triangles(stl))
            uri, scale = f"package://armmeshes/{obj.name}", ' scale="1.5 1.5 1"'
        else:
            (folder / "pkgs" / "armmeshes" / "meshes").mkdir()
            write_dae(folder / "pkgs" / "armmeshes" / "meshes" / "link3.dae", stl_triangles(stl))
            uri, scale = "package://armmeshes/meshes/link3.dae", ""
        visual = (
            f'<visual><origin xyz="{length / 2!r} 0 0" rpy="0 {HALF_PI} 0"/>'
            f'<geometry><mesh filename="{uri}"{scale}/></geometry>'
            '<material name="orange"><color rgba="1.0 0.5 0.0 1.0"/></material></visual>'
        )
        link = f'<link name="link{k + 1}">'
        text = text.replace(link, link + visual)
    (folder / "arm.urdf").write_text(text)
    table = {
        "name": "mesh",
        "urdf": "arm.urdf",
        "package_dirs": ["pkgs"],
        "goal": {"position": [0.5, 0.4], "tolerance": 0.05},
        "obstacles": [{"name": "post", "kind": "circle", "center": [0.0, 0.6], "radius": 0.08}],
    }
    (folder / "scene.toml").write_text(tomli_w.dumps(table))
    return load_scene(folder / "scene.toml")


def double_pendulum_scene(folder: Path):
    """example-robot-data's double pendulum as it ships: ``package://`` STL visuals, in the
    vertical y-z plane."""
    if not DOUBLE_PENDULUM.is_file():
        pytest.skip(f"{DOUBLE_PENDULUM} is not installed")
    table = {
        "name": "double_pendulum",
        "urdf": str(DOUBLE_PENDULUM),
        "sim": {"max_torque": 20.0},
        "goal": {"position": [0.1, 0.1], "tolerance": 0.02},
    }
    (folder / "scene.toml").write_text(tomli_w.dumps(table))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # damping ignored; limits "0 0" taken as none
        return load_scene(folder / "scene.toml")


MESH_SCENES = {"stl-obj-dae": mesh_arm_scene, "double_pendulum": double_pendulum_scene}


def expected_meshes(arm, q: np.ndarray) -> dict[str, tuple[int, np.ndarray, np.ndarray]]:
    """Per visual node: the vertices three.js draws (one per triangle corner), the bounds of
    the file's vertices and of the vertices placed at ``q`` (Pinocchio's placements, the
    visual's ``scale``), from the mesh coal read (assimp: not three.js's readers)."""
    import pinocchio as pin

    model, gmodel = arm.model, arm.visual_model
    data, gdata = model.createData(), pin.GeometryData(gmodel)
    pin.forwardKinematics(model, data, np.asarray(q, dtype=float))
    pin.updateGeometryPlacements(model, data, gmodel, gdata)
    out = {}
    for gid, g in enumerate(gmodel.geometryObjects):
        local = np.asarray(g.geometry.vertices(), dtype=float)  # scaled by meshScale
        scale = np.asarray(g.meshScale, dtype=float).reshape(3)
        placed = local @ gdata.oMg[gid].rotation.T + gdata.oMg[gid].translation
        raw = local / scale
        bounds = (np.stack([a.min(0), a.max(0)]) for a in (raw, placed))
        out[g.name] = (3 * g.geometry.num_tris, *bounds)
    return out


def assert_meshes(found: dict, arm, q: np.ndarray | None) -> dict[str, int]:
    """The page's meshes are the arm's (and, unless ``q`` is None, placed at ``q``)."""
    expected = expected_meshes(arm, np.zeros(arm.model.nq) if q is None else q)
    assert set(found) == set(expected), (sorted(found), sorted(expected))
    counts = {}
    for name, (vertices, raw, placed) in expected.items():
        (mesh,) = found[name]
        counts[name] = mesh["vertices"]
        assert mesh["vertices"] == vertices, (name, mesh["vertices"], vertices)
        np.testing.assert_allclose(mesh["geometry"], raw, atol=1e-6, err_msg=name)
        if q is not None:
            np.testing.assert_allclose(mesh["placed"], placed, atol=1e-5, err_msg=name)
    return counts


def screen_directions(page, arm, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The unit direction from the arm's base to its end effector at ``q``, in the plane
    and on the screen (x to the right, y up, the viewport's aspect taken out)."""
    base = np.array([*arm.base_xy, arm.plane_z])
    tip = np.array([*arm.end_effector(np.asarray(q, dtype=float)), arm.plane_z])
    (bx, by), (tx, ty) = page.evaluate(SCREEN_JS, [base.tolist(), tip.tolist()])
    aspect = VIEWPORT["width"] / VIEWPORT["height"]
    plane, screen = (tip - base)[:2], np.array([(tx - bx) * aspect, ty - by])
    return plane / np.linalg.norm(plane), screen / np.linalg.norm(screen)


MESH_QS = {  # two poses each: where the page first shows the arm, and a live frame
    "stl-obj-dae": ([0.4, -0.8, 0.6], [np.pi / 2, 0.3, -0.5]),
    "double_pendulum": ([0.0, 0.0], [np.pi / 2, 0.0]),  # upright, then its tip to the left
}
MESH_VERTICES = {  # what three.js draws: three vertices per triangle of the file
    "stl-obj-dae": {"link1_0": 3 * 4 * 8, "link2_0": 3 * 4 * 12, "link3_0": 3 * 4 * 16},
    "double_pendulum": {"base_link_0": 36216, "link1_0": 2274, "link2_0": 1272},
}


@needs_chromium
@pytest.mark.slow
@pytest.mark.parametrize("arm_name", sorted(MESH_SCENES))
def test_mesh_visuals_are_drawn_live_and_in_the_static_page(browser, tmp_path, arm_name):
    """STL, OBJ and DAE visuals (and example-robot-data's package:// STL ones) are meshes
    of the file's triangles under the arm's node, placed where Pinocchio places them: on
    the live page, after a live frame of training, and on the static page.  The camera
    looks down on the arm's plane with its x to the right and its y up the screen, so the
    vertical double pendulum stands upright."""
    scene = MESH_SCENES[arm_name](tmp_path)
    arm = scene.arm
    formats = sorted(Path(g.meshPath).suffix for g in arm.visual_model.geometryObjects)
    assert formats == ([".dae", ".obj", ".stl"] if arm_name == "stl-obj-dae" else [".stl"] * 3)
    if arm_name == "double_pendulum":
        np.testing.assert_allclose(np.abs(arm.plane[2]), [1.0, 0.0, 0.0])  # a vertical plane
        np.testing.assert_allclose(arm.plane[1], [0.0, 0.0, 1.0])  # its y is world up
    first, then = (np.array(q) for q in MESH_QS[arm_name])
    meshes = len(arm.visual_model.geometryObjects)
    with Viewer(scene) as viewer:
        viewer.show(first)
        page, _ = open_page(browser, viewer.url, meshes)
        assert assert_meshes(page.evaluate(MESHES_JS), arm, first) == MESH_VERTICES[arm_name]
        plane, screen = screen_directions(page, arm, first)
        assert plane @ screen > 0.98, (plane, screen)
        html = viewer.write_html(tmp_path / "page.html")
        # a live frame, as armrl train --view sends it, moves the meshes
        stream = live_module._Stream(viewer.zmq_url)
        try:
            stream.send(viewer.frame_encoder(3)(then, np.stack([first, then])), 0.0)
            deadline = time.monotonic() + 30
            while True:
                try:
                    assert_meshes(page.evaluate(MESHES_JS), arm, then)
                    break
                except AssertionError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)
        finally:
            stream.close()
        page.evaluate(TWO_FRAMES_JS)
        plane, screen = screen_directions(page, arm, then)
        assert plane @ screen > 0.98, (plane, screen)
        page.close()
    page, requests = open_page(browser, html.as_uri(), meshes)
    assert all(urlparse(u).scheme in ("file", "data", "blob") for u in requests), requests
    assert assert_meshes(page.evaluate(MESHES_JS), arm, first) == MESH_VERTICES[arm_name]
    page.close()


@needs_chromium
@pytest.mark.slow
def test_view_html_of_a_mesh_arm(browser, tmp_path):
    """``armrl view RUN --html`` of a run on the STL / OBJ / DAE arm (its scene names the
    arm by a relative path and a package folder) draws the three meshes."""
    scene = mesh_arm_scene(tmp_path)
    run = tmp_path / "run"
    args = ["train", "ahc-pos", "--scene", str(tmp_path / "scene.toml"), "--cycles", "1"]
    assert main([*args, "--trials", "20", "--out", str(run)]) == 0
    html = tmp_path / "replay.html"
    done = run_cli("view", str(run), "--trials", "2", "--html", str(html))
    assert done.returncode == 0, done.stderr
    assert not servers_left(done)
    page, requests = open_page(browser, html.as_uri(), 3)
    assert all(urlparse(u).scheme in ("file", "data", "blob") for u in requests), requests
    assert page.evaluate(SCENE_JS)["replays"] == 2
    counts = assert_meshes(page.evaluate(MESHES_JS), scene.arm, None)  # the animation plays
    assert counts == MESH_VERTICES["stl-obj-dae"]
    page.close()


@needs_chromium
@pytest.mark.slow
def test_dae_unit_and_up_axis_are_not_applied(browser, tmp_path):
    """A DAE in millimetres with y up is drawn in the file's own coordinates, as coal
    (through assimp) reads it for collisions, so visual and collision mesh agree.
    three.js's ColladaLoader puts the unit's scale and the turn to y up on the scene's
    root as a scale and a quaternion, and meshcat merges the meshes with the root's
    matrix, which is not updated from them yet.  (rviz would scale such a file.)"""
    from chains import chain_urdf

    tris = stl_triangles(write_cylinder_stl(tmp_path / "link.stl", 0.03, 0.4, 12))
    write_dae(tmp_path / "link.dae", tris, meter=0.001, up="Y_UP")
    visual = (
        f'<visual><origin xyz="0.2 0 0" rpy="0 {HALF_PI} 0"/>'
        '<geometry><mesh filename="link.dae"/></geometry></visual>'
    )
    text = chain_urdf([0.4], [0.4]).replace('<link name="link1">', '<link name="link1">' + visual)
    (tmp_path / "arm.urdf").write_text(text)
    table = {"name": "dae", "urdf": "arm.urdf", "goal": {"position": [0.4, 0.0], "tolerance": 0.05}}
    scene = scene_from_table(table, base=tmp_path)
    (g,) = scene.arm.visual_model.geometryObjects
    vertices = np.asarray(g.geometry.vertices())
    file_bounds = [tris.reshape(-1, 3).min(0), tris.reshape(-1, 3).max(0)]
    np.testing.assert_allclose([vertices.min(0), vertices.max(0)], file_bounds, atol=1e-7)
    q = np.array([0.7])
    with Viewer(scene) as viewer:
        viewer.show(q)
        page, _ = open_page(browser, viewer.url, 1)
        found = page.evaluate(MESHES_JS)
        page.close()
    assert assert_meshes(found, scene.arm, q) == {"link1_0": 3 * 4 * 12}
    np.testing.assert_allclose(found["link1_0"][0]["geometry"], file_bounds, atol=1e-6)


# -- lifecycle of the command line ---------------------------------------------------------------
@pytest.mark.slow
def test_train_view_prints_the_url_and_leaves_no_server(tmp_path):
    out = tmp_path / "run"
    done = run_cli(
        "train", "ahc-pos", "--cycles", "2", "--trials", "60", "--view", "--out", str(out)
    )
    assert done.returncode == 0, done.stderr
    assert re.search(r"viewer: http://127\.0\.0\.1:\d+/static/", done.stdout), done.stdout
    assert "switched off" not in done.stderr
    assert (out / "agents.npz").exists()
    assert not servers_left(done)


@pytest.mark.slow
def test_sigterm_during_train_view_leaves_no_server(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "armrl.cli", "train", "ahc-pos", "--cycles", "1000"]
    proc = subprocess.Popen(
        [*cmd, "--trials", "200", "--view", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = ""
        while "viewer:" not in line:
            line = proc.stdout.readline()
            assert line, proc.communicate()
        servers = server_pids(proc.pid)
        assert len(servers) == 1
        proc.stdout.readline()  # a cycle went by while streaming
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    # armrl train turns SIGTERM into an exception (exit 143, checkpoint kept); the
    # viewer's handler stops the server first and hands the signal on to it
    assert proc.returncode != 0, err
    assert "switched off" not in err
    assert not wait_gone(servers)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGKILL])
def test_live_view_cleans_up_on_signals(run_dir, sig):
    proc, url = start_live_view(run_dir)
    try:
        servers = server_pids(proc.pid)
        assert len(servers) == 1
        sockets = listening(servers[0])
        assert sockets and all(addr == "127.0.0.1" for addr, _ in sockets), sockets
        assert port_open(url)
        proc.send_signal(sig)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    if sig == signal.SIGINT:
        assert code == 0  # Ctrl-C is how a live view ends
    else:
        assert code == -sig
    # SIGKILL cannot be caught: the server notices that its parent is gone
    assert not wait_gone(servers), servers
    assert not port_open(url)


@pytest.mark.slow
def test_view_listens_on_another_address_only_when_asked(run_dir):
    proc, url = start_live_view(run_dir, "--host", "127.0.0.2")
    try:
        assert urlparse(url).hostname == "127.0.0.2"
        (server,) = server_pids(proc.pid)
        sockets = dict((port, addr) for addr, port in listening(server))
        assert sockets[urlparse(url).port] == "127.0.0.2"
        assert set(sockets.values()) == {"127.0.0.1", "127.0.0.2"}  # ZeroMQ stays on loopback
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
    assert not wait_gone([server])


def test_bad_address_fails_cleanly(run_dir, tmp_path):
    html = tmp_path / "x.html"
    done = run_cli(
        "view", str(run_dir), "--trials", "1", "--html", str(html), "--host", "256.1.1.1"
    )
    assert done.returncode == 1
    assert "armrl view: error: the meshcat server exited" in done.stderr
    assert not html.exists()
    assert not servers_left(done)


# -- robustness and throttling of the live view --------------------------------------------------
def _train_until_disabled(trainer, view, seconds: float = 30.0) -> int:
    """Train cycle after cycle until the view switches off (or ``seconds`` pass)."""
    deadline, cycles = time.monotonic() + seconds, 0
    while view.enabled and time.monotonic() < deadline:
        trainer.run_cycle(view.callback())
        cycles += 1
    return cycles


@pytest.mark.parametrize("how", ["killed", "stopped"])
def test_training_goes_on_when_the_server_goes_away(how):
    trainer = Trainer(preset("ahc-pos", trials=100))
    viewer = Viewer(trainer.scene)
    view = TrainingView(viewer, trainer.sim, fps=50, timeout=0.5)
    pid = viewer.server_pid
    trainer.run_cycle(view.callback())
    assert view.enabled and view.frames > 0
    os.kill(pid, signal.SIGKILL if how == "killed" else signal.SIGSTOP)
    try:
        with pytest.warns(RuntimeWarning, match="switched off") as record:
            cycles = _train_until_disabled(trainer, view)
    finally:
        if how == "stopped" and Path(f"/proc/{pid}").exists():
            os.kill(pid, signal.SIGCONT)
    assert not view.enabled
    assert len([w for w in record if "switched off" in str(w.message)]) == 1
    frames = view.frames
    trainer.run_cycle(view.callback())  # training goes on, silently
    assert view.frames == frames
    assert trainer.cycle == cycles + 2
    assert not wait_gone([pid])


class _Clock:
    """A virtual ``time.perf_counter``: it moves only when told to, so that what the
    view decides depends on the fake training loop, not on the machine's load."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now

    def __getattr__(self, name: str):  # the rest of the time module, unchanged
        return getattr(time, name)


def _watch_frames(
    view: TrainingView, clock: _Clock | None = None, draw_seconds: float = 0.0
) -> list[np.ndarray]:
    """The trails of the frames ``view`` draws from now on; each frame moves ``clock``
    on by ``draw_seconds``."""
    real, trails = view._encoder, []

    class Watched:
        messages = real.messages

        def __call__(self, q, trail):
            trails.append(np.array(trail))
            if clock is not None:
                clock.now += draw_seconds
            return real(q, trail)

    view._encoder = Watched()
    return trails


@pytest.mark.parametrize(
    "fps, draw, budget, step_seconds, honour",
    [
        (10.0, 0.0, 0.5, 2e-5, False),
        (100.0, 0.01, 0.1, 2e-5, False),
        (50.0, 0.0, 0.5, 0.002, False),
        (25.0, 0.0, 0.5, 2e-5, True),
    ],
    ids=["fps", "budget", "slow-training", "honoured"],
)
def test_frames_are_throttled_and_show_whole_trials(
    scene, monkeypatch, fps, draw, budget, step_seconds, honour
):
    """A fake training loop on a virtual clock: every step takes ``step_seconds`` and
    moves lane 0 on, and calls ``on_step``, or, when ``honour``, calls it only after as
    many steps as it asked for; drawing a frame takes ``draw`` seconds."""
    sim = BatchSim(scene, 2, "position")
    trial = 40  # control steps per (fake) trial
    clock = _Clock()
    with Viewer(scene) as viewer:
        view = TrainingView(viewer, sim, fps=fps, budget=budget)
        monkeypatch.setattr(live_module, "time", clock)
        trails = _watch_frames(view, clock, draw)
        on_step = view.callback()
        steps = calls = idle_calls = 0
        wanted = 1
        while clock.now < 1.0:
            # trial k starts 1 rad further on in joint 1 than trial k - 1 ended
            k, s = divmod(steps, trial)
            if steps and not s:
                sim.end_q[:] = [1e-3 * steps + k - 1, -2e-3 * steps]
            sim.q[:] = [1e-3 * steps + k, -2e-3 * steps]
            sim.steps[:] = s
            steps += 1
            clock.now += step_seconds
            if honour and (wanted := wanted - 1) > 0:
                continue
            wanted = on_step(steps, 0)
            calls += 1
            idle_calls += wanted > 1
            assert isinstance(wanted, int) and wanted >= 1
        wall = clock.now
        monkeypatch.undo()
        view.close()
    if honour:  # between frames it asks for the steps until the next frame is due
        assert calls < steps / 5, (calls, steps)
        # a frame skipped because the (real) server is behind ends an idle stretch too
        due = view.frames + view.skipped
        assert idle_calls <= 2 * (due + 1), (idle_calls, view.frames, view.skipped)
    # at most one frame per 1/fps, and per draw/budget when drawing is slow
    least_gap = max(1.0 / fps, draw / budget)
    assert 2 <= view.frames + view.skipped <= wall / least_gap + 1, (view.frames, wall)
    assert view.frames >= 2 and view.frames == len(trails)
    # a frame is due every least_gap seconds, that is every this many steps
    assert steps >= 0.9 * least_gap / step_seconds * (view.frames + view.skipped - 1)
    for path in trails:  # consecutive steps of one trial, up to the state it ended in
        np.testing.assert_allclose(np.diff(path[:, 0]), 1e-3, atol=1e-12)
        assert 1 <= len(path) <= trial + 1
    lengths = {len(path) for path in trails}
    if step_seconds > 1e-3:  # a trial lasts 80 ms, frames come every 20 ms: trials so far
        assert min(lengths) < trial - 1
    else:  # trials of 40 steps take well under a frame: whole trials, 41 states
        assert lengths == {trial + 1}


def test_live_frames_are_what_meshcat_would_send(tmp_path):
    import pinocchio as pin
    import umsgpack
    from meshcat.commands import SetTransform
    from pinocchio.visualize.meshcat_visualizer import applyScalingOnHomegeneousTransform

    scene = three_link_scene(tmp_path)
    arm = scene.arm
    with Viewer(scene) as viewer:
        encoder = viewer.frame_encoder(scene.config.sim.max_steps + 1)
        q = np.array([0.3, -1.1, 0.7])
        trail = np.random.default_rng(1).uniform(-1, 1, (30, 3))
        messages = encoder(q, trail)
        data, gdata = arm.model.createData(), pin.GeometryData(arm.visual_model)
        pin.forwardKinematics(arm.model, data, q)
        pin.updateGeometryPlacements(arm.model, data, arm.visual_model, gdata)
        moving = [
            (gid, g) for gid, g in enumerate(arm.visual_model.geometryObjects) if g.parentJoint != 0
        ]
        assert len(messages) == len(moving) + 1 == 4
        for (gid, g), (kind, path, packed) in zip(moving, messages, strict=False):
            node = viewer.vis[viewer.robot.getViewerNodeName(g, pin.GeometryType.VISUAL)]
            matrix = applyScalingOnHomegeneousTransform(gdata.oMg[gid].homogeneous, g.meshScale)
            assert kind == b"set_transform" and path == node.path.lower().encode()
            assert packed == umsgpack.packb(SetTransform(matrix, node.path).lower())
        kind, path, packed = messages[-1]
        lowered = umsgpack.unpackb(packed)
        assert kind == b"set_object" and lowered["path"] == "/meshcat/scene/trail"
        ext = lowered["object"]["geometries"][0]["data"]["attributes"]["position"]["array"]
        xyz = np.frombuffer(ext.data, dtype=np.float32).reshape(-1, 3)
        tip = arm.end_effector(trail)
        np.testing.assert_allclose(xyz[0:-1:2, :2][:29], tip[:-1], atol=1e-6)
        np.testing.assert_allclose(xyz[1::2, :2][:29], tip[1:], atol=1e-6)
        np.testing.assert_allclose(xyz[58:, :2] - tip[-1], 0.0, atol=1e-6)
        np.testing.assert_allclose(xyz[:, 2], arm.plane_z)


def test_replay_records_greedy_trials(run_dir):
    from armrl.sim import EVENT_NAMES
    from armrl.train.runs import load_run
    from armrl.viz import record_trials

    config, scene, agent = load_run(run_dir)
    rng = agent.rng.copy()
    trials = record_trials(scene, agent, config.control, 4, seed=3)
    again = record_trials(scene, agent, config.control, 4, seed=3)
    assert len(trials) == 4
    np.testing.assert_array_equal(agent.rng, rng)  # the agents' random streams are kept
    for a, b in zip(trials, again, strict=True):
        np.testing.assert_array_equal(a.q, b.q)
        assert a.event == b.event and a.event in EVENT_NAMES[1:]
        assert 2 <= len(a.q) <= scene.config.sim.max_steps + 1
        assert a.q.shape[1] == scene.arm.n_joints
    with Viewer(scene) as viewer, pytest.raises(ValueError):
        viewer.animate([])


def test_live_frames_of_an_arm_the_planar_model_does_not_take(tmp_path):
    """Box links: the simulator steps the arm with Pinocchio, and the live view draws its
    trail with Pinocchio's end effector instead of failing."""
    from armrl.model.scene import data_path

    urdf = data_path("urdf", "two_link.urdf")
    old = '<geometry><cylinder radius="0.03" length="0.5"/></geometry>'
    text = urdf.read_text()
    assert old in text
    path = tmp_path / "box.urdf"
    path.write_text(text.replace(old, '<geometry><box size="0.5 0.06 0.06"/></geometry>'))
    scene = load_scene(urdf=path)
    with pytest.warns(RuntimeWarning, match="not a cylinder"):
        assert BatchSim(scene).backend == "pinocchio"
    with Viewer(scene) as viewer:
        encoder = viewer.frame_encoder(11)
        trail = np.random.default_rng(2).uniform(-1, 1, (10, 2))
        kind, _, packed = encoder(trail[-1], trail)[-1]
    import umsgpack

    lowered = umsgpack.unpackb(packed)
    ext = lowered["object"]["geometries"][0]["data"]["attributes"]["position"]["array"]
    xyz = np.frombuffer(ext.data, dtype=np.float32).reshape(-1, 3)
    tip = scene.arm.end_effector(trail)
    assert kind == b"set_object"
    np.testing.assert_allclose(xyz[0:-1:2, :2][:9], tip[:-1], atol=1e-6)


def test_the_live_view_follows_a_lane_that_trains(scene):
    """A lane that has trained its budget of env steps sits the later cycles out: before
    each cycle the view keeps its lane if it trains, else moves to the first that does,
    and draws that lane from then on."""
    sim = BatchSim(scene, 3, "position")
    sim.q[:] = [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]
    with Viewer(scene) as viewer:
        view = TrainingView(viewer, sim)
        trails = _watch_frames(view)
        try:
            assert view.follow(np.array([True, False, True])) is None and view.lane == 0
            assert view.follow(np.array([False, False, False])) is None and view.lane == 0
            assert view.follow(np.array([False, False, True])) == 2 and view.lane == 2
            view.frame()
            np.testing.assert_array_equal(trails[-1][-1], [0.5, 0.6])
            sim.q[2] = [0.7, 0.8]  # the view reads the lane's state where the simulator keeps it
            view.frame()
            np.testing.assert_array_equal(trails[-1][-1], [0.7, 0.8])
        finally:
            view.close()
