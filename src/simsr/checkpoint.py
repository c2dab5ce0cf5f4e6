"""Checkpoint files: what a resume needs, written atomically, read without executing code.

A run directory holds ``checkpoints/ckpt-<frames>.pt`` files and one ``checkpoints/replay/``
directory with the replay buffer's incremental saves. Each checkpoint names the buffer
manifest written just before it, so module state and buffer always come from the same
moment. Writes go to a temporary file that is fsynced and renamed into place: a kill at any
instant (SIGKILL during a save included) leaves every earlier checkpoint loadable.

Checkpoints hold only tensors and plain containers (str, int, float, bool, list, tuple,
dict), so they load with ``torch.load(weights_only=True)``; anything else is refused, and no
message ever passes on torch's advice to load it with that safety off.

Integrity: ``torch.save`` writes a zip archive whose members are stored uncompressed with a
CRC-32 each, but ``torch.load`` never checks them, so a flipped bit loads as a wrong value.
``read`` verifies every member's CRC first. CRC-32 catches every single-bit flip and every
burst of up to 32 bits; it is no defence against deliberate tampering, which the
``weights_only`` load covers. Chosen over a SHA-256 sidecar because the checksums are
already in the file: nothing extra to write atomically alongside it or to get out of step,
and checkpoints written before this check are verified too. The cost is one read of the file
per resume. A damaged checkpoint's error names the newest intact older one to resume from.
"""

from __future__ import annotations

import random
import re
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from simsr.atomic import atomic_open
from simsr.errors import CheckpointError, ConfigError, one_line

if TYPE_CHECKING:
    from simsr.config import Config

FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"
REPLAY_DIR = "replay"
_NAME = re.compile(r"^ckpt-(\d{9})\.pt$")


def checkpoint_name(frames: int) -> str:
    return f"ckpt-{frames:09d}.pt"


def checkpoint_frames(path: Path) -> int:
    """The frame count a checkpoint file's name carries."""
    return int(_NAME.match(Path(path).name).group(1))


def list_checkpoints(directory: Path) -> list[Path]:
    """Complete checkpoint files in ``directory``, oldest first (temporary files excluded)."""
    if not directory.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def write_atomic(payload: dict[str, Any], path: Path) -> None:
    """torch.save to ``path`` so that ``path`` is either absent, the old file, or complete."""
    with atomic_open(path, "wb") as f:
        torch.save(payload, f)


# Top-level keys a resume reads (Checkpointer.payload writes them) and the type of each.
REQUIRED_KEYS: dict[str, type | tuple[type, ...]] = {
    "format_version": int,
    "frames": int,
    "config": dict,
    "obs_shape": (list, tuple),
    "action_dim": int,
    "agent": dict,
    "optimizers": (dict, list),  # by role (SimSRAgent.optimizer_states); a list: in role order
    "collector": dict,
    "train_env": dict,
    "evaluator": dict,
    "replay_manifest": str,
    "rng": dict,
}


class _Damaged(Exception):
    """The file is not an intact torch archive; the message says how (after "<path> is")."""


def read(path: Path) -> dict[str, Any]:
    """Load a verified checkpoint with weights_only=True; every failure is one CheckpointError
    line, and a damaged file's names an intact older checkpoint to resume from, if any."""
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        return _read(path)
    except _Damaged as damage:
        raise CheckpointError(f"{path} is {damage}; {_older_intact(path)}") from None


