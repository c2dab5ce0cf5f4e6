"""The ``python -m simsr.train`` entry point: a bad command line is refused before Hydra starts.

``cli(main, config_dir, config_name)`` composes the config(s) the way Hydra will (every job of
a ``-m`` sweep for Hydra's basic sweeper) and preflights them before it hands over to the
``@hydra.main`` function. ``preflight(cfgs)`` is :func:`simsr.config.validate` plus one real
environment built and closed: it finds what only DMC knows (a camera the model lacks, an image
larger than its offscreen framebuffer) and a missing OpenGL stack
(:class:`~simsr.errors.RenderingError`). Hydra's own composition errors (unknown experiment or
config key, bad override syntax) become one line too. Any error: ``simsr: error: ...`` on
stderr, exit status 2, and Hydra never starts, so no run directory is created and an existing
one is not touched (Hydra writes ``.hydra/`` and ``train.log`` into the run directory before
the task function runs). ``--help``, ``--cfg``, ``--info``, shell completion and
``--experimental-rerun`` go straight to Hydra. ``HYDRA_FULL_ERROR=1`` shows Hydra's own errors
with their full traceback, as Hydra does.
"""

from __future__ import annotations

import copy
import inspect
import json
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict, read_write
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException

from simsr.config import validate
from simsr.errors import ConfigError, SimSRError, one_line

_BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"


# ----------------------------------------------------------------------------- preflight

def preflight(cfgs: Iterable[DictConfig]) -> None:
    """``validate`` each config, then build and close one env per distinct env config.

    The env is built as train.py builds it, so everything make_env checks (task, camera,
    framebuffer size, a working GL stack for pixels) fails here, before any file is written.
    """
    probed: set[str] = set()
    for cfg in cfgs:
        validate(cfg)
        env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
        key = json.dumps(env_cfg, sort_keys=True)
        if key not in probed:
            probed.add(key)
            _probe_env(env_cfg, cfg.seed, video=cfg.trainer.eval_video)


def _probe_env(env_cfg: dict, seed: int, video: bool) -> None:
    from simsr.envs import make_env  # noqa: PLC0415

    try:
        env = make_env(seed=seed, **env_cfg)
    except ConfigError as err:  # make_env names its argument: say where it is in the config
        name = str(err).split(" ", 1)[0]
        raise (ConfigError(f"env.{err}") if name in env_cfg else err) from None
    try:
        if video and env_cfg.get("obs_type") == "states":  # videos render a states env too
            env.reset()
            env.render_frame()
    finally:
        env.close()


# ----------------------------------------------------------------------------- cli

def cli(main: Callable[[], Any], config_dir: str, config_name: str,
        argv: Sequence[str] | None = None) -> None:
    """Preflight what ``main`` (a ``@hydra.main`` function) would run, then run ``main()``.

    ``config_dir`` and ``config_name`` are the ones given to ``@hydra.main``. A bad input
    prints one line and exits with status 2 before Hydra creates anything.
    """
    try:
        check_command_line(inspect.unwrap(main), config_dir, config_name,
                           sys.argv[1:] if argv is None else argv)
    except SimSRError as err:
        print(f"simsr: error: {one_line(err)}", file=sys.stderr)
        sys.exit(2)
    main()


