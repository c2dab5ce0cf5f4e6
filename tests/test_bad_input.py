"""Bad input is one line on stderr, a non-zero exit, and nothing on disk touched.

Three layers, fastest first:
- `validate(cfg)` on a composed config with one value changed: every choice and range in conf/;
- `check_command_line(argv)` in this process: Hydra's own composition errors (unknown
  experiment, group or key, override syntax), sweeps, make_env's checks, skipped commands;
- a handful of real `python -m simsr.train` runs (started together: each pays the import of
  torch and Lightning), with an existing run directory that must stay byte-identical and a new
  one that must not be created; the missing-GL cases need a fresh process anyway.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf, open_dict

from conftest import CONFIG_DIR, REPO, compose
from simsr.cli import check_command_line
from simsr.config import validate
from simsr.errors import ConfigError, RenderingError, SimSRError

EXPERIMENTS = sorted(p.stem for p in (REPO / "conf" / "experiment").glob("*.yaml"))
GL_PACKAGES = ("libegl1", "libgl1-mesa-dri", "libosmesa6")


@pytest.fixture(scope="module")
def base_cfg():
    return compose([])


def with_value(cfg, key, value):
    cfg = copy.deepcopy(cfg)
    with open_dict(cfg):
        OmegaConf.update(cfg, key, value, merge=False, force_add=True)
    return cfg


def refused(cfg) -> str:
    with pytest.raises(ConfigError) as info:
        validate(cfg)
    message = str(info.value)
    assert "\n" not in message
    return message


# -- validate: every range and choice ---------------------------------------------------------

@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_experiment_is_valid(name):
    validate(compose([f"experiment={name}"]))


def test_other_objective_and_edge_values_are_valid(base_cfg):
    validate(compose(["agent/objective=simsr_basic"]))
    validate(compose(["env.obs_type=states", "env.image_size=1", "trainer.replay_capacity=2"]))
    cfg = base_cfg
    for key, value in [("seed", 0), ("env.image_size", 15), ("env.camera_id", -1),
                       ("trainer.seed_steps", 0), ("trainer.num_threads", 2),
                       ("agent.discount", 1), ("agent.critic.target_tau", 1.0),
                       ("resume", "runs/x"), ("agent.precision", "bf16"),
                       ("trainer.accelerator", "auto")]:
        cfg = with_value(cfg, key, value)
    validate(cfg)  # 15 = 3 + 2 * 2 * (4 - 1): the smallest image 4 conv layers take


# (key, bad value, fragments the one line must contain: the key, the value, what is valid)
RANGE_CASES = [
    ("agent.batch_size", 0, [">= 1", "got 0"]),
    ("agent.batch_size", "abc", [">= 1", "got 'abc'"]),
    ("agent.batch_size", 1.5, [">= 1", "got 1.5"]),
    ("trainer.total_frames", -1, [">= 1", "got -1"]),
    ("trainer.total_frames", 1e6, ["got 1000000.0", "write 1000000"]),
    ("env.action_repeat", 0, [">= 1", "got 0"]),
    ("env.frame_stack", 0, [">= 1", "got 0"]),
    ("env.image_size", 0, [">= 1", "got 0"]),
    ("env.image_size", 14, ["agent.encoder.num_layers=4", "need env.image_size >= 15"]),
    ("env.obs_type", "rgb", ["pixels, states", "'rgb'"]),
    ("env.render_quality", "ultra", ["default, fast, standard", "'ultra'"]),
    ("env.camera_id", -2, [">= -1", "got -2"]),
    ("env.domain", "nope", ["cartpole", "walker", "'nope'"]),
    ("env.task", "spin", ["swingup", "balance", "'spin'", "env.domain=cartpole"]),
    ("seed", -1, ["[0, 4294967295]", "got -1"]),
    ("seed", 2**32, ["[0, 4294967295]", "got 4294967296"]),
    ("trainer.eval_seed_offset", 2**32 - 1, ["[0, 4294967294]"]),  # seed 1 + offset
    ("resume", "", ["null or a non-empty string", "got ''"]),
    ("resume", 5, ["null or a non-empty string", "got 5"]),
    ("agent.discount", 1.5, ["[0.0, 1.0]", "got 1.5"]),
    ("agent.init_temperature", 0.0, ["> 0.0", "got 0.0"]),
    ("agent.latent_dim", 0, [">= 1", "got 0"]),
    ("agent.hidden_dim", 0, [">= 1", "got 0"]),
    ("agent.encoder.num_layers", 0, [">= 1", "got 0"]),
    ("agent.encoder.num_filters", 0, [">= 1", "got 0"]),
    ("agent.encoder.projection_hidden_dim", -1, [">= 0", "got -1"]),
    ("agent.encoder.state_hidden_dim", 0, [">= 1", "got 0"]),
    ("agent.encoder.normalize", "yes", ["true or false", "got 'yes'"]),
    ("agent.actor.log_std_min", 3.0, ["agent.actor.log_std_max", "3.0 and 2.0"]),
    ("agent.actor.update_every", 0, [">= 1", "got 0"]),
    ("agent.critic.target_tau", 0.0, ["(0.0, 1.0]", "got 0.0"]),
    ("agent.critic.encoder_tau", 1.5, ["(0.0, 1.0]", "got 1.5"]),
    ("agent.critic.target_update_every", 0, [">= 1", "got 0"]),
    ("agent.optim.critic_lr", 0.0, ["> 0.0", "got 0.0"]),
    ("agent.optim.alpha_lr", float("nan"), ["> 0.0", "got nan"]),
    ("agent.optim.objective_weight_decay", -1.0, [">= 0.0", "got -1.0"]),
    ("agent.optim.betas", [0.9], ["two numbers in [0, 1)", "got [0.9]"]),
    ("agent.optim.alpha_betas", [1.0, 0.999], ["two numbers in [0, 1)", "got [1.0, 0.999]"]),
    ("agent.optim.fused", "x", ["true or false", "got 'x'"]),
    ("agent.precision", "fp16", ["fp32, bf16", "'fp16'"]),
    ("agent.encoder_update", "joint", ["per_loss, summed, sequential", "'joint'"]),
    ("agent.channels_last", 1, ["true or false", "got 1"]),
    ("agent.compile", "no", ["true or false", "got 'no'"]),
    ("agent.objective.name", "dbc", ["simsr, simsr_basic", "'dbc'", "agent/objective=NAME"]),
    ("agent.objective.num_members", 0, [">= 1", "got 0"]),
    ("agent.objective.num_hidden_layers", -1, [">= 0", "got -1"]),
    ("agent.objective.huber_delta", 0.0, ["> 0.0", "got 0.0"]),
    ("agent.objective.dynamics_weight", -1.0, [">= 0.0", "got -1.0"]),
    ("agent.objective.log_std_min", 5.0, ["agent.objective.log_std_max"]),
    ("agent.objective.normalize_sample", "x", ["true or false"]),
    ("agent.objective.foo", 1, ["no option(s) agent.objective.foo", "num_members"]),
    ("env.foo", 1, ["unknown env option(s) env.foo", "image_size"]),
    ("trainer.seed_steps", -1, [">= 0", "got -1"]),
    ("trainer.eval_every_frames", 0, [">= 1", "got 0"]),
    ("trainer.eval_episodes", 0, [">= 1", "got 0"]),
    ("trainer.eval_at_start", "no", ["true or false"]),
    ("trainer.eval_video", 1, ["true or false"]),
    ("trainer.log_every_updates", 0, [">= 1", "got 0"]),
    ("trainer.replay_capacity", 3, ["trainer.replay_capacity must be >= 4", "env.frame_stack=3"]),
    ("trainer.checkpoint_every_frames", 0, [">= 1", "got 0"]),
    ("trainer.keep_checkpoints", 0, [">= 1", "got 0"]),
    ("trainer.accelerator", "tpu9", ["cpu, gpu", "'tpu9'"]),
    ("trainer.devices", 2, ["must be 1", "got 2"]),
    ("trainer.num_threads", 0, ["null or an integer >= 1", "got 0"]),
    ("trainer.progress_bar", "maybe", ["true or false", "got 'maybe'"]),
    ("seed", "${nope}", ["seed:", "nope"]),  # an interpolation that does not resolve
]


@pytest.mark.parametrize("key,value,fragments", RANGE_CASES,
                         ids=[f"{k}={v!r}" for k, v, _ in RANGE_CASES])
def test_out_of_range_value_is_one_line(base_cfg, key, value, fragments):
    message = refused(with_value(base_cfg, key, value))
    assert key.split(".")[-1] in message
    for fragment in fragments:
        assert fragment in message, message


def test_deleted_key_is_named(base_cfg):
    cfg = copy.deepcopy(base_cfg)
    with open_dict(cfg):
        del cfg.agent["batch_size"]
    assert "config key agent.batch_size is missing" in refused(cfg)


def test_gpu_accelerator_without_a_gpu(base_cfg):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    message = refused(with_value(base_cfg, "trainer.accelerator", "gpu"))
    assert "trainer.accelerator=gpu" in message and "cpu, auto" in message


# -- the command line, checked in this process ------------------------------------------------

def _task(cfg):  # stands in for train.main: only its module file is read (the search path)
    raise AssertionError("check_command_line must not run the task")


def command_error(*argv: str) -> str:
    with pytest.raises(SimSRError) as info:
        check_command_line(_task, CONFIG_DIR, "config", argv)
    message = str(info.value)
    assert "\n" not in message, message
    return message


COMMAND_CASES = [
    (["experiment=nope"], ["unknown experiment 'nope'", "finger_spin", "walker_walk"]),
    (["agent/objective=nope"], ["unknown agent/objective 'nope'", "simsr, simsr_basic"]),
    (["env=nope"], ["unknown env 'nope'", "dmc"]),
    (["agent.nope=1"], ["unknown config key 'agent.nope'", "batch_size", "+agent.nope="]),
    (["nope=1"], ["unknown config key 'nope'", "at the top level", "seed"]),
    (["agent.encoder.nope=1"], ["'agent.encoder.nope'", "num_layers"]),
    (["agent/nope=x"], ["unknown config group 'agent/nope'", "agent/objective"]),
    (["agent.batch_size=["], ["cannot parse override 'agent.batch_size=['"]),
    (["seed=1,2"], ["seed=1,2", "--multirun"]),
    (["--nope"], ["unrecognized arguments: --nope"]),
    (["--config-dir", "/nonexistent/conf"], ["/nonexistent/conf", "not found"]),
    (["agent.batch_size=abc"], ["agent.batch_size must be an integer >= 1, got 'abc'"]),
    (["trainer.total_frames=-5"], ["trainer.total_frames must be an integer >= 1, got -5"]),
    (["experiment=finger_spin", "env.task=nope"], ["env.task='nope'", "spin, turn_easy"]),
    (["env.image_size=4096"], ["env.image_size must be <= 480", "4096"]),  # make_env's check
    (["env.camera_id=7"], ["env.camera_id must be an integer in [-1, 1]", "got 7"]),
    (["-m", "seed=1,2", "agent.batch_size=128,0"], ["agent.batch_size", "got 0"]),
]


@pytest.mark.parametrize("argv,fragments", COMMAND_CASES, ids=[" ".join(a) for a, _ in COMMAND_CASES])
def test_command_line_error_is_one_line(argv, fragments):
    message = command_error(*argv)
    for fragment in fragments:
        assert fragment in message, message


def test_valid_sweep_passes():
    check_command_line(_task, CONFIG_DIR, "config", ["-m", "seed=1,2", "experiment=smoke"])


@pytest.mark.parametrize("argv", [["--help"], ["--hydra-help"], ["--cfg", "job"], ["--info", "config"]])
def test_commands_that_run_nothing_are_left_to_hydra(argv):
    check_command_line(_task, CONFIG_DIR, "config", [*argv, "agent.batch_size=0"])


def test_hydra_full_error_keeps_hydras_exception(monkeypatch):
    from hydra.errors import MissingConfigException

    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(MissingConfigException):
        check_command_line(_task, CONFIG_DIR, "config", ["experiment=nope"])


# -- python -m simsr.train, for real ----------------------------------------------------------

def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _existing_run(root: Path) -> Path:
    """A run directory as an earlier run left it (what Hydra and the checkpointer write)."""
    run = root / "existing"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("seed: 1\n")
    (run / ".hydra" / "overrides.yaml").write_text("[]\n")
    (run / "train.log").write_text("[INFO] - an earlier run\n")
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "frames_00050000.ckpt").write_bytes(os.urandom(256))
    return run


# name: (command line, extra environment, fragments of the one line). "{old}" is an existing
# run (or sweep) directory, "{new}" a path that must not come into being. Fewer cases here
# than above: each process pays ~5 CPU-seconds importing torch and Lightning.
SUBPROCESS_CASES = {
    "unknown_experiment": (["hydra.run.dir={old}", "experiment=nope"], {},
                           ["unknown experiment 'nope'", "finger_spin"]),
    "batch_size_0": (["hydra.run.dir={old}", "agent.batch_size=0"], {},
                     ["agent.batch_size must be an integer >= 1, got 0"]),
    "sweep_point": (["-m", "hydra.sweep.dir={old}", "seed=1,2", "agent.batch_size=128,0"], {},
                    ["agent.batch_size must be an integer >= 1, got 0"]),
    "gl_disabled": (["hydra.run.dir={new}"], {"MUJOCO_GL": "disable"},
                    ["MUJOCO_GL='disable'", *GL_PACKAGES]),
}


class _Runs(dict):
    """name -> (CompletedProcess, existing dir, its snapshot before, new path); each process is
    waited for on first access, so that they run while the in-process tests above do."""

    def __missing__(self, name):
        proc, existing, before, new = self.started[name]
        out, err = proc.communicate(timeout=300)
        self[name] = (subprocess.CompletedProcess(proc.args, proc.returncode, out, err),
                      existing, before, new)
        return self[name]


@pytest.fixture(scope="module", autouse=True)
def cli_runs(tmp_path_factory):
    """Every case started at once, before the first test of this module."""
    runs = _Runs()
    runs.started = {}
    for name, (overrides, extra_env, _) in SUBPROCESS_CASES.items():
        root = tmp_path_factory.mktemp(name)
        existing, new = _existing_run(root), root / "new"
        argv = [o.replace("{old}", str(existing)).replace("{new}", str(new)) for o in overrides]
        env = {**os.environ, "HYDRA_FULL_ERROR": "0", **extra_env}
        proc = subprocess.Popen([sys.executable, "-m", "simsr.train", *argv], cwd=REPO, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        runs.started[name] = (proc, existing, _snapshot(existing), new)
    yield runs
    for proc, *_ in runs.started.values():
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _logging_line(line: str) -> bool:  # absl / dm_control / PyOpenGL chatter, if any
    return "[absl]" in line or line.startswith(("INFO:", "WARNING:absl", "I0", "W0"))


@pytest.mark.parametrize("name", list(SUBPROCESS_CASES))
def test_python_m_simsr_train_refuses_in_one_line(cli_runs, name):
    result, existing, before, new = cli_runs[name]
    assert result.returncode == 2, (result.returncode, result.stderr[-3000:])
    lines = [line for line in result.stderr.splitlines() if line.strip() and not _logging_line(line)]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("simsr: error: ")
    for fragment in SUBPROCESS_CASES[name][2]:
        assert fragment in lines[0], lines[0]
    assert result.stdout == ""
    assert _snapshot(existing) == before  # the existing run's files, byte for byte, no new ones
    assert not new.exists()  # and no run (or sweep) directory was created


def test_render_errors_are_simsr_errors():
    assert issubclass(RenderingError, SimSRError) and issubclass(ConfigError, SimSRError)
