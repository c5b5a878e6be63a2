"""Soak: the production daemon at real pace for minutes to hours, checked for leaks and stalls.

``python -m tools.bench soak --minutes 60 [--period-s 60] [--warmup-s 60] [--model models/default]
[--backend acados|casadi] [--workdir DIR] [--json out.json] [--log daemon.log]``

The daemon is the real process (``python -m colpred_daemon.cli --config ...``: mock camera at
30 fps rendering from the vehicle's pose, MAVSDK link, control socket, MCAP recording) flying
the fake PX4 (:class:`tools.sim.fake_px4.FakePX4`, over UDP, in this process) engaged, on a
looping square route: each leg is a ``goto`` on the control socket, sent when the previous goal
is reached (or after ``--leg-timeout-s``), so the NMPC replans every few seconds for the whole run.
systemd's watchdog is played by this process: ``NOTIFY_SOCKET`` + ``WATCHDOG_USEC`` (2 s, the
unit's ``WatchdogSec``) are set and every ``WATCHDOG=1`` datagram is timed.

Per period (a minute by default) it reports: RSS, open file descriptors and threads of the daemon
(``/proc``), control-loop jitter p99 (the worst of the 10 s windows ``ctl status`` reports in the
period), watchdog pets and missed ones (a gap over ``WATCHDOG_USEC``: systemd would have killed
the service), solver failures, legs flown, engaged or not, and the recording's size on disk.

Checks (exit 1 if one fails): RSS growth <= 10 MB from the end of the warm-up to the end (the
lowest of the first 3 rows after warm-up against the lowest of the last 3), no fd
growth after warm-up, no missed watchdog, daemon alive until the end and exit 0 on SIGTERM; with
``--busy-core``: engaged ticks zeroed for staleness <= 2 % and depth -> setpoint p99 <= 30 ms
(every frame after warm-up, read back from the recording).
When the daemon leaves offboard (a safety reaction, e.g. to a telemetry gap) the soak sends
``start`` as an operator would and lists each time with its reason (not a failed check).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .busy import start_busy_loop, stop_busy_loop

ROOT = Path(__file__).resolve().parents[2]
WATCHDOG_USEC = 2_000_000  # systemd/colpred-daemon.service: WatchdogSec=2s
STATUS_WINDOW_S = 10.0  # `ctl status` "recent" covers the last 1000 ticks = 10 s at 100 Hz
LATENCY_WINDOW_S = 1000 / 30.0  # ... and the last 1000 frame latencies = 33 s at 30 fps
ROUTE = ((5.0, 0.0, 0.0), (5.0, 5.0, 0.0), (0.0, 5.0, 0.0), (0.0, 0.0, 0.0))  # goal frame: start
RSS_GROWTH_MAX_MB = 10.0
STALE_REASONS = ("stale_pose", "stale_depth", "stale_latent", "no_pose", "no_depth",
                 "no_latent")
STALE_MAX_PCT = 2.0  # issue 15: engaged ticks zeroed for staleness under a busy core
DEPTH_TO_SETPOINT_P99_MAX_MS = 30.0
FLOOR_ROWS = 3  # RSS growth compares the lowest of the first and of the last rows after warm-up


class WatchdogListener:
    """The systemd side of sd_notify: a datagram socket that times every message."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        path.unlink(missing_ok=True)  # left by an earlier soak in the same --workdir
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.pets: list[float] = []
        self.ready_at: float | None = None
        self.stopping_at: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-notify", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.sock.recv(4096).decode("utf-8", "replace")
            except socket.timeout:
                continue
            except OSError:
                return
            t = time.monotonic()
            with self._lock:
                for line in msg.splitlines():
                    if line == "WATCHDOG=1":
                        self.pets.append(t)
                    elif line == "READY=1" and self.ready_at is None:
                        self.ready_at = t
                    elif line == "STOPPING=1" and self.stopping_at is None:
                        self.stopping_at = t

    def pets_between(self, t0: float, t1: float) -> list[float]:
        with self._lock:
            return [t for t in self.pets if t0 <= t < t1]

    def gaps(self, t0: float, t1: float) -> list[float]:
        """Intervals between consecutive pets (and from t0 to the first) inside [t0, t1)."""
        with self._lock:
            ts = [t0] + [t for t in self.pets if t0 <= t < t1] + [t1]
        return [b - a for a, b in zip(ts, ts[1:])]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


