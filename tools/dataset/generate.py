"""Dataset generation: image i is a pure function of (seed, i), so it shards and resumes.

Bytes are reproducible for a given seed and device type (the CPU and CUDA builds of the kernel
may round differently); ``--device cpu`` is the reference.

Workers render images by index and send uint16 arrays back; the main process is the only writer.
It writes images in index order (holding back those that arrive early) and commits every
``COMMIT_EVERY`` images: flush, set ``done[i]``, flush. So an interrupted (even killed) run leaves a
file that ``info`` reads and a rerun completes, and a complete file has the same bytes whatever the
number of workers (HDF5's layout depends on the order of writes and on where flushes fall). With ``cluster`` (a Ray address, :mod:`tools.cluster`)
the same tasks of ``TASK_SIZE`` indices go to one actor per cluster worker instead; the file is
written here, so its contents are the same.
"""
from __future__ import annotations

import contextlib
import fcntl
import functools
import json
import multiprocessing as mp
import os
import signal
import subprocess
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

import colpred_daemon
from colpred_daemon.config import to_plain
from colpred_daemon.geometry import CameraModel

from tools.cluster.cli import checked_address
from tools.worlds.generators import DATASET_GENERATORS

from . import h5io
from .config import REPO_ROOT, DatasetConfig

# Images per commit, in index order (a fixed cadence, not a timer: the file's bytes depend on it);
# about 3 s of rendering at the default camera's ~10 pairs/s on a core.
COMMIT_EVERY = 32
TASK_SIZE = 4  # images per worker task


def code_version() -> str:
    try:
        rev = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{colpred_daemon.__version__}+g{rev}" if rev else colpred_daemon.__version__


def build_meta(cfg: DatasetConfig, camera: CameraModel, seed: int, n_images: int) -> dict[str, Any]:
    return {
        "format": h5io.FORMAT,
        "camera": camera.to_dict(),
        "drone_radius": cfg.drone_radius,
        "safe_radius": cfg.safe_radius,
        "generator": {"name": cfg.generator, "params": to_plain(cfg.generator_params())},
        "seed": int(seed),
        "n_images": int(n_images),
        "code_version": code_version(),
        "depth_scale": h5io.DEPTH_SCALE,
        "pose": "W_T_C [px, py, pz, qw, qx, qy, qz], camera optical frame (x right, y down, z forward)",
    }


@dataclass(frozen=True)
class PairSpec:
    """Everything a worker needs to render image i (picklable)."""

    camera: CameraModel
    cfg: DatasetConfig
    seed: int
    device: str | None = None  # warp device; None = CUDA if present, else CPU


class PairMaker:
    def __init__(self, spec: PairSpec) -> None:
        from tools.worlds.render import DepthRenderer

        self.spec = spec
        self.renderer = DepthRenderer(spec.camera, device=spec.device)
        self.sample = DATASET_GENERATORS[spec.cfg.generator][1]

    def make(self, i: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(np.random.SeedSequence([self.spec.seed, int(i)]))
        scene, pose = self.sample(rng, self.spec.cfg.generator_params(), self.spec.cfg.drone_radius)
        depth, coll = self.renderer.render_pair(scene, pose, self.spec.cfg.drone_radius)
        return int(i), h5io.to_uint16(depth), h5io.to_uint16(coll), pose.as_array()


# Worker-process state: one PairMaker per process (created by the pool initializer).
_WORKER: list[PairMaker] = []


def _init_worker(spec: PairSpec) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and shuts us down
    _WORKER.append(PairMaker(spec))


def _work(indices: list[int]) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    return [_WORKER[0].make(i) for i in indices]


class _PairTask:
    """A cluster worker's callable: one PairMaker (warm renderer), a task of indices per call."""

    def __init__(self, spec: PairSpec) -> None:
        self.maker = PairMaker(spec)

    def __call__(self, indices: list[int]) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        return [self.maker.make(i) for i in indices]


def _pairs(spec: PairSpec, todo: list[int], workers: int | None,
           cluster: str | None = None) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    tasks = [todo[k:k + TASK_SIZE] for k in range(0, len(todo), TASK_SIZE)]
    if cluster is not None:
        from tools.cluster.connect import cluster_cpus, connect
        from tools.cluster.dispatch import run_items

        with connect(cluster, num_cpus=workers) as ray:
            for _, pairs in run_items(ray, functools.partial(_PairTask, spec), tasks,
                                      workers or cluster_cpus(ray)):
                yield from pairs
        return
    if (workers or 1) <= 1:
        maker = PairMaker(spec)
        for i in todo:
            yield maker.make(i)
        return
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                             initializer=_init_worker, initargs=(spec,)) as pool:
        pending: set = set()
        it = iter(tasks)
        try:
            while True:
                while len(pending) < 2 * workers:
                    try:
                        pending.add(pool.submit(_work, next(it)))
                    except StopIteration:
                        break
                if not pending:
                    return
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    yield from fut.result()
        finally:
            for fut in pending:
                fut.cancel()


