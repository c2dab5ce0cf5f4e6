"""The results table, regenerated from benchmarks/results/ (written by tools/bench_learning.py).

One row per ``benchmarks/results/<experiment>/<objective>[-<variant>]/``: task, objective,
variant, seeds, evaluation return at 100k environment frames (mean ± standard error over seeds of each
seed's mean over its evaluation episodes), the last evaluation, wall time per seed, machine,
commit and the command (seed shown as ``<N>``). Published returns at 100k frames for the
same task follow the table, from the CURL and DrQ papers.

    .venv/bin/python tools/results_table.py                    # print the markdown
    .venv/bin/python tools/results_table.py --readme README.md # rewrite the marked block

``--readme`` replaces what lies between the lines ``<!-- results:begin -->`` and
``<!-- results:end -->`` (both must be there, once each) and leaves the rest of the file as is.
A seed whose run has not reached 100k frames (still running, or stopped) is shown but left
out of the 100k statistics, and marked.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
from pathlib import Path

from simsr.report import runs as report_runs
from simsr.report.published import from_pixels, published_for_seeds

REPO = Path(__file__).resolve().parents[1]
RESULTS_DIR = REPO / "benchmarks" / "results"
REFERENCE_FRAMES = 100_000  # the PlaNet benchmark's "100k" column
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"


def load_runs(results_dir: Path) -> dict[tuple[str, str], list[dict]]:
    """{(experiment, result dir name): [sidecar dicts, by seed]} for every seed<N>.json; each
    with ``_at_100k``: its return at 100k frames, read from its curve by ``simsr.report``
    (None if its evaluations have not reached 100k frames, or it has no curve yet)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for meta_path in sorted(results_dir.glob("*/*/seed*.json")):
        meta = json.loads(meta_path.read_text())
        meta["_csv"] = meta_path.with_suffix(".csv")
        meta["_at_100k"] = at_reference_frames(meta["_csv"])
        groups.setdefault((meta_path.parent.parent.name, meta_path.parent.name), []).append(meta)
    for runs in groups.values():
        runs.sort(key=lambda m: m["seed"])
    return groups


def at_reference_frames(csv_path: Path) -> float | None:
    """The record's return at 100k frames (``simsr.report.runs.value_at``), or None."""
    if not csv_path.exists():
        return None
    run = report_runs.load_record(csv_path)
    return report_runs.value_at(run, REFERENCE_FRAMES) if len(run.frames) else None


def fmt_mean_se(values: list[float]) -> str:
    """Mean ± standard error over seeds (``simsr.report.runs.mean_se``), whole numbers; one
    seed: its value alone."""
    if not values:
        return "—"
    mean, se, n = report_runs.mean_se(values)
    return f"{mean:.0f}" if n == 1 else f"{mean:.0f} ± {se:.0f}"


def fmt_minutes(runs: list[dict]) -> str:
    """Each finished seed's minutes: seeds of one variant may have run on other machines or
    threads."""
    done = [m for m in runs if m.get("wall_time_s") and m.get("complete")]
    if len(done) <= 1:
        return f"{done[0]['wall_time_s'] / 60:.0f} min" if done else "—"
    return ", ".join(f"{m['wall_time_s'] / 60:.0f} (seed {m['seed']})" for m in done) + " min"


def machine_name(machine: dict) -> str:
    cpu = re.sub(r"\(R\)|\(TM\)| Processor| CPU", "", machine["cpu"]).strip()
    return machine.get("gpu") or f"{cpu}, {machine['cores']} cores"


def fmt_machines(runs: list[dict]) -> str:
    """The machine, or each machine with the seeds it ran."""
    seeds: dict[str, list[str]] = {}
    for m in runs:
        seeds.setdefault(machine_name(m["machine"]), []).append(str(m["seed"]))
    if len(seeds) == 1:
        return next(iter(seeds))
    return "; ".join(f"{name} (seed {', '.join(s)})" for name, s in seeds.items())


def generic_command(meta: dict) -> str:
    """The run's command with the seed as ``<N>``, reproducing the run under today's defaults:
    an encoder update that was the default then (and so not on its command line) is added."""
    command = re.sub(r"(^| )seed=\d+", r"\1seed=<N>", meta["command"])
    command = re.sub(r" '?hydra\.run\.dir=[^' ]+'?", "", command)  # the tool picks the run dir
    update = meta.get("encoder_update")
    if update and update != default_encoder_update() and "agent.encoder_update=" not in command:
        command += f" agent.encoder_update={update}"
    return command


@functools.cache
def default_encoder_update() -> str:
    from simsr.config import compose  # noqa: PLC0415

    return str(compose([]).agent.encoder_update.value)


