"""Bad input is one line on stderr naming key, value and what is valid; exit status 2; no run
directory created and an existing one untouched.

Two layers, fastest first:
- ``preflight_command_line(argv)`` in this process: the path ``python -m simsr.train`` takes
  before Hydra starts. Every override goes through Hydra's composition and the dataclass schema
  (``simsr.config``), so a wrong type, an unknown key (``+key=`` ones too) and an unknown choice
  are refused there; ranges, cross-key rules, make_env's checks, the run directory, the resume
  checkpoint and the replay buffer's memory come after, per job of a ``-m`` sweep.
- real ``python -m simsr.train`` processes (started together, before the first test: each pays
  the import of torch), each in a directory of its own holding an earlier run, a plain file and
  damaged resume targets. Every case names one of them (or a path that must not come into being)
  as its run or sweep directory, and the whole directory, folders included, must be the same
  after the refusal as before.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from simsr import cli
from simsr.cli import preflight_command_line
from simsr.config import check, compose
from simsr.errors import ConfigError, RenderingError, SimSRError

EXPERIMENT_DIR = REPO / "conf" / "experiment"
EXPERIMENTS = sorted(
    str(p.relative_to(EXPERIMENT_DIR).with_suffix("")) for p in EXPERIMENT_DIR.rglob("*.yaml")
)
GL_PACKAGES = ("libegl1", "libgl1-mesa-dri", "libosmesa6")


def assert_one_line(message: str) -> None:
    assert "\n" not in message and "\\n" not in message, message  # a repr'd newline too
    assert "full_key" not in message and "object_type" not in message, message  # OmegaConf's dump
    assert len(message) < 800, message


def refused(*argv: str) -> str:
    """The one line the command line ``argv`` is refused with."""
    with pytest.raises(SimSRError) as info:
        preflight_command_line(list(argv))
    message = str(info.value)
    assert_one_line(message)
    return message


def assert_refused(argv: list[str], fragments: list[str]) -> None:
    message = refused(*argv)
    for fragment in fragments:
        assert fragment in message, message


# -- what is valid stays valid ----------------------------------------------------------------


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_experiment_is_valid(name):
    # a transfer experiment keeps an encoder trained elsewhere: it names one
    extra = ["agent.encoder_init=runs/x"] if name.startswith("transfer/") else []
    check(compose([f"experiment={name}", *extra]))


def test_other_objective_and_edge_values_are_valid():
    check(compose(["agent/objective=simsr_basic"]))
    check(
        compose(
            ["env.obs_type=states", "env.image_size=1", "trainer.replay_capacity=2", "agent.batch_size=2"]
        )
    )
    typed = check(
        compose(
            [
                "seed=0",
                "env.image_size=15",
                "env.camera_id=-1",
                "trainer.seed_steps=0",
                "trainer.num_threads=2",
                "agent.discount=1",
                "agent.critic.target_tau=1.0",
                "resume=runs/x",
                "agent.precision=bf16",
                "trainer.accelerator=auto",
                "trainer.replay_capacity=128",  # = agent.batch_size
                # OmegaConf's own spellings of a bool; the refused ones are below ('maybe', ...)
                "agent.encoder.normalize=yes",
                "agent.compile=no",
                "trainer.eval_video=off",
            ]
        )
    )
    assert typed.seed == 0 and typed.agent.discount == 1.0 and typed.resume == "runs/x"
    assert typed.agent.precision.value == "bf16"  # an Enum member, not a string
    assert typed.agent.encoder.normalize is True and typed.agent.compile is False
    assert typed.trainer.eval_video is False


def test_smallest_image_the_encoder_takes_passes_preflight():
    # 3 + 2 * 2 * (layers - 1): 7 for smoke's 2 conv layers (15 for the default 4); 6 is below
    preflight_command_line(["experiment=smoke", "env.image_size=7"])


# -- one key, one bad value: every choice, type and range -------------------------------------

# (the command line, fragments that its one line must contain besides the key: the bad value
# and what is valid)
VALUE_CASES = [
    ("agent.batch_size=0", [">= 1", "got 0"]),
    ("agent.batch_size=abc", [">= 1", "got 'abc'"]),
    ("agent.batch_size=1.5", [">= 1", "got 1.5"]),
    ("trainer.total_frames=-1", [">= 1", "got -1"]),
    ("trainer.total_frames=1e6", ["got 1000000.0", "write 1000000"]),
    ("env.action_repeat=0", [">= 1", "got 0"]),
    ("env.frame_stack=0", [">= 1", "got 0"]),
    ("env.image_size=0", [">= 1", "got 0"]),
    ("env.image_size=14", ["agent.encoder.num_layers=4", "need at least 15x15"]),
    ("experiment=smoke env.image_size=6", ["agent.encoder.num_layers=2", "need at least 7x7"]),
    ("env.obs_type=rgb", ["pixels, states", "'rgb'"]),
    ("env.render_quality=ultra", ["default, fast, standard", "'ultra'"]),
    ("env.camera_id=-2", [">= -1", "got -2"]),
    ("env.domain=nope", ["cartpole", "walker", "'nope'"]),
    ("env.task=spin", ["swingup", "balance", "'spin'", "env.domain=cartpole"]),
    ("seed=-1", ["[0, 4294967295]", "got -1"]),
    ("seed=4294967296", ["[0, 4294967295]", "got 4294967296"]),
    ("trainer.eval_seed_offset=4294967295", ["[0, 4294967294]", "seed=1"]),  # seed 1 + offset
    ("resume=''", ["null or a non-empty path", "got ''"]),
    ("resume=5", ["resume=5", "no such file or directory"]),  # a string to the schema: a path
    ("agent.discount=1.5", ["[0.0, 1.0]", "got 1.5"]),
    ("agent.init_temperature=0.0", ["> 0.0", "got 0.0"]),
    ("agent.latent_dim=0", [">= 1", "got 0"]),
    ("agent.hidden_dim=0", [">= 1", "got 0"]),
    ("agent.encoder.num_layers=0", [">= 1", "got 0"]),
    ("agent.encoder.num_filters=0", [">= 1", "got 0"]),
    ("agent.encoder.projection_hidden_dim=-1", [">= 0", "got -1"]),
    ("agent.encoder.state_hidden_dim=0", [">= 1", "got 0"]),
    ("agent.encoder.normalize=maybe", ["true or false", "got 'maybe'"]),
    ("agent.actor.log_std_min=3.0", ["agent.actor.log_std_max", "3.0 and 2.0"]),
    ("agent.actor.update_every=0", [">= 1", "got 0"]),
    ("agent.critic.target_tau=0.0", ["(0.0, 1.0]", "got 0.0"]),
    ("agent.critic.encoder_tau=1.5", ["(0.0, 1.0]", "got 1.5"]),
    ("agent.critic.target_update_every=0", [">= 1", "got 0"]),
    ("agent.seed_end_updates=-1", [">= 0", "got -1"]),
    ("agent.optim.critic_lr=0.0", ["(0.0, 1.0]", "got 0.0"]),
    ("agent.optim.alpha_lr=nan", ["(0.0, 1.0]", "got nan"]),
    ("agent.optim.objective_weight_decay=-1.0", [">= 0.0", "got -1.0"]),
    ("agent.optim.betas=[0.9]", ["two numbers in [0, 1)", "got [0.9]"]),
    ("agent.optim.alpha_betas=[1.0,0.999]", ["two numbers in [0, 1)", "got [1.0, 0.999]"]),
    ("agent.optim.fused=x", ["true or false", "got 'x'"]),
    ("agent.precision=fp16", ["fp32, bf16", "'fp16'"]),
    ("agent.encoder_update=joint", ["per_loss, summed, sequential", "'joint'"]),
    ("agent.channels_last=enabled", ["true or false", "got 'enabled'"]),
    ("agent.compile=fast", ["true or false", "got 'fast'"]),
    ("agent/objective=simrs", ["unknown agent/objective 'simrs'", "valid:", "simsr_basic"]),
    ("agent.objective.num_members=0", [">= 1", "got 0"]),
    ("agent.objective.num_hidden_layers=-1", [">= 0", "got -1"]),
    ("agent.objective.huber_delta=0.0", ["> 0.0", "got 0.0"]),
    ("agent.objective.dynamics_weight=-1.0", [">= 0.0", "got -1.0"]),
    ("agent.objective.log_std_min=5.0", ["agent.objective.log_std_max", "got 5.0 and"]),
    ("agent.objective.normalize_sample=x", ["true or false", "got 'x'"]),
    ("agent.objective.foo=1", ["unknown config key 'agent.objective.foo'", "num_members"]),
    ("+agent.objective.foo=1", ["unknown config key 'agent.objective.foo'", "num_members"]),
    ("env.foo=1", ["unknown config key 'env.foo'", "image_size"]),
    ("trainer.seed_steps=-1", [">= 0", "got -1"]),
    ("trainer.eval_every_frames=0", [">= 1", "got 0"]),
    ("trainer.eval_episodes=0", [">= 1", "got 0"]),
    ("trainer.eval_at_start=sometimes", ["true or false", "got 'sometimes'"]),
    ("trainer.eval_video=often", ["true or false", "got 'often'"]),
    ("trainer.log_every_updates=0", [">= 1", "got 0"]),
    (
        "agent.batch_size=2 trainer.replay_capacity=3",
        ["trainer.replay_capacity must be >= 4", "env.frame_stack=3", "got 3"],
    ),
    ("trainer.checkpoint_every_frames=0", [">= 1", "got 0"]),
    ("trainer.keep_checkpoints=0", [">= 1", "got 0"]),
    ("trainer.accelerator=tpu9", ["cpu, gpu", "'tpu9'"]),
    ("trainer.devices=2", ["equal to 1", "got 2"]),
    ("trainer.num_threads=0", ["null or an integer >= 1", "got 0"]),
    ("trainer.progress_bar=maybe", ["true or false", "got 'maybe'"]),
    ("seed=${nope}", ["seed:", "nope"]),  # an interpolation that does not resolve
    ("agent.batch_size=???", ["missing"]),  # a value left unset
    ("~agent.batch_size", ["deletion"]),  # a schema key deleted
    # a '+' key that no schema knows, with the nearest valid name
    ("+agent.batchsize=64", ["unknown config key 'agent.batchsize'", "did you mean 'agent.batch_size'"]),
    # an action repeat longer than an episode (1000 frames)
    ("experiment=smoke env.action_repeat=5000", ["<= 1000", "got 5000", "cartpole_swingup"]),
    # a replay buffer smaller than one batch
    (
        "trainer.replay_capacity=100",
        ["trainer.replay_capacity must be >= 128", "agent.batch_size=128", "got 100"],
    ),
    ("experiment=smoke trainer.replay_capacity=31", ["must be >= 32", "agent.batch_size=32"]),
    # further cases: every '+' and group form of an unknown key, and other mistyped values
    ("+env.foo=1", ["unknown config key 'env.foo'", "image_size"]),
    ("+nope=1", ["unknown config key 'nope'", "at the top level", "seed"]),
    ("+agent.encoder.nope=1", ["unknown config key 'agent.encoder.nope'", "num_layers"]),
    ("hydra.nope=1", ["unknown config key 'hydra.nope'", "run, sweep"]),
    (
        "agent/objective=simsr_basic agent.objective.num_members=2",
        ["unknown config key 'agent.objective.num_members'", "huber_delta"],
    ),
    ("agent.objective.simsr_weight=-1", [">= 0.0", "got -1"]),
    ("agent.objective.reward_scale=-1", [">= 0.0", "got -1"]),
    ("agent.batch_size=true", [">= 1", "got True"]),
    ("seed=1.0", ["got 1.0", "write 1"]),
    ("trainer.total_frames=inf", [">= 1", "got inf"]),
    ("agent.discount=-0.1", ["[0.0, 1.0]", "got -0.1"]),
    ("agent.optim.betas=[0.9,abc]", ["'abc'", "Float"]),
    ("agent.batch_size=null", ["an integer >= 1", "got None"]),  # a null where none may be
    ("env.obs_type=null", ["pixels, states", "got None"]),
    # A list key given a scalar: today "must be a number, got 'Invalid value assigned: ...'".
    ("agent.optim.betas=x", ["two numbers", "'x'"]),
    # The objective group written as a key: today a "run_name: ConfigTypeError raised while
    # resolving interpolation ..." line that names neither the key nor how to choose one.
    ("agent.objective=simsr_basic", ["agent/objective=simsr_basic"]),
    # An objective renamed, not chosen: today accepted, and SimSR trains into .../dbc/seed1.
    # The old suite refused it ("... choose one with agent/objective=NAME").
    ("agent.objective.name=dbc", ["'dbc'", "agent/objective="]),
]


def _key(argv: str) -> str:
    return argv.split()[-1].split("=")[0].lstrip("+~")


@pytest.mark.parametrize("argv,fragments", VALUE_CASES, ids=[a for a, _ in VALUE_CASES])
def test_bad_value_is_one_line(argv, fragments):
    message = refused(*argv.split())
    assert _key(argv) in message, message
    for fragment in fragments:
        assert fragment in message, message


def test_gpu_accelerator_without_a_gpu():
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    assert_refused(["trainer.accelerator=gpu"], ["trainer.accelerator=gpu", "cpu, auto"])


# -- the command line: groups, syntax, sweeps, flags ------------------------------------------

COMMAND_CASES = [
    (["experiment=nope"], ["unknown experiment 'nope'", "finger_spin", "walker_walk"]),
    (["agent/objective=nope"], ["unknown agent/objective 'nope'", "valid:", "simsr_basic"]),
    (["env=nope"], ["unknown env 'nope'", "dmc"]),
    (["agent.nope=1"], ["unknown config key 'agent.nope'", "batch_size"]),
    (["nope=1"], ["unknown config key 'nope'", "at the top level", "seed"]),
    (["agent.encoder.nope=1"], ["'agent.encoder.nope'", "num_layers"]),
    (["agent/nope=x"], ["unknown config group 'agent/nope'", "agent/objective"]),
    (["agent.batch_size=["], ["cannot parse override 'agent.batch_size=['"]),
    (["seed=1,2"], ["seed=1,2", "--multirun"]),
    (["--nope"], ["unrecognized argument --nope"]),
    # Hydra's own refusal is three lines and exit 1: "Additional config directory
    # '/nonexistent/conf' not found", a blank line, the HYDRA_FULL_ERROR hint.
    (["--config-dir", "/nonexistent/conf"], ["/nonexistent/conf", "not found"]),
    (["agent.batch_size=abc"], ["agent.batch_size must be an integer >= 1, got 'abc'"]),
    (["trainer.total_frames=-5"], ["trainer.total_frames must be an integer >= 1, got -5"]),
    (["experiment=finger_spin", "env.task=nope"], ["env.task='nope'", "spin, turn_easy"]),
    (["env.image_size=4096"], ["env.image_size must be <= 480", "4096"]),  # make_env's check
    (["env.camera_id=7"], ["env.camera_id must be an integer in [-1, 1]", "got 7"]),
    (["-m", "seed=1,2", "agent.batch_size=128,0"], ["agent.batch_size", "got 0"]),
    (
        ["-m", "hydra/launcher=basic", "seed=1,2", "agent.batch_size=128,0", "experiment=smoke"],
        ["agent.batch_size", "got 0"],
    ),
    (["-m", "hydra/launcher=nope", "seed=1,2"], ["unknown hydra/launcher 'nope'", "basic"]),
    (["-m", "experiment=smoke,nope"], ["unknown experiment 'nope'", "smoke"]),
    (["-m", "seed=range(1,3)", "agent.batch_size=0"], ["agent.batch_size", "got 0"]),
    (["-cn", "other"], ["--config-name", "experiment=NAME"]),
    # Hydra itself fails on these with a Python traceback (it cannot merge into the sweeper's
    # null params); sweeps are given as key=a,b with -m, or in a config file.
    (["-m", "hydra.sweeper.params={seed:'1,2'}"], ["hydra.sweeper.params"]),
    (["-m", "+hydra.sweeper.params.seed=1,2"], ["hydra.sweeper.params"]),
]


@pytest.mark.parametrize("argv,fragments", COMMAND_CASES, ids=[" ".join(a) for a, _ in COMMAND_CASES])
def test_command_line_error_is_one_line(argv, fragments):
    assert_refused(argv, fragments)


def test_sweep_is_refused_at_the_job_that_is_bad(monkeypatch):
    """Each job is composed and preflighted in the basic sweeper's order: the first passes."""
    seen = []
    real = cli.preflight

    def recording(cfg, *args, **kwargs):
        seen.append((cfg.seed, cfg.agent.batch_size))
        return real(cfg, *args, **kwargs)

    monkeypatch.setattr(cli, "preflight", recording)
    assert_refused(
        ["-m", "seed=1,2", "agent.batch_size=128,0", "experiment=smoke"],
        ["agent.batch_size must be an integer >= 1, got 0"],
    )
    assert seen == [(1, 128), (1, 0)]


