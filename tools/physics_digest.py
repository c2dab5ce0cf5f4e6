"""Does another MuJoCo / dm_control give the same physics? Seeded open-loop random rollouts.

For each task, steps ``--episodes`` episodes of uniform random actions (``np.random.default_rng
(seed)``, the same sequence whatever the physics; task RNG ``random=seed``; rewards summed over
the action repeat) through dm_control's own ``suite.load``, writes ``<out>/<task>.npz`` (the
physics state, qpos and qvel, after every agent step, and each step's reward) and prints one
JSON line: the versions, the mean return and the rewarded agent steps per episode. Run it under
two interpreters (e.g. a second virtual environment with an older ``mujoco`` and
``dm_control``), then ``--compare`` the two output folders: per task, the largest state
difference over each episode's first steps, the agent step where the two first differ by more
than 1e-6 (rounding differences grow: the tasks are chaotic), and the returns side by side.
It needs only dm_control and numpy, not simsr.

    .venv/bin/python tools/physics_digest.py --out /tmp/digest-new
    /tmp/old/bin/python tools/physics_digest.py --out /tmp/digest-old
    .venv/bin/python tools/physics_digest.py --compare /tmp/digest-new /tmp/digest-old

The action repeat of each task is its experiment's (``conf/experiment/<task>.yaml``) unless
``--action-repeat`` sets one for all.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parent.parent / "conf" / "experiment"
DEFAULT_TASKS = "cartpole_swingup,finger_spin,walker_walk,cheetah_run,reacher_easy,ball_in_cup_catch"


def experiment_action_repeat(task: str) -> int:
    path = EXPERIMENTS / f"{task}.yaml"
    if not path.is_file():
        sys.exit(f"physics_digest: no experiment file {path.name} for task {task!r}; give --action-repeat")
    found = re.search(r"^\s*action_repeat:\s*(\d+)\s*$", path.read_text(), re.MULTILINE)
    if found is None:
        sys.exit(f"physics_digest: {path.name} sets no env.action_repeat; give --action-repeat")
    return int(found.group(1))


def suite_task(task: str) -> tuple[str, str] | None:
    """``(domain, task)`` of a ``domain_task`` name in dm_control's suite, else None."""
    from dm_control import suite  # noqa: PLC0415  (imported here: --compare does not need it)

    return next(((d, t) for d, t in suite.ALL_TASKS if f"{d}_{t}" == task), None)


def rollouts(task: str, action_repeat: int, episodes: int, seed: int, out: Path) -> dict:
    import mujoco  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415
    from dm_control import suite  # noqa: PLC0415

    env = suite.load(*suite_task(task), task_kwargs={"random": seed})
    rng = np.random.default_rng(seed)
    spec = env.action_spec()
    states, rewards = [], []
    for _ in range(episodes):
        time_step, episode_states, episode_rewards = env.reset(), [], []
        while not time_step.last():
            action = rng.uniform(spec.minimum, spec.maximum)
            reward = 0.0
            for _ in range(action_repeat):
                time_step = env.step(action)
                reward += time_step.reward or 0.0
                if time_step.last():
                    break
            data = env.physics.data
            episode_states.append(np.concatenate([data.qpos, data.qvel]).astype(np.float64))
            episode_rewards.append(reward)
        states.append(episode_states)
        rewards.append(episode_rewards)
    states, rewards = np.asarray(states), np.asarray(rewards)
    from importlib.metadata import version  # noqa: PLC0415

    info = {
        "task": task,
        "action_repeat": action_repeat,
        "episodes": episodes,
        "seed": seed,
        "mujoco": mujoco.__version__,
        "dm_control": version("dm_control"),
        "mean_return": round(float(rewards.sum(1).mean()), 3),
        "rewarded_steps_per_episode": round(float((rewards > 0).sum(1).mean()), 3),
    }
    partial = out / f".{task}.npz.partial"  # replaced whole: an interrupted run leaves no half file
    with partial.open("wb") as f:
        np.savez(f, states=states, rewards=rewards, info=json.dumps(info))
    partial.replace(out / f"{task}.npz")
    return info


MATCHED = ("action_repeat", "episodes", "seed")  # what two runs must share to be compared


