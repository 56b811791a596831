"""The mesh files of a URDF: ``package://NAME/rest`` URIs, resolved as ROS and Pinocchio
do, ``file://`` URIs and relative paths (:func:`mesh_file`, :func:`loadable_xml`).

A URDF from a ROS package or a description package names its meshes
``package://NAME/meshes/link.stl``: the file ``meshes/link.stl`` of the package ``NAME``.
:func:`package_dirs` lists the folders searched for packages, in order:

1. the explicit ones: ``--package-dir`` on the command line, then a scene's
   ``package_dirs`` (relative to the scene file);
2. every entry of ``ROS_PACKAGE_PATH`` (``os.pathsep``-separated, as ROS 1 sets it), then
   ``share`` of every prefix in ``AMENT_PREFIX_PATH`` (ROS 2);
3. the ``share`` folders of installed description packages: ``cmeel.prefix/share`` in
   every site-packages folder, where cmeel wheels such as ``example-robot-data`` put
   theirs (``package://example-robot-data/robots/...``).

:func:`resolve_package_uri` takes the first folder ``DIR`` of that list in which the file
exists, where the package folder is ``DIR`` itself when its name is ``NAME`` (a
``ROS_PACKAGE_PATH`` entry may name a package), ``DIR/NAME`` (Pinocchio's rule for its
``package_dirs``: folders that hold packages), or ``NAME`` up to :data:`SEARCH_DEPTH`
levels below ``DIR`` (a catkin workspace's ``src`` holds repositories that hold
packages; hidden folders are skipped).  A URI that no folder resolves is a
:class:`~armrl.errors.URDFError` naming the package and every folder searched.

A mesh given as a path, or as a ``file://`` URI, is relative to the URDF and must stay
inside the URDF's folder.  :class:`armrl.model.arm.Arm` checks every mesh with
:func:`mesh_file` and hands Pinocchio the XML of :func:`loadable_xml`, in which every URI
is the absolute path of the file checked.
"""

from __future__ import annotations

import os
import posixpath
import site
import sys
import sysconfig
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path

from armrl.errors import URDFError

SCHEME = "package://"
ENV_VARS = ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH")
SEARCH_DEPTH = 3  # levels below a folder at which a package folder may lie: DIR/a/b/NAME


