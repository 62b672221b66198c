import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from vizcraft.corpus import Corpus, analyze_paths, find_mesh_files
from vizcraft.geometry import write_shape

from tests.helpers import box_part, interrupted_analyze, make_shape, simple_chair


@pytest.fixture
def models(tmp_path):
    root = tmp_path / "models"
    write_shape(simple_chair(), root / "a" / "chair.glb")
    write_shape(simple_chair(), root / "b" / "chair.glb")  # same file name, other folder
    write_shape(make_shape([box_part("x", [0, 0, 0], [1, 1, 1]), box_part("y", [0, 1, 0], [1, 1, 1])]),
                root / "b" / "stack.obj")
    (root / "b" / "broken.glb").write_bytes(b"glTF garbage")
    return root


def test_analyze_names_by_relative_path_and_reports_bad_files(models, tmp_path):
    corpus_dir = tmp_path / "corpus"
    report = analyze_paths([models], corpus_dir, category="test", workers=1)
    assert sorted(r["name"] for r in report.analysed) == ["a/chair", "b/chair", "b/stack"]
    assert [f["name"] for f in report.failed] == ["b/broken"]
    assert "broken.glb" in report.failed[0]["error"]
    c = Corpus(corpus_dir)
    assert c.names() == ["a/chair", "b/chair", "b/stack"]
    a = c.load("a/chair")
    assert a.category == "test" and len(a.parts) == 6
    assert c.entry("b/broken").status == "error"
    # nothing half-written
    assert not list(corpus_dir.rglob("*.tmp"))


def test_every_kind_of_bad_file_is_reported_by_name_and_the_rest_analysed(tmp_path):
    import trimesh

    root = tmp_path / "bad"
    root.mkdir()
    (root / "empty.obj").write_text("")
    (root / "garbage.stl").write_bytes(b"\x00\x01 not an stl")
    nan = trimesh.Trimesh([[np.nan, 0, 0], [1, np.nan, 0], [0, 1, np.nan]], [[0, 1, 2]], process=False)
    nan.export(root / "nan.ply")
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    flat.export(root / "zero_area.off")
    write_shape(make_shape([box_part("only", [0, 0, 0], [1, 1, 1])]), root / "single.glb")
    report = analyze_paths([root], tmp_path / "corpus", workers=2)
    errors = {f["name"]: f["error"] for f in report.failed}
    assert set(errors) == {"empty", "garbage", "nan", "zero_area"}
    assert "empty.obj" in errors["empty"] and "empty" in errors["empty"]
    assert "garbage.stl" in errors["garbage"]
    assert "nan.ply" in errors["nan"] and "no usable triangles" in errors["nan"]
    assert "zero_area.off" in errors["zero_area"] and "no usable triangles" in errors["zero_area"]
    [single] = report.analysed
    assert single["name"] == "single" and single["parts"] == 1
    assert any("single part" in w for w in single["warnings"])
    assert Corpus(tmp_path / "corpus").names() == ["single"]


def test_rerun_skips_unchanged_and_redoes_changed(models, tmp_path):
    corpus_dir = tmp_path / "corpus"
    analyze_paths([models], corpus_dir, workers=1)
    again = analyze_paths([models], corpus_dir, workers=1)
    assert sorted(again.skipped) == ["a/chair", "b/chair", "b/stack"]
    assert not again.analysed
    write_shape(make_shape([box_part("z", [0, 0, 0], [1, 1, 1])]), models / "a" / "chair.glb")
    third = analyze_paths([models], corpus_dir, workers=1)
    assert [r["name"] for r in third.analysed] == ["a/chair"]
    assert len(Corpus(corpus_dir).load("a/chair").parts) == 1


def test_a_later_failure_keeps_the_earlier_good_analysis(models, tmp_path):
    corpus_dir = tmp_path / "corpus"
    analyze_paths([models / "a"], corpus_dir, workers=1)
    (models / "a" / "chair.glb").write_bytes(b"now broken")
    report = analyze_paths([models / "a"], corpus_dir, workers=1)
    assert report.failed and "chair.glb" in report.failed[0]["error"]
    assert len(Corpus(corpus_dir).load("chair").parts) == 6


