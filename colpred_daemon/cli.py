"""``colpred-daemon``: run (flight or dry-run), validate a config, or control a running daemon.

subcommands:
  colpred-daemon --config mission.yaml                       # fly (systemd runs this)
  colpred-daemon --config mission.yaml --dry-run REC [--fast] [--out NEW.mcap] [--summary S.json]
  colpred-daemon check-config mission.yaml [--workdir DIR]   # preflight, before enabling the unit
  colpred-daemon ctl [--socket PATH | --config mission.yaml] status|start|stop|goto X Y Z|avoidance on|off

exit codes:
  0  success / clean shutdown
  1  runtime failure (systemd restarts the unit)
  2  bad input at start-up: one line on stderr naming the file and the key; nothing sent to any vehicle
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from .config.loader import ConfigError

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


class _LogfmtFormatter(logging.Formatter):
    """``level=info logger=colpred.daemon event=... ...``: one line per record, journald-friendly
    (under systemd stderr goes to the journal; the level prefix <N> sets the priority)."""

    PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
                logging.CRITICAL: 2}

    def __init__(self, journald: bool) -> None:
        super().__init__()
        self.journald = journald

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage().replace("\n", " ")
        line = f"level={record.levelname.lower()} logger={record.name} {msg}"
        if self.journald:
            return f"<{self.PRIORITY.get(record.levelno, 6)}>{line}"
        return f"{self.formatTime(record, '%H:%M:%S')} {line}"


def setup_logging(level: str) -> None:
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(_LogfmtFormatter(journald=bool(os.environ.get("JOURNAL_STREAM"))))
    root = logging.getLogger()
    root.handlers[:] = [h]
    root.setLevel(getattr(logging, level.upper(), logging.INFO))


def _fail(msg: str, code: int = EXIT_USAGE) -> int:
    print(f"colpred-daemon: error: {msg}", file=sys.stderr)
    return code


# -- check-config -----------------------------------------------------------------------------
UNIT_PATHS = ("/etc/systemd/system/colpred-daemon.service", "/lib/systemd/system/colpred-daemon.service")
DEFAULT_WORKDIR = "/var/lib/colpred"  # WorkingDirectory= of systemd/colpred-daemon.service


def service_workdir() -> tuple[str, str]:
    """The directory the service resolves relative paths from, and where that was read."""
    for unit in UNIT_PATHS:
        try:
            for line in Path(unit).read_text().splitlines():
                if line.strip().startswith("WorkingDirectory="):
                    return line.split("=", 1)[1].strip(), f"WorkingDirectory of {unit}"
        except OSError:
            continue
    return DEFAULT_WORKDIR, "the shipped unit's WorkingDirectory"


def preflight(cfg: Any, file: str) -> list[str]:
    """Everything the daemon loads before flying, without a vehicle: model files parse and fit
    the mission, the encoder's device exists, inputs exist. ConfigError naming file and key."""
    from .perception.encoder import available_providers, check_session, open_session, \
        resolve_device
    from .perception.model_file import load_model

    notes = []
    try:
        m = load_model(cfg.model.path, expected_camera=cfg.camera.model())
        check_session(m, open_session(m.onnx_path, ["CPUExecutionProvider"]))
    except ValueError as e:
        raise ConfigError(file, "model.path", str(e).splitlines()[0]) from None
    radius = getattr(cfg.nmpc, "drone_radius", None)
    if radius is not None and m.drone_radius > 0 and abs(m.drone_radius - radius) > 1e-6:
        raise ConfigError(file, "nmpc.drone_radius", f"{radius} m does not match the model's "
                          f"drone_radius {m.drone_radius} m ({m.path / 'model.json'})")
    try:
        dev = resolve_device(cfg.model.device, available_providers(), cfg.model.device_fallback)
    except ValueError as e:
        raise ConfigError(file, "model.device", str(e).removeprefix("model.device ")) from None
    notes.append(f"model {Path(m.path).resolve()} (n_z={m.n_z}, encoder on {dev})")
    src = cfg.source
    if "replay" in (src.camera, src.pose):
        if not Path(src.replay_path).is_file():
            raise ConfigError(file, "source.replay_path", f"{Path(src.replay_path).resolve()}: "
                              "no such file")
        from .recording.reader import RecordingReader

        try:
            RecordingReader(src.replay_path).close()
        except ValueError as e:
            raise ConfigError(file, "source.replay_path", str(e).splitlines()[0]) from None
    if cfg.recording.enabled:
        d = Path(time.strftime(cfg.recording.path)).resolve().parent
        while not d.exists() and d != d.parent:
            d = d.parent
        if not os.access(d, os.W_OK):
            raise ConfigError(file, "recording.path", f"{d} is not writable")
    return notes


