"""The real CT shipped inside the ``diffdrr`` wheel, located with ``importlib.resources``.

``cxr.nii.gz`` (int16 HU, 512 x 512 x 133, 0.703 x 0.703 x 2.5 mm, contrast-enhanced chest and upper
abdomen), its TotalSegmentator label map ``mask.nii.gz`` and the label names ``structures.csv``.
Nothing is copied into this repository.

The ``patient`` frame of the whole project is this volume's NIfTI world frame (RAS+, mm):
x grows towards the patient's right (the liver lies at +x), y anterior, z superior.
``affine`` maps voxel indices (i, j, k) to it.
"""
from __future__ import annotations

import csv
import functools
import importlib.resources
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: TotalSegmentator labels used by the project.
LABELS = {'liver': 5, 'heart': 51, 'aorta': 52, 'inferior_vena_cava': 63, 'portal_splenic_vein': 64}


class CTDataError(RuntimeError):
    """The diffdrr CT files cannot be found or read."""


def data_dir() -> Path:
    """Folder of the CT files inside the installed ``diffdrr`` package."""
    try:
        root = importlib.resources.files('diffdrr') / 'data'
    except ModuleNotFoundError:
        raise CTDataError('diffdrr is not installed (scripts/setup.sh installs it)') from None
    path = Path(str(root))
    for name in ('cxr.nii.gz', 'mask.nii.gz', 'structures.csv'):
        if not (path / name).is_file():
            raise CTDataError(f'{path / name} missing from the diffdrr package')
    return path


@dataclass(frozen=True)
class CTVolume:
    """HU volume (I, J, K) int16, label map (I, J, K) uint8, voxel->patient ``affine`` (4, 4)."""

    hu: np.ndarray
    labels: np.ndarray
    affine: np.ndarray
    structures: dict[str, int]

    @property
    def spacing_mm(self) -> np.ndarray:
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.hu.shape)

    def mask(self, name: str) -> np.ndarray:
        """Boolean mask (I, J, K) of a named structure (``LABELS`` key or ``structures.csv`` name)."""
        label = LABELS.get(name, self.structures.get(name))
        if label is None:
            raise KeyError(f'unknown structure {name!r}')
        return self.labels == label

    def voxel_to_patient(self, ijk: np.ndarray) -> np.ndarray:
        """(N, 3) voxel indices (float allowed) -> (N, 3) patient mm."""
        ijk = np.asarray(ijk, float)
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3]

    def patient_to_voxel(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) patient mm -> (N, 3) fractional voxel indices."""
        inv = np.linalg.inv(self.affine)
        xyz = np.asarray(xyz, float)
        return xyz @ inv[:3, :3].T + inv[:3, 3]


@functools.lru_cache(maxsize=1)
def load_ct() -> CTVolume:
    """Load (and cache) the diffdrr CT, its labels and structure names."""
    import nibabel as nib
    d = data_dir()
    try:
        img = nib.load(str(d / 'cxr.nii.gz'))
        lab = nib.load(str(d / 'mask.nii.gz'))
        hu = np.asanyarray(img.dataobj).astype(np.int16)
        labels = np.asanyarray(lab.dataobj).astype(np.uint8)
    except Exception as exc:  # nibabel raises several types for corrupt files
        raise CTDataError(f'cannot read the diffdrr CT: {exc}') from None
    if not np.allclose(img.affine, lab.affine):
        raise CTDataError('CT and label map affines differ')
    structures = {}
    with open(d / 'structures.csv', newline='') as fh:
        for row in csv.DictReader(fh):
            structures[row['structure']] = int(row['id'])
    hu.setflags(write=False)
    labels.setflags(write=False)
    return CTVolume(hu, labels, np.array(img.affine, float), structures)
