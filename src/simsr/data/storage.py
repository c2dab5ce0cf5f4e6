"""On-disk format of a saved replay buffer: chunk files plus committed JSON manifests.

A buffer directory holds, and is owned by, one buffer:

    frame-00012-g00000007.npy   rows [12*chunk, 13*chunk) of array `frame`, written by save #7
    manifest-00000007.json      everything save #7 needs: counters, shapes, RNG state, and
                                the chunk files (name + zlib.crc32 of the data) it uses

Invariants that make a kill at any instant harmless:
- a chunk file is never rewritten: a new version of a chunk goes to a new name (new generation);
- a manifest is committed atomically (temp file + fsync + os.replace + directory fsync), and
  only after every chunk file it names has been fsynced;
- files are deleted only after the newest manifest is committed, and only those that no kept
  manifest names (`keep` newest manifests are kept).
So every manifest in the directory is loadable, and a crash leaves at worst unreferenced
files, which the next save deletes. Nothing is pickled: arrays go through np.save /
np.load(allow_pickle=False), metadata through JSON.
"""

from __future__ import annotations

import json
import os
import re
import zlib

import numpy as np

from simsr.errors import CheckpointError

FORMAT = "simsr-replay-v1"
MANIFEST_RE = re.compile(r"^manifest-(\d+)\.json$")
CHUNK_RE = re.compile(r"^([a-z_]+)-(\d+)-g(\d+)\.npy$")
TEMP_SUFFIX = ".tmp"


def manifest_name(generation: int) -> str:
    return f"manifest-{generation:08d}.json"


def chunk_name(array: str, chunk: int, generation: int) -> str:
    return f"{array}-{chunk:05d}-g{generation:08d}.npy"


def checksum(array: np.ndarray) -> int:
    """zlib.crc32 of a C-contiguous array's bytes (a few GB/s: cheap next to disk I/O)."""
    return zlib.crc32(np.ascontiguousarray(array).reshape(-1).view(np.uint8))


def manifests(directory: str) -> list[tuple[int, str]]:
    """(generation, name) of every committed manifest in `directory`, oldest first."""
    if not os.path.isdir(directory):
        return []
    found = [(int(m.group(1)), name) for name in os.listdir(directory)
             if (m := MANIFEST_RE.match(name))]
    return sorted(found)


def next_generation(directory: str) -> int:
    """One more than any generation named by a manifest or chunk file (orphans included)."""
    newest = 0
    for name in os.listdir(directory):
        if m := MANIFEST_RE.match(name):
            newest = max(newest, int(m.group(1)))
        elif m := CHUNK_RE.match(name):
            newest = max(newest, int(m.group(3)))
    return newest + 1


def write_array(path: str, array: np.ndarray) -> int:
    """Write `array` as .npy, fsync it, and return its checksum."""
    with open(path, "wb") as f:
        np.save(f, array, allow_pickle=False)
        f.flush()
        os.fsync(f.fileno())
    return checksum(array)


def read_array(path: str, shape: tuple, dtype: np.dtype, crc: int) -> np.ndarray:
    """Load one chunk file and check it is exactly what the manifest promised."""
    if not os.path.isfile(path):
        raise CheckpointError(f"replay chunk {path} is missing")
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise CheckpointError(f"replay chunk {path} is unreadable (truncated or corrupted): "
                              f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                              ) from exc
    if array.shape != tuple(shape):
        raise CheckpointError(f"replay chunk {path} has shape {array.shape}, "
                              f"the manifest expects {tuple(shape)}")
    if array.dtype != dtype:
        raise CheckpointError(f"replay chunk {path} has dtype {array.dtype}, "
                              f"the manifest expects {dtype}")
    if checksum(array) != crc:
        raise CheckpointError(f"replay chunk {path} is corrupted (crc32 {checksum(array)} "
                              f"!= {crc} in the manifest)")
    return array


def fsync_directory(directory) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def commit_manifest(directory: str, generation: int, manifest: dict) -> str:
    """Atomically publish `manifest` as generation `generation`; return its file name."""
    name = manifest_name(generation)
    final = os.path.join(directory, name)
    temp = final + TEMP_SUFFIX
    with open(temp, "w") as f:
        json.dump(manifest, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(temp, final)
    fsync_directory(directory)
    return name


def resolve_manifest(directory: str, manifest: str | None) -> str:
    """Path of the named manifest (a file name inside `directory`, or a path), or the newest."""
    if manifest is None:
        found = manifests(directory)
        if not found:
            raise CheckpointError(f"no replay manifest (manifest-*.json) in {directory}")
        return os.path.join(directory, found[-1][1])
    path = manifest if os.path.dirname(manifest) else os.path.join(directory, manifest)
    if not os.path.isfile(path):
        raise CheckpointError(f"replay manifest {path} is missing")
    return path


def read_manifest(path: str) -> dict:
    try:
        with open(path) as f:
            manifest = json.load(f)
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"replay manifest {path} is unreadable: {exc}") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise CheckpointError(f"replay manifest {path} is not a {FORMAT} manifest")
    return manifest


def referenced_files(manifest: dict) -> set[str]:
    return {entry["file"] for chunk in manifest["chunks"] for entry in chunk["files"].values()}


def collect_garbage(directory: str, keep: int) -> None:
    """Keep the `keep` newest manifests and the chunk files they name; delete the rest.

    Older manifests go first, so every manifest that exists at any instant is loadable.
    One writer per directory: files of a save in progress elsewhere would look stale.
    """
    found = manifests(directory)
    kept, dropped = found[-keep:], found[:-keep]
    for _, name in dropped:
        os.remove(os.path.join(directory, name))
    live: set[str] = set()
    for _, name in kept:
        try:
            live |= referenced_files(read_manifest(os.path.join(directory, name)))
        except (CheckpointError, KeyError, TypeError):
            return  # cannot tell what an unreadable kept manifest uses: delete no chunk
    for name in os.listdir(directory):
        stale_chunk = CHUNK_RE.match(name) and name not in live
        stale_temp = name.endswith(TEMP_SUFFIX) and MANIFEST_RE.match(name[: -len(TEMP_SUFFIX)])
        if stale_chunk or stale_temp:
            os.remove(os.path.join(directory, name))