def compare(a: Path, b: Path, first_steps: int = 10, tolerance: float = 1e-6) -> int:
    """Print, per task, how far apart the two folders' physics are. 0 when every task is in
    both, run alike, and no episode's trajectories part by more than ``tolerance`` within
    ``first_steps`` agent steps (rounding differences may grow after that); else 1."""
    import numpy as np  # noqa: PLC0415

    for folder in (a, b):
        if not folder.is_dir():
            sys.exit(f"physics_digest: --compare {folder} is not a folder of this tool's output")
    names = {f.name for f in a.glob("*.npz")}, {f.name for f in b.glob("*.npz")}
    if not names[0] & names[1]:
        sys.exit(f"physics_digest: {a} and {b} share no task (<task>.npz); nothing to compare")
    failed = 0
    for name in sorted(names[0] ^ names[1]):
        print(f"{name[:-4]}: only in {a if name in names[0] else b}")
        failed += 1
    for name in sorted(names[0] & names[1]):
        with np.load(a / name) as x, np.load(b / name) as y:
            ix, iy = json.loads(str(x["info"])), json.loads(str(y["info"]))
            sx, sy = x["states"], y["states"]
        unlike = [f"{k} {ix[k]} vs {iy[k]}" for k in MATCHED if ix[k] != iy[k]]
        if unlike or sx.shape != sy.shape:
            why = ", ".join(unlike) or f"shape {sx.shape} vs {sy.shape}"
            print(f"{name[:-4]}: not the same rollouts ({why})")
            failed += 1
            continue
        gap = np.abs(sx - sy).max(axis=2)  # (episode, step after which)
        over = ~(gap <= tolerance)  # a NaN on either side counts as apart
        parted = [int(np.argmax(row)) + 1 for row in over if row.any()]  # agent steps count from 1
        head = gap[:, :first_steps]
        early = float(np.where(np.isnan(head), np.inf, head).max())
        failed += bool(over[:, :first_steps].any())
        where = (
            f" at agent step {min(parted)}-{max(parted)} (median {int(np.median(parted))})" if parted else ""
        )
        print(
            f"{name[:-4]} (action repeat {ix['action_repeat']}, {gap.shape[0]} episodes of "
            f"{gap.shape[1]} steps): largest state gap over the first {first_steps} steps {early:.1e}; "
            f"{len(parted)} episodes part by > {tolerance:g}{where}; mean return {ix['mean_return']} "
            f"(mujoco {ix['mujoco']}) vs {iy['mean_return']} (mujoco {iy['mujoco']}); rewarded steps "
            f"per episode {ix['rewarded_steps_per_episode']} vs {iy['rewarded_steps_per_episode']}"
        )
    return 1 if failed else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--tasks", default=DEFAULT_TASKS, help="comma-separated domain_task names")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--action-repeat", type=int, default=None, help="for every task (default: each task's experiment's)"
    )
    p.add_argument("--out", type=Path, default=Path("physics-digest"), help="folder for <task>.npz")
    p.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"), help="compare two --out folders")
    args = p.parse_args()
    if args.compare:
        return compare(*args.compare)
    for flag, value, low in (("--episodes", args.episodes, 1), ("--seed", args.seed, 0)):
        if value < low:
            p.error(f"{flag} {value}: must be >= {low}")
    if args.action_repeat is not None and args.action_repeat < 1:
        p.error(f"--action-repeat {args.action_repeat}: must be >= 1")
    tasks = [t for t in args.tasks.split(",") if t]
    if not tasks:
        p.error(f"--tasks {args.tasks!r} names no task; give domain_task names, e.g. {DEFAULT_TASKS}")
    for task in tasks:  # every check before anything is written
        if suite_task(task) is None:
            p.error(f"--tasks: unknown task {task!r}; tasks are dm_control suite names, e.g. {DEFAULT_TASKS}")
    repeats = [args.action_repeat or experiment_action_repeat(t) for t in tasks]
    args.out.mkdir(parents=True, exist_ok=True)
    for task, repeat in zip(tasks, repeats):
        print(json.dumps(rollouts(task, repeat, args.episodes, args.seed, args.out)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
