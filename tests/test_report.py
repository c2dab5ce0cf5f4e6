"""`python -m simsr.report`: reading runs and records, curves, the per-task table, rliable
aggregates, and the command line. Two real smoke runs of the trainer (seeds 1 and 2) plus
hand-written eval.csv files whose means, standard errors and aggregates are known exactly."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from simsr.report import aggregates, figures
from simsr.report import runs as runs_lib
from simsr.report.runs import ReportError

# (domain, task, experiment_name or None for the default, objective, seed): {frames: return}
HAND = {
    ("walker", "walk", None, "simsr", 1): {0: 0.0, 1000: 100.0, 2000: 300.0},
    ("walker", "walk", None, "simsr", 2): {0: 0.0, 1000: 200.0, 2000: 500.0},
    ("walker", "walk", None, "simsr", 3): {0: 0.0, 500: 300.0, 1000: 600.0},  # stopped at 1000
    ("walker", "walk", "${env.domain}_${env.task}_states", "none", 1): {0: 0.0, 1000: 900.0},
    ("finger", "spin", None, "simsr", 1): {0: 0.0, 1000: 400.0},
    ("finger", "spin", None, "simsr", 2): {0: 0.0, 1000: 800.0},
}


def write_csv(path: Path, curve: dict[int, float]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames", "return_mean", "return_std", "episodes"])
        for frames, value in curve.items():
            w.writerow([frames, f"{value:.3f}", "1.000", 10])


def write_run_dir(run_dir: Path, domain, task, experiment_name, objective, seed, curve) -> None:
    """A run directory as simsr.train leaves it: Hydra saves config.yaml unresolved."""
    obs_type = "states" if (experiment_name or "").endswith("_states") else "pixels"
    write_csv(run_dir / "eval.csv", curve)
    (run_dir / ".hydra").mkdir(parents=True)
    (run_dir / ".hydra" / "config.yaml").write_text(
        f"env:\n  domain: {domain}\n  task: {task}\n  obs_type: {obs_type}\n"
        f"agent:\n  objective:\n    name: {objective}\n"
        f"seed: {seed}\n"
        f"experiment_name: {experiment_name or '${env.domain}_${env.task}'}\n"
        "run_name: ${experiment_name}/${agent.objective.name}/seed${seed}\n"
    )


def write_record(
    results: Path, method: str, seed: int, curve, experiment="cartpole_swingup", task="cartpole_swingup"
) -> Path:
    csv_path = results / experiment / method / f"seed{seed}.csv"
    write_csv(csv_path, curve)
    objective, _, variant = method.partition("-")
    meta = {
        "experiment": experiment,
        "task": task,
        "obs_type": "pixels",
        "action_repeat": 8,
        "objective": objective,
        "variant": variant or None,
        "seed": seed,
        "last_eval_frames": max(curve),
        "complete": True,
    }
    csv_path.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    return csv_path


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory):
    """Two run directories as the trainer leaves them (hand-made: a file-format check needs no
    training), nested as runs/<task>/<method>/seed<N>, with the files beside eval.csv that the
    report must pass over."""
    root = tmp_path_factory.mktemp("report_runs") / "runs"
    curves = {1: {0: 12.5, 1000: 80.25, 2000: 151.0}, 2: {0: 9.75, 1000: 60.5, 2000: 203.125}}
    for seed, curve in curves.items():
        run_dir = root / "cartpole_swingup" / "simsr" / f"seed{seed}"
        write_run_dir(run_dir, "cartpole", "swingup", None, "simsr", seed, curve)
        (run_dir / ".hydra" / "overrides.yaml").write_text(f"- experiment=smoke\n- seed={seed}\n")
        (run_dir / "status.json").write_text('{"state": "complete"}\n')
        (run_dir / "checkpoints").mkdir()
        (run_dir / "checkpoints" / "ckpt-000002000.pt").write_bytes(b"not read by the report")
    return root


@pytest.fixture(scope="module")
def hand(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("report_hand")
    for (domain, task, experiment, objective, seed), curve in HAND.items():
        name = (experiment or "${env.domain}_${env.task}").replace(
            "${env.domain}_${env.task}", f"{domain}_{task}"
        )
        write_run_dir(
            root / name / objective / f"seed{seed}", domain, task, experiment, objective, seed, curve
        )
    return root


@pytest.fixture(scope="module")
def records(tmp_path_factory) -> Path:
    results = tmp_path_factory.mktemp("report_records") / "benchmarks" / "results"
    write_record(results, "simsr-bf16cl", 1, {0: 5.0, 1000: 20.0, 2000: 40.0})
    write_record(results, "simsr", 1, {0: 5.0, 1000: 15.0})  # a shorter copy of smoke seed 1
    return results


def hand_runs(hand):
    return runs_lib.load([hand])


def by_key(runs):
    return {(r.task, r.method, r.seed): r for r in runs}


# -- reading ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "run_name, task, label",
    [
        ("cartpole_swingup/simsr/seed1", "cartpole_swingup", "simsr"),
        ("cartpole_swingup_states/none/seed1", "cartpole_swingup", "states/none"),
        ("cheetah_run_natural/simsr/seed3", "cheetah_run", "natural/simsr"),
        ("cartpole_swingup/simsr_no_normalize/seed1", "cartpole_swingup", "simsr_no_normalize"),
        ("smoke_states/none/seed1", "cartpole_swingup", "smoke_states/none"),  # another shape
        ("my_runs/a/b", "cartpole_swingup", "my_runs/a/b"),
    ],
)
def test_method_label_from_run_name(run_name, task, label):
    assert runs_lib.method_label(run_name, task) == label


def test_load_finds_run_dirs_and_records_and_keeps_the_longer_duplicate(smoke_runs, records):
    runs, notes = runs_lib.collect([smoke_runs, records.parent.parent])
    assert sorted(by_key(runs)) == [
        ("cartpole_swingup", "simsr", 1),
        ("cartpole_swingup", "simsr", 2),
        ("cartpole_swingup", "simsr-bf16cl", 1),
    ]
    seed1 = by_key(runs)[("cartpole_swingup", "simsr", 1)]
    assert seed1.source == smoke_runs / "cartpole_swingup" / "simsr" / "seed1"
    assert list(seed1.frames) == [0, 1000, 2000]
    record = by_key(runs)[("cartpole_swingup", "simsr-bf16cl", 1)]
    assert list(record.returns) == [5.0, 20.0, 40.0]
    skipped = [n for n in notes if str(records / "cartpole_swingup" / "simsr" / "seed1.csv") in n]
    assert len(skipped) == 1 and "2000" in skipped[0], notes


def test_run_dir_labels_resolve_the_saved_interpolations(hand):
    keys = sorted(by_key(hand_runs(hand)))
    assert ("walker_walk", "states/none", 1) in keys
    assert {m for _, m, _ in keys} == {"simsr", "states/none"}
    assert {t for t, _, _ in keys} == {"walker_walk", "finger_spin"}


def test_unresolvable_run_name_falls_back_to_the_default_shape(tmp_path):
    write_run_dir(tmp_path / "r", "cheetah", "run", None, "simsr", 4, {0: 1.0})
    config = tmp_path / "r" / ".hydra" / "config.yaml"
    config.write_text(config.read_text().replace("run_name: ${experiment_name}", "run_name: ${nowhere}"))
    (run,) = runs_lib.load([tmp_path])
    assert (run.task, run.method, run.seed) == ("cheetah_run", "simsr", 4)


def test_record_method_carries_the_experiment_folder(tmp_path):
    write_record(tmp_path, "none", 2, {0: 1.0}, experiment="sac_state/cartpole_swingup")
    (run,) = runs_lib.load([tmp_path])
    assert (run.task, run.method, run.seed) == ("cartpole_swingup", "sac_state/none", 2)


def test_missing_path_is_refused(tmp_path):
    with pytest.raises(ReportError, match="nope"):
        runs_lib.collect([tmp_path / "nope"])


def test_value_at_takes_the_row_interpolates_between_and_never_extrapolates(hand):
    run = by_key(hand_runs(hand))[("walker_walk", "simsr", 1)]
    assert runs_lib.value_at(run, 1000) == 100.0
    assert runs_lib.value_at(run, 1500) == pytest.approx(200.0)
    assert runs_lib.value_at(run, 2001) is None


# -- curves -----------------------------------------------------------------------------------


def test_curves_one_panel_per_task_one_line_per_method_mean_and_se_band(hand):
    fig = figures.curves(hand_runs(hand))
    assert [ax.get_title() for ax in fig.axes] == ["finger_spin", "walker_walk"]
    walker = fig.axes[1]
    assert [line.get_label() for line in walker.get_lines()] == ["simsr (n=3)", "states/none (n=1)"]
    simsr_line = walker.get_lines()[0]
    # every evaluation frame count of any seed; each point the mean of the seeds that have it
    expected = {0: [0, 0, 0], 500: [300], 1000: [100, 200, 600], 2000: [300, 500]}
    assert list(simsr_line.get_xdata()) == list(expected)
    assert np.allclose(simsr_line.get_ydata(), [np.mean(v) for v in expected.values()])
    assert walker.get_legend() is not None
    assert walker.get_xlabel() == "environment frames" and walker.get_ylabel() == "episode return"

    simsr_band, none_band = walker.collections
    vertices = np.concatenate([p.vertices for p in simsr_band.get_paths()])
    for frames, values in expected.items():
        at = vertices[vertices[:, 0] == frames, 1]
        if len(values) < 2:
            assert at.size == 0, "no band where one seed has the point"
            continue
        se = np.std(values, ddof=1) / np.sqrt(len(values))
        for bound in (np.mean(values) - se, np.mean(values) + se):
            assert np.isclose(at, bound).any(), (frames, bound, at)
    assert sum(len(p.vertices) for p in none_band.get_paths()) == 0  # one seed: no band


def test_curves_of_real_runs_average_their_eval_csvs(smoke_runs):
    fig = figures.curves(runs_lib.load([smoke_runs]))
    (ax,) = fig.axes
    (line,) = ax.get_lines()
    assert line.get_label() == "simsr (n=2)"
    columns = []
    for seed in (1, 2):
        with open(smoke_runs / "cartpole_swingup" / "simsr" / f"seed{seed}" / "eval.csv") as f:
            rows = list(csv.DictReader(f))
        assert [int(r["frames"]) for r in rows] == [0, 1000, 2000]
        columns.append([float(r["return_mean"]) for r in rows])
    assert list(line.get_xdata()) == [0, 1000, 2000]
    assert np.allclose(line.get_ydata(), np.mean(columns, axis=0))


# -- table ------------------------------------------------------------------------------------


def test_table_means_standard_errors_interpolation_and_early_stops(hand):
    text = runs_lib.table(hand_runs(hand), [1000, 1500, 5000])
    rows = {tuple(c.strip() for c in line.strip("|").split("|")[:2]): line for line in text.splitlines()[2:]}
    cells = {key: [c.strip() for c in line.strip().strip("|").split("|")[2:]] for key, line in rows.items()}
    se_1000 = np.std([100, 200, 600], ddof=1) / np.sqrt(3)
    # at 1500: seed 1 = 200, seed 2 = 350 (interpolated); seed 3 stopped at 1000, left out
    se_1500 = np.std([200, 350], ddof=1) / np.sqrt(2)
    assert cells[("walker_walk", "simsr")] == [
        "3",
        f"300.0 ± {se_1000:.1f} (3)",
        f"275.0 ± {se_1500:.1f} (2)",
        "—",
        "—",  # SimSR's paper gives curves only
    ]
    assert cells[("walker_walk", "states/none")] == ["1", "900.0 ± — (1)", "—", "—", "—"]
    assert cells[("finger_spin", "simsr")] == ["2", "600.0 ± 200.0 (2)", "—", "—", "—"]
    assert "return at 1.5k frames" in text.splitlines()[0]
    assert text.splitlines()[0].endswith("| published @ 100k |")


def test_the_tables_published_column_follows_each_runs_objective_observations_and_background(tmp_path):
    """The published twin comes from each record's objective, obs_type and background, not its
    label: a variant (none-sacae-bf16) keeps its baseline's number, SimSR's L2-head ablation
    `none` has none (from pixels here, from states in the table test), a states run of the
    identity encoder gets State SAC, a run on video backgrounds gets no
    clean-background number, and seeds that stand for different baselines get a dash."""
    results = tmp_path / "benchmarks" / "results"
    curve = {0: 5.0, 100_000: 250.0}
    changes = {
        write_record(results, "none-sacae-bf16", 1, curve): {"objective": "none-sacae", "variant": "bf16"},
        # a later seed that names the background the first one's record left out: one baseline
        write_record(results, "none-sacae-bf16", 2, curve): {
            "objective": "none-sacae",
            "variant": "bf16",
            "background": "none",
        },
        write_record(results, "none", 1, curve): {},
        write_record(results, "curl", 1, curve): {"background": "none"},
        write_record(results, "curl", 1, curve, "cartpole_swingup_natural"): {
            "background": "video",
            "run_name": "cartpole_swingup_natural/curl/seed1",
        },
        write_record(results, "none-identity", 1, curve, "cartpole_swingup_states"): {
            "objective": "none-identity",
            "obs_type": "states",
            "run_name": "cartpole_swingup_states/none-identity/seed1",
        },
        write_record(results, "mixed", 1, curve): {"objective": "curl"},
        write_record(results, "mixed", 2, curve): {"objective": "none-sacae"},
    }
    for path, change in changes.items():
        meta = json.loads(path.with_suffix(".json").read_text())
        path.with_suffix(".json").write_text(json.dumps(meta | change))
    text = runs_lib.table(runs_lib.load([results]), [100_000])
    cells = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()[2:]]
    assert {(c[0], c[1]): c[-1] for c in cells} == {
        ("cartpole_swingup", "none-sacae-bf16"): "pixel SAC 419 ± 40 (its 500k row)",
        ("cartpole_swingup", "none"): "—",
        ("cartpole_swingup", "curl"): "CURL 582 ± 146",
        ("cartpole_swingup", "natural/curl"): "—",
        ("cartpole_swingup", "states/none-identity"): "State SAC 835 ± 22",
        ("cartpole_swingup", "mixed"): "—",
    }


# -- aggregates -------------------------------------------------------------------------------


def test_aggregates_point_estimates_and_intervals(hand):
    agg = aggregates.compute(hand_runs(hand), frames=1000, reps=200, seed=0)
    assert agg.tasks == ["finger_spin", "walker_walk"]
    assert list(agg.scores) == ["simsr"]  # states/none has no finger_spin run
    assert any("left out states/none" in n and "finger_spin" in n for n in agg.notes)
    # rliable needs equal runs per task: walker_walk keeps its first 2 of 3 seeds
    assert agg.seeds["simsr"] == {"finger_spin": [1, 2], "walker_walk": [1, 2]}
    assert any("dropped walker_walk seeds 3" in n for n in agg.notes), agg.notes
    scores = agg.scores["simsr"]
    assert np.allclose(scores, [[0.4, 0.1], [0.8, 0.2]])
    flat = np.sort(scores.ravel())  # 0.1 0.2 0.4 0.8
    iqm = flat[1:3].mean()  # the middle 50%
    mean = flat.mean()
    gap = np.mean(np.maximum(1.0 - flat, 0.0))
    assert np.allclose(agg.points["simsr"], [iqm, mean, gap])
    low, high = agg.intervals["simsr"]
    assert np.all(low <= agg.points["simsr"] + 1e-12) and np.all(agg.points["simsr"] <= high + 1e-12)
    # stratified: runs are resampled within each task, so the mean stays within what the two
    # tasks' columns allow (0.25 to 0.5); resampling all four scores together would reach 0.1-0.8
    assert 0.25 - 1e-12 <= low[1] and high[1] <= 0.5 + 1e-12
    np.random.seed(123)
    outside = np.random.get_state()[1].copy()
    again = aggregates.compute(hand_runs(hand), frames=1000, reps=200, seed=0)
    assert np.array_equal(again.intervals["simsr"], agg.intervals["simsr"])  # seeded bootstrap
    assert np.array_equal(np.random.get_state()[1], outside)  # the caller's global RNG is left alone
    assert np.allclose(agg.profiles["simsr"][aggregates.PROFILE_THRESHOLDS == 0.5], 0.25)
    saved = json.loads(aggregates.to_json(agg))
    assert saved["methods"]["simsr"]["IQM"]["point"] == pytest.approx(iqm)
    assert "| simsr | 0.300 [" in aggregates.markdown(agg)


def test_aggregates_of_one_task_and_of_none(hand):
    walker = [r for r in hand_runs(hand) if r.task == "walker_walk"]
    agg = aggregates.compute(walker, frames=1000, reps=50, seed=0)
    assert agg.scores["simsr"].shape == (3, 1)
    assert np.allclose(agg.points["states/none"], [0.9, 0.9, 0.1])
    assert not aggregates.compute(walker, frames=5000, reps=50, seed=0).scores


# -- the command line -------------------------------------------------------------------------


def report(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "simsr.report", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_cli_writes_every_file(smoke_runs, records, hand, tmp_path):
    out = tmp_path / "out"
    result = report(
        smoke_runs, records, hand, "--out", out, "--frames", "1000", "1500", "--at", "1000", "--reps", "200"
    )
    assert result.returncode == 0, result.stderr
    names = [
        "curves.png",
        "table.md",
        "aggregates.md",
        "aggregates.json",
        "aggregates.png",
        "performance_profile.png",
    ]
    for name in names:
        assert (out / name).stat().st_size > 0
        assert f"wrote {out / name}" in result.stdout
    assert "skipped" in result.stdout and "simsr/seed1.csv" in result.stdout
    saved = json.loads((out / "aggregates.json").read_text())
    assert saved["tasks"] == ["cartpole_swingup", "finger_spin", "walker_walk"]
    assert list(saved["methods"]) == ["simsr"]
    assert (
        "| cartpole_swingup | simsr-bf16cl | 1 | 20.0 ± — (1) | 30.0 ± — (1) |"
        in (out / "table.md").read_text()
    )


def test_cli_refuses_a_missing_path_in_one_line_and_creates_nothing(tmp_path):
    out = tmp_path / "out"
    result = report(tmp_path / "missing", "--out", out)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("simsr.report: error: ")
    assert str(tmp_path / "missing") in result.stderr
    assert not out.exists()


def test_cli_refuses_inputs_without_results(tmp_path):
    (tmp_path / "empty").mkdir()
    result = report(tmp_path / "empty", "--out", tmp_path / "out")
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "no results" in result.stderr and str(tmp_path / "empty") in result.stderr
    assert not (tmp_path / "out").exists()


def test_cli_dispatches_tsne():
    result = report("tsne")  # no checkpoint: the tsne parser's own refusal
    assert result.returncode == 2 and "tsne" in result.stderr


def test_cli_refuses_an_out_that_is_a_file_in_one_line(tmp_path):
    (tmp_path / "table.md").write_text("keep me")
    result = report(tmp_path, "--out", tmp_path / "table.md")
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert (
        result.stderr.startswith("simsr.report: error: ") and "exists and is not a directory" in result.stderr
    )
    assert (tmp_path / "table.md").read_text() == "keep me"


# round 3, cases 16 and 17: a damaged eval.csv is left out, the note naming the file and line
@pytest.mark.parametrize(
    "rows,said",
    [
        ([[0, "5.0"], [1000, "nan"]], "line 3: return_mean is nan, not a finite return"),
        ([[0, "5.0"], [1000, "inf"]], "line 3: return_mean is inf, not a finite return"),
        ([[0, "5.0"], [2000, "9.0"], [1000, "7.0"]], "line 4: frames 1000 after frames 2000"),
        ([[0, "5.0"], [1000, "7.0"], [1000, "8.0"]], "line 4: frames 1000 after frames 1000"),
        ([[0, "5.0"], [1000, "7."]], None),  # "7." is a number: read
    ],
    ids=["nan", "inf", "out_of_order", "duplicated", "valid"],
)
def test_a_damaged_eval_csv_is_left_out_with_its_file_and_line(tmp_path, rows, said):
    good, bad = tmp_path / "good" / "run", tmp_path / "bad" / "run"
    write_run_dir(good, "cartpole", "swingup", None, "simsr", 1, {0: 1.0, 1000: 2.0})
    write_run_dir(bad, "cartpole", "swingup", None, "none", 1, {0: 1.0})
    with open(bad / "eval.csv", "w", newline="") as f:
        csv.writer(f).writerows([["frames", "return_mean", "return_std", "episodes"]])
        csv.writer(f).writerows([[frames, value, "1.000", 10] for frames, value in rows])
    runs, notes = runs_lib.collect([tmp_path])
    if said is None:
        assert len(runs) == 2 and notes == []
        return
    assert [r.method for r in runs] == ["simsr"]
    assert notes == [f"skipped {bad}: {bad / 'eval.csv'}, {said}" + notes[0].split(said, 1)[1]]
    result = report(tmp_path, "--out", tmp_path / "out")
    assert result.returncode == 0, result.stderr
    assert f"skipped {bad}: {bad / 'eval.csv'}, {said}" in result.stdout
    assert "nan" not in (tmp_path / "out" / "table.md").read_text()


def test_bootstrap_intervals_have_the_level_and_width_of_the_exact_stratified_bootstrap():
    """The 95% percentile intervals against the exact stratified bootstrap distribution,
    enumerated: 3 runs on each of 2 tasks, resampled with replacement within each task, gives
    27 x 27 equally likely resamples. rliable's Monte Carlo endpoints (2000 reps) must lie
    between the exact distribution's 1.5% and 3.5% quantiles (lower) and its 96.5% and 98.5%
    quantiles (upper): a 90% or 99% interval, or one resampled across tasks, would not."""
    import itertools

    scores = {"task_a": [600.0, 750.0, 950.0], "task_b": [0.0, 80.0, 300.0]}
    runs = [
        runs_lib.Run(task, "m", seed, np.array([0, 1000]), np.array([0.0, value]), Path(f"{task}{seed}"))
        for task, values in scores.items()
        for seed, value in enumerate(values, start=1)
    ]
    agg = aggregates.compute(runs, frames=1000, reps=2000, seed=0)
    columns = [np.array(v) / aggregates.DMC_MAX_RETURN for v in scores.values()]
    draws = [[column[list(idx)] for idx in itertools.product(range(3), repeat=3)] for column in columns]
    exact = np.array([aggregates.aggregate(np.stack([a, b], axis=1)) for a in draws[0] for b in draws[1]])
    low, high = agg.intervals["m"]
    for k, name in enumerate(aggregates.METRICS):
        q = np.quantile(exact[:, k], [0.015, 0.035, 0.965, 0.985])
        assert q[0] - 1e-9 <= low[k] <= q[1] + 1e-9, (name, low[k], q)
        assert q[2] - 1e-9 <= high[k] <= q[3] + 1e-9, (name, high[k], q)
    # resampling the six scores together, not within each task, would put the mean's lower
    # end outside that band
    pooled = np.concatenate(columns)
    mixed = [pooled[list(idx)].mean() for idx in itertools.product(range(6), repeat=6)]
    q = np.quantile(exact[:, 1], [0.015, 0.035])
    assert not q[0] <= np.quantile(mixed, 0.025) <= q[1]
