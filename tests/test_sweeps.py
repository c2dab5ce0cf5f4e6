"""Sweeps: the named sweeps of conf/sweep/, the launcher presets of conf/hydra/launcher/, and
stable run directories that a re-run, a requeue and the report all find.

- Every named sweep enumerates the jobs Hydra's sweeper launches (counted with Hydra's own
  BasicSweeper), the command-line preflight (``simsr.cli.job_configs``) composes each of them,
  and each job writes its own directory, ``runs/<run_name>``: the directory a single run of the
  same settings writes.
- The presets compose; the Slurm one gives the sbatch directives it promises (one GPU, the
  requeue signal before the time limit).
- A real sweep of two tiny seeds on the joblib launcher writes those directories; re-running the
  same command after one job lost its last checkpoint continues that job from its newest one and
  leaves the finished job alone. A bad value in the second job is refused before anything is
  created; so are two jobs in one directory.
- Under submitit (submitit_local), SIGUSR2, submitit's pre-timeout signal, checkpoints the run
  and requeues the job, which continues from that checkpoint. A job killed outright (SIGKILL)
  is named in the sweep's summary, and re-running the command finishes it.
- A job that fails while training does not stop the others; the summary names it.
"""

from __future__ import annotations

import csv
import functools
import itertools
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from simsr import cli, status
from simsr.config import CONFIG_DIR, compose
from simsr.errors import ConfigError, SimSRError

# the paper's default-setting tasks, with the action repeats of its hyperparameter table
TASKS = {
    "ball_in_cup_catch": 4,
    "cartpole_swingup": 8,
    "cartpole_swingup_sparse": 4,
    "cheetah_run": 4,
    "finger_spin": 2,
    "hopper_hop": 4,
    "hopper_stand": 4,
    "pendulum_swingup": 4,
    "walker_walk": 2,
}
# its transfer tasks, and reacher_easy (CURL's and DrQ's, not the paper's): "4 otherwise"
OTHER_TASKS = {"walker_stand": 4, "walker_run": 4, "reacher_easy": 4}
ALL_TASKS = {**TASKS, **OTHER_TASKS}
OBJECTIVES = ["simsr", "simsr_basic", "none", "none-sacae", "curl", "dbc", "mico", "deepmdp"]
SEEDS = [1, 2, 3, 4, 5]
NATURAL_TASKS = ["cheetah_run", "hopper_stand", "finger_spin"]
ABLATION_TASKS = ["ball_in_cup_catch", "cheetah_run", "hopper_hop", "finger_spin"]
ARMS = {"full": "simsr", "no_normalize": "simsr_no_normalize", "single_model": "simsr_single_model"}
TRANSFER_SOURCE = "runs/walker_walk/simsr/seed{seed}"

# name -> the run directories of its jobs, as a single run of each job's settings would write them
EXPECTED_DIRS = {
    "default": {f"runs/{t}/{o}/seed{s}" for t, o, s in itertools.product(TASKS, OBJECTIVES, SEEDS)},
    "sac_state": {f"runs/{t}_states/none-identity/seed{s}" for t, s in itertools.product(TASKS, SEEDS)},
    "ablations": {
        f"runs/{t}/{arm}/seed{s}" for t, arm, s in itertools.product(ABLATION_TASKS, ARMS.values(), SEEDS)
    },
    "transfer_baselines": {
        f"runs/walker_{t}/{o}/seed{s}"
        for t, o, s in itertools.product(["walk", "stand", "run"], ["simsr", "none"], SEEDS)
    },
    "transfer": {
        f"runs/walker_{t}_transfer/none/seed{s}" for t, s in itertools.product(["stand", "run"], SEEDS)
    },
    "natural": {
        f"runs/{t}_natural/{o}/seed{s}" for t, o, s in itertools.product(NATURAL_TASKS, OBJECTIVES, SEEDS)
    },
    "smoke": {f"runs/smoke_states/simsr/seed{s}" for s in (1, 2)},
}