@pytest.mark.parametrize("launcher", [[], ["hydra/launcher=basic"]], ids=["default", "basic"])
def test_valid_sweep_passes(launcher):
    preflight_command_line(["-m", *launcher, "seed=1,2", "experiment=smoke"])


def _sweep_experiment(tmp_path: Path, values: str) -> list[str]:
    """An experiment, on an added search path, whose file sweeps agent.batch_size."""
    (tmp_path / "experiment").mkdir()
    (tmp_path / "experiment" / "swept.yaml").write_text(
        "# @package _global_\ndefaults:\n  - smoke\n"
        f"hydra:\n  sweeper:\n    params:\n      agent.batch_size: {values}\n"
    )
    return [f"hydra.searchpath=[file://{tmp_path}]", "experiment=swept"]


def test_sweep_in_a_config_file_is_preflighted(tmp_path):
    assert_refused(
        ["-m", *_sweep_experiment(tmp_path, "32,0")], ["agent.batch_size must be an integer >= 1, got 0"]
    )


def test_command_line_value_replaces_a_config_files_sweep(tmp_path):
    """As in Hydra's basic sweeper, ``agent.batch_size=16`` on the command line replaces the
    file's ``agent.batch_size: 32,0``: one job, batch 16, valid. (Today the file's values are
    composed after the command line's, so 0 is checked and refused, and a bad command-line
    value over a valid file sweep, below, is let through to Hydra.)"""
    preflight_command_line(["-m", *_sweep_experiment(tmp_path, "32,0"), "agent.batch_size=16"])


