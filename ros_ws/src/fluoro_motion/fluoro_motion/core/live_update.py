"""Closed-loop centerline update from simulated fluoroscopy (paper II-B in the loop, Table I f).

:class:`FrameRenderer` renders the frame a motion network's C-arm sees of the preoperative CT deformed by the
anatomy's motion field at time ``t`` (non-contrast, as the training data: the field on the 8 mm field grid,
trilinear), with the guidewire drawn in and quantum noise. :class:`PredictedCenterlines` is a centerline provider
for the navigation environment (``sim -> (P, 3)`` points in ``VesselTree.all_points`` order): every
``1 / update_hz`` s of simulated time it renders the current frame, predicts the displacement field with the
network and moves the *preoperative* centerlines by it; in between it returns the last prediction (a fluoroscopy
rate of ``update_hz`` frames per second). The controller never sees the true current centerlines.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from guidewire_sim.core.imaging.carm import CArm
from guidewire_sim.core.imaging.frames import FrameRenderer

from .model_io import MotionPredictor, same_projection, training_data_config

log = logging.getLogger(__name__)


def carm_of_model(provenance: dict) -> CArm:
    """The (binned) C-arm a model was trained for, from its provenance's dataset configuration."""
    cfg = training_data_config(provenance)
    return CArm(cfg.carm.binned(cfg.image_binning))


class PredictedCenterlines:
    """Centerline provider: the preoperative tree moved by the network's prediction from the current frame."""

    def __init__(self, predictor: MotionPredictor, tree, renderer: FrameRenderer, update_hz: float = 10.0) -> None:
        if not (math.isfinite(update_hz) and update_hz > 0):
            raise ValueError('update_hz must be > 0')
        if not same_projection(renderer.carm.P, predictor.P):
            raise ValueError("the renderer's C-arm differs from the one the network was trained for")
        self.predictor, self.renderer = predictor, renderer
        self.rest = tree.all_points()
        self.period_s = 1.0 / update_hz
        self._t: float | None = None
        self._points = self.rest
        self.frames = 0

    def reset(self, seed: int) -> None:
        """A new episode: forget the last prediction (the first call renders a frame) and restart the noise from
        ``seed``, so an episode's frames depend on its own seed only, not on how many frames earlier episodes
        took (the navigation environment calls this from ``reset``)."""
        self.renderer.reseed(seed)
        self._t = None
        self._points = self.rest

    def __call__(self, sim) -> np.ndarray:
        t = float(sim.time_s)
        if self._t is None or t < self._t or t - self._t >= self.period_s - 1e-9:
            image = self.renderer.render(t, sim.state.positions_mm)
            field = self.predictor.predict(image)
            self._points = self.predictor.displace(field, self.rest)
            self._t = t
            self.frames += 1
        return self._points


def predicted_centerlines(model_path, tree, field, update_hz: float = 10.0, seed: int = 0) -> PredictedCenterlines:
    """Provider for ``tree`` moving with ``field``, from a model file (its own C-arm and image size)."""
    from .model_io import load_model
    model, provenance = load_model(model_path)
    renderer = FrameRenderer(carm_of_model(provenance), field, drr=training_data_config(provenance).drr, seed=seed)
    return PredictedCenterlines(MotionPredictor(model), tree, renderer, update_hz)
