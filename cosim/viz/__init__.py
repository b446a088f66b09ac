"""Rerun: the recorder (:class:`Recorder`, the only code of cosim that imports ``rerun``) and the engine
observer that feeds it (:class:`RecorderObserver`)."""

from cosim.viz.observer import RecorderObserver
from cosim.viz.colors import pmf_colors, subsample_indices, uav_color, weight_colors
from cosim.viz.recorder import Recorder

__all__ = ["Recorder", "RecorderObserver", "pmf_colors", "subsample_indices", "uav_color", "weight_colors"]
