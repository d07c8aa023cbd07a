"""The ceiling: what any controller could reach on the deterministic (static) simulator (issue 38, first part).

For one static tree and one target, :func:`search_target` searches command schedules on the simulator and says
whether one reaches the target, as the episode judge counts it (``EpisodeJudge`` outcome ``'success'``, the jam
rule of :class:`~guidewire_sim.core.episode.JamWatch` included). The search goes junction by junction along the
path to the target, depth first with backtracking:

* the path's **decision points** are every junction on the traversed part of a path branch (the path's next
  branch and the side branches the judge counts as wrong), in arc length along the path (mm);
* a **stage** runs from a saved simulator state (the checkpoint) before one decision point until the tip is on the
  path at the next checkpoint (``approach_diameters`` before the next decision point, at least ``pass_diameters``
  past this one), or, at the last one, until the judge says success; failure, timeout, a jam, the stage's time
  limit or too many catches end it. The first checkpoint is the wire just reset (initial rotation 0);
* a stage's **setting** (:class:`Setting`) holds the proximal roll at a set-point (``rolls`` angles on the
  circle) reached at the rotation limit from the stage's start, or spins the wire at a constant rate while it
  advances ("rotate while advancing");
* ``mode='learned'``: the controller commands insertion too: it stands still while it turns to the set-point,
  then advances at one of ``speeds_mm_s``, and pulls back one diameter when the tip is caught (it made less than
  ``stall_distance_mm`` of path progress in ``stall_window_s``), at most ``max_pullbacks`` times a stage. A wrong
  entry is retracted by restoring the checkpoint (the simulator's state is saved and restored exactly, tested):
  the schedule found is one open-loop command sequence from the reset, without that retraction, and it is
  replayed from the reset to check it (``replay_outcome``);
* ``mode='paper'``: the paper's protocol: insertion by :class:`~nav_policy.core.driver.InsertionDriver` with
  :class:`~nav_policy.core.driver.DriverConfig` () (random speed 8-20 mm/s, pull-back when caught), seeded
  (``driver_seed``); the search chooses only the rotation (the driver is saved and restored with the simulator).
  The figure of a target is the fraction of the driver seeds for which some roll schedule reaches it.

At each decision point at most ``branch_width`` settings that pass it are followed deeper before the search gives
up there (backtracking); ``budget`` bounds the stage attempts per search (an attempt is one full schedule from
the reset, simulated from the saved prefix). ``exhausted`` says the search ended without running out of budget:
then "not reachable" means no setting of the grid passed the failing decision point from any of the checkpoints
tried. Numpy only (no ROS).
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np

from guidewire_sim.core.anatomy.tree import VesselTree
from guidewire_sim.core.episode import MAX_JAMMED_STEPS, EpisodeJudge, JamWatch
from guidewire_sim.core.physics.simulator import Simulator

from .driver import DriverConfig, InsertionDriver

MODES = ('paper', 'learned')


def _finite_positive(owner: str, name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f'{owner}.{name} must be finite and > 0, got {value!r}')


@dataclass(frozen=True)
class CeilingConfig:
    """The schedule families and the search's bounds. Lengths mm, speeds mm/s, angles rad, times s."""

    rolls: int = 12                                        #: roll set-points on the circle, every 2 pi / rolls
    speeds_mm_s: tuple[float, ...] = (10.0, 20.0, 5.0)     #: learned insertion speeds, in the order tried
    spins_rad_s: tuple[float, ...] = (math.pi, -math.pi)   #: rotate-while-advancing rates
    max_rotation_rad_s: float = 2.0 * math.pi              #: the rotation limit (the environment's action 1)
    approach_diameters: float = 2.5     #: a stage starts this many diameters (of the parent) before its junction
    pass_diameters: float = 1.0         #: ... and the next checkpoint is at least this many past it
    stall_window_s: float = 0.4         #: learned: caught = less than stall_distance_mm of progress in this time
    stall_distance_mm: float = 1.0
    max_pullbacks: int = 2              #: learned: catches (each pulled back one diameter) allowed per stage
    stage_slack_s: float = 3.0          #: a stage may last 3 x (its path length / its slowest speed) + this
    #: learned, hook settings (every roll at the first speed; None: none): a tip this many diameters (of the
    #: parent) past the junction point off the path is pulled back at hook_speed_mm_s, holding the roll, until
    #: it drops into the path's branch (then it advances again) or is back hook_back_diameters before the junction
    hook_diameters: float = 0.7
    hook_speed_mm_s: float | None = 5.0
    hook_back_diameters: float = 1.0
    #: learned: where the tip is on the path more than approach_diameters before the stage's junction or more than
    #: pass_diameters past it, it advances at this speed (None: the setting's speed everywhere)
    transit_speed_mm_s: float | None = 20.0
    branch_width: int = 2               #: settings that pass a junction followed deeper before giving up there
    budget: int = 400                   #: stage attempts per search
    dt_s: float = 0.01

    def __post_init__(self) -> None:
        if not (isinstance(self.rolls, int) and self.rolls >= 1):
            raise ValueError(f'CeilingConfig.rolls must be an int >= 1, got {self.rolls!r}')
        if not self.speeds_mm_s:
            raise ValueError('CeilingConfig.speeds_mm_s must not be empty')
        for v in self.speeds_mm_s:
            _finite_positive('CeilingConfig', 'speeds_mm_s', v)
        for w in self.spins_rad_s:
            if not (math.isfinite(w) and w != 0.0 and abs(w) <= self.max_rotation_rad_s):
                raise ValueError(f'CeilingConfig.spins_rad_s must be non-zero and within the rotation limit, got {w}')
        for name in ('hook_speed_mm_s', 'transit_speed_mm_s'):
            if getattr(self, name) is not None:
                _finite_positive('CeilingConfig', name, getattr(self, name))
        for name in ('max_rotation_rad_s', 'approach_diameters', 'pass_diameters', 'stall_window_s',
                     'stall_distance_mm', 'stage_slack_s', 'dt_s', 'hook_diameters', 'hook_back_diameters'):
            _finite_positive('CeilingConfig', name, getattr(self, name))
        for name in ('max_pullbacks', 'branch_width', 'budget'):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= (0 if name == 'max_pullbacks' else 1)):
                raise ValueError(f'CeilingConfig.{name} must be an int >= {0 if name == "max_pullbacks" else 1}, '
                                 f'got {v!r}')