def hydra_jobs(overrides: list[str]) -> list[list[str]]:
    """The jobs Hydra's basic sweeper launches for ``-m <overrides>``: the config's
    ``hydra.sweeper.params`` and then the command line, by Hydra's own code."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    fixed = [o.input_line for o in parser.parse_overrides(overrides) if not o.is_sweep_override()]
    base = compose([*fixed, "hydra.mode=MULTIRUN"], return_hydra_config=True)
    params = [f"{k}={v}" for k, v in (base.hydra.sweeper.params or {}).items()]
    task = [o for o in overrides if not o.startswith("hydra.")]
    (batch,) = BasicSweeper.split_arguments(parser.parse_overrides([*params, *task]), None)
    return batch


def configs(overrides: list[str], multirun: bool = True) -> list:
    """Every job's composed config, as the command-line preflight composes them."""
    return [cfg for _, cfg in cli.job_configs(overrides, multirun=multirun)]


# ----------------------------------------------------------------------------- named sweeps


def test_every_named_sweep_is_tested():
    names = {p.stem for p in (CONFIG_DIR / "sweep").glob("*.yaml")}
    assert names == set(EXPECTED_DIRS)


def test_sweeps_list_every_objective_and_task():
    """A new objective in conf/agent/objective/ belongs in the comparisons; every task has a
    pixel and a states experiment."""
    # none-identity (the state itself as the latent) is the sac_state sweep's, no pixel comparison's
    presets = {p.stem for p in (CONFIG_DIR / "agent" / "objective").glob("*.yaml")}
    assert presets == {*OBJECTIVES, "none-identity"}
    assert {p.stem for p in (CONFIG_DIR / "experiment").glob("*.yaml")} - {"smoke", "learning_test"} == set(
        ALL_TASKS
    )
    assert {p.stem for p in (CONFIG_DIR / "experiment" / "sac_state").glob("*.yaml")} == set(ALL_TASKS)
    assert {p.stem for p in (CONFIG_DIR / "experiment" / "natural").glob("*.yaml")} == set(NATURAL_TASKS)


@pytest.mark.parametrize("name", sorted(ALL_TASKS))
def test_experiments_use_the_papers_action_repeat(name):
    repeat = ALL_TASKS[name]
    assert compose([f"experiment={name}"]).env.action_repeat == repeat
    assert compose([f"experiment=sac_state/{name}"]).env.action_repeat == repeat


@pytest.mark.parametrize("name", sorted(EXPECTED_DIRS))
def test_named_sweep_job_count(name):
    """What Hydra launches for ``-m +sweep=NAME``: one job per expected run directory."""
    assert len(hydra_jobs([f"+sweep={name}"])) == len(EXPECTED_DIRS[name])


@functools.cache
def _jobs_and_dirs(name: str):
    cfgs = configs([f"+sweep={name}"])
    return cfgs, [str(cli._run_dir(c)) for c in cfgs]


@pytest.mark.parametrize(
    "name",
    [
        pytest.param("default", marks=pytest.mark.slow),  # 360 compositions
        pytest.param("natural", marks=pytest.mark.slow),  # 120
        "sac_state",
        "ablations",
        "transfer_baselines",
        "transfer",
        "smoke",
    ],
)
def test_named_sweep_composes_every_job_into_its_own_directory(name):
    cfgs, dirs = _jobs_and_dirs(name)
    assert len(cfgs) == len(hydra_jobs([f"+sweep={name}"]))  # the preflight sees every job
    assert len(set(dirs)) == len(dirs)
    assert set(dirs) == EXPECTED_DIRS[name]
    for cfg in cfgs:
        assert "${now:" not in OmegaConf.to_yaml(cfg.hydra.sweep)


