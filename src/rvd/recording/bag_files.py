"""Which files make a bag: the .mcap files of a rosbag2 directory, or the .mcap file given."""
from __future__ import annotations

import os
from pathlib import Path

from rvd.recording.metadata_yaml import read_bag_info


def mcap_files(path: str | os.PathLike[str]) -> list[Path]:
    """The .mcap file(s) of a bag directory, or the file itself.

    A directory's files are those its ``metadata.yaml`` lists when it is readable and every
    listed file exists; otherwise (no, a damaged or a stale ``metadata.yaml``) every ``*.mcap``
    in it, sorted: the .mcap files win. ``rvd-bag check`` reports the disagreement.
    """
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"no bag at {path}")
    info = read_bag_info(path)
    if info is not None and info.files:
        listed = [path / Path(name).name for name in info.files]
        if all(Path(name).name and f.is_file() for name, f in zip(info.files, listed)):
            return listed
    files = sorted(p for p in path.glob("*.mcap") if p.is_file())
    if not files:
        raise FileNotFoundError(f"no .mcap file in {path}")
    return files


def bag_directory(path: str | os.PathLike[str]) -> Path | None:
    """The rosbag2 directory of a bag path (the directory, or a file's parent if it holds
    ``metadata.yaml``); None for a bare .mcap file."""
    path = Path(path)
    if path.is_dir():
        return path
    return path.parent if (path.parent / "metadata.yaml").is_file() else None


__all__ = ["bag_directory", "mcap_files"]
