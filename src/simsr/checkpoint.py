"""Checkpoint files: what a resume needs, written atomically, read without executing code.

A run directory holds ``checkpoints/ckpt-<frames>.pt`` files and one ``checkpoints/replay/``
directory with the replay buffer's incremental saves. Each checkpoint names the buffer
manifest written just before it, so module state and buffer always come from the same
moment. Writes go to a temporary file that is fsynced and renamed into place: a kill at any
instant (SIGKILL during a save included) leaves every earlier checkpoint loadable.

Checkpoints hold only tensors and plain containers (str, int, float, bool, list, tuple,
dict), so they load with ``torch.load(weights_only=True)``; anything else is refused.
"""

from __future__ import annotations

import os
import pickle
import random
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from simsr.data.storage import fsync_directory
from simsr.errors import CheckpointError

FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"
REPLAY_DIR = "replay"
_NAME = re.compile(r"^ckpt-(\d{9})\.pt$")


def checkpoint_name(frames: int) -> str:
    return f"ckpt-{frames:09d}.pt"


def list_checkpoints(directory: Path) -> list[Path]:
    """Complete checkpoint files in ``directory``, oldest first (temporary files excluded)."""
    if not directory.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def write_atomic(payload: dict[str, Any], path: Path) -> None:
    """torch.save to ``path`` so that ``path`` is either absent, the old file, or complete."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)


def read(path: Path) -> dict[str, Any]:
    """Load a checkpoint with weights_only=True; every failure is one CheckpointError line."""
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    if not zipfile.is_zipfile(path):  # torch.save's archive; a cut-off one loses its directory
        raise CheckpointError(f"{path} is truncated or corrupted: not a complete torch archive")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "Unsupported global" not in str(exc):
            raise CheckpointError(f"{path} is truncated or corrupted: {_first_line(exc)}") from None
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(exc))
        raise CheckpointError(
            f"refusing to load {path}: it holds objects other than tensors and plain containers, "
            f"which could run code ({found.group(1) if found else 'unsupported global'})"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{path} is truncated or corrupted: {_first_line(exc)}") from None
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        version = payload.get("format_version") if isinstance(payload, dict) else None
        raise CheckpointError(
            f"{path} is not a simsr checkpoint of format {FORMAT_VERSION} (found {version!r})"
        )
    return payload


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# --------------------------------------------------------------------------- RNG states


def rng_state() -> dict[str, Any]:
    """python, numpy and torch (CPU and every CUDA device) global RNG states, as plain data."""
    version, mt, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    state = {
        "python": [version, list(mt), gauss],
        "numpy": [str(name), torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss),
                  float(cached)],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def load_rng_state(state: dict[str, Any]) -> None:
    version, mt, gauss = state["python"]
    random.setstate((version, tuple(mt), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# --------------------------------------------------------------------------- compatibility

# Keys a resumed run may change: they steer the run, not what it learns.
RESUMABLE_CHANGES = (
    "resume", "trainer.total_frames", "trainer.progress_bar", "trainer.num_threads",
    "trainer.accelerator", "trainer.devices", "trainer.eval_video",
    "trainer.checkpoint_every_frames", "trainer.keep_checkpoints", "trainer.log_every_updates",
)


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def config_differences(saved: dict, current: dict) -> list[str]:
    """Dotted keys whose values differ between two resolved configs, ignoring RESUMABLE_CHANGES."""
    a, b = _flatten(saved), _flatten(current)
    keys = sorted(set(a) | set(b))
    return [k for k in keys if a.get(k, "<absent>") != b.get(k, "<absent>")
            and not any(k == r or k.startswith(r + ".") for r in RESUMABLE_CHANGES)]


def check_compatible(payload: dict, path: Path, config: dict, obs_shape, action_dim: int) -> None:
    if list(payload["obs_shape"]) != list(obs_shape):
        raise CheckpointError(f"{path} is for observations of shape {tuple(payload['obs_shape'])}, "
                              f"this run's are {tuple(obs_shape)}")
    if int(payload["action_dim"]) != int(action_dim):
        raise CheckpointError(f"{path} is for {payload['action_dim']}-dimensional actions, "
                              f"this run's are {action_dim}-dimensional")
    diffs = config_differences(payload["config"], config)
    if diffs:
        shown = ", ".join(f"{k}" for k in diffs[:6]) + (" ..." if len(diffs) > 6 else "")
        raise CheckpointError(f"{path} was written with a different config ({shown}); resume with "
                              f"the same settings, or start a new run in another directory "
                              f"(e.g. hydra.run.dir=...)")


def find_resume_checkpoint(resume: str | None, run_dir: Path) -> Path | None:
    """The checkpoint to continue from: `resume` (a file, a run dir or its checkpoints dir), or
    else this run directory's newest, or None for a fresh run."""
    if resume is None:
        found = list_checkpoints(run_dir / CHECKPOINT_DIR)
        return found[-1] if found else None
    path = Path(resume).expanduser()
    if path.is_file():
        return path
    for directory in (path / CHECKPOINT_DIR, path):
        found = list_checkpoints(directory)
        if found:
            return found[-1]
    if path.exists():
        raise CheckpointError(f"resume={resume}: no checkpoint (ckpt-*.pt) in {path}")
    raise CheckpointError(f"resume={resume}: no such file or directory")
