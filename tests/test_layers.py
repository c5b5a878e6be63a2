"""The daemon's floors: lower packages never import the runtime (data and imports flow one way)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "colpred_daemon"
# package -> packages of colpred_daemon it must never import
FORBIDDEN = {
    "timebase.py": {"runtime", "vehicle", "sources", "recording", "cli"},
    "geometry": {"runtime", "vehicle", "sources", "recording", "cli"},
    "vehicle": {"runtime", "recording", "cli"},
    "sources": {"runtime", "cli"},  # replay reads recordings
}


def _imported_packages(path: Path) -> set[str]:
    """First component below colpred_daemon of every import in ``path`` (relative or absolute)."""
    rel_parts = path.relative_to(PKG).parts[:-1]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(rel_parts[:len(rel_parts) - node.level + 1])
                parts = base + (node.module.split(".") if node.module else
                                [a.name for a in node.names][:1])
            elif node.module and node.module.startswith("colpred_daemon."):
                parts = node.module.split(".")[1:]
            else:
                continue
            if parts:
                out.add(parts[0].removesuffix(".py"))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("colpred_daemon."):
                    out.add(a.name.split(".")[1])
    return out


@pytest.mark.parametrize("room", sorted(FORBIDDEN))
def test_lower_floors_never_import_the_runtime(room):
    root = PKG / room
    files = [root] if root.is_file() else sorted(root.rglob("*.py"))
    assert files
    bad = {f.relative_to(PKG).as_posix(): sorted(_imported_packages(f) & FORBIDDEN[room])
           for f in files}
    assert {k: v for k, v in bad.items() if v} == {}