def proc_sample(pid: int) -> dict[str, float]:
    """RSS (MB), threads and open fds of a process, from /proc."""
    out: dict[str, float] = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, val = line.partition(":")
        if key == "VmRSS":
            out["rss_mb"] = int(val.split()[0]) / 1024.0
        elif key == "Threads":
            out["threads"] = int(val)
    out["fds"] = len(os.listdir(f"/proc/{pid}/fd"))
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    out["cpu_s"] = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime+stime
    return out


@dataclass
class Row:
    """One period of the soak."""

    minute: float  # end of the period, minutes since engaged
    rss_mb: float
    fds: int
    threads: int
    jitter_p99_ms: float | None
    pets: int
    missed_pets: int
    max_pet_gap_s: float
    solver_failures: int
    legs: int
    legs_timed_out: int
    restarts: int  # `ctl start` after the daemon had left offboard in the period
    engaged: bool
    recording_mb: float
    cpu_pct: float = 0.0  # the daemon's CPU time over the period (100 = one core)
    ticks: int = 0
    stale_ticks: int = 0  # engaged ticks zeroed for stale pose/depth/latent in the period
    depth_to_setpoint_p99_ms: float | None = None
    zero_reasons: dict[str, int] = field(default_factory=dict)
    load1: float = 0.0

    @property
    def stale_pct(self) -> float:
        return 100.0 * self.stale_ticks / self.ticks if self.ticks else 0.0


def _timeout_note(st: dict[str, Any], minute: float, goal: tuple[float, ...],
                  timeout_s: float) -> str:
    """Why a leg timed out, from the daemon's status: where it was, what it was sending."""
    return (f"leg to {list(goal)} timed out after {timeout_s:g} s at {minute:.2f} min: state "
            f"{st.get('state')}, goal_relative {st.get('goal_relative')}, zero-setpoint reasons "
            f"{st.get('zero_setpoint_reasons')}")


def mission_yaml(work: Path, port: int, model: str, backend: str | None) -> Path:
    from colpred_daemon.config.loader import merge_mappings

    raw = merge_mappings(yaml.safe_load((ROOT / "config" / "mission.yaml").read_text()), {
        "log_level": "info",  # state changes and goals in the log: what happened, when
        "connection": {"url": f"udpin://127.0.0.1:{port}", "connect_timeout_s": 30.0},
        "source": {"camera": "mock", "pose": "mavlink", "fps": 30},
        "model": {"path": str(Path(model).resolve()), "device": "cpu"},
        "goal": {"position": list(ROUTE[0]), "frame": "start"},
        "vehicle": {"auto_start": True, "allow_arm": False},
        "recording": {"enabled": True, "path": str(work / "soak.mcap")},
        "control": {"enabled": True, "socket_path": str(work / "control.sock")},
    })
    if backend:
        raw.setdefault("nmpc", {})["backend"] = backend
    path = work / "mission.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