def test_bad_command_line_value_over_a_config_files_sweep(tmp_path):
    assert_refused(
        ["-m", *_sweep_experiment(tmp_path, "32,64"), "agent.batch_size=0"],
        ["agent.batch_size must be an integer >= 1, got 0"],
    )


# a run or sweep directory that is, or lies below, an existing file
@pytest.mark.parametrize(
    "argv,key",
    [
        (["hydra.run.dir={file}"], "hydra.run.dir"),
        (["hydra.run.dir={file}/run"], "hydra.run.dir"),
        (["-m", "hydra.sweep.dir={file}", "seed=1,2", "experiment=smoke"], "hydra.sweep.dir"),
        (["-m", "hydra.sweep.dir={file}/sweep", "seed=1,2", "experiment=smoke"], "hydra.sweep.dir"),
    ],
    ids=["run_dir_is_a_file", "run_dir_below_a_file", "sweep_dir_is_a_file", "sweep_dir_below_a_file"],
)
def test_run_directory_that_cannot_be_one(tmp_path, argv, key):
    file = tmp_path / "a_file"
    file.write_text("not a directory\n")
    assert_refused(
        [a.replace("{file}", str(file)) for a in argv],
        [f"{key}=", str(file), "existing file, not a directory"],
    )
    assert file.read_text() == "not a directory\n" and sorted(tmp_path.iterdir()) == [file]


