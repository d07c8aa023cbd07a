"""The insertion driver of the navigation episodes: insertion is not the policy's (paper II-A).

A driver is composed of behaviours, each with its own small frozen config; a behaviour whose config is ``None``
is off (:class:`DriverConfig`):

=================  =====================  ===========================================================================
field              config                 behaviour
=================  =====================  ===========================================================================
``advance``        :class:`Advance`       the paper's: advance at a random variable speed, pull back when caught
                                          (always on)
``retry``          :class:`Retry`         draw the wire back out of a wrong branch, or from a tip caught at a
                                          bifurcation, and advance again (reads the controller's observation)
``turn``           :class:`TurnOnRetry`   rotate on retract: each retry turns the wire by a random angle
``search``         :class:`SearchTurn`    search turn: the k-th retry at one bifurcation turns k steps, alternating
``short``          :class:`ShortRetry`    a tip caught deep in the right branch is drawn back only a little
``transit``        :class:`TransitSpeed`  away from bifurcations the wire advances at the top of the speed range
=================  =====================  ===========================================================================

The named drivers (``--driver``, the node's ``driver`` parameter, result files) are the presets of
:data:`PRESETS`; :data:`DEFAULT_DRIVER` is the one used wherever the user does not choose. Numpy only; the
environment (:mod:`.env`) and the controller (:mod:`.controller`) call :meth:`InsertionDriver.command` once per
step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _positive(owner: str, name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f'{owner}.{name} must be finite and > 0, got {value}')


# ---------------------------------------------------------------------------------------------- the behaviours
@dataclass(frozen=True)
class Advance:
    """The paper's protocol: advance at a speed drawn uniformly in ``speed_mm_s`` and redrawn at random instants
    (a Poisson process of rate ``speed_change_rate_hz``); when the tip is caught (moved less than
    ``stall_distance_mm`` in ``stall_window_s``) pull back for ``retract_s`` at the same speed."""

    speed_mm_s: tuple[float, float] = (8.0, 20.0)
    speed_change_rate_hz: float = 0.5
    stall_window_s: float = 0.4
    stall_distance_mm: float = 1.0
    retract_s: float = 0.3

    def __post_init__(self) -> None:
        lo, hi = self.speed_mm_s
        if not (0 < lo <= hi <= 50):
            raise ValueError(f'Advance.speed_mm_s must satisfy 0 < lo <= hi <= 50 mm/s, got {self.speed_mm_s}')
        if not (math.isfinite(self.speed_change_rate_hz) and self.speed_change_rate_hz >= 0):
            raise ValueError(f'Advance.speed_change_rate_hz must be finite and >= 0, got {self.speed_change_rate_hz}')
        _positive('Advance', 'stall_window_s', self.stall_window_s)
        _positive('Advance', 'stall_distance_mm', self.stall_distance_mm)
        if not (math.isfinite(self.retract_s) and self.retract_s >= 0):
            raise ValueError(f'Advance.retract_s must be finite and >= 0, got {self.retract_s}')


@dataclass(frozen=True)
class Retry:
    """Retry out of a wrong branch (not the paper's): the routine a clinician or a robot uses to draw a wire back
    and try again, from the controller's centerlines and the wire shape only (its last
    :class:`~nav_policy.core.observation.Observation`).

    * **progress** is the tip's arc along the path, so a tip that slips back and forth while the wire stalls makes
      none (measured: a liver tip sliding back 0.3 diameters out of the right branch while pushed);
    * **a retry** pulls back at ``speed_mm_s`` until the tip is out of the wrong branch and ``back_diameters``
      before the bifurcation (at most ``max_s``; a tip the observation places at a later bifurcation is still
      past this one), then advances again while the policy keeps turning. It starts when the tip is
      ``trigger_diameters`` into the next bifurcation's wrong branch, or when the tip is caught within
      ``stall_zone_diameters`` of that bifurcation (in its diameters along the path, negative before it: the
      caught tip's wire buckles and throws it into the other daughter faster than a pull-back stops it);
    * **a pull-back elsewhere** draws back the whole length inserted since the tip last made
      ``Advance.stall_distance_mm`` of progress (at least ``Advance.retract_s``), where the paper's driver leaves
      a quarter of every stalled push in the shaft.
    """

    trigger_diameters: float = 0.3
    back_diameters: float = 1.0
    speed_mm_s: float = 20.0
    max_s: float = 2.0
    stall_zone_diameters: tuple[float, float] = (-0.5, 1.0)

    def __post_init__(self) -> None:
        for name in ('trigger_diameters', 'back_diameters', 'speed_mm_s', 'max_s'):
            _positive('Retry', name, getattr(self, name))
        lo, hi = self.stall_zone_diameters
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f'Retry.stall_zone_diameters must be (lo, hi) with lo < hi, got '
                             f'{self.stall_zone_diameters}')


@dataclass(frozen=True)
class TurnOnRetry:
    """Rotate on retract (not the paper's; robotic catheter systems offer it): each retry also turns the wire by
    an angle drawn uniformly in ``deg_range`` (degrees, random sign) at ``rad_s``, so that the next approach in a
    still anatomy is not the last one again. The driver's rotation replaces the policy's until the turn is done
    (the wire held still once the pull-back has got there)."""

    deg_range: tuple[float, float] = (90.0, 180.0)
    rad_s: float = 2.0 * math.pi

    def __post_init__(self) -> None:
        lo, hi = self.deg_range
        if not (0.0 <= lo <= hi <= 360.0 and hi > 0.0):
            raise ValueError(f'TurnOnRetry.deg_range must be 0 <= lo <= hi <= 360 degrees with hi > 0, got '
                             f'{self.deg_range}')
        _positive('TurnOnRetry', 'rad_s', self.rad_s)


@dataclass(frozen=True)
class SearchTurn:
    """Search turn on retry (not the paper's): a tip caught at a bifurcation while out of its wrong branch points
    the right way but catches the wall, and in a still anatomy the policy brings it back to the same roll. The
    k-th such retry at one bifurcation turns the wire k ``step_deg`` steps, the sign alternating (first sign
    random), so the approaches sweep the rolls either side of the one that stuck (+a, -a, +2a, -2a, ... from it),
    at ``rad_s``; a new bifurcation starts again at one step. With ``every_retry`` the retries out of a wrong
    branch count and turn too (measured: liver tips that enter the wrong branch again on every re-advance, up to 20
    identical retries). On the retries it turns, it replaces :class:`TurnOnRetry`."""

    step_deg: float = 15.0
    every_retry: bool = False
    rad_s: float = 2.0 * math.pi

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_deg) and 0.0 < self.step_deg <= 180.0):
            raise ValueError(f'SearchTurn.step_deg must be in (0, 180] degrees, got {self.step_deg}')
        if not isinstance(self.every_retry, bool):
            raise ValueError(f'SearchTurn.every_retry must be a bool, got {self.every_retry!r}')
        _positive('SearchTurn', 'rad_s', self.rad_s)


@dataclass(frozen=True)
class ShortRetry:
    """Short retry of a tip caught in the right branch (not the paper's): a retry of a tip caught out of the
    wrong branch at least ``from_diameters`` past the next bifurcation draws it back only ``back_diameters`` from
    there, so it stays in the branch it chose, instead of out of the bifurcation (measured: liver timeouts, four
    to seven catches each, most 0.7 to 1 diameter into the right branch)."""

    from_diameters: float = 0.5
    back_diameters: float = 0.3

    def __post_init__(self) -> None:
        _positive('ShortRetry', 'from_diameters', self.from_diameters)
        _positive('ShortRetry', 'back_diameters', self.back_diameters)


@dataclass(frozen=True)
class TransitSpeed:
    """Transit speed (not the paper's): where the tip is more than ``before_diameters`` (of the next bifurcation)
    before the next bifurcation on the path, or past the last one, the wire advances at the top of
    ``Advance.speed_mm_s``; entering a bifurcation's region draws a fresh random speed, so the approaches are
    driven as before (measured: timeouts of beating hearts still retrying when the time ran out, 72-83 % of it
    spent advancing at the random speed)."""

    before_diameters: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.before_diameters) and self.before_diameters >= 0.0):
            raise ValueError(f'TransitSpeed.before_diameters must be finite and >= 0, got {self.before_diameters}')


@dataclass(frozen=True)
class DriverConfig:
    """An insertion driver: the paper's :class:`Advance` and the optional behaviours (``None``: off). The
    behaviours after ``retry`` act on retries or read the observation, so they need ``retry``."""

    advance: Advance = field(default_factory=Advance)
    retry: Retry | None = None
    turn: TurnOnRetry | None = None
    search: SearchTurn | None = None
    short: ShortRetry | None = None
    transit: TransitSpeed | None = None

    def __post_init__(self) -> None:
        kinds = {'advance': Advance, 'retry': Retry, 'turn': TurnOnRetry, 'search': SearchTurn,
                 'short': ShortRetry, 'transit': TransitSpeed}
        for name, kind in kinds.items():
            value = getattr(self, name)
            if not (isinstance(value, kind) or (value is None and name != 'advance')):
                raise ValueError(f'DriverConfig.{name} must be a {kind.__name__}'
                                 f'{"" if name == "advance" else " or None"}, got {value!r}')
        if self.retry is None:
            on = [n for n in ('turn', 'search', 'short', 'transit') if getattr(self, n) is not None]
            if on:
                raise ValueError(f'DriverConfig.{on[0]} needs retry (it acts on retries or reads the observation)')
        elif self.short is not None and not self.short.from_diameters < self.retry.stall_zone_diameters[1]:
            raise ValueError(f'DriverConfig.short.from_diameters must be below the retry stall zone\'s upper end '
                             f'({self.retry.stall_zone_diameters[1]:g} diameters), where caught tips start retries')

    @property
    def behaviours(self) -> tuple[str, ...]:
        """The names of the behaviours on, ``advance`` first."""
        return tuple(n for n in ('advance', 'retry', 'turn', 'search', 'short', 'transit')
                     if getattr(self, n) is not None)

    def describe(self) -> str:
        """What the driver does, one line, from its behaviours and their values."""
        a = self.advance
        parts = [f"random speed {a.speed_mm_s[0]:g}-{a.speed_mm_s[1]:g} mm/s, pull-back when caught"
                 + (" (the paper's)" if self.retry is None else '')]
        if self.retry is not None:
            parts.append('retry out of a wrong branch and of a tip caught at a bifurcation')
        if self.turn is not None:
            parts.append(f'turn {self.turn.deg_range[0]:g}-{self.turn.deg_range[1]:g} degrees on each retry')
        if self.search is not None:
            which = 'every retry' if self.search.every_retry else 'the retries of a caught tip'
            parts.append(f'search turn k x {self.search.step_deg:g} degrees, alternating, on {which}')
        if self.short is not None:
            parts.append(f'short retry ({self.short.back_diameters:g} diameters back) of a tip caught '
                         f'{self.short.from_diameters:g}+ diameters into the right branch')
        if self.transit is not None:
            parts.append(f'top speed more than {self.transit.before_diameters:g} diameters before a bifurcation')
        return ' + '.join(parts)

    @property
    def turns_on_retract(self) -> bool:
        """Whether retries turn the wire (rotate on retract, or the search turn)."""
        return self.turn is not None or self.search is not None


# ---------------------------------------------------------------------------------------------- the driver
class InsertionDriver:
    """Runs a :class:`DriverConfig`: :meth:`reset` per episode, then :meth:`command` per step. After each command
    :attr:`rotation_rad_s` is the driver's rotation (rad/s) replacing the policy's for that step (None: the
    policy's), and :attr:`retries` counts the retries so far."""

    def __init__(self, config: DriverConfig, dt_s: float) -> None:
        self.config, self.dt_s = config, dt_s
        self._window = max(1, int(round(config.advance.stall_window_s / dt_s)))

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self.speed_mm_s = self._draw_speed()
        self.retries = 0
        #: the driver's rotation (rad/s) for the step just commanded, replacing the policy's; None: the policy's
        self.rotation_rad_s: float | None = None
        # advance: tip positions (paper) or path arcs (retry) over the stall window, and the pull-back left
        self._tips: list = []
        self._retract_left_s = 0.0
        # retry: the one under way (time left, its bifurcation, short retry: back to this many diameters past it),
        # and the path arc of the tip's last progress and the length inserted (net) since then
        self._retry_left_s = 0.0
        self._retry_junction = 0
        self._retry_back_to: float | None = None
        self._progress_mm = -math.inf
        self._pushed_mm = 0.0
        # turn (rotate on retract, search turn): the signed turn still to make, and its rate
        self._turn_left_rad = 0.0
        self._turn_rad_s = 0.0
        # search turn: the bifurcation of the retries counted, their count there, the sign of the first turn
        self._search_junction = None
        self._search_count = 0
        self._search_sign = 0.0
        # transit speed: the tip was in transit at the last step
        self._in_transit = False

    def command(self, tip_mm: np.ndarray, observation=None) -> float:
        """Insertion speed (mm/s) for the next step, given the current tip position (mm) and, with ``retry``,
        the controller's last observation."""
        cfg = self.config
        if self._rng.random() < cfg.advance.speed_change_rate_hz * self.dt_s:
            self.speed_mm_s = self._draw_speed()
        if cfg.retry is None:
            return self._advance(np.array(tip_mm, float))     # a copy: the window keeps it
        if observation is None:
            raise ValueError('the retrying driver needs the controller\'s observation')
        v = self._retrying(observation)
        if cfg.transit is not None:
            v = self._transit(observation, v)
        self.rotation_rad_s = self._turn_step() if self._turn_left_rad != 0.0 else None
        self._pushed_mm += v * self.dt_s
        return v

    # ------------------------------------------------------------------ advance (the paper's)
    def _draw_speed(self) -> float:
        return float(self._rng.uniform(*self.config.advance.speed_mm_s))

    def _pulling_back(self) -> bool:
        """Counts down a pull-back of the caught tip; True while one lasts."""
        if self._retract_left_s <= 0.0:
            return False
        self._retract_left_s -= self.dt_s
        return True

    def _stalled(self, sample, progress) -> bool:
        """Adds ``sample`` (a tip position or path arc) to the stall window; True (window cleared) when
        ``progress(oldest, newest)`` over a full window is below ``stall_distance_mm``."""
        self._tips.append(sample)
        if len(self._tips) <= self._window:
            return False
        self._tips.pop(0)
        if progress(self._tips[0], self._tips[-1]) >= self.config.advance.stall_distance_mm:
            return False
        self._tips.clear()
        return True

    def _advance(self, tip_mm: np.ndarray) -> float:
        if self._pulling_back():
            return -self.speed_mm_s
        if self._stalled(tip_mm, lambda a, b: np.linalg.norm(b - a)):
            self._retract_left_s = self.config.advance.retract_s
        return self.speed_mm_s

    # ------------------------------------------------------------------ retry
    def _retrying(self, ob) -> float:
        cfg = self.config
        retry, advance = cfg.retry, cfg.advance
        s = ob.s_tip_mm
        if s >= self._progress_mm + advance.stall_distance_mm:
            self._progress_mm, self._pushed_mm = s, 0.0
        if self._retry_left_s > 0.0:
            back = self._back_before(ob, self._retry_junction)
            self._retry_left_s = 0.0 if back else self._retry_left_s - self.dt_s
            if self._retry_left_s > 0.0:
                return -retry.speed_mm_s
        if self._turn_left_rad != 0.0:
            return 0.0                      # out of the wrong branch: held still until the turn is done
        if ob.wrong_branch_diameters >= retry.trigger_diameters:
            return self._start_retry(ob)
        if self._pulling_back():
            return -self.speed_mm_s
        if self._stalled(s, lambda a, b: b - a):
            lo, hi = retry.stall_zone_diameters
            if lo <= ob.past_junction_diameters <= hi:
                return self._start_retry(ob)
            self._retract_left_s = max(advance.retract_s, self._pushed_mm / self.speed_mm_s)
        return self.speed_mm_s

    def _start_retry(self, ob) -> float:
        """Starts a retry at ``ob``'s next bifurcation; a tip out of its wrong branch there is a caught one."""
        cfg = self.config
        self._retry_left_s = cfg.retry.max_s
        self._retry_junction = ob.next_junction
        caught = ob.wrong_branch_diameters == 0.0
        self._retry_back_to = self._short_back_to(ob) if caught else None
        self._retract_left_s = 0.0
        self._tips.clear()
        self.retries += 1
        if cfg.search is not None and (caught or cfg.search.every_retry):
            self._start_turn(self._search_turn_rad(ob.next_junction), cfg.search.rad_s)
        elif cfg.turn is not None:
            lo, hi = cfg.turn.deg_range
            sign = 1.0 if self._rng.random() < 0.5 else -1.0
            self._start_turn(sign * math.radians(float(self._rng.uniform(lo, hi))), cfg.turn.rad_s)
        return -cfg.retry.speed_mm_s

    def _back_before(self, ob, junction: int) -> bool:
        """Whether the tip is back out of bifurcation ``junction`` (index along the path): out of its wrong branch
        and ``Retry.back_diameters`` before it (a short retry: where :meth:`_short_back_to` said), or before an
        earlier one. A tip that the observation places at a later bifurcation is not back: it is still past this
        one (measured: a heart tip stuck 0.7 diameters into the right branch flickers between the two
        bifurcations; taken for back, the retry stopped at once and the wire went on into the wrong branch)."""
        if ob.next_junction != junction:
            return ob.next_junction < junction
        back_to = -self.config.retry.back_diameters if self._retry_back_to is None else self._retry_back_to
        return ob.wrong_branch_diameters == 0.0 and not ob.past_junction_diameters > back_to

    # ------------------------------------------------------------------ short retry
    def _short_back_to(self, ob) -> float | None:
        """Short retry: where (diameters past the bifurcation) the retry of a tip caught at ``ob`` ends, for one
        caught ``ShortRetry.from_diameters`` or more into the right branch; None: the full retry."""
        short = self.config.short
        if short is None or not ob.past_junction_diameters >= short.from_diameters:     # NaN: not deep
            return None
        return ob.past_junction_diameters - short.back_diameters

    # ------------------------------------------------------------------ turns (rotate on retract, search turn)
    def _search_turn_rad(self, junction: int) -> float:
        """The search turn of a retry at ``junction``: the k-th there turns k steps, alternating in sign."""
        if junction != self._search_junction:
            self._search_junction, self._search_count = junction, 0
        self._search_count += 1
        if self._search_sign == 0.0:    # drawn here, so the other drivers' random streams stay as they were
            self._search_sign = 1.0 if self._rng.random() < 0.5 else -1.0
        k = self._search_count
        sign = self._search_sign * (1.0 if k % 2 else -1.0)
        return sign * k * math.radians(self.config.search.step_deg)

    def _start_turn(self, angle_rad: float, rad_s: float) -> None:
        self._turn_left_rad, self._turn_rad_s = angle_rad, rad_s

    def _turn_step(self) -> float:
        """Rotation (rad/s) of this step of the turn under way; counts the turn down."""
        step = math.copysign(min(self._turn_rad_s * self.dt_s, abs(self._turn_left_rad)), self._turn_left_rad)
        self._turn_left_rad -= step
        if abs(self._turn_left_rad) < 1e-12:
            self._turn_left_rad = 0.0
        return step / self.dt_s

    # ------------------------------------------------------------------ transit speed
    def _transit(self, ob, v: float) -> float:
        """An advance (``v`` > 0, the random speed) in transit goes at the range's top; entering a bifurcation's
        region draws a fresh random speed; retries, pull-backs and holds are unchanged."""
        transit = not (ob.past_junction_diameters >= -self.config.transit.before_diameters)     # NaN: none left
        if self._in_transit and not transit:
            self.speed_mm_s = self._draw_speed()
        self._in_transit = transit
        if v <= 0.0:
            return v
        return self.config.advance.speed_mm_s[1] if transit else self.speed_mm_s


# ---------------------------------------------------------------------------------------------- the presets
_RETRY = Retry()
_SEARCH_ALL = SearchTurn(step_deg=15.0, every_retry=True)
#: the named drivers (``--driver`` of ``gwnav policy train|eval|table|validate|heldout``, the node's ``driver``
#: parameter, the ``driver`` of result files); what each does is :meth:`DriverConfig.describe`. Each is the one
#: above it plus one behaviour, except ``retry-turn`` and ``retry-search`` (both ``retry`` plus one). The values
#: were chosen on the validation trees (``gwnav policy validate``): the search step 15 degrees (30: fewer
#: successes), the short retry from 0.5 diameters back 0.3, the transit from 2 diameters before a bifurcation;
#: the turn range of ``retry-turn`` is the first written down.
PRESETS: dict[str, DriverConfig] = {
    'paper': DriverConfig(),
    'retry': DriverConfig(retry=_RETRY),
    'retry-turn': DriverConfig(retry=_RETRY, turn=TurnOnRetry(deg_range=(90.0, 180.0))),
    'retry-search': DriverConfig(retry=_RETRY, search=SearchTurn(step_deg=15.0)),
    'retry-search-all': DriverConfig(retry=_RETRY, search=_SEARCH_ALL),
    'retry-search-short': DriverConfig(retry=_RETRY, search=_SEARCH_ALL, short=ShortRetry()),
    'retry-search-short-transit': DriverConfig(retry=_RETRY, search=_SEARCH_ALL, short=ShortRetry(),
                                               transit=TransitSpeed()),
}
#: the preset names
DRIVERS = tuple(PRESETS)
#: the driver wherever the user does not choose one (CLI, environment, controller and node, evaluation, scripts):
#: the main job's, measured in Table I
DEFAULT_DRIVER = 'retry-search-short-transit'


def driver_config(name: str) -> DriverConfig:
    """:class:`DriverConfig` of the preset ``name`` (one of :data:`DRIVERS`); ValueError otherwise."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f'unknown driver {name!r}; choose from {", ".join(DRIVERS)}') from None


#: ``--driver``'s help text
DRIVER_HELP = ('insertion driver (nav_policy.core.driver): '
               + '; '.join(f"'{n}': {c.describe()}" for n, c in PRESETS.items()) + ' (default: %(default)s)')