def cmd_check_config(argv: Sequence[str]) -> int:
    workdir, origin = service_workdir()
    ap = argparse.ArgumentParser(
        prog="colpred-daemon check-config",
        description="Preflight: validate the mission file and load the model files as the service "
        "would, without a vehicle. Exit 0 OK, 2 with one line naming the file and the key.")
    ap.add_argument("file")
    ap.add_argument("--workdir", help="directory relative paths are resolved from (default: "
                    f"{workdir}, {origin})")
    ap.add_argument("--no-model", action="store_true", help="do not check the model directory")
    a = ap.parse_args(argv)
    from .config.mission import load_mission

    file = os.path.abspath(a.file)  # the file argument is relative to the caller
    if a.workdir:
        workdir, origin = a.workdir, "--workdir"
    if not os.path.isdir(workdir):
        return _fail(f"{workdir}: working directory ({origin}) does not exist; give --workdir")
    try:
        os.chdir(workdir)
        cfg = load_mission(file)
        notes = ["model not checked"] if a.no_model else preflight(cfg, file)
    except (ValueError, OSError) as e:
        return _fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
    print(f"{a.file}: OK (paths from {os.getcwd()}, {origin}; {cfg.source.camera} camera, "
          f"{cfg.source.pose} pose, {cfg.vehicle.autopilot} autopilot at {cfg.connection.url}, "
          f"{', '.join(notes)}, nmpc backend {getattr(cfg.nmpc, 'backend', '?')}, arm "
          f"{'allowed' if cfg.vehicle.allow_arm else 'never'})")
    return EXIT_OK


