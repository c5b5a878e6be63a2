"""Output paths checked before a run: never the input, always writable, nothing left behind.

A run that would overwrite its input (``--dry-run REC --out REC``, also through a symlink, a
relative path or a hard link) or could not write an output at its end (``--summary`` in a
read-only directory) is refused before anything is written, with a one-line error.
"""
from __future__ import annotations

import os
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that must not or cannot be written (one line)."""


def same_file(a: Path, b: Path) -> bool:
    """The same file: equal after resolving symlinks and '..', or the same inode."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_outputs(outputs: dict[str, Path], inputs: dict[str, Path]) -> None:
    """Raise OutputPathError unless every output differs from every input and from each other
    and can be created or appended to (its directory is created if missing). Writes nothing
    that stays: a probe file that did not exist before is removed again."""
    items = list(outputs.items())
    for i, (what, path) in enumerate(items):
        for in_what, src in inputs.items():
            if same_file(path, src):
                raise OutputPathError(f"{what} {path}: is the {in_what} ({src}); refusing to "
                                      "overwrite it")
        for other_what, other in items[:i]:
            if same_file(path, other):
                raise OutputPathError(f"{what} {path}: same file as {other_what}")
        probe_writable(path, what)


def probe_writable(path: Path, what: str) -> None:
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputPathError(f"{what} {path}: cannot create its directory "
                              f"({e.strerror or e})") from None
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as e:
        raise OutputPathError(f"{what} {path}: not writable ({e.strerror or e})") from None
    if not existed:
        path.unlink(missing_ok=True)
