"""Bad input is refused before anything is built or written.

``validate(cfg)`` checks every choice and range of ``conf/`` (types included: an override
``agent.batch_size=abc`` reaches the config as a string) and raises a one-line
:class:`~simsr.errors.ConfigError` naming the key, the bad value and what is valid.
``simsr.cli`` runs it on every job of a command line before Hydra starts.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Sequence
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from simsr.errors import ConfigError

# Choices the code below conf/ accepts (agent.py, envs/, Lightning).
PRECISIONS = ("fp32", "bf16")  # agent.autocast
ENCODER_UPDATES = ("per_loss", "summed", "sequential")  # agent.encoder_update
ACCELERATORS = ("cpu", "gpu", "cuda", "mps", "auto")  # Lightning names for one device
MAX_SEED = 2**32 - 1  # dm_control task RNG (numpy RandomState)
_ABSENT = object()


# ----------------------------------------------------------------------------- validate

class _Checks:
    """Typed reads of config keys by dotted path; each failure is one ConfigError line."""

    def __init__(self, cfg: DictConfig):
        self.cfg = cfg

    def get(self, path: str, required: bool = True) -> Any:
        try:
            value = OmegaConf.select(self.cfg, path, default=_ABSENT, throw_on_missing=True)
        except OmegaConfBaseException as exc:  # interpolation that does not resolve, '???'
            raise ConfigError(f"{path}: {_first_line(exc)}") from None
        if value is _ABSENT and required:
            raise ConfigError(f"config key {path} is missing (it is in conf/; was it deleted with ~{path}?)")
        return value

    def integer(self, path: str, lo: int | None = None, hi: int | None = None,
                none_ok: bool = False, required: bool = True) -> int | None:
        value = self.get(path, required)
        if value is _ABSENT or (value is None and none_ok):
            return None
        if not _is_int(value) or (lo is not None and value < lo) or (hi is not None and value > hi):
            want = "null or an integer" if none_ok else "an integer"
            raise ConfigError(f"{path} must be {want} {_range(lo, hi)}, got {_show(value)}{_int_hint(value)}")
        return int(value)

    def number(self, path: str, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, hi_open: bool = False) -> float:
        value = self.get(path)
        if not _is_number(value) or not _in(value, lo, hi, lo_open, hi_open):
            raise ConfigError(
                f"{path} must be a number {_interval(lo, hi, lo_open, hi_open)}, got {_show(value)}"
            )
        return float(value)

    def boolean(self, path: str, required: bool = True) -> bool | None:
        value = self.get(path, required)
        if value is _ABSENT:
            return None
        if not isinstance(value, bool):
            raise ConfigError(f"{path} must be true or false, got {_show(value)}")
        return value

    def choice(self, path: str, choices: Sequence[str]) -> str:
        value = self.get(path)
        if value not in choices:
            raise ConfigError(f"{path} must be one of {', '.join(choices)}; got {_show(value)}")
        return value

    def betas(self, path: str) -> None:
        value = self.get(path)
        ok = isinstance(value, (list, tuple, ListConfig)) and len(value) == 2 and all(
            _is_number(b) and 0.0 <= b < 1.0 for b in value
        )
        if not ok:
            raise ConfigError(f"{path} must be two numbers in [0, 1), like [0.9, 0.999]; got {_show(value)}")

    def text(self, path: str, none_ok: bool = False) -> str | None:
        value = self.get(path)
        if (value is None and none_ok) or (isinstance(value, str) and value):
            return value
        want = "null or a non-empty string" if none_ok else "a non-empty string"
        raise ConfigError(f"{path} must be {want}, got {_show(value)}")


def validate(cfg: DictConfig) -> None:
    """Raise a one-line ConfigError for the first unknown choice or out-of-range value.

    ``cfg`` is the task config as ``@hydra.main`` receives it (a ``hydra`` node, if present,
    is ignored). Nothing is built: this imports dm_control (the task list) and torch (the
    objective registry, the encoder's size rule) but creates no env, net or file.
    """
    c = _Checks(cfg)

    # -- top level
    seed = c.integer("seed", 0, MAX_SEED)
    c.text("resume", none_ok=True)
    c.text("experiment_name")
    c.text("run_name")

    # -- env
    obs_type = c.choice("env.obs_type", _env_const("OBS_TYPES"))
    c.integer("env.action_repeat", 1)
    frame_stack = c.integer("env.frame_stack", 1)
    image_size = c.integer("env.image_size", 1)
    c.integer("env.camera_id", -1, none_ok=True)
    c.choice("env.render_quality", _env_const("RENDER_QUALITIES"))
    _check_env_keys(c)

    # -- agent
    c.integer("agent.batch_size", 1)
    c.number("agent.discount", 0.0, 1.0)
    c.number("agent.init_temperature", 0.0, lo_open=True)
    c.integer("agent.latent_dim", 1)
    c.integer("agent.hidden_dim", 1)
    num_layers = c.integer("agent.encoder.num_layers", 1)
    c.integer("agent.encoder.num_filters", 1)
    c.integer("agent.encoder.projection_hidden_dim", 0)
    c.boolean("agent.encoder.normalize")
    c.integer("agent.encoder.state_hidden_dim", 1)
    _check_log_std(c, "agent.actor")
    c.integer("agent.actor.update_every", 1)
    c.number("agent.critic.target_tau", 0.0, 1.0, lo_open=True)
    c.number("agent.critic.encoder_tau", 0.0, 1.0, lo_open=True)
    c.integer("agent.critic.target_update_every", 1)
    for lr in ("critic_lr", "encoder_lr", "actor_lr", "objective_lr", "alpha_lr"):
        c.number(f"agent.optim.{lr}", 0.0, lo_open=True)
    c.number("agent.optim.objective_weight_decay", 0.0)
    c.betas("agent.optim.betas")
    c.betas("agent.optim.alpha_betas")
    c.boolean("agent.optim.fused")
    c.choice("agent.precision", PRECISIONS)
    c.choice("agent.encoder_update", ENCODER_UPDATES)
    c.boolean("agent.channels_last")
    c.boolean("agent.compile")
    _check_objective(c)

    # -- trainer
    c.integer("trainer.total_frames", 1)
    c.integer("trainer.seed_steps", 0)
    c.integer("trainer.eval_every_frames", 1)
    c.integer("trainer.eval_episodes", 1)
    c.boolean("trainer.eval_at_start")
    c.integer("trainer.eval_seed_offset", 0, MAX_SEED - seed)
    c.boolean("trainer.eval_video")
    c.integer("trainer.log_every_updates", 1)
    capacity = c.integer("trainer.replay_capacity", 1)
    c.integer("trainer.checkpoint_every_frames", 1, required=False)
    c.integer("trainer.keep_checkpoints", 1, required=False)
    accelerator = c.choice("trainer.accelerator", ACCELERATORS)
    if c.get("trainer.devices") != 1 or not _is_int(c.get("trainer.devices")):
        raise ConfigError(f"trainer.devices must be 1 (the collector, replay buffer and agent "
                          f"share one process), got {_show(c.get('trainer.devices'))}")
    c.integer("trainer.num_threads", 1, none_ok=True)
    c.boolean("trainer.deterministic", required=False)
    c.boolean("trainer.progress_bar")

    # -- across groups
    stack = frame_stack if obs_type == "pixels" else 1  # states are not stacked
    if capacity < stack + 1:
        raise ConfigError(
            f"trainer.replay_capacity must be >= {stack + 1} (frame stack + 1) for "
            f"env.obs_type={obs_type} env.frame_stack={frame_stack}, got {capacity}"
        )
    if obs_type == "pixels":
        from simsr.nn.encoder import min_image_size  # noqa: PLC0415 (imports torch)

        need = min_image_size(num_layers)
        if image_size < need:
            raise ConfigError(
                f"env.image_size={image_size} is too small for agent.encoder.num_layers="
                f"{num_layers} (3x3 convs, stride 2 then 1): need env.image_size >= {need}"
            )
    if accelerator in ("gpu", "cuda"):
        import torch  # noqa: PLC0415

        if not torch.cuda.is_available():
            raise ConfigError(
                f"trainer.accelerator={accelerator} but torch sees no CUDA GPU here; "
                f"valid on this machine: cpu, auto"
            )
    _check_task(c)  # last: imports dm_control (and with it the GL backend)


def _env_const(name: str) -> tuple[str, ...]:
    from simsr import envs  # noqa: PLC0415 (light: dm_control is imported lazily)

    return tuple(getattr(envs, name))


def _check_env_keys(c: _Checks) -> None:
    from simsr.envs import make_env  # noqa: PLC0415

    env = c.get("env")
    valid = [p for p in inspect.signature(make_env).parameters if p != "seed"]
    unknown = [k for k in env if k not in valid]
    if unknown:
        raise ConfigError(f"unknown env option(s) {', '.join(f'env.{k}' for k in unknown)}; "
                          f"valid: {', '.join(valid)}")


def _check_log_std(c: _Checks, node: str) -> None:
    low = c.number(f"{node}.log_std_min")
    high = c.number(f"{node}.log_std_max")
    if not low < high:
        raise ConfigError(f"{node}.log_std_min must be < {node}.log_std_max, got {low} and {high}")


# Ranges of objective options, by option name (an objective without an option skips it;
# options without a rule here are left to the objective's own constructor).
_OBJECTIVE_INTS = {"num_members": (1, None), "hidden_dim": (1, None), "num_hidden_layers": (0, None)}
_OBJECTIVE_NUMBERS = {  # (lo, hi, lo_open)
    "huber_delta": (0.0, None, True), "simsr_weight": (0.0, None, False),
    "dynamics_weight": (0.0, None, False), "reward_scale": (0.0, None, False),
}
_OBJECTIVE_BOOLS = ("normalize_sample", "shared_trunk", "dynamics_trains_encoder")


def _check_objective(c: _Checks) -> None:
    from simsr.objectives import OBJECTIVES  # noqa: PLC0415 (imports torch)

    name = c.get("agent.objective.name")
    if name not in OBJECTIVES:
        raise ConfigError(
            f"unknown objective agent.objective.name={_show(name)}; valid: "
            f"{', '.join(sorted(OBJECTIVES))} (choose one with agent/objective=NAME)"
        )
    params = inspect.signature(OBJECTIVES[name]).parameters
    accepted = [p for p in params if p not in ("self", "latent_dim", "action_dim", "gamma")]
    options = [k for k in c.get("agent.objective") if k != "name"]
    unknown = [k for k in options if k not in accepted]
    if unknown:
        raise ConfigError(
            f"objective {name!r} has no option(s) {', '.join(f'agent.objective.{k}' for k in unknown)}; "
            f"valid: {', '.join(accepted)}"
        )
    for key in options:
        path = f"agent.objective.{key}"
        if key in _OBJECTIVE_INTS:
            c.integer(path, *_OBJECTIVE_INTS[key])
        elif key in _OBJECTIVE_NUMBERS:
            lo, hi, lo_open = _OBJECTIVE_NUMBERS[key]
            c.number(path, lo, hi, lo_open=lo_open)
        elif key in _OBJECTIVE_BOOLS:
            c.boolean(path)
    if "log_std_min" in options and "log_std_max" in options:
        _check_log_std(c, "agent.objective")


def _check_task(c: _Checks) -> None:
    from simsr.envs.dmc import check_task  # noqa: PLC0415

    check_task(c.get("env.domain"), c.get("env.task"), "env.domain", "env.task")


# -- formatting helpers

def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _in(value: float, lo, hi, lo_open: bool, hi_open: bool) -> bool:
    if lo is not None and (value < lo or (lo_open and value == lo)):
        return False
    return not (hi is not None and (value > hi or (hi_open and value == hi)))


def _range(lo: int | None, hi: int | None) -> str:
    if lo is not None and hi is not None:
        return f"in [{lo}, {hi}]" if hi > lo else f"equal to {lo}"
    if lo is not None:
        return f">= {lo}"
    return f"<= {hi}" if hi is not None else ""


def _interval(lo, hi, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi}"
    return "(finite)"


def _int_hint(value: Any) -> str:
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return f" (a float: write {int(value)})"
    return ""


def _show(value: Any) -> str:
    if isinstance(value, (DictConfig, ListConfig)):
        value = OmegaConf.to_container(value, resolve=False)
    return repr(value)


def _first_line(exc: BaseException) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__