@dataclass(frozen=True)
class Setting:
    """One stage's commands: hold the proximal roll at ``roll_rad`` (None: spin at ``spin_rad_s``), advance at
    ``speed_mm_s`` (None: the paper's driver)."""

    roll_rad: float | None
    speed_mm_s: float | None
    spin_rad_s: float = 0.0
    hook: bool = False     #: learned: overshoot the junction, pull back until the tip drops into the branch

    def as_dict(self) -> dict:
        return {'roll_deg': None if self.roll_rad is None else round(math.degrees(self.roll_rad), 3),
                'speed_mm_s': self.speed_mm_s, 'spin_rad_s': round(self.spin_rad_s, 6), 'hook': self.hook}


def settings_for(mode: str, config: CeilingConfig) -> list[Setting]:
    """The settings tried at each decision point, in order: every roll at each speed (learned) or with the
    driver (paper), then the spins."""
    if mode not in MODES:
        raise ValueError(f'unknown mode {mode!r}; choose from {", ".join(MODES)}')
    rolls = [2.0 * math.pi * k / config.rolls for k in range(config.rolls)]
    speeds = list(config.speeds_mm_s) if mode == 'learned' else [None]
    out = [Setting(r, v) for v in speeds for r in rolls]
    out += [Setting(None, v, w) for v in speeds for w in config.spins_rad_s]
    if mode == 'learned' and config.hook_speed_mm_s is not None:
        out += [Setting(r, config.speeds_mm_s[0], hook=True) for r in rolls]
    return out


# ---------------------------------------------------------------------------------------------- path geometry
@dataclass(frozen=True)
class DecisionPoint:
    s_mm: float            #: arc length along the path from the insertion point
    diameter_mm: float     #: the parent's diameter there
    point_mm: tuple = (0.0, 0.0, 0.0)   #: the junction point on the parent's centerline


