"""Published 100k-frame returns on the PlaNet benchmark, and the one each of our presets reproduces.

CURL, SAC+AE, pixel SAC and State SAC: the CURL paper (Laskin et al. 2020), Table 1; DrQ: the
DrQ paper (Kostrikov et al. 2021), Table 1; each (mean, ± as published). CURL's Pixel SAC row at
100k repeats its 500k row digit for digit (docs/objectives.md, "The published columns"), hence
the mark on it. All were measured on the suite's own backgrounds. SimSR's paper gives curves
only, and our ablations of an objective have no published twin.
"""

from __future__ import annotations

CURL_100K = {
    "finger_spin": (767, 56),
    "cartpole_swingup": (582, 146),
    "reacher_easy": (538, 233),
    "cheetah_run": (299, 48),
    "walker_walk": (403, 24),
    "ball_in_cup_catch": (769, 43),
}
DRQ_100K = {
    "finger_spin": (901, 104),
    "cartpole_swingup": (759, 92),
    "reacher_easy": (601, 213),
    "cheetah_run": (344, 67),
    "walker_walk": (612, 164),
    "ball_in_cup_catch": (913, 53),
}
SAC_AE_100K = {
    "finger_spin": (740, 64),
    "cartpole_swingup": (311, 11),
    "reacher_easy": (274, 14),
    "cheetah_run": (267, 24),
    "walker_walk": (394, 22),
    "ball_in_cup_catch": (391, 82),
}
PIXEL_SAC_100K = {
    "finger_spin": (179, 66),
    "cartpole_swingup": (419, 40),
    "reacher_easy": (145, 30),
    "cheetah_run": (197, 15),
    "walker_walk": (42, 12),
    "ball_in_cup_catch": (312, 63),
}
STATE_SAC_100K = {
    "finger_spin": (811, 46),
    "cartpole_swingup": (835, 22),
    "reacher_easy": (746, 25),
    "cheetah_run": (616, 18),
    "walker_walk": (891, 82),
    "ball_in_cup_catch": (746, 91),
}
PIXEL_SAC_MARK = " (its 500k row)"


def _value(name: str, table: dict, task: str, mark: str = "") -> str:
    mean, pm = table[task]
    return f"{name} {mean} ± {pm}{mark}"


def published(task: str, objective: str | None, obs_type: str | None, background: str | None) -> str:
    """The published 100k-frame return of the baseline that ``objective`` (a name in
    conf/agent/objective/) reproduces on ``task`` from ``obs_type`` observations, or a dash.
    State SAC is ``none-identity`` (the state itself as the latent), not ``none`` (SimSR's
    learned L2 head on it). ``background`` None counts as ``none``."""
    if background not in (None, "none"):
        return "—"
    if obs_type == "states" and objective == "none-identity" and task in STATE_SAC_100K:
        return _value("State SAC", STATE_SAC_100K, task)
    if obs_type != "pixels":
        return "—"
    if objective == "none-sacae" and task in PIXEL_SAC_100K:
        return _value("pixel SAC", PIXEL_SAC_100K, task, PIXEL_SAC_MARK)
    if objective == "curl" and task in CURL_100K:
        return _value("CURL", CURL_100K, task)
    return "—"


def published_for_seeds(task: str, kinds: list[tuple[str | None, str | None, str | None]]) -> str:
    """:func:`published` for a row of seeds, each given as (objective, obs_type, background): a
    dash where they differ, since the row then stands for no one baseline. A missing obs_type or
    background is read as ``pixels`` or ``none``: records from before they were written were
    all pixel runs on the suite's own backgrounds."""
    distinct = {
        (objective, obs_type or "pixels", background or "none") for objective, obs_type, background in kinds
    }
    return published(task, *distinct.pop()) if len(distinct) == 1 else "—"


def from_pixels(task: str) -> list[str]:
    """Every published 100k-frame return from pixels on ``task``, e.g. ``"DrQ 759 ± 92"``."""
    tables = [("CURL", CURL_100K, ""), ("DrQ", DRQ_100K, ""), ("SAC+AE", SAC_AE_100K, "")]
    tables.append(("pixel SAC", PIXEL_SAC_100K, PIXEL_SAC_MARK))
    return [_value(name, table, task, mark) for name, table, mark in tables if task in table]
