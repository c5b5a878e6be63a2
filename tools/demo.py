"""``make demo`` = ``python -m tools.demo``: fly one corridor episode with the shipped model.

The real daemon (lockstep on simulated time, see :mod:`tools.sim.lockstep`) flies the simulated
quadrotor through the seeded corridor of paper Fig. 3 with ``models/default``; the outcome is
printed and the pictures (Fig. 3 top view, Fig. 4 predicted scores) and a JSON summary are
written under ``out/demo/``. The first run also generates and compiles the NMPC solver for the
model (cached afterwards).

    python -m tools.demo [--seed 0] [--speed 3.0] [--controller nmpc] [--sensing d455]
                         [--out out/demo] [--tiny]

By default it flies at 3 m/s with the ``d455`` simulated-sensing preset (stereo noise, holes,
drops, 40 ms camera latency, odometry noise and drift; tools.sim.sensing); ``--sensing ideal``
is the noise-free camera, ``--speed 1.5`` the paper's cruise. From ``FAST_PROFILE_SPEED`` on it
flies the NMPC's speed band of tools.sim.profile (``config/nmpc_fast.yaml``, from 4 m/s
``config/nmpc_fast4.yaml``), and a simulated stereo camera gets the D455 preprocessing (stereo
holes, the ``open`` rule for no-return regions), as a mission for that flight would set them;
below it, the defaults (``config/nmpc.yaml``, IP-Basic alone).

``--tiny`` flies a 3 s slice of the episode (for tests of the wiring). Exit code 0 when the
episode ran (whatever its outcome), 2 on bad input or a missing model.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from tools.sim.profile import flight_settings


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed", type=float, default=3.0)
    ap.add_argument("--controller", default="nmpc", choices=("nmpc", "oracle", "no-avoidance"))
    ap.add_argument("--model", default="models/default")
    ap.add_argument("--sensing", default="d455", help="simulated sensing preset: ideal, d455, harsh")
    ap.add_argument("--out", default="out/demo")
    ap.add_argument("--tiny", action="store_true", help="fly only 3 s (wiring check)")
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from tools.sim.episode import EpisodeSpec, simulate
    from tools.sim.plots import episode_figures
    from tools.sim.scenarios import build_scene
    from tools.sim.sensing import preset

    try:
        sensing = preset(a.sensing)
        spec = EpisodeSpec(scenario="corridor", seed=a.seed, controller=a.controller, speed=a.speed,
                           model_dir=a.model, max_time=3.0 if a.tiny else None,
                           **flight_settings(a.speed, sensing))
        spec = spec.with_sensing(sensing)
        spec.validate()
        scene = build_scene(spec.scenario, spec.seed)
        if a.controller == "nmpc":
            from colpred_daemon.perception.model_file import load_model

            load_model(a.model, expected_camera=spec.camera_model)
    except (ValueError, OSError) as e:
        msg = str(e).splitlines()[0]
        hint = " (the demo flies the shipped model: train one with tools.train, or use --controller oracle)" \
            if "model" in msg else ""
        print(f"error: {msg}{hint}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    profile = Path(spec.nmpc_file).name if spec.nmpc_file else "nmpc.yaml"
    print(f"demo: corridor seed {a.seed}, {a.controller} at {a.speed} m/s ({profile}, hole rule "
          f"{spec.hole_rule}), sensing {a.sensing}, the real daemon on "
          f"simulated time (first run builds the NMPC solver; cached afterwards) ...", flush=True)
    t0 = time.perf_counter()
    try:
        res = simulate(spec, scene)
    except (ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    figs = episode_figures(res, out, "corridor")
    summary = res.summary()
    summary["wall_total_s"] = round(time.perf_counter() - t0, 2)
    summary["figures"] = [str(f) for f in figs]
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"outcome: {res.outcome}{' (' + res.detail + ')' if res.detail else ''} at t = {res.t_end:.1f} s "
          f"simulated; path {res.path_length:.1f} m, min gap to obstacles {res.min_clearance:.2f} m, "
          f"NMPC step p50 {summary['nmpc_p50_ms'] or float('nan'):.2f} ms; "
          f"{summary['wall_total_s']:.0f} s wall")
    print(f"pictures: {', '.join(str(f) for f in figs)}")
    print(f"summary:  {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
