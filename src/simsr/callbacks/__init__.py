from simsr.callbacks.collector import Collector
from simsr.callbacks.evaluator import Evaluator
from simsr.callbacks.progress import FrameProgressBar

__all__ = ["Collector", "Evaluator", "FrameProgressBar"]
