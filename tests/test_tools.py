"""The benchmark tools' bookkeeping: what a results record says about the code that made it."""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import shlex
import subprocess
import sys

from conftest import REPO, compose
from simsr import status as run_status

TOOLS = REPO / "tools"


def load_tool(name: str):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_resumed_run_keeps_the_commit_of_each_earlier_part():
    earlier_parts = load_tool("bench_learning").earlier_parts
    part1 = {"commit": "aaa", "dirty": True, "dirty_files": ["README.md"], "last_eval_frames": 30000}
    part2 = {"commit": "bbb", "dirty": False, "dirty_files": []}

    after_part1 = {**part1, "earlier_parts": []}
    parts = earlier_parts(after_part1, part2)
    assert parts == [part1]

    # a third part at the same commit as the second adds nothing; at another commit it adds the second
    after_part2 = {**part2, "last_eval_frames": 60000, "earlier_parts": parts}
    assert earlier_parts(after_part2, part2) == [part1]
    part3 = {"commit": "ccc", "dirty": False, "dirty_files": []}
    assert earlier_parts(after_part2, part3) == [part1, {**part2, "last_eval_frames": 60000}]


def test_a_record_being_written_does_not_make_the_next_run_dirty(tmp_path):
    """One benchmark's record, rewritten while the next starts, is not a change to the code."""
    from simsr.provenance import git_info

    def git(*args):
        subprocess.run(
            ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
            cwd=tmp_path,
            check=True,
            capture_output=True,
        )

    record = tmp_path / "benchmarks" / "results" / "seed1.csv"
    record.parent.mkdir(parents=True)
    record.write_text("frames\n")
    (tmp_path / "train.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "c")
    record.write_text("frames\n0\n")
    assert git_info(tmp_path)["dirty"] is False
    (tmp_path / "train.py").write_text("x = 2\n")
    assert git_info(tmp_path) | {"commit": None} == {
        "commit": None,
        "dirty": True,
        "dirty_files": ["train.py"],
    }


def test_a_first_part_has_no_earlier_parts():
    earlier_parts = load_tool("bench_learning").earlier_parts
    assert earlier_parts({}, {"commit": "aaa", "dirty": False, "dirty_files": []}) == []


def test_a_run_recorded_in_two_parts_adds_up_and_names_both_commits(tmp_path):
    """bench_learning.record on a real composed config: a first invocation stopped at 20k
    frames, then a --resumed one at another commit that finishes; results_table's row."""
    bench = load_tool("bench_learning")
    table = load_tool("results_table")
    cfg = compose(["experiment=cartpole_swingup", "seed=1", "trainer.total_frames=30000"])
    run_dir, results = tmp_path / "run", tmp_path / "results"
    run_dir.mkdir()
    eval_csv = run_dir / "eval.csv"
    header = "frames,return_mean,return_std,episodes\n"
    args = argparse.Namespace(
        experiment="cartpole_swingup",
        seed=1,
        variant="t",
        results_dir=str(results),
        overrides=["trainer.total_frames=30000"],
        resumed=False,
    )
    command = ["python", "-m", "simsr.train", "experiment=cartpole_swingup", "seed=1"]
    part_a = {"commit": "a" * 40, "dirty": True, "dirty_files": ["README.md"]}
    part_b = {"commit": "b" * 40, "dirty": False, "dirty_files": []}

    eval_csv.write_text(header + "0,7,0.2,10\n10000,50,1,10\n20000,190,30,10\n")
    first = json.loads(bench.record(args, cfg, run_dir, command, 100.0, 0, "t0", git=part_a).read_text())
    assert (first["invocations"], first["earlier_parts"], first["complete"]) == (1, [], False)

    eval_csv.write_text(header + "0,7,0.2,10\n10000,50,1,10\n20000,190,30,10\n30000,220,40,10\n")
    args.resumed = True
    path = bench.record(args, cfg, run_dir, command, 50.0, 0, "t1", git=part_b)
    second = json.loads(path.read_text())
    assert second["invocations"] == 2 and second["wall_time_s"] == 150.0
    assert second["started"] == "t0" and second["complete"] and second["commit"] == "b" * 40
    assert second["earlier_parts"] == [{**part_a, "last_eval_frames": 20000}]
    assert (results / "cartpole_swingup" / "simsr-t" / "seed1.csv").read_text() == eval_csv.read_text()

    (runs,) = table.load_runs(results).values()
    assert table.row("cartpole_swingup", runs)["commit"] == "aaaaaaaa+dirty, bbbbbbbb"


def test_a_run_killed_outright_keeps_its_record_and_a_resumed_one_adds_to_it(tmp_path):
    """The tool and its trainer SIGKILLed together (a session's end) after an evaluation: the
    record written while training holds that evaluation and the time so far; ``--resumed``
    finishes the run and adds its own time once."""
    import signal
    import time

    results, run_dir = tmp_path / "results", tmp_path / "run"
    overrides = [
        "env.obs_type=states",
        "trainer.total_frames=4000",
        "trainer.seed_steps=50",
        "trainer.eval_every_frames=800",
        "trainer.eval_episodes=1",
        "trainer.checkpoint_every_frames=800",
        "trainer.progress_bar=false",
        "trainer.num_threads=1",
    ]
    tool = [
        sys.executable,
        str(TOOLS / "bench_learning.py"),
        "--experiment",
        "smoke",
        "--seed",
        "1",
        "--results-dir",
        str(results),
        "--run-dir",
        str(run_dir),
        "--poll-s",
        "0.2",
    ]
    path = results / "smoke" / "simsr" / "seed1.json"

    proc = subprocess.Popen(
        [*tool, "--", *overrides],
        cwd=REPO,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            meta = json.loads(path.read_text()) if path.exists() else {}
            if (meta.get("last_eval_frames") or 0) >= 800:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the run ended before it could be killed"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    killed = json.loads(path.read_text())
    assert killed["returncode"] is None and not killed["complete"]
    assert killed["invocations"] == 1 and killed["wall_time_s"] > 0
    assert killed["last_eval_frames"] >= 800

    # without --resumed the tool refuses: it would replace the killed part's time with its own
    again = subprocess.run([*tool, "--", *overrides], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "--resumed" in again.stderr, again.stderr[-2000:]
    assert json.loads(path.read_text()) == killed

    began = time.monotonic()
    done = subprocess.run(
        [*tool, "--resumed", "--", *overrides], cwd=REPO, capture_output=True, text=True, timeout=600
    )
    resumed_s = time.monotonic() - began
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    final = json.loads(path.read_text())
    assert final["complete"] and final["returncode"] == 0 and final["invocations"] == 2
    assert final["started"] == killed["started"]
    # the killed part's time counted once, however many records the resumed part wrote
    assert killed["wall_time_s"] < final["wall_time_s"] <= killed["wall_time_s"] + resumed_s
    frames = [int(r["frames"]) for r in csv.DictReader(open(path.with_suffix(".csv")))]
    assert frames == [0, 800, 1600, 2400, 3200, 4000]


def test_the_table_names_each_seeds_machine_and_time():
    table = load_tool("results_table")
    amd = {"cpu": "AMD EPYC", "cores": 2, "gpu": None}
    intel = {"cpu": "Intel(R) Xeon(R) Processor", "cores": 2, "gpu": None}
    runs = [
        {"seed": s, "machine": m, "wall_time_s": w, "complete": True}
        for s, m, w in ((1, amd, 15600.0), (2, intel, 23160.0), (3, amd, 6000.0))
    ]
    assert table.fmt_machines(runs) == "AMD EPYC, 2 cores (seed 1, 3); Intel Xeon, 2 cores (seed 2)"
    assert table.fmt_machines(runs[:1]) == "AMD EPYC, 2 cores"
    assert table.fmt_minutes(runs) == "260 (seed 1), 386 (seed 2), 100 (seed 3) min"
    assert table.fmt_minutes(runs[:1]) == "260 min"


def test_a_rows_command_reproduces_an_encoder_update_that_was_the_default_then():
    table = load_tool("results_table")
    assert table.default_encoder_update() == compose([]).agent.encoder_update
    base = "python -m simsr.train experiment=cartpole_swingup seed=1 hydra.run.dir=runs/x/seed1"
    old = table.generic_command({"command": base, "encoder_update": "summed"})  # not today's default
    assert old == "python -m simsr.train experiment=cartpole_swingup seed=<N> agent.encoder_update=summed"
    today = table.generic_command({"command": base, "encoder_update": table.default_encoder_update()})
    assert today == "python -m simsr.train experiment=cartpole_swingup seed=<N>"
    given = base + " agent.encoder_update=sequential"
    assert (
        table.generic_command({"command": given, "encoder_update": "sequential"}).count("encoder_update") == 1
    )


def absolute_paths(value) -> list[str]:
    """Every absolute path in a JSON value: whole strings, command words, ``key=/path`` values."""
    if isinstance(value, dict):
        return [p for v in value.values() for p in absolute_paths(v)]
    if isinstance(value, list):
        return [p for v in value for p in absolute_paths(v)]
    if not isinstance(value, str):
        return []
    words = value.split()
    return [w for w in words if os.path.isabs(w) or os.path.isabs(w.partition("=")[2])]


def test_a_record_names_no_absolute_path(tmp_path):
    """The run directory (and any path in the overrides) is written relative to the repository
    root, and the command runs the trainer there; a record made before that is rewritten."""
    bench = load_tool("bench_learning")
    run_dir = REPO / "runs" / "bench" / "cartpole_swingup" / "simsr-t" / "seed7"  # not created
    resume = REPO / "runs" / "elsewhere" / "checkpoints"
    overrides = ["trainer.total_frames=30000", f"resume={resume}"]
    cfg = compose(["experiment=cartpole_swingup", "seed=7", *overrides])
    args = argparse.Namespace(
        experiment="cartpole_swingup",
        seed=7,
        variant="t",
        results_dir=str(tmp_path),
        overrides=overrides,
        resumed=False,
    )
    command = [
        "python",
        "-m",
        "simsr.train",
        "experiment=cartpole_swingup",
        "seed=7",
        *overrides,
        f"hydra.run.dir={run_dir}",
    ]
    git = {"commit": "a" * 40, "dirty": False, "dirty_files": []}

    path = bench.record(args, cfg, run_dir, command, 10.0, 0, "t0", git=git)
    meta = json.loads(path.read_text())
    assert absolute_paths(meta) == [], meta
    assert str(REPO) not in path.read_text()
    assert meta["run_dir"] == "runs/bench/cartpole_swingup/simsr-t/seed7"
    assert shlex.split(meta["command"])[-1] == f"hydra.run.dir={meta['run_dir']}"
    assert meta["overrides"][-1] == "resume=runs/elsewhere/checkpoints"
    # the same directory from the repository root, where the trainer runs
    assert (REPO / meta["run_dir"]).resolve() == run_dir.resolve()

    # a record written with absolute paths (earlier versions of the tool); --record-only keeps
    # its command, minus the machine's paths
    meta["command"] = shlex.join(command)
    path.write_text(json.dumps(meta))
    path = bench.record(args, cfg, run_dir, command, None, None, None, git=git)
    again = json.loads(path.read_text())
    assert absolute_paths(again) == [] and again["command"] == meta["command"].replace(f"{REPO}/", "")

    # a run directory outside the repository is still written relative to it
    outside = tmp_path / "run"
    path = bench.record(
        args, cfg, outside, [*command[:-1], f"hydra.run.dir={outside}"], 1.0, 0, "t1", git=git
    )
    meta = json.loads(path.read_text())
    assert absolute_paths(meta) == [], meta
    assert (REPO / meta["run_dir"]).resolve() == outside.resolve()


def test_committed_records_name_no_absolute_path():
    records = sorted((REPO / "benchmarks" / "results").glob("**/seed*.json"))
    assert records
    for path in records:
        assert absolute_paths(json.loads(path.read_text())) == [], path


def test_grad_scales_measures_a_real_checkpoint(tmp_path, capsys):
    run_dir = tmp_path / "run"
    train = [
        sys.executable,
        "-m",
        "simsr.train",
        f"hydra.run.dir={run_dir}",
        "experiment=smoke",
        "trainer.progress_bar=false",
        "trainer.total_frames=2000",
        "trainer.eval_episodes=1",
        "trainer.num_threads=1",
    ]
    result = subprocess.run(train, cwd=TOOLS.parent, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]

    assert load_tool("grad_scales").main([str(run_dir), "--batches", "2", "--threads", "1"]) == 0
    measured = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert measured["frames"] == 2000
    for loss in ("critic", "simsr", "nll", "representation"):
        assert measured[f"grad_norm_{loss}"] > 0, loss
    assert -1 <= measured["cosine_critic_representation"] <= 1
    assert 0 <= measured["target_unreachable"] <= 1
    # 150 updates with encoder tau 0.05 every 2: the momentum encoder is near, not equal to, the online one
    assert 0 < measured["momentum_cosine"] < 1
    assert measured["q_target_gap"] > 0


def test_a_run_outside_the_work_tree_is_recorded_from_home_and_found_again(tmp_path, monkeypatch):
    """A long run's directory under $HOME (the runs root from $SIMSR_BENCH_RUNS) survives the
    work tree being laid anew: its record names it ``~/...``, and --resume-unfinished finds it
    there (and only an incomplete one whose checkpoints still exist)."""
    bench = load_tool("bench_learning")
    home = tmp_path / "home"
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv(bench.RUNS_ROOT_ENV, "~/simsr-runs")
    root = bench.runs_root(None)
    assert root == (home / "simsr-runs").resolve()
    assert bench.runs_root(str(tmp_path / "given")) == (tmp_path / "given").resolve()  # the option wins
    monkeypatch.delenv(bench.RUNS_ROOT_ENV)
    assert bench.runs_root(None) == bench.RUNS_DIR.resolve()

    run_dir = root / "cartpole_swingup" / "none-sacae-t" / "seed3"
    overrides = ["agent/objective=none-sacae", "trainer.total_frames=30000"]
    cfg = compose(["experiment=cartpole_swingup", "seed=3", *overrides])
    results = tmp_path / "results"
    args = argparse.Namespace(
        experiment="cartpole_swingup",
        seed=3,
        variant="t",
        results_dir=str(results),
        overrides=overrides,
        resumed=False,
    )
    command = ["python", "-m", "simsr.train", "experiment=cartpole_swingup", f"hydra.run.dir={run_dir}"]
    git = {"commit": "a" * 40, "dirty": False, "dirty_files": []}
    path = bench.record(args, cfg, run_dir, command, 10.0, None, "t0", git=git)
    meta = json.loads(path.read_text())
    assert meta["run_dir"] == "~/simsr-runs/cartpole_swingup/none-sacae-t/seed3"
    assert str(home) not in path.read_text() and str(tmp_path) not in path.read_text()
    assert bench.local_path(meta["run_dir"]) == run_dir

    assert bench.unfinished_runs(results) == []  # no run directory (with checkpoints) here
    (run_dir / "checkpoints").mkdir(parents=True)
    [(found, found_meta)] = bench.unfinished_runs(results)
    assert found == path and found_meta["seed"] == 3
    argv = bench.resume_argv(found_meta, results)
    assert argv[argv.index("--run-dir") + 1] == str(run_dir) and "--resumed" in argv
    assert argv[argv.index("--variant") + 1] == "t" and argv[argv.index("--") + 1 :] == overrides
    with run_status.locked(run_dir):  # a trainer still in it: left to finish, not started twice
        assert bench.unfinished_runs(results) == []
    assert len(bench.unfinished_runs(results)) == 1

    meta["complete"] = True  # a finished run is left alone
    path.write_text(json.dumps(meta))
    assert bench.unfinished_runs(results) == []


def test_a_path_climbing_out_of_the_repository_is_recorded_from_home(monkeypatch):
    bench = load_tool("bench_learning")
    monkeypatch.setenv("HOME", str(REPO.parent))
    climbing = os.path.relpath(REPO.parent / "runs" / "x", REPO)
    assert bench.repo_relative_arg(f"hydra.run.dir={climbing}") == "hydra.run.dir=~/runs/x"
    assert bench.repo_relative_arg("agent/objective=none") == "agent/objective=none"


def test_the_speed_column_marks_channels_last_only_where_there_are_images():
    table = load_tool("results_table")
    speed = {"precision": "fp32", "channels_last": True, "compile": False}
    base = {"seed": 1, "objective": "none-identity", "speed": speed, "complete": True, "_at_100k": 850.0}
    base |= {"machine": {"cpu": "AMD EPYC", "cores": 2, "gpu": None}, "wall_time_s": 1200.0}
    base |= {"command": "python -m simsr.train experiment=sac_state/cartpole_swingup seed=1"}
    base |= {"total_frames": 100000, "last_eval_frames": 100000, "final_return_mean": 850.0}
    base["task"] = "cartpole_swingup"
    states = table.row("cartpole_swingup_states", [{**base, "obs_type": "states"}])
    pixels = table.row("cartpole_swingup", [{**base, "obs_type": "pixels"}])
    assert (states["speed"], states["task"]) == ("fp32", "cartpole_swingup (states)")
    assert (pixels["speed"], pixels["task"]) == ("fp32/cl", "cartpole_swingup")


def test_physics_digest_finds_the_same_physics_the_same_and_a_nudged_state_apart(tmp_path, capsys):
    import numpy as np
    import pytest

    digest = load_tool("physics_digest")
    for out, seed in (("a", 1), ("b", 1), ("other_seed", 2)):
        (tmp_path / out).mkdir()
        info = digest.rollouts("cartpole_swingup", 8, 2, seed, tmp_path / out)
        assert (info["episodes"], info["action_repeat"], info["seed"]) == (2, 8, seed)
    a, b, saved = tmp_path / "a", tmp_path / "b", tmp_path / "b" / "cartpole_swingup.npz"
    assert digest.compare(a, b) == 0
    assert "0 episodes part" in capsys.readouterr().out

    with np.load(saved) as f:
        original = {k: f[k].copy() for k in ("states", "rewards", "info")}

    def compare_nudged(episode: int, index: int, by: float) -> tuple[int, str]:
        states = original["states"].copy()
        states[episode, index:, 0] += by
        np.savez(saved, **{**original, "states": states})
        return digest.compare(a, b), capsys.readouterr().out

    # rounding growth late in an episode is reported, not failed; a gap in the first steps fails
    code, out = compare_nudged(1, 50, 1e-3)
    assert code == 0 and "1 episodes part by > 1e-06 at agent step 51-51" in out
    code, out = compare_nudged(1, 3, 1e-3)
    assert code == 1 and "at agent step 4-4" in out
    code, out = compare_nudged(0, 2, float("nan"))  # NaN is never agreement
    assert code == 1 and "1 episodes part" in out and "first 10 steps inf" in out

    assert digest.compare(a, tmp_path / "other_seed") == 1
    assert "not the same rollouts (seed 1 vs 2)" in capsys.readouterr().out
    saved.unlink()
    (b / "x.npz").write_bytes((a / "cartpole_swingup.npz").read_bytes())
    with pytest.raises(SystemExit, match="share no task"):
        digest.compare(a, b)
    with pytest.raises(SystemExit, match="is not a folder"):
        digest.compare(a, tmp_path / "absent")


def test_physics_digest_refuses_an_unknown_task_before_writing_anything(tmp_path, monkeypatch, capsys):
    import pytest

    digest = load_tool("physics_digest")
    out = tmp_path / "digest"
    for argv in (["--tasks", "cartpole_swingup,nosuch_task"], ["--tasks", ","], ["--episodes", "0"]):
        monkeypatch.setattr(sys, "argv", ["physics_digest.py", *argv, "--out", str(out)])
        with pytest.raises(SystemExit) as exited:
            digest.main()
        assert exited.value.code == 2 and not out.exists(), argv
    err = capsys.readouterr().err
    assert "unknown task 'nosuch_task'" in err and "--episodes 0: must be >= 1" in err
