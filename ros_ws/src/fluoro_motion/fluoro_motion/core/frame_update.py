"""One fluoroscopy frame from a C-arm -> the preoperative centerlines moved by the network's prediction (paper
II-B), as ``fluoro_motion_node`` runs it, without ROS.

A C-arm may read its detector at a finer resolution than the network was trained on (the simulated C-arm's 256 x
256 against the shipped network's 128 x 128 of the same field of view): the frame is binned by the integer factor
between the two (mean of ``b x b`` pixels, the same rays the training frames averaged), and the camera matrix
``K`` is binned with it (pixel centre convention of :mod:`guidewire_sim.core.imaging.carm`). The network is tied to
the C-arm pose it was trained for: :meth:`CenterlineUpdater.check_camera` refuses any other (equal up to scale).
A biplane network (issue 40) takes a frame of each of its two C-arms, checked one by one (``view`` 0 and 1).
"""
from __future__ import annotations

import numpy as np

from .model_io import MotionPredictor, same_projection


def binned_intrinsics(K: np.ndarray, factor: int) -> np.ndarray:
    """``K`` of the detector read out in ``factor x factor`` bins: ``u_b = (u + 1/2) / b - 1/2``."""
    b = float(factor)
    S = np.array([[1 / b, 0.0, 0.5 / b - 0.5], [0.0, 1 / b, 0.5 / b - 0.5], [0.0, 0.0, 1.0]])
    return S @ np.asarray(K, float)


def bin_image(image: np.ndarray, factor: int) -> np.ndarray:
    """(H, W) -> (H / b, W / b) float32 block means."""
    img = np.asarray(image, np.float32)
    if factor == 1:
        return img
    h, w = img.shape
    if h % factor or w % factor:
        raise ValueError(f'{w}x{h} frame is not a multiple of the binning {factor}')
    return img.reshape(h // factor, factor, w // factor, factor).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


class CenterlineUpdater:
    """The preoperative centerline points (P, 3) mm of ``tree`` moved by the prediction from each frame."""

    def __init__(self, predictor: MotionPredictor, tree) -> None:
        self.predictor = predictor
        self.tree = tree
        self.rest_mm = tree.all_points()
        #: centerline points outside the network's grid: not moved (:meth:`MotionPredictor.displace`)
        self.outside_points = int((~predictor.grid.contains(self.rest_mm)).sum())
        self.factors: list[int | None] = [None] * predictor.views

    @property
    def factor(self) -> int | None:
        return self.factors[0]

    def check_camera(self, K: np.ndarray, width: int, height: int, R: np.ndarray, t: np.ndarray,
                     view: int = 0) -> int:
        """The binning factor from this C-arm to the network's input; ValueError if the C-arm is not the one the
        network was trained for (size not an integer multiple, or another projection). ``view``: 0, or 1 for a
        biplane network's second C-arm."""
        if view not in range(self.predictor.views):
            raise ValueError(f'view {view}: the network has {self.predictor.views} view(s)')
        h_net, w_net = self.predictor.image_hw
        if width % w_net or height % h_net or width // w_net != height // h_net:
            raise ValueError(f'a {width}x{height} frame does not bin to the network\'s {w_net}x{h_net}')
        factor = width // w_net
        P = binned_intrinsics(K, factor) @ np.hstack([np.asarray(R, float), np.asarray(t, float).reshape(3, 1)])
        if not same_projection(P, self.predictor.P if view == 0 else self.predictor.P_b, atol=1e-5):
            raise ValueError('the C-arm pose or intrinsics differ from the ones the motion network was trained for'
                             + (' (second view)' if view else ''))
        self.factors[view] = factor
        return factor

    def update(self, image: np.ndarray, image_b: np.ndarray | None = None) -> np.ndarray:
        """(P, 3) mm centerline points for a frame (H, W) of the checked C-arm (and, biplane, the second C-arm's
        frame of the same instant)."""
        if any(f is None for f in self.factors):
            raise ValueError('check_camera first: the C-arm of the frames is not known yet')
        frames = [bin_image(image, self.factors[0])]
        if image_b is not None:
            if self.predictor.views != 2:
                raise ValueError('a single-view network takes one frame')
            frames.append(bin_image(image_b, self.factors[1]))
        field = self.predictor.predict(*frames)
        return self.predictor.displace(field, self.rest_mm)