def test_ablation_arms_change_one_key_each():
    cfgs, dirs = _jobs_and_dirs("ablations")
    seen = set()
    for cfg, directory in zip(cfgs, dirs):
        arm = directory.split("/")[2]
        a = cfg.agent
        assert a.objective.name == "simsr"
        assert (a.encoder.normalize, a.objective.num_members) == {
            "simsr": (True, 5),
            "simsr_no_normalize": (False, 5),
            "simsr_single_model": (True, 1),
        }[arm]
        seen.add(arm)
    assert seen == set(ARMS.values())
    # the full arm is the default-setting run: the same directories as +sweep=default's
    assert {d for d in dirs if d.split("/")[2] == "simsr"} <= EXPECTED_DIRS["default"]


def test_transfer_arm_uses_the_source_run_of_its_seed():
    cfgs, _ = _jobs_and_dirs("transfer")
    source = compose(["experiment=walker_walk"])
    final = f"checkpoints/ckpt-{source.trainer.total_frames:09d}.pt"
    for cfg in cfgs:
        assert cfg.agent.freeze_encoder is True and cfg.agent.objective.name == "none"
        assert cfg.agent.encoder_init == f"{TRANSFER_SOURCE.format(seed=cfg.seed)}/{final}"
    sources = {TRANSFER_SOURCE.format(seed=s) for s in SEEDS}
    assert sources <= EXPECTED_DIRS["transfer_baselines"] and sources <= EXPECTED_DIRS["default"]