class PathProgress:
    """The tip's progress along the path to a target: arc length from the insertion point (mm) of its closest
    centerline point, and whether that point is on the path (not in a side branch, not in a path branch's
    continuation past the path's next junction)."""

    def __init__(self, tree: VesselTree, target: str) -> None:
        self.tree = tree
        self.path = tree.target_path(target)
        self._pos = {b: i for i, b in enumerate(self.path)}
        tgt = tree.target(target)
        self._offset: list[float] = []
        self._exit: list[float] = []       # index + t of the path's next junction (or the target) on each branch
        points: list[DecisionPoint] = []
        for pos, bid in enumerate(self.path):
            b = tree.branch(bid)
            if pos == 0:
                cp = tree.closest(np.asarray(tree.insertion.point, float), [bid])
                entry = cp.index + cp.t
                self._offset.append(-self._arc(bid, cp.index, cp.t))
            else:
                j = tree.junction_of(bid)
                self._offset.append(self._offset[pos - 1] + self._arc(j.parent, j.index, j.t))
                entry = 0.0
            if pos + 1 < len(self.path):
                jn = tree.junction_of(self.path[pos + 1])
                ex = jn.index + jn.t
            else:
                cp = tree.closest(np.asarray(tgt.point, float), [bid])
                ex = cp.index + cp.t
            self._exit.append(ex)
            for j in tree.junctions:
                if j.parent == bid and entry + 1e-9 < j.s_mm <= ex + 1e-9:
                    s = self._offset[pos] + self._arc(bid, j.index, j.t)
                    r = float((1 - j.t) * b.radius[j.index] + j.t * b.radius[min(j.index + 1, len(b.radius) - 1)])
                    if not any(abs(p.s_mm - s) < 1e-6 for p in points):
                        q = (1 - j.t) * b.points[j.index] + j.t * b.points[j.index + 1]
                        points.append(DecisionPoint(s, 2.0 * r, tuple(float(c) for c in q)))
        self.points = sorted(points, key=lambda p: p.s_mm)
        cp = tree.closest(np.asarray(tgt.point, float), [tgt.branch])
        self.target_s_mm = self._offset[-1] + self._arc(tgt.branch, cp.index, cp.t)

    def _arc(self, bid: int, k: int, t: float) -> float:
        arc = self.tree.branch(bid).arc_length
        return float(arc[k] + t * (arc[k + 1] - arc[k]))

    def __call__(self, tip_mm: np.ndarray) -> tuple[float, bool]:
        """(arc length mm, on the path) of the tip (3,)."""
        cp = self.tree.closest(np.asarray(tip_mm, float))
        pos = self._pos.get(cp.branch)
        if pos is None or (pos + 1 < len(self.path) and cp.index + cp.t > self._exit[pos] + 1e-9):
            return math.nan, False
        return self._offset[pos] + self._arc(cp.branch, cp.index, cp.t), True


# ---------------------------------------------------------------------------------------------- simulator state
@dataclass
class Checkpoint:
    """Everything an attempt restores: the simulator, the jam count, the driver (paper), the commands so far."""

    sim: dict
    sim_state: object
    sim_steps: int
    sim_failed: int
    jam_steps: int
    driver: InsertionDriver | None
    commands: list = field(default_factory=list)


def save_state(sim: Simulator) -> tuple:
    """The simulator's complete state (private API of :class:`Simulator`; its own step uses it the same way)."""
    return sim._save(), sim.state, sim.steps, sim.failed_steps


def restore_state(sim: Simulator, saved: tuple) -> None:
    """Puts ``sim`` back exactly where :func:`save_state` was taken (the saved copies stay untouched)."""
    raw, state, steps, failed = saved
    sim._restore(raw)     # copies into the rod's own arrays
    sim._state = state
    sim.steps, sim.failed_steps = steps, failed


