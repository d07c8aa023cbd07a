"""Held-out breathing patients for the motion network's evaluation (issue 40): a family of breathing patterns.

The single breathing test sequence (:mod:`fluoro_motion.core.testseq`) is one patient: period 4 s, amplitude
(LR 1, AP 4.15, IS -9.4) mm, no hysteresis, every cycle alike. This module draws other patients over the ranges
reported for liver motion in free breathing. The figures are typical published figures (4D-CT, cine-MRI and
fluoroscopic studies of liver and diaphragm motion), not those of one paper:

* amplitude end-exhale to end-inhale: superior-inferior (IS) about 5-25 mm (here 8-25 mm), anterior-posterior
  (AP) a few mm up to about 12 mm (here 2-12 mm), left-right (LR) 0 to a few mm (here 0-4 mm, either sign);
* breathing period about 3-6 s (10-20 breaths a minute);
* hysteresis: the axes do not move in phase, AP and LR lag or lead IS by a fraction of a second (here LR and AP
  each lag IS by 0-0.8 s);
* irregular cycles: cycle-to-cycle variation of period and depth of the order of 10-20 % (here each cycle's
  period and each inhale's depth uniform within +-15 % of the patient's), end-exhale more reproducible than
  end-inhale (the depth scales the excursion from end-exhale);
* a slow baseline drift of a few mm over minutes, mostly along the breathing direction (here a drift along the
  patient's amplitude vector with a rate at t = 0 of 0-4 mm a minute, reversing sinusoidally over 3-6 min so the
  motion stays bounded).

The motion keeps the simulator's spatial modes (:class:`~guidewire_sim.core.anatomy.motion_models.BreathingField`:
``U_k(x) = w(x) g(z) A_k e_k``); only the time weights change. With the breathing phase ``theta(t)`` in cycles
(piecewise linear in t: cycle j lasts ``T_j``, inhale peaks at integer theta) and the inhale depth ``d(theta)``
(``d_j`` at the j-th inhale peak, smoothstep between peaks), axis k's weight is

    ``w_k(t) = d(theta(t - lag_k)) b(theta(t - lag_k)) - ct_level + s(t) / |A|``,   ``b(theta) = cos^(2n)(pi theta)``

with ``s(t)`` the drift in mm at the liver dome. ``b`` and ``d`` are flat at the inhale peaks, where ``theta``
changes slope, so the weights are C1 in t. A patient with no irregularity, no drift and no lag is exactly
:class:`BreathingField` with :meth:`PatientBreathing.breathing_config` (``test_patients.py``).

**Seeds kept for testing only.** Patient ``i`` (0 <= i < :data:`MAX_TEST_PATIENTS`) has the seed
:data:`TEST_PATIENT_SEED_BASE` + i, i.e. seeds 10000-19999; the rendered sequences' noise uses the same seed.
These patients are for evaluation: no training, validation or model-selection code may use this module or that
seed range (the training data are random fields, :mod:`fluoro_motion.core.random_fields`).
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.anatomy.motion_models import BreathingConfig, BreathingField

from .config_checks import finite_range

#: patient i has the seed TEST_PATIENT_SEED_BASE + i; the range [10000, 20000) is reserved for testing
TEST_PATIENT_SEED_BASE = 10_000
MAX_TEST_PATIENTS = 10_000
#: bumped when the generator changes what a seed gives (cached sequences record it)
GENERATOR_VERSION = 1
#: cycles generated explicitly; the phase repeats after them (more than an hour of breathing)
_CYCLES = 1500


@dataclass(frozen=True)
class PatientFamilyConfig:
    """Ranges of the held-out patients (uniform draws); amplitudes end-exhale to end-inhale at the liver dome."""

    amplitude_lr_mm: tuple[float, float] = (0.0, 4.0)     #: |LR| amplitude; the sign is drawn too
    amplitude_ap_mm: tuple[float, float] = (2.0, 12.0)    #: AP amplitude (inhale: anterior, +y)
    amplitude_is_mm: tuple[float, float] = (8.0, 25.0)    #: IS amplitude (inhale: inferior, -z)
    period_s: tuple[float, float] = (3.0, 6.0)            #: the patient's nominal breathing period
    axis_lag_s: tuple[float, float] = (0.0, 0.8)          #: lag of LR and of AP behind IS (each drawn)
    period_variation: float = 0.15                        #: cycle-to-cycle period: T (1 + U(-v, v))
    depth_variation: float = 0.15                         #: inhale-to-inhale depth: 1 + U(-v, v)
    drift_mm_per_min: tuple[float, float] = (0.0, 4.0)    #: baseline drift rate at t = 0
    drift_period_s: tuple[float, float] = (180.0, 360.0)  #: the drift reverses sinusoidally with this period
    lujan_n: int = 2                                      #: waveform exponent (the simulator's)
    ct_level: float = 1.55                                #: breathing level of the CT (the simulator's)

    def __post_init__(self) -> None:
        for name, lo, hi in (('amplitude_lr_mm', 0, 50), ('amplitude_ap_mm', 0, 50), ('amplitude_is_mm', 0, 50),
                             ('period_s', 0.5, 60), ('axis_lag_s', -5, 5), ('drift_mm_per_min', 0, 60),
                             ('drift_period_s', 10, 1e5)):
            object.__setattr__(self, name, finite_range(name, getattr(self, name), lo, hi))
        for name in ('period_variation', 'depth_variation'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 <= v <= 0.5):
                raise ValueError(f'{name} must be in [0, 0.5], got {v!r}')
        if not (isinstance(self.lujan_n, int) and 1 <= self.lujan_n <= 6):
            raise ValueError(f'lujan_n must be an integer in [1, 6], got {self.lujan_n!r}')
        if not (isinstance(self.ct_level, (int, float)) and math.isfinite(self.ct_level)):
            raise ValueError('ct_level must be finite')

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


@dataclass(frozen=True)
class PatientBreathing:
    """One held-out patient's breathing (what :func:`held_out_patient` draws); its irregular cycles follow from
    ``seed``, ``period_variation`` and ``depth_variation`` (:meth:`cycles`)."""

    index: int
    seed: int
    amplitude_mm: tuple[float, float, float]              #: (LR x, AP y, IS z), end-exhale to end-inhale
    period_s: float                                       #: nominal period (the cycles vary around it)
    start_phase: float                                    #: breathing phase at t = 0 in cycles, [0, 1)
    axis_lag_s: tuple[float, float, float]                #: lag of each axis behind IS (IS: 0)
    period_variation: float
    depth_variation: float
    drift_mm_per_min: float                               #: signed drift rate at t = 0 along the amplitude vector
    drift_period_s: float
    lujan_n: int = 2
    ct_level: float = 1.55
    generator_version: int = GENERATOR_VERSION

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def breathing_config(self):
        """The regular :class:`BreathingConfig` nearest this patient: same amplitudes, nominal period, start phase
        and lags (``axis_phase_s = -lag``); equal to the patient when it has no irregularity and no drift."""
        return BreathingConfig(period_s=self.period_s, phase_s=self.start_phase * self.period_s,
                               amplitude_mm=tuple(self.amplitude_mm),
                               axis_phase_s=tuple(0.0 - float(v) for v in self.axis_lag_s),
                               lujan_n=self.lujan_n, ct_level=self.ct_level)

    def cycles(self, n: int = _CYCLES) -> tuple[np.ndarray, np.ndarray]:
        """(periods_s (n,), inhale depths (n,)): cycle j runs from inhale peak j to j + 1 and lasts
        ``periods_s[j]``; ``depths[j]`` scales inhale peak j."""
        rng = np.random.default_rng([self.seed, 1])
        u = rng.uniform(-1.0, 1.0, size=(2, n))
        return self.period_s * (1.0 + self.period_variation * u[0]), 1.0 + self.depth_variation * u[1]

    def drift_mm(self, t_s: np.ndarray | float) -> np.ndarray | float:
        """Baseline drift (mm at the liver dome, along the amplitude vector): ``r T_d / (2 pi) sin(2 pi t / T_d)``."""
        w = 2.0 * math.pi / self.drift_period_s
        return (self.drift_mm_per_min / 60.0) / w * np.sin(w * np.asarray(t_s, float))

    def field(self, base=None):
        """This patient's :class:`PatientBreathingField` on the CT (``base``: a ``BreathingField.from_ct()`` whose
        weight map and liver extent are reused; its own breathing configuration is ignored)."""
        return PatientBreathingField.from_patient(self, base)


def patient_seed(index: int) -> int:
    """The seed of held-out patient ``index`` (reserved for testing)."""
    if not (isinstance(index, (int, np.integer)) and 0 <= index < MAX_TEST_PATIENTS):
        raise ValueError(f'patient index must be an integer in [0, {MAX_TEST_PATIENTS}), got {index!r}')
    return TEST_PATIENT_SEED_BASE + int(index)


def held_out_patient(index: int, family: PatientFamilyConfig = PatientFamilyConfig()) -> PatientBreathing:
    """The ``index``-th held-out patient of ``family`` (deterministic in index and family)."""
    seed = patient_seed(index)
    rng = np.random.default_rng([seed, 0])
    f = family
    lr = rng.uniform(*f.amplitude_lr_mm) * rng.choice((-1.0, 1.0))
    ap = rng.uniform(*f.amplitude_ap_mm)
    is_ = -rng.uniform(*f.amplitude_is_mm)
    period = rng.uniform(*f.period_s)
    start = rng.uniform(0.0, 1.0)
    lags = (rng.uniform(*f.axis_lag_s), rng.uniform(*f.axis_lag_s), 0.0)
    drift = rng.uniform(*f.drift_mm_per_min) * rng.choice((-1.0, 1.0))
    drift_period = rng.uniform(*f.drift_period_s)
    return PatientBreathing(index=int(index), seed=seed, amplitude_mm=(float(lr), float(ap), float(is_)),
                            period_s=float(period), start_phase=float(start),
                            axis_lag_s=tuple(float(v) for v in lags), period_variation=float(f.period_variation),
                            depth_variation=float(f.depth_variation), drift_mm_per_min=float(drift),
                            drift_period_s=float(drift_period), lujan_n=f.lujan_n, ct_level=float(f.ct_level))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class PatientBreathingField(BreathingField):
    """:class:`BreathingField` (same spatial modes) with a held-out patient's irregular, drifting time weights
    (module docstring). ``patient``: the :class:`PatientBreathing`; ``config``: its regular approximation."""

    def __init__(self, weight, dome_z_mm: float, inferior_z_mm: float, patient: PatientBreathing) -> None:
        self.patient = patient
        periods, depths = patient.cycles()
        self.cycle_periods_s, self.cycle_depths = periods, depths
        start = -patient.start_phase * periods[0]            # time of inhale peak 0
        self._edges_s = start + np.concatenate([[0.0], np.cumsum(periods)])
        self._lags = np.asarray(patient.axis_lag_s, float)
        self._norm_amp = float(np.linalg.norm(patient.amplitude_mm))
        super().__init__(weight, dome_z_mm, inferior_z_mm, patient.breathing_config())

    @classmethod
    def from_patient(cls, patient: PatientBreathing, base: BreathingField | None = None) -> PatientBreathingField:
        if base is None:
            base = BreathingField.from_ct()
        return cls(base.weight, base.dome_z_mm, base.inferior_z_mm, patient)

    def phase(self, t_s: np.ndarray | float) -> np.ndarray:
        """Breathing phase theta(t) in cycles (inhale peaks at integers; continued periodically after the
        generated cycles, more than an hour)."""
        t = np.asarray(t_s, float)
        e = self._edges_s
        n, span = len(e) - 1, e[-1] - e[0]
        q = np.floor((t - e[0]) / span)
        tt = t - q * span
        j = np.clip(np.searchsorted(e, tt, side='right') - 1, 0, n - 1)
        return q * n + j + (tt - e[j]) / self.cycle_periods_s[j]

    def depth(self, theta: np.ndarray | float) -> np.ndarray:
        """Inhale depth d(theta): ``d_j`` at inhale peak j, smoothstep between peaks."""
        th = np.asarray(theta, float)
        j = np.floor(th)
        d = self.cycle_depths
        n = len(d)
        a, b = d[(j % n).astype(int)], d[((j + 1) % n).astype(int)]
        return a + (b - a) * _smoothstep(th - j)

    def level(self, t_s: np.ndarray | float) -> np.ndarray | float:
        """IS breathing level d(theta) b(theta) (0 end-exhale, about 1 end-inhale), without drift (vectorised)."""
        th = self.phase(t_s)
        return self.depth(th) * np.cos(math.pi * th) ** (2 * self.patient.lujan_n)

    def weights(self, t_s: float) -> np.ndarray:
        t = float(t_s)
        th = self.phase(t - self._lags)                        # (3,) each axis's phase
        w = self.depth(th) * np.cos(math.pi * th) ** (2 * self.patient.lujan_n) - self.patient.ct_level
        if self._norm_amp > 0:
            w = w + float(self.patient.drift_mm(t)) / self._norm_amp
        return w

    @property
    def weight_bounds(self) -> np.ndarray:
        p = self.patient
        drift = (abs(p.drift_mm_per_min) / 60.0 * p.drift_period_s / (2 * math.pi) / self._norm_amp
                 if self._norm_amp > 0 else 0.0)
        return np.full(3, max(abs(p.ct_level), abs(1.0 + p.depth_variation - p.ct_level)) + drift)