def test_transfer_sweep_is_refused_before_its_sources_exist(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no runs/ here
    with pytest.raises(SimSRError, match="agent.encoder_init=runs/walker_walk/simsr/seed1/"):
        cli.preflight_command_line(["-m", "+sweep=transfer", "seed=1"])


def test_a_sweep_job_writes_the_single_run_directory():
    """So that a single run and a sweep job of the same settings continue each other."""
    job = ["experiment=finger_spin", "agent/objective=dbc", "seed=3"]
    (swept,) = configs(job)
    (single,) = configs(job, multirun=False)
    assert str(cli._run_dir(swept)) == single.hydra.run.dir == "runs/finger_spin/dbc/seed3"


@pytest.mark.parametrize(
    "narrowed, count",
    [
        (["experiment=finger_spin,hopper_hop", "seed=1,2"], 2 * len(OBJECTIVES) * 2),
        (["experiment=finger_spin", "agent/objective=simsr"], len(SEEDS)),  # values, not sweeps
    ],
)
def test_command_line_narrows_a_named_sweep(narrowed, count):
    """A key on the command line replaces the sweep file's (Hydra's basic sweeper); the
    preflight checks the same jobs."""
    overrides = ["+sweep=default", *narrowed]
    jobs = hydra_jobs(overrides)
    assert len(jobs) == count
    values = [dict(o.split("=", 1) for o in job) for job in jobs]
    cfgs = configs(overrides)
    assert sorted(str(cli._run_dir(c)) for c in cfgs) == sorted(
        f"runs/{v['experiment']}/{v['agent/objective']}/seed{v['seed']}" for v in values
    )


def test_a_named_sweep_without_multirun_is_refused():
    """``+sweep=NAME`` without -m would run one job of the default experiment."""
    with pytest.raises(ConfigError, match=r"\+sweep=smoke.*--multirun"):
        cli.preflight_command_line(["+sweep=smoke"])


def test_two_jobs_in_one_directory_are_refused():
    with pytest.raises(ConfigError, match=r"agent\.batch_size=32.*agent\.batch_size=64.*run_name"):
        cli.preflight_command_line(["-m", "+sweep=smoke", "agent.batch_size=32,64"])


def test_a_variant_named_in_run_name_gets_its_own_directories():
    overrides = [
        "+sweep=smoke",
        "agent.batch_size=32,64",
        "run_name=${experiment_name}/${agent.objective.name}_bs${agent.batch_size}/seed${seed}",
    ]
    cli.preflight_command_line(["-m", *overrides])
    dirs = {str(cli._run_dir(c)) for c in configs(overrides)}
    assert dirs == {f"runs/smoke_states/simsr_bs{b}/seed{s}" for b in (32, 64) for s in (1, 2)}


# ----------------------------------------------------------------------------- launcher presets


def _launcher(name: str, *overrides: str) -> dict:
    (cfg,) = configs([f"hydra/launcher={name}", *overrides])
    return OmegaConf.to_container(cfg.hydra.launcher, resolve=True)


def test_local_preset_is_joblib():
    params = _launcher("local")
    assert params["_target_"].endswith("JoblibLauncher")
    assert params["n_jobs"] == 2 and params["prefer"] == "processes"


def test_submitit_local_preset_composes():
    params = _launcher("submitit_local", "hydra.sweep.dir=/x")
    assert params["_target_"].endswith("submitit_launcher.LocalLauncher")
    assert params["submitit_folder"] == "/x/.submitit/%j"


def test_slurm_preset_gives_the_sbatch_directives(tmp_path, monkeypatch):
    """The launcher's parameters go to submitit's Slurm executor as hydra-submitit-launcher
    passes them; the sbatch script asks for one GPU and USR2 300 s before the time limit."""
    import shutil

    import submitit
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf

    real_which = shutil.which  # the preflight asks for Slurm's commands, which this machine lacks
    monkeypatch.setattr(
        shutil, "which", lambda cmd: f"/usr/bin/{cmd}" if cmd in ("sbatch", "srun") else real_which(cmd)
    )
    params = _launcher("slurm", "hydra.launcher.partition=gpu")
    monkeypatch.undo()
    assert params["_target_"].endswith("SlurmLauncher")
    assert params["submitit_folder"] == "runs/.submitit/%j"
    monkeypatch.setattr(submitit.slurm.slurm.shutil, "which", lambda cmd: f"/usr/bin/{cmd}")
    params.pop("_target_")
    params.pop("submitit_folder")
    executor = submitit.AutoExecutor(
        cluster="slurm", folder=tmp_path, slurm_max_num_timeout=params.pop("max_num_timeout")
    )
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()})
    sbatch = executor._executor._make_submission_file_text("python -m x", "uid")
    for line in (
        "--gpus-per-node=1",
        "--cpus-per-task=8",
        "--mem=32GB",
        "--time=1440",
        "--nodes=1",
        "--ntasks-per-node=1",
        "--partition=gpu",
        "--signal=USR2@300",
    ):
        assert f"#SBATCH {line}\n" in sbatch
    assert executor._executor.max_num_timeout == 20  # requeues after timeouts


def test_trainer_checkpoints_on_the_requeue_signal():
    from simsr.callbacks.checkpointer import Checkpointer

    assert signal.SIGUSR2 in Checkpointer.SIGNALS  # submitit's default (SUBMITIT_PREEMPT_SIGNAL)


# ----------------------------------------------------------------------------- real sweeps


def _train(argv: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "simsr.train", *argv], cwd=cwd, text=True, capture_output=True, timeout=timeout
    )


def _eval_frames(run: Path) -> list[int]:
    with open(run / "eval.csv") as f:
        return [int(row["frames"]) for row in csv.DictReader(f)]


