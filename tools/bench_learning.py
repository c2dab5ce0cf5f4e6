"""Run one learning benchmark and record its evaluation curve under benchmarks/results/.

Runs ``python -m simsr.train experiment=<experiment> seed=<N> [overrides...]`` in a
subprocess (the user's command, unchanged but for its run directory), streams its output
to this process's stdout, and when it ends copies the run's ``eval.csv`` to

    benchmarks/results/<experiment>/<objective>[-<variant>]/seed<N>.csv

with a sidecar ``seed<N>.json``: the command, the machine (CPU model, cores, torch threads,
GPU), wall time, git commit (and whether the tree had local changes), torch version, the
resolved speed switches, and the final and at-100k-frames evaluation returns. Paths in
the record (the command's ``hydra.run.dir``, ``run_dir``) are relative to the repository
root, where the trainer runs: no record names a directory of the machine that made it.
``tools/results_table.py`` turns those files into the README's results table.

    .venv/bin/python tools/bench_learning.py --experiment cartpole_swingup --seed 1 \\
        -- trainer.total_frames=100000 trainer.num_threads=2
    .venv/bin/python tools/bench_learning.py --experiment cartpole_swingup --seed 1 \\
        --variant fp32 -- agent.precision=fp32 agent.channels_last=false agent.compile=false

Every benchmark gets its own run directory, ``<runs root>/<experiment>/<objective>[-<variant>]/seed<N>``,
so a variant never resumes (or overwrites) another's run. The runs root is ``--runs-root``, else
``$SIMSR_BENCH_RUNS``, else ``runs/bench`` in the repository; a long run belongs outside the work
tree (e.g. ``SIMSR_BENCH_RUNS=~/simsr-runs/bench``), where it survives the tree being laid anew,
and its record names it from the home directory (``~/...``). ``--resume-unfinished`` continues,
one after another, every recorded run that is not complete and whose run directory is still
there (what to do at the start of a working period). Re-running the same command with
``--resumed`` continues that run from its last checkpoint, as ``simsr.train`` does (without
it, a command whose run is already recorded is refused). ``--record-only``
records what an existing run directory holds now (e.g. a run still in progress, or one
launched by hand with ``--run-dir``) without training. SIGINT/SIGTERM/SIGHUP are passed to
the trainer, which checkpoints and stops; what the run has so far is then recorded. A
trainer stopped by a signal sent to it alone (not through this tool) is continued from its
checkpoint (``--max-restarts``, default 20; the sidecar counts the restarts). While the
trainer runs, the record is rewritten after each new evaluation (``"returncode": null``), so
a run killed outright (its machine or session gone) keeps its curve and wall time up to its
last evaluation, and ``--resumed`` adds to them.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from simsr import status as run_status
from simsr.atomic import atomic_write
from simsr.config import compose  # the config `python -m simsr.train` composes
from simsr.provenance import git_info, machine_info
from simsr.report.runs import read_rows

REPO = Path(__file__).resolve().parents[1]
RESULTS_DIR = REPO / "benchmarks" / "results"
RUNS_DIR = REPO / "runs" / "bench"
RUNS_ROOT_ENV = "SIMSR_BENCH_RUNS"
REFERENCE_FRAMES = 100_000  # the PlaNet benchmark's "100k" column


def repo_path(path: str | Path) -> str:
    """``path`` relative to the repository root (where the trainer runs), never absolute: a
    relative path is taken as relative to the root already; one outside the repository but
    under the home directory is written ``~/...`` (no user name or home of this machine)."""
    path = Path(path)
    if not path.is_absolute():
        return path.as_posix()
    path = path.resolve()
    try:
        return path.relative_to(REPO).as_posix()
    except ValueError:  # outside the repository (a --run-dir or runs root elsewhere)
        pass
    try:
        return "~/" + path.relative_to(Path.home().resolve()).as_posix()
    except ValueError:
        return Path(os.path.relpath(path, REPO)).as_posix()


def local_path(recorded: str) -> Path:
    """A path as a record writes it (``repo_path``), on this machine."""
    return Path(recorded).expanduser() if recorded.startswith("~/") else REPO / recorded


def runs_root(option: str | None) -> Path:
    root = option or os.environ.get(RUNS_ROOT_ENV) or RUNS_DIR
    return Path(root).expanduser().resolve()


def repo_relative_arg(arg: str) -> str:
    """A command-line word with an absolute path (``/a/b`` or ``key=/a/b``), or one climbing out
    of the repository (``../..``), written as ``repo_path`` writes it."""

    def outside(path: str) -> bool:
        return os.path.isabs(path) or path.startswith("../")

    key, eq, value = arg.partition("=")
    if eq and outside(value):
        return f"{key}={repo_path(REPO / value)}"
    return repo_path(REPO / arg) if outside(arg) else arg


def repo_relative_command(command: list[str] | str) -> str:
    """The command as the record writes it: one string, its paths relative to the repo."""
    words = shlex.split(command) if isinstance(command, str) else command
    return shlex.join(repo_relative_arg(w) for w in words)


def result_name(objective: str, variant: str | None) -> str:
    return f"{objective}-{variant}" if variant else objective


def earlier_parts(previous: dict, git: dict) -> list[dict]:
    """The commits the earlier invocations of a resumed run ran at (oldest first), one entry
    per change of commit or tree state, with the last evaluation each had recorded."""
    parts = list(previous.get("earlier_parts") or [])
    if previous.get("commit") is None:
        return parts
    code = {key: previous.get(key) for key in git}
    if code == git:
        return parts
    return [*parts, {**code, "last_eval_frames": previous.get("last_eval_frames")}]


def read_curve(path: Path) -> list[dict]:
    """The run's evaluations so far (none before its first): ``simsr.report``'s reader."""
    return read_rows(path) if path.exists() else []


def summarise(curve: list[dict], total_frames: int) -> dict:
    at_ref = [r for r in curve if r["frames"] == REFERENCE_FRAMES]
    last = curve[-1] if curve else None
    return {
        "eval_points": len(curve),
        "last_eval_frames": last["frames"] if last else None,
        "complete": bool(last) and last["frames"] >= total_frames,
        "final_return_mean": last["return_mean"] if last else None,
        "final_return_std": last["return_std"] if last else None,
        "return_at_100k_mean": at_ref[-1]["return_mean"] if at_ref else None,
        "return_at_100k_std": at_ref[-1]["return_std"] if at_ref else None,
        "best_return_mean": max(r["return_mean"] for r in curve) if curve else None,
    }


def record_path(args, cfg) -> Path:
    name = result_name(cfg.agent.objective.name, args.variant)
    return Path(args.results_dir) / results_experiment(args, cfg) / name / f"seed{args.seed}.json"


def results_experiment(args, cfg) -> str:
    """The records' folder for the experiment: its file's name, or for one in a group of
    experiments (sac_state/cartpole_swingup) the experiment_name it sets (cartpole_swingup_states)."""
    return cfg.experiment_name if "/" in args.experiment else args.experiment


def read_record(args, cfg) -> dict:
    path = record_path(args, cfg)
    return json.loads(path.read_text()) if path.exists() else {}


def record(
    args,
    cfg,
    run_dir: Path,
    command: list[str],
    wall_s: float | None,
    returncode: int | None,
    started: str | None,
    restarts: int = 0,
    git: dict | None = None,
    previous: dict | None = None,
    machine: dict | None = None,
) -> Path:
    """Write the record; ``previous``: the record as it was when this invocation started (read
    from disk if not given), which a ``--resumed`` invocation adds its own time to;
    ``machine``: as read at launch (else now)."""
    objective = cfg.agent.objective.name
    run_dir = Path(run_dir) if Path(run_dir).is_absolute() else local_path(str(run_dir))
    git = git or git_info()  # at launch when training, else now
    meta_path = record_path(args, cfg)
    meta_path.parent.mkdir(parents=True, exist_ok=True)
    curve_src = run_dir / "eval.csv"
    curve = read_curve(curve_src)
    if curve_src.exists():
        atomic_write(meta_path.with_suffix(".csv"), curve_src.read_text())
    import torch

    previous = read_record(args, cfg) if previous is None else previous
    meta = {
        "experiment": args.experiment,
        "task": f"{cfg.env.domain}_{cfg.env.task}",
        "obs_type": cfg.env.obs_type,
        "background": cfg.env.background,
        "action_repeat": cfg.env.action_repeat,
        "objective": objective,
        "variant": args.variant,
        "run_name": cfg.run_name,  # simsr.report's label of the run
        "seed": args.seed,
        "total_frames": int(cfg.trainer.total_frames),
        "eval_every_frames": int(cfg.trainer.eval_every_frames),
        "eval_episodes": int(cfg.trainer.eval_episodes),
        "command": repo_relative_command(command),
        "overrides": [repo_relative_arg(o) for o in args.overrides],
        "run_dir": repo_path(run_dir),
        "speed": {k: cfg.agent.get(k) for k in ("precision", "channels_last", "compile")},
        "encoder_update": cfg.agent.get("encoder_update"),
        "batch_size": int(cfg.agent.batch_size),
        "machine": machine or machine_info(cfg.trainer.num_threads),
        **git,
        # a run continued across invocations (--resumed) ran each part at its own commit
        "earlier_parts": earlier_parts(previous, git) if args.resumed else [],
        "torch": torch.__version__,
        "started": (previous.get("started") if args.resumed else None) or started,
        "recorded": dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        # Wall time of this invocation; a resumed run adds the earlier invocations' time.
        "wall_time_s": None
        if wall_s is None
        else round(wall_s + ((previous.get("wall_time_s") or 0.0) if args.resumed else 0.0), 1),
        "returncode": returncode,
        # times the trainer was stopped from outside and continued from its checkpoint
        "restarts": restarts + ((previous.get("restarts") or 0) if args.resumed else 0),
        # invocations of this tool that trained the run: 1, plus one per --resumed continuation
        "invocations": (wall_s is not None) + ((previous.get("invocations") or 1) if args.resumed else 0),
        **summarise(curve, int(cfg.trainer.total_frames)),
    }
    if wall_s is None:  # --record-only: keep what the run itself measured, and where and at what code
        for key in (
            "wall_time_s",
            "returncode",
            "command",
            "invocations",
            "machine",
            "commit",
            "dirty",
            "dirty_files",
        ):
            if previous.get(key) is not None:
                meta[key] = previous[key]
        if previous.get("command"):  # one written before records held relative paths only
            meta["command"] = repo_relative_command(previous["command"])
    for key in ("relabelled", "note"):  # written by hand: kept across re-records
        if previous.get(key):
            meta[key] = previous[key]
    atomic_write(meta_path, json.dumps(meta, indent=2) + "\n")  # a kill leaves the old record
    return meta_path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--experiment", default="cartpole_swingup", help="conf/experiment/<name>.yaml")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--variant",
        default=None,
        help="a label for what the overrides change (e.g. fp32); results go to <objective>-<variant>/",
    )
    parser.add_argument("--results-dir", default=str(RESULTS_DIR))
    parser.add_argument(
        "--run-dir", default=None, help="default: <runs root>/<experiment>/<objective>[-<variant>]/seed<N>"
    )
    parser.add_argument(
        "--runs-root",
        default=None,
        help=f"where run directories go (default: ${RUNS_ROOT_ENV}, else runs/bench in the repository)",
    )
    parser.add_argument(
        "--resume-unfinished",
        action="store_true",
        help="continue every recorded, incomplete run whose run directory is still there, one after another",
    )
    parser.add_argument(
        "--record-only", action="store_true", help="do not train: record the run directory's current eval.csv"
    )
    parser.add_argument(
        "--resumed",
        action="store_true",
        help="this invocation continues an interrupted run: add its wall time to the recorded one",
    )
    parser.add_argument(
        "--extra-wall-s",
        type=float,
        default=0.0,
        help="seconds of earlier invocations of this run that were not recorded "
        "(a run killed outright is recorded up to its last evaluation: "
        "only the time after it), added to the recorded wall time",
    )
    parser.add_argument(
        "--max-restarts",
        type=int,
        default=20,
        help="continue a run stopped by a signal this tool did not send, at most this many times (0: never)",
    )
    parser.add_argument("--restart-delay-s", type=float, default=60.0)
    parser.add_argument(
        "--poll-s",
        type=float,
        default=30.0,
        help="how often to look for a new evaluation to record while training",
    )
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, after `--`")
    args = parser.parse_args(argv)
    if args.resume_unfinished:
        return resume_unfinished(Path(args.results_dir))

    cfg = compose([f"experiment={args.experiment}", f"seed={args.seed}", *args.overrides])
    name = result_name(cfg.agent.objective.name, args.variant)
    run_dir = (
        Path(args.run_dir).resolve()
        if args.run_dir
        else runs_root(args.runs_root) / results_experiment(args, cfg) / name / f"seed{args.seed}"
    )
    # A variant names itself in run_name, so that `python -m simsr.report` tells it apart
    # from the method as configured (run_name does not steer learning: a resume may change it).
    variant_name = [f"run_name=${{experiment_name}}/{name}/seed${{seed}}"] if args.variant else []
    if variant_name:
        cfg = compose([f"experiment={args.experiment}", f"seed={args.seed}", *variant_name, *args.overrides])
    user_command = [
        "python",
        "-m",
        "simsr.train",
        f"experiment={args.experiment}",
        f"seed={args.seed}",
        *variant_name,
        *args.overrides,
    ]
    # The trainer runs in the repository root: the run directory relative to it is the same
    # directory, and the command (recorded as is) names no path of this machine.
    # (relative to the root as the trainer reads it; the record writes one under $HOME as ~/...)
    command = [*user_command, f"hydra.run.dir={Path(os.path.relpath(run_dir, REPO)).as_posix()}"]

    if args.record_only:
        path = record(args, cfg, run_dir, command, None, None, None)
        print(json.dumps(json.loads(path.read_text())))
        return 0

    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    previous = read_record(args, cfg)  # what a --resumed invocation adds to, read once
    if previous and not args.resumed:
        print(
            f"bench_learning: error: {repo_path(record_path(args, cfg))} already records this run "
            f"(to {previous.get('last_eval_frames') or 0:,} frames); continue it with --resumed, "
            f"or move the record and the run directory away to start over",
            file=sys.stderr,
        )
        return 2
    git_at_launch, machine = git_info(), machine_info(cfg.trainer.num_threads)
    started = dt.datetime.now().astimezone().isoformat(timespec="seconds")
    t0 = time.perf_counter()
    state = {"proc": None, "stop": False}

    def forward(signum, _frame):  # let the trainer checkpoint and stop; record what it has
        print(f"bench_learning: got signal {signum}, passing it to the trainer", flush=True)
        state["stop"] = True
        if state["proc"] is not None:
            state["proc"].send_signal(signum)

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, forward)

    def wait_recording(proc) -> int:
        """The trainer's exit status; meanwhile, the record after each new evaluation."""
        eval_csv, seen = run_dir / "eval.csv", None
        while True:
            try:
                return proc.wait(timeout=args.poll_s)
            except subprocess.TimeoutExpired:
                stamp = eval_csv.stat().st_mtime_ns if eval_csv.exists() else None
                if stamp == seen:
                    continue
                try:
                    record(
                        args,
                        cfg,
                        run_dir,
                        command,
                        time.perf_counter() - t0 + args.extra_wall_s,
                        None,
                        started,
                        restarts,
                        git_at_launch,
                        previous,
                        machine,
                    )
                    seen = stamp
                except Exception as exc:  # noqa: BLE001 (e.g. a row read while being written:
                    # the next poll tries again; the final record is the one that must succeed)
                    print(f"bench_learning: record not updated this time ({exc!r})", flush=True)

    restarts = 0
    while True:
        print(f"bench_learning: {shlex.join(command)}", flush=True)
        state["proc"] = subprocess.Popen([sys.executable, *command[1:]], cwd=REPO, env=env)
        returncode = wait_recording(state["proc"])
        complete = summarise(read_curve(run_dir / "eval.csv"), int(cfg.trainer.total_frames))["complete"]
        # The trainer checkpoints and exits 0 on a SIGTERM/SIGINT of its own; one that this
        # tool did not pass on came from elsewhere: continue the run (exact resume) if allowed.
        if complete or returncode != 0 or state["stop"] or restarts >= args.max_restarts:
            break
        restarts += 1
        print(
            f"bench_learning: the trainer stopped at an incomplete run (rc 0, not our signal); "
            f"continuing it from its checkpoint in {args.restart_delay_s:.0f} s "
            f"(restart {restarts}/{args.max_restarts})",
            flush=True,
        )
        time.sleep(args.restart_delay_s)
        if state["stop"]:
            break
    wall = time.perf_counter() - t0 + args.extra_wall_s
    path = record(
        args, cfg, run_dir, command, wall, returncode, started, restarts, git_at_launch, previous, machine
    )
    meta = json.loads(path.read_text())
    print(
        f"bench_learning: rc={returncode} wall={wall / 60:.1f} min restarts={restarts} "
        f"final={meta['final_return_mean']} at100k={meta['return_at_100k_mean']} -> {path}",
        flush=True,
    )
    print(json.dumps(meta), flush=True)
    return returncode


