"""The flight recorder with its writing in a child process: nothing of it holds this process's GIL.

Measured on the 2-core machine (docs/benchmarks.md, "the recorder"): in a thread, the recorder's
encoding and the MCAP library's chunk handling (Python code and large copies, GIL held) took
1.3 s CPU per 10 s flown, in bursts that the control loop and the hole filling waited behind;
the hole filling's p99 in the pipeline went from 3 to 6-7 ms with the recorder on. Here the
daemon's side only queues values (as :class:`~colpred_daemon.recording.writer.Recorder` does)
and a sender thread hands them on every 20 ms, as one batch: small messages pickled over a
socket pair, depth frames
copied into a ring of shared-memory slots (a ``memfd``; one 0.5 MB copy, the GIL released) whose
number goes over the socket; the child hands each slot back once it has converted the frame.
(Sending the frames' bytes through the socket instead cost the sender thread 0.58 s CPU per
10 s: kernel copies and wake-ups through a 200 kB socket buffer.) The child converts, encodes,
compresses and writes through the same :class:`~colpred_daemon.recording.writer.McapSink`, as an
ordinary process (``SCHED_OTHER``, niced) whatever the daemon's real-time class: it never takes a
core from the loop.

Crash safety is the thread recorder's and more: the child closes and ``fsync``s a chunk every
``flush_interval_s``, so a power cut, or ``kill -9`` of both processes, loses at most about a
second; if only the daemon dies (``kill -9``, a crash) the child reads the end of its pipe and
finishes the file with its summary. The child ignores SIGINT and SIGTERM (a terminal's Ctrl-C
and systemd's stop reach the whole process group): the daemon closes the recording itself, after
its last messages.

Backpressure as in the thread recorder: the queue is bounded; when the child or the disk falls
behind, the sender blocks in the pipe (GIL released), the queue fills and messages are dropped
and counted, never the loop delayed. A child that died (disk full, killed) is reported once by
``error`` and everything after it counts as dropped.
"""
from __future__ import annotations

import atexit
import mmap
import os
import pickle
import queue
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from . import schemas as S
from .writer import DEPTH_FORMATS, McapSink, RecorderTopics, default_epoch_offset_ns

_PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the directory holding colpred_daemon/
CHILD_NICE = 5  # below ordinary processes' default: a recorder may lag, the flight may not
_START_TIMEOUT_S = 60.0  # a cold interpreter importing numpy and mcap on a loaded machine
_CLOSE_TIMEOUT_S = 30.0
BATCH_S = 0.02  # how often the sender hands what was queued to the child
RING_SLOTS = 8  # frames in flight to the child: 0.27 s at 30 fps, 4 MB at 480x270 float32


class _Ring:
    """Frame slots in a memfd both processes map; the parent decides which are free."""

    def __init__(self, fd: int, slot_bytes: int, slots: int, create: bool) -> None:
        self.slot_bytes, self.slots = slot_bytes, slots
        if create:
            os.ftruncate(fd, slot_bytes * slots)
        self._mm = mmap.mmap(fd, slot_bytes * slots)
        self.free = list(range(slots)) if create else []

    def view(self, k: int, shape: tuple[int, ...]) -> np.ndarray:
        n = int(np.prod(shape))
        return np.frombuffer(self._mm, np.float32, n, k * self.slot_bytes).reshape(shape)


