"""Gather what a GPU machine without a package registry needs to run the trainer, into
``gpu_wheels/`` (git-ignored), for ``tools/gpu_check.sh`` to install there.

Such a machine (docs/gpu.md) has Python 3.12 with CUDA torch, lightning and the usual
scientific stack (numpy, scipy, absl-py, lxml, pyparsing, PyYAML, tqdm, tensorboard,
matplotlib, imageio, ...). What ``simsr.train``, its checkpoints and the GPU check import beyond
that, for Linux x86_64 and that Python:

- ``mujoco`` and ``mujoco-core`` (the physics and renderer), ``PyOpenGL`` (dm_control's EGL);
- ``dm-control`` (the suite), ``dm-env`` (its time steps);
- ``hydra-core``, ``omegaconf`` and ``antlr4-python3-runtime`` (only an sdist on PyPI: built
  here into a pure-Python wheel);
- NVIDIA's EGL needs the GL vendor-neutral loaders (libglvnd: ``libEGL.so.1``, ``libOpenGL``);
  images without them get Debian's packages, ``gl/*.deb``, which the check unpacks only where
  ``ldconfig`` lacks ``libEGL.so.1`` or both ``libOpenGL.so.0`` and ``libGL.so.1``.

dm_control's other requirements (glfw, labmaze, dm-tree) and mujoco's studio are not imported
by the suite or the trainer: they stay behind, and the verification below imports the trainer
with them blocked. Wheels are installed there with ``--no-deps``. Versions are this checkout's
``.venv``'s, the ones its tests pass with.

If the wheels pass 60 MiB together, dm_control's wheel is repacked without what no suite task
loads (the locomotion and soccer walkers and arenas, Blender sources, test models, a picture
of the domains), then installed into a temporary folder and checked: the suite imports from
it, every task the experiments use loads, and a frame renders. Idempotent: what is there at
the right version is kept. The folder's size is printed last; it must stay under 60 MiB (the
tool that copies a working tree to the GPU machine takes 64 MiB a call).

    .venv/bin/python tools/gather_gpu_wheels.py            # -> gpu_wheels/
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEVICE_PYTHON = "3.12"  # python3 of the GPU machines' image
PLATFORMS = [
    "manylinux_2_28_x86_64",
    "manylinux_2_27_x86_64",
    "manylinux_2_17_x86_64",
    "manylinux2014_x86_64",
    "manylinux1_x86_64",
]
WHEELS = ["mujoco", "mujoco-core", "dm-control", "dm-env", "hydra-core", "omegaconf", "PyOpenGL"]
SDISTS = ["antlr4-python3-runtime"]  # no wheel on PyPI; pure Python
GL_DEBS = ["libegl1", "libglvnd0", "libopengl0", "libgl1", "libglx0", "libgles2"]
LIMIT_MIB = 60
# dm_control files that no suite task reads (composer's walkers and arenas, tests' models, docs)
DM_CONTROL_UNUSED = (
    "dm_control/locomotion/",
    "dm_control/blender/",
    "dm_control/mujoco/testing/assets/",
    "dm_control/suite/all_domains.png",
)
# installed here (for the tests) but not carried: the verification refuses to import them
NOT_CARRIED = ("glfw", "labmaze", "tree", "mujoco.studio", "mujoco_studio_wasm", "av", "imageio_ffmpeg")


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def wanted_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def wheels_of(dest: Path, name: str) -> list[tuple[Path, str]]:
    """(file, version) of each wheel of ``name`` in ``dest``."""
    out = []
    for path in dest.glob("*.whl"):
        dist, version = path.name.split("-")[:2]
        if normalise(dist) == normalise(name):
            out.append((path, version))
    return out


def pip(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "pip", *args], check=True)


def fetch(dest: Path, name: str, build: bool) -> Path:
    """The wheel of ``name`` at this checkout's version, downloaded (or built from the sdist)
    unless already there; wheels of other versions go (two versions stop an install)."""
    version = wanted_version(name)
    have = wheels_of(dest, name)
    keep = [p for p, v in have if version is None or v == version]
    for path, _ in have:
        if path not in keep:
            path.unlink()
    if keep:
        return keep[0]
    spec = f"{name}=={version}" if version else name
    if build:
        pip("wheel", "-q", "--no-deps", "--wheel-dir", str(dest), spec)
    else:
        platforms = [arg for p in PLATFORMS for arg in ("--platform", p)]
        pip(
            "download", "-q", "--no-deps", "--only-binary=:all:", "--implementation", "cp",
            "--python-version", DEVICE_PYTHON, *platforms, "--dest", str(dest), spec,
        )  # fmt: skip
    (path, _), *_ = wheels_of(dest, name)
    return path


def is_trimmed(wheel: Path) -> bool:
    with zipfile.ZipFile(wheel) as z:
        return not any(n.startswith(DM_CONTROL_UNUSED) for n in z.namelist())


def trim(wheel: Path) -> None:
    """Repack ``wheel`` without DM_CONTROL_UNUSED (and their RECORD lines), in place."""
    tmp = wheel.with_suffix(".tmp")
    with zipfile.ZipFile(wheel) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as out:
        for info in src.infolist():
            if info.filename.startswith(DM_CONTROL_UNUSED):
                continue
            data = src.read(info)
            if info.filename.endswith(".dist-info/RECORD"):
                lines = data.decode().splitlines(keepends=True)
                data = "".join(line for line in lines if not line.startswith(DM_CONTROL_UNUSED)).encode()
            out.writestr(info, data)
    os.replace(tmp, wheel)


VERIFY = r"""
import sys
for name in {blocked!r}:  # as if not installed: import fails, importlib.util.find_spec is None
    sys.modules[name] = None
