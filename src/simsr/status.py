"""How a run stands: ``<run>/status.json``, and the summary line a sweep ends with.

The trainer writes the state when it starts (``running``), when it stops (``complete``, or
``stopped`` by a signal after its checkpoint) and when it fails (``failed``, with the error's
first line). A run killed outright (SIGKILL, the OOM killer, a lost node) stays ``running``:
the summary reports it as not finished.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import socket
from pathlib import Path

FILE = "status.json"
STATES = ("running", "complete", "stopped", "failed")


def write(run_dir: Path, state: str, frames: int | None, total_frames: int | None,
          error: str | None = None, logs: list[str] | None = None) -> None:
    """``frames``: the run's frame count when known (None when it failed before training)."""
    if state not in STATES:
        raise ValueError(f"state must be one of {', '.join(STATES)}, got {state!r}")
    record = {"state": state, "frames": frames, "total_frames": total_frames,
              "error": error, "logs": logs or [], "host": socket.gethostname(), "pid": os.getpid(),
              "updated": dt.datetime.now().astimezone().isoformat(timespec="seconds")}
    path = Path(run_dir) / FILE
    tmp = path.with_name(f".{FILE}.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    os.replace(tmp, path)


def read(run_dir: Path) -> dict | None:
    try:
        record = json.loads((Path(run_dir) / FILE).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and record.get("state") in STATES else None


def _newest_checkpoint_frames(run_dir: Path) -> int | None:
    from simsr.checkpoint import CHECKPOINT_DIR, list_checkpoints  # noqa: PLC0415

    found = list_checkpoints(run_dir / CHECKPOINT_DIR)
    return int(found[-1].stem.split("-")[1]) if found else None


def summary(jobs: list[tuple[str, Path]]) -> tuple[list[str], bool]:
    """Lines that say which of a sweep's ``(label, run directory)`` jobs finished, which failed
    and where their logs are; and whether every one finished."""
    lines, finished = [], 0
    for label, run_dir in jobs:
        record = read(run_dir)
        state = record["state"] if record else "not started"
        if state == "complete":
            finished += 1
            continue
        logs = (record or {}).get("logs") or []
        where = f"; log: {', '.join(logs)}" if logs else ""
        if state == "failed":
            detail = f"failed: {record['error']}"
        elif state == "stopped":
            detail = "stopped by a signal"
        elif state == "running":
            detail = f"did not finish (killed, or still running on {record['host']})"
        else:
            detail = "never started"
        newest = _newest_checkpoint_frames(Path(run_dir))
        resume = (f"; a re-run continues from frame {newest}" if newest is not None
                  else "; a re-run starts it afresh")
        lines.append(f"  {label or 'job'}: {run_dir}: {detail}{resume}{where}")
    head = f"simsr: sweep: {finished} of {len(jobs)} jobs finished"
    return [head + (":" if lines else ""), *lines], finished == len(jobs)