class RecorderProcess(RecorderTopics):
    """The :class:`~colpred_daemon.recording.writer.Recorder` interface, written by a child
    process (see the module docstring). ``written`` counts the messages handed to the child
    while it runs, the child's own count (camera infos included) after ``close``."""

    def __init__(self, path: str | Path, metadata: dict[str, dict[str, Any]] | None = None,
                 max_queue: int = 512, flush_interval_s: float = 1.0,
                 epoch_offset_ns: int | None = None, stamp_clock: str = "monotonic",
                 depth_format: str = "cdr") -> None:
        """Starts the child and waits until it has opened the file and put the header on
        disk: an unwritable path raises OSError here, as the thread recorder's open does."""
        if depth_format not in DEPTH_FORMATS:
            raise ValueError(f"depth_format must be 'cdr' or 'json', got {depth_format!r}")
        self.path = Path(path)
        self.depth_format = depth_format
        self.flush_interval_s = flush_interval_s
        self.epoch_offset_ns = (default_epoch_offset_ns() if epoch_offset_ns is None
                                else int(epoch_offset_ns))
        self.lossless = False
        self.dropped = 0
        self.written = 0
        self.data_written = 0
        self.removed = False
        self.error: str | None = None  # why the child stopped writing, if it did
        # A fresh interpreter (not fork: this process has threads, onnxruntime's and MAVSDK's;
        # not multiprocessing's spawn either: it re-imports the caller's __main__ in the child)
        # on one end of a socket pair; the mission and paths travel over it.
        ours, theirs = socket.socketpair()
        self._memfd = os.memfd_create("colpred-recorder", os.MFD_CLOEXEC)
        self._ring: _Ring | None = None
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(_PACKAGE_ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                                    if p]))
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "colpred_daemon.recording.process", str(theirs.fileno()),
                 str(self._memfd)],
                pass_fds=(theirs.fileno(), self._memfd), env=env, stdin=subprocess.DEVNULL)
        except BaseException:
            os.close(self._memfd)
            raise
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        try:
            self._conn.send((str(self.path), metadata, self.epoch_offset_ns, stamp_clock,
                             depth_format, flush_interval_s))
            if not self._conn.poll(_START_TIMEOUT_S):
                raise OSError(f"recorder process did not start within {_START_TIMEOUT_S:g} s")
            reply = self._conn.recv()
        except (EOFError, OSError) as e:
            self._stop_child()
            raise OSError(str(e) if str(e) else "recorder process ended at start") from None
        if reply[0] != "ready":
            self._stop_child()
            raise OSError(reply[1])
        # At interpreter exit without close(): end the pipe so that the child finishes the
        # file (multiprocessing then joins it); runs before multiprocessing's own exit hook.
        atexit.register(self._end_pipe)
        self._q: queue.Queue[tuple[str, float, Any] | None] = queue.Queue(maxsize=max_queue)
        self._thread = threading.Thread(target=self._send_loop, name="colpred-recorder",
                                        daemon=True)
        self._thread.start()
        self._closed = False

    def epoch_ns(self, stamp: float) -> int:
        """A stamp on the daemon's clock (s) -> Unix epoch nanoseconds."""
        return max(0, int(round(stamp * 1e9)) + self.epoch_offset_ns)

    def _time_msg(self, stamp: float) -> dict[str, int]:
        ns = self.epoch_ns(stamp)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    # -- producer side (event loop); all non-blocking ----------------------------------------
    def _put(self, topic: str, stamp: float, payload: Any) -> None:
        if self._closed:
            return
        try:
            self._q.put_nowait((topic, stamp, payload))
        except queue.Full:
            self.dropped += 1

    # -- sender thread ---------------------------------------------------------------------------
    def _send_loop(self) -> None:
        """Every ``BATCH_S``, what was queued goes to the child as one message: one pickle, one
        write and one wake-up of the child per batch. Sent one by one (3500 messages per 10 s
        flown) the sends and wake-ups cost this thread 0.6 s CPU per 10 s on the 2-core VM;
        and a sleeping sender, unlike one waiting on the queue, costs the producer (the loop)
        no wake-up per message."""
        from ..runtime.clock import lower_thread_priority

        lower_thread_priority(10)  # as the thread recorder: below the loop and perception
        done = False
        while not done:
            time.sleep(BATCH_S)
            items = []
            while True:
                try:
                    item = self._q.get_nowait()
                except queue.Empty:
                    break
                if item is None:
                    done = True
                    break
                items.append(item)
            if items:
                self._send_batch(items)

    def _send_batch(self, items: list[tuple[str, float, Any]]) -> None:
        batch: list[tuple] = []
        for n, (topic, stamp, payload) in enumerate(items):
            if self.error is not None:
                self.dropped += len(items) - n
                return
            try:
                if topic == S.TOPIC_DEPTH:
                    batch.append(self._depth_item(stamp, payload, batch))
                else:
                    batch.append(("msg", topic, stamp, payload))
            except (OSError, EOFError) as e:  # the child is gone: what it synced stays
                self._died(e)
                self.dropped += len(items) - n
                return
            self.written += 1
            if topic != S.TOPIC_EVENT:
                self.data_written += 1
        try:
            self._conn.send_bytes(pickle.dumps(("batch", batch), pickle.HIGHEST_PROTOCOL))
        except (OSError, EOFError) as e:
            self._died(e)

    def _died(self, e: BaseException) -> None:
        self.error = self.error or f"recorder process ended ({e.__class__.__name__}: {e})"

    def _depth_item(self, stamp: float, payload: tuple, batch: list[tuple]) -> tuple:
        """The frame into a free slot (waiting for one if the child is behind: what is batched
        so far is sent first, so that the child can free slots)."""
        _, depth_m, seq, intr = payload
        a = np.asarray(depth_m, np.float32)
        head = (stamp, int(seq), intr.to_dict(), a.shape)
        ring = self._ring
        if ring is None:  # the first frame sizes the slots
            ring = self._ring = _Ring(self._memfd, a.nbytes, RING_SLOTS, create=True)
            batch.append(("ring", a.nbytes, RING_SLOTS))
        if a.nbytes > ring.slot_bytes:  # a larger frame than the first: in the batch itself
            return ("depth_bytes", *head, np.ascontiguousarray(a).tobytes())
        self._collect_free(block=False)
        if not ring.free:
            self._conn.send_bytes(pickle.dumps(("batch", list(batch)), pickle.HIGHEST_PROTOCOL))
            batch.clear()
            while not ring.free:
                self._collect_free(block=True)
        k = ring.free.pop()
        np.copyto(ring.view(k, a.shape), a)
        return ("depth", *head, k)

    def _collect_free(self, block: bool) -> None:
        """Slots the child has handed back ("free", k)."""
        assert self._ring is not None
        while self._conn.poll(_CLOSE_TIMEOUT_S if block else 0):
            msg = self._conn.recv()
            if msg[0] == "free":
                self._ring.free.extend(msg[1])
            else:  # the child stopped: ("error", why)
                raise OSError(msg[1])
            block = False
        if block and not self._ring.free:
            raise OSError(f"recorder process freed no frame slot within {_CLOSE_TIMEOUT_S:g} s")

    def close(self) -> None:
        """Send what is queued, let the child write the summary (or delete a recording with no
        data) and wait for it; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._thread.join()
        atexit.unregister(self._end_pipe)
        if self.error is None:
            try:
                self._conn.send_bytes(pickle.dumps(None))
                while True:
                    if not self._conn.poll(_CLOSE_TIMEOUT_S):
                        self.error = (f"recorder process did not finish within "
                                      f"{_CLOSE_TIMEOUT_S:g} s")
                        break
                    reply = self._conn.recv()
                    if reply[0] == "free":
                        continue
                    if reply[0] == "closed":
                        self.written, self.data_written, self.removed = reply[1:4]
                    else:
                        self.error = reply[1]
                    break
            except (OSError, EOFError) as e:
                self.error = f"recorder process ended ({e.__class__.__name__}: {e})"
        self._stop_child()

    def _end_pipe(self) -> None:
        try:
            self._conn.close()
        except OSError:
            pass

    def _stop_child(self) -> None:
        self._end_pipe()
        if self._memfd >= 0:
            os.close(self._memfd)  # the memory goes when the child has closed it too
            self._memfd = -1
        try:
            self._proc.wait(timeout=_CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()


# -- the child ---------------------------------------------------------------------------------
def _demote() -> None:
    """An ordinary, niced process whatever the parent's class (spawned children inherit
    SCHED_FIFO from a daemon started with chrt; under systemd reset-on-fork does this)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        if os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.nice(CHILD_NICE)
    except (AttributeError, OSError):
        pass


