"""The parts of ``tools/gpu_check.sh``, one process each, so that each runs under its own
timeout and a failed part leaves the others to run:

    python tools/gpu_check.py PART --mode gpu|cpu --work DIR

writes the part's one JSON object to ``DIR/PART.json`` (``part``, ``ok``, ``seconds``, what
it measured, or ``error``) and prints it as its last line. ``--mode cpu`` runs the same code
at tiny sizes on a CPU (the test of the check's plumbing). Parts, in order:

- ``install``: the gathered wheels (``tools/gather_gpu_wheels.py``) into a folder the other
  parts find on ``PYTHONPATH``, unless the imports already work; on a GPU machine, the GL
  loaders where ``ldconfig`` lacks ``libEGL.so.1`` or both ``libOpenGL.so.0`` and ``libGL.so.1``;
- ``device``: GPU, driver, torch, CUDA, cuDNN, the packages and the trainer's GPU switches;
- ``render``: the OpenGL vendor and renderer a task renders with, ms per 84x84 frame, ms
  per env step (action repeat's physics steps and the frame);
- ``update``: ms per update of ours and of the official-flow reference on this device, and
  the speedup, for the default config and bf16 (``tools/bench_update.py``);
- ``syncs``: in the real training loop, the host's reads of device tensors per update (each a
  sync on a GPU; ``simsr.testing.HostReads``), the syncs CUDA itself reports
  (``torch.cuda.set_sync_debug_mode``) and the host-to-device copies' ms per update (the
  profiler's memcpy records);
- ``train``: ``python -m simsr.train`` for 11k frames (evaluations at 0 and 10k, checkpoints)
  and its frames per second;
- ``load``: that run's checkpoint loaded weights-only on the CPU (the shell hides CUDA);
- ``resume``: the same command continued to 12k frames;
- ``exact_resume``: with ``trainer.deterministic=true``, a run stopped at its checkpoint and
  continued ends bit-identical to an uninterrupted one (checkpoint and eval.csv);
- ``summary`` (``--summary``): one line over the parts' lines.

The module imports only the standard library at the top, so that ``install``, ``summary`` and
the line of a part that died (``--failed PART --error TEXT``) need no other package.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import time
import traceback
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TOOLS = REPO / "tools"
PARTS = ("install", "device", "render", "update", "syncs", "train", "load", "resume", "exact_resume")
HUGE = 2**31 - 1  # "never" for a frame schedule (the schema's largest integer)


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How big each part runs: the GPU check's, and tiny ones for a CPU."""

    accelerator: str
    experiment: str
    extra: tuple[str, ...]  # overrides every run of the check takes
    render_frames: int
    bench_update: tuple[str, ...]
    sync_seed_steps: int
    sync_warmup: int
    sync_updates: int
    train: tuple[str, ...]
    train_frames: int
    train_evals: tuple[int, ...]
    resume_frames: int
    exact: tuple[str, ...]
    exact_frames: int  # the stopped run's; the uninterrupted one runs twice as far


