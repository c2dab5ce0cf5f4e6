"""Replay: a buffer that stores each frame once, and a torch dataset that samples it live.

``ReplayDataset`` is imported on first use, so tools that only need the buffer (and its
memory figures) do not pay for importing torch.
"""

from simsr.data.replay_buffer import ReplayBuffer

__all__ = ["ReplayBuffer", "ReplayDataset"]


def __getattr__(name):
    if name == "ReplayDataset":
        from simsr.data.dataset import ReplayDataset

        return ReplayDataset
    raise AttributeError(f"module 'simsr.data' has no attribute {name!r}")
