"""A replay buffer that stores every frame once and rebuilds frame stacks at sample time.

Layout and invariants
---------------------
Logical time ``t`` counts every frame ever added (``add_first`` and ``add`` each add one).
The buffer is a ring of ``capacity`` slots; frame ``t`` lives in slot ``t % capacity`` and is
*present* while ``t >= total - capacity``. Per slot it keeps:

- ``frame``: the newest frame of the observation the env emitted at ``t`` (C x H x W for
  pixels, the state vector for states);
- ``step``: the frame's position in its episode, 0 for the reset frame;
- ``action``, ``reward``, ``discount``: the transition that *led to* this frame (from the
  frame at ``t - 1``), as the env returned them (discount is DMC's, not yet times gamma).
  A reset frame (``step == 0``) has no incoming transition.

So a transition is keyed by the logical time ``t`` of its next observation, and frames are
contiguous in time: ``step[t] = s`` means frames ``t - s .. t`` are one episode. A stack
ending at frame ``u`` with position ``s`` is frames ``u - min(k, s)`` for ``k = F-1 .. 0``:
the reset frame is repeated, exactly as the env pads at reset, and never crosses back into
the previous episode. Transition ``t`` is valid (sampleable) iff ``step[t] >= 1`` and the
oldest frame either stack needs, ``t - min(F, step[t])``, is still present.

Capacity
--------
slots = ``capacity``, so memory is ``capacity`` frames plus a few bytes per slot of
bookkeeping. Every slot holds one frame, and every slot except a reset frame also holds one
transition, so ``len(buf) = capacity - (reset frames in the ring) - (at most F oldest
transitions whose stack reaches an overwritten slot)``: with 500-step episodes, 100k slots
retain 99.8k transitions.

Only the sampling RNG is state beyond the arrays; ``state_dict`` returns it and ``save``
stores it too. Saving is incremental (see ``simsr.data.storage`` for the format).
"""

from __future__ import annotations

import math
import os

import numpy as np

from simsr.data import storage
from simsr.errors import CheckpointError, ConfigError

DEFAULT_CHUNK_SLOTS = 1000
"""Slots per chunk file: a save rewrites only chunks touched since the previous save."""

DEFAULT_KEEP_MANIFESTS = 2
"""Manifests (and the chunk files they use) kept on disk: the newest and the one before, so a
checkpoint that names the previous buffer save stays loadable while the next one is written."""

REJECTION_SLACK = 16
"""Extra candidates per rejection-sampling round, so one round almost always suffices."""

STEP_DTYPE = np.int32
TRANSITION_DTYPE = np.float32