GPU = Sizes(
    accelerator="gpu",
    experiment="cartpole_swingup",  # 84x84, action repeat 8, batch 128: the README's command
    extra=("trainer.accelerator=gpu", "trainer.progress_bar=false"),
    render_frames=300,
    bench_update=("--reps", "3", "--pairs", "5", "--warmup", "3"),
    sync_seed_steps=100,
    sync_warmup=20,
    sync_updates=100,
    train=("trainer.eval_every_frames=10000", "trainer.checkpoint_every_frames=10000"),
    train_frames=11000,
    train_evals=(0, 10000),
    resume_frames=12000,
    exact=(
        "trainer.deterministic=true",
        "trainer.seed_steps=100",
        "trainer.eval_every_frames=2000",
        "trainer.eval_episodes=1",
        "trainer.checkpoint_every_frames=2000",
    ),
    exact_frames=2000,
)
CPU = Sizes(
    accelerator="cpu",
    experiment="smoke",  # 32x32, small nets
    extra=("trainer.accelerator=cpu", "trainer.progress_bar=false", "trainer.num_threads=1"),
    render_frames=20,
    bench_update=(
        *("--reps", "1", "--pairs", "1", "--warmup", "1", "--threads", "1", "--batch-size", "8"),
        *("--override", "experiment=smoke"),
    ),
    sync_seed_steps=20,
    sync_warmup=2,
    sync_updates=10,
    train=(
        "trainer.seed_steps=100",
        "trainer.eval_every_frames=1000",
        "trainer.eval_episodes=1",
        "trainer.checkpoint_every_frames=1000",
        "agent.batch_size=8",
    ),
    train_frames=1100,
    train_evals=(0, 1000),
    resume_frames=1200,
    exact=(
        "trainer.deterministic=true",
        "trainer.seed_steps=100",
        "trainer.eval_every_frames=1000",
        "trainer.eval_episodes=1",
        "trainer.checkpoint_every_frames=1000",
        "agent.batch_size=8",
    ),
    exact_frames=1000,
)


class CheckFailed(Exception):
    """What a part found wrong: its line says so (ok false), with what it measured."""

    def __init__(self, message: str, **found):
        super().__init__(message)
        self.found = found


# --------------------------------------------------------------------------- helpers


def simsr_train(run_dir: Path, overrides, sizes: Sizes) -> tuple[float, str]:
    """``python -m simsr.train`` into ``run_dir`` (its output goes to this part's log); ->
    (seconds, stdout)."""
    command = [
        sys.executable,
        "-m",
        "simsr.train",
        f"hydra.run.dir={run_dir}",
        f"experiment={sizes.experiment}",
        *sizes.extra,
        *overrides,
    ]
    print("$", " ".join(command), flush=True)
    start = time.perf_counter()
    result = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    print(result.stdout, result.stderr, sep="\n", flush=True)
    if result.returncode != 0:
        last = (result.stderr.strip() or result.stdout.strip() or "no output").splitlines()[-1]
        raise CheckFailed(f"python -m simsr.train exited with status {result.returncode}: {last}")
    return seconds, result.stdout


def eval_rows(run_dir: Path) -> list[list[str]]:
    path = run_dir / "eval.csv"
    return [row.split(",") for row in path.read_text().splitlines()[1:]] if path.exists() else []


def checkpoints(run_dir: Path) -> list[Path]:
    from simsr import checkpoint

    return checkpoint.list_checkpoints(run_dir / checkpoint.CHECKPOINT_DIR)


def run_state(run_dir: Path) -> dict:
    path = run_dir / "status.json"
    return json.loads(path.read_text()) if path.exists() else {}


NUMERICS = re.compile(r"gl|gpu|cuda|cudnn|egl|tf32|matmul|determin|benchmark|renderer|vendor", re.IGNORECASE)


def provenance_fields(run_dir: Path) -> dict:
    """The newest launch's provenance entry, flattened, where a key names the GPU, GL or
    numerics (read generically: whatever fields provenance.json has)."""
    path = run_dir / "provenance.json"
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    entries = data.get("launches", data) if isinstance(data, dict) else data
    entry = entries[-1] if isinstance(entries, list) and entries else data
    flat = {}

    def walk(node, prefix):
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}{key}.")
        else:
            key = prefix[:-1]
            if NUMERICS.search(key):
                flat[key] = node

    walk(entry, "")
    return flat


def median_tb_fps(run_dir: Path) -> float | None:
    """The median of the run's logged ``train/fps`` (the collector's, between log points)."""
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    except ImportError:
        return None
    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    if "train/fps" not in acc.Tags().get("scalars", []):
        return None
    values = [e.value for e in acc.Scalars("train/fps")]
    return round(statistics.median(values), 1) if values else None