class Soak:
    def __init__(self, a: argparse.Namespace, work: Path) -> None:
        self.a = a
        self.work = work
        self.rows: list[Row] = []
        self.notes: list[str] = []
        self.disengagements: list[dict[str, Any]] = []

    def ctl(self, *words: str) -> dict[str, Any]:
        from colpred_daemon.runtime.control_socket import request

        return request(self.work / "control.sock", list(words), timeout=5.0)

    def run(self) -> dict[str, Any]:
        from tools.sim.fake_px4 import FakePX4, KinematicVehicle, free_udp_port

        a, work = self.a, self.work
        port = free_udp_port()
        cfg = mission_yaml(work, port, a.model, a.backend)
        if a.rt_priority:
            # The fake PX4 stands for the autopilot, another computer: its telemetry must not
            # starve on this machine's load, so it runs real-time above the daemon. No
            # reset-on-fork here: its thread (started below) must inherit the policy; the
            # busy loop and the daemon get theirs explicitly.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.rt_priority + 1))
        fake = FakePX4(port, model=KinematicVehicle(position=(0.0, 0.0, 1.5), tau=0.3),
                       armed=True, mode="POSCTL").start()
        wd = WatchdogListener(work / "notify.sock")
        env = dict(os.environ, NOTIFY_SOCKET=str(work / "notify.sock"),
                   WATCHDOG_USEC=str(WATCHDOG_USEC), PYTHONPATH=str(ROOT),
                   OMP_NUM_THREADS=a.omp_threads or os.environ.get("OMP_NUM_THREADS", "2"),
                   PYTHONUNBUFFERED="1")
        env.pop("WATCHDOG_PID", None)
        log_path = Path(a.log) if a.log else work / "daemon.log"
        log_f = open(log_path, "w")
        busy = start_busy_loop(a.busy_core) if a.busy_core is not None else None
        rt = a.rt_priority

        def daemon_policy() -> None:  # systemd's CPUSchedulingPolicy=fifo, CPUSchedulingPriority
            if rt:  # children (mavsdk_server) start non-real-time: CPUSchedulingResetOnFork
                os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                                      os.sched_param(rt))

        proc = subprocess.Popen([sys.executable, "-m", "colpred_daemon.cli", "--config", str(cfg)],
                                cwd=ROOT, env=env, stdout=log_f, stderr=subprocess.STDOUT,
                                preexec_fn=daemon_policy)
        result: dict[str, Any] = {"daemon_pid": proc.pid, "log": str(log_path)}
        if busy is not None:
            result["busy_pid"] = busy.pid
        try:
            self._fly(proc, wd, fake, result)
        finally:
            if proc.poll() is None:
                t0 = time.monotonic()
                proc.send_signal(signal.SIGTERM)
                try:
                    result["exit_code"] = proc.wait(timeout=10)
                    result["sigterm_exit_s"] = time.monotonic() - t0
                except subprocess.TimeoutExpired:
                    proc.kill()
                    result["exit_code"] = proc.wait()
                    self.notes.append("daemon did not exit within 10 s of SIGTERM (killed)")
            else:
                result["exit_code"] = proc.returncode
                self.notes.append(f"daemon exited early with code {proc.returncode}")
            stop_busy_loop(busy)
            fake.stop()
            wd.close()
            log_f.close()
        rec = work / "soak.mcap"
        result["recording_mb_final"] = rec.stat().st_size / 1e6 if rec.exists() else None
        return result

    def _wait(self, cond: Any, timeout: float, proc: subprocess.Popen, what: str) -> None:
        t_end = time.monotonic() + timeout
        while not cond():
            if proc.poll() is not None:
                raise RuntimeError(f"daemon exited with code {proc.returncode} while waiting "
                                   f"for {what}")
            if time.monotonic() > t_end:
                raise RuntimeError(f"timed out after {timeout:g} s waiting for {what}")
            time.sleep(0.2)

    def _fly(self, proc: subprocess.Popen, wd: WatchdogListener, fake: Any,
             result: dict[str, Any]) -> None:
        a = self.a
        t_launch = time.monotonic()
        self._wait(lambda: wd.ready_at is not None, a.ready_timeout_s, proc, "READY=1")
        result["ready_s"] = wd.ready_at - t_launch

        def engaged() -> bool:
            try:
                return self.ctl("status").get("state") == "engaged"
            except (OSError, ValueError):
                return False

        self._wait(engaged, 60.0, proc, "engaged")
        t0 = time.monotonic()
        result["engaged_s"] = t0 - t_launch
        total = a.minutes * 60.0
        t_end = t0 + total
        leg, legs, timed_out, reengaged, reengaged_row = 0, 0, 0, 0, 0
        leg_started = t0
        next_window = t0 + STATUS_WINDOW_S
        next_row = t0 + a.period_s
        windows: list[float] = []
        lat_windows: list[float] = []
        failures0 = 0
        cpu0 = proc_sample(proc.pid)["cpu_s"]
        st0 = self.ctl("status")
        ticks0 = int(st0.get("ticks", 0))
        stale0 = _stale(st0)
        period_start = t0
        legs_row = timed_row = 0
        print(f"soak: daemon pid {proc.pid} engaged after {result['engaged_s']:.1f} s "
              f"(READY {result['ready_s']:.1f} s); {a.minutes:g} min, a row every "
              f"{a.period_s:g} s", file=sys.stderr, flush=True)
        while True:
            now = time.monotonic()
            if proc.poll() is not None:
                self.notes.append(f"daemon died at {(now - t0) / 60:.2f} min "
                                  f"(code {proc.returncode})")
                break
            # /proc first: a second later our last `ctl` connection is closed, so its socket
            # is not counted as one of the daemon's fds
            ps = proc_sample(proc.pid) if now >= next_row else None
            try:
                st = self.ctl("status")
            except (OSError, ValueError) as e:
                self.notes.append(f"status failed at {(now - t0) / 60:.2f} min: {e}")
                st = {}
            if st and st.get("state") in ("idle", "disengaged", "failsafe"):
                # The daemon left offboard (e.g. link lost under load): note why, and do what
                # an operator would, `ctl start`, so that the soak keeps flying.
                why = next((e["detail"] for e in reversed(st.get("events", []))
                            if e.get("kind") == "state"), st.get("state"))
                self.disengagements.append({"min": round((now - t0) / 60.0, 2), "why": why})
                reengaged += 1
                self.ctl("start")
            elif st:
                if st.get("goal_reached") or now - leg_started > a.leg_timeout_s:
                    if not st.get("goal_reached"):
                        timed_out += 1
                        self.notes.append(_timeout_note(st, (now - t0) / 60.0, ROUTE[leg],
                                                        a.leg_timeout_s))
                    else:
                        legs += 1
                    leg = (leg + 1) % len(ROUTE)
                    self.ctl("goto", *(f"{v:g}" for v in ROUTE[leg]))
                    leg_started = now
            if now >= next_window and st:
                p99 = (st.get("recent", {}).get("jitter_ms") or {}).get("p99")
                if p99 is not None:
                    windows.append(float(p99))
                lat = (st.get("recent", {}).get("frame_to_setpoint_ms") or {}).get("p99")
                # its window is the last 1000 frames (33 s at 30 fps): count it only once it
                # holds no warm-up frame
                if lat is not None and now - t0 >= a.warmup_s + LATENCY_WINDOW_S:
                    lat_windows.append(float(lat))
                next_window += STATUS_WINDOW_S
            if ps is not None:
                gaps = wd.gaps(period_start, now)
                failures = int(st.get("solver_failures", failures0)) if st else failures0
                rec = self.work / "soak.mcap"
                row = Row(
                    minute=round((now - t0) / 60.0, 3), rss_mb=round(ps["rss_mb"], 2),
                    fds=int(ps["fds"]), threads=int(ps["threads"]),
                    jitter_p99_ms=round(max(windows), 3) if windows else None,
                    pets=len(wd.pets_between(period_start, now)),
                    missed_pets=sum(g > WATCHDOG_USEC / 1e6 for g in gaps),
                    max_pet_gap_s=round(max(gaps), 3), solver_failures=failures - failures0,
                    legs=legs - legs_row, legs_timed_out=timed_out - timed_row,
                    restarts=reengaged - reengaged_row,
                    engaged=st.get("state") == "engaged" if st else False,
                    recording_mb=round(rec.stat().st_size / 1e6, 2) if rec.exists() else 0.0,
                    cpu_pct=round(100.0 * (ps["cpu_s"] - cpu0) / max(1e-6, now - period_start),
                                  1),
                    ticks=int(st.get("ticks", ticks0)) - ticks0 if st else 0,
                    stale_ticks=_stale(st) - stale0 if st else 0,
                    depth_to_setpoint_p99_ms=round(max(lat_windows), 2) if lat_windows else None,
                    zero_reasons=dict(st.get("zero_setpoint_reasons", {})) if st else {},
                    load1=round(os.getloadavg()[0], 2))
                self.rows.append(row)
                failures0, legs_row, timed_row, cpu0 = failures, legs, timed_out, ps["cpu_s"]
                reengaged_row = reengaged
                if st:
                    ticks0, stale0 = int(st.get("ticks", ticks0)), _stale(st)
                windows, lat_windows = [], []
                period_start = now
                next_row += a.period_s
                done = now - t0
                eta = max(0.0, total - done)
                print(f"soak: {row.minute:6.2f}/{a.minutes:g} min  RSS {row.rss_mb:7.1f} MB  "
                      f"fds {row.fds}  threads {row.threads}  jitter p99 "
                      f"{row.jitter_p99_ms if row.jitter_p99_ms is not None else float('nan'):.2f}"
                      f" ms  pets {row.pets} (missed {row.missed_pets})  solver failures "
                      f"{row.solver_failures}  legs {row.legs}  restarts {row.restarts}  stale {row.stale_pct:.1f} %  "
                      f"depth->setpoint p99 {row.depth_to_setpoint_p99_ms}  rec "
                      f"{row.recording_mb:.1f} MB  CPU {row.cpu_pct:.0f} %  "
                      f"load {row.load1:.1f}  ETA {eta / 60:.1f} min", file=sys.stderr,
                      flush=True)
            if now >= t_end:
                break
            time.sleep(max(0.0, min(1.0, t_end - time.monotonic())))
        result["duration_min"] = round((time.monotonic() - t0) / 60.0, 3)
        try:
            result["final_status"] = self.ctl("status")
        except (OSError, ValueError) as e:
            result["final_status"] = {"error": str(e)}
        result["fake_px4_mode"] = fake.mode
        result["t_engaged_monotonic"] = t0  # = the daemon's clock (both time.monotonic)
        result["watchdog_gap_max_s"] = round(max(wd.gaps(t0, time.monotonic())), 3)


