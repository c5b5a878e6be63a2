"""Write ``head.npz`` (the head's weights, torch-free) into model directories saved before it.

``python -m tools.convert_model DIR [DIR ...]``: needs torch (reads ``weights.pt``); the daemon
then loads the directory without torch. Exit 2 with one line on a broken directory.
"""
from __future__ import annotations

import argparse
import sys

from colpred_daemon.perception.model_file import ModelError, convert_model_dir, load_model


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.convert_model", description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", help="model directories (model.json + weights.pt)")
    a = ap.parse_args(argv)
    for d in a.dirs:
        try:
            out = convert_model_dir(d)
            m = load_model(d)  # the torch-free path reads what was written
        except (ModelError, OSError) as e:
            print(f"convert_model: error: {e}", file=sys.stderr)
            return 2
        print(f"{out}: head n_z={m.n_z}, {len(m.head.hidden_w)} hidden layers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
