"""``tools/gpu_check.sh --cpu``: the GPU check, run end to end on a CPU at tiny sizes, so that
the command a GPU machine runs once per visit does not rot between visits. Every part runs
(real rendering, real updates, real ``python -m simsr.train`` runs, a checkpoint loaded, a
resume, an exact resume) and prints its JSON line, ok; the summary says so."""

import json
import os
import subprocess
import sys
import tarfile

import pytest
import torch

from conftest import REPO
from simsr.testing import HostReads

PARTS = ["install", "device", "render", "update", "syncs", "train", "load", "resume", "exact_resume"]


def gpu_check(tmp_path, *args, **env):
    out = tmp_path / "out"
    out.mkdir()
    inherited = {k: v for k, v in os.environ.items() if not k.startswith("GPU_CHECK_")}
    result = subprocess.run(
        ["bash", "tools/gpu_check.sh", *args],
        cwd=REPO,
        env={**inherited, "GPU_CHECK_DIR": str(tmp_path / "work"), "OUT": str(out), **env},
        capture_output=True,
        text=True,
        timeout=870,
    )
    lines = [json.loads(text) for text in result.stdout.splitlines() if text.startswith("{")]
    return result, lines, out


@pytest.fixture(scope="module")
def check(tmp_path_factory):
    return gpu_check(tmp_path_factory.mktemp("gpu_check"), "--cpu")


@pytest.mark.slow
def test_every_part_prints_an_ok_line_and_the_summary_says_so(check):
    result, lines, out = check
    by_part = {line["part"]: line for line in lines}
    failed = {p: by_part[p].get("error") for p in PARTS if p in by_part and not by_part[p]["ok"]}
    assert not failed, failed
    assert [line["part"] for line in lines] == [*PARTS, "summary"], result.stderr[-2000:]
    assert result.returncode == 0
    summary = lines[-1]
    assert summary["ok"] and summary["failed"] == [] and summary["mode"] == "cpu"
    assert summary["parts"] == dict.fromkeys(PARTS, True) and summary["selected"] == PARTS
    # what the device tool brings back: the same lines, and the parts' logs
    assert (out / "gpu_check.jsonl").read_text().splitlines() == result.stdout.splitlines()
    assert (out / "gpu_check_logs.tar.gz").stat().st_size > 0


@pytest.mark.slow
def test_the_parts_measure_what_they_say(check):
    _, lines, _ = check
    part = {line["part"]: line for line in lines}
    assert part["render"]["gl"]["renderer"] and part["render"]["ms_per_frame"] > 0
    update = part["update"]
    assert update["reference_ms_per_update"] > 0 and len(update["variants"]) == 2
    assert {v["precision"] for v in update["variants"].values()} == {"fp32", "bf16"}
    assert all(v["ms_per_update"] > 0 and v["speedup"] > 0 for v in update["variants"].values())
    syncs = part["syncs"]
    assert syncs["updates"] == 10 and syncs["host_reads_per_update"] >= 1  # the action, at least
    assert syncs["cuda_syncs_per_update"] is None and syncs["device_reads_per_update"] == 0  # a CPU run
    train = part["train"]
    assert list(train["evaluations"]) == ["0", "1000"] and train["checkpoints"] and train["fps_wall"] > 0
    load = part["load"]
    assert load["devices"] == ["cpu"] and load["frames"] == train["frames"] and load["parameters"] > 0
    assert part["resume"]["resumed"] and part["resume"]["frames"] >= 1200
    assert part["exact_resume"]["bit_exact"] and part["exact_resume"]["checkpoint_differences"] == []


def test_a_part_that_cannot_run_still_prints_its_line_and_the_summary_fails(tmp_path):
    """With no time left for any part, each still gets its line (not run, and why), and the
    summary and the exit status say the check failed."""
    result, lines, out = gpu_check(tmp_path, "--cpu", GPU_CHECK_BUDGET_S="0")
    assert [line["part"] for line in lines] == [*PARTS, "summary"]
    assert all(not line["ok"] and "budget" in line["error"] for line in lines[:-1])
    assert lines[-1]["failed"] == PARTS and not lines[-1]["ok"]
    assert result.returncode == 1
    assert len((out / "gpu_check.jsonl").read_text().splitlines()) == len(PARTS) + 1


def test_a_selection_of_parts_runs_only_those_and_the_summary_counts_only_them(tmp_path):
    """GPU_CHECK_PARTS (a second visit's rerun of what failed): install and the selected parts
    print lines, in the check's order, each once; the others none, and are not counted as missing."""
    parts = "render,device,render"
    result, lines, _ = gpu_check(tmp_path, "--cpu", GPU_CHECK_BUDGET_S="0", GPU_CHECK_PARTS=parts)
    assert [line["part"] for line in lines] == ["install", "device", "render", "summary"]  # install: always
    assert lines[-1]["selected"] == ["install", "device", "render"]
    assert lines[-1]["failed"] == ["install", "device", "render"]
    assert result.returncode == 1