def unfinished_runs(results_dir: Path) -> list[tuple[Path, dict]]:
    """Records of runs not complete whose run directory (as recorded) still exists here and
    no trainer holds now (one still training is left to finish)."""
    found = []
    for path in sorted(results_dir.glob("*/*/seed*.json")):
        meta = json.loads(path.read_text())
        if meta.get("complete") or not meta.get("run_dir"):
            continue
        run_dir = local_path(meta["run_dir"])
        if (run_dir / "checkpoints").is_dir() and not run_status.in_use(run_dir):
            found.append((path, meta))
    return found


def resume_argv(meta: dict, results_dir: Path) -> list[str]:
    """This tool's arguments that continue the recorded run ``meta``."""
    argv = ["--experiment", meta["experiment"], "--seed", str(meta["seed"]), "--resumed"]
    argv += ["--results-dir", str(results_dir), "--run-dir", str(local_path(meta["run_dir"]))]
    if meta.get("variant"):
        argv += ["--variant", meta["variant"]]
    return [*argv, "--", *meta.get("overrides", [])]


def resume_unfinished(results_dir: Path) -> int:
    runs = unfinished_runs(results_dir)
    if not runs:
        print("bench_learning: no unfinished run with its run directory here", flush=True)
    for path, meta in runs:
        print(
            f"bench_learning: continuing {repo_path(path)} from {meta.get('last_eval_frames') or 0:,} frames",
            flush=True,
        )
        returncode = main(resume_argv(meta, results_dir))
        if returncode != 0:
            return returncode
    return 0


if __name__ == "__main__":
    sys.exit(main())
