"""Gymnasium environment: the policy turns the guidewire while an insertion driver advances it (paper II-A).

Action: one number in [-1, 1], the proximal rotation rate as a fraction of ``max_rotation_rad_s`` (2 pi rad/s,
one turn per second, by default). Insertion is not the policy's: :class:`InsertionDriver` advances the wire at a
speed drawn uniformly in ``Advance.speed_mm_s`` and redrawn at random instants (a Poisson process of rate
``speed_change_rate_hz``), and pulls back for ``retract_s`` when the tip is caught (moved less than 1 mm in
0.4 s), as a clinician or a robot's insertion routine does (:class:`~nav_policy.core.driver.Advance`); the
driver's other behaviours (:mod:`.driver`, not the paper's) retry out of a wrong branch, turn the wire on a retry
(the driver's rotation replaces the policy's action while it turns, the action stays the one in the observation
and the reward), and so on. By default the environment runs the driver
:data:`~nav_policy.core.driver.DEFAULT_DRIVER`.

With ``EnvConfig.learned`` (:class:`~nav_policy.core.learned_insertion.LearnedInsertion`) the action is
``[insertion, rotation]`` and no driver runs: the policy advances and draws back the wire itself, through the
device's safety layer (:class:`~guidewire_common.core.device_safety.DeviceSafety`: speed and force limits), each
action held for ``action_repeat`` simulator steps; the observation adds
:data:`~nav_policy.core.learned_insertion.EXTRA_FEATURES` to Omega.

Observation and reward: :mod:`observation` (the paper's Omega and r); ``EnvConfig.reward`` may add terms beyond the
paper's (:class:`~nav_policy.core.learned_insertion.RewardConfig`); every term is in ``info``.
Episode outcome: the judge of ``guidewire_sim.core.episode`` (ARCHITECTURE.md), on the *true* current vessels;
``terminated`` on success or failure, ``truncated`` on timeout (also when the simulator has not converged for
``EnvConfig.max_jammed_steps`` steps in a row: a jammed wire, ended early). All randomness comes from the
environment's seeded generator (``reset(seed=...)``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from guidewire_common.core.device_safety import DeviceSafety, SafetyConfig
from guidewire_sim.core.episode import MAX_JAMMED_STEPS, EpisodeJudge, JamWatch

from .driver import DEFAULT_DRIVER, DriverConfig, InsertionDriver, driver_config
from .learned_insertion import (
    LearnedInsertion,
    PathProgress,
    RewardConfig,
    extra_bounds,
    learned_vector,
    local_diameter_mm,
)
from .observation import ObservationBuilder, ObservationConfig
from .scenarios import Episode, ProceduralScenarios
from .shape_sources import SENSED_LENGTH_MM, TrueShapeSource


@dataclass(frozen=True)
class EnvConfig:
    max_rotation_rad_s: float = 2.0 * math.pi
    driver: DriverConfig = field(default_factory=lambda: driver_config(DEFAULT_DRIVER))
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    sensed_length_mm: float = SENSED_LENGTH_MM
    #: this many non-converged simulator steps in a row end the episode early as a timeout (a jammed wire:
    #: guidewire_sim.core.episode.MAX_JAMMED_STEPS)
    max_jammed_steps: int = MAX_JAMMED_STEPS
    #: None: the paper's interface (the policy rotates, ``driver`` inserts); else the policy inserts too
    learned: LearnedInsertion | None = None
    reward: RewardConfig = field(default_factory=RewardConfig)
    #: the device's safety layer, run by the environment in the learned interface (the device runs it on the graph)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    @classmethod
    def with_driver(cls, name: str) -> EnvConfig:
        """The default environment with the insertion driver named ``name`` (``--driver``: one of
        :data:`~nav_policy.core.driver.DRIVERS`)."""
        return cls(driver=driver_config(name))

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_rotation_rad_s) and self.max_rotation_rad_s > 0):
            raise ValueError('max_rotation_rad_s must be > 0')
        if not self.sensed_length_mm > 0:
            raise ValueError('sensed_length_mm must be > 0')
        if self.max_jammed_steps < 1:
            raise ValueError('max_jammed_steps must be >= 1')

    @property
    def action_dim(self) -> int:
        return 1 if self.learned is None else 2


class GuidewireNavEnv(gym.Env):
    """Rotation control of a guidewire advanced through a (moving) vessel tree.

    ``scenarios``: anything with ``sample(rng) -> Episode`` (default: the procedural training distribution);
    ``shape_source``: state -> wire polyline the controller sees (default: the simulator's truth over the distal
    ``sensed_length_mm``; :class:`~nav_policy.core.shape_sources.FbgShapeSource` for the FBG reconstruction)."""

    metadata = {'render_modes': []}

    def __init__(self, scenarios=None, config: EnvConfig = EnvConfig(), shape_source=None) -> None:
        super().__init__()
        self.config = config
        self.shape_source = shape_source or TrueShapeSource(config.sensed_length_mm)
        self.scenarios = scenarios if scenarios is not None else ProceduralScenarios()
        low, high = config.observation.bounds()
        if config.learned is not None:
            lo_x, hi_x = extra_bounds()
            low, high = np.concatenate([low, lo_x]), np.concatenate([high, hi_x])
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(config.action_dim,), dtype=np.float32)
        self.episode: Episode | None = None
        self._driver: InsertionDriver | None = None
        self._safety = DeviceSafety(config.safety)
        self._progress = PathProgress()

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        ep = self.scenarios.sample(rng)
        self.episode = ep
        sim = ep.sim
        sim.reset(initial_rotation_rad=ep.initial_rotation_rad, time_s=ep.start_time_s)
        self._t0 = sim.time_s
        dt = sim.config.dt_s
        self._driver = InsertionDriver(self.config.driver, dt)
        self._driver.reset(rng)      # drawn in both interfaces: an episode seed means the same scene in both
        self._safety.reset()
        self._progress.reset()
        self._a_insert = 0.0
        self.shape_source.reset(int(rng.integers(2 ** 31)))
        provider_reset = getattr(ep.centerlines, 'reset', None)
        if callable(provider_reset):    # a centerline provider with randomness of its own (predicted: frame noise)
            provider_reset(int(rng.integers(2 ** 31)))
        self._judge = EpisodeJudge(ep.tree, ep.target)
        wire = sim.wire
        self._obs = ObservationBuilder(ep.tree, ep.target, wire.tip_length_mm, dt, self.config.observation)
        self._action = 0.0
        self._jam = JamWatch(self.config.max_jammed_steps)
        ob = self._obs.update(self.shape_source(sim.state), ep.centerlines(sim), 0.0)
        self._last = ob
        self._progress.update(ob.s_tip_mm, self._diameter(ob))
        return self._vector(ob), self._info(ob, 'running', '')

    def _diameter(self, ob) -> float:
        return local_diameter_mm(self._obs, ob)

    def _vector(self, ob) -> np.ndarray:
        return ob.vector if self.config.learned is None else learned_vector(self._obs, ob, self._a_insert)

    def step(self, action):
        ep = self.episode
        if ep is None:
            raise RuntimeError('call reset() before step()')
        if self.config.learned is not None:
            return self._step_learned(action)
        a = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if not math.isfinite(a):
            raise ValueError(f'non-finite action {action!r}')
        a = min(max(a, -1.0), 1.0)
        sim = ep.sim
        v = self._driver.command(sim.state.tip_mm, self._last)
        turn = self._driver.rotation_rad_s      # rotate on retract: the driver's turn replaces the policy's
        res = sim.step(v, a * self.config.max_rotation_rad_s if turn is None else turn)
        st = res.state
        verdict = self._judge.evaluate(st.tip_mm, st.out_of_vessel, sim.time_s - self._t0,
                                       sim.centerline_points_now() if ep.moving else None)
        verdict = self._jam.update(verdict, res.converged, sim.config.dt_s)
        ob = self._obs.update(self.shape_source(st), ep.centerlines(sim), a)
        self._last = ob
        progress = self._progress.update(ob.s_tip_mm, self._diameter(ob))
        terms = self.config.reward.terms(ob, a, progress, sim.config.dt_s, verdict.outcome)
        reward = float(sum(terms.values()))
        terminated = verdict.outcome in ('success', 'failure')
        truncated = verdict.outcome == 'timeout'
        info = self._info(ob, verdict.outcome, verdict.reason)
        info.update(terms)
        info['insertion_mm_s'] = v
        info['converged'] = res.converged
        info['jammed_steps'] = self._jam.steps
        info['retries'] = self._driver.retries
        return ob.vector, reward, terminated, truncated, info

    def _step_learned(self, action):
        """One decision of the learned interface: ``action_repeat`` simulator steps of the command through the
        device's safety layer; the reward terms are summed over them."""
        ep, learned = self.episode, self.config.learned
        v_cmd, w_cmd, ai, ar = learned.command(action)
        self._a_insert = ai
        sim = ep.sim
        dt = sim.config.dt_s
        total: dict[str, float] = {}
        safety_states = set()
        for _ in range(learned.action_repeat):
            self._safety.accept(sim.time_s, v_cmd, w_cmd)
            safe = self._safety.apply(sim.time_s, sim.state.proximal_force_n)
            safety_states.add(safe.state)
            res = sim.step(safe.insertion_mm_s, safe.rotation_rad_s)
            st = res.state
            verdict = self._judge.evaluate(st.tip_mm, st.out_of_vessel, sim.time_s - self._t0,
                                           sim.centerline_points_now() if ep.moving else None)
            verdict = self._jam.update(verdict, res.converged, dt)
            ob = self._obs.update(self.shape_source(st), ep.centerlines(sim), ar)
            progress = self._progress.update(ob.s_tip_mm, self._diameter(ob))
            for k, x in self.config.reward.terms(ob, ar, progress, dt, verdict.outcome).items():
                total[k] = total.get(k, 0.0) + x
            if verdict.outcome != 'running':
                break
        self._last = ob
        terminated = verdict.outcome in ('success', 'failure')
        truncated = verdict.outcome == 'timeout'
        info = self._info(ob, verdict.outcome, verdict.reason)
        info.update(total)
        info['insertion_mm_s'] = safe.insertion_mm_s
        info['converged'] = res.converged
        info['jammed_steps'] = self._jam.steps
        info['retries'] = 0
        info['safety'] = 'force_limit' if 'force_limit' in safety_states else safe.state
        return self._vector(ob), float(sum(total.values())), terminated, truncated, info

    def _info(self, ob, outcome: str, reason: str) -> dict:
        ep = self.episode
        # past_junction_diameters, wrong_branch_diameters: where the tip is relative to the next bifurcation on
        # the controller's centerlines (Observation), for diagnostics and the retrying driver, not part of Omega
        return {'outcome': outcome, 'reason': reason, 'target': ep.target, 'tree': ep.tree.name, 'omega': ob.omega,
                'lambda': ob.lambda_t, 'next_junction': ob.next_junction,
                'past_junction_diameters': ob.past_junction_diameters,
                'wrong_branch_diameters': ob.wrong_branch_diameters,
                'elapsed_s': ep.sim.time_s - self._t0, 'tip_mm': ep.sim.state.tip_mm.copy()}