def replay(sim: Simulator, tree: VesselTree, target: str, commands: list, initial_rotation_rad: float = 0.0,
           max_jammed_steps: int = MAX_JAMMED_STEPS) -> dict:
    """Runs ``commands`` [(insertion mm/s, rotation rad/s), ...] from the reset; the judge's outcome at the end
    (or where the episode ended) and the steps run. Static anatomy only."""
    sim.reset(initial_rotation_rad=initial_rotation_rad)
    judge = EpisodeJudge(tree, target)
    jam = JamWatch(max_jammed_steps)
    outcome, reason, steps = 'running', '', 0
    for v, w in commands:
        res = sim.step(v, w)
        steps += 1
        verdict = jam.update(judge.evaluate(res.state.tip_mm, res.state.out_of_vessel, sim.time_s),
                             res.converged, sim.config.dt_s)
        outcome, reason = verdict.outcome, verdict.reason
        if outcome != 'running':
            break
    return {'outcome': outcome, 'reason': reason, 'steps': steps, 'tip_mm': sim.state.tip_mm.copy()}


# ---------------------------------------------------------------------------------------------- the search
class _Search:
    def __init__(self, sim: Simulator, tree: VesselTree, target: str, mode: str, config: CeilingConfig,
                 driver_seed: int, progress) -> None:
        if sim.motion.max_displacement_mm:
            raise ValueError('the ceiling search needs a static anatomy (a VesselTree)')
        self.sim, self.tree, self.target, self.mode, self.cfg = sim, tree, target, mode, config
        self.judge = EpisodeJudge(tree, target)
        self.path = PathProgress(tree, target)
        self.settings = settings_for(mode, config)
        self.driver_seed = driver_seed
        self.progress = progress
        self.attempts = 0
        self.sim_steps = 0
        self.out_of_budget = False
        self.deepest = 0           # decision points passed, at most
        self.ends: dict[str, int] = {}
        self.found_commands: list | None = None
        pts = self.path.points
        # checkpoint k: where stage k starts (arc mm); stage k ends at checkpoint k + 1 or, the last, at success
        self.marks = [-math.inf]
        for k in range(1, len(pts)):
            self.marks.append(max(pts[k].s_mm - config.approach_diameters * pts[k].diameter_mm,
                                  pts[k - 1].s_mm + config.pass_diameters * pts[k - 1].diameter_mm))
        self.marks.append(math.inf)

    def start(self) -> Checkpoint:
        sim = self.sim
        sim.reset(initial_rotation_rad=0.0)
        driver = None
        if self.mode == 'paper':
            driver = InsertionDriver(DriverConfig(), sim.config.dt_s)
            driver.reset(np.random.default_rng(self.driver_seed))
        return Checkpoint(save_state(sim)[0], sim.state, sim.steps, sim.failed_steps, 0, driver, [])

    def run(self) -> list[Setting] | None:
        return self._search(0, self.start())

    def _search(self, stage: int, ck: Checkpoint) -> list[Setting] | None:
        passes = 0
        for setting in self.settings:
            if self.attempts >= self.cfg.budget:
                self.out_of_budget = True
                return None
            status, nxt = self._attempt(stage, ck, setting)
            self.ends[status] = self.ends.get(status, 0) + 1
            if status == 'success':
                self.deepest = len(self.path.points)
                return [setting]
            if status == 'pass':
                self.deepest = max(self.deepest, stage + 1)
                passes += 1
                deeper = self._search(stage + 1, nxt)
                if deeper is not None:
                    return [setting] + deeper
                if passes >= self.cfg.branch_width or self.out_of_budget:
                    return None
        return None

    def _stage_limit_s(self, stage: int, ck: Checkpoint, setting: Setting) -> float:
        start = self.path(ck.sim_state.tip_mm)[0]
        start = 0.0 if not math.isfinite(start) else start
        end = self.marks[stage + 1] if stage + 1 < len(self.marks) - 1 else self.path.target_s_mm
        slowest = setting.speed_mm_s if setting.speed_mm_s is not None else DriverConfig().advance.speed_mm_s[0]
        return 3.0 * max(end - start, 1.0) / slowest + self.cfg.stage_slack_s

    def _attempt(self, stage: int, ck: Checkpoint, setting: Setting) -> tuple[str, Checkpoint | None]:
        """One stage from ``ck`` with ``setting``: 'pass' (and the next checkpoint), 'success', or how it ended."""
        cfg, sim = self.cfg, self.sim
        self.attempts += 1
        if self.progress is not None:
            self.progress(1)
        restore_state(sim, (ck.sim, ck.sim_state, ck.sim_steps, ck.sim_failed))
        driver = copy.deepcopy(ck.driver) if ck.driver is not None else None
        jam = JamWatch(MAX_JAMMED_STEPS)
        jam.steps = ck.jam_steps
        commands: list = []
        dt = sim.config.dt_s
        wmax = cfg.max_rotation_rad_s
        target_rot = None
        if setting.roll_rad is not None:
            # the nearest proximal angle with this roll
            target_rot = sim.rotation_rad + (setting.roll_rad - sim.rotation_rad + math.pi) % (2 * math.pi) - math.pi
        limit_s = self._stage_limit_s(stage, ck, setting)
        t0 = sim.time_s
        turn_left_s = abs(target_rot - sim.rotation_rad) / wmax + 0.3 if target_rot is not None else 0.0
        window = max(1, int(round(cfg.stall_window_s / dt)))
        arcs: list[float] = []
        pullback_left_s, pullbacks = 0.0, 0
        point = self.path.points[stage] if stage < len(self.path.points) else None
        diameter = (point.diameter_mm if point is not None
                    else 2.0 * float(self.tree.branch(self.path.path[0]).radius[0]))
        hooking = False
        hooked = not (setting.hook and point is not None)     # no hook (left) to make
        arc, on_path = self.path(sim.state.tip_mm)
        status = 'stage time limit'
        while sim.time_s - t0 < limit_s:
            st = sim.state
            if target_rot is not None:
                w = min(max((target_rot - sim.rotation_rad) / dt, -wmax), wmax)
            else:
                w = setting.spin_rad_s
            if driver is not None:
                v = driver.command(st.tip_mm)
            elif target_rot is not None and turn_left_s > 0.0 and abs(target_rot - sim.rotation_rad) > 1e-9:
                v = 0.0
                turn_left_s -= dt
            elif hooking:
                v = -cfg.hook_speed_mm_s
            elif pullback_left_s > 0.0:
                v = -setting.speed_mm_s
                pullback_left_s -= dt
            elif cfg.transit_speed_mm_s is not None and on_path and (
                    point is None or not (point.s_mm - cfg.approach_diameters * diameter <= arc
                                          <= point.s_mm + cfg.pass_diameters * diameter)):
                v = cfg.transit_speed_mm_s
            else:
                v = setting.speed_mm_s
            res = sim.step(v, w)
            commands.append((v, w))
            self.sim_steps += 1
            verdict = jam.update(self.judge.evaluate(res.state.tip_mm, res.state.out_of_vessel, sim.time_s),
                                 res.converged, dt)
            if verdict.outcome == 'success':
                self.found_commands = ck.commands + commands
                return 'success', None
            if verdict.outcome != 'running':
                status = verdict.outcome if 'jammed' not in verdict.reason else 'jammed'
                break
            arc, on_path = self.path(res.state.tip_mm)
            if not hooked:
                if hooking and on_path and arc > point.s_mm:     # dropped into the path's branch: advance
                    hooking, hooked = False, True
                elif hooking and on_path and arc < point.s_mm - cfg.hook_back_diameters * diameter:
                    status = 'hook missed'
                    break
                elif not hooking and not on_path and np.linalg.norm(
                        res.state.tip_mm - np.asarray(point.point_mm)) >= cfg.hook_diameters * diameter:
                    hooking = True
                    arcs.clear()
                    continue
            if on_path and arc >= self.marks[stage + 1]:
                nxt = Checkpoint(save_state(sim)[0], sim.state, sim.steps, sim.failed_steps, jam.steps,
                                 copy.deepcopy(driver) if driver is not None else None, ck.commands + commands)
                return 'pass', nxt
            if driver is None and v > 0.0 and not hooking:
                arcs.append(arc if on_path else -math.inf)
                if len(arcs) > window:
                    arcs.pop(0)
                    if not arcs[-1] - arcs[0] >= cfg.stall_distance_mm:
                        arcs.clear()
                        pullbacks += 1
                        if pullbacks > cfg.max_pullbacks:
                            status = 'caught'
                            break
                        pullback_left_s = diameter / setting.speed_mm_s
        return status, None