# -- ctl --------------------------------------------------------------------------------------
def cmd_ctl(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(prog="colpred-daemon ctl")
    ap.add_argument("--socket", help="control socket path (default: from --config or "
                    "/run/colpred/control.sock)")
    ap.add_argument("--config", help="mission file to take the socket path from")
    ap.add_argument("words", nargs=argparse.REMAINDER)
    a = ap.parse_args(argv)
    from .runtime.control_socket import parse_command, request

    try:
        parse_command(a.words)
    except ValueError as e:
        return _fail(str(e))
    path = a.socket
    if path is None and a.config:
        from .config.mission import load_mission

        try:
            path = load_mission(a.config).control.socket_path
        except ValueError as e:
            return _fail(str(e))
    path = path or "/run/colpred/control.sock"
    try:
        reply = request(path, a.words)
    except (OSError, ValueError) as e:
        return _fail(f"cannot reach the daemon at {path} ({e})", EXIT_FAILURE)
    print(json.dumps(reply, indent=2))
    return EXIT_OK if reply.get("ok") else EXIT_FAILURE


# -- run --------------------------------------------------------------------------------------
def format_summary(s: dict[str, Any]) -> str:
    def row(name: str, d: dict[str, Any], unit: str = "ms") -> str:
        if not d or not d.get("n"):
            return f"  {name:<24} (none)"
        return (f"  {name:<24} p50 {d['p50']:8.3f}  p99 {d['p99']:8.3f}  max {d['max']:8.3f} {unit}"
                f"  (n={d['n']})")

    rate = s.get("loop_rate_hz")
    lines = [
        f"dry-run summary ({'fast, simulated time' if s.get('fast') else 'recorded pace'})",
        f"  duration {s['duration_s']:.2f} s, {s['ticks']} control ticks, loop rate "
        f"{rate:.2f} Hz" if rate else f"  {s['ticks']} control ticks",
        row("period", s["period_ms"]), row("period jitter |dT-T|", s["jitter_ms"]),
        row("tick lateness", s["late_ms"]), row("depth -> setpoint", s["frame_to_setpoint_ms"]),
        row("hole filling", s["fill_ms"]), row("encoder", s["encode_ms"]),
        row("NMPC step", s["solve_ms"]),
        f"  frames {s['frames']} (rejected {s['frames_rejected']}), latents {s['latents']}, "
        f"poses {s['poses']}, setpoints {s['setpoints_sent']} "
        f"({s['motion_setpoints']} motion), overruns {s['overruns']}",
        f"  zero-setpoint reasons: {s['zero_setpoint_reasons']}",
        f"  failsafe events: {s.get('failsafe_events', [])}",
        f"  recording: {s.get('recording')}"
        + (f" ({s['recording_dropped']} messages dropped: the disk fell behind)"
           if s.get("recording_dropped") else ""),
    ]
    if s.get("input_note"):
        lines.append(f"  input: {s['input_note']}")
    return "\n".join(lines)


FAILSAFE_KINDS = ("solver_failsafe", "frame_rejected", "engage_failed", "leave_incomplete",
                  "send_failed")


async def _run_daemon(asm: Any) -> int:
    daemon, clock = asm.daemon, asm.clock
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            loop.add_signal_handler(sig, daemon.request_shutdown, sig.name)
        except (NotImplementedError, RuntimeError):
            pass
    task = asyncio.create_task(daemon.run())
    driver = None
    stop = asyncio.Event()
    if asm.fast:
        driver = asyncio.create_task(clock.run_free(stop))
    try:
        return await task
    finally:
        stop.set()
        if driver is not None:
            driver.cancel()


def cmd_run(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(prog="colpred-daemon", description=__doc__.split("\n\n")[0],
                                 epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="mission YAML")
    ap.add_argument("--dry-run", metavar="RECORDING", help="replay a recording; no vehicle")
    ap.add_argument("--fast", action="store_true", help="dry-run as fast as possible "
                    "(simulated time)")
    ap.add_argument("--out", help="dry-run: new recording path")
    ap.add_argument("--summary", help="dry-run: summary JSON path (default: next to --out)")
    ap.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    a = ap.parse_args(argv)
    if a.fast and not a.dry_run:
        return _fail("--fast needs --dry-run")
    from .config.mission import load_mission
    from .recording.outputs import check_outputs
    from .runtime.assemble import assemble, default_dry_run_output
    from .runtime.notify import Notifier
    from .vehicle.base import LinkError

    from .runtime.instance_lock import InstanceLock

    if not a.dry_run and (a.out or a.summary):
        return _fail("--out and --summary need --dry-run")
    instance: InstanceLock | None = None
    try:
        cfg = load_mission(a.config)
        setup_logging(a.log_level or cfg.log_level)
        summary_path = None
        out = a.out
        if a.dry_run:  # every output checked before anything is built, read or written
            out = Path(a.out) if a.out else default_dry_run_output(Path(a.dry_run))
            summary_path = Path(a.summary) if a.summary else out.with_suffix(".summary.json")
            check_outputs({"--out": out, "--summary": summary_path},
                          {"input recording": Path(a.dry_run)})
        else:  # a flight: one per control socket and MAVLink port, before any opens
            instance = InstanceLock.acquire(cfg)
        asm = assemble(cfg, dry_run=a.dry_run, fast=a.fast, out=out,
                       notifier=Notifier.from_env())
    except (ConfigError, ValueError, OSError) as e:
        if instance is not None:
            instance.release()
        return _fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
    if asm.input_note:
        print(f"colpred-daemon: warning: {asm.input_note}", file=sys.stderr)
    from .runtime.threads import limit_compute_threads

    limit_compute_threads(cfg.runtime.compute_threads)  # process-wide: the daemon's own process
    from .runtime.pm_qos import hold_cpu_latency

    latency_qos = hold_cpu_latency(cfg.runtime.cpu_latency_qos and not a.fast, cfg.runtime.cpu_latency_us)
    code = EXIT_OK
    try:
        code = asyncio.run(_run_daemon(asm))
    except* LinkError as eg:
        code = _fail(str(eg.exceptions[0]))
    except* (ValueError, OSError) as eg:  # e.g. a broken recording found while replaying
        code = _fail(str(eg.exceptions[0]).splitlines()[0], EXIT_FAILURE)
    except* Exception as eg:
        logging.getLogger("colpred.daemon").exception("event=crash")
        code = _fail(f"runtime failure: {eg.exceptions[0]!r}", EXIT_FAILURE)
    latency_qos.close()
    if instance is not None:
        instance.release()
    from .control import c_stdout

    c_stdout.report()  # acados' C-level prints: a count and the last status, in the log
    if a.dry_run:
        s = asm.daemon.stats.summary()
        s["fast"] = a.fast
        s["recording"] = str(asm.recording_path) if asm.recording_path else None
        rec = asm.daemon.parts.recorder
        s["recording_dropped"] = rec.dropped if rec is not None else 0
        s["input"] = str(a.dry_run)
        s["exit_code"] = code
        s["failsafe_events"] = [e for e in s["events"] if e["kind"] in FAILSAFE_KINDS]
        s["input_note"] = asm.input_note
        print(format_summary(s))
        try:
            summary_path.write_text(json.dumps(s, indent=1, default=float))
            print(f"  summary: {summary_path}")
        except OSError as e:  # checked before the run; the directory changed since
            code = _fail(f"--summary {summary_path}: cannot write ({e.strerror or e})",
                         EXIT_FAILURE)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    hard_exit = argv is None  # console entry point; tests pass argv and get the code back
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "check-config":
        return cmd_check_config(argv[1:])
    if argv and argv[0] == "ctl":
        return cmd_ctl(argv[1:])
    code = cmd_run(argv)
    # Leave at once: a MAVSDK call stuck in an executor thread must not hold the process past the
    # shutdown budget (everything is flushed and closed by now).
    sys.stdout.flush()
    sys.stderr.flush()
    if not hard_exit:
        return code
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
