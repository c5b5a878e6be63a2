"""Connect to a Ray cluster, or start a local instance, with one-line errors (exit 2 upstream).

``local`` starts Ray inside this process (``ray.init(num_cpus=N)``, no dashboard); if this
process already runs one (a test, a notebook) it is reused and left running. ``auto`` joins the
cluster of this machine (``ray start --head`` / ``ray start --address``). ``ray://HOST:PORT`` is
the Ray Client server of a head node (port 10001 by default); our code (``colpred_daemon``,
``tools``) travels with the job, the environment (``make venv``) must already be on every node.
"""
from __future__ import annotations

import contextlib
import os
import re
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

# The dispatch layer uses ray.wait / ray.kill / actor death errors as they are since Ray 2.9.
MIN_RAY = (2, 9)
MAX_RAY_MAJOR = 2
INSTALL_HINT = "pip install -e '.[cluster]' (make venv installs it)"
REACH_TIMEOUT_S = 5.0
LOCAL_WORKER_NICENESS = 0  # as the processes of a --workers pool


class ClusterError(ValueError):
    """Bad cluster input or a cluster that cannot run the work (one line, exit 2)."""


@dataclass(frozen=True)
class ClusterAddress:
    kind: str  # "local", "auto" or "client"
    host: str = ""
    port: int = 0

    @property
    def ray_address(self) -> str | None:
        return {"local": None, "auto": "auto"}.get(self.kind, f"ray://{self.host}:{self.port}")

    def __str__(self) -> str:
        return self.kind if self.kind != "client" else f"ray://{self.host}:{self.port}"


def parse_address(arg: str) -> ClusterAddress:
    """``local``, ``auto`` or ``ray://HOST:PORT``; ClusterError otherwise."""
    a = (arg or "").strip()
    if a in ("local", "auto"):
        return ClusterAddress(a)
    m = re.fullmatch(r"ray://(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-_]+):(\d{1,5})", a)
    if not m or not 0 < int(m.group(2)) < 65536:
        raise ClusterError(f"--cluster must be local, auto or ray://HOST:PORT, got {arg!r}")
    return ClusterAddress("client", m.group(1).strip("[]"), int(m.group(2)))


def import_ray() -> Any:
    """The ray module, or ClusterError naming the extra to install / the supported versions."""
    try:
        import ray
    except ImportError:
        raise ClusterError(f"--cluster needs Ray, which is not installed: {INSTALL_HINT}") from None
    version = str(getattr(ray, "__version__", "0"))
    nums = tuple(int(x) for x in re.findall(r"\d+", version)[:2])
    if len(nums) < 2 or nums < MIN_RAY or nums[0] > MAX_RAY_MAJOR:
        raise ClusterError(f"Ray {version} is not supported: the [cluster] extra needs "
                           f"ray>={MIN_RAY[0]}.{MIN_RAY[1]},<{MAX_RAY_MAJOR + 1} ({INSTALL_HINT})")
    return ray


def version_mismatch_line(message: str, address: ClusterAddress) -> str | None:
    """Ray's multi-line "Version mismatch" error as one line (None if it is not one)."""
    if "Version mismatch" not in message:
        return None
    rays = re.findall(r"Ray:\s*(\S+)", message)
    pys = re.findall(r"Python:\s*(\S+)", message)
    if len(rays) >= 2 and len(pys) >= 2:
        return (f"{address}: the cluster runs Ray {rays[0]} on Python {pys[0]}, this process Ray "
                f"{rays[1]} on Python {pys[1]}: every node needs the same versions (make venv)")
    return f"{address}: Ray version mismatch between this process and the cluster"


def check_reachable(address: ClusterAddress, timeout_s: float = REACH_TIMEOUT_S) -> None:
    """A TCP connect to the head first: Ray's own client and GCS connect retry for a minute or more.

    ``auto`` is resolved as Ray resolves it (RAY_ADDRESS, then the last ``ray start`` here)."""
    if address.kind == "local":
        return
    host, port = address.host, address.port
    if address.kind == "auto":
        try:
            from ray._private.services import canonicalize_bootstrap_address_or_die
        except ImportError:  # a Ray without this helper: leave the check to ray.init
            return
        try:
            found = canonicalize_bootstrap_address_or_die("auto")
        except ConnectionError as e:
            raise ClusterError(f"--cluster auto: {_first_line(e)} (start one with `ray start --head`)") from None
        host, _, p = found.rpartition(":")
        if not p.isdigit():
            return
        port = int(p)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as e:
        why = f"no answer in {timeout_s:.0f} s" if isinstance(e, TimeoutError) else (e.strerror or type(e).__name__)
        where = address if address.kind == "client" else f"{host}:{port} (auto)"
        raise ClusterError(f"cannot reach the Ray cluster at {where} ({why})") from None


def _first_line(e: BaseException) -> str:
    msg = str(e).strip()
    return msg.splitlines()[0] if msg else type(e).__name__


def _code_modules() -> list[str]:
    """The packages a remote job imports, sent with it so that every node runs this tree."""
    root = Path(__file__).resolve().parents[2]
    return [str(root / "colpred_daemon"), str(root / "tools")]


def _use_token_if_present() -> None:
    """Ray >= 2.5x clusters require a token by default, but a joining driver only sends one in
    token mode: turn it on when a token is at hand (RAY_AUTH_TOKEN[_PATH] or ~/.ray/auth_token)."""
    if "RAY_AUTH_MODE" in os.environ:
        return
    if os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH") or \
            (Path.home() / ".ray" / "auth_token").is_file():
        os.environ["RAY_AUTH_MODE"] = "token"


@contextlib.contextmanager
def connect(arg: str, num_cpus: int | None = None) -> Iterator[Any]:
    """Yield the ray module connected to ``arg``; shut down what this call started."""
    import logging

    address = parse_address(arg)
    if address.kind == "client":
        check_reachable(address)  # needs no Ray
    if address.kind != "local":
        _use_token_if_present()  # before Ray is imported: it reads the mode once
    ray = import_ray()
    if address.kind == "auto":
        check_reachable(address)  # resolving "auto" needs Ray
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "logging_level": logging.WARNING}
        if address.kind == "local":
            kwargs["num_cpus"] = num_cpus
            # Ray runs workers at nice 15 by default; here they are this machine's --workers.
            kwargs["_system_config"] = {"worker_niceness": LOCAL_WORKER_NICENESS}
        else:
            kwargs["runtime_env"] = {"py_modules": _code_modules(),
                                     "excludes": ["__pycache__", "*.pyc"]}
            kwargs.pop("include_dashboard")
        try:
            ray.init(address=address.ray_address, **kwargs)
        except Exception as e:  # ConnectionError, RuntimeError (versions), ValueError, grpc errors
            line = version_mismatch_line(str(e), address)
            raise ClusterError(line or f"cannot connect to the Ray cluster at {address}: {_first_line(e)}") from None
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def cluster_cpus(ray: Any) -> int:
    """Whole CPUs of the cluster (the default number of workers)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))