def differences(a, b, where="") -> list[str]:
    """Where two checkpoint payloads differ (tensors compared bit for bit)."""
    import numpy as np
    import torch

    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where} keys"]
        return [d for k in a for d in differences(a[k], b[k], f"{where}.{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{where} length"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{where}[{i}]")]
    if torch.is_tensor(a) and torch.is_tensor(b):
        return [] if a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b) else [where]
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return [] if a.dtype == b.dtype and np.array_equal(a, b) else [where]
    return [] if a == b else [where]


@contextmanager
def extra_callback(callback):
    """Every Lightning Trainer fitted inside takes ``callback`` too (as tools/bench_loop.py
    adds its probes): the real run, built by ``simsr.train``, and one more observer."""
    import lightning as L

    original = L.Trainer.fit

    def fit(trainer, *args, **kwargs):
        trainer.callbacks.append(callback)
        return original(trainer, *args, **kwargs)

    L.Trainer.fit = fit
    try:
        yield
    finally:
        L.Trainer.fit = original


def nvidia_smi() -> dict:
    try:
        out = subprocess.run(
            ["nvidia-smi", "--query-gpu=name,driver_version,memory.total", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    name, driver, memory = (field.strip() for field in out.splitlines()[0].split(","))
    return {"nvidia_smi_gpu": name, "driver": driver, "nvidia_smi_memory": memory}


# --------------------------------------------------------------------------- parts

WHEEL_IMPORTS = "import dm_control.suite, dm_env, hydra, mujoco, omegaconf, OpenGL, simsr.train"


def part_install(sizes: Sizes, work: Path, wheels: Path, site: Path) -> dict:
    """The gathered wheels into ``site`` (first on the other parts' PYTHONPATH), unless what
    they provide imports already; the GL loaders where the GPU machine has none."""
    out = {}
    if sizes.accelerator == "gpu":
        out["gl_loaders"] = gl_loaders(wheels / "gl")

    def imports() -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", WHEEL_IMPORTS], capture_output=True, text=True)

    if imports().returncode == 0:
        return {**out, "wheels": "skipped: the imports work already"}
    found = sorted(wheels.glob("*.whl"))
    if not found:
        raise CheckFailed(f"the trainer's packages do not import and {wheels} has no wheels", **out)
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile"]
    pip += ["--no-cache-dir", "--upgrade", "--target", str(site), *map(str, found)]
    subprocess.run(pip, check=True)
    check = imports()
    if check.returncode != 0:
        raise CheckFailed(f"after installing {len(found)} wheels: {check.stderr.strip().splitlines()[-1]}")
    return {**out, "wheels": [p.name for p in found], "site": str(site)}


def gl_loaders(debs: Path) -> str:
    """libglvnd's loaders (libEGL.so.1, libOpenGL.so.0) from the gathered packages, unpacked
    into / where ldconfig lacks one (the GPU machine starts bare each time). PyOpenGL's EGL
    platform loads libEGL.so.1 and then libOpenGL.so.0 or libGL.so.1."""
    listed = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    if "libEGL.so.1" in listed and ("libOpenGL.so.0" in listed or "libGL.so.1" in listed):
        return "present"
    packages = sorted(debs.glob("*.deb"))
    if not packages:
        return "missing (no gathered packages)"
    for deb in packages:
        subprocess.run(["dpkg", "-x", str(deb), "/"], check=True)
    subprocess.run(["ldconfig"], check=True)
    return f"unpacked {len(packages)} packages"


def part_device(sizes: Sizes, work: Path) -> dict:
    import torch
    from omegaconf import OmegaConf

    from simsr.config import compose
    from simsr.provenance import cpu_model

    composed = compose([f"experiment={sizes.experiment}", *sizes.extra])  # as the check's runs are
    trainer = OmegaConf.to_container(composed.trainer, enum_to_str=True)
    switches = {k: v for k, v in trainer.items() if NUMERICS.search(k) or k == "accelerator"}
    packages = {}
    for name in ("mujoco", "dm-control", "lightning", "hydra-core", "omegaconf", "numpy", "PyOpenGL"):
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            packages[name] = None
    out = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "cuda_available": torch.cuda.is_available(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "packages": packages,
        "trainer_gpu_settings": switches,
        "env": {k: os.environ.get(k) for k in ("CUDA_VISIBLE_DEVICES", "MUJOCO_GL", "MUJOCO_EGL_DEVICE_ID")},
    }
    if sizes.accelerator != "gpu":
        return out
    if not torch.cuda.is_available():
        raise CheckFailed(f"torch {torch.__version__} sees no CUDA GPU", **out)
    props = torch.cuda.get_device_properties(0)
    return {
        **out,
        "gpu": props.name,
        "gpus_visible": torch.cuda.device_count(),
        "capability": f"{props.major}.{props.minor}",
        "memory_gb": round(props.total_memory / 2**30, 1),
        "cudnn": torch.backends.cudnn.version(),
        **nvidia_smi(),
    }


SOFTWARE_GL = ("llvmpipe", "softpipe", "swrast", "software")


def part_render(sizes: Sizes, work: Path) -> dict:
    import numpy as np
    from omegaconf import OmegaConf

    from simsr.config import compose
    from simsr.envs import make_env
    from simsr.envs.rendering import FrameRenderer

    cfg = compose([f"experiment={sizes.experiment}", "env.image_size=84", "env.render_quality=default"])
    env = make_env(seed=1, **OmegaConf.to_container(cfg.env, resolve=True, enum_to_str=True))
    with env:
        env.reset()
        gl = env.gl_info() or {}
        rng = np.random.default_rng(0)
        steps = []
        for _ in range(sizes.render_frames):
            action = rng.uniform(-1, 1, env.action_dim).astype(np.float32)
            start = time.perf_counter()
            _, _, _, done = env.step(action)
            steps.append(time.perf_counter() - start)
            if done:
                env.reset()
        renderer = FrameRenderer(env.physics, 84, 84, env.camera_id, env.render_quality)
        frames = []
        for _ in range(sizes.render_frames + 1):
            start = time.perf_counter()
            frame = renderer.render()
            frames.append(time.perf_counter() - start)
        renderer.close()
    out = {
        "gl": gl,
        "task": f"{env.domain}_{env.task}",
        "ms_per_frame": round(statistics.median(frames[1:]) * 1e3, 3),
        "first_frame_ms": round(frames[0] * 1e3, 1),
        "ms_per_env_step": round(statistics.median(steps) * 1e3, 3),
        "action_repeat": env.action_repeat,
        "frame_mean": round(float(np.asarray(frame).mean()), 1),
        "env": {k: os.environ.get(k) for k in ("MUJOCO_GL", "MUJOCO_EGL_DEVICE_ID", "PYOPENGL_PLATFORM")},
    }
    software = any(word in gl.get("renderer", "").lower() for word in SOFTWARE_GL)
    out["renders_on_gpu"] = not software
    if sizes.accelerator == "gpu" and software:
        raise CheckFailed(f"renders on the CPU ({gl.get('renderer')}), not the GPU", **out)
    return out


def part_update(sizes: Sizes, work: Path) -> dict:
    sys.path.insert(0, str(TOOLS))
    import bench_update
    from simsr.config import compose

    agent = compose([f"experiment={sizes.experiment}"]).agent
    bf16 = "bf16+cl" if agent.channels_last else "bf16"  # the default's switches, bf16 instead of fp32
    result = bench_update.main(
        [*sizes.bench_update, "--accelerator", sizes.accelerator, "--variants", f"default,{bf16}"]
    )
    keys = ("ms_per_update", "speedup", "precision", "channels_last", "encoder_update", "cuda_peak_mb")
    return {
        "reference_ms_per_update": result["reference_ms_per_update"],
        "variants": {row["variant"]: {k: row[k] for k in keys} for row in result["variants"]},
        "batch_size": result["batch_size"],
        "obs_shape": result["obs_shape"],
        "cuda_max_memory_allocated_mb": result["cuda_max_memory_allocated_mb"],
        **{k: result.get(k) for k in ("gpu", "cudnn_benchmark", "matmul_precision", "torch_threads")},
    }


SYNC_WARNING = "synchronizing CUDA operation"


def part_syncs(sizes: Sizes, work: Path) -> dict:
    import warnings

    import torch
    from lightning.pytorch.callbacks import Callback
    from torch.profiler import ProfilerActivity, profile

    from simsr.config import compose
    from simsr.testing import HostReads
    from simsr.train import train

    cuda = sizes.accelerator == "gpu"
    base = [f"experiment={sizes.experiment}", *sizes.extra]
    repeat = int(compose(base).env.action_repeat)
    first, updates = sizes.sync_warmup, sizes.sync_updates
    cfg = compose(
        [
            *base,
            f"trainer.seed_steps={sizes.sync_seed_steps}",
            f"trainer.total_frames={(sizes.sync_seed_steps + first + updates + 2) * repeat}",
            f"trainer.eval_every_frames={HUGE}",
            "trainer.eval_at_start=false",
            f"trainer.checkpoint_every_frames={HUGE}",
        ]
    )
    reads = HostReads(active=False)
    activities = [ProfilerActivity.CPU, *([ProfilerActivity.CUDA] if cuda else [])]
    profiler = profile(activities=activities)

    class Window(Callback):
        """From the start of update ``first`` to that of update ``first + updates``: each
        span holds one update and the collector's env step after it. (Counts its own
        calls: reading the agent's update counter would be a sync itself.)"""

        def __init__(self, caught):
            self.caught, self.calls, self.seen, self.syncs = caught, 0, 0, 0
            self.marks: list[tuple[int, int, int]] = []

        def on_train_batch_start(self, *args, **kwargs):
            i = self.calls
            self.calls += 1
            if i == first:
                reads.active = True
                profiler.start()
                if cuda:
                    torch.cuda.set_sync_debug_mode("warn")
            if first <= i <= first + updates:
                new = self.caught[self.seen :]
                self.seen += len(new)
                self.syncs += sum(SYNC_WARNING in str(w.message) for w in new)
                self.marks.append((reads.total(), reads.total(device_only=True), self.syncs))
            if i == first + updates:
                self.stop()

        def stop(self):
            if reads.active:
                reads.active = False
                if cuda:
                    torch.cuda.set_sync_debug_mode(0)
                profiler.stop()

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        window = Window(caught)
        with reads, extra_callback(window):
            train(cfg, work / "syncs")
        window.stop()
    spans = list(zip(window.marks, window.marks[1:]))
    if not spans:
        raise CheckFailed(f"the run ended after {window.calls} updates, before the window of {first}+")
    n = len(spans)
    per_update = [b[0] - a[0] for a, b in spans]
    per_update_device = [b[1] - a[1] for a, b in spans]
    copies = {}
    for event in profiler.key_averages():
        if "Memcpy" in event.key:
            device_us = getattr(event, "device_time_total", None)
            if device_us is None:
                device_us = event.cuda_time_total
            copies[event.key] = {"ms_per_update": round(device_us / 1e3 / n, 4), "copies": event.count / n}
    h2d = [c["ms_per_update"] for key, c in copies.items() if "HtoD" in key]
    kinds = reads.device_reads if cuda else reads.reads
    return {
        "updates": n,
        "log_every_updates": int(cfg.trainer.log_every_updates),
        "host_reads_per_update": round(sum(per_update) / n, 3),
        "device_reads_per_update": round(sum(per_update_device) / n, 3),
        "reads_min_max": [min(per_update), max(per_update)],
        "reads_by_kind_per_update": {k: round(v / n, 3) for k, v in sorted(kinds.items())},
        "cuda_syncs_per_update": round(window.marks[-1][2] / n, 3) if cuda else None,
        "h2d_ms_per_update": round(sum(h2d), 4) if cuda else None,
        "memcpy": copies,
    }


def part_train(sizes: Sizes, work: Path) -> dict:
    run_dir = work / "train"
    shutil.rmtree(run_dir, ignore_errors=True)
    seconds, _ = simsr_train(run_dir, [*sizes.train, f"trainer.total_frames={sizes.train_frames}"], sizes)
    evals = [int(row[0]) for row in eval_rows(run_dir)]
    state = run_state(run_dir)
    out = {
        "frames": state.get("frames"),
        "run_seconds": round(seconds, 1),
        "fps_wall": round(sizes.train_frames / seconds, 1),
        "fps_logged_median": median_tb_fps(run_dir),
        "evaluations": {row[0]: float(row[1]) for row in eval_rows(run_dir)},
        "checkpoints": [p.name for p in checkpoints(run_dir)],
        "provenance": provenance_fields(run_dir),
    }
    if tuple(evals) != sizes.train_evals or not out["checkpoints"] or state.get("state") != "complete":
        raise CheckFailed(
            f"expected evaluations at {list(sizes.train_evals)}, a checkpoint and a complete run; "
            f"got {evals}, {out['checkpoints']}, {state.get('state')}",
            **out,
        )
    return out


def part_load(sizes: Sizes, work: Path) -> dict:
    import numpy as np
    import torch

    from simsr.agent import load_agent

    if not checkpoints(work / "train"):
        raise CheckFailed("no checkpoint: the train part did not write one")
    path, payload, typed, agent = load_agent(work / "train")
    devices = sorted({t.device.type for t in [*agent.parameters(), *agent.buffers()]})
    action = agent.act(np.zeros(tuple(payload["obs_shape"]), dtype=np.uint8), sample=False)
    cuda_rng = payload["rng"].get("cuda")
    out = {
        "checkpoint": path.name,
        "frames": payload["frames"],
        "trained_on": str(payload["config"]["trainer"]["accelerator"]),
        "cuda_visible": torch.cuda.is_available(),
        "devices": devices,
        "parameters": sum(p.numel() for p in agent.parameters()),
        "action": [round(float(a), 4) for a in action],
        "rng_cuda": None if cuda_rng is None else type(cuda_rng).__name__,
    }
    if devices != ["cpu"] or not np.all(np.isfinite(action)):
        raise CheckFailed(f"loaded onto {devices}, action {action}", **out)
    return out


def part_resume(sizes: Sizes, work: Path) -> dict:
    run_dir = work / "train"
    if not checkpoints(run_dir):
        raise CheckFailed("no checkpoint: the train part did not write one")
    overrides = [*sizes.train, f"trainer.total_frames={sizes.resume_frames}"]
    seconds, stdout = simsr_train(run_dir, overrides, sizes)
    resumed = [line for line in stdout.splitlines() if "resuming from" in line]
    state = run_state(run_dir)
    out = {
        "resumed": resumed[-1] if resumed else None,
        "frames": state.get("frames"),
        "run_seconds": round(seconds, 1),
        "checkpoints": [p.name for p in checkpoints(run_dir)],
    }
    if not resumed or state.get("state") != "complete" or (state.get("frames") or 0) < sizes.resume_frames:
        raise CheckFailed("the run did not resume from its checkpoint to the end", **out)
    return out


def part_exact_resume(sizes: Sizes, work: Path) -> dict:
    from simsr import checkpoint

    half, full = sizes.exact_frames, 2 * sizes.exact_frames
    straight, parted = work / "exact_straight", work / "exact_parted"
    for run_dir in (straight, parted):
        shutil.rmtree(run_dir, ignore_errors=True)
    seconds = {
        "straight": simsr_train(straight, [*sizes.exact, f"trainer.total_frames={full}"], sizes)[0],
        "stopped": simsr_train(parted, [*sizes.exact, f"trainer.total_frames={half}"], sizes)[0],
        "resumed": simsr_train(parted, [*sizes.exact, f"trainer.total_frames={full}"], sizes)[0],
    }
    name = checkpoint.checkpoint_name(full)
    a = checkpoint.read(straight / checkpoint.CHECKPOINT_DIR / name)
    b = checkpoint.read(parted / checkpoint.CHECKPOINT_DIR / name)
    differ = differences(
        {k: v for k, v in a.items() if k != "replay_manifest"},
        {k: v for k, v in b.items() if k != "replay_manifest"},
    )
    same_evals = (straight / "eval.csv").read_text() == (parted / "eval.csv").read_text()
    out = {
        "frames": [half, full],
        "run_seconds": {k: round(v, 1) for k, v in seconds.items()},
        "checkpoint_differences": differ[:10],
        "differing_entries": len(differ),
        "eval_csv_identical": same_evals,
        "bit_exact": not differ and same_evals,
    }
    if not out["bit_exact"]:
        raise CheckFailed("the resumed run differs from the uninterrupted one", **out)
    return out


# --------------------------------------------------------------------------- lines


def line(part: str, ok: bool, seconds: float, **fields) -> dict:
    return {"part": part, "ok": ok, "seconds": round(seconds, 1), **fields}


def summary(work: Path, mode: str, selected: tuple[str, ...] = PARTS) -> dict:
    """One line over the parts' lines: ok when every selected part has an ok line."""
    lines = []
    path = work / "gpu_check.jsonl"
    if path.exists():
        lines = [json.loads(text) for text in path.read_text().splitlines() if text.strip()]
    parts = {entry["part"]: entry["ok"] for entry in lines if entry.get("part") != "summary"}
    missing = [p for p in selected if p not in parts]
    return line(
        "summary",
        bool(parts) and all(parts.values()) and not missing,
        sum(entry.get("seconds", 0) for entry in lines),
        mode=mode,
        parts=parts,
        selected=list(selected),
        failed=[p for p, ok in parts.items() if not ok] + missing,
    )


def run_part(name: str, sizes: Sizes, work: Path, args) -> dict:
    start = time.perf_counter()
    try:
        if name == "install":
            found = part_install(sizes, work, args.wheels, args.site)
        else:
            found = globals()[f"part_{name}"](sizes, work)
        return line(name, True, time.perf_counter() - start, mode=sizes.accelerator, **found)
    except CheckFailed as failed:
        found = {"mode": sizes.accelerator, **failed.found}
        return line(name, False, time.perf_counter() - start, error=str(failed), **found)
    except Exception as exc:  # noqa: BLE001 (a part's failure is its line; the others go on)
        traceback.print_exc()
        text = f"{type(exc).__name__}: {exc}".strip().splitlines()[0]
        return line(name, False, time.perf_counter() - start, error=text)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("part", nargs="?", choices=PARTS)
    p.add_argument("--mode", choices=["gpu", "cpu"], default="gpu")
    p.add_argument("--work", type=Path, required=True, help="where runs, logs and the parts' lines go")
    p.add_argument("--wheels", type=Path, default=REPO / "gpu_wheels")
    p.add_argument("--site", type=Path, default=Path("/tmp/simsr_gpu_site"))
    p.add_argument("--summary", action="store_true", help="print the summary line of the parts so far")
    p.add_argument("--parts", default=",".join(PARTS), help="with --summary: the parts that were to run")
    p.add_argument("--failed", metavar="PART", help="print the line of a part that left none")
    p.add_argument("--error", default="", help="with --failed: what happened")
    args = p.parse_args(argv)
    if args.summary:
        selected = tuple(args.parts.split(","))
        unknown = [part for part in selected if part not in PARTS]
        if unknown:
            p.error(f"unknown part {unknown[0]!r} in --parts; the choices are {','.join(PARTS)}")
        print(json.dumps(summary(args.work, args.mode, selected)))
        return
    if args.failed:
        print(json.dumps(line(args.failed, False, 0.0, error=args.error)))
        return
    if args.part is None:
        p.error("name a part, or --summary, or --failed PART")
    result = run_part(args.part, GPU if args.mode == "gpu" else CPU, args.work.resolve(), args)
    text = json.dumps(result, default=str)
    (args.work / f"{args.part}.json").write_text(text + "\n")
    print(text, flush=True)


if __name__ == "__main__":
    main()