@dataclass(frozen=True)
class TargetCeiling:
    """The result of one search: ``reachable`` (a schedule found; ``schedule``: one setting per stage passed),
    ``attempts`` (stage attempts, each a full schedule from the reset), ``sim_steps``, ``exhausted`` (the search
    ended inside its budget), ``decision_points``, ``deepest`` (decision points passed by the best attempt),
    ``ends`` (how the attempts ended), ``replay_outcome`` (the schedule found, replayed from the reset)."""

    target: str
    mode: str
    driver_seed: int | None
    reachable: bool
    schedule: tuple
    attempts: int
    sim_steps: int
    exhausted: bool
    decision_points: int
    deepest: int
    ends: dict
    replay_outcome: str | None
    schedule_steps: int
    wall_s: float

    def as_dict(self) -> dict:
        return {'target': self.target, 'mode': self.mode, 'driver_seed': self.driver_seed,
                'reachable': self.reachable, 'schedule': [s.as_dict() for s in self.schedule],
                'attempts': self.attempts, 'sim_steps': self.sim_steps, 'exhausted': self.exhausted,
                'decision_points': self.decision_points, 'deepest': self.deepest, 'ends': dict(self.ends),
                'replay_outcome': self.replay_outcome, 'schedule_steps': self.schedule_steps,
                'wall_s': round(self.wall_s, 2)}


