"""Small input files that travel with a job: packed once, unpacked once per node.

A model directory, a scene file or an NMPC settings file named on the command line exists on the
machine that starts the job, not necessarily on the nodes. :class:`FileBundle` holds their bytes
(it travels inside the worker factory, which the object store sends once per node) and
:meth:`FileBundle.local_paths` unpacks them under the node's temporary directory, keyed by
content hash, so that the workers of one node share one copy. Base names are kept (a scene's
name may come from its file name).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

MAX_BUNDLE_BYTES = 256 * 1024 * 1024


@dataclass(frozen=True)
class FileBundle:
    """``entries``: (original path, ((relative file path, bytes), ...)) per file or directory."""

    entries: tuple[tuple[str, tuple[tuple[str, bytes], ...]], ...] = ()

    @staticmethod
    def of(paths: list[str], contents: dict[str, bytes] | None = None) -> "FileBundle":
        """``contents``: the bytes to send for some of the files instead of theirs (a file that
        names others, such as an NMPC file's ``extends:``, sent with them resolved)."""
        entries = []
        total = 0
        for p in dict.fromkeys(paths):  # each path once, in order
            root = Path(p)
            if contents and p in contents:
                items: tuple[tuple[str, bytes], ...] = (("", contents[p]),)
            elif root.is_dir():
                files = sorted(f for f in root.rglob("*") if f.is_file() and "__pycache__" not in f.parts)
                items = tuple((str(f.relative_to(root)), f.read_bytes()) for f in files)
            elif root.is_file():
                items = (("", root.read_bytes()),)
            else:
                raise ValueError(f"{p}: no such file or directory")
            total += sum(len(b) for _, b in items)
            entries.append((str(p), items))
        if total > MAX_BUNDLE_BYTES:
            raise ValueError(f"input files of {total / 1e6:.0f} MB are too large to send to the cluster")
        return FileBundle(tuple(entries))

    def digest(self) -> str:
        h = hashlib.sha256()
        for path, items in self.entries:
            h.update(Path(path).name.encode() + b"\0")
            for rel, data in items:
                h.update(rel.encode() + b"\0" + hashlib.sha256(data).digest())
        return h.hexdigest()[:16]

    def local_paths(self, base: str | Path | None = None) -> dict[str, str]:
        """Original path -> the unpacked copy on this node (unpacked by the first worker)."""
        root = Path(base or tempfile.gettempdir()) / "colpred-cluster" / self.digest()
        out = {}
        for k, (path, items) in enumerate(self.entries):
            dest = root / str(k) / (Path(path).name or "input")
            if not dest.exists():
                tmp = Path(tempfile.mkdtemp(prefix=".unpack-", dir=_mkdir(root / str(k))))
                target = tmp / dest.name
                for rel, data in items:
                    f = target / rel if rel else target
                    f.parent.mkdir(parents=True, exist_ok=True)
                    f.write_bytes(data)
                try:
                    os.rename(target, dest)  # atomic: another worker of this node may race us
                except OSError:
                    if not dest.exists():
                        raise
                shutil.rmtree(tmp, ignore_errors=True)
            out[path] = str(dest)
        return out


def _mkdir(p: Path) -> str:
    p.mkdir(parents=True, exist_ok=True)
    return str(p)