def _commit(f: Any, done: np.ndarray, pending: list[int]) -> None:
    """Flush the images first, then mark them done and flush again: a done flag on disk always
    means the image is on disk too (even if the process is killed right after)."""
    if not pending:
        return
    f.flush()
    done[pending] = True
    f["done"][:] = done
    f.flush()
    pending.clear()


class _Terminated(Exception):
    pass


def generate(
    out: Path,
    n_images: int,
    seed: int,
    cfg: DatasetConfig,
    camera: CameraModel,
    workers: int | None = 1,
    force: bool = False,
    progress: bool = True,
    device: str | None = None,
    shard: tuple[int, int] = (0, 1),
    cluster: str | None = None,
) -> dict[str, Any]:
    """Create or resume ``out``; returns figures for the CLI (``interrupted`` True if stopped).

    ``cluster``: render on Ray (``local``, ``auto``, ``ray://HOST:PORT``) with ``workers`` actors
    (None: one per cluster CPU); ``device`` None then means CPU on every node, the reference bytes.
    """
    if n_images < 0:
        raise ValueError(f"--images must be >= 0, got {n_images}")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if checked_address(cluster) is not None:
        device = device or "cpu"  # "auto" could mean CUDA on some nodes and CPU on others
    elif workers is None:
        workers = 1
    if seed < 0:
        raise ValueError(f"--seed must be >= 0, got {seed}")
    k, n_shards = shard
    if not (n_shards >= 1 and 0 <= k < n_shards):
        raise ValueError(f"--shard must be K/N with 0 <= K < N, got {k}/{n_shards}")
    if device is not None and device.startswith("cuda"):
        import warp as wp

        wp.config.log_level = wp.LOG_WARNING
        wp.init()
        if not wp.is_cuda_available():
            raise ValueError("--device cuda: warp finds no CUDA driver/GPU")
    meta = build_meta(cfg, camera, seed, n_images)
    out = Path(out)
    if out.exists() and out.is_dir():
        raise ValueError(f"{out}: is a directory")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{out}: cannot create file ({e.strerror or e})") from None
    with _writer_lock(out):
        if out.exists() and not force:
            f = h5io.open_resume(out, meta)
            resumed = True
        else:
            try:
                if out.exists():
                    out.unlink()
                f = h5io.create(out, meta)
            except OSError as e:
                raise ValueError(f"{out}: cannot create file ({e.strerror or e})") from None
            resumed = False
        return _fill(f, out, n_images, seed, cfg, camera, workers, progress, device, resumed, shard, cluster)