def row(experiment: str, runs: list[dict]) -> dict:
    first = runs[0]
    done = [m for m in runs if m.get("_at_100k") is not None]
    pending = [m for m in runs if m.get("_at_100k") is None and not m.get("complete")]

    def seed_label(m: dict) -> str:
        if m in done:
            return str(m["seed"])
        if m.get("complete"):
            return f"{m['seed']} (a {m['total_frames']:,}-frame run)"
        return f"{m['seed']} (at {m.get('last_eval_frames') or 0:,} frames)"

    seeds = ", ".join(seed_label(m) for m in runs)
    finals = ", ".join(
        f"{m['final_return_mean']:.0f} @ {m['last_eval_frames'] // 1000}k"
        for m in runs
        if m.get("final_return_mean") is not None
    )
    # every part of a run continued across invocations, oldest first
    parts = [part for m in runs for part in [*(m.get("earlier_parts") or []), m]]
    commits = list(
        dict.fromkeys(
            (part.get("commit") or "?")[:8] + ("+dirty" if part.get("dirty") else "") for part in parts
        )
    )
    speed = first.get("speed", {})
    pixels = first.get("obs_type", "pixels") == "pixels"  # a states run has no images to lay out
    return {
        "task": first["task"] + ("" if pixels else f" ({first['obs_type']})"),
        "experiment": experiment,
        "objective": first["objective"],
        "variant": first.get("variant") or "default",
        "speed": "/".join(
            str(v)
            for v in (
                speed.get("precision"),
                "cl" if speed.get("channels_last") and pixels else None,
                "compile" if speed.get("compile") else None,
            )
            if v
        ),
        "encoder_update": first.get("encoder_update") or "—",
        "published": published_for_seeds(
            first["task"], [(m.get("objective"), m.get("obs_type"), m.get("background")) for m in runs]
        ),
        "seeds": seeds,
        "at_100k": fmt_mean_se([m["_at_100k"] for m in done]),
        "last": finals or "—",
        "wall": fmt_minutes(runs),
        "machine": fmt_machines(runs),
        "commit": ", ".join(commits),
        "command": generic_command(first),
        "pending": bool(pending),
    }


def render(results_dir: Path) -> str:
    groups = load_runs(results_dir)
    if not groups:
        return "_No benchmark results recorded yet (run tools/bench_learning.py)._\n"
    rows = [row(exp, runs) for (exp, _), runs in groups.items()]
    header = [
        "task",
        "objective",
        "variant",
        "precision",
        "encoder update",
        "seeds",
        "return @ 100k frames",
        "published @ 100k",
        "last eval",
        "wall time / seed",
        "machine",
        "commit",
        "command",
    ]
    lines = [
        "<!-- generated by tools/results_table.py from benchmarks/results/; do not edit by hand -->",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for r in rows:
        lines.append(
            "| "
            + " | ".join(
                [
                    r["task"],
                    r["objective"],
                    r["variant"],
                    r["speed"],
                    r["encoder_update"],
                    r["seeds"],
                    r["at_100k"],
                    r["published"],
                    r["last"],
                    r["wall"],
                    r["machine"],
                    r["commit"],
                    f"`{r['command']}`",
                ]
            )
            + " |"
        )
    lines.append("")
    lines.append(
        "Return: each seed's mean over its evaluation episodes (deterministic policy), then "
        "mean ± standard error over seeds. Frames are environment frames (agent steps × action repeat). "
        "Published: the CURL paper's Table 1 value for the baseline the row's preset reproduces "
        "(± as published: a standard deviation over 10 seeds for CURL, seeds and spread unstated "
        "for the baselines); its pixel SAC row at 100k "
        "repeats its 500k row (docs/objectives.md)."
    )
    published = []
    for task in dict.fromkeys(r["experiment"] for r in rows):
        if refs := from_pixels(task):
            published.append(f"- {task}: {', '.join(refs)}")
    if published:
        lines.append("")
        lines.append(
            "Published returns at 100k frames, from pixels (CURL, SAC+AE, pixel SAC: CURL paper "
            "Table 1; DrQ: DrQ paper Table 1):"
        )
        lines.extend(published)
    if any(r["pending"] for r in rows):
        lines.append("")
        lines.append(
            'Seeds marked "at N frames" had not reached 100k frames when the table was made; '
            "they are left out of the 100k column."
        )
    return "\n".join(lines) + "\n"


def rewrite_readme(path: Path, block: str) -> None:
    text = path.read_text()
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise SystemExit(f"results_table: {path} needs one line {BEGIN} followed by one line {END}")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(f"{head}{BEGIN}\n{block}{END}{tail}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results-dir", default=str(RESULTS_DIR))
    parser.add_argument("--readme", default=None, help="rewrite the marked block of this file")
    args = parser.parse_args(argv)
    block = render(Path(args.results_dir))
    if args.readme:
        rewrite_readme(Path(args.readme), block)
        print(f"results_table: rewrote the results block of {args.readme}")
    else:
        sys.stdout.write(block)
    return 0


if __name__ == "__main__":
    sys.exit(main())