@pytest.mark.parametrize("argv", [["--help"], ["--hydra-help"], ["--cfg", "job"], ["--info", "config"]])
def test_commands_that_run_nothing_are_left_to_hydra(argv):
    preflight_command_line([*argv, "agent.batch_size=0"])  # no job: nothing to refuse


@pytest.mark.parametrize(
    "argv,raised",
    [
        (["experiment=nope"], "MissingConfigException"),
        (["agent.nope=1"], "ConfigCompositionException"),
    ],
)
def test_hydra_full_error_keeps_hydras_exception(monkeypatch, argv, raised):
    from hydra.errors import HydraException

    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(HydraException) as info:
        preflight_command_line(argv)
    assert type(info.value).__name__ == raised


def test_render_errors_are_simsr_errors():
    assert issubclass(RenderingError, SimSRError) and issubclass(ConfigError, SimSRError)


# -- round 3 of docs/faults.md: a traceback, a left directory or a silent acceptance --------

LONG = "x" * 300  # longer than a file name may be (255 bytes here)
OBJECTIVES = sorted(p.stem for p in (REPO / "conf" / "agent" / "objective").glob("*.yaml"))

ROUND_3_CASES = [
    # 1: joblib's traceback (and a multirun.yaml) before
    (
        ["-m", "+sweep=smoke", "hydra/launcher=local", "hydra.launcher.n_jobs=0"],
        ["hydra.launcher.n_jobs", "got 0"],
    ),
    # 5, 6: "OSError: File name too long" before
    ([f"run_name={LONG}"], ["hydra.run.dir=", "is 300 bytes long", "at most 255 per name"]),
    ([f"hydra.run.dir=runs/{LONG}"], ["hydra.run.dir=", "is 300 bytes long", "at most 255 per name"]),
    # 7: Hydra's FileNotFoundError before
    (
        ["hydra.run.dir=/proc/simsr_run"],
        ["hydra.run.dir=/proc/simsr_run", "cannot create a directory in /proc"],
    ),
    # 13: the source was ignored
    (
        ["env.background_source=generated"],
        ["env.background_source=generated", "only with env.background=video"],
    ),
    # 15: a sweep of no job exited 0
    (["-m", "experiment=smoke", "seed=range(1,1)"], ["seed=range(1,1) gives no value", "no job"]),
    # 21: a whole run written into the top of runs/
    (["run_name="], ["run_name must be a relative path", "got ''"]),
    (["run_name=../elsewhere"], ["run_name must be a relative path", "'../elsewhere'"]),
    # 2: a glob over a key that is no config group
    (["-m", "experiment=smoke", "seed=glob(*)"], ["seed=glob(*) gives no value", "no job"]),
]