def search_target(sim: Simulator, tree: VesselTree, target: str, mode: str = 'learned',
                  config: CeilingConfig = CeilingConfig(), driver_seed: int = 0, progress=None,
                  verify: bool = True) -> TargetCeiling:
    """Searches the schedules of ``mode`` ('learned' | 'paper', :data:`MODES`) for ``target`` of ``tree``
    (static; ``sim`` a :class:`Simulator` of it with the scene's wire). ``progress(n)`` is called per attempt;
    ``verify``: replay a schedule found from the reset (``replay_outcome``)."""
    if mode not in MODES:
        raise ValueError(f'unknown mode {mode!r}; choose from {", ".join(MODES)}')
    tree.target(target)    # KeyError for an unknown target
    t0 = time.perf_counter()
    s = _Search(sim, tree, target, mode, config, driver_seed, progress)
    schedule = s.run()
    replay_outcome = None
    steps = 0
    if schedule is not None:
        steps = len(s.found_commands)
        if verify:
            replay_outcome = replay(sim, tree, target, s.found_commands)['outcome']
            s.sim_steps += steps
    return TargetCeiling(target, mode, driver_seed if mode == 'paper' else None, schedule is not None,
                         tuple(schedule or ()), s.attempts, s.sim_steps,
                         schedule is not None or not s.out_of_budget, len(s.path.points), s.deepest, s.ends,
                         replay_outcome, steps, time.perf_counter() - t0)


def search_commands(sim: Simulator, tree: VesselTree, target: str, mode: str = 'learned',
                    config: CeilingConfig = CeilingConfig(), driver_seed: int = 0) -> list | None:
    """The command sequence [(mm/s, rad/s), ...] of the schedule found (None: none found), for replays."""
    s = _Search(sim, tree, target, mode, config, driver_seed, None)
    return s.found_commands if s.run() is not None else None


def ceiling_of_target(sim: Simulator, tree: VesselTree, target: str, mode: str, config: CeilingConfig,
                      driver_seeds: tuple[int, ...] = (0, 1, 2, 3, 4), progress=None) -> dict:
    """The figure of one target: learned: one search, reachable 0 or 1; paper: one search per driver seed (each
    with ``config.budget``), ``reachable`` = the fraction of seeds with a schedule found."""
    if mode == 'learned':
        runs = [search_target(sim, tree, target, 'learned', config, progress=progress)]
    else:
        if not driver_seeds:
            raise ValueError('driver_seeds must not be empty')
        runs = [search_target(sim, tree, target, 'paper', config, seed, progress) for seed in driver_seeds]
    return {'target': target, 'mode': mode, 'reachable': float(np.mean([r.reachable for r in runs])),
            'searches': len(runs), 'found': int(sum(r.reachable for r in runs)),
            'exhausted': all(r.exhausted for r in runs), 'attempts': int(sum(r.attempts for r in runs)),
            'sim_steps': int(sum(r.sim_steps for r in runs)),
            'bifurcations': tree.bifurcations_to(target), 'runs': [r.as_dict() for r in runs]}
