"""The benchmark tools' bookkeeping: what a results record says about the code that made it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def load_tool(name: str):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_resumed_run_keeps_the_commit_of_each_earlier_part():
    earlier_parts = load_tool("bench_learning").earlier_parts
    part1 = {"commit": "aaa", "dirty": True, "dirty_files": ["README.md"], "last_eval_frames": 30000}
    part2 = {"commit": "bbb", "dirty": False, "dirty_files": []}

    after_part1 = {**part1, "earlier_parts": []}
    parts = earlier_parts(after_part1, part2)
    assert parts == [part1]

    # a third part at the same commit as the second adds nothing; at another commit it adds the second
    after_part2 = {**part2, "last_eval_frames": 60000, "earlier_parts": parts}
    assert earlier_parts(after_part2, part2) == [part1]
    part3 = {"commit": "ccc", "dirty": False, "dirty_files": []}
    assert earlier_parts(after_part2, part3) == [part1, {**part2, "last_eval_frames": 60000}]


def test_a_first_part_has_no_earlier_parts():
    earlier_parts = load_tool("bench_learning").earlier_parts
    assert earlier_parts({}, {"commit": "aaa", "dirty": False, "dirty_files": []}) == []