def _stale(st: dict[str, Any]) -> int:
    z = st.get("zero_setpoint_reasons", {}) or {}
    return sum(int(z.get(k, 0)) for k in STALE_REASONS)


def recorded_latency(recording: Path, t_from: float) -> dict[str, Any]:
    """depth -> setpoint latency of every frame after ``t_from`` (daemon clock), read back from
    the recording's /control/status: the whole run's p50/p99, not `ctl status` windows."""
    from colpred_daemon.recording import RecordingReader
    from colpred_daemon.recording import schemas as S
    from colpred_daemon.runtime.stats import pct

    with RecordingReader(recording) as rec:
        lat = [m.data["frame_latency_ms"] for m in rec.messages([S.TOPIC_STATUS])
               if m.stamp >= t_from and m.data.get("frame_latency_ms") is not None]
    return pct(lat)


def staleness(rows: list[Row], warmup_min: float) -> dict[str, Any]:
    after = [r for r in rows if r.minute > warmup_min + 1e-6]
    ticks = sum(r.ticks for r in after)
    stale = sum(r.stale_ticks for r in after)
    lat = [r.depth_to_setpoint_p99_ms for r in after if r.depth_to_setpoint_p99_ms is not None]
    return {"ticks": ticks, "stale_ticks": stale,
            "stale_pct": round(100.0 * stale / ticks, 3) if ticks else None,
            "depth_to_setpoint_p99_ms_worst_window": max(lat) if lat else None}


