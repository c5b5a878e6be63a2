"""Recorder benchmark: the cost of recording one depth frame, stage by stage, and whether each
stage holds the GIL.

``python -m tools.bench recorder [--recording samples/flight_sample.mcap] [--frames 60]
[--json out.json]``

Each stage runs in the main thread over the recording's frames (480x270). Meanwhile a probe
thread sleeps 0.2 ms in a loop: how late it wakes is how long it waited for the GIL (plus the
OS wake-up, the "idle" row), so a stage that holds the GIL shows as a late probe, one that
releases it (numpy loops, zstd, file writes) does not. The control loop is such a thread.
The switch interval is the daemon's, 0.5 ms: Python code holds the GIL at most that long
against a waiting thread, a single C call that keeps it (base64) as long as the call.

Stages: metres -> millimetres (``to_mm``); the JSON depth message (the format before,
``foxglove.RawImage``, base64 image); the CDR depth message (``sensor_msgs/msg/Image``); adding
each to an MCAP writer (``add_message``: a copy per message, and every 4 MB the chunk is
closed: zstd, CRC, copies); zstd and CRC of one 4 MB chunk.
"""
from __future__ import annotations

import argparse
import io
import json
import sys
import threading
import time
import zlib
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


class GilProbe:
    """A thread that sleeps 0.2 ms in a loop and records how late it wakes (ms)."""

    def __init__(self) -> None:
        self.late: list[float] = []
        self.on = False
        self._stop = False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop:
            t0 = time.perf_counter()
            time.sleep(0.0002)
            late = (time.perf_counter() - t0 - 0.0002) * 1e3
            if self.on:
                self.late.append(late)

    def stop(self) -> None:
        self._stop = True
        self._t.join()


def _stage(probe: GilProbe, fn: Callable[[Any], Any], items: list[Any]) -> dict[str, float]:
    walls, cpus = [], []
    probe.late = []
    probe.on = True
    for it in items:
        w0, c0 = time.perf_counter(), time.thread_time()
        fn(it)
        walls.append((time.perf_counter() - w0) * 1e3)
        cpus.append((time.thread_time() - c0) * 1e3)
    probe.on = False
    late = np.asarray(probe.late or [0.0])
    return {"n": len(items), "wall_p50": float(np.median(walls)),
            "wall_p99": float(np.percentile(walls, 99)), "wall_max": float(np.max(walls)),
            "cpu_p50": float(np.median(cpus)), "cpu_total": float(np.sum(cpus)),
            "probe_late_p50": float(np.median(late)),
            "probe_late_p99": float(np.percentile(late, 99)),
            "probe_late_max": float(late.max()), "probe_n": int(late.size)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench recorder", description=__doc__)
    ap.add_argument("--recording", type=Path, default=ROOT / "samples" / "flight_sample.mcap")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    import zstandard
    from mcap.writer import CompressionType, Writer

    from colpred_daemon.recording import RecordingError, RecordingReader, decode_depth
    from colpred_daemon.recording import schemas as S
    from colpred_daemon.recording.writer import McapSink, to_mm
    from colpred_daemon.sources.base import Intrinsics

    sys.setswitchinterval(0.0005)  # the daemon's (runtime/daemon.py)
    frames: list[tuple[np.ndarray, Intrinsics]] = []
    try:
        with RecordingReader(a.recording) as rec:
            for m in rec.messages([S.TOPIC_DEPTH]):
                frames.append((decode_depth(m.data), Intrinsics.from_dict(m.data["intrinsics"])))
                if len(frames) >= a.frames:
                    break
    except (RecordingError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        sinks = {fmt: McapSink(Path(tmp) / f"{fmt}.mcap", depth_format=fmt)
                 for fmt in ("json", "cdr")}
        probe = GilProbe()
        time.sleep(0.1)
        rows: dict[str, dict[str, float]] = {}
        rows["idle (the probe alone, 1 ms sleeps)"] = _stage(probe, lambda _: time.sleep(0.001),
                                                             list(range(200)))
        items = frames * 3
        rows["to_mm (metres -> uint16 mm)"] = _stage(probe, lambda f: to_mm(f[0]), items)
        msgs: dict[str, list[bytes]] = {}
        for fmt, sink in sinks.items():
            name = {"json": "JSON RawImage message (base64)", "cdr": "CDR Image message"}[fmt]
            rows[name + ", with to_mm"] = _stage(
                probe, lambda f, s=sink: s.encode(S.TOPIC_DEPTH, 1.0, ("depth", f[0], 1, f[1])),
                items)
            msgs[fmt] = [sink.encode(S.TOPIC_DEPTH, 1.0, ("depth", d, 1, i))[-1][2]
                         for d, i in frames]
        for fmt, ms in msgs.items():
            w = Writer(io.BytesIO(), compression=CompressionType.ZSTD, chunk_size=4 << 20)
            w.start()
            sid = w.register_schema("s", "jsonschema", b"{}")
            cid = w.register_channel("/d", "json", sid)
            k = [0]

            def add(m: bytes, w: Any = w, cid: int = cid) -> None:
                k[0] += 1
                w.add_message(cid, log_time=k[0], data=m, publish_time=k[0])

            rows[f"MCAP add_message, {fmt} (chunk closes included)"] = _stage(probe, add, ms * 6)
            chunk = b"".join(ms)[: 4 << 20]
            rows[f"zstd of a 4 MB {fmt} chunk"] = _stage(probe, zstandard.compress, [chunk] * 10)
        rows["CRC32 of 4 MB"] = _stage(probe, zlib.crc32, [chunk] * 10)
        probe.stop()
        for s in sinks.values():
            s.abandon()
    sizes = {fmt: float(np.mean([len(m) for m in ms])) for fmt, ms in msgs.items()}
    print(f"recorder benchmark: {a.recording.name}, {len(frames)} frames "
          f"{frames[0][0].shape[1]}x{frames[0][0].shape[0]}, message bytes JSON "
          f"{sizes['json']:.0f}, CDR {sizes['cdr']:.0f}")
    print("| stage (per call) | n | wall p50 / p99 / max ms | CPU p50 ms | probe late p50 / p99 / "
          "max ms |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['n']} | {r['wall_p50']:.3f} / {r['wall_p99']:.3f} / "
              f"{r['wall_max']:.2f} | {r['cpu_p50']:.3f} | {r['probe_late_p50']:.3f} / "
              f"{r['probe_late_p99']:.3f} / {r['probe_late_max']:.3f} |")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"benchmark": "recorder",
                                      "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
                                      "message_bytes": sizes, "stages": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
