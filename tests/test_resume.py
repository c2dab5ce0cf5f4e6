"""Exact resume: an uninterrupted run and a SIGKILLed-and-resumed one end identical."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from conftest import REPO
from simsr import checkpoint
from simsr.callbacks.progress import FrameProgressBar
from simsr.data import ReplayBuffer

RUN = ["experiment=smoke", "trainer.progress_bar=false", "trainer.total_frames=3000",
       "trainer.eval_every_frames=1000", "trainer.eval_episodes=1",
       "trainer.checkpoint_every_frames=1000", "trainer.num_threads=1"]


def command(run_dir: Path) -> list[str]:
    return [sys.executable, "-m", "simsr.train", f"hydra.run.dir={run_dir}", *RUN]


def run_to_end(run_dir: Path) -> subprocess.CompletedProcess:
    result = subprocess.run(command(run_dir), cwd=REPO, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


def kill_after_first_checkpoint(run_dir: Path) -> None:
    proc = subprocess.Popen(command(run_dir), cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    first = run_dir / "checkpoints" / checkpoint.checkpoint_name(1000)
    deadline = time.monotonic() + 600
    while not first.exists():
        assert proc.poll() is None, "the run ended before its first checkpoint"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (run_dir / "checkpoints" / checkpoint.checkpoint_name(3000)).exists()


def replay_arrays(run_dir: Path, manifest: str) -> dict[str, np.ndarray]:
    buf = ReplayBuffer.from_directory(str(run_dir / "checkpoints" / "replay"), manifest)
    return {"batch": buf.sample(64), "len": len(buf)}


def assert_same_tree(a, b, where="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same_tree(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_tree(x, y, f"{where}[{i}]")
    elif torch.is_tensor(a):
        assert torch.equal(a, b), where
    else:
        assert a == b, where


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    straight = tmp_path_factory.mktemp("straight")
    resumed = tmp_path_factory.mktemp("resumed")
    run_to_end(straight)
    kill_after_first_checkpoint(resumed)
    result = run_to_end(resumed)  # the same command, in the same run directory
    assert "resuming from" in result.stdout
    return straight, resumed


def test_resumed_run_ends_bit_identical(runs):
    straight, resumed = runs
    final = checkpoint.checkpoint_name(3000)
    a = checkpoint.read(straight / "checkpoints" / final)
    b = checkpoint.read(resumed / "checkpoints" / final)
    for part in ["agent", "optimizers", "collector", "train_env", "evaluator", "rng"]:
        assert_same_tree(a[part], b[part], part)
    ra, rb = replay_arrays(straight, a["replay_manifest"]), replay_arrays(resumed, b["replay_manifest"])
    assert ra["len"] == rb["len"]
    for key in ra["batch"]:
        np.testing.assert_array_equal(ra["batch"][key], rb["batch"][key])


def test_resumed_run_has_same_eval_curve_without_duplicates(runs):
    straight, resumed = runs
    assert (straight / "eval.csv").read_text() == (resumed / "eval.csv").read_text()
    acc = EventAccumulator(str(resumed / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    steps = [e.step for e in acc.Scalars("eval/return_mean")]
    assert steps == [0, 1000, 2000, 3000]
    returns = [e.step for e in acc.Scalars("train/episode_return")]
    assert returns == sorted(set(returns)), "duplicate or out-of-order points after resume"


def test_finished_run_is_not_trained_again(runs):
    _, resumed = runs
    before = {p.name: p.stat().st_mtime_ns for p in (resumed / "checkpoints").iterdir()}
    result = run_to_end(resumed)
    assert "the run is complete" in result.stdout
    after = {p.name: p.stat().st_mtime_ns for p in (resumed / "checkpoints").iterdir()}
    assert before == after


def test_keeps_only_the_newest_checkpoints(runs):
    straight, _ = runs
    names = [p.name for p in checkpoint.list_checkpoints(straight / "checkpoints")]
    assert names == [checkpoint.checkpoint_name(2000), checkpoint.checkpoint_name(3000)]
    for path in checkpoint.list_checkpoints(straight / "checkpoints"):
        payload = checkpoint.read(path)  # every kept checkpoint stays loadable, buffer included
        ReplayBuffer.from_directory(str(straight / "checkpoints" / "replay"), payload["replay_manifest"])


def test_sigterm_saves_and_exits_cleanly(tmp_path):
    proc = subprocess.Popen(command(tmp_path), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    first = tmp_path / "checkpoints" / checkpoint.checkpoint_name(1000)
    deadline = time.monotonic() + 600
    while not first.exists():
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(1.0)  # mid-episode, some updates later
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-2000:]
    assert "SIGTERM at frame" in out
    saved = checkpoint.list_checkpoints(tmp_path / "checkpoints")[-1]
    payload = checkpoint.read(saved)
    assert payload["frames"] > 1000 and payload["frames"] < 3000
    result = run_to_end(tmp_path)
    assert f"resuming from {saved}" in result.stdout
    assert (tmp_path / "checkpoints" / checkpoint.checkpoint_name(3000)).exists()


def test_progress_bar_counts_frames_per_second_from_the_resume_point():
    collector = SimpleNamespace(frames=60_000, total_frames=100_000)
    bar = FrameProgressBar(collector, evaluator=None)
    bar.train_progress_bar = bar.init_train_tqdm()
    try:
        bar.on_train_epoch_start(trainer=None)
        tqdm = bar.train_progress_bar
        assert (tqdm.n, tqdm.total, tqdm.initial) == (60_000, 100_000, 60_000)
        tqdm.start_t -= 10.0  # ten seconds in, 120 frames later
        tqdm.n += 120
        meter = tqdm.format_meter(**tqdm.format_dict)
        assert "12.00frame/s" in meter, meter
    finally:
        bar.train_progress_bar.close()
