"""Before a command starts work it checks that it can create its outputs: a tuning run that ends
on a traceback at its `--out` has thrown its minutes away, and a refused run leaves no folder.

Each check raises ConfigError, one line naming the option, the path and the reason, and creates
nothing (it writes and removes one probe file in the folder that would hold the outputs).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from elsd.schema import ConfigError


def check_output_file(path: Path, option: str) -> None:
    """`path` can be written as a file (created or replaced) by this process."""
    if path.is_dir():
        raise ConfigError(f"{option} {path}: is a folder, expected a file path")
    folder = path.parent
    if not folder.exists():
        if _nearest_existing(folder).is_dir():
            raise ConfigError(f"{option} {path}: folder {folder} does not exist")
        raise ConfigError(f"{option} {path}: {_nearest_existing(folder)} is not a folder")
    _probe(folder, option, path)


def check_output_dir(path: Path, option: str) -> None:
    """`path` is a folder this process can write into, or one `mkdir -p` can create."""
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {path}: exists and is not a folder")
    existing = _nearest_existing(path)
    if not existing.is_dir():
        raise ConfigError(f"{option} {path}: {existing} is not a folder")
    _probe(existing, option, path)


def first_missing(path: Path) -> Path | None:
    """The outermost folder of `path` that does not exist yet (what `mkdir -p` would create
    first, and what removes all it created), or None if `path` exists."""
    top = None
    path = path.absolute()
    while not path.exists():
        top, path = path, path.parent
    return top


def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.exists():
        path = path.parent
    return path


def _probe(folder: Path, option: str, path: Path) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".elsd-probe-", dir=folder)
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot create files in {folder}: "
                          f"{exc.strerror or exc} ({type(exc).__name__})") from None
    os.close(fd)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(probe)
