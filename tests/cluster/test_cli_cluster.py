"""The --cluster options from the command line: a job run on a scheduler, a scheduler that
cannot be reached, and Ctrl-C of a client whose tasks run on a local cluster."""

from __future__ import annotations

import json
import signal

import pytest
from typer.testing import CliRunner

from tests.helpers import interrupted_analyze
from vizcraft import jobs
from vizcraft.cli import app
from vizcraft.corpus import Corpus
from vizcraft.materials.memex import load_memex

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("cluster")]


def test_materials_build_on_a_scheduler_from_the_command_line(client, corpus, tmp_path):
    r = CliRunner().invoke(app, ["materials", "build", "--corpus", str(corpus.root), "--force", "--json",
                                 "--cluster", client.scheduler.address])
    assert r.exit_code == 0, r.output
    payload = json.loads(r.stdout[r.stdout.index("{"):])
    assert payload["rebuilt"] and payload["objects"] == len(corpus.names())
    assert load_memex(corpus.root).n_parts == payload["parts"]


def test_a_scheduler_that_does_not_answer_is_a_clear_failure(monkeypatch, tmp_path):
    monkeypatch.setattr(jobs, "CONNECT_TIMEOUT", "1s")
    r = CliRunner().invoke(app, ["crowd", "library:chair_00", "library:chair_01", "-o", str(tmp_path / "crowd"),
                                 "--cluster", "tcp://127.0.0.1:9"])
    assert r.exit_code == 1
    assert "cannot reach the dask scheduler at 'tcp://127.0.0.1:9'" in r.output and "dask scheduler" in r.output
    assert not (tmp_path / "crowd").exists()


def test_ctrl_c_of_analyze_on_a_local_cluster_stops_and_keeps_finished_work(tmp_path):
    code, out, corpus_dir = interrupted_analyze(tmp_path, signal.SIGINT, "--cluster", "local", "--workers", "2",
                                                timeout=60)
    assert code == 130 and "interrupted" in out
    names = Corpus(corpus_dir).names()
    assert 2 <= len(names) <= 16
    for n in names:
        assert len(Corpus(corpus_dir).load(n).parts) == 6