@pytest.mark.parametrize("argv,fragments", ROUND_3_CASES, ids=[" ".join(a)[:60] for a, _ in ROUND_3_CASES])
def test_round_3_cases_are_refused_in_one_line(argv, fragments):
    assert_refused(argv, fragments)


def test_a_glob_over_the_objectives_expands_to_one_job_each():
    """Case 2: ``agent/objective=glob(...)`` raised HydraException from the sweep expansion."""
    jobs = preflight_command_line(
        ["-m", "experiment=smoke", "env.obs_type=states", "agent/objective=glob(*,exclude=curl)"]
    )
    assert [label for label, _ in jobs] == [f"agent/objective={o}" for o in OBJECTIVES if o != "curl"]


def test_a_directory_that_is_not_a_run_is_refused(tmp_path):
    """Case 22: a run was written into any existing non-empty directory."""
    (tmp_path / "thesis.tex").write_text("\\documentclass{article}\n")
    assert_refused([f"hydra.run.dir={tmp_path}"], [f"hydra.run.dir={tmp_path}", "not a run's"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis.tex"]


def test_a_run_whose_eval_csv_is_a_directory_is_refused(tmp_path):
    """Case 4: IsADirectoryError, after .hydra/, provenance.json and status.json were rewritten."""
    (tmp_path / ".hydra").mkdir()
    (tmp_path / "eval.csv").mkdir()
    assert_refused([f"hydra.run.dir={tmp_path}"], [f"{tmp_path / 'eval.csv'} is not a file"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hydra", "eval.csv"]


# -- python -m simsr.train, for real ----------------------------------------------------------


def _snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root``: a file's bytes, None for a folder (an empty new one counts)."""
    return {
        str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))
    }


def _setup(root: Path) -> dict[str, str]:
    """What each process finds in its directory; returns the placeholders' paths."""
    old = root / "existing"  # a run directory as an earlier run left it
    (old / ".hydra").mkdir(parents=True)
    (old / ".hydra" / "config.yaml").write_text("seed: 1\n")
    (old / ".hydra" / "overrides.yaml").write_text("[]\n")
    (old / "train.log").write_text("[INFO] - an earlier run\n")
    (old / "checkpoints" / "replay").mkdir(parents=True)
    (old / "checkpoints" / "ckpt-000050000.pt").write_bytes(os.urandom(256))  # damaged
    (root / "a_file").write_text("not a directory\n")
    (root / "empty.pt").write_bytes(b"")
    (root / "text.pt").write_text("not a checkpoint\n")
    (root / "no_checkpoints").mkdir()
    (root / "no_checkpoints" / "notes.txt").write_text("a directory without checkpoints\n")
    return {
        "{old}": str(old),
        "{new}": str(root / "new"),
        "{file}": str(root / "a_file"),
        "{root}": str(root),
    }


# name: (command line, extra environment, fragments of the one line; None: exit 0 instead).
# "{old}" is an existing run directory (with a damaged checkpoint), "{new}" a path that must
# not come into being, "{file}" an existing plain file, "{root}" the case's own directory.
SUBPROCESS_CASES = {
    "unknown_experiment_existing": (
        ["hydra.run.dir={old}", "experiment=nope"],
        {},
        ["unknown experiment 'nope'", "finger_spin"],
    ),
    "batch_size_0": (
        ["hydra.run.dir={new}", "agent.batch_size=0"],
        {},
        ["agent.batch_size must be an integer >= 1, got 0"],
    ),
    "batch_size_0_existing": (
        ["hydra.run.dir={old}", "agent.batch_size=0"],
        {},
        ["agent.batch_size must be an integer >= 1, got 0"],
    ),
    "damaged_checkpoint_existing": (
        ["hydra.run.dir={old}"],
        {},
        ["ckpt-000050000.pt is truncated or corrupted"],
    ),
    "sweep_point": (
        ["-m", "hydra.sweep.dir={new}", "seed=1,2", "agent.batch_size=128,0"],
        {},
        ["agent.batch_size must be an integer >= 1, got 0"],
    ),
    "sweep_point_existing": (
        ["-m", "hydra.sweep.dir={old}", "seed=1,2", "agent.batch_size=128,0", "experiment=smoke"],
        {},
        ["agent.batch_size must be an integer >= 1, got 0"],
    ),
    "sweep_point_basic_launcher": (
        [
            "-m",
            "hydra/launcher=basic",
            "hydra.sweep.dir={new}",
            "seed=1,2",
            "agent.batch_size=128,0",
            "experiment=smoke",
        ],
        {},
        ["agent.batch_size must be an integer >= 1, got 0"],
    ),
    "gl_disabled": (["hydra.run.dir={new}"], {"MUJOCO_GL": "disable"}, ["MUJOCO_GL='disable'", *GL_PACKAGES]),
    # a resume= that cannot be resumed from
    "resume_no_such_path": (
        ["hydra.run.dir={new}", "resume={root}/nothing.pt"],
        {},
        ["resume=", "nothing.pt", "no such file or directory"],
    ),
    "resume_empty_file": (
        ["hydra.run.dir={new}", "resume={root}/empty.pt"],
        {},
        ["empty.pt is truncated or corrupted"],
    ),
    "resume_text_file": (
        ["hydra.run.dir={new}", "resume={root}/text.pt"],
        {},
        ["text.pt is truncated or corrupted"],
    ),
    "resume_directory_without_checkpoints": (
        ["hydra.run.dir={new}", "resume={root}/no_checkpoints"],
        {},
        ["resume=", "no_checkpoints", "no checkpoint (ckpt-*.pt)"],
    ),
    # a replay buffer larger than the machine's memory
    "replay_capacity_too_large": (
        ["hydra.run.dir={new}", "trainer.replay_capacity=100000000"],
        {},
        ["trainer.replay_capacity=100000000", "GiB for the replay buffer", "GiB available"],
    ),
    # a run or sweep directory that is, or lies below, an existing file
    "run_dir_is_a_file": (["hydra.run.dir={file}"], {}, ["hydra.run.dir=", "existing file"]),
    "run_dir_below_a_file": (["hydra.run.dir={file}/run"], {}, ["hydra.run.dir=", "existing file"]),
    "sweep_dir_is_a_file": (
        ["-m", "hydra.sweep.dir={file}", "seed=1,2", "experiment=smoke"],
        {},
        ["hydra.sweep.dir=", "existing file"],
    ),
    # round 3, case 1: joblib's traceback, after Hydra wrote multirun.yaml
    "joblib_no_workers": (
        ["-m", "+sweep=smoke", "hydra/launcher=local", "hydra.launcher.n_jobs=0", "hydra.sweep.dir={new}"],
        {},
        ["hydra.launcher.n_jobs", "got 0"],
    ),
    # no job, no preflight: Hydra prints and exits 0, whatever the overrides' values
    "help": (["--help", "hydra.run.dir={new}", "agent.batch_size=0"], {}, None),
    "cfg_job": (["--cfg", "job", "hydra.run.dir={new}", "agent.batch_size=0"], {}, None),
}


class _Runs(dict):
    """name -> (CompletedProcess, root, snapshot of root before, new path); each process is
    waited for on first access, so that they run while the in-process tests above do."""

    def __missing__(self, name):
        proc, root, before, new = self.started[name]
        out, err = proc.communicate(timeout=300)
        self[name] = (subprocess.CompletedProcess(proc.args, proc.returncode, out, err), root, before, new)
        return self[name]


@pytest.fixture(scope="module", autouse=True)
def cli_runs(tmp_path_factory):
    """Every case started at once, before the first test of this module."""
    runs = _Runs()
    runs.started = {}
    for name, (argv, extra_env, _) in SUBPROCESS_CASES.items():
        root = tmp_path_factory.mktemp(name)
        paths = _setup(root)
        for placeholder, path in paths.items():
            argv = [a.replace(placeholder, path) for a in argv]
        env = {**os.environ, "HYDRA_FULL_ERROR": "0", "OMP_NUM_THREADS": "1", **extra_env}
        proc = subprocess.Popen(
            [sys.executable, "-m", "simsr.train", *argv],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        runs.started[name] = (proc, root, _snapshot(root), Path(paths["{new}"]))
    yield runs
    for proc, *_ in runs.started.values():
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _logging_line(line: str) -> bool:  # absl / dm_control / PyOpenGL chatter, if any
    return "[absl]" in line or line.startswith(("INFO:", "WARNING:absl", "I0", "W0"))


def test_every_case_names_the_directory_it_checks():
    """A case whose run (or sweep) directory is none of these would check nothing on disk."""
    for name, (argv, _, _) in SUBPROCESS_CASES.items():
        multirun = "-m" in argv
        key = "hydra.sweep.dir=" if multirun else "hydra.run.dir="
        named = [a[len(key) :] for a in argv if a.startswith(key)]
        assert len(named) == 1 and named[0].split("/")[0] in ("{old}", "{new}", "{file}"), name
    cfg = compose(["hydra.run.dir=/x/new", "hydra.sweep.dir=/x/sweep"], return_hydra_config=True)
    assert (cfg.hydra.run.dir, cfg.hydra.sweep.dir) == ("/x/new", "/x/sweep")


@pytest.mark.parametrize("name", list(SUBPROCESS_CASES))
def test_python_m_simsr_train_refuses_in_one_line(cli_runs, name):
    result, root, before, new = cli_runs[name]
    fragments = SUBPROCESS_CASES[name][2]
    lines = [line for line in result.stderr.splitlines() if line.strip() and not _logging_line(line)]
    if fragments is None:  # a command that runs no job
        assert result.returncode == 0, (result.returncode, result.stderr[-3000:])
        assert result.stdout.strip() and not lines, result.stderr[-3000:]
        if "--cfg" in result.args:
            assert "batch_size: 0" in result.stdout  # printed, not preflighted
    else:
        assert result.returncode == 2, (result.returncode, result.stderr[-3000:])
        assert len(lines) == 1, result.stderr[-3000:]
        assert lines[0].startswith("simsr: error: ")
        assert_one_line(lines[0])
        for fragment in fragments:
            assert fragment in lines[0], lines[0]
        assert result.stdout == ""
    assert not new.exists()  # no run (or sweep) directory created, not even an empty one
    assert _snapshot(root) == before  # the earlier run, the file: byte for byte, nothing added