def _read(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:  # is_zipfile(path) would call an unreadable file no zip
            if not zipfile.is_zipfile(f):  # torch.save's archive; a cut-off one loses its directory
                raise _Damaged("truncated or corrupted: not a complete torch archive")
        _verify_members(path)
        payload = _torch_load(path)
    except OSError as exc:
        raise CheckpointError(f"cannot read {path}: {exc.strerror or exc}") from None
    _check_payload(payload, path)
    named = _NAME.match(path.name)
    if named and int(named.group(1)) != payload["frames"]:
        raise CheckpointError(
            f"{path}: its name says frame {int(named.group(1))}, but it holds frame "
            f"{payload['frames']} (renamed?); give it its name, {checkpoint_name(payload['frames'])}, "
            f"or move it out of {path.parent}"
        )
    return payload


def _verify_members(path: Path) -> None:
    """Read every member of the archive through zipfile, which checks its CRC-32."""
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                _read_member(archive, info)
    except zipfile.BadZipFile as exc:
        raise _Damaged(f"truncated or corrupted: {exc}") from None


def _read_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> None:
    try:
        with archive.open(info) as member:
            while member.read(1 << 20):
                pass
    except zipfile.BadZipFile as exc:
        if "CRC" in str(exc):
            raise _Damaged(f"damaged (CRC mismatch in member {info.filename})") from None
        raise _Damaged(f"truncated or corrupted (member {info.filename}: {exc})") from None
    except (EOFError, NotImplementedError, zlib.error) as exc:  # a damaged header's sizes or method
        raise _Damaged(f"truncated or corrupted (member {info.filename}: {_first_line(exc)})") from None


# torch's two wordings of a pickle that names a callable other than the tensor rebuilders.
_CODE = (
    re.compile(r"unsupported GLOBAL (\S+) whose module \S+ is blocked"),
    re.compile(r"GLOBAL (\S+) was not an allowed global"),
)


def _torch_load(path: Path) -> Any:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except OSError:
        raise
    except Exception as exc:  # whatever a malformed pickle makes the unpickler raise
        text = str(exc)
        for pattern in _CODE:
            if found := pattern.search(text):
                raise CheckpointError(
                    f"refusing to load {path}: it would run code (its pickle calls "
                    f"{found.group(1)}); a simsr checkpoint holds only tensors and plain "
                    f"containers"
                ) from None
        raise _Damaged(f"truncated or corrupted: {_torch_detail(text, exc)}") from None


# torch's text around the actual error: advice to turn weights_only off or to allowlist
# globals (never to be passed on) and pointers to its docs.
_ADVICE = re.compile(r"weights_only|safe_globals|trusted source|file an issue|documentation", re.IGNORECASE)


def _torch_detail(text: str, exc: BaseException) -> str:
    for line in text.splitlines():
        line = line.replace("Weights only load failed.", "").strip()
        if line and not _ADVICE.search(line):
            return line
    return type(exc).__name__


def _check_payload(payload: Any, path: Path) -> None:
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        version = payload.get("format_version") if isinstance(payload, dict) else None
        raise CheckpointError(
            f"{path} is not a simsr checkpoint of format {FORMAT_VERSION} (found {version!r})"
        )
    missing = [key for key in REQUIRED_KEYS if key not in payload]
    if missing:
        raise CheckpointError(f"{path} is not a complete simsr checkpoint: it has no {', '.join(missing)}")
    wrong = [
        f"{key} is {type(payload[key]).__name__}, not {_names(expected)}"
        for key, expected in REQUIRED_KEYS.items()
        if not _is(payload[key], expected)
    ]
    if wrong:
        raise CheckpointError(f"{path} is not a valid simsr checkpoint: {'; '.join(wrong)}")


def _is(value: Any, expected: type | tuple[type, ...]) -> bool:
    if isinstance(value, bool) and expected is int:  # True is an int to isinstance
        return False
    return isinstance(value, expected)


def _names(expected: type | tuple[type, ...]) -> str:
    types = expected if isinstance(expected, tuple) else (expected,)
    return " or ".join(t.__name__ for t in types)


def _older_intact(path: Path) -> str:
    """The newest older checkpoint beside ``path`` that reads cleanly, as resume advice."""
    found = list_checkpoints(path.parent)
    names = [p.name for p in found]
    older = found[: names.index(path.name)] if path.name in names else found
    for candidate in reversed(older):
        try:
            _read(candidate)
        except (_Damaged, CheckpointError):
            continue
        return f"an intact older checkpoint exists: resume={candidate}"
    return f"no intact older checkpoint in {path.parent}"


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# --------------------------------------------------------------------------- optimiser states


def optimizer_states_by_role(saved: dict[str, Any] | list[Any], roles: Sequence[str]) -> dict[str, Any]:
    """A checkpoint's optimiser states keyed by role: as saved (a dict), or, from a checkpoint
    written before they were keyed (a list), matched to ``roles``, the agent's role order then
    and now. The roles must be the agent's: else one CheckpointError line naming them."""
    if isinstance(saved, list):
        if len(saved) != len(roles):
            raise CheckpointError(
                f"the checkpoint holds {len(saved)} optimiser states, this agent has "
                f"{len(roles)} optimisers ({', '.join(roles)})"
            )
        return dict(zip(roles, saved))
    if sorted(saved) != sorted(roles):
        raise CheckpointError(
            f"the checkpoint holds optimiser states for {', '.join(saved) or 'no role'}, "
            f"this agent's optimisers are {', '.join(roles)}"
        )
    return {role: saved[role] for role in roles}


# --------------------------------------------------------------------------- RNG states


def rng_state(device: torch.device | str = "cpu") -> dict[str, Any]:
    """python, numpy and torch's CPU global RNG states, as plain data, and, for a run that
    trains on a CUDA ``device``, that device's generator (``"cuda"``, see ``cuda_rng_state``).

    The ``"cuda"`` entry: absent for a CPU run (also on a machine with GPUs); a uint8 tensor
    on the CPU (``torch.cuda.get_rng_state(device)``) for a CUDA run. Checkpoints written
    before held a list of every visible GPU's state (``get_rng_state_all``); they still load.
    """
    version, mt, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    state = {
        "python": [version, list(mt), gauss],
        "numpy": [
            str(name),
            torch.from_numpy(keys.astype(np.int64)),
            int(pos),
            int(has_gauss),
            float(cached),
        ],
        "torch": torch.get_rng_state(),
    }
    device = torch.device(device)
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def load_rng_state(state: dict[str, Any], device: torch.device | str = "cpu") -> None:
    """``rng_state``'s states back, the CUDA one into the CUDA ``device`` the run trains on
    (none for a CPU run: a CUDA run's checkpoint resumes on a CPU machine, without it)."""
    version, mt, gauss = state["python"]
    random.setstate((version, tuple(mt), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
    cuda = cuda_rng_state(state, device)
    if cuda is not None:
        torch.cuda.set_rng_state(cuda, torch.device(device))


def cuda_rng_state(state: dict[str, Any], device: torch.device | str) -> torch.Tensor | None:
    """The CUDA generator state a run on ``device`` resumes with from a checkpoint's RNG states:
    None on a CPU device or where the checkpoint holds none (a CPU run's: the CUDA generator
    keeps its seeding). An older checkpoint's list (one state per GPU visible when it was
    written) gives its first entry: the training device's, as a run (``trainer.devices=1``)
    trains on the first GPU it sees."""
    saved = state.get("cuda")
    if torch.device(device).type != "cuda" or saved is None:
        return None
    if isinstance(saved, (list, tuple)):
        return saved[0] if saved else None
    return saved


# --------------------------------------------------------------------------- compatibility

# Keys a resumed run may change: they steer the run, not what it learns.
RESUMABLE_CHANGES = (
    "resume",
    "trainer.total_frames",
    "trainer.progress_bar",
    "trainer.num_threads",
    "trainer.accelerator",
    "trainer.devices",
    "trainer.eval_video",
    "trainer.checkpoint_every_frames",
    "trainer.keep_checkpoints",
    "trainer.log_every_updates",
    "trainer.cudnn_benchmark",  # how a GPU computes, as trainer.accelerator: not what is learned
    "trainer.cudnn_allow_tf32",
    "trainer.matmul_precision",
    "agent.channels_last",  # the conv trunks' memory layout: the same update (as another thread count is)
    "agent.encoder_init",  # read only when a run starts; a resume keeps its trained encoder
    "run_name",  # names the run (its default directory, its label in simsr.report)
)


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def _compared(key: str) -> bool:
    # `_target_` names the class that builds a node, not a setting; checkpoints written
    # before the config had them must still resume.
    if "_target_" in key.split("."):
        return False
    return not any(key == r or key.startswith(r + ".") for r in RESUMABLE_CHANGES)


# Keys added after checkpoints were first written, with the value that behaves as before: a
# checkpoint without the key matches a config that has this value.
ADDED_KEYS = {
    "agent.encoder.layer_norm": False,
    "agent.encoder.tanh": False,
    "agent.encoder.identity": False,
    "agent.encoder_init": None,
    "agent.freeze_encoder": False,
    "agent.crop_size": None,
    "env.background": "none",
    "env.background_source": None,
    "env.background_eval_source": None,
    "env.background_grayscale": True,
    "agent.augment": "none",
    "agent.seed_end_updates": 0,
}


def config_differences(saved: dict, current: dict) -> list[str]:
    """Dotted keys whose values differ between two resolved configs, ignoring RESUMABLE_CHANGES
    and `_target_` keys."""
    a, b = _flatten(saved), _flatten(current)
    a = {**{k: v for k, v in ADDED_KEYS.items() if k not in a}, **a}
    keys = sorted(set(a) | set(b))
    return [k for k in keys if a.get(k, "<absent>") != b.get(k, "<absent>") and _compared(k)]


def check_compatible(payload: dict, path: Path, config: dict, obs_shape, action_dim: int) -> None:
    if list(payload["obs_shape"]) != list(obs_shape):
        raise CheckpointError(
            f"{path} is for observations of shape {tuple(payload['obs_shape'])}, "
            f"this run's are {tuple(obs_shape)}"
        )
    if int(payload["action_dim"]) != int(action_dim):
        raise CheckpointError(
            f"{path} is for {payload['action_dim']}-dimensional actions, "
            f"this run's are {action_dim}-dimensional"
        )
    diffs = config_differences(payload["config"], config)
    if diffs:
        shown = ", ".join(f"{k}" for k in diffs[:6]) + (" ..." if len(diffs) > 6 else "")
        raise CheckpointError(
            f"{path} was written with a different config ({shown}); resume with "
            f"the same settings, or start a new run in another directory "
            f"(e.g. hydra.run.dir=...)"
        )


def find_resume_checkpoint(resume: str | None, run_dir: Path) -> Path | None:
    """The checkpoint to continue from: `resume` (a file, a run dir or its checkpoints dir), or
    else this run directory's newest, or None for a fresh run."""
    if resume is None:
        found = list_checkpoints(run_dir / CHECKPOINT_DIR)
        return found[-1] if found else None
    return find_checkpoint(resume, "resume")


def find_checkpoint(given: str, key: str) -> Path:
    """A checkpoint file, or the newest in a run directory or its checkpoints directory;
    errors name the config ``key`` that gave the path."""
    path = Path(given).expanduser()
    if path.is_file():
        return path
    for directory in (path / CHECKPOINT_DIR, path):
        found = list_checkpoints(directory)
        if found:
            return found[-1]
    if path.exists():
        raise CheckpointError(f"{key}={given}: no checkpoint (ckpt-*.pt) in {path}")
    raise CheckpointError(f"{key}={given}: no such file or directory")


ENCODER_MODULES = ("trunk", "projection", "momentum_trunk", "momentum_projection")


# The encoder's settings that hold no parameters: equal tensor shapes do not show them.
ENCODER_HEAD_SETTINGS = ("normalize", "layer_norm", "tanh")


def read_encoder(
    given: str, obs_shape, agent_state: dict, encoder_cfg: dict | None = None
) -> tuple[Path, dict]:
    """The online and momentum encoder weights of another run's checkpoint (``agent.encoder_init``),
    checked against this agent's: the same observation shape, the same tensors and shapes, and
    (``encoder_cfg``: this run's ``agent.encoder``) the same head settings that hold no
    parameters; else one line naming the differences."""
    path = find_checkpoint(given, "agent.encoder_init")
    payload = read(path)
    state = {k: v for k, v in payload["agent"].items() if k.split(".", 1)[0] in ENCODER_MODULES}
    wanted = {k: v for k, v in agent_state.items() if k.split(".", 1)[0] in ENCODER_MODULES}
    differences = []
    if list(payload["obs_shape"]) != list(obs_shape):
        differences.append(
            f"observation shape {tuple(payload['obs_shape'])} vs this run's {tuple(obs_shape)}"
        )
    source_cfg = (payload["config"].get("agent") or {}).get("encoder") or {}
    differences += [
        f"agent.encoder.{key}={_yaml(source_cfg[key])} vs this run's {_yaml(encoder_cfg[key])}"
        for key in ENCODER_HEAD_SETTINGS
        if encoder_cfg and key in source_cfg and key in encoder_cfg and source_cfg[key] != encoder_cfg[key]
    ]
    differences += [f"{k} missing" for k in wanted if k not in state]
    differences += [f"{k} unexpected" for k in state if k not in wanted]
    differences += [
        f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}"
        for k, v in wanted.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    if differences:
        shown = "; ".join(differences[:4]) + (" ..." if len(differences) > 4 else "")
        raise CheckpointError(
            f"agent.encoder_init={given}: {path}'s encoder does not fit this run's: {shown}"
        )
    return path, state


def _yaml(value) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


# --------------------------------------------------------------------------- loading an agent

# Where and how fast a loaded agent runs, not what it computes: an agent trained on a GPU, or
# compiled, loads on this machine's CPU, eagerly.
LOAD_SETTINGS = ("trainer.accelerator=cpu", "agent.compile=false")


def saved_config(plain: dict, overrides: Sequence[str] = ()) -> Config:
    """A checkpoint's plain, resolved config typed again (``simsr.config.check``): merged over
    the composed defaults of its objective, where a key it predates (``ADDED_KEYS``) takes the
    value that behaves as it did, not today's default; then ``overrides`` (``key=value``)."""
    from omegaconf import OmegaConf  # noqa: PLC0415

    from simsr.config import check, compose, omegaconf_error_line  # noqa: PLC0415

    cfg = compose([f"agent/objective={plain['agent']['objective']['name']}"])
    present = _flatten(plain)
    try:
        for key, value in ADDED_KEYS.items():
            if key not in present:
                OmegaConf.update(cfg, key, value)
        cfg = OmegaConf.merge(cfg, plain, OmegaConf.from_dotlist(list(overrides)))
    except Exception as exc:  # noqa: BLE001 (a key this code no longer has, a wrong type)
        raise ConfigError(omegaconf_error_line(exc)) from None
    return check(cfg)


def read_with_config(given: str | Path, overrides: Sequence[str] = ()) -> tuple[Path, dict[str, Any], Config]:
    """A checkpoint file, or a run directory's newest checkpoint, read (``read``) with its typed
    config (``saved_config``, with ``LOAD_SETTINGS`` and ``overrides``): what building its
    agent needs (``simsr.agent.load_agent``). Every failure is one CheckpointError line."""
    path = find_checkpoint(str(given), "checkpoint")
    payload = read(path)
    try:
        typed = saved_config(payload["config"], [*LOAD_SETTINGS, *overrides])
    except (ConfigError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: its config does not fit this code's: {one_line(exc)}") from None
    return path, payload, typed
