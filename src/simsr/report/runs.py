"""Reading results: evaluation curves from run directories and benchmark records.

Two kinds of input, found recursively under the paths given:

- a run directory of ``python -m simsr.train``: ``eval.csv`` beside ``.hydra/config.yaml``;
  task ``<env.domain>_<env.task>``, method from ``run_name`` (:func:`method_label`), ``seed``;
- a benchmark record of ``tools/bench_learning.py``:
  ``benchmarks/results/<experiment>/<method>/seed<N>.csv`` with its sidecar ``seed<N>.json``;
  task from the sidecar's ``task``, method the directory name (prefixed by the experiment's
  folder, e.g. ``sac_state/none``, when the experiment has one).

Both CSVs have the columns ``frames,return_mean,return_std,episodes``: one row per evaluation,
frames = environment frames, return_mean = mean episode return over the evaluation episodes.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from simsr.errors import SimSRError
from simsr.report.published import published_for_seeds

SEED_PART = re.compile(r"seed(\d+)")


class ReportError(SimSRError, ValueError):
    """An input path that does not exist, or inputs holding no results."""


@dataclass(frozen=True)
class Run:
    task: str
    method: str
    seed: int
    frames: np.ndarray  # environment frames of each evaluation, increasing
    returns: np.ndarray  # mean evaluation return at each of them
    source: Path  # the run directory or the record's CSV
    objective: str | None = None  # its name in conf/agent/objective/, where the input says
    obs_type: str | None = None  # pixels | states, where the input says
    background: str | None = None  # none | video, where the input says


def method_label(run_name: str, task: str) -> str:
    """``run_name`` without its trailing ``seed<N>`` and its leading task:
    ``cartpole_swingup/simsr/seed1`` -> ``simsr``; ``cartpole_swingup_states/none-identity/seed1`` ->
    ``states/none-identity`` (the experiment's suffix after the task leads); a run_name of another shape
    -> itself without the seed part."""
    parts = [p for p in run_name.split("/") if p]
    if len(parts) > 1 and SEED_PART.fullmatch(parts[-1]):
        parts = parts[:-1]
    if len(parts) > 1 and (parts[0] == task or parts[0].startswith(task + "_")):
        suffix = parts[0][len(task) + 1 :]
        parts = ([suffix] if suffix else []) + parts[1:]
    return "/".join(parts)


def read_rows(csv_path: Path) -> list[dict]:
    """The evaluations of an eval.csv-format file, in order, each
    ``{"frames": int, "return_mean": float, "return_std": float, "episodes": int}`` (the last
    two None where the file lacks them). A row that is not a finite evaluation, or whose frames
    do not come after the row before's, raises ValueError naming the file and the row."""
    rows: list[dict] = []
    with open(csv_path, newline="") as f:
        for line, r in enumerate(csv.DictReader(f), start=2):  # line 1: the header
            where = f"{csv_path}, line {line}"
            try:
                row = {
                    "frames": int(float(r["frames"])),
                    "return_mean": float(r["return_mean"]),
                    "return_std": _optional(r.get("return_std"), float),
                    "episodes": _optional(r.get("episodes"), int),
                }
            except (TypeError, ValueError, KeyError) as exc:
                raise ValueError(f"{where}: not an evaluation row ({exc})") from None
            bad = [
                k for k in ("return_mean", "return_std") if row[k] is not None and not math.isfinite(row[k])
            ]
            if bad:
                raise ValueError(f"{where}: {bad[0]} is {row[bad[0]]}, not a finite return")
            if rows and row["frames"] <= rows[-1]["frames"]:
                raise ValueError(
                    f"{where}: frames {row['frames']} after frames {rows[-1]['frames']}: the rows must "
                    f"be in increasing order of frames, each once"
                )
            rows.append(row)
    return rows


def _optional(cell: str | None, kind: type) -> float | int | None:
    return None if cell in (None, "") else kind(float(cell))


def read_curve(csv_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(frames, return_mean) of an eval.csv-format file: :func:`read_rows` as arrays."""
    rows = read_rows(csv_path)
    frames = np.array([r["frames"] for r in rows], dtype=np.int64)
    return frames, np.array([r["return_mean"] for r in rows], dtype=np.float64)


def _select(cfg, key: str):
    """The resolved value at ``key``, or None if it is missing or does not resolve."""
    try:
        return OmegaConf.select(cfg, key, throw_on_resolution_failure=True)
    except Exception:  # an interpolation this config cannot resolve (e.g. a custom resolver)
        return None


def _text(value) -> str | None:
    return None if value is None else str(value)


def load_run_dir(run_dir: Path) -> Run:
    cfg = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
    domain, task_name, seed = (_select(cfg, k) for k in ("env.domain", "env.task", "seed"))
    if domain is None or task_name is None or seed is None:
        raise ValueError(".hydra/config.yaml lacks env.domain, env.task or seed")
    task = f"{domain}_{task_name}"
    run_name = _select(cfg, "run_name")
    if run_name is None:  # the default run_name's shape, from what does resolve
        experiment = _select(cfg, "experiment_name") or task
        objective = _select(cfg, "agent.objective.name") or run_dir.parent.name
        run_name = f"{experiment}/{objective}/seed{seed}"
    frames, returns = read_curve(run_dir / "eval.csv")
    return Run(
        task,
        method_label(str(run_name), task),
        int(seed),
        frames,
        returns,
        run_dir,
        objective=_text(_select(cfg, "agent.objective.name")),
        obs_type=_text(_select(cfg, "env.obs_type")),
        background=_text(_select(cfg, "env.background")),
    )


def load_record(csv_path: Path) -> Run:
    meta = json.loads(csv_path.with_suffix(".json").read_text())
    experiment = str(meta.get("experiment", csv_path.parent.parent.name))
    task = str(meta.get("task") or experiment.split("/")[-1])
    if meta.get("run_name"):  # records since run_name was recorded: labelled as run directories
        method = method_label(str(meta["run_name"]), task)
    else:
        folders = [p for p in experiment.split("/") if p and p != task]
        method = "/".join([*folders, csv_path.parent.name])
    seed = meta.get("seed")
    if seed is None:
        seed = int(SEED_PART.fullmatch(csv_path.stem).group(1))
    frames, returns = read_curve(csv_path)
    return Run(
        task,
        method,
        int(seed),
        frames,
        returns,
        csv_path,
        objective=_text(meta.get("objective")),
        obs_type=_text(meta.get("obs_type")),
        background=_text(meta.get("background")),
    )


def find(path: Path) -> tuple[list[Path], list[Path], list[str]]:
    """(run directories, record CSVs, notes on files that look like results but are not)
    at or under ``path``."""
    if path.is_file():
        candidates = [path]
    else:
        candidates = sorted(path.rglob("eval.csv")) + sorted(path.rglob("seed*.csv"))
    run_dirs, records, notes = [], [], []
    for f in candidates:
        if not f.is_file():  # a FIFO would block the read forever; a directory is no CSV
            notes.append(f"skipped {f}: not a regular file")
            continue
        if f.name == "eval.csv":
            if (f.parent / ".hydra" / "config.yaml").is_file():
                run_dirs.append(f.parent)
            else:
                notes.append(f"skipped {f}: no .hydra/config.yaml beside it")
        elif SEED_PART.fullmatch(f.stem) and f.suffix == ".csv":
            if f.with_suffix(".json").is_file():
                records.append(f)
            else:
                notes.append(f"skipped {f}: no sidecar {f.with_suffix('.json').name}")
        elif path.is_file():
            notes.append(f"skipped {f}: neither an eval.csv nor a seed<N>.csv record")
    return run_dirs, records, notes


def collect(paths: list[Path]) -> tuple[list[Run], list[str]]:
    """Every run at or under ``paths``, sorted by (task, method, seed), and one note per
    input skipped. The same (task, method, seed) found twice: the one with more evaluation
    frames is kept. A path that does not exist raises :class:`ReportError`."""
    for path in paths:
        if not Path(path).exists():
            raise ReportError(f"{path}: no such file or directory")
    found: dict[Path, Run] = {}  # by resolved source: overlapping paths find a run once
    notes: list[str] = []
    for path in paths:
        run_dirs, records, path_notes = find(Path(path))
        notes += path_notes
        for source, loader in [*((d, load_run_dir) for d in run_dirs), *((r, load_record) for r in records)]:
            if source.resolve() in found:
                continue
            try:
                run = loader(source)
            except ValueError as exc:  # a damaged row: its message names file and line
                notes.append(f"skipped {source}: {exc}")
                continue
            except Exception as exc:  # a damaged or foreign file: skip it, say why
                notes.append(f"skipped {source}: {type(exc).__name__}: {exc}")
                continue
            if len(run.frames) == 0:
                notes.append(f"skipped {source}: no evaluations yet")
                continue
            found[source.resolve()] = run
    kept: dict[tuple[str, str, int], Run] = {}
    for run in found.values():
        key = (run.task, run.method, run.seed)
        other = kept.get(key)
        if other is None:
            kept[key] = run
            continue
        keep, drop = (run, other) if run.frames[-1] > other.frames[-1] else (other, run)
        kept[key] = keep
        notes.append(
            f"skipped {drop.source}: {run.task} {run.method} seed {run.seed} is also "
            f"{keep.source}, evaluated to {keep.frames[-1]} frames "
            f"(this one to {drop.frames[-1]})"
        )
    return [kept[k] for k in sorted(kept)], notes


def load(paths: list[Path]) -> list[Run]:
    """The runs of :func:`collect`, without its notes."""
    return collect(paths)[0]


def value_at(run: Run, frames: int) -> float | None:
    """The run's evaluation return at ``frames``: its evaluation there if it has one, else
    linear interpolation between the two evaluations around it; None if the run's
    evaluations do not reach ``frames`` (no extrapolation)."""
    exact = np.flatnonzero(run.frames == frames)
    if exact.size:
        return float(run.returns[exact[0]])
    if not run.frames[0] < frames < run.frames[-1]:
        return None
    return float(np.interp(frames, run.frames, run.returns))


def mean_se(values) -> tuple[float, float, int]:
    """(mean, standard error = std with ddof=1 / sqrt(n), n); s.e. is nan for n < 2."""
    values = np.asarray(values, dtype=np.float64)
    n = values.size
    se = float(np.std(values, ddof=1) / np.sqrt(n)) if n >= 2 else float("nan")
    return float(np.mean(values)), se, n


def frames_label(frames: int) -> str:
    """100000 -> '100k', 1000000 -> '1M', 2500 -> '2.5k'."""
    for unit, size in (("M", 1_000_000), ("k", 1_000)):
        if frames >= size:
            return f"{frames / size:g}{unit}"
    return str(frames)


def table(runs: list[Run], frames: list[int]) -> str:
    """Markdown: one row per (task, method), one column per frame budget: the mean over seeds
    of each seed's return there (:func:`value_at`), ± its standard error, (number of seeds that
    reached it); last, the published 100k-frame return of the baseline the row reproduces
    (:mod:`simsr.report.published`; a dash where there is none, or its seeds disagree on what
    they are)."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        groups.setdefault((run.task, run.method), []).append(run)
    header = ["task", "method", "seeds", *(f"return at {frames_label(f)} frames" for f in frames)]
    header.append("published @ 100k")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (task, method), group in sorted(groups.items()):
        cells = [task, method, str(len(group))]
        for f in frames:
            values = [v for v in (value_at(r, f) for r in group) if v is not None]
            if not values:
                cells.append("—")
                continue
            mean, se, n = mean_se(values)
            cells.append(f"{mean:.1f} ± {'—' if n < 2 else f'{se:.1f}'} ({n})")
        kinds = [(run.objective, run.obs_type, run.background) for run in group]
        cells.append(published_for_seeds(task, kinds))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