import dm_control
assert dm_control.__file__.startswith({site!r}), dm_control.__file__
import simsr.agent, simsr.build, simsr.checkpoint, simsr.cli, simsr.testing, simsr.train  # noqa
import lightning.pytorch.loggers, tensorboard, torch.profiler  # noqa
sys.path.insert(0, {tools!r})
import bench_loop, bench_update, gpu_check  # noqa
from dm_control import suite
for domain, task in {tasks!r}:
    suite.load(domain, task)
frame = suite.load("cartpole", "swingup").physics.render(84, 84, camera_id=0)
assert frame.shape == (84, 84, 3) and frame.any()
print("verified: dm_control from", dm_control.__file__, "; tasks:", len({tasks!r}))
"""


def experiment_tasks() -> list[tuple[str, str]]:
    """The (domain, task) of every experiment config, and the check's cartpole swingup."""
    tasks = {("cartpole", "swingup")}
    for path in (REPO / "conf" / "experiment").rglob("*.yaml"):
        text = path.read_text()
        domain, task = re.search(r"^\s+domain: (\w+)", text, re.M), re.search(r"^\s+task: (\w+)", text, re.M)
        if domain and task:
            tasks.add((domain.group(1), task.group(1)))
    return sorted(tasks)


def verify(wheel: Path) -> None:
    """Install the (trimmed) dm_control alone into a temporary folder, put it first on the path
    of this checkout's python, and import and load from it what the GPU check does, refusing
    the packages that are not carried."""
    with tempfile.TemporaryDirectory(prefix="gpu_wheels_verify_") as site:
        pip("install", "-q", "--no-deps", "--no-compile", "--target", site, str(wheel))
        tools = str(REPO / "tools")
        code = VERIFY.format(blocked=NOT_CARRIED, site=site, tasks=experiment_tasks(), tools=tools)
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([site, str(REPO / "src")]),
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            "OMP_NUM_THREADS": "1",
        }
        subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=REPO)


def gather_gl(dest: Path) -> None:
    """Debian's libglvnd packages (amd64) into dest/gl, unless there; apt's lists in /tmp."""
    gl = dest / "gl"
    gl.mkdir(exist_ok=True)
    missing = [name for name in GL_DEBS if not list(gl.glob(f"{name}_*.deb"))]
    if not missing:
        return
    if shutil.which("apt-get") is None:
        print(f"gather_gpu_wheels: no apt-get here: {', '.join(missing)} not gathered", file=sys.stderr)
        return
    lists = Path(tempfile.gettempdir()) / "simsr-apt-amd64"
    (lists / "partial").mkdir(parents=True, exist_ok=True)
    opts = ["-q", "-oAPT::Architecture=amd64", "-oAPT::Architectures=amd64", f"-oDir::State::Lists={lists}"]
    subprocess.run(["apt-get", *opts, "update"], check=True, stdout=subprocess.DEVNULL)
    subprocess.run(["apt-get", *opts, "download", *missing], check=True, cwd=gl, stdout=subprocess.DEVNULL)


def mib(path: Path) -> float:
    return path.stat().st_size / 2**20


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dest", type=Path, default=REPO / "gpu_wheels")
    p.add_argument("--no-gl", action="store_true", help="skip the GL loader packages")
    args = p.parse_args(argv)
    absent = [name for name in WHEELS + SDISTS if wanted_version(name) is None]
    if absent:  # the versions come from this interpreter's packages: without them none is pinned
        sys.exit(
            f"gather_gpu_wheels: {', '.join(absent)} not installed for {sys.executable}; "
            "run it with the project's interpreter: .venv/bin/python tools/gather_gpu_wheels.py"
        )
    dest = args.dest.resolve()
    dest.mkdir(parents=True, exist_ok=True)

    wheels = {name: fetch(dest, name, build=False) for name in WHEELS}
    wheels.update({name: fetch(dest, name, build=True) for name in SDISTS})
    if not args.no_gl:
        gather_gl(dest)

    dm_control = wheels["dm-control"]
    total = sum(mib(p) for p in dest.rglob("*") if p.is_file())
    if total >= LIMIT_MIB and not is_trimmed(dm_control):
        print(f"gather_gpu_wheels: {total:.1f} MiB: repacking {dm_control.name} without {DM_CONTROL_UNUSED}")
        trim(dm_control)
    verify(dm_control)

    files = sorted(p for p in dest.rglob("*") if p.is_file())
    for path in files:
        print(f"{mib(path):8.2f} MiB  {path.relative_to(dest)}")
    total = sum(mib(p) for p in files)
    shown = dest.relative_to(REPO) if dest.is_relative_to(REPO) else dest
    print(f"{total:8.2f} MiB  {shown}/ in all (limit {LIMIT_MIB} MiB)")
    if total >= LIMIT_MIB:
        sys.exit(f"gather_gpu_wheels: {total:.1f} MiB is over the {LIMIT_MIB} MiB limit")


if __name__ == "__main__":
    main()
