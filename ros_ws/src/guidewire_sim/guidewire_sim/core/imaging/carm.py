"""C-arm geometry: a pinhole X-ray camera posed by the clinical angles around an isocenter (paper II-B).

Frames (ARCHITECTURE.md): ``patient`` is the CT's NIfTI world frame (RAS+, mm: +x patient's right, +y anterior,
+z superior, see :mod:`guidewire_sim.core.imaging.ct`);
``fluoro_optical`` is the camera frame of the C-arm: origin at the
X-ray source (focal spot), +z from the source towards the detector, +x image right, +y image down.

Pose by the clinical angles. At LAO = CRA = 0 the beam runs posterior -> anterior (source under the table,
detector over the chest, the usual "AP" fluoroscopy position) and the image's up direction is the patient's
superior. The unit vector from the isocenter to the detector centre is::

    d = (-sin(lao) cos(cra), cos(lao) cos(cra), sin(cra))

i.e. positive ``lao_deg`` turns the detector towards the patient's left (LAO; negative = RAO) about the patient's
long (z) axis, positive ``cranial_deg`` tilts it towards the head (CRA; negative = CAU). The camera axes are the
AP axes ``x = +x_patient, y = -z_patient, z = +y_patient`` rotated by ``R_z(lao) R_x(cra)``. The image is
therefore seen from the source side: in the AP position the patient's right lies on the image's right (a
radiological display mirrors it; that is a display choice and changes nothing here).

Pixel convention (OpenCV, ``sensor_msgs/CameraInfo``): pixel ``(u, v)``, ``u`` along the columns (width), ``v``
along the rows (height), the centre of the top-left pixel at ``(0, 0)``, principal point at the detector centre
``((W - 1) / 2, (H - 1) / 2)`` plus an optional offset. The projection matrix ``P = K [R | t]`` (3 x 4) maps
homogeneous patient points ``(x, y, z, 1)`` to ``(u w, v w, w)`` with ``w`` = depth along the camera z axis (mm
from the source).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class CArmConfig:
    """Geometry of the C-arm and its pose.

    Defaults: an angiography C-arm (source-to-detector 1,200 mm, source-to-isocenter 800 mm, magnification 1.5 at
    the isocenter) with a 256 x 256 detector of 1.2 mm pixels (307 mm square, ~0.8 mm at the isocenter), in the AP
    position, the isocenter near the liver centroid of the diffdrr CT ((41.7, 21.3, -242.9) mm) raised 8 mm so
    the field of view stays inside the CT's z range ([-340, -10] mm).
    """

    source_to_detector_mm: float = 1200.0
    source_to_isocenter_mm: float = 800.0
    width_px: int = 256
    height_px: int = 256
    pixel_spacing_mm: tuple[float, float] = (1.2, 1.2)    #: (along u / columns, along v / rows) at the detector
    principal_offset_px: tuple[float, float] = (0.0, 0.0) #: principal point minus the detector centre (u, v)
    lao_deg: float = 0.0
    cranial_deg: float = 0.0
    isocenter_mm: tuple[float, float, float] = (40.0, 20.0, -235.0)

    def __post_init__(self) -> None:
        sdd, sid = self.source_to_detector_mm, self.source_to_isocenter_mm
        if not (math.isfinite(sdd) and math.isfinite(sid) and 0 < sid < sdd):
            raise ValueError(f'need 0 < source_to_isocenter_mm < source_to_detector_mm, got {sid}, {sdd}')
        for name in ('width_px', 'height_px'):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and 2 <= v <= 8192):
                raise ValueError(f'{name} must be an integer in [2, 8192], got {v!r}')
        if len(self.pixel_spacing_mm) != 2 or not all(math.isfinite(s) and s > 0 for s in self.pixel_spacing_mm):
            raise ValueError(f'pixel_spacing_mm needs 2 positive values, got {self.pixel_spacing_mm}')
        if len(self.principal_offset_px) != 2 or not all(math.isfinite(o) for o in self.principal_offset_px):
            raise ValueError('principal_offset_px needs 2 finite values')
        if not (math.isfinite(self.lao_deg) and -180.0 <= self.lao_deg <= 180.0):
            raise ValueError(f'lao_deg must be in [-180, 180], got {self.lao_deg}')
        if not (math.isfinite(self.cranial_deg) and -90.0 < self.cranial_deg < 90.0):
            raise ValueError(f'cranial_deg must be in (-90, 90), got {self.cranial_deg}')
        if len(self.isocenter_mm) != 3 or not all(math.isfinite(c) for c in self.isocenter_mm):
            raise ValueError('isocenter_mm needs 3 finite values')

    @property
    def magnification(self) -> float:
        """Detector size of an object at the isocenter divided by its true size."""
        return self.source_to_detector_mm / self.source_to_isocenter_mm

    def binned(self, factor: int) -> CArmConfig:
        """The same detector read out in ``factor`` x ``factor`` bins (same field of view, fewer larger pixels)."""
        if not (isinstance(factor, int) and factor >= 1 and self.width_px % factor == 0
                and self.height_px % factor == 0):
            raise ValueError(f'binning factor {factor!r} must be a positive integer dividing the detector size')
        # bin centres: pixel u' covers u in [f u', f u' + f - 1], centre f u' + (f - 1) / 2; the detector centre
        # maps to itself, so a principal offset scales by 1 / f
        return replace(self, width_px=self.width_px // factor, height_px=self.height_px // factor,
                       pixel_spacing_mm=tuple(s * factor for s in self.pixel_spacing_mm),
                       principal_offset_px=tuple(o / factor for o in self.principal_offset_px))

    def posed(self, lao_deg: float | None = None, cranial_deg: float | None = None,
              isocenter_mm: tuple[float, float, float] | None = None) -> CArmConfig:
        """Same C-arm in another pose."""
        return replace(self, lao_deg=self.lao_deg if lao_deg is None else float(lao_deg),
                       cranial_deg=self.cranial_deg if cranial_deg is None else float(cranial_deg),
                       isocenter_mm=self.isocenter_mm if isocenter_mm is None else tuple(map(float, isocenter_mm)))


#: camera axes (columns: x, y, z of fluoro_optical) in the patient frame at LAO = CRA = 0
_AP_AXES = np.array([[1.0, 0.0, 0.0],
                     [0.0, 0.0, 1.0],
                     [0.0, -1.0, 0.0]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class CArm:
    """Projection geometry of a :class:`CArmConfig` (all arrays float64 numpy).

    ``K`` (3, 3) intrinsics in pixels, ``R`` (3, 3) and ``t`` (3,) the extrinsics ``x_cam = R x_patient + t``
    (patient -> fluoro_optical), ``P = K [R | t]`` (3, 4), ``source_mm`` (3,) and ``detector_center_mm`` (3,) in
    the patient frame.
    """

    def __init__(self, config: CArmConfig = CArmConfig()) -> None:
        self.config = c = config
        fx = c.source_to_detector_mm / c.pixel_spacing_mm[0]
        fy = c.source_to_detector_mm / c.pixel_spacing_mm[1]
        cx = (c.width_px - 1) / 2.0 + c.principal_offset_px[0]
        cy = (c.height_px - 1) / 2.0 + c.principal_offset_px[1]
        self.K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        axes = _rot_z(math.radians(c.lao_deg)) @ _rot_x(math.radians(c.cranial_deg)) @ _AP_AXES
        self.camera_axes = axes                      # columns: camera x, y, z in the patient frame
        iso = np.asarray(c.isocenter_mm, float)
        self.beam_direction = axes[:, 2].copy()      # unit, source -> detector
        self.source_mm = iso - c.source_to_isocenter_mm * self.beam_direction
        self.detector_center_mm = self.source_mm + c.source_to_detector_mm * self.beam_direction
        self.R = axes.T.copy()
        self.t = -self.R @ self.source_mm
        self.P = self.K @ np.hstack([self.R, self.t[:, None]])

    # ---------------------------------------------------------------- matrices for other consumers
    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return self.config.height_px, self.config.width_px

    @property
    def extrinsic_matrix(self) -> np.ndarray:
        """(4, 4) homogeneous patient -> fluoro_optical."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def camera_info(self) -> dict:
        """Fields of ``sensor_msgs/CameraInfo`` (plumb-bob model without distortion): k (9), p (12), r (9)."""
        p = np.hstack([self.K, np.zeros((3, 1))])
        return {'width': self.config.width_px, 'height': self.config.height_px, 'distortion_model': 'plumb_bob',
                'd': [0.0] * 5, 'k': self.K.reshape(-1).tolist(), 'r': np.eye(3).reshape(-1).tolist(),
                'p': p.reshape(-1).tolist()}

    def extrinsics_transform(self) -> dict:
        """``geometry_msgs/Transform`` of the fluoro_optical frame expressed in the patient frame, in metres
        (the child frame's pose: translation = source position, rotation = camera axes) as (x, y, z, w)."""
        from scipy.spatial.transform import Rotation
        q = Rotation.from_matrix(self.camera_axes).as_quat()
        return {'translation': (self.source_mm / 1000.0).tolist(), 'rotation': q.tolist()}

    def to_dict(self) -> dict:
        """JSON-ready geometry (config, K, R, t, P, source)."""
        c = self.config
        return {'source_to_detector_mm': c.source_to_detector_mm, 'source_to_isocenter_mm': c.source_to_isocenter_mm,
                'width_px': c.width_px, 'height_px': c.height_px, 'pixel_spacing_mm': list(c.pixel_spacing_mm),
                'principal_offset_px': list(c.principal_offset_px), 'lao_deg': c.lao_deg,
                'cranial_deg': c.cranial_deg, 'isocenter_mm': list(c.isocenter_mm), 'K': self.K.tolist(),
                'R': self.R.tolist(), 't': self.t.tolist(), 'P': self.P.tolist(), 'source_mm': self.source_mm.tolist(),
                'pixel_convention': 'u = column, v = row, centre of the top-left pixel at (0, 0); '
                                    'pixel = (P x)[:2] / (P x)[2], (P x)[2] = depth from the source in mm'}

    # ---------------------------------------------------------------- projection
    def to_camera(self, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) patient mm -> (N, 3) fluoro_optical mm."""
        pts = np.asarray(points_mm, float).reshape(-1, 3)
        return pts @ self.R.T + self.t

    def project(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) patient mm -> pixels (N, 2) as (u, v), and depth (N,) mm along the camera z axis.

        Points at or behind the source plane have no image: ValueError.
        """
        pts = np.asarray(points_mm, float).reshape(-1, 3)
        h = pts @ self.P[:, :3].T + self.P[:, 3]
        if np.any(h[:, 2] <= 0):
            raise ValueError('points at or behind the X-ray source cannot be projected')
        return h[:, :2] / h[:, 2:3], h[:, 2].copy()

    def pixel_rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Directions (..., 3) in the patient frame of the rays through pixels (u, v), scaled so that one unit
        of the parameter advances the camera depth by 1 mm (``x = source + z * d``); ``|d|`` is the path length
        per mm of depth."""
        u = np.asarray(u, float)
        v = np.asarray(v, float)
        kinv = np.linalg.inv(self.K)
        cam = np.stack([u, v, np.ones_like(u)], axis=-1) @ kinv.T        # (..., 3), z = 1
        return cam @ self.camera_axes.T

    def pixel_grid(self, oversample: int = 1, margin_px: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (u, v) of the ray grid, each (H', W'): the detector extended by ``margin_px`` on
        every side, each pixel split into ``oversample`` x ``oversample`` sub-rays (centres of the sub-pixels)."""
        if not (isinstance(oversample, int) and oversample >= 1):
            raise ValueError(f'oversample must be a positive integer, got {oversample!r}')
        if not (isinstance(margin_px, (int, np.integer)) and margin_px >= 0):
            raise ValueError(f'margin_px must be a non-negative integer, got {margin_px!r}')
        h, w = self.shape
        sub = (np.arange(oversample) + 0.5) / oversample - 0.5
        us = (np.arange(-margin_px, w + margin_px)[:, None] + sub[None, :]).reshape(-1)
        vs = (np.arange(-margin_px, h + margin_px)[:, None] + sub[None, :]).reshape(-1)
        uu, vv = np.meshgrid(us, vs)
        return uu, vv
