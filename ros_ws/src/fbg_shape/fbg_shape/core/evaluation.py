"""Evaluation of the FBG shape reconstruction over simulated navigation runs (``gwnav fbg eval``).

Runs: the oracle controller of ``guidewire_sim`` pushes and turns the wire towards every target of the heart and
liver trees (moving by default) from seeded random initial rotations; every ``sample_every`` converged steps the
wire state is kept. For each fibre design (grating layout, noise, mounting) the simulated sensor
(``guidewire_sim.core.sensors.fbg``) measures each kept state and the reconstruction runs from the known proximal
pose (the last wire edge in the introducer) to the tip.

Truth and metrics (mm, degrees): the simulator's node polyline from the first free node to the tip.
``tip_error_mm`` = |reconstructed - true tip node|; ``tangent_error_deg`` = angle between the reconstructed tip
tangent and the last edge's tangent; ``rms_shape_error_mm`` = rms position error over the free nodes;
``bend_direction_error_deg`` = angle between reconstructed and true curvature vectors at the middle of the
pre-curved tip (the observation's k; only where the true curvature exceeds :data:`MIN_BEND_CURVATURE_PER_MM`).
The *floor* is the same comparison for an ideal sensor (the continuous fibre curve the gratings sample, integrated
exactly): how far that curve is from the node polyline, i.e. the discretisation limit of the comparison.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from .fibre import FibreCalibration
from .lumen import Lumen
from .mechanics import WireMechanics
from .reconstruct import ReconstructionConfig, ReferencePose, integrate_darboux, reconstruct_shape
from .so3 import angle_between

log = logging.getLogger(__name__)

#: the issue's bar at 1 pm noise, met by the statistic BAR_STATISTIC over all sampled states
BAR = {'tip_error_mm': 0.5, 'tangent_error_deg': 2.0}
BAR_STATISTIC = 'max'
BAR_NOISE_PM = 1.0
#: a state whose wire turns more than this at one node is not resolved by the polyline (floor ~ h phi^2 / 12:
#: 0.15 mm for a 3 mm edge); the bar is also reported over the resolved states
RESOLVED_NODE_TURN_DEG = 45.0
#: the bend direction of a (nearly) straight tip is undefined: only judged above this curvature
MIN_BEND_CURVATURE_PER_MM = 0.05
#: issue 41's bars, per sensor preset: the design they apply to (FibreDesign fields) and the limits on the
#: statistics of the metrics over every state; and the reconstruction time per sample (one core)
SENSOR_BARS = {
    'fbg-array': {'design': {'distal_spacing_mm': 5.0, 'noise_pm': 1.0},
                  'limits': {('tip_error_mm', 'p95'): 0.5, ('tip_error_mm', 'max'): 1.0,
                             ('tangent_error_deg', 'max'): 5.0}},
    'ofdr': {'design': {'distal_spacing_mm': 0.65, 'noise_ue': 2.0},
             'limits': {('tip_error_mm', 'max'): 0.5}},
}
RECONSTRUCTION_MS_BAR = 2.0
#: calls timed per state and design (their median is the state's time: one call alone is noisy on a shared
#: machine); ``gwnav fbg bench`` times more calls on one pinned CPU
TIMING_REPEATS = 3
#: the policy runs whose wire states join the oracle's (heart, beating, centerlines updated, the main job's
#: driver); their seed is not Table I's (0)
POLICY_RUNS = {'anatomy': 'heart', 'condition': 'dynamic-update', 'driver': 'retry-search-short-transit',
               'seed': 1000}
METRICS = ('tip_error_mm', 'tangent_error_deg', 'rms_shape_error_mm', 'max_shape_error_mm',
           'bend_direction_error_deg', 'tip_error_vs_curve_mm', 'tangent_error_vs_curve_deg',
           'rms_shape_error_vs_curve_mm')


@dataclass(frozen=True)
class RunConfig:
    """How the simulated navigation runs are generated."""

    scenes: tuple[str, ...] = ('heart', 'liver')
    moving: bool = True
    episodes_per_target: int = 1
    max_steps: int = 800
    sample_every: int = 20
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.scenes or any(s not in ('ybif', 'heart', 'liver') for s in self.scenes):
            raise ValueError(f'RunConfig.scenes must be a non-empty subset of ybif, heart, liver, got {self.scenes}')
        if self.episodes_per_target < 1 or self.max_steps < 1 or self.sample_every < 1:
            raise ValueError('RunConfig: episodes_per_target, max_steps and sample_every must be >= 1')


#: ``FibreDesign.sensor``: 'graded' (the explicit graded layout of the design's own fields, as first
#: evaluated) or a preset of ``guidewire_sim.core.sensors.models`` ('fbg-array', 'ofdr', 'legacy-dense')
DESIGN_SENSORS = ('graded', 'fbg-array', 'ofdr', 'legacy-dense')


@dataclass(frozen=True)
class FibreDesign:
    """One evaluated variant: sensor, its spacing and noise, mounting and reconstruction.

    ``sensor`` 'graded': the layout of the fields below. A preset ('fbg-array', 'ofdr', 'legacy-dense'): its
    datasheet values, with ``distal_spacing_mm`` as the array's grating spacing (``models.fbg_array_at``: the
    gratings shorten to keep a 1 mm gap) or the OFDR gauge pitch (None: the preset's) and ``noise_pm`` (FBG) or
    ``noise_ue`` (OFDR) as its noise."""

    noise_pm: float = 1.0
    distal_spacing_mm: float | None = 1.0   # dense gratings over the distal part ...
    proximal_spacing_mm: float = 10.0   # ... sparse beyond it
    distal_length_mm: float = 150.0
    sensed_length_mm: float = 250.0
    first_mm: float = 1.0               # the most distal grating's centre from the tip
    core_offset_um: float = 35.0
    grating_length_mm: float = 1.0
    twist_coupling: float = 0.0      # 0: fibre free to turn in its lumen; 1: bonded to the wire
    spin_rad_per_mm: float = 0.0     # helical outer cores (twist sensing needs > 0 and fit_twist)
    fit_twist: bool = False
    interpolation: str = 'linear'
    sensor: str = 'graded'
    reconstruction: str = 'interpolation'   # reconstruct.METHODS
    noise_ue: float = 2.0            # OFDR strain noise per gauge and core
    #: 'mechanics' kept inside the vessels at the sample's time (the simulator's: the true lumen; lumen.py)
    lumen: bool = False

    def __post_init__(self) -> None:
        if self.sensor not in DESIGN_SENSORS:
            raise ValueError(f'unknown sensor {self.sensor!r}; choose from {DESIGN_SENSORS}')
        if self.lumen and self.reconstruction != 'mechanics':
            raise ValueError("the lumen constraint refines the 'mechanics' reconstruction")

    def sensor_model(self):
        """The ``guidewire_sim.core.sensors.models`` config of a preset sensor (None for 'graded')."""
        if self.sensor == 'graded':
            return None
        from guidewire_sim.core.sensors.models import fbg_array_at, sensor_config
        kw = {'twist_coupling': self.twist_coupling}
        if self.sensor == 'ofdr':
            kw['noise_ue'] = self.noise_ue
            if self.distal_spacing_mm is not None:
                kw['gauge_pitch_mm'] = self.distal_spacing_mm
            return sensor_config(self.sensor, **kw)
        kw['noise_pm'] = self.noise_pm
        if self.sensor == 'fbg-array' and self.distal_spacing_mm is not None:
            return fbg_array_at(self.distal_spacing_mm, **kw)       # the gratings shorten to keep their gaps
        if self.distal_spacing_mm is not None:
            kw['spacing_mm'] = self.distal_spacing_mm
            kw['proximal_spacing_mm'] = max(10.0, self.distal_spacing_mm)
        return sensor_config(self.sensor, **kw)

    def layout(self):
        model = self.sensor_model()
        if model is not None:
            return model.layout()
        from guidewire_sim.core.sensors.fbg import FibreLayout
        return FibreLayout.graded(self.distal_spacing_mm, self.proximal_spacing_mm, self.distal_length_mm,
                                  self.sensed_length_mm, self.first_mm, core_offset_um=self.core_offset_um,
                                  grating_length_mm=self.grating_length_mm, spin_rad_per_mm=self.spin_rad_per_mm)

    def sensor_config(self, seed: int):
        model = self.sensor_model()
        if model is not None:
            return model.sensor_config(seed)
        from guidewire_sim.core.sensors.fbg import SensorConfig
        return SensorConfig(noise_pm=self.noise_pm, twist_coupling=self.twist_coupling, seed=seed)

    def make_sensor(self, wire, seed: int):
        """The simulated sensor in ``wire`` (``measure``, ``shape``, ``reset``, ``layout``)."""
        model = self.sensor_model()
        if model is not None:
            from guidewire_sim.core.sensors.models import ShapeSensor
            return ShapeSensor(model, wire, seed)
        from guidewire_sim.core.sensors.fbg import FbgSensor
        return FbgSensor(self.layout(), wire, self.sensor_config(seed))

    def reconstruction_config(self, wire=None) -> ReconstructionConfig:
        """The reconstruction; 'mechanics' needs the simulator's ``wire`` (``GuidewireConfig``)."""
        if self.reconstruction != 'interpolation':
            if wire is None:
                raise ValueError(f'the {self.reconstruction!r} reconstruction needs the wire')
            return ReconstructionConfig(interpolation=self.interpolation, twist=self.fit_twist,
                                        method=self.reconstruction, wire=WireMechanics.from_wire(wire))
        return ReconstructionConfig(interpolation=self.interpolation, twist=self.fit_twist,
                                    method=self.reconstruction)

    @property
    def noise(self) -> float:
        """The sensor's noise in its own unit: pm (FBG), microstrain (OFDR)."""
        return self.noise_ue if self.sensor == 'ofdr' else self.noise_pm

    def label(self) -> dict:
        model = self.sensor_model()
        spacing = (self.distal_spacing_mm if model is None else
                   model.gauge_pitch_mm if self.sensor == 'ofdr' else model.spacing_mm)
        return {'sensor': self.sensor, 'reconstruction': self.reconstruction + ('+lumen' if self.lumen else ''),
                'noise': self.noise,
                'grating_length_mm': (self.grating_length_mm if model is None else model.layout().grating_length_mm),
                'noise_unit': 'ue' if self.sensor == 'ofdr' else 'pm', 'noise_pm': self.noise_pm,
                'noise_ue': self.noise_ue if self.sensor == 'ofdr' else None, 'distal_spacing_mm': spacing,
                'proximal_spacing_mm': (self.proximal_spacing_mm if model is None or self.sensor == 'ofdr'
                                        else model.proximal_spacing_mm),
                'twist_coupling': self.twist_coupling, 'spin_rad_per_mm': self.spin_rad_per_mm,
                'fit_twist': self.fit_twist, 'interpolation': self.interpolation,
                'lumen': 'truth' if self.lumen else None}


@dataclass(frozen=True)
class WireSample:
    """One kept simulator state: scene name, episode index, the wire and the :class:`WireState`; ``lumen`` the
    vessels at that moment (a :class:`~.lumen.Lumen`, allowed radius = vessel radius - wire radius)."""

    scene: str
    episode: int
    wire: object
    state: object
    lumen: object = None


def lumen_now(sim) -> Lumen:
    """The simulator's vessels now, as the reconstruction's lumen."""
    return Lumen.from_polylines([(b.points, b.radius) for b in sim.vessels_now().branches], sim.wire.radius_mm)


def collect_samples(cfg: RunConfig = RunConfig(), progress=None) -> list[WireSample]:
    """Oracle navigation runs (every target, ``episodes_per_target`` each); converged states every
    ``sample_every`` steps. ``progress``: an object with ``update(n)`` (one per simulated step)."""
    from guidewire_sim.core.episode import EpisodeJudge
    from guidewire_sim.core.harness.oracle import OracleController
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene
    samples: list[WireSample] = []
    episode = 0
    for name in cfg.scenes:
        scene = build_scene(name, moving=cfg.moving, seed=cfg.seed)
        sim = Simulator(scene.motion, scene.wire)
        rng = np.random.default_rng(cfg.seed)
        moving = bool(sim.motion.max_displacement_mm)
        for target in [t.name for t in scene.tree.targets]:
            for _ in range(cfg.episodes_per_target):
                sim.reset(initial_rotation_rad=float(rng.uniform(-math.pi, math.pi)))
                judge = EpisodeJudge(sim.tree, target)
                oracle = OracleController(target, dt_s=sim.config.dt_s)
                for k in range(1, cfg.max_steps + 1):
                    res = sim.step(*oracle.command(sim, sim.vessels_now() if moving else sim.tree))
                    if progress is not None:
                        progress.update(1)
                    if res.converged and k % cfg.sample_every == 0:
                        samples.append(WireSample(name, episode, scene.wire, res.state, lumen_now(sim)))
                    verdict = judge.evaluate(res.state.tip_mm, res.state.out_of_vessel, sim.time_s,
                                             sim.centerline_points_now() if moving else None)
                    if verdict.outcome != 'running':
                        break
                if progress is not None:
                    progress.update(cfg.max_steps - k)
                episode += 1
    return samples


def true_curve(shape, arc_mm: np.ndarray, step_mm: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Positions (M, 3) and frames (M, 3, 3) of the continuous fibre curve (a ``FibreShape``) at arc lengths
    (M,) at or beyond its reference: exact, as every cell bound is on the grid and the body rate is constant in
    between (the Magnus step is exact for a constant rate, the position rule to ~1e-9 mm at ``step_mm``)."""
    arc = np.asarray(arc_mm, float)
    s0 = shape.reference_arc_length_mm
    s1 = float(max(arc.max(), s0 + 1e-6))
    grid = np.concatenate([np.linspace(s0, s1, int(math.ceil((s1 - s0) / step_mm)) + 1), shape.cell_bounds_mm, arc])
    grid = np.unique(grid[(grid >= s0) & (grid <= s1)])
    grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9])]
    ref = ReferencePose(s0, shape.reference_position_mm, shape.reference_frame)
    pos, frames = integrate_darboux(shape.darboux_at, grid, ref)
    idx = np.clip(np.searchsorted(grid, arc - 1e-9), 0, len(grid) - 1)
    return pos[idx], frames[idx]


def max_node_turn_deg(shape) -> float:
    """The largest turn of the wire at one node of a ``FibreShape`` (degrees)."""
    turn = np.linalg.norm(shape.darboux_per_mm, axis=1) * np.diff(shape.cell_bounds_mm)
    return float(np.degrees(turn.max()))


def _comparison_points(sample: WireSample, reference_arc_mm: float) -> dict:
    """Arc lengths where estimate and truth are compared: the free nodes, the middle of the last edge (where the
    simulator's tip tangent, the last edge's direction, is the curve's tangent) and the middle of the J tip."""
    st = sample.state
    s = np.asarray(st.arc_length_mm, float)
    nodes = s[st.first_free_node:]
    return {'nodes': nodes, 'last_edge_middle': 0.5 * (s[-2] + s[-1]),
            'tip_middle': max(s[-1] - 0.5 * sample.wire.tip_length_mm, reference_arc_mm)}


def _errors(sample: WireSample, positions: np.ndarray, tangent: np.ndarray, bend: np.ndarray | None,
            true_curve_pts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> dict:
    """Errors against the node polyline (main metrics) and against the continuous curve (``*_vs_curve``)."""
    st = sample.state
    c = st.first_free_node
    x = np.asarray(st.positions_mm)[c:]
    err = np.linalg.norm(positions - x, axis=1)
    curve_pos, curve_tangent, true_bend, _ = true_curve_pts
    err_curve = np.linalg.norm(positions - curve_pos, axis=1)
    out = {'tip_error_mm': float(err[-1]),
           'tangent_error_deg': float(np.degrees(angle_between(tangent, st.tip_tangent))),
           'rms_shape_error_mm': float(np.sqrt(np.mean(err ** 2))),
           'max_shape_error_mm': float(err.max()),
           'bend_direction_error_deg': float('nan'),
           'tip_error_vs_curve_mm': float(err_curve[-1]),
           'tangent_error_vs_curve_deg': float(np.degrees(angle_between(tangent, curve_tangent))),
           'rms_shape_error_vs_curve_mm': float(np.sqrt(np.mean(err_curve ** 2))),
           'inserted_mm': float(np.asarray(st.arc_length_mm)[-1] - np.asarray(st.arc_length_mm)[c]),
           'node_errors_mm': err}
    if bend is not None and np.linalg.norm(true_bend) > MIN_BEND_CURVATURE_PER_MM:
        out['bend_direction_error_deg'] = float(np.degrees(angle_between(bend, true_bend)))
    return out


def _truth(sample: WireSample, shape, points: dict):
    arcs = np.concatenate([points['nodes'], [points['last_edge_middle'], points['tip_middle']]])
    pos, frames = true_curve(shape, arcs)
    m = len(points['nodes'])
    w = shape.darboux_at([points['tip_middle']])[0]
    bend = frames[m + 1][:, :2] @ np.array([w[1], -w[0]])
    return pos[:m], frames[m][:, 2], bend, frames[:m]


def node_call(sample: WireSample, sensor, design: FibreDesign) -> tuple:
    """One state measured by ``sensor`` and the reconstruction ``fbg_shape_node`` runs on it: (the
    measurement, the positional arguments of ``reconstruct_shape``, the lumen or None)."""
    meas = sensor.measure(sample.state)
    lumen = sample.lumen if design.lumen else None
    if design.lumen and lumen is None:
        raise ValueError('the lumen design needs samples with their vessels (WireSample.lumen)')
    ref = ReferencePose(meas.reference_arc_length_mm, meas.reference_position_mm, meas.reference_frame)
    args = (meas.wavelength_shift_pm, meas.arc_length_mm, FibreCalibration.from_layout(sensor.layout), ref,
            meas.tip_arc_length_mm, design.reconstruction_config(sample.wire))
    return meas, args, lumen


def time_reconstruction(args: tuple, lumen, repeats: int) -> tuple[list[float], object]:
    """``repeats`` timed calls ``reconstruct_shape(*args, lumen=lumen)`` (the node's call: no extra output
    points): the times (ms) and the last estimate."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        est = reconstruct_shape(*args, lumen=lumen)
        times.append(1e3 * (time.perf_counter() - t0))
    return times, est


def evaluate_sample(sample: WireSample, sensor, design: FibreDesign) -> dict:
    """Errors of one reconstruction (and the per-node errors ``node_errors_mm`` at ``node_arc_mm`` from the
    reference) of one state measured by ``sensor`` (an ``FbgSensor`` for the sample's wire)."""
    meas, args, lumen = node_call(sample, sensor, design)
    ref = args[3]
    shape = sensor.shape(sample.state)
    pts = _comparison_points(sample, ref.arc_length_mm)
    extra = np.concatenate([pts['nodes'], [pts['last_edge_middle'], pts['tip_middle']]])
    times, _ = time_reconstruction(args, lumen, TIMING_REPEATS)     # the median of a few: one call is noisy
    est = reconstruct_shape(*args, output_arc_mm=extra, lumen=lumen)
    out = _errors(sample, est.position_at(pts['nodes']), est.tangent_at([pts['last_edge_middle']])[0],
                  est.curvature_vector_at([pts['tip_middle']])[0], _truth(sample, shape, pts))
    out['node_arc_mm'] = pts['nodes'] - ref.arc_length_mm
    out['max_node_turn_deg'] = max_node_turn_deg(shape)
    out['dropped_gratings'] = len(est.dropped_gratings)
    out['max_strain'] = float(np.abs(meas.strain).max())
    out['reconstruct_ms'] = float(np.median(times))
    return out


def reconstruct_sample(sample: WireSample, design: FibreDesign, seed: int = 0):
    """The :class:`ShapeEstimate` of one state measured with a fresh sensor of ``design``."""
    _, args, lumen = node_call(sample, design.make_sensor(sample.wire, seed), design)
    return reconstruct_shape(*args, lumen=lumen)


def floor_sample(sample: WireSample, sensor) -> dict:
    """Errors of the ideal sensor (the exact continuous fibre curve) against the node polyline."""
    shape = sensor.shape(sample.state)
    pts = _comparison_points(sample, shape.reference_arc_length_mm)
    truth = _truth(sample, shape, pts)
    out = _errors(sample, truth[0], truth[1], None, truth)
    # how sharply one node folds the wire: the floor grows as h phi^2 / 12 (h edge length, phi the node's turn)
    out['max_node_turn_deg'] = max_node_turn_deg(shape)
    return out


def summarize(values) -> dict:
    v = np.asarray([x for x in values if math.isfinite(x)], float)
    if not len(v):
        return {'mean': float('nan'), 'p50': float('nan'), 'p95': float('nan'), 'max': float('nan'), 'n': 0}
    return {'mean': float(v.mean()), 'p50': float(np.percentile(v, 50)), 'p95': float(np.percentile(v, 95)),
            'max': float(v.max()), 'n': int(len(v))}


def _summaries(rows: list[dict], scenes: list[str]) -> dict:
    out = {}
    for scene in ['all'] + scenes:
        sel = [r for r in rows if scene == 'all' or r['scene'] == scene]
        out[scene] = {m: summarize([r[m] for r in sel]) for m in METRICS}
    return out


def error_profile(rows: list[dict], bin_mm: float = 5.0) -> dict:
    """Position error vs arc length from the reference: bin centres, mean and p95 per bin."""
    arc = np.concatenate([r['node_arc_mm'] for r in rows])
    err = np.concatenate([r['node_errors_mm'] for r in rows])
    edges = np.arange(0.0, arc.max() + bin_mm, bin_mm)
    idx = np.digitize(arc, edges) - 1
    centres, mean, p95, count = [], [], [], []
    for b in range(len(edges) - 1):
        e = err[idx == b]
        if len(e):
            centres.append(0.5 * (edges[b] + edges[b + 1]))
            mean.append(float(e.mean()))
            p95.append(float(np.percentile(e, 95)))
            count.append(int(len(e)))
    return {'arc_mm': centres, 'mean_mm': mean, 'p95_mm': p95, 'count': count}


def evaluate_designs(samples: list[WireSample], designs: list[FibreDesign], seed: int = 0, progress=None,
                     keep_rows: bool = False) -> list[dict]:
    """Per design: label, summaries per scene and overall, error profile (and the raw rows if asked)."""
    scenes = sorted({s.scene for s in samples})
    results = []
    for k, design in enumerate(designs):
        layout = design.layout()
        sensors: dict = {}
        rows = []
        last_episode = None
        for smp in samples:
            key = smp.scene
            if key not in sensors:
                sensors[key] = design.make_sensor(smp.wire, seed)
            sensor = sensors[key]
            if smp.episode != last_episode:       # a new run: new noise stream, drift restarts
                sensor.reset(seed + 1000 * k + smp.episode)
                last_episode = smp.episode
            r = evaluate_sample(smp, sensor, design)
            r['scene'] = smp.scene
            rows.append(r)
            if progress is not None:
                progress.update(1)
        resolved = [r for r in rows if r['max_node_turn_deg'] <= RESOLVED_NODE_TURN_DEG]
        res = {'design': design.label(), 'gratings': layout.n_gratings, 'summary': _summaries(rows, scenes),
               'summary_resolved': _summaries(resolved, scenes)['all'] if resolved else None,
               'resolved_states': len(resolved),
               'profile': error_profile(rows), 'max_strain': float(max(r['max_strain'] for r in rows)),
               'dropped_gratings': int(sum(r['dropped_gratings'] for r in rows)),
               'reconstruct_ms': summarize([r['reconstruct_ms'] for r in rows])}
        if keep_rows:
            res['rows'] = rows
        results.append(res)
    return results


def evaluate_floor(samples: list[WireSample], twist_coupling: float = 0.0) -> dict:
    """Summaries of the ideal-sensor errors (the comparison's discretisation floor), and of the largest turn of
    the wire at a single node per state (``max_node_turn_deg``: how well the simulator resolves the shape)."""
    from guidewire_sim.core.sensors.fbg import FbgSensor, FibreLayout
    layout = FibreLayout((0.0, 1.0))
    rows = []
    sensors: dict = {}
    for smp in samples:
        if smp.scene not in sensors:
            sensors[smp.scene] = FbgSensor(layout, smp.wire, FibreDesign(twist_coupling=twist_coupling)
                                           .sensor_config(0))
        r = floor_sample(smp, sensors[smp.scene])
        r['scene'] = smp.scene
        rows.append(r)
    scenes = sorted({s.scene for s in samples})
    out = _summaries(rows, scenes)
    for scene in ['all'] + scenes:
        out[scene]['max_node_turn_deg'] = summarize([r['max_node_turn_deg'] for r in rows
                                                     if scene == 'all' or r['scene'] == scene])
    return out


def bar_check(result: dict) -> dict:
    """The bar (on :data:`BAR_STATISTIC`) for one ``evaluate_designs`` result: ``pass`` against the simulator's
    nodes over every state; ``pass_vs_curve`` against the continuous curve the fibre sampled (the sensing and
    reconstruction alone); ``pass_resolved`` against the nodes over the states the polyline resolves."""
    a = result['summary']['all']
    stat = BAR_STATISTIC
    checks = {k: a[k][stat] <= v for k, v in BAR.items()}
    vs_curve = {'tip_error_mm': a['tip_error_vs_curve_mm'][stat] <= BAR['tip_error_mm'],
                'tangent_error_deg': a['tangent_error_vs_curve_deg'][stat] <= BAR['tangent_error_deg']}
    res = result.get('summary_resolved')
    resolved = {k: res[k][stat] <= v for k, v in BAR.items()} if res else {}
    return {'limits': dict(BAR), 'statistic': stat, 'noise_pm': BAR_NOISE_PM, 'pass': all(checks.values()),
            'checks': checks, 'pass_vs_curve': all(vs_curve.values()),
            'pass_resolved': bool(resolved) and all(resolved.values()),
            'resolved_states': result.get('resolved_states'), 'resolved_node_turn_deg': RESOLVED_NODE_TURN_DEG}


def sensor_bar_check(result: dict) -> dict | None:
    """Issue 41's bar (:data:`SENSOR_BARS`) for an ``evaluate_designs`` result of the design it applies to
    (None for other designs): every limit on the nodes, and the reconstruction time (mean per sample)."""
    d = result['design']
    bar = SENSOR_BARS.get(d['sensor'])
    if bar is None:
        return None
    for k, v in bar['design'].items():
        got = d['noise_ue'] if k == 'noise_ue' else d[k]
        if got is None or abs(got - v) > 1e-9:
            return None
    a = result['summary']['all']
    checks = {f'{m} {stat} <= {lim:g}': {'value': a[m][stat], 'pass': bool(a[m][stat] <= lim)}
              for (m, stat), lim in bar['limits'].items()}
    ms = result['reconstruct_ms']['p50']
    checks[f'reconstruct_ms median <= {RECONSTRUCTION_MS_BAR:g}'] = {'value': ms,
                                                                  'pass': bool(ms <= RECONSTRUCTION_MS_BAR)}
    return {'sensor': d['sensor'], 'reconstruction': d['reconstruction'], 'checks': checks,
            'pass': all(c['pass'] for c in checks.values())}


class _RecordingSource:
    """A controller's shape source (the truth) that keeps every ``every``-th wire state it is shown."""

    name = 'truth'

    def __init__(self, inner, every: int, sink: list, scene: str, wire, first_episode: int) -> None:
        self.inner, self.every, self.sink, self.scene, self.wire = inner, every, sink, scene, wire
        self.episode = first_episode - 1
        self.k = 0
        self.env = None         # the environment, for its vessels at a kept state

    def reset(self, seed: int) -> None:
        self.episode += 1
        self.k = 0
        self.inner.reset(seed)

    def __call__(self, state):
        self.k += 1
        if self.k % self.every == 0:
            lumen = lumen_now(self.env.episode.sim) if self.env is not None else None
            self.sink.append(WireSample(self.scene, self.episode, self.wire, state, lumen))
        return self.inner(state)


def collect_policy_samples(episodes: int, sample_every: int = 20, seed: int = POLICY_RUNS['seed'],
                           progress=None, first_episode: int = 100_000) -> list[WireSample]:
    """Wire states of the shipped policy's runs (:data:`POLICY_RUNS`: heart, dynamic-update, the main job's
    driver), every ``sample_every`` control steps; ``progress.update(1)`` per episode. Scene 'heart-policy'."""
    from nav_policy.core.env import EnvConfig, GuidewireNavEnv
    from nav_policy.core.evaluation import EvalSpec, build_scenarios, episode_seeds
    from nav_policy.core.policies import DEFAULT_POLICY, load_policy
    from nav_policy.core.shape_sources import TrueShapeSource
    from nav_policy.core.training import run_policy_episode
    spec = EvalSpec(POLICY_RUNS['anatomy'], POLICY_RUNS['condition'], episodes, seed)
    scen = build_scenarios(spec)
    env_config = EnvConfig.with_driver(POLICY_RUNS['driver'])
    samples: list[WireSample] = []
    source = _RecordingSource(TrueShapeSource(env_config.sensed_length_mm), sample_every, samples,
                              'heart-policy', scen.wire, first_episode)
    env = GuidewireNavEnv(scen, env_config, shape_source=source)
    source.env = env
    policy = load_policy(str(DEFAULT_POLICY))
    for s in episode_seeds(spec):
        run_policy_episode(env, policy, seed=int(s))
        if progress is not None:
            progress.update(1)
    return samples


def with_noise(design: FibreDesign, noise_pm: float) -> FibreDesign:
    return replace(design, noise_pm=noise_pm)
