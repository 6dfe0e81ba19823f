"""Where a command writes: checked before any work, so that a bad path costs nothing.

Every file hopper writes (an archive, a shard, a picture) is created in its folder,
an archive as a temporary file renamed over the old one (:mod:`hopper.archive`).
So what matters is that the folder exists, is a folder, and accepts new files.
The only test that answers that everywhere (read-only mounts, /proc, ACLs, root
ignoring permission bits) is to create a file there: :func:`check_output_file`
and :func:`check_output_folder` create an empty probe file and remove it.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hopper.config import ConfigError


class OutputPathError(ConfigError):
    """An output path cannot be written (one-line message; a ConfigError, so every
    command reports it as a bad input)."""


def os_error_text(exc: OSError) -> str:
    """One line for an OSError: 'No space left on device: /data/x.h5'."""
    what = exc.strerror or " ".join(str(exc).split()) or type(exc).__name__
    return f"{what}: {exc.filename}" if exc.filename else what


def _probe(folder: Path, option: str, path: Path | None = None) -> None:
    """Create and remove an empty file in folder, or raise OutputPathError."""
    subject = f"{option} {path}" if path is not None else f"{option} {folder}"
    try:
        fd, probe = tempfile.mkstemp(prefix=".hopper-probe-", dir=folder)
    except OSError as exc:
        raise OutputPathError(f"{subject}: cannot create files in {folder} ({exc.strerror or exc})") from None
    os.close(fd)
    try:
        os.remove(probe)
    except OSError as exc:
        raise OutputPathError(f"{subject}: cannot remove files in {folder} ({exc.strerror or exc})") from None


def check_output_file(path: str | os.PathLike, option: str = "--out") -> Path:
    """Refuse a file path that cannot be written: its folder missing, not a folder
    or not accepting new files, or the path itself a folder or not a regular file.
    An existing regular file is fine (it is appended to or replaced).  Returns
    the path."""
    path = Path(path)
    folder = path.parent
    if not folder.exists():
        raise OutputPathError(f"the folder of {option} does not exist: {folder}")
    if not folder.is_dir():
        raise OutputPathError(f"{option} {path}: {folder} is not a folder")
    if path.is_dir():
        raise OutputPathError(f"{option} {path} is a folder; give a file name")
    if path.exists() and not path.is_file():
        raise OutputPathError(f"{option} {path} is not a regular file")
    _probe(folder, option, path)
    return path


def check_output_folder(path: str | os.PathLike, option: str) -> Path:
    """Refuse a folder that files are to be created in unless it exists, is a
    folder and accepts new files.  Returns the path."""
    path = Path(path)
    if not path.exists():
        raise OutputPathError(f"{option} {path} does not exist")
    if not path.is_dir():
        raise OutputPathError(f"{option} {path} is not a folder")
    _probe(path, option)
    return path
