import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
CONFIG_DIR = str(REPO / "conf")


def compose(overrides=()):
    """The real Hydra config, composed as `python -m simsr.train` would."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return hydra_compose(config_name="config", overrides=list(overrides))


@pytest.fixture
def smoke_cfg():
    return compose(["experiment=smoke"])