def check_command_line(task_function: Callable, config_dir: str, config_name: str,
                       argv: Sequence[str]) -> None:
    """Compose every job ``argv`` would run, as Hydra will, and preflight each.

    Raises SimSRError (one line) for a Hydra composition error, an invalid config or a missing
    GL stack. Commands that run no job (--help, --cfg, ...) are not checked.
    """
    from hydra._internal.hydra import Hydra  # noqa: PLC0415
    from hydra._internal.utils import get_args_parser  # noqa: PLC0415
    from hydra.core.global_hydra import GlobalHydra  # noqa: PLC0415

    parser = get_args_parser()
    parser.error = _argument_error  # type: ignore[method-assign]
    args = parser.parse_args(list(argv))
    runs_jobs = not (args.help or args.hydra_help or args.cfg or args.resolve
                     or args.info is not None or args.shell_completion
                     or args.experimental_rerun is not None or (args.run and args.multirun))
    if not runs_jobs:
        return
    name = args.config_name if args.config_name is not None else config_name
    overrides = list(args.overrides)
    try:
        search_path, task_name = _search_path(task_function, config_dir, args)
        hydra = Hydra.create_main_hydra2(task_name=task_name, config_search_path=search_path)
        try:
            configs = _job_configs(hydra, name, overrides, args.multirun)
            preflight(configs)
        except (OmegaConfBaseException, _hydra_errors()) as exc:
            if os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            raise ConfigError(_hydra_error_line(exc, hydra, name, overrides)) from exc
        finally:
            GlobalHydra.instance().clear()
            _unset_hydra_config()
    except _hydra_errors() as exc:  # search path problems, before a Hydra exists
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        raise ConfigError(one_line(exc)) from exc


def _hydra_errors() -> type[Exception]:
    from hydra.errors import HydraException  # noqa: PLC0415

    return HydraException


def _argument_error(message: str) -> None:
    raise ConfigError(f"{message} (overrides are key=value; see --help)")


def _search_path(task_function: Callable, config_dir: str, args):
    """The config search path and task name exactly as ``hydra._internal.utils._run_hydra``."""
    from hydra._internal.utils import (  # noqa: PLC0415
        create_automatic_config_search_path,
        detect_calling_file_or_module_from_task_function,
        detect_task_name,
    )
    from hydra.core.config_search_path import SearchPathQuery  # noqa: PLC0415
    from hydra.errors import SearchPathException  # noqa: PLC0415

    config_path = args.config_path if args.config_path is not None else config_dir
    calling_file, calling_module = detect_calling_file_or_module_from_task_function(task_function)
    task_name = detect_task_name(calling_file, calling_module)
    search_path = create_automatic_config_search_path(calling_file, calling_module, config_path)
    if args.config_dir is not None:
        abs_dir = os.path.abspath(args.config_dir)
        if not os.path.isdir(abs_dir):
            raise SearchPathException(f"Additional config directory '{abs_dir}' not found")
        search_path.prepend(provider="command-line", path=f"file://{abs_dir}",
                            anchor=SearchPathQuery(provider="schema"))
    return search_path, task_name


def _job_configs(hydra, config_name: str, overrides: list[str], multirun: bool) -> Iterable[DictConfig]:
    """The task config of every job Hydra would launch (lazily: the first bad one stops it).

    RUN: one. MULTIRUN with Hydra's basic sweeper: one per point of the sweep, composed as
    BasicSweeper composes them. Another sweeper: the sweep's base config only (its jobs are
    validated again when they start, inside the task function).
    """
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper  # noqa: PLC0415
    from hydra.core.override_parser.overrides_parser import OverridesParser  # noqa: PLC0415
    from hydra.types import RunMode  # noqa: PLC0415

    overrides = list(overrides)
    mode = hydra.get_mode(config_name=config_name, overrides=overrides)  # as _run_app does
    if mode is None:
        mode = RunMode.MULTIRUN if multirun else RunMode.RUN
        overrides.append(f"hydra.mode={mode.name}")
    elif multirun and mode == RunMode.RUN:
        mode = RunMode.MULTIRUN
        overrides.append("hydra.mode=MULTIRUN")

    if mode == RunMode.RUN:
        yield _task_config(hydra.compose_config(config_name, overrides, run_mode=RunMode.RUN))
        return
    master = hydra.compose_config(config_name, overrides, run_mode=RunMode.MULTIRUN)
    if master.hydra.sweeper.get("_target_") != _BASIC_SWEEPER:
        yield _task_config(master)
        return
    params = master.hydra.sweeper.get("params") or {}
    arguments = [f"{k}={v}" for k, v in params.items()] + list(master.hydra.overrides.task)
    parsed = OverridesParser.create(config_loader=hydra.config_loader).parse_overrides(arguments)
    for batch in BasicSweeper.split_arguments(parsed, None):
        for job in batch:
            yield _task_config(hydra.config_loader.load_sweep_config(master, list(job)))


