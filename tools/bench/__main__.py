"""python -m tools.bench <name> [options]: benchmarks (dataset, encoder, field, nmpc, pipeline, recorder, soak, wakeup).

Each benchmark lives in ``tools/bench/<name>.py`` with ``main(argv) -> int``, imported only when
asked for, so a missing or broken one does not stop the others.
"""
from __future__ import annotations

import importlib
import sys

BENCHMARKS = ("dataset", "encoder", "field", "nmpc", "pipeline", "recorder", "soak", "wakeup")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        print("benchmarks: " + ", ".join(BENCHMARKS))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in BENCHMARKS:
        print(f"error: unknown benchmark {name!r} (choose {', '.join(BENCHMARKS)})", file=sys.stderr)
        return 2
    try:
        mod = importlib.import_module(f"tools.bench.{name}")
    except ModuleNotFoundError as e:
        if e.name == f"tools.bench.{name}":
            print(f"error: benchmark {name!r} is not available (tools/bench/{name}.py missing)", file=sys.stderr)
            return 2
        raise
    return int(mod.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
