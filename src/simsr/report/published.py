"""Published 100k-frame returns on the PlaNet benchmark, and the one each of our presets reproduces.

CURL, SAC+AE, pixel SAC and State SAC: the CURL paper (Laskin et al. 2020), Table 1; DrQ: the
DrQ paper (Kostrikov et al. 2021), Table 1. CURL's Pixel SAC row at 100k repeats its 500k row
digit for digit (docs/objectives.md, "The published columns"), hence the mark on it. SimSR's
paper gives curves only, and our ablations and variants of an objective have no published twin.
"""

from __future__ import annotations

# Mean episode return at 100k environment frames, from pixels.
PUBLISHED_100K = {
    "finger_spin": {"CURL": 767, "DrQ": 901, "SAC+AE": 740},
    "cartpole_swingup": {"CURL": 582, "DrQ": 759, "SAC+AE": 311, "pixel SAC": 419},
    "reacher_easy": {"CURL": 538, "DrQ": 601, "SAC+AE": 274},
    "cheetah_run": {"CURL": 299, "DrQ": 344, "SAC+AE": 267},
    "walker_walk": {"CURL": 403, "DrQ": 612, "SAC+AE": 394},
    "ball_in_cup_catch": {"CURL": 769, "DrQ": 913, "SAC+AE": 391},
}

# (mean, ± as published) at 100k frames, CURL paper Table 1.
PIXEL_SAC_100K = {
    "cartpole_swingup": (419, 40),
    "finger_spin": (179, 66),
    "walker_walk": (42, 12),
    "cheetah_run": (197, 15),
    "reacher_easy": (145, 30),
    "ball_in_cup_catch": (312, 63),
}
STATE_SAC_100K = {
    "cartpole_swingup": (835, 22),
    "finger_spin": (811, 46),
    "walker_walk": (891, 82),
    "cheetah_run": (616, 18),
    "reacher_easy": (746, 25),
    "ball_in_cup_catch": (746, 91),
}
CURL_100K_PM = {"cartpole_swingup": 146}  # the spread the calibration is read against


def published(task: str, obs_type: str | None, objective: str | None) -> str:
    """The published 100k-frame return of the baseline that ``objective`` (a name in
    conf/agent/objective/) reproduces on ``task`` from ``obs_type`` observations, or a dash."""
    if obs_type == "states" and objective in ("none-identity", "none") and task in STATE_SAC_100K:
        mean, pm = STATE_SAC_100K[task]
        return f"State SAC {mean} ± {pm}"
    if obs_type != "pixels":
        return "—"
    if objective == "none-sacae" and task in PIXEL_SAC_100K:
        mean, pm = PIXEL_SAC_100K[task]
        return f"pixel SAC {mean} ± {pm} (its 500k row)"
    if objective == "curl" and task in PUBLISHED_100K:
        pm = f" ± {CURL_100K_PM[task]}" if task in CURL_100K_PM else ""
        return f"CURL {PUBLISHED_100K[task]['CURL']}{pm}"
    return "—"