def checks(rows: list[Row], warmup_min: float, result: dict[str, Any],
           minutes: float, freshness: bool = False) -> dict[str, dict[str, Any]]:
    after = [r for r in rows if r.minute > warmup_min - 1e-6]
    base = next((r for r in rows if r.minute >= warmup_min - 1e-6), None)
    out: dict[str, dict[str, Any]] = {}
    if base is None or not after:
        out["enough samples"] = {"ok": False, "value": len(rows)}
        return out
    # The floor (min over FLOOR_ROWS rows) at the start and at the end: a leak raises the
    # floor; a transient allocation (a glibc arena grown and given back) does not.
    first, last = after[:FLOOR_ROWS], after[-FLOOR_ROWS:]
    growth = min(r.rss_mb for r in last) - min(r.rss_mb for r in first)
    out["RSS growth after warm-up <= 10 MB"] = {
        "ok": growth <= RSS_GROWTH_MAX_MB, "value": round(growth, 2),
        "floor_from": min(r.rss_mb for r in first), "floor_to": min(r.rss_mb for r in last),
        "last_minus_first": round(after[-1].rss_mb - base.rss_mb, 2),
        "max": max(r.rss_mb for r in after)}
    fd_growth = max(r.fds for r in after) - base.fds
    out["no fd growth after warm-up"] = {"ok": fd_growth <= 0, "value": fd_growth}
    missed = sum(r.missed_pets for r in rows)
    out["no missed watchdog"] = {"ok": missed == 0, "value": missed,
                                 "max_gap_s": result.get("watchdog_gap_max_s")}
    # Informational (never fails the soak): leaving offboard is a safety reaction, e.g. to a
    # telemetry gap on a loaded machine; the soak restarts and reports each one.
    out["left offboard (restarted by the soak)"] = {
        "ok": True, "value": sum(r.restarts for r in rows),
        "engaged_samples": f"{sum(r.engaged for r in rows)}/{len(rows)}"}
    if freshness:
        fr = staleness(rows, warmup_min)
        out["engaged ticks zeroed for staleness <= 2 %"] = {
            "ok": fr["stale_pct"] is not None and fr["stale_pct"] <= STALE_MAX_PCT,
            "value": fr["stale_pct"], "ticks": fr["ticks"]}
        lat = (result.get("depth_to_setpoint_ms") or {}).get("p99")
        out["depth -> setpoint p99 <= 30 ms"] = {
            "ok": lat is not None and lat <= DEPTH_TO_SETPOINT_P99_MAX_MS,
            "value": None if lat is None else round(lat, 2),
            "n": (result.get("depth_to_setpoint_ms") or {}).get("n"),
            "worst_window_p99": fr["depth_to_setpoint_p99_ms_worst_window"]}
    ran = result.get("duration_min", 0.0)
    out["ran the whole time, exit 0 on SIGTERM"] = {
        "ok": ran >= minutes - 0.05 and result.get("exit_code") == 0,
        "value": {"minutes": ran, "exit_code": result.get("exit_code")}}
    return out