def _unset_hydra_config() -> None:
    from hydra.core.hydra_config import HydraConfig  # noqa: PLC0415

    HydraConfig.instance().cfg = None  # as before: Hydra sets it again for each job


def _task_config(cfg: DictConfig) -> DictConfig:
    """What the task function receives: the config without its ``hydra`` node (run_job's way),
    with HydraConfig set so that ``${hydra:...}`` interpolations resolve."""
    from hydra.core.hydra_config import HydraConfig  # noqa: PLC0415

    HydraConfig.instance().set_config(cfg)
    task_cfg = copy.deepcopy(cfg)
    with read_write(task_cfg), open_dict(task_cfg):
        task_cfg.pop("hydra", None)
    return task_cfg


def _hydra_error_line(exc: BaseException, hydra, config_name: str, overrides: list[str]) -> str:
    """One line for a Hydra or OmegaConf composition error, with the valid choices if known."""
    from hydra.errors import MissingConfigException, OverrideParseException  # noqa: PLC0415

    if isinstance(exc, MissingConfigException) and exc.missing_cfg_file and exc.options:
        group, _, name = exc.missing_cfg_file.rpartition("/")
        if group:
            return (f"unknown {group} {name!r} ({group}={name}); valid: "
                    f"{', '.join(exc.options)}")
    if isinstance(exc, OverrideParseException):
        return f"cannot parse override {exc.override!r}: {one_line(exc.message)}"
    cause = exc.__cause__
    full_key = getattr(cause, "full_key", None)
    if full_key and str(exc).startswith("Could not override") and isinstance(
        cause, (ConfigAttributeError, ConfigKeyError)
    ):
        return _unknown_key_line(full_key, hydra, config_name, overrides)
    text = str(exc).split("\nConfig search path:")[0]
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return "; ".join(lines) if lines else type(exc).__name__


def _unknown_key_line(full_key: str, hydra, config_name: str, overrides: list[str]) -> str:
    """'unknown config key X; valid keys under P: ...', listing P's keys from the config
    composed without the offending override (when that composes)."""
    from hydra.types import RunMode  # noqa: PLC0415

    if "/" in full_key:
        groups = sorted(_groups(hydra.config_loader))
        return f"unknown config group {full_key!r}; valid groups: {', '.join(groups)}"
    parent, _, key = full_key.rpartition(".")
    line = f"unknown config key {full_key!r}"

    def names_key(override: str) -> bool:
        lhs = override.split("=", 1)[0].lstrip("+~")
        return lhs == full_key or lhs.startswith(full_key + ".")

    rest = [o for o in overrides if not names_key(o)]
    try:
        cfg = hydra.compose_config(config_name, rest, run_mode=RunMode.MULTIRUN,
                                   validate_sweep_overrides=False)
        node = OmegaConf.select(cfg, parent) if parent else cfg
    except Exception:  # noqa: BLE001 (only the list of valid keys is lost)
        node = None
    if isinstance(node, DictConfig):
        keys = [k for k in node.keys() if parent or k != "hydra"]
        line += f"; valid keys {'under ' + repr(parent) if parent else 'at the top level'}: {', '.join(map(str, keys))}"
    return line + f" (to add a new key: +{full_key}=VALUE)"


def _groups(loader, parent: str = "") -> Iterable[str]:
    for group in loader.list_groups(parent):
        path = f"{parent}/{group}" if parent else group
        if path == "hydra":
            continue
        yield path
        yield from _groups(loader, path)
