"""Analysing files into a corpus, on all local cores or on a dask.distributed cluster.

Each file is one task: :func:`analyze_file` loads and analyses it and returns the
serialised analysis (or the reason it failed). Only the caller writes to the corpus, so
workers need no shared file system and a failure never leaves a half-written entry.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import tempfile
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from .. import parallel
from ..analysis.pipeline import AnalysisSettings, analyze_shape
from ..geometry.io import ShapeFileError, load_shape
from ..jobs import POLL_S, check_stop, cluster_client, run_tasks
from .store import Corpus, file_hash, find_mesh_files, settings_hash


@dataclass
class AnalyzeReport:
    """What one ``analyze`` run did: per-file rows and the counts."""

    analysed: list[dict] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)
    interrupted: bool = False

    def to_dict(self) -> dict:
        return {"analysed": len(self.analysed), "skipped": len(self.skipped), "failed": len(self.failed),
                "interrupted": self.interrupted, "shapes": self.analysed, "errors": self.failed,
                "unchanged": self.skipped}


def analyze_file(path: str, name: str, settings: dict, category: str | None = None,
                 source: str | None = None) -> dict:
    """Analyse one file; never raises. Returns name, ok, data (npz bytes), summary or error.

    ``source`` is the path messages and the catalog show (default ``path``; a cluster
    worker analyses a copy of the file under another path).
    """
    source = source or str(path)
    try:
        shape = load_shape(path, name=name)
        shape.warnings = [w.replace(str(path), source) for w in shape.warnings]
        shape.source = source
        analysis = analyze_shape(shape, AnalysisSettings.from_dict(settings), category=category)
        return {"name": name, "ok": True, "data": analysis.to_bytes(), "summary": analysis.summary(),
                "timings": analysis.timings}
    except (ShapeFileError, ValueError) as exc:
        return {"name": name, "ok": False, "error": str(exc)}
    except MemoryError:
        return {"name": name, "ok": False, "error": f"{path}: out of memory while analysing (file too large)"}
    except Exception as exc:  # an analysis bug must not stop the whole run; report it by file
        tb = traceback.format_exc(limit=3)
        return {"name": name, "ok": False, "error": f"{path}: analysis failed ({type(exc).__name__}: {exc})",
                "traceback": tb}


def bundle_file(path) -> dict[str, bytes]:
    """The bytes of a mesh file and the sidecar files it references, by relative path.

    Lets a cluster worker without the client's file system analyse the file: glTF buffers
    and images, OBJ material libraries and their textures travel with it.
    """
    path = Path(path)
    names = [path.name]
    suffix = path.suffix.lower()
    if suffix == ".gltf":
        doc = json.loads(path.read_text(errors="replace"))
        for item in doc.get("buffers", []) + doc.get("images", []):
            uri = item.get("uri", "")
            if uri and not uri.startswith("data:"):
                names.append(uri)
    elif suffix == ".obj":
        for line in path.read_text(errors="replace").splitlines():
            if line.startswith("mtllib") and len(line.split()) > 1:
                lib = line.split(None, 1)[1].strip()
                names.append(lib)
                mtl = path.parent / lib
                if mtl.is_file():
                    for mline in mtl.read_text(errors="replace").splitlines():
                        parts = mline.strip().split()
                        if parts and parts[0].lower().startswith("map_") and len(parts) > 1:
                            names.append(parts[-1])
    out = {}
    for n in names:
        f = path.parent / n
        if f.is_file() and (path.parent in f.resolve().parents or f.resolve().parent == path.parent.resolve()):
            out[n] = f.read_bytes()
    return out


def analyze_bundle(bundle: dict[str, bytes], filename: str, source: str, name: str, settings: dict,
                   category: str | None = None) -> dict:
    """:func:`analyze_file` on a bundle from :func:`bundle_file`, unpacked to a temp folder."""
    with tempfile.TemporaryDirectory(prefix="vizcraft-") as tmp:
        for rel, data in bundle.items():
            target = Path(tmp) / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        local = str(Path(tmp) / filename)
        result = analyze_file(local, name, settings, category, source=source)
    if not result["ok"]:
        result["error"] = result["error"].replace(local, source)
    return result


def analyze_paths(paths: Iterable, corpus_dir, category: str | None = None, workers: int | None = None,
                  cluster: str | None = None, settings: AnalysisSettings | None = None, force: bool = False,
                  progress: Callable[[int, int, str], None] | None = None) -> AnalyzeReport:
    """Analyse mesh files and folders (recursively) into ``corpus_dir``.

    Parameters
    ----------
    paths : files or folders; names are paths relative to the folder given, without extension
    corpus_dir : the corpus directory (created if missing)
    category : stored with every shape of this run
    workers : local processes (default: all cores); ignored with ``cluster``
    cluster : address of a dask.distributed scheduler (``tcp://host:8786``) to run tasks on;
        each file travels to the worker with its sidecar files, so workers need no shared
        file system
    force : re-analyse even unchanged shapes
    progress : called as ``progress(done, total, name)`` after each file
    """
    settings = settings or AnalysisSettings()
    corpus = Corpus(corpus_dir).create()
    shash = settings_hash(settings)
    report = AnalyzeReport()
    todo = []
    collisions: list = []
    files = find_mesh_files(paths, collisions)
    for path, name, kept in collisions:
        report.failed.append({"name": name, "error": f"{path}: its corpus name {name!r} is already taken by {kept}; "
                                                     "analyse their common parent folder so both get distinct names"})
    for path, name in files:
        if not path.is_file():
            report.failed.append({"name": name, "error": f"{path}: no such file"})
            continue
        h = file_hash(path)
        if not force and corpus.is_current(name, h, shash):
            report.skipped.append(name)
            continue
        todo.append((str(path), name, h))
    total = len(todo)
    hashes = {name: (src, h) for src, name, h in todo}
    sdict = settings.to_dict()

    def record(result: dict) -> None:
        src, h = hashes[result["name"]]
        if result["ok"]:
            corpus.put(result["name"], src, h, shash, result["data"], result["summary"], category)
            report.analysed.append(result["summary"] | {"seconds": result["timings"].get("total_s")})
        else:
            corpus.put_error(result["name"], src, h, shash, result["error"], category)
            report.failed.append({"name": result["name"], "error": result["error"]})
        if progress:
            progress(len(report.analysed) + len(report.failed), total, result["name"])

    if total == 0:
        return report
    try:
        if cluster:
            _run_on_cluster(cluster, todo, sdict, category, record)
        else:
            n = max(1, min(workers or os.cpu_count() or 1, total))
            if n == 1:
                for src, name, _ in todo:
                    record(analyze_file(src, name, sdict, category))
                    check_stop()
            else:
                _run_on_local_pool(n, todo, sdict, category, record)
    except KeyboardInterrupt:
        report.interrupted = True
    return report


def _start_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    parallel.run_serially()  # the pool already runs one shape per core


def _run_on_local_pool(n: int, todo, sdict: dict, category, record) -> None:
    """Analyse on ``n`` local processes; on Ctrl-C stop at once, keeping what finished.

    The workers are spawned, not forked: a fork copies only the calling thread, so a lock
    that another thread of this process (a BLAS or TBB pool, a dask client, an earlier
    pool's feeder) held at that moment stays held in the child for ever, and the child
    hangs the first time it needs it. A CI run of the test suite hung this way. Spawning
    costs each worker ~1.5 s of imports, once per run.
    """
    pool = ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"), initializer=_start_worker)
    pending = {pool.submit(analyze_file, src, name, sdict, category) for src, name, _ in todo}
    try:
        while pending:
            # a short wait, so that a stop request (jobs.stop_on_signals) is seen between results
            done, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            for fut in done:
                record(fut.result())
            check_stop()
    except BaseException:
        end_pool_now(pool)
        raise
    pool.shutdown(wait=True)


def end_pool_now(pool: ProcessPoolExecutor, join_s: float = 5.0) -> None:
    """End ``pool``'s processes at once, their running tasks' results unwanted, so that this
    process can exit (ProcessPoolExecutor has no public way to do so).

    A worker ended while it sends a result leaves half a message in the result pipe, and the
    pool's manager thread, which this process joins on exit, waits in ``recv`` for the rest
    for ever: the pipe's write end that this process holds keeps it from seeing the end of
    the file. So once the workers are gone that end is closed too, and the manager thread
    reads EOF, takes the pool for broken and ends (``tests/corpus/test_corpus.py::
    test_a_pool_ended_while_a_worker_sends_its_result_lets_the_process_exit``)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    results = getattr(pool, "_result_queue", None)      # shutdown forgets it
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(join_s)
    if results is not None:
        results._writer.close()


def _run_on_cluster(address: str, todo, sdict: dict, category, record) -> None:
    """One task per file; each file travels to its worker with its sidecar files, so the
    workers need no shared file system."""
    with cluster_client(address) as client:
        run_tasks(client, analyze_bundle,
                  [(bundle_file(src), Path(src).name, src, name, sdict, category) for src, name, _ in todo],
                  lambda i, result: record(result), label="analyze")