@contextlib.contextmanager
def _writer_lock(out: Path) -> Iterator[None]:
    """Exclusive advisory lock on a sidecar file for the whole run: one writer per dataset file.

    (HDF5 drops its own file lock once SWMR writing starts, so it cannot tell a live writer from a
    killed one; this lock can, which makes clearing a killed writer's flags safe.)
    """
    lock_path = out.with_name(f".{out.name}.lock")
    try:
        fd = os.open(lock_path, os.O_CREAT | os.O_RDWR, 0o644)
    except OSError as e:
        raise ValueError(f"{out}: cannot create file ({e.strerror or e})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(f"{out}: another generate is writing this file") from None
        yield
    finally:
        os.close(fd)  # releases the lock; the empty sidecar stays (removing it would race)


def _fill(f: Any, out: Path, n_images: int, seed: int, cfg: DatasetConfig, camera: CameraModel,
          workers: int | None, progress: bool, device: str | None, resumed: bool,
          shard: tuple[int, int], cluster: str | None) -> dict[str, Any]:
    from tqdm import tqdm

    # SIGTERM only sets a flag checked between images: an exception raised from the handler can
    # land inside a weakref/__del__ callback, where Python swallows it and the run would go on.
    terminated: list[int] = []
    old_term = signal.signal(signal.SIGTERM, lambda signum, frame: terminated.append(signum))
    t0 = time.perf_counter()
    made = 0
    interrupted = False
    try:
        done = np.asarray(f["done"][:], dtype=bool)
        # This shard's indices (i = K mod N); the file keeps the full layout so shards merge.
        mine = np.arange(n_images) % shard[1] == shard[0]
        todo = [int(i) for i in np.nonzero(~done & mine)[0]]
        spec = PairSpec(camera, cfg, seed, device)
        bar = tqdm(total=int(mine.sum()), initial=int(mine.sum()) - len(todo), unit="img", desc=out.name,
                   disable=not progress, mininterval=2.0, smoothing=0.05)
        pending: list[int] = []
        early: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # arrived before their turn
        order = iter(todo)
        turn = next(order, None)

        def write(i: int, depth: np.ndarray, coll: np.ndarray, pose: np.ndarray) -> None:
            nonlocal made
            f["depth"][i] = depth
            f["collision"][i] = coll
            f["pose"][i] = pose
            pending.append(i)
            made += 1

        try:
            for i, depth, coll, pose in _pairs(spec, todo, workers, cluster):
                early[i] = (depth, coll, pose)
                bar.update(1)
                while turn in early:
                    write(turn, *early.pop(turn))
                    if len(pending) >= COMMIT_EVERY:
                        _commit(f, done, pending)
                    turn = next(order, None)
                if terminated:
                    raise _Terminated()
        except (KeyboardInterrupt, _Terminated):
            interrupted = True
        finally:
            bar.close()
            for i in sorted(early):  # finished images of an interrupted run are kept
                write(i, *early[i])
            _commit(f, done, pending)
        all_done = np.asarray(f["done"][:], dtype=bool)
        n_done = int(all_done.sum())
        shard_done = bool(all_done[mine].all())
    finally:
        f.close()
        signal.signal(signal.SIGTERM, old_term)
    dt = time.perf_counter() - t0
    res = {
        "path": str(out),
        "n_images": n_images,
        "n_done": n_done,
        "complete": n_done == n_images,
        "shard": f"{shard[0]}/{shard[1]}",
        "shard_complete": shard_done,
        "generated": made,
        "resumed": resumed,
        "interrupted": interrupted,
        "seconds": round(dt, 3),
        "pairs_per_s": round(made / dt, 2) if dt > 0 and made else 0.0,
        "workers": workers,
        "seed": seed,
    }
    if cluster is not None:
        res["cluster"] = cluster
    return res


def summary_json(d: dict[str, Any]) -> str:
    return json.dumps(d, sort_keys=True)


def _check_out(out: Path, inputs: list[Path], force: bool) -> Path:
    out = Path(out)
    if out.exists() and not force:
        raise ValueError(f"{out}: exists; pass --force to overwrite")
    if any(Path(p).resolve() == out.resolve() for p in inputs):
        raise ValueError(f"{out}: is also an input")
    return out


def _check_same(inputs: list[Path], metas: list[dict[str, Any]], keys: tuple[str, ...], why: str) -> None:
    for p, m in zip(inputs[1:], metas[1:]):
        diff = [k for k in keys if json.dumps(m.get(k), sort_keys=True) != json.dumps(metas[0].get(k), sort_keys=True)]
        if diff:
            raise ValueError(f"{p}: differs from {inputs[0]} in {', '.join(diff)}; {why}")


def _fresh(out: Path, meta: dict[str, Any]):
    """Replace ``out`` by a new, empty dataset file for ``meta`` (call under the writer lock)."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.exists():
            out.unlink()
        return h5io.create(out, meta)
    except OSError as e:
        raise ValueError(f"{out}: cannot create file ({e.strerror or e})") from None


def merge(out: Path, inputs: list[Path], force: bool = False) -> dict[str, Any]:
    """Combine shard files of one dataset (same meta) into ``out``; images are copied, not re-rendered."""
    if not inputs:
        raise ValueError("merge needs at least one input file")
    out = _check_out(out, inputs, force)
    metas = []
    for p in inputs:
        with h5io.open_read(p) as f:
            metas.append(h5io.read_meta(f, Path(p)))
    _check_same(inputs, metas, h5io.RESUME_KEYS, "not shards of one dataset")
    with _writer_lock(out):
        g = _fresh(out, metas[0])
        try:
            done = np.zeros(int(metas[0]["n_images"]), dtype=bool)
            for p in inputs:
                with h5io.open_read(p) as f:
                    src = np.asarray(f["done"][:], dtype=bool) & ~done
                    for i in np.nonzero(src)[0]:
                        for key in ("depth", "collision", "pose"):
                            g[key][i] = f[key][i]
                    done |= src
            g.flush()
            g["done"][:] = done
            g.flush()
        finally:
            g.close()
    return {"path": str(out), "n_images": int(done.size), "n_done": int(done.sum()),
            "complete": bool(done.all()), "inputs": [str(p) for p in inputs]}


# Keys that must agree for images of different datasets to be trained on together.
CONCAT_KEYS = ("format", "camera", "drone_radius", "safe_radius")


def concat(out: Path, inputs: list[Path], force: bool = False) -> dict[str, Any]:
    """Join *different* datasets (same camera and radii; any generators and seeds) into ``out``.

    The finished images of each input follow one another in input order; the output's meta keeps
    the first input's camera and radii and lists every source (path, generator, seed, image range)
    under ``sources``. Compressed chunks are copied as they are (no re-encoding), so the bytes of
    each image are unchanged.
    """
    if len(inputs) < 2:
        raise ValueError("concat needs at least two input files")
    out = _check_out(out, inputs, force)
    metas, dones = [], []
    for p in inputs:
        with h5io.open_read(p) as f:
            metas.append(h5io.read_meta(f, Path(p)))
            dones.append(np.flatnonzero(np.asarray(f["done"][:], dtype=bool)))
    _check_same(inputs, metas, CONCAT_KEYS, "cannot train on both")
    n = int(sum(len(d) for d in dones))
    sources, start = [], 0
    for p, m, d in zip(inputs, metas, dones):
        sources.append({"path": str(p), "generator": m.get("generator"), "seed": m.get("seed"),
                        "code_version": m.get("code_version"), "first": start, "count": int(len(d))})
        start += len(d)
    meta = {**metas[0], "generator": {"name": "concat", "params": {}}, "seed": None, "n_images": n,
            "sources": sources}
    with _writer_lock(out):
        g = _fresh(out, meta)
        try:
            j = 0
            for p, d in zip(inputs, dones):
                with h5io.open_read(p) as f:
                    same = all(f[k].compression == g[k].compression and f[k].chunks == g[k].chunks
                               for k in ("depth", "collision"))
                    for i in d:
                        for key in ("depth", "collision"):
                            if same:  # raw chunk copy: (1, H, W) chunks with the same filters
                                mask, chunk = f[key].id.read_direct_chunk((int(i), 0, 0))
                                g[key].id.write_direct_chunk((j, 0, 0), chunk, mask)
                            else:
                                g[key][j] = f[key][i]
                        g["pose"][j] = f["pose"][i]
                        j += 1
            g.flush()
            g["done"][:] = True
            g.flush()
        finally:
            g.close()
    return {"path": str(out), "n_images": n, "n_done": n, "complete": True,
            "inputs": [str(p) for p in inputs]}
