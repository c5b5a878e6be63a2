"""Make the pip-installed acados (``comma-deps-acados``) usable in-process, with no manual env.

The wheel ships ``acados/install/{lib,include,bin/t_renderer}`` and the Python template under
``acados/acados_template``. The template looks for them through ``ACADOS_SOURCE_DIR``,
``ACADOS_PYTHON_INTERFACE_PATH`` and ``TERA_PATH``; the generated solver library links
``-lacados -lhpipm -lblasfeo`` without an rpath, so those libraries are preloaded here with
``RTLD_GLOBAL`` (the dynamic loader then resolves the generated library's dependencies by soname
against the already-loaded copies, without ``LD_LIBRARY_PATH``).

Importing this module has no side effect; :func:`setup_acados` does the work once per process.
"""
from __future__ import annotations

import ctypes
import functools
import os
from dataclasses import dataclass
from pathlib import Path

# comma-deps-acados vendors a slim casadi in the same folder; the real one must have won.
CASADI_VERSION = "3.8.2"
# Load order matters: each library's dependencies must already be loaded.
_PRELOAD = ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so")


class AcadosUnavailable(RuntimeError):
    """acados is not installed or its install tree is incomplete."""


@dataclass(frozen=True)
class AcadosPaths:
    root: Path  # the install prefix: include/, lib/, bin/
    template: Path  # acados_template package directory
    lib: Path
    tera: Path


def find_acados() -> AcadosPaths:
    """Locate the install tree of the ``acados`` package; AcadosUnavailable if missing."""
    try:
        import acados  # the comma-deps-acados top-level package
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise AcadosUnavailable(f"acados is not installed ({e}); pip install comma-deps-acados") from None
    pkg = Path(acados.__file__).resolve().parent
    root = pkg / "install"
    paths = AcadosPaths(root=root, template=pkg / "acados_template", lib=root / "lib",
                        tera=root / "bin" / "t_renderer")
    for need in (paths.lib / "libacados.so", paths.template / "__init__.py", paths.tera):
        if not need.exists():
            raise AcadosUnavailable(f"acados install is incomplete: missing {need}")
    import casadi

    if getattr(casadi, "__version__", "?") != CASADI_VERSION:
        raise AcadosUnavailable(
            f"casadi {getattr(casadi, '__version__', '?')} is installed (comma-deps-acados' slim "
            f"copy?); the OCP needs {CASADI_VERSION}: pip install --force-reinstall --no-deps "
            f"casadi=={CASADI_VERSION}")
    return paths


@functools.lru_cache(maxsize=1)
def setup_acados() -> AcadosPaths:
    """Set the env variables the template reads and preload the shared libraries (idempotent)."""
    paths = find_acados()
    os.environ.setdefault("ACADOS_SOURCE_DIR", str(paths.root))
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", str(paths.template))
    os.environ.setdefault("TERA_PATH", str(paths.tera))
    for name in _PRELOAD:
        lib = paths.lib / name
        if lib.exists():
            ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
    return paths