STOPS_THE_CHECK_AT_RENDER = """#!/bin/bash
# stands in for python: `tools/gpu_check.py PART ... --work DIR ...` leaves PART's ok line, but
# render kills the check itself (its parent's parent: the check -> timeout -> this), as the
# device tool does to a command at its limit
part=$2
while (($#)); do [[ $1 == --work ]] && work=$2; shift; done
if [[ $part == render ]]; then kill -9 "$(awk '{print $4}' /proc/$PPID/stat)"; exit 1; fi
echo "{\\"part\\": \\"$part\\", \\"ok\\": true, \\"seconds\\": 0.0}" >"$work/$part.json"
"""


def test_a_check_killed_midway_still_returns_the_logs_of_the_parts_that_ended(tmp_path):
    stub = tmp_path / "python"
    stub.write_text(STOPS_THE_CHECK_AT_RENDER)
    stub.chmod(0o755)
    result, lines, out = gpu_check(tmp_path, "--cpu", PYTHON=str(stub), GPU_CHECK_PARTS="device,render,train")
    assert result.returncode == -9, result.stderr
    assert [line["part"] for line in lines] == ["install", "device"]
    with tarfile.open(out / "gpu_check_logs.tar.gz") as logs:
        names = set(logs.getnames())
    assert {"./install.log", "./device.log"} <= names and "./render.log" not in names


@pytest.mark.parametrize("parts", ["device render", ",device", "device,", "device\nrender"])
def test_a_malformed_selection_is_one_line_and_status_2(tmp_path, parts):
    result, lines, _ = gpu_check(tmp_path, "--cpu", GPU_CHECK_PARTS=parts)
    assert result.returncode == 2 and lines == []
    assert result.stderr.startswith("gpu_check.sh: GPU_CHECK_PARTS=") and result.stderr.count("\n") == 1
    assert "is not a comma-separated list of parts; the choices are install,device," in result.stderr
    assert not (tmp_path / "work").exists()


def test_an_unknown_part_is_one_line_and_status_2(tmp_path):
    result, lines, _ = gpu_check(tmp_path, "--cpu", GPU_CHECK_PARTS="device,trian")
    assert result.returncode == 2 and lines == []
    assert result.stderr.strip() == (
        "gpu_check.sh: unknown part 'trian' in GPU_CHECK_PARTS; the choices are " + ",".join(PARTS)
    )
    assert not (tmp_path / "work").exists()


def test_gathering_wheels_outside_the_project_interpreter_stops_before_writing(tmp_path):
    """Without the trainer's packages (here: no site-packages at all) no version can be
    pinned: one line naming the interpreter to use, status 1, no folder made."""
    dest = tmp_path / "wheels"
    result = subprocess.run(
        [sys.executable, "-I", "-S", "tools/gather_gpu_wheels.py", "--dest", str(dest)],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 1 and result.stdout == ""
    assert result.stderr.startswith("gather_gpu_wheels: mujoco, mujoco-core, dm-control")
    advice = "run it with the project's interpreter: .venv/bin/python tools/gather_gpu_wheels.py"
    assert result.stderr.strip().endswith(advice)
    assert result.stderr.count("\n") == 1
    assert not dest.exists()


def test_a_bad_argument_is_one_line_and_status_2(tmp_path):
    result, lines, _ = gpu_check(tmp_path, "--gpu")
    assert result.returncode == 2 and lines == []
    assert result.stderr.strip() == "gpu_check.sh: unknown argument '--gpu'; the choices are --cpu (or none)"
    assert not (tmp_path / "work").exists()


def test_host_reads_counts_each_read_of_a_tensor_value_by_kind():
    """What the syncs part counts: every way the host reads a value, and no other call."""
    t = torch.tensor([1.5])
    with HostReads() as reads:
        t.item(), bool(t), int(t), float(t), t.cpu(), t.tolist(), t.numpy(), [0, 1][torch.tensor(1)]
        t.to(torch.float64), t.to("cpu"), t + 1, t.sum()  # a dtype change, a no-op move, arithmetic
        reads.active = False
        t.item()
    assert reads.reads == dict.fromkeys(
        ["item", "__bool__", "__int__", "__float__", "cpu", "tolist", "numpy", "__index__"], 1
    )
    assert reads.total() == 8 and reads.total(device_only=True) == 0  # all on the CPU: no sync


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is there")
@pytest.mark.parametrize("tool", ["bench_update", "bench_loop"])
def test_the_benchmarks_refuse_a_gpu_they_cannot_see_in_one_line(tool):
    result = subprocess.run(
        [sys.executable, f"tools/{tool}.py", "--accelerator", "gpu"], cwd=REPO, capture_output=True, text=True
    )
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.startswith(f"{tool}: --accelerator gpu needs a CUDA GPU")
    assert result.stderr.count("\n") == 1