def print_table(rows: list[Row]) -> None:
    print("| min | RSS MB | fds | threads | jitter p99 ms | pets (missed) | max pet gap s | "
          "solver failures | legs (timed out) | restarts | engaged | stale % | depth->setpoint p99 ms | "
          "recording MB | daemon CPU % | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        jit = f"{r.jitter_p99_ms:.2f}" if r.jitter_p99_ms is not None else "-"
        print(f"| {r.minute:.1f} | {r.rss_mb:.1f} | {r.fds} | {r.threads} | {jit} | {r.pets} "
              f"({r.missed_pets}) | {r.max_pet_gap_s:.2f} | {r.solver_failures} | {r.legs} "
              f"({r.legs_timed_out}) | {r.restarts} | {'yes' if r.engaged else 'NO'} | {r.stale_pct:.1f} | "
              f"{r.depth_to_setpoint_p99_ms if r.depth_to_setpoint_p99_ms is not None else '-'} | "
              f"{r.recording_mb:.1f} | {r.cpu_pct:.0f} | {r.load1:.1f} |")


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, text=True,
                              capture_output=True, timeout=5).stdout.strip()
    except OSError:
        return ""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench soak",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--period-s", type=float, default=60.0, help="seconds per row")
    ap.add_argument("--warmup-s", type=float, default=60.0,
                    help="RSS/fd growth is measured from the first row at or after this")
    ap.add_argument("--model", default=str(ROOT / "models" / "default"))
    ap.add_argument("--backend", choices=("acados", "casadi"), help="override nmpc.backend")
    ap.add_argument("--leg-timeout-s", type=float, default=30.0)
    ap.add_argument("--ready-timeout-s", type=float, default=400.0,
                    help="a cold acados build takes minutes")
    ap.add_argument("--busy-core", type=int, metavar="CPU",
                    help="run a busy loop pinned to this CPU for the whole soak, and check depth "
                    "freshness: engaged ticks zeroed for staleness <= 2 %%, depth -> setpoint "
                    "p99 <= 30 ms")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run the daemon SCHED_FIFO N like the systemd unit (needs privileges); "
                    "0 (default): SCHED_OTHER")
    ap.add_argument("--omp-threads", default=None,
                    help="OMP_NUM_THREADS for the daemon (default: inherited, else 2 as in the "
                    "systemd unit)")
    ap.add_argument("--workdir", type=Path, help="keep the mission, recording and log here")
    ap.add_argument("--log", help="daemon log path (default: WORKDIR/daemon.log)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.minutes <= 0 or a.period_s <= 0 or a.warmup_s < 0:
        print("error: --minutes and --period-s must be > 0, --warmup-s >= 0", file=sys.stderr)
        return 2
    if a.warmup_s >= a.minutes * 60.0:
        print("error: --warmup-s must be shorter than the run", file=sys.stderr)
        return 2
    if not (Path(a.model) / "model.json").is_file():
        print(f"error: {a.model}: not a model directory (no model.json)", file=sys.stderr)
        return 2
    if a.json is not None:
        try:
            a.json.parent.mkdir(parents=True, exist_ok=True)
            a.json.touch()
        except OSError as e:
            print(f"error: {a.json}: cannot write ({e.strerror or e})", file=sys.stderr)
            return 2
    tmp = None
    if a.workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="soak-")
        work = Path(tmp.name)
    else:
        work = a.workdir
        work.mkdir(parents=True, exist_ok=True)
    # SIGTERM (timeout, kill) unwinds like Ctrl-C: the daemon and the busy loop are stopped
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    load0 = os.getloadavg()
    soak = Soak(a, work)
    t_wall = time.time()
    try:
        result = soak.run()
    except RuntimeError as e:
        result = {"error": str(e)}
        soak.notes.append(str(e))
    except subprocess.SubprocessError as e:  # preexec: SCHED_FIFO refused (no privilege)
        print(f"error: cannot start the daemon or the busy loop ({e}); --rt-priority needs "
              "CAP_SYS_NICE or RLIMIT_RTPRIO", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, SystemExit):  # stopped early: still report the rows so far
        result = {"error": "interrupted"}
        soak.notes.append(f"interrupted after {len(soak.rows)} rows")
    load1 = os.getloadavg()
    rec = work / "soak.mcap"
    if a.busy_core is not None and rec.exists() and "t_engaged_monotonic" in result:
        try:
            result["depth_to_setpoint_ms"] = recorded_latency(
                rec, result["t_engaged_monotonic"] + a.warmup_s)
        except ValueError as e:  # RecordingError
            soak.notes.append(f"cannot read the recording back: {e}")
    chk = checks(soak.rows, a.warmup_s / 60.0, result, a.minutes,
                 freshness=a.busy_core is not None)
    ok = bool(chk) and all(c["ok"] for c in chk.values()) and "error" not in result
    print(f"soak: {a.minutes:g} min, commit {_git_commit()}, {os.cpu_count()} CPUs, load "
          f"{load0[0]:.1f} -> {load1[0]:.1f}, busy core "
          f"{a.busy_core if a.busy_core is not None else 'none'}, daemon "
          f"{'SCHED_FIFO ' + str(a.rt_priority) if a.rt_priority else 'SCHED_OTHER'}")
    print_table(soak.rows)
    for name, c in chk.items():
        print(f"{'PASS' if c['ok'] else 'FAIL'}  {name}: {c['value']}")
    for d in soak.disengagements:
        print(f"left offboard at {d['min']:.2f} min: {d['why']}")
    for n in soak.notes:
        print(f"note: {n}")
    res = {"benchmark": "soak", "date": time.strftime("%Y-%m-%d %H:%M:%S %Z", time.gmtime(t_wall)),
           "commit": _git_commit(), "minutes": a.minutes, "period_s": a.period_s,
           "warmup_s": a.warmup_s, "model": a.model, "backend": a.backend,
           "machine": {"cpus": os.cpu_count(), "loadavg_before": load0, "loadavg_after": load1},
           "busy_core": a.busy_core, "rt_priority": a.rt_priority,
           "rows": [asdict(r) | {"stale_pct": round(r.stale_pct, 3)} for r in soak.rows],
           "staleness": staleness(soak.rows, a.warmup_s / 60.0), "checks": chk, "passed": ok,
           "disengagements": soak.disengagements, "notes": soak.notes, **{k: v for k, v in result.items() if k != "final_status"},
           "final_status": result.get("final_status")}
    if a.json is not None:
        a.json.write_text(json.dumps(res, indent=1, default=str))
    if tmp is not None:
        tmp.cleanup()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
