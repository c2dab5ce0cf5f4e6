"""simsr: SimSR representations + Soft Actor-Critic from pixels on the DeepMind Control Suite."""

import os

# Headless rendering by default; a user's own MUJOCO_GL (osmesa, glfw) wins.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