def _env_dirs(environ: Mapping[str, str]) -> list[Path]:
    """``ROS_PACKAGE_PATH``'s entries, then ``share`` of ``AMENT_PREFIX_PATH``'s."""
    ros = [Path(p) for p in environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    ament = [Path(p) / "share" for p in environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    return ros + [p for p in ament if str(p) != "share"]  # an empty prefix names nothing


def installed_share_dirs() -> list[Path]:
    """The ``cmeel.prefix/share`` folder of every site-packages folder that has one.

    cmeel wheels (``example-robot-data``, ``pin``, ``coal`` ...) install a whole prefix
    into ``<site-packages>/cmeel.prefix``; description packages put their packages in its
    ``share``.  An empty list when none is installed.
    """
    folders: list[str] = []
    for key in ("purelib", "platlib"):
        if key in sysconfig.get_paths():
            folders.append(sysconfig.get_paths()[key])
    getsite = getattr(site, "getsitepackages", None)  # absent in some old virtualenvs
    folders += getsite() if getsite else []
    if site.ENABLE_USER_SITE:
        folders.append(site.getusersitepackages())
    folders += [p for p in sys.path if p]
    out: list[Path] = []
    for folder in folders:
        share = Path(folder) / "cmeel.prefix" / "share"
        if share.is_dir() and share.resolve() not in {p.resolve() for p in out}:
            out.append(share)
    return out


def package_dirs(
    extra: Iterable[str | os.PathLike] = (),
    environ: Mapping[str, str] | None = None,
) -> list[Path]:
    """The folders searched for ``package://`` URIs, in order, each once.

    Parameters
    ----------
    extra
        Folders searched first (``--package-dir``, a scene's ``package_dirs``); relative
        ones are relative to the working directory.
    environ
        The environment to read ``ROS_PACKAGE_PATH`` and ``AMENT_PREFIX_PATH`` from
        (default :data:`os.environ`).

    Returns
    -------
    list of pathlib.Path
        ``extra``, the environment's folders, then :func:`installed_share_dirs`, as
        absolute paths; folders that do not exist are kept (the error of an unresolved
        URI names them as missing).
    """
    env = os.environ if environ is None else environ
    out: list[Path] = []
    for folder in (*map(Path, extra), *_env_dirs(env), *installed_share_dirs()):
        folder = folder.expanduser().absolute()
        if folder not in out:
            out.append(folder)
    return out


def split_package_uri(uri: str) -> tuple[str, str]:
    """``("NAME", "rest")`` of ``package://NAME/rest``, the rest normalised (slashes
    before ``NAME`` are ignored, as Pinocchio does).

    Raises
    ------
    armrl.URDFError
        For a URI without a package name or a file, or whose rest leaves the package
        folder (``..``) or is absolute.
    """
    if not uri.startswith(SCHEME):
        raise URDFError(f"{uri!r} is not a {SCHEME} URI")
    # package:///NAME/rest (talos_data's URDFs) is package://NAME/rest to Pinocchio too
    name, _, rest = uri.removeprefix(SCHEME).lstrip("/").partition("/")
    if not name or name in (".", ".."):
        raise URDFError(f"{uri!r}: no package name (expected {SCHEME}NAME/path/to/file)")
    rest = posixpath.normpath(rest) if rest else ""
    if rest in ("", "."):
        raise URDFError(f"{uri!r}: names package '{name}' but no file in it")
    if rest.startswith("/") or rest == ".." or rest.startswith("../"):
        raise URDFError(f"{uri!r}: the path leaves the package folder of '{name}'")
    return name, rest


def _package_folders(folder: Path, name: str) -> Iterator[Path]:
    """Candidate folders of package ``name`` in ``folder``: ``folder`` itself when so
    named, ``folder/name``, then ``name`` deeper, breadth first, to :data:`SEARCH_DEPTH`."""
    if folder.name == name:
        yield folder
    level = [folder]
    for depth in range(1, SEARCH_DEPTH + 1):
        for parent in level:
            if (parent / name).is_dir():
                yield parent / name
        if depth == SEARCH_DEPTH:
            break
        below = []
        for parent in level:
            try:
                entries = sorted(os.scandir(parent), key=lambda e: e.name)
            except OSError:
                continue
            below += [Path(e.path) for e in entries if not e.name.startswith(".") and e.is_dir()]
        level = below


def resolve_package_uri(uri: str, dirs: Sequence[str | os.PathLike]) -> Path:
    """The file a ``package://NAME/rest`` URI names, found in the first of ``dirs`` that
    holds it (the rules are in the module docstring).

    Parameters
    ----------
    uri
        ``package://NAME/rest``.
    dirs
        Folders to search, in order (:func:`package_dirs`).

    Returns
    -------
    pathlib.Path
        The file, as an absolute path (symbolic links are kept).

    Raises
    ------
    armrl.URDFError
        For a malformed URI (:func:`split_package_uri`), or one that no folder resolves;
        the message names the package and every folder searched, marking missing ones.
    """
    name, rest = split_package_uri(uri)
    searched, without = [], []
    for folder in map(Path, dirs):
        folder = folder.absolute()
        if not folder.is_dir():
            searched.append(f"{folder} (missing)")
            continue
        searched.append(str(folder))
        for package in _package_folders(folder, name):
            target = package / rest
            if target.is_file():
                return target
            without.append(str(package))
    found = f"; package folders without that file: {', '.join(without)}" if without else ""
    places = ", ".join(searched) if searched else "none"
    raise URDFError(
        f"{uri!r}: no package '{name}' holding '{rest}' in the {len(searched)} folder(s) "
        f"searched (each as the package, or holding it up to {SEARCH_DEPTH} levels down): "
        f"{places}{found}. Name the folder that holds '{name}' with --package-dir, a "
        "scene's package_dirs or ROS_PACKAGE_PATH"
    )


def mesh_file(filename: str | None, what: str, path: Path, dirs: Sequence[Path]) -> Path:
    """The mesh file that a URDF's ``<mesh filename="...">`` names.

    Parameters
    ----------
    filename
        A ``package://`` URI, resolved in ``dirs`` (:func:`resolve_package_uri`), or a
        path or ``file://`` URI relative to the URDF, which must stay inside its folder.
    what
        The element, for messages (``link 'link1' visual 0``).
    path
        The URDF file.
    dirs
        Folders to search for packages, in order (:func:`package_dirs`).

    Returns
    -------
    pathlib.Path
        The file, as an absolute path.

    Raises
    ------
    armrl.URDFError
        Naming ``path`` and ``what``: no filename, a URI of another scheme, a package
        that no folder resolves, a path that leaves the URDF's folder, a missing file.
    """
    if not filename:
        raise URDFError(f"{path}: {what}: mesh without filename")
    if filename.startswith(SCHEME):
        try:
            return resolve_package_uri(filename, dirs)
        except URDFError as exc:
            raise URDFError(f"{path}: {what}: mesh {exc}") from None
    if "://" in filename and not filename.startswith("file://"):
        raise URDFError(
            f"{path}: {what}: mesh URI {filename!r} is not supported; "
            f"give a {SCHEME} URI or a path relative to the URDF"
        )
    rel = filename.removeprefix("file://")
    folder = path.parent.resolve()
    target = (folder / rel).resolve()
    if os.path.isabs(rel) or not target.is_relative_to(folder):
        raise URDFError(f"{path}: {what}: mesh path {filename!r} leaves the URDF's folder")
    if not target.is_file():
        raise URDFError(f"{path}: {what}: mesh file {filename!r} not found")
    return folder / rel


def loadable_xml(
    root: ET.Element, path: Path, dirs: Sequence[Path], absolute: bool = False
) -> str | None:
    """The URDF ``root`` (of file ``path``) as XML for Pinocchio, every mesh URI of its
    links (``package://``, ``file://``) replaced in place by the absolute path of the file
    (:func:`mesh_file`, with ``dirs``); ``None`` when it has no URI, and Pinocchio reads the
    file itself.  With ``absolute``, the meshes given as relative paths are made absolute
    too (for a copy written in another folder, such as the one PyBullet reads).

    Pinocchio finds ``package://NAME/rest`` only as ``DIR/NAME/rest`` of its
    ``package_dirs``, not in a package folder named by ``ROS_PACKAGE_PATH`` or lying
    deeper in one, and reads ``file://`` paths from the working directory: with the
    paths written out it loads exactly the files checked here.
    """
    meshes = [
        (f"link '{link.get('name')}' {tag}", mesh)
        for link in root.findall("link")
        for tag in ("visual", "collision")
        for mesh in link.findall(f"{tag}/geometry/mesh")
    ]
    if not any("://" in mesh.get("filename", "") for _, mesh in meshes):
        return None
    for what, mesh in meshes:
        filename = mesh.get("filename", "")
        if "://" in filename or absolute:
            mesh.set("filename", str(mesh_file(filename, what, path, dirs)))
    return ET.tostring(root, encoding="unicode")
