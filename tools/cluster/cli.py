"""The ``--cluster`` option, the same on every tool that takes it (no Ray import here)."""
from __future__ import annotations

import argparse

from .connect import ClusterAddress, parse_address


def add_cluster_argument(ap: argparse.ArgumentParser, same_as: str) -> None:
    """``--cluster ADDR``; ``same_as`` says what stays identical to a ``--workers 1`` run."""
    ap.add_argument("--cluster", default=None, metavar="ADDR",
                    help="run on Ray: local (start one here), auto (this machine's cluster) or "
                         f"ray://HOST:PORT; {same_as} as with --workers 1 (docs/cluster.md)")


def workers_help() -> str:
    return "worker processes (default 1); with --cluster, actors (default one per cluster CPU)"


def checked_address(arg: str | None) -> ClusterAddress | None:
    """The parsed ``--cluster`` value (None without it); ClusterError (one line) if malformed."""
    return None if arg is None else parse_address(arg)
