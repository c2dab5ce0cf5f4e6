"""The config schema: one dataclass per group, registered in Hydra's ConfigStore.

``conf/*.yaml`` hold the values and their comments; these classes hold the types, choices and
ranges. While composing, Hydra and OmegaConf refuse a wrong type, an unknown key (``+`` ones
included) and an unknown choice; :func:`check` then applies the ranges (field metadata) and the
rules that span groups, each written once, here. An objective's schema lives beside it in
``simsr.objectives`` and is stored under ``schema/objective/<name>`` when Hydra imports them
(``hydra_plugins/simsr_objectives``, before any composition): this module never imports them.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from simsr.envs.backgrounds import BACKGROUNDS
from simsr.envs.backgrounds.generated import GENERATED
from simsr.envs.dmc import OBS_TYPES
from simsr.envs.rendering import RENDER_QUALITIES
from simsr.errors import ConfigError

CONFIG_DIR = Path(__file__).resolve().parents[2] / "conf"
MAX_SEED = 2**32 - 1  # dm_control's task RNG (numpy RandomState)


def rule(ge=None, gt=None, le=None, finite: bool = True) -> Any:
    """A field whose value YAML sets (MISSING here) and must lie in the given range. Every
    float of the schema must be finite (nan and +-inf refused) unless its field says
    ``finite=False``; every integer at most ``INT_LIMIT`` unless its field sets ``le``."""
    return field(default=MISSING, metadata={"ge": ge, "gt": gt, "le": le, "finite": finite})


# No count, size or interval of a run comes near it, and torch takes some (set_num_threads,
# layer widths) as 32-bit C ints: a larger value is a typo, refused before it overflows there.
INT_LIMIT = 2**31 - 1
FLOAT32_MAX = 3.4028234663852886e38  # the float32 every value becomes in torch
# A log standard deviation (the actor's, a dynamics model's): exp() of it, and of twice it
# (a variance), stays a finite, normal float32 (and bfloat16) in this range.
LOG_STD_RANGE = (-20.0, 20.0)


def choices(name: str, *values: str) -> type[Enum]:
    """A str-valued Enum: OmegaConf refuses any other value, naming the valid ones."""
    return Enum(name, {value: value for value in values}, type=str)


ObsType = choices("ObsType", *OBS_TYPES)
RenderQuality = choices("RenderQuality", *RENDER_QUALITIES)
Background = choices("Background", *BACKGROUNDS)
Precision = choices("Precision", "fp32", "bf16", "bf16_nograd")
EncoderUpdate = choices("EncoderUpdate", "per_loss", "summed", "sequential")
Augment = choices("Augment", "none", "shift")
Accelerator = choices("Accelerator", "cpu", "gpu", "cuda", "mps", "auto")  # Lightning's names
MatmulPrecision = choices("MatmulPrecision", "highest", "high", "medium")  # torch's names


@dataclass
class EnvConfig:
    domain: str = MISSING
    task: str = MISSING
    obs_type: ObsType = MISSING
    action_repeat: int = rule(ge=1)
    frame_stack: int = rule(ge=1)
    image_size: int = rule(ge=1)
    camera_id: int | None = rule(ge=-1)
    render_quality: RenderQuality = MISSING
    background: Background = MISSING
    background_source: str | None = None  # a directory of video files, or "generated"
    background_eval_source: str | None = None  # null: the other half of background_source
    background_grayscale: bool = MISSING


@dataclass
class EncoderConfig:
    num_layers: int = rule(ge=1)
    num_filters: int = rule(ge=1)
    projection_hidden_dim: int = rule(ge=0)
    normalize: bool = MISSING
    layer_norm: bool = MISSING
    tanh: bool = MISSING
    state_hidden_dim: int = rule(ge=1)
    identity: bool = MISSING


@dataclass
class ActorConfig:
    log_std_min: float = MISSING
    log_std_max: float = MISSING
    update_every: int = rule(ge=1)


@dataclass
class CriticConfig:
    target_tau: float = rule(gt=0.0, le=1.0)
    encoder_tau: float = rule(gt=0.0, le=1.0)
    target_update_every: int = rule(ge=1)


@dataclass
class OptimConfig:
    # Adam moves each weight by about its learning rate per step: above 1, one step dwarfs any weight.
    critic_lr: float = rule(gt=0.0, le=1.0)
    encoder_lr: float = rule(gt=0.0, le=1.0)
    actor_lr: float = rule(gt=0.0, le=1.0)
    objective_lr: float = rule(gt=0.0, le=1.0)
    objective_weight_decay: float = rule(ge=0.0)
    alpha_lr: float = rule(gt=0.0, le=1.0)
    betas: list[float] = MISSING
    alpha_betas: list[float] = MISSING
    fused: bool = MISSING


@dataclass
class ObjectiveConfig:
    """What every objective's schema has: its class and its name (the run directory's)."""

    _target_: str = MISSING
    name: str = MISSING


@dataclass
class AgentConfig:
    batch_size: int = rule(ge=1)
    discount: float = rule(ge=0.0, le=1.0)
    init_temperature: float = rule(gt=0.0)
    latent_dim: int = rule(ge=1)
    hidden_dim: int = rule(ge=1)
    encoder: EncoderConfig = MISSING
    actor: ActorConfig = MISSING
    critic: CriticConfig = MISSING
    encoder_update: EncoderUpdate = MISSING
    seed_end_updates: int = rule(ge=0)  # SAC-AE's burst when seeding ends; 0: none
    optim: OptimConfig = MISSING
    precision: Precision = MISSING
    channels_last: bool = MISSING
    compile: bool = MISSING
    objective: Any = MISSING  # one of the schema/objective/* classes
    crop_size: int | None = rule(ge=1)  # CURL's random crop; null: none
    augment: Augment = MISSING
    encoder_init: str | None = None  # another run's checkpoint or run directory
    freeze_encoder: bool = MISSING


@dataclass
class TrainerConfig:
    total_frames: int = rule(ge=1)
    seed_steps: int = rule(ge=0)
    eval_every_frames: int = rule(ge=1)
    eval_episodes: int = rule(ge=1)
    eval_at_start: bool = MISSING
    eval_seed_offset: int = rule(ge=0, le=MAX_SEED)  # and seed + offset <= MAX_SEED
    eval_video: bool = MISSING
    log_every_updates: int = rule(ge=1)
    replay_capacity: int = rule(ge=1)
    checkpoint_every_frames: int = rule(ge=1)
    keep_checkpoints: int = rule(ge=1)
    accelerator: Accelerator = MISSING
    devices: int = rule(ge=1, le=1)  # the collector, replay buffer and agent share one process
    num_threads: int | None = rule(ge=1)
    deterministic: bool = MISSING
    cudnn_benchmark: bool = MISSING  # off whenever deterministic (simsr.build.apply_gpu_settings)
    cudnn_allow_tf32: bool = MISSING
    matmul_precision: MatmulPrecision = MISSING
    progress_bar: bool = MISSING


@dataclass
class Config:
    env: EnvConfig = MISSING
    agent: AgentConfig = MISSING
    trainer: TrainerConfig = MISSING
    seed: int = rule(ge=0, le=MAX_SEED)
    resume: str | None = None  # a checkpoint file or run directory
    experiment_name: str = MISSING
    run_name: str = MISSING


ConfigStore.instance().store(name="schema", node=Config)


# ----------------------------------------------------------------------------- composing


def compose(overrides=(), return_hydra_config: bool = False) -> DictConfig:
    """The config ``python -m simsr.train <overrides>`` runs with (Hydra's public compose API)."""
    from hydra import compose as hydra_compose  # noqa: PLC0415
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return hydra_compose("config", overrides=list(overrides), return_hydra_config=return_hydra_config)


# ----------------------------------------------------------------------------- checking


def check(cfg: DictConfig, origin: Callable[[str], str | None] | None = None) -> Config:
    """The typed config, after every range and cross-group rule; else one-line ConfigError.
    ``origin(key)``: where a key's value comes from when the user did not set it (like
    ``agent/objective=curl``), for the lines that name values of other keys."""
    try:
        typed = OmegaConf.to_object(cfg)
    except Exception as exc:  # noqa: BLE001 (an unresolvable interpolation, a '???' left)
        raise ConfigError(omegaconf_error_line(exc)) from None
    _check_keys(cfg, "")
    _check_ranges(typed, "")
    _check_rules(typed, Shown(origin or (lambda key: None)))
    return typed


class Shown:
    """``key=value``, and where the value comes from if the user did not set it:
    ``agent.crop_size=84 (from agent/objective=curl)``."""

    def __init__(self, origin: Callable[[str], str | None]):
        self.origin = origin

    def __call__(self, key: str, value: Any) -> str:
        text = f"{key}={value.value if isinstance(value, Enum) else value}"
        source = self.origin(key)
        return f"{text} (from {source})" if source else text


def _check_keys(node: DictConfig, prefix: str) -> None:
    """Keys that no schema knows (Hydra lets ``+key=value`` add them to a structured node)."""
    schema = OmegaConf.get_type(node)
    valid = [f.name for f in dataclasses.fields(schema)] if dataclasses.is_dataclass(schema) else None
    for key in node.keys():
        if valid is not None and key not in valid:
            raise ConfigError(unknown_key_line(f"{prefix}{key}", valid))
        child = node[key]
        if isinstance(child, DictConfig):
            _check_keys(child, f"{prefix}{key}.")


def _check_ranges(node: Any, prefix: str) -> None:
    """Every field's range, wherever it is in the schema (an objective's fields too); and the
    schema-wide rules: floats finite, integers at most INT_LIMIT, unless a field says otherwise."""
    for f in dataclasses.fields(node):
        value, path = getattr(node, f.name), f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            _check_ranges(value, path + ".")
        elif value is not None and f.metadata and not _in_range(value, f.metadata):
            raise ConfigError(f"{path} must be {describe(f)}, got {value!r}")
        elif _not_finite(value) and (f.metadata or {}).get("finite", True):
            kind = "finite numbers" if isinstance(value, list) else "a finite number"
            raise ConfigError(
                f"{path} must be {kind} (as a float32: at most {FLOAT32_MAX:.4g}), got {value!r}"
            )
        elif _is_int(value) and (f.metadata or {}).get("le") is None and value > INT_LIMIT:
            raise ConfigError(f"{path} must be {describe(f)}, at most {INT_LIMIT}, got {value!r}")


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _not_finite(value) -> bool:
    """Not a finite float32 (what torch computes with): nan, +-inf, or beyond +-3.4e38."""
    values = value if isinstance(value, list) else [value]
    return any(isinstance(v, float) and not (math.isfinite(v) and abs(v) <= FLOAT32_MAX) for v in values)


def _in_range(value, m) -> bool:
    if isinstance(value, float) and math.isnan(value):
        return False
    if isinstance(value, float) and math.isinf(value) and m.get("finite", True):
        return False
    return (
        (m["ge"] is None or value >= m["ge"])
        and (m["gt"] is None or value > m["gt"])
        and (m["le"] is None or value <= m["le"])
    )


def describe(f: dataclasses.Field) -> str:
    """'an integer >= 1', 'a number in (0.0, 1.0]', 'null or an integer >= -1', ..."""
    text = str(f.type)  # `int | None` (a string, annotations being lazy) or a type (Hydra's schemas)
    if text == "list[float]":
        return "two numbers in [0, 1), like [0.9, 0.999]"  # our only list fields: Adam's betas
    m = f.metadata or {"ge": None, "gt": None, "le": None}
    kind = next((kind for name, kind in _KINDS if name in text.lower()), "a number")
    if "None" in text or "Optional" in text:
        kind = f"null or {kind}"
    lo = m["ge"] if m["ge"] is not None else m["gt"]
    if lo is not None and m["le"] is not None:
        if lo == m["le"]:
            return f"equal to {lo}"
        return f"{kind} in {'[' if m['ge'] is not None else '('}{lo}, {m['le']}]"
    if lo is not None:
        return f"{kind} {'>=' if m['ge'] is not None else '>'} {lo}"
    return f"{kind} <= {m['le']}" if m["le"] is not None else kind


# How describe() names a value of each type: the first whose name the type's text holds.
_KINDS = (
    ("dict", "a mapping, like {key: value}"),
    ("list", "a list, like [a, b]"),
    ("bool", "true or false"),
    ("str", "a string"),
    ("int", "an integer"),
)


def _check_rules(c: Config, shown: Shown) -> None:
    """The rules that relate keys to each other (the machine's are simsr.build's, in the job)."""
    name = c.run_name
    if not name.strip() or name.startswith("/") or ".." in Path(name).parts:
        raise ConfigError(
            f"run_name must be a relative path naming the run's directory under runs/ (like "
            f"cartpole_swingup/simsr/seed1, the default), got {name!r}"
        )
    _check_backgrounds(c.env)
    for key, value in (("resume", c.resume), ("agent.encoder_init", c.agent.encoder_init)):
        if value is not None and not value:
            raise ConfigError(f"{key} must be null or a non-empty path, got ''")
    for key, value in _named_paths(c):
        check_path(key, value)
    if c.agent.crop_size is not None and (
        c.env.obs_type != ObsType.pixels or c.agent.crop_size > c.env.image_size
    ):
        raise ConfigError(
            f"{shown('agent.crop_size', c.agent.crop_size)} must be null or <= env.image_size "
            f"with env.obs_type=pixels, got {shown('env.image_size', c.env.image_size)} and "
            f"{shown('env.obs_type', c.env.obs_type)}"
        )
    if c.agent.augment != Augment.none and c.agent.crop_size is not None:
        raise ConfigError(
            f"{shown('agent.augment', c.agent.augment)} and "
            f"{shown('agent.crop_size', c.agent.crop_size)} are two augmentations; choose one "
            f"(agent.augment=none or agent.crop_size=null)"
        )
    if c.agent.augment != Augment.none and c.env.obs_type != ObsType.pixels:
        raise ConfigError(
            f"{shown('agent.augment', c.agent.augment)} needs env.obs_type=pixels, "
            f"got {shown('env.obs_type', c.env.obs_type)}; valid here: agent.augment=none"
        )
    enc = c.agent.encoder
    if enc.identity and (c.env.obs_type != ObsType.states or enc.normalize or enc.layer_norm or enc.tanh):
        raise ConfigError(
            f"{shown('agent.encoder.identity', enc.identity)} (the state itself as the latent) "
            f"needs env.obs_type=states and no latent head, got "
            f"{shown('env.obs_type', c.env.obs_type)}, {shown('agent.encoder.normalize', enc.normalize)}, "
            f"{shown('agent.encoder.layer_norm', enc.layer_norm)}, {shown('agent.encoder.tanh', enc.tanh)}"
        )
    if c.agent.freeze_encoder and not c.agent.encoder_init:
        raise ConfigError(
            "agent.freeze_encoder=true needs agent.encoder_init=PATH (the checkpoint "
            "or run directory whose encoder to keep), got agent.encoder_init=null"
        )
    if c.trainer.eval_seed_offset > MAX_SEED - c.seed:
        raise ConfigError(
            f"trainer.eval_seed_offset must be in [0, {MAX_SEED - c.seed}] with "
            f"seed={c.seed} (seeds stop at {MAX_SEED}), got {c.trainer.eval_seed_offset}"
        )
    for name, node in _nodes(c, ""):
        for key in ("log_std_min", "log_std_max"):
            value = getattr(node, key, None)
            if value is not None and not LOG_STD_RANGE[0] <= value <= LOG_STD_RANGE[1]:
                raise ConfigError(
                    f"{name}{key} must be a number in [{LOG_STD_RANGE[0]}, {LOG_STD_RANGE[1]}] (a log "
                    f"standard deviation: its exp() must stay a finite float32), got {value!r}"
                )
        for low_key in (f.name for f in dataclasses.fields(node) if f.name.endswith("_min")):
            high_key = low_key.removesuffix("_min") + "_max"  # a bound <x>_min lies below its <x>_max
            low, high = getattr(node, low_key), getattr(node, high_key, None)
            if low is not None and high is not None and not low < high:
                raise ConfigError(f"{name}{low_key} must be < {name}{high_key}, got {low} and {high}")
    for name in ("betas", "alpha_betas"):
        betas = getattr(c.agent.optim, name)
        if len(betas) != 2 or not all(0.0 <= b < 1.0 for b in betas):
            raise ConfigError(
                f"agent.optim.{name} must be two numbers in [0, 1), like [0.9, 0.999]; got {list(betas)}"
            )
    stack = c.env.frame_stack if c.env.obs_type == ObsType.pixels else 1  # states: no stack
    if c.trainer.replay_capacity < max(stack + 1, c.agent.batch_size):
        raise ConfigError(
            f"trainer.replay_capacity must be >= {max(stack + 1, c.agent.batch_size)} (frame "
            f"stack + 1 = {stack + 1} for {shown('env.obs_type', c.env.obs_type)} "
            f"{shown('env.frame_stack', c.env.frame_stack)}, and "
            f"{shown('agent.batch_size', c.agent.batch_size)}), got {c.trainer.replay_capacity}"
        )


def _nodes(node: Any, prefix: str):
    """(dotted prefix, node) of the config and every schema node below it."""
    yield prefix, node
    for f in dataclasses.fields(node):
        child = getattr(node, f.name)
        if dataclasses.is_dataclass(child):
            yield from _nodes(child, f"{prefix}{f.name}.")


def _named_paths(c: Config) -> list[tuple[str, str]]:
    """The paths the config names (the run directory's is the command line's: simsr.cli)."""
    paths = [
        ("resume", c.resume),
        ("agent.encoder_init", c.agent.encoder_init),
        ("env.background_source", c.env.background_source),
        ("env.background_eval_source", c.env.background_eval_source),
    ]
    return [(key, value) for key, value in paths if value is not None and value != GENERATED]


# PATH_MAX and NAME_MAX where the system does not say (Linux's)
DEFAULT_PATH_MAX, DEFAULT_NAME_MAX = 4096, 255


def check_path(key: str, path: str, headroom: int = 0) -> None:
    """A path the system can take: no NUL byte, no name longer than NAME_MAX, and the whole
    (absolute) path, plus ``headroom`` bytes for what is written inside it, under PATH_MAX."""
    if "\x00" in path:
        raise ConfigError(f"{key}={_shorten(path)!r} holds a NUL byte, which no path may hold")
    try:
        whole = os.fsencode(os.path.abspath(os.path.expanduser(path)))
    except UnicodeEncodeError as exc:
        raise ConfigError(f"{key}={_shorten(path)!r} is no path this system encodes: {exc.reason}") from None
    name_max, path_max = _limit("PC_NAME_MAX", DEFAULT_NAME_MAX), _limit("PC_PATH_MAX", DEFAULT_PATH_MAX)
    long = next((name for name in whole.split(b"/") if len(name) > name_max), None)
    if long is not None:
        raise ConfigError(
            f"{key}={_shorten(path)}: the name {_shorten(os.fsdecode(long))} is {len(long)} bytes "
            f"long; this file system allows at most {name_max} per name"
        )
    if len(whole) + headroom >= path_max:
        inside = f" (and {headroom} for the files inside it)" if headroom else ""
        raise ConfigError(
            f"{key}={_shorten(path)}: its whole path is {len(whole)} bytes long{inside}; this "
            f"system takes paths of at most {path_max - 1} bytes"
        )


def _limit(name: str, default: int) -> int:
    try:
        return os.pathconf("/", name)
    except (OSError, ValueError):
        return default


def _shorten(text: str, keep: int = 200) -> str:
    return text if len(text) <= keep else f"{text[: keep // 2]}...{text[-keep // 2 :]}"


def _check_backgrounds(e: EnvConfig) -> None:
    sources = (
        ("env.background_source", e.background_source),
        ("env.background_eval_source", e.background_eval_source),
    )
    if e.background != Background.video:
        given = next(((key, value) for key, value in sources if value is not None), None)
        if given is not None:
            raise ConfigError(
                f"{given[0]}={given[1]} is shown only with env.background=video, got "
                f"env.background={e.background.value}; set env.background=video, or {given[0]}=null"
            )
        return
    train, evaluation = e.background_source, e.background_eval_source
    if train is not None and evaluation is not None and GENERATED not in (train, evaluation):
        if os.path.realpath(train) == os.path.realpath(evaluation):
            raise ConfigError(
                f"env.background_eval_source={evaluation} is env.background_source's directory: "
                f"evaluation would show the training videos; set env.background_eval_source=null "
                f"(evaluation gets the other half of the files) or name another directory"
            )


# ----------------------------------------------------------------------------- the launchers


@dataclass
class LauncherLimits:
    """The ranges of the ``hydra.launcher`` keys of the submitit launchers (hydra/launcher=slurm,
    submitit_local; their own schemas give the types), checked before a sweep is launched. One
    job is one trainer process on one device (``trainer.devices``)."""

    timeout_min: int = rule(ge=1)
    nodes: int = rule(ge=1, le=1)
    tasks_per_node: int = rule(ge=1, le=1)
    cpus_per_task: int | None = rule(ge=1)
    gpus_per_node: int | None = rule(ge=0)
    gpus_per_task: int | None = rule(ge=0)
    cpus_per_gpu: int | None = rule(ge=1)
    mem_gb: int | None = rule(ge=1)
    signal_delay_s: int = rule(ge=0)
    max_num_timeout: int = rule(ge=0)
    array_parallelism: int = rule(ge=1)


def check_launcher(launcher: DictConfig) -> None:
    """The ``hydra.launcher`` node's values against :class:`LauncherLimits` (the keys it has)."""
    for f in dataclasses.fields(LauncherLimits):
        value = launcher.get(f.name)
        if _is_int(value) and not (_in_range(value, f.metadata) and value <= INT_LIMIT):
            bound = "" if f.metadata["le"] is not None else f", at most {INT_LIMIT}"
            raise ConfigError(f"hydra.launcher.{f.name} must be {describe(f)}{bound}, got {value}")
    delay, limit = launcher.get("signal_delay_s"), launcher.get("timeout_min")
    if _is_int(delay) and _is_int(limit) and delay >= 60 * limit:
        raise ConfigError(
            f"hydra.launcher.signal_delay_s={delay} must be less than hydra.launcher.timeout_min="
            f"{limit} minutes ({60 * limit} s): the requeue signal would come before the job trains"
        )


# ----------------------------------------------------------------------------- environment

PREEMPT_SIGNAL_VARIABLE = "SUBMITIT_PREEMPT_SIGNAL"  # submitit's; read by simsr.callbacks.stop too
UNCATCHABLE = (signal.SIGKILL, signal.SIGSTOP)


def requeue_signal(environ=os.environ) -> signal.Signals:
    """The signal submitit sends before a time limit or a pre-emption (``SUBMITIT_PREEMPT_SIGNAL``,
    a name without SIG; USR2 unless set), on which the trainer checkpoints; one-line ConfigError
    for a name that is no signal or one that no process can catch."""
    name = environ.get(PREEMPT_SIGNAL_VARIABLE, "USR2")
    valid = [s.name[3:] for s in signal.Signals if s not in UNCATCHABLE and s.name.startswith("SIG")]
    found = signal.Signals.__members__.get(f"SIG{name}")
    if found is None or found in UNCATCHABLE:
        why = "names a signal no process can catch (no checkpoint)" if found else "names no signal"
        raise ConfigError(
            f"{PREEMPT_SIGNAL_VARIABLE}={name!r} {why}; valid: a signal name without SIG: "
            f"USR2 (the default), {', '.join(n for n in valid if n != 'USR2')}"
        )
    return found


# ----------------------------------------------------------------------------- error lines


def omegaconf_error_line(exc) -> str:
    """One line for an OmegaConf error, naming the key, the value and what is valid."""
    import typing  # noqa: PLC0415

    from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError  # noqa: PLC0415

    key, schema = getattr(exc, "full_key", None) or "", getattr(exc, "object_type", None)
    if isinstance(exc, (ConfigKeyError, ConfigAttributeError)) and "/" in key:
        groups = sorted(str(p.relative_to(CONFIG_DIR)) for p in CONFIG_DIR.rglob("*") if p.is_dir())
        return f"unknown config group '{key}'; valid groups: {', '.join(groups)}"
    if isinstance(exc, (ConfigKeyError, ConfigAttributeError)) and dataclasses.is_dataclass(schema):
        return unknown_key_line(key, [f.name for f in dataclasses.fields(schema)])
    fields = {f.name: f for f in dataclasses.fields(schema)} if dataclasses.is_dataclass(schema) else {}
    spec, value = fields.get(key.rpartition(".")[2]), getattr(exc, "value", None)
    if isinstance(exc, ValidationError) and spec is not None:
        kind = typing.get_type_hints(schema)[spec.name]
        if isinstance(kind, type) and issubclass(kind, Enum):
            return f"{key} must be one of {', '.join(m.value for m in kind)}; got {value!r}"
        hint = f" (a float: write {int(value)})" if isinstance(value, float) and value.is_integer() else ""
        return f"{key} must be {'true or false' if kind is bool else describe(spec)}, got {value!r}{hint}"
    first = " ".join(str(getattr(exc, "msg", None) or exc).split("\n")[0].split())
    return f"{key}: {first}" if key else first


def unknown_key_line(full_key: str, valid: list[str]) -> str:
    import difflib  # noqa: PLC0415

    parent, _, key = full_key.rpartition(".")
    near = difflib.get_close_matches(key, valid, n=1)
    line = f"unknown config key '{full_key}'"
    if near:
        line += f" (did you mean '{parent + '.' if parent else ''}{near[0]}'?)"
    return f"{line}; valid keys {f'under {parent!r}' if parent else 'at the top level'}: {', '.join(valid)}"