class ReplayBuffer:
    """Ring buffer of single frames; see the module docstring for the invariants.

    Args:
        capacity: slots (frames) in the ring; ``len(self) <= capacity``.
        frame_shape: shape of one frame, e.g. ``(3, 84, 84)`` or ``(n,)`` for states.
        frame_dtype: dtype of frames (uint8 pixels, float32 states).
        frame_stack: frames per observation; observations are ``(F*C, ...)``.
        action_dim: length of the action vector.
        seed: seed of the sampling RNG.
        chunk_size: slots per chunk file when saving.
        keep: manifests kept by ``save`` (its default).
    """

    def __init__(self, *, capacity: int, frame_shape, action_dim: int, frame_stack: int = 1,
                 frame_dtype=np.uint8, seed: int = 0, chunk_size: int = DEFAULT_CHUNK_SLOTS,
                 keep: int = DEFAULT_KEEP_MANIFESTS):
        if int(frame_stack) < 1:
            raise ConfigError(f"replay frame_stack must be >= 1, got {frame_stack}")
        if int(capacity) < int(frame_stack) + 1:
            raise ConfigError(f"replay capacity must be >= frame_stack + 1 = {frame_stack + 1}"
                              f" (one transition's frames), got {capacity}")
        if int(chunk_size) < 1 or int(keep) < 1:
            raise ConfigError(f"replay chunk_size and keep must be >= 1, "
                              f"got {chunk_size} and {keep}")
        self.capacity = int(capacity)
        self.frame_shape = tuple(int(d) for d in frame_shape)
        self.frame_dtype = np.dtype(frame_dtype)
        self.frame_stack = int(frame_stack)
        self.action_dim = int(action_dim)
        self.obs_shape = (self.frame_shape[0] * self.frame_stack, *self.frame_shape[1:])
        self.chunk_size = int(chunk_size)
        self.keep = int(keep)
        self._rng = np.random.default_rng(seed)
        # np.zeros maps untouched pages lazily: a small run of a big buffer stays small.
        self._arrays = {name: np.zeros((self.capacity, *shape), dtype)
                        for name, (shape, dtype) in self._array_specs().items()}
        self._num_chunks = math.ceil(self.capacity / self.chunk_size)
        self._reset_bookkeeping()

    def _array_specs(self) -> dict[str, tuple[tuple, np.dtype]]:
        """Per-slot arrays and their (row shape, dtype): what save() writes."""
        return {
            "frame": (self.frame_shape, self.frame_dtype),
            "action": ((self.action_dim,), np.dtype(TRANSITION_DTYPE)),
            "reward": ((), np.dtype(TRANSITION_DTYPE)),
            "discount": ((), np.dtype(TRANSITION_DTYPE)),
            "step": ((), np.dtype(STEP_DTYPE)),
        }

    def _reset_bookkeeping(self) -> None:
        self._total = 0                 # frames ever added
        self._num_keyed = 0             # present slots with step >= 1
        self._episode_open = False      # add() may follow
        self._dirty = np.zeros(self._num_chunks, bool)  # chunks written since the last save
        self._saved_dir: str | None = None  # where _chunk_files live
        self._chunk_files: dict[int, dict] = {}  # chunk -> manifest entry of its latest file

    # ------------------------------------------------------------------ adding
    def add_first(self, obs: np.ndarray) -> None:
        """Start an episode with the reset observation (its frame repeated F times)."""
        obs = self._check_obs(obs, "add_first")
        frames = obs.reshape(self.frame_stack, *self.frame_shape)
        if not (frames == frames[-1]).all():
            raise ValueError("add_first: a reset observation must repeat its first frame "
                             f"{self.frame_stack} times (the padding the buffer rebuilds)")
        self._write(frames[-1], step=0)
        self._episode_open = True

    def add(self, action, reward: float, discount: float, next_obs: np.ndarray,
            done: bool) -> None:
        """Add the transition from the previous observation; after ``done`` call add_first."""
        if not self._episode_open:
            raise RuntimeError("add: no open episode; call add_first(reset_obs) first "
                               "(also after a transition with done=True)")
        next_obs = self._check_obs(next_obs, "add")
        action = np.asarray(action, TRANSITION_DTYPE).reshape(-1)
        if action.shape != (self.action_dim,):
            raise ValueError(f"add: action has {action.size} entries, "
                             f"the buffer expects action_dim={self.action_dim}")
        prev = self._total - 1
        prev_step = int(self._arrays["step"][prev % self.capacity])
        channels = self.frame_shape[0]
        if self.frame_stack > 1:
            kept = self._frames(np.array([prev]), np.array([prev_step]), self.frame_stack - 1)
            if not np.array_equal(next_obs[:-channels], kept.reshape(next_obs[:-channels].shape)):
                raise ValueError("add: next_obs does not continue the previous observation's "
                                 "frame stack (is it the env's obs after this action?)")
        self._write(next_obs[-channels:], step=prev_step + 1, action=action,
                    reward=reward, discount=discount)
        self._episode_open = not done

    def _check_obs(self, obs, caller: str) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.shape != self.obs_shape or obs.dtype != self.frame_dtype:
            raise ValueError(f"{caller}: observation {obs.dtype} {obs.shape}, the buffer "
                             f"stores {self.frame_dtype} {self.obs_shape} (no silent casts)")
        return obs

    def _write(self, frame, step: int, action=0.0, reward=0.0, discount=0.0) -> None:
        slot = self._total % self.capacity
        a = self._arrays
        if self._total >= self.capacity and a["step"][slot] >= 1:
            self._num_keyed -= 1  # the transition into the overwritten frame is gone
        a["frame"][slot] = frame
        a["step"][slot] = step
        a["action"][slot] = action
        a["reward"][slot] = reward
        a["discount"][slot] = discount
        self._num_keyed += step >= 1
        self._dirty[slot // self.chunk_size] = True
        self._total += 1

    # ---------------------------------------------------------------- sampling
    def __len__(self) -> int:
        """Number of valid (sampleable) transitions."""
        lo = self._oldest()
        edge = np.arange(lo, min(lo + self.frame_stack, self._total))
        has_transition = self._arrays["step"][edge % self.capacity] >= 1
        return self._num_keyed - int(np.count_nonzero(has_transition & ~self._is_valid(edge)))

    def _oldest(self) -> int:
        """Logical time of the oldest present frame."""
        return max(0, self._total - self.capacity)

    def _is_valid(self, t: np.ndarray) -> np.ndarray:
        """Whether transition ``t`` (keyed by its next frame) exists with all frames present."""
        lo = self._oldest()
        step = self._arrays["step"][t % self.capacity]
        return ((t >= lo) & (t < self._total) & (step >= 1)
                & (t - np.minimum(self.frame_stack, step) >= lo))

    def _valid_indices(self) -> np.ndarray:
        """Every valid transition's logical time, ascending (tests and tools; O(capacity))."""
        window = np.arange(self._oldest(), self._total)
        return window[self._is_valid(window)]

    def _sample_indices(self, batch_size: int) -> np.ndarray:
        """Logical times of ``batch_size`` transitions drawn uniformly with replacement.

        Rejection sampling over the present window: accepted draws are uniform over valid
        transitions; each round draws enough for the known acceptance rate len/window.
        """
        num_valid = len(self)
        if num_valid == 0:
            raise ValueError("sample: the replay buffer has no complete transition yet")
        lo, hi = self._oldest(), self._total
        accepted, count = [], 0
        while count < batch_size:
            wanted = math.ceil((batch_size - count) * (hi - lo) / num_valid) + REJECTION_SLACK
            draws = self._rng.integers(lo, hi, size=wanted)
            draws = draws[self._is_valid(draws)]
            accepted.append(draws)
            count += draws.size
        return np.concatenate(accepted)[:batch_size]

    def _frames(self, newest: np.ndarray, step: np.ndarray, count: int) -> np.ndarray:
        """Frames (B, count, *frame_shape), oldest first, ending at logical times ``newest``
        whose episode positions are ``step``: frames ``newest - min(k, step)`` for
        ``k = count-1 .. 0``, so the episode's reset frame pads the start."""
        back = np.minimum(np.arange(count - 1, -1, -1)[None, :], step[:, None])
        return self._arrays["frame"][(newest[:, None] - back) % self.capacity]

    def _gather(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """The transitions keyed by logical times ``t`` (assumed valid).

        obs and next_obs share F-1 frames, so one gather of F+1 frames per transition feeds
        both (the stack of ``t - 1`` is frames ``t - min(k, step)`` for ``k = F .. 1``).
        """
        slot = t % self.capacity
        step = self._arrays["step"][slot].astype(np.int64)
        frames = self._frames(t, step, self.frame_stack + 1)
        a = self._arrays
        return {
            "obs": frames[:, :-1].reshape(len(t), *self.obs_shape),
            "action": a["action"][slot],
            "reward": a["reward"][slot][:, None],
            "discount": a["discount"][slot][:, None],
            "next_obs": frames[:, 1:].reshape(len(t), *self.obs_shape),
        }

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """A batch of uniformly drawn transitions: obs/next_obs (B, *obs_shape) in the frame
        dtype; action (B, A), reward (B, 1), discount (B, 1) float32.

        The arrays are fresh (nothing aliases the buffer), but obs and next_obs are two
        overlapping views of one gather (they share F-1 frames): treat them as read-only.
        """
        return self._gather(self._sample_indices(batch_size))

    @property
    def nbytes(self) -> int:
        """Bytes allocated for all slots (resident once the ring is full)."""
        return sum(array.nbytes for array in self._arrays.values())

    def state_dict(self) -> dict:
        """The sampling RNG state, a plain (JSON- and torch-checkpoint-safe) dict."""
        return {"rng": self._rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self._rng.bit_generator.state = state["rng"]

    # --------------------------------------------------------------- save/load
    def save(self, directory: str, keep: int | None = None) -> str:
        """Save incrementally into ``directory`` and return the committed manifest's name.

        Writes only chunks touched since the last save to (or load from) this directory,
        then commits the manifest, then deletes what the ``keep`` newest manifests don't
        use. A kill at any point leaves every earlier manifest loadable.
        """
        keep = self.keep if keep is None else int(keep)
        if keep < 1:
            raise ConfigError(f"replay save keep must be >= 1, got {keep}")
        directory = os.path.abspath(directory)
        os.makedirs(directory, exist_ok=True)
        reusable = self._chunk_files if directory == self._saved_dir else {}
        generation = storage.next_generation(directory)
        chunks = {}
        for chunk in range(self._num_filled_chunks()):
            old = reusable.get(chunk)
            if (old is not None and not self._dirty[chunk]
                    and old["rows"] == self._chunk_rows(chunk)
                    and all(os.path.isfile(os.path.join(directory, f["file"]))
                            for f in old["files"].values())):
                chunks[chunk] = old
            else:
                chunks[chunk] = self._write_chunk(directory, chunk, generation)
        manifest = self._metadata(generation)
        manifest["chunks"] = [chunks[c] for c in sorted(chunks)]
        name = storage.commit_manifest(directory, generation, manifest)
        self._chunk_files, self._saved_dir = chunks, directory
        self._dirty[:] = False
        storage.collect_garbage(directory, keep)
        return name

    def _num_filled_chunks(self) -> int:
        return math.ceil(min(self._total, self.capacity) / self.chunk_size)

    def _chunk_rows(self, chunk: int) -> int:
        filled = min(self._total, self.capacity)
        return min(self.chunk_size, filled - chunk * self.chunk_size)

    def _write_chunk(self, directory: str, chunk: int, generation: int) -> dict:
        start, rows = chunk * self.chunk_size, self._chunk_rows(chunk)
        files = {}
        for name, array in self._arrays.items():
            file = storage.chunk_name(name, chunk, generation)
            crc = storage.write_array(os.path.join(directory, file), array[start:start + rows])
            files[name] = {"file": file, "crc32": crc}
        return {"index": chunk, "start": start, "rows": rows, "files": files}

    def _metadata(self, generation: int) -> dict:
        return {
            "format": storage.FORMAT,
            "generation": generation,
            "capacity": self.capacity,
            "frame_shape": list(self.frame_shape),
            "frame_dtype": self.frame_dtype.name,
            "frame_stack": self.frame_stack,
            "action_dim": self.action_dim,
            "chunk_size": self.chunk_size,
            "total_frames": self._total,
            "episode_open": self._episode_open,
            "rng": self._rng.bit_generator.state,
        }

    def load(self, directory: str, manifest: str | None = None) -> str:
        """Replace this buffer's contents with a save; return the manifest name loaded.

        ``manifest`` is a name inside ``directory`` (or a path); default the newest.
        Chunk files are read from the manifest's directory.
        The saved capacity, frame shape/dtype, frame_stack and action_dim must equal this
        buffer's. Any problem raises CheckpointError (one line: path and problem) and
        leaves this buffer empty, never half-loaded.
        """
        path = storage.resolve_manifest(os.path.abspath(directory), manifest)
        directory = os.path.dirname(path)  # chunk files live beside their manifest
        meta = storage.read_manifest(path)
        try:
            self._check_compatible(meta, path)
            self._reset_bookkeeping()
            self._read_chunks(directory, path, meta)
            self._total = int(meta["total_frames"])
            self._episode_open = bool(meta["episode_open"])
            self._rng.bit_generator.state = meta["rng"]
        except (KeyError, TypeError, ValueError) as exc:
            self._reset_bookkeeping()
            raise CheckpointError(f"replay manifest {path} is malformed: "
                                  f"{type(exc).__name__} {exc}") from exc
        except CheckpointError:
            self._reset_bookkeeping()
            raise
        present = self._arrays["step"][: min(self._total, self.capacity)]
        self._num_keyed = int(np.count_nonzero(present >= 1))
        if int(meta["chunk_size"]) == self.chunk_size:
            self._chunk_files = {c["index"]: c for c in meta["chunks"]}
            self._saved_dir = directory
        return os.path.basename(path)

    @classmethod
    def from_directory(cls, directory: str, manifest: str | None = None,
                       **kwargs) -> "ReplayBuffer":
        """A buffer shaped as the save says, with its contents loaded (tools, inspection)."""
        meta = storage.read_manifest(storage.resolve_manifest(os.path.abspath(directory),
                                                              manifest))
        buffer = cls(capacity=meta["capacity"], frame_shape=meta["frame_shape"],
                     frame_dtype=meta["frame_dtype"], frame_stack=meta["frame_stack"],
                     action_dim=meta["action_dim"], chunk_size=meta["chunk_size"], **kwargs)
        buffer.load(directory, manifest)
        return buffer

    def _check_compatible(self, meta: dict, path: str) -> None:
        ours = {"capacity": self.capacity, "frame_shape": list(self.frame_shape),
                "frame_dtype": self.frame_dtype.name, "frame_stack": self.frame_stack,
                "action_dim": self.action_dim}
        for key, value in ours.items():
            if meta[key] != value:
                raise CheckpointError(f"replay manifest {path}: {key} is {meta[key]} in the "
                                      f"save but {value} in this buffer")

    def _read_chunks(self, directory: str, path: str, meta: dict) -> None:
        total = int(meta["total_frames"])
        filled = min(total, self.capacity)
        covered = 0
        for chunk in meta["chunks"]:
            start, rows = int(chunk["start"]), int(chunk["rows"])
            if start != covered or rows < 1:
                raise CheckpointError(f"replay manifest {path}: chunk {chunk['index']} starts "
                                      f"at slot {start}, expected {covered}")
            for name, (shape, dtype) in self._array_specs().items():
                entry = chunk["files"][name]
                data = storage.read_array(os.path.join(directory, entry["file"]),
                                          (rows, *shape), dtype, int(entry["crc32"]))
                self._arrays[name][start:start + rows] = data
            covered += rows
        if covered != filled:
            raise CheckpointError(f"replay manifest {path}: chunks cover {covered} slots, "
                                  f"{filled} were filled")
