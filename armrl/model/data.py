"""The arms and scenes shipped with the package, by name: ``"two_link"``, ``"paper"``.

``armrl.load_arm("two_link")`` and ``armrl.load_scene("three_link")`` find the packaged
files from any directory, in the way robot_descriptions names its robots; a path to a
file works as before, and an existing file always wins over a packaged name.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

SUFFIX = {"urdf": ".urdf", "scenes": ".toml"}


def data_path(kind: str, name: str) -> Path:
    """Path of a file shipped with the package: ``data_path("scenes", "paper.toml")``."""
    return Path(str(resources.files("armrl") / "data" / kind / name))


def packaged_names(kind: str) -> list[str]:
    """The packaged names of a kind (``"urdf"`` or ``"scenes"``), sorted."""
    folder = data_path(kind, "")
    return sorted(p.stem for p in folder.glob(f"*{SUFFIX[kind]}"))


def resolve(kind: str, value: str | os.PathLike, base: Path | None = None) -> Path:
    """The file ``value`` names: ``base / value`` (the working directory by default) if it
    exists, else the packaged file of that name (``"two_link"`` or ``"two_link.urdf"``)
    if there is one, else ``base / value`` (for the caller's own error)."""
    path = (base or Path.cwd()) / Path(value)
    if path.exists() or len(Path(value).parts) != 1:
        return path
    stem = Path(value).stem if Path(value).suffix == SUFFIX[kind] else str(value)
    packaged = data_path(kind, stem + SUFFIX[kind])
    return packaged if packaged.is_file() else path