def test_parallel_workers_match_serial(models, tmp_path):
    serial = analyze_paths([models], tmp_path / "c1", workers=1)
    parallel = analyze_paths([models], tmp_path / "c2", workers=2)
    key = lambda r: r["name"]
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in sorted(rows, key=key)]
    assert strip(serial.analysed) == strip(parallel.analysed)


def test_pool_workers_start_from_a_fresh_interpreter(models, tmp_path, monkeypatch):
    # A forked worker inherits the caller's whole state, locks held by the caller's other
    # threads included, and a CI run of the suite once hung that way. Spawned workers see
    # none of it: here, not even a patched module of the caller.
    import vizcraft.corpus.build as build

    def caller_only(*args, **kwargs):
        raise RuntimeError("the caller's patched analyze_shape ran in a worker")

    monkeypatch.setattr(build, "analyze_shape", caller_only)
    report = analyze_paths([models], tmp_path / "c", workers=2)
    assert sorted(r["name"] for r in report.analysed) == ["a/chair", "b/chair", "b/stack"]
    assert not [f for f in report.failed if "patched" in f["error"]]


def _prints_true(code: str) -> None:
    """Run ``code`` in a fresh Python process (its own thread pool, BLAS state and forks), which
    prints True when every check it makes holds."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "True", out.stderr


def test_a_pool_worker_runs_its_own_parallel_maps_serially():
    # one shape per core already keeps every core busy: a nested fork_map stays in-process
    code = ("import os; from vizcraft import parallel; parallel.run_serially(); "
            "print(set(parallel.fork_map(lambda i, c: os.getpid(), 4, None, workers=2)) == {os.getpid()})")
    _prints_true(code)


def test_the_shared_thread_pool_keeps_order_runs_nested_maps_in_place_and_works_after_a_fork():
    # the pool is kept for the process: a nested map from one of its threads would wait on the
    # pool it occupies, and a forked child has the pool object but none of its threads
    code = ("import os, threading; from vizcraft import parallel\n"
            "def inner(x): return (x, threading.current_thread().name)\n"
            "def outer(x): return parallel.thread_map(inner, range(3), 2)\n"
            "ok = parallel.thread_map(lambda x: x * x, range(7), 2) == [x * x for x in range(7)]\n"
            "nested = parallel.thread_map(outer, range(4), 2)\n"
            "ok &= all(len({t for _, t in row}) == 1 for row in nested)\n"
            "ok &= parallel.fork_map(lambda i, c: parallel.thread_map(lambda x: x + i, range(5), 2), 2, None, "
            "workers=2) == [[x + i for x in range(5)] for i in range(2)]\n"
            "print(ok)")
    _prints_true(code)


def test_a_failing_thread_map_stops_every_thread_first_and_overlapping_blas_limits_hold():
    # the caller's arrays must not be written after the exception reaches it; two threads in
    # single_blas_thread at once keep BLAS on one thread until the last leaves, then restore it
    code = ("import threading, time, numpy; from threadpoolctl import threadpool_info\n"
            "from vizcraft import parallel\n"
            "done = []\n"
            "def f(x):\n"
            "    if x in (1, 2): time.sleep(0.02 * x); raise ValueError(x)\n"
            "    time.sleep(0.1); done.append(x); return x\n"
            "try: parallel.thread_map(f, range(6), 2)\n"
            "except ValueError as e: first = e.args[0]\n"
            "settled = sorted(done); time.sleep(0.3)\n"
            "ok = first == 1 and sorted(done) == settled\n"
            "blas = lambda: [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
            "before, inside = blas(), []\n"
            "a_in, b_in = threading.Event(), threading.Event()\n"
            "def a():\n"
            "    with parallel.single_blas_thread(): a_in.set(); b_in.wait()\n"
            "def b():\n"
            "    a_in.wait()\n"
            "    with parallel.single_blas_thread(): b_in.set(); time.sleep(0.1); inside.extend(blas())\n"
            "ts = [threading.Thread(target=a), threading.Thread(target=b)]\n"
            "[t.start() for t in ts]; [t.join() for t in ts]\n"
            "ok &= bool(inside) and set(inside) == {1} and blas() == before\n"
            "print(ok)")
    _prints_true(code)


def test_dask_local_cluster_gives_the_same_corpus(models, tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        report = analyze_paths([models], tmp_path / "cd", cluster=cluster.scheduler_address)
    assert sorted(r["name"] for r in report.analysed) == ["a/chair", "b/chair", "b/stack"]
    analyze_paths([models], tmp_path / "cl", workers=1)
    a, b = Corpus(tmp_path / "cd").load("b/stack"), Corpus(tmp_path / "cl").load("b/stack")
    assert a.summary() == b.summary()
    assert np.array_equal(a.samples.points, b.samples.points)
    # the file travelled with its MTL: same materials, and the catalog shows the real path
    assert a.materials == b.materials and a.materials[0].source == "phong"
    assert a.source == str(models / "b" / "stack.obj")
    assert Corpus(tmp_path / "cd").entry("b/broken").error.startswith(str(models / "b" / "broken.glb"))


def test_killing_analyze_leaves_a_valid_corpus(tmp_path):
    root = tmp_path / "many"
    for i in range(12):
        write_shape(simple_chair(), root / f"chair{i:02d}.glb")
    corpus_dir = tmp_path / "corpus"
    proc = subprocess.Popen([sys.executable, "-m", "vizcraft.cli", "analyze", str(root), "--corpus", str(corpus_dir),
                             "--workers", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline:
        if (corpus_dir / "catalog.sqlite").exists() and len(list((corpus_dir / "shapes").glob("*.npz"))) >= 2:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    c = Corpus(corpus_dir)
    names = c.names()
    assert names  # some finished
    for n in names:
        assert len(c.load(n).parts) == 6  # and every catalogued entry is complete
    # resuming analyses only what is missing
    report = analyze_paths([root], corpus_dir, workers=1)
    assert sorted(report.skipped) == names
    assert len(Corpus(corpus_dir).names()) == 12


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "kill"])
def test_interrupting_analyze_stops_promptly_and_keeps_finished_work(tmp_path, sig):
    # 45 s: two spawned workers import for seconds each under a loaded suite run
    code, out, corpus_dir = interrupted_analyze(tmp_path, sig, "--workers", "2", timeout=45)
    assert code == 130
    assert "interrupted" in out
    names = Corpus(corpus_dir).names()
    assert 2 <= len(names) <= 16
    for n in names:
        assert len(Corpus(corpus_dir).load(n).parts) == 6


# A worker ended while it sends its result: the task writes the start of a result message (a
# length, a few bytes) into the pool's result pipe and waits, as a worker that a stop ends
# mid-send leaves it. Run in a fresh process, which must then exit.
_HALF_SENT = """
import multiprocessing as mp, os, struct, sys, time
from concurrent.futures import ProcessPoolExecutor
from vizcraft.corpus.build import end_pool_now

def half_sent(flag):
    frame = sys._getframe(1)
    while "result_queue" not in frame.f_locals:     # concurrent.futures.process._process_worker
        frame = frame.f_back
    os.write(frame.f_locals["result_queue"]._writer.fileno(), struct.pack("!i", 1 << 20) + b"partial")
    open(flag, "w").close()
    time.sleep(600)

if __name__ == "__main__":
    flag = sys.argv[1]
    pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"))
    future = pool.submit(half_sent, flag)
    while not os.path.exists(flag):
        time.sleep(0.01)
    time.sleep(0.2)
    end_pool_now(pool)
    print("ended", future.done() and future.exception() is not None)
"""


def test_a_pool_ended_while_a_worker_sends_its_result_lets_the_process_exit(tmp_path):
    script = tmp_path / "half_sent.py"
    script.write_text(_HALF_SENT)
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "flag")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ended" in proc.stdout


def test_find_mesh_files_recurses_and_filters(models):
    found = find_mesh_files([models])
    assert [n for _, n in found] == ["a/chair", "b/broken", "b/chair", "b/stack"]