def child_main(conn: Connection, memfd: int) -> None:
    """Open the file, say ready, write what comes until None (close) or the end of the pipe
    (the daemon died: finish the file all the same), fsync every ``flush_interval_s``."""
    from ..sources.base import Intrinsics

    _demote()
    try:
        path, metadata, epoch_offset_ns, stamp_clock, depth_format, flush_interval_s = conn.recv()
    except (EOFError, OSError):
        return
    try:
        sink = McapSink(path, metadata, epoch_offset_ns, stamp_clock, depth_format)
    except OSError as e:
        conn.send(("error", f"{path}: {e.strerror or e}"))
        return
    conn.send(("ready",))
    ring: _Ring | None = None
    intr_cache: dict[tuple, Intrinsics] = {}

    def intrinsics(d: dict) -> Intrinsics:
        key = tuple(sorted(d.items()))
        return intr_cache.get(key) or intr_cache.setdefault(key, Intrinsics.from_dict(d))

    next_sync = time.monotonic() + flush_interval_s
    daemon_gone = False
    try:
        while True:
            msg: Any = ()
            try:
                if conn.poll(max(0.0, next_sync - time.monotonic())):
                    msg = pickle.loads(conn.recv_bytes())
            except (EOFError, OSError):
                # The daemon is gone (EOF; or ECONNRESET: it died with our "free" replies
                # unread): finish what we have.
                msg = None
            if msg is None:
                removed = sink.finish()
                try:
                    conn.send(("closed", sink.written, sink.data_written, removed))
                except OSError:  # nobody is listening any more: the file is finished all the same
                    pass
                return
            freed = []
            for item in msg[1] if msg else ():
                kind = item[0]
                if kind == "ring":
                    ring = _Ring(memfd, item[1], item[2], create=False)
                    continue
                if kind == "msg":
                    out = sink.encode(*item[1:])
                else:  # "depth" (in slot item[5]) or "depth_bytes" (item[5] the pixels)
                    _, stamp, seq, intr_d, shape, where = item
                    if kind == "depth":
                        assert ring is not None
                        depth = ring.view(where, shape)
                    else:
                        depth = np.frombuffer(where, np.float32).reshape(shape)
                    out = sink.encode(S.TOPIC_DEPTH, stamp,
                                      ("depth", depth, seq, intrinsics(intr_d)))
                    if kind == "depth":
                        freed.append(where)  # converted (copied) by encode: the slot is free
                for topic, stamp, data, seq in out:
                    sink.write(topic, stamp, data, seq)
            if freed and not daemon_gone:
                try:
                    conn.send(("free", freed))
                except OSError:  # the daemon died after sending: its pipe ends next, finish then
                    daemon_gone = True
            if time.monotonic() >= next_sync:
                sink.sync()
                next_sync = time.monotonic() + flush_interval_s
    except (OSError, EOFError) as e:
        sink.abandon()  # what was synced stays readable
        try:
            conn.send(("error", f"{path}: recorder stopped ({e.__class__.__name__}: {e})"))
        except (OSError, EOFError):
            pass


if __name__ == "__main__":
    child_main(Connection(int(sys.argv[1])), int(sys.argv[2]))
