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

Observation and reward: :mod:`observation` (the paper's Omega and r); the three reward terms are in ``info``.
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

from guidewire_sim.core.episode import MAX_JAMMED_STEPS, EpisodeJudge, JamWatch

from .driver import DEFAULT_DRIVER, DriverConfig, InsertionDriver, driver_config
from .observation import ObservationBuilder, ObservationConfig, reward_terms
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
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.episode: Episode | None = None
        self._driver: InsertionDriver | None = None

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
        self._driver.reset(rng)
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
        return ob.vector, self._info(ob, 'running', '')

    def step(self, action):
        ep = self.episode
        if ep is None:
            raise RuntimeError('call reset() before step()')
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
        terms = reward_terms(ob.omega, ob.lambda_t, a)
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

    def _info(self, ob, outcome: str, reason: str) -> dict:
        ep = self.episode
        # past_junction_diameters, wrong_branch_diameters: where the tip is relative to the next bifurcation on
        # the controller's centerlines (Observation), for diagnostics and the retrying driver, not part of Omega
        return {'outcome': outcome, 'reason': reason, 'target': ep.target, 'omega': ob.omega,
                'lambda': ob.lambda_t, 'next_junction': ob.next_junction,
                'past_junction_diameters': ob.past_junction_diameters,
                'wrong_branch_diameters': ob.wrong_branch_diameters,
                'elapsed_s': ep.sim.time_s - self._t0, 'tip_mm': ep.sim.state.tip_mm.copy()}