@pytest.mark.slow
def test_joblib_sweep_writes_stable_directories_and_a_rerun_continues(tmp_path):
    root = tmp_path / "sweep"
    argv = [
        "-m",
        "+sweep=smoke",
        "hydra/launcher=local",
        "hydra.launcher.n_jobs=2",
        f"hydra.sweep.dir={root}",
    ]
    first = _train(argv, tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    assert first.stdout.splitlines()[-1] == "simsr: sweep: 2 of 2 jobs finished"
    runs = {s: root / "smoke_states" / "simsr" / f"seed{s}" for s in (1, 2)}
    for run in runs.values():
        assert [p.name for p in sorted((run / "checkpoints").glob("ckpt-*.pt"))] == [
            "ckpt-000001000.pt",
            "ckpt-000002000.pt",
        ]
        assert _eval_frames(run) == [0, 1000, 2000]
        assert (run / ".hydra" / "config.yaml").is_file()
    assert sorted(p.name for p in root.iterdir()) == ["multirun.yaml", "smoke_states"]

    # seed 2 "was killed" after its checkpoint at 1000 frames; seed 1 finished
    (runs[2] / "checkpoints" / "ckpt-000002000.pt").unlink()
    done = runs[1] / "checkpoints" / "ckpt-000002000.pt"
    untouched = ("eval.csv", "status.json", "provenance.json", ".lock")  # round 3, case 23

    def finished_job():
        return done.stat().st_mtime_ns, [(runs[1] / name).read_bytes() for name in untouched]

    before = finished_job()
    second = _train(argv, tmp_path)  # the same command
    assert second.returncode == 0, second.stderr[-3000:]
    out = second.stdout
    assert "simsr: the run is complete (2000 >= trainer.total_frames=2000)" in out
    assert f"simsr: resuming from {runs[2] / 'checkpoints' / 'ckpt-000001000.pt'} at frame 1000" in out
    assert out.count("the run is complete") == 1
    assert finished_job() == before
    assert (runs[2] / "checkpoints" / "ckpt-000002000.pt").is_file()
    assert _eval_frames(runs[2]) == [0, 1000, 2000]
    assert sorted(p.name for p in (root / "smoke_states" / "simsr").iterdir()) == ["seed1", "seed2"]


def test_a_sweep_goes_on_past_a_failed_job_and_its_summary_names_it(tmp_path):
    """A job that fails while training (here: its replay save was damaged after its checkpoint,
    which only loading the buffer finds) does not stop the sweep's other jobs; the sweep ends
    with one line per unfinished job: what happened, where a re-run continues, its log."""
    argv = ["-m", "+sweep=smoke", "hydra.sweep.dir=runs"]
    first = _train(argv, tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    seed2 = Path("runs/smoke_states/simsr/seed2")
    (tmp_path / seed2 / "checkpoints" / "ckpt-000002000.pt").unlink()
    (tmp_path / seed2 / "checkpoints" / "replay" / "reward-00000-g00000001.npy").write_bytes(b"junk")
    (tmp_path / "runs/smoke_states/simsr/seed1/status.json").unlink()  # seed 1, complete: its record lost

    second = _train([*argv, "seed=2,1"], tmp_path)  # the failing job first: the next one still runs
    assert second.returncode == 1
    summary = second.stderr[second.stderr.index("simsr: sweep:") :].splitlines()
    assert summary[0] == "simsr: sweep: 1 of 2 jobs finished:"
    assert len(summary) == 2
    assert summary[1].startswith(f"  experiment=smoke seed=2: {seed2}: failed: replay chunk ")
    assert summary[1].endswith(f"; newest checkpoint: frame 1000; log: {seed2 / 'train.log'}")
    assert status.read(tmp_path / "runs/smoke_states/simsr/seed1")["state"] == "complete"
    assert status.read(tmp_path / seed2)["state"] == "failed"
    # the complete job wrote its lost record back, and no launch: it did not train.
    # provenance.json's command runs that one job alone, into the same directory
    launches = json.loads((tmp_path / "runs/smoke_states/simsr/seed1/provenance.json").read_text())[
        "launches"
    ]
    assert len(launches) == 1
    words = shlex.split(launches[-1]["command"])
    assert words[:4] == ["python", "-m", "simsr.train", "-m"]
    jobs = cli.preflight_command_line(words[3:])
    assert [run_dir for _, run_dir in jobs] == [Path("runs/smoke_states/simsr/seed1")]


def test_bad_value_in_the_second_job_is_refused_before_any_directory(tmp_path):
    root = tmp_path / "new"
    result = _train(
        ["-m", "+sweep=smoke", "hydra/launcher=local", f"hydra.sweep.dir={root}", "seed=1,-1"], tmp_path
    )
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("simsr: error: ")
    assert line.endswith("seed must be an integer in [0, 4294967295], got -1")
    assert not root.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def _first(ready, proc: subprocess.Popen, timeout: float = 300):
    """``ready()``'s first value that is not None, polled while ``proc`` runs; None if it ends
    or the timeout passes first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        found = ready()
        if found is not None:
            return found
        time.sleep(0.1)
    return None


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.mark.slow
def test_submitit_requeue_signal_checkpoints_and_the_requeued_job_continues(tmp_path):
    """submitit_local runs the job under a controller process, as Slurm would; SIGUSR2 (what
    submitit has Slurm send signal_delay_s before the time limit) is sent to the job's process
    once it trains: the trainer saves a checkpoint, submitit requeues the job, and the requeued
    job continues the same run directory from that checkpoint to the end."""
    root = tmp_path / "sweep"
    run = root / "smoke_states" / "simsr" / "seed1"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "simsr.train",
            "-m",
            "+sweep=smoke",
            "hydra/launcher=submitit_local",
            f"hydra.sweep.dir={root}",
            "seed=1",
            "trainer.total_frames=8000",
            "trainer.checkpoint_every_frames=100000",
        ],
        cwd=tmp_path,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )

    def training_task():  # the job's process, once it has evaluated at 1000 frames
        if not ((run / "eval.csv").is_file() and max(_eval_frames(run), default=0) >= 1000):
            return None
        controllers = [int(p.name) for p in (root / ".submitit").iterdir() if p.name.isdigit()]
        return next((c for pid in controllers for c in _children(pid)), None)

    try:
        task = _first(training_task, proc)
        assert task is not None, "the job never reached 1000 frames"
        os.kill(task, signal.SIGUSR2)
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:]
    (log,) = (root / ".submitit").glob("*/*_0_log.out")
    text = log.read_text()
    saved = [line for line in text.splitlines() if line.startswith("simsr: SIGUSR2 at frame")]
    assert len(saved) == 1, text[-3000:]
    frames = int(saved[0].split("at frame ")[1].split(":")[0])
    assert 1000 <= frames < 8000
    assert f"simsr: resuming from {run / 'checkpoints' / f'ckpt-{frames:09d}.pt'} at frame {frames}" in text
    assert (run / "checkpoints" / "ckpt-000008000.pt").is_file()
    assert max(_eval_frames(run)) == 8000


@pytest.mark.slow
def test_submitit_sweep_of_two_seeds_survives_a_killed_job_and_a_rerun_finishes_it(tmp_path):
    """Two tiny seeds under submitit_local, as on a cluster: one job's process is killed outright
    (SIGKILL: the OOM killer, a lost node) after its first checkpoint, while the other finishes.
    The sweep ends with a summary naming the killed job; re-running the same command continues
    it from its newest checkpoint and leaves the finished one alone."""
    root = tmp_path / "sweep"
    argv = [
        "-m",
        "+sweep=smoke",
        "hydra/launcher=submitit_local",
        f"hydra.sweep.dir={root}",
        "trainer.total_frames=6000",
    ]
    runs = {s: root / "smoke_states" / "simsr" / f"seed{s}" for s in (1, 2)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "simsr.train", *argv],
        cwd=tmp_path,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )

    def training_pid():  # seed 2's trainer, once it has its first checkpoint
        record = status.read(runs[2])
        checkpointed = (runs[2] / "checkpoints" / "ckpt-000001000.pt").is_file()
        return record["pid"] if record and record["state"] == "running" and checkpointed else None

    try:
        killed = _first(training_pid, proc)
        assert killed is not None, "seed 2 never reached its first checkpoint"
        os.kill(killed, signal.SIGKILL)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err[-3000:]
    summary = err[err.index("simsr: sweep:") :].splitlines()
    assert summary[0] == "simsr: sweep: 1 of 2 jobs finished:", err[-3000:]
    assert summary[1].startswith(
        f"  experiment=smoke seed=2: {runs[2]}: did not finish: killed, or still running"
    )
    assert "; newest checkpoint: frame " in summary[1] and "_log.out" in summary[1]
    assert "a trainer still holds it" not in summary[1]  # the kill released its lock
    assert status.read(runs[1])["state"] == "complete" and max(_eval_frames(runs[1])) == 6000
    finished = runs[1] / "checkpoints" / "ckpt-000006000.pt"
    before = finished.stat().st_mtime_ns
    newest = sorted((runs[2] / "checkpoints").glob("ckpt-*.pt"))[-1]

    second = _train(argv, tmp_path)  # the same command
    assert second.returncode == 0, second.stderr[-3000:]
    assert second.stdout.splitlines()[-1] == "simsr: sweep: 2 of 2 jobs finished"
    logs = "".join(p.read_text() for p in (root / ".submitit").glob("*/*_log.out"))
    assert f"simsr: resuming from {newest} at frame {int(newest.stem.split('-')[1])}" in logs
    assert finished.stat().st_mtime_ns == before
    assert status.read(runs[2])["state"] == "complete" and max(_eval_frames(runs[2])) == 6000


@pytest.mark.slow
def test_a_gpu_sweep_submits_from_a_machine_without_one_and_the_job_refuses_there(tmp_path):
    """The launch checks are what the submitting machine can know; CUDA is the training
    machine's. On this machine (no GPU) a GPU sweep gets past the preflight and submitit_local
    runs its job, which fails first thing with the same one line a single run is refused with,
    before it writes anything but its status, and the sweep's summary names it."""
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    root = tmp_path / "sweep"
    argv = ["-m", "+sweep=smoke", "hydra/launcher=submitit_local", f"hydra.sweep.dir={root}", "seed=1"]
    result = _train([*argv, "trainer.accelerator=gpu"], tmp_path)
    line = "trainer.accelerator=gpu but torch sees no CUDA GPU here; valid on this machine: cpu, auto"
    assert result.returncode == 1, result.stderr[-3000:]
    assert "simsr: error:" not in result.stderr  # nothing was refused before the submit
    summary = result.stderr[result.stderr.index("simsr: sweep:") :].splitlines()
    assert summary[0] == "simsr: sweep: 0 of 1 jobs finished:"
    run = root / "smoke_states" / "simsr" / "seed1"
    assert summary[1].startswith(f"  experiment=smoke: {run}: failed: {line}; ")
    (job_log,) = (root / ".submitit").glob("*/*_0_log.err")  # the job's stderr, where it ran
    assert f"simsr: error: {line}" in job_log.read_text()
    record = status.read(run)
    assert record["state"] == "failed" and record["error"] == line
    # Hydra made the job's directory and its log; the job itself wrote only its status
    assert sorted(p.name for p in run.iterdir()) == [".hydra", "status.json", "train.log"]


def test_a_run_directory_in_use_is_refused_before_anything(tmp_path):
    """One trainer per run directory: while one holds it (running, or a re-run of a sweep whose
    job is still queued on the cluster and starts), another command for it is refused."""
    run = tmp_path / "run"
    run.mkdir()
    with status.locked(run):
        assert status.in_use(run)
        with pytest.raises(status.RunDirectoryInUse, match="is in use by another trainer"):
            with status.locked(run):
                pass
        with pytest.raises(ConfigError) as refused:
            cli.preflight_command_line(["experiment=smoke", "env.obs_type=states", f"hydra.run.dir={run}"])
        assert f"run directory {run} is in use by another trainer (pid {os.getpid()} on " in str(
            refused.value
        )
    assert not status.in_use(run)
    assert sorted(p.name for p in run.iterdir()) == [".lock"]
