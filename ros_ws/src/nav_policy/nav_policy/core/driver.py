"""The insertion driver of the navigation episodes: insertion is not the policy's (paper II-A).

:class:`InsertionDriver` advances the wire at a random variable speed and pulls back when the tip is caught (the
paper's protocol, ``DriverConfig()``); ``DriverConfig(retry=True)`` is a retrying routine that also draws the
wire back out of a wrong branch. Numpy only; the environment (:mod:`.env`) calls it once per step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DriverConfig:
    insertion_mm_s_range: tuple[float, float] = (8.0, 20.0)
    speed_change_rate_hz: float = 0.5
    stall_window_s: float = 0.4
    stall_distance_mm: float = 1.0
    retract_s: float = 0.3
    #: the retrying insertion routine (not the paper's; off: the driver above, as every policy up to
    #: 2026-12-17 was trained and evaluated with): see :class:`InsertionDriver`
    retry: bool = False
    retry_trigger_diameters: float = 0.3
    retry_back_diameters: float = 1.0
    retry_speed_mm_s: float = 20.0
    retry_max_s: float = 2.0
    #: where a stall starts a retry instead of a pull-back: the tip within this range of the next bifurcation,
    #: in its diameters along the path (negative before it)
    retry_stall_zone_diameters: tuple[float, float] = (-0.5, 1.0)
    #: rotate on retract (not the paper's): each retry also turns the wire by an angle drawn uniformly in this
    #: range (degrees, random sign) at ``retry_turn_rad_s``, the driver's rotation replacing the policy's
    #: until the turn is done (the wire held still once the pull-back has got there); (0, 0): no turn
    retry_turn_deg_range: tuple[float, float] = (0.0, 0.0)
    retry_turn_rad_s: float = 2.0 * math.pi
    #: search turn on a caught tip (not the paper's): a retry started by a tip caught at a bifurcation while out
    #: of the wrong branch (so turned the right way, but stuck) turns the wire by a growing, alternating angle
    #: (k-th such retry at the same bifurcation: k times this step, the sign flipping each time, the first sign
    #: random), so the approaches sweep the rolls on either side of the one that stuck (+a, -a, +2a, -2a, ...
    #: from it); degrees, 0: off. It replaces ``retry_turn_deg_range`` on those retries.
    retry_stall_turn_step_deg: float = 0.0
    #: the search turn on every retry at a bifurcation (not the paper's): the retries that draw the tip out of the
    #: wrong branch count and turn as well (measured: liver tips that enter the wrong branch again on every
    #: re-advance, up to 20 identical retries, the tip turned away from it); needs a step above
    retry_search_every_retry: bool = False
    #: short retry of a tip caught deep in the right branch (not the paper's): a retry of a tip caught out of the
    #: wrong branch at least this many diameters past the next bifurcation (its stall zone's upper part) draws it
    #: back only ``retry_short_back_diameters`` from there, so it stays in the right branch, instead of out of
    #: the bifurcation; inf: off
    retry_short_from_diameters: float = math.inf
    retry_short_back_diameters: float = 0.3
    #: transit speed (not the paper's): where the tip is more than this many diameters (of the next bifurcation)
    #: before the next bifurcation on the path, or past the last one, the wire advances at the top of
    #: ``insertion_mm_s_range``; entering a bifurcation's region draws a fresh random speed, so the approaches
    #: are driven as before; inf: off (needs ``retry``: it reads the observation)
    transit_before_diameters: float = math.inf

    def __post_init__(self) -> None:
        lo, hi = self.insertion_mm_s_range
        if not (0 < lo <= hi <= 50):
            raise ValueError('insertion_mm_s_range must satisfy 0 < lo <= hi <= 50 mm/s')
        if self.speed_change_rate_hz < 0 or self.stall_window_s <= 0 or self.retract_s < 0:
            raise ValueError('speed_change_rate_hz >= 0, stall_window_s > 0, retract_s >= 0 needed')
        for name in ('retry_trigger_diameters', 'retry_back_diameters', 'retry_speed_mm_s', 'retry_max_s'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'DriverConfig.{name} must be finite and > 0, got {v}')
        zlo, zhi = self.retry_stall_zone_diameters
        if not (math.isfinite(zlo) and math.isfinite(zhi) and zlo < zhi):
            raise ValueError(f'retry_stall_zone_diameters must be (lo, hi) with lo < hi, got '
                             f'{self.retry_stall_zone_diameters}')
        tlo, thi = self.retry_turn_deg_range
        if not (0.0 <= tlo <= thi <= 360.0):
            raise ValueError(f'retry_turn_deg_range must be 0 <= lo <= hi <= 360 degrees, got '
                             f'{self.retry_turn_deg_range}')
        if not (math.isfinite(self.retry_turn_rad_s) and self.retry_turn_rad_s > 0):
            raise ValueError(f'DriverConfig.retry_turn_rad_s must be finite and > 0, got {self.retry_turn_rad_s}')
        if not (math.isfinite(self.retry_stall_turn_step_deg) and 0.0 <= self.retry_stall_turn_step_deg <= 180.0):
            raise ValueError(f'DriverConfig.retry_stall_turn_step_deg must be in [0, 180] degrees, got '
                             f'{self.retry_stall_turn_step_deg}')
        if not self.retry_short_from_diameters > 0.0:                   # NaN fails too
            raise ValueError(f'DriverConfig.retry_short_from_diameters must be > 0 (inf: off), got '
                             f'{self.retry_short_from_diameters}')
        if math.isfinite(self.retry_short_from_diameters) and not (
                self.retry and self.retry_short_from_diameters < zhi):
            raise ValueError('DriverConfig.retry_short_from_diameters needs retry=True and a value below the stall '
                             f'zone\'s upper end ({zhi:g} diameters), where caught tips start retries')
        if not (math.isfinite(self.retry_short_back_diameters) and self.retry_short_back_diameters > 0.0):
            raise ValueError(f'DriverConfig.retry_short_back_diameters must be finite and > 0, got '
                             f'{self.retry_short_back_diameters}')
        if not self.transit_before_diameters >= 0.0:                     # NaN fails too
            raise ValueError(f'DriverConfig.transit_before_diameters must be >= 0 (inf: off), got '
                             f'{self.transit_before_diameters}')
        if math.isfinite(self.transit_before_diameters) and not self.retry:
            raise ValueError('DriverConfig.transit_before_diameters needs retry=True (it reads the observation)')
        if self.retry_search_every_retry and not (self.retry and self.retry_stall_turn_step_deg > 0.0):
            raise ValueError('DriverConfig.retry_search_every_retry needs retry=True and a '
                             'retry_stall_turn_step_deg > 0 (the search it extends)')

    @property
    def turns_on_retract(self) -> bool:
        """Whether retries turn the wire (rotate on retract, or the search turn on a caught tip)."""
        return self.retry and (self.retry_turn_deg_range[1] > 0.0 or self.retry_stall_turn_step_deg > 0.0)


class InsertionDriver:
    """Random variable insertion speed (uniform in ``insertion_mm_s_range``, redrawn at Poisson instants) with a
    pull-back of ``retract_s`` when the tip is caught (moved less than ``stall_distance_mm`` in
    ``stall_window_s``).

    With ``retry`` (not the paper's), the routine a clinician or a robot uses to draw a wire back out of a wrong
    branch and try again, from the controller's centerlines and the wire shape only (its last
    :class:`~nav_policy.core.observation.Observation`):

    * **progress** is the tip's arc along the path, so a tip that slips back and forth while the wire stalls
      makes none (measured: a liver tip sliding back 0.3 diameters out of the right branch while pushed, never
      seen as caught by its displacement);
    * **a retry** pulls back at ``retry_speed_mm_s`` until the tip is out of the wrong branch and
      ``retry_back_diameters`` before the bifurcation (at most ``retry_max_s``; a tip the observation places at
      a later bifurcation is still past this one), then advances again while the policy keeps turning. It
      starts when the tip is ``retry_trigger_diameters`` into the next bifurcation's wrong branch, or when
      the tip is caught within ``retry_stall_zone_diameters`` of that bifurcation (the caught tip's wire
      buckles and throws it into the other daughter faster than a pull-back stops it: measured 0.85
      diameters in 0.2 s);
    * **rotate on retract** (``retry_turn_deg_range``, as robotic catheter systems offer it): a retry also turns
      the wire by a random angle, so that the next approach in a still anatomy is not the last one again
      (:attr:`rotation_rad_s` replaces the policy's rotation while it turns);
    * **search turn on a caught tip** (``retry_stall_turn_step_deg``): a tip caught at a bifurcation while it is
      out of the wrong branch points the right way but catches the wall, and in a still anatomy the policy
      brings it back to the same roll, so the same approach sticks again (measured: liver T5 and heart T1
      timeouts of the shipped policy, 4 to 12 retries each, all at one bifurcation with omega near -0.8); each
      such retry turns the wire a growing, alternating step further from the roll that stuck;
    * **search on every retry** (``retry_search_every_retry``, with the step above): the retries out of a wrong
      branch turn and count too, for the loop in which every re-advance enters the wrong branch with the tip
      turned away from it (measured: liver T2 and T4 of the shipped policy, up to 20 identical retries at the
      bifurcation whose daughters diverge by 116 degrees);
    * **short retry of a tip caught deep in the right branch** (``retry_short_from_diameters``): a tip caught
      well past the bifurcation, out of its wrong branch, has chosen the branch and catches the wall of the
      branch's own bend; it is drawn back ``retry_short_back_diameters`` (still in the branch) and not out of the
      bifurcation, which brought it to the same catch again 1.7 to 2.2 s later (measured: liver T5
      timeouts of ``retry-search-all``, four to seven catches each, most 0.7 to 1 diameter into the right branch);
    * **transit speed** (``transit_before_diameters``): away from bifurcations (more than that many diameters
      before the next one on the path, or past the last one) the wire advances at the top of the speed range,
      and each bifurcation's region starts with a fresh random speed (measured: timeouts of beating validation
      hearts still retrying when the time limit ran out, 72-83 % of it spent advancing at the random speed);
    * **a pull-back elsewhere** draws back the whole length inserted since the tip last made
      ``stall_distance_mm`` of progress (at least ``retract_s``), where the paper's driver leaves a quarter of
      every stalled push in the shaft.
    """

    def __init__(self, config: DriverConfig, dt_s: float) -> None:
        self.config, self.dt_s = config, dt_s
        self._window = max(1, int(round(config.stall_window_s / dt_s)))

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self.speed_mm_s = float(rng.uniform(*self.config.insertion_mm_s_range))
        self._tips: list = []               # tip positions (paper) or path arcs (retry) over the stall window
        self._retract_left_s = 0.0
        self._retry_left_s = 0.0
        self._retry_junction = 0            # retry: the bifurcation it draws the tip back out of
        self._retry_back_to = None          # short retry: back to this many diameters past it (None: full retry)
        self.retries = 0
        self._progress_mm = -math.inf       # retry: path arc of the tip's last progress
        self._pushed_mm = 0.0               # retry: length inserted (net) since then
        self._turn_left_rad = 0.0           # rotate on retract: signed turn still to make
        self._search_junction = None        # search turn: the bifurcation of the caught-tip retries counted
        self._search_count = 0              # search turn: caught-tip retries there so far
        self._search_sign = 0.0             # search turn: sign of the first turn (drawn at the first one)
        self._in_transit = False            # transit speed: the tip was in transit at the last step
        #: the driver's rotation (rad/s) for the step just commanded, replacing the policy's; None: the policy's
        self.rotation_rad_s: float | None = None

    def command(self, tip_mm: np.ndarray, observation=None) -> float:
        """Insertion speed (mm/s) for the next step, given the current tip position (mm) and, for ``retry``,
        the controller's last observation."""
        cfg = self.config
        if self._rng.random() < cfg.speed_change_rate_hz * self.dt_s:
            self.speed_mm_s = float(self._rng.uniform(*cfg.insertion_mm_s_range))
        if not cfg.retry:
            return self._paper_command(np.array(tip_mm, float))     # a copy: the window keeps it
        if observation is None:
            raise ValueError('the retrying driver needs the controller\'s observation')
        v = self._retry_command(observation)
        self.rotation_rad_s = self._turn_step() if self._turn_left_rad != 0.0 else None
        self._pushed_mm += v * self.dt_s
        return v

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
        if progress(self._tips[0], self._tips[-1]) >= self.config.stall_distance_mm:
            return False
        self._tips.clear()
        return True

    def _paper_command(self, tip_mm: np.ndarray) -> float:
        if self._pulling_back():
            return -self.speed_mm_s
        if self._stalled(tip_mm, lambda a, b: np.linalg.norm(b - a)):
            self._retract_left_s = self.config.retract_s
        return self.speed_mm_s

    def _start_retry(self, ob) -> float:
        """Starts a retry at ``ob``'s next bifurcation; a tip out of its wrong branch there is a caught one (the
        wrong-branch trigger needs ``retry_trigger_diameters`` > 0 into it). The search turn counts the caught
        ones, or with ``retry_search_every_retry`` all of them."""
        cfg = self.config
        self._retry_left_s = cfg.retry_max_s
        self._retry_junction = ob.next_junction
        caught = ob.wrong_branch_diameters == 0.0
        deep = caught and ob.past_junction_diameters >= cfg.retry_short_from_diameters
        self._retry_back_to = ob.past_junction_diameters - cfg.retry_short_back_diameters if deep else None
        self._retract_left_s = 0.0
        self._tips.clear()
        self.retries += 1
        searched = caught or cfg.retry_search_every_retry
        if searched and cfg.retry_stall_turn_step_deg > 0.0:
            if ob.next_junction != self._search_junction:
                self._search_junction, self._search_count = ob.next_junction, 0
            self._search_count += 1
            if self._search_sign == 0.0:    # drawn here, so the other drivers' random streams stay as they were
                self._search_sign = 1.0 if self._rng.random() < 0.5 else -1.0
            k = self._search_count      # the k-th turn: k steps, alternating, so the rolls tried are +a, -a, +2a, ...
            sign = self._search_sign * (1.0 if k % 2 else -1.0)
            self._turn_left_rad = sign * k * math.radians(cfg.retry_stall_turn_step_deg)
        elif cfg.retry_turn_deg_range[1] > 0.0:
            lo, hi = cfg.retry_turn_deg_range
            sign = 1.0 if self._rng.random() < 0.5 else -1.0
            self._turn_left_rad = sign * math.radians(float(self._rng.uniform(lo, hi)))
        return -cfg.retry_speed_mm_s

    def _back_before(self, ob, junction: int) -> bool:
        """Whether the tip is back out of bifurcation ``junction`` (index along the path): out of its wrong branch
        and ``retry_back_diameters`` before it (a short retry: ``retry_short_back_diameters`` before where it was
        caught), or before an earlier one. A tip that the observation places at
        a later bifurcation is not back: it is still past this one (measured: a heart tip stuck 0.7 diameters
        into the right branch flickers between the two bifurcations; taken for back, the retry stopped at once
        and the wire went on into the wrong branch)."""
        if ob.next_junction != junction:
            return ob.next_junction < junction
        back_to = -self.config.retry_back_diameters if self._retry_back_to is None else self._retry_back_to
        return ob.wrong_branch_diameters == 0.0 and not ob.past_junction_diameters > back_to

    def _turn_step(self) -> float:
        """Rotation (rad/s) of this step of the turn on retract; counts the turn down."""
        step = math.copysign(min(self.config.retry_turn_rad_s * self.dt_s, abs(self._turn_left_rad)),
                             self._turn_left_rad)
        self._turn_left_rad -= step
        if abs(self._turn_left_rad) < 1e-12:
            self._turn_left_rad = 0.0
        return step / self.dt_s

    def _retry_command(self, ob) -> float:
        v = self._retry_speed(ob)
        return v if math.isinf(self.config.transit_before_diameters) else self._transit_speed(ob, v)

    def _transit_speed(self, ob, v: float) -> float:
        """Transit speed (``transit_before_diameters``): an advance (``v`` > 0, the random speed) in transit goes
        at the range's top; entering a bifurcation's region draws a fresh random speed."""
        cfg = self.config
        transit = not (ob.past_junction_diameters >= -cfg.transit_before_diameters)     # NaN: none left
        if self._in_transit and not transit:
            self.speed_mm_s = float(self._rng.uniform(*cfg.insertion_mm_s_range))
        self._in_transit = transit
        if v <= 0.0:
            return v                        # a retry, a pull-back or a hold: as without transit speed
        return cfg.insertion_mm_s_range[1] if transit else self.speed_mm_s

    def _retry_speed(self, ob) -> float:
        cfg = self.config
        s = ob.s_tip_mm
        if s >= self._progress_mm + cfg.stall_distance_mm:
            self._progress_mm, self._pushed_mm = s, 0.0
        if self._retry_left_s > 0.0:
            back = self._back_before(ob, self._retry_junction)
            self._retry_left_s = 0.0 if back else self._retry_left_s - self.dt_s
            if self._retry_left_s > 0.0:
                return -cfg.retry_speed_mm_s
        if self._turn_left_rad != 0.0:
            return 0.0                      # out of the wrong branch: held still until the turn is done
        if ob.wrong_branch_diameters >= cfg.retry_trigger_diameters:
            return self._start_retry(ob)
        if self._pulling_back():
            return -self.speed_mm_s
        if self._stalled(s, lambda a, b: b - a):
            lo, hi = cfg.retry_stall_zone_diameters
            if lo <= ob.past_junction_diameters <= hi:
                return self._start_retry(ob)
            self._retract_left_s = max(cfg.retract_s, self._pushed_mm / self.speed_mm_s)
        return self.speed_mm_s


#: the insertion drivers by name (``--driver`` of ``gwnav policy train|eval|table``)
DRIVERS = ('paper', 'retry', 'retry-turn', 'retry-search', 'retry-search-all', 'retry-search-short',
           'retry-search-short-transit')
#: the turn of ``retry-turn`` on each retry (degrees, random sign): the first range written down, not tuned
RETRY_TURN_DEG_RANGE = (90.0, 180.0)
#: the search step of ``retry-search`` and ``retry-search-all`` (degrees): chosen on the validation trees (static,
#: ``retry-search``: 15: 73 of 80, as ``retry``; 30: 65)
RETRY_SEARCH_STEP_DEG = 15.0
#: the short retry of ``retry-search-short`` (diameters past the bifurcation from which a caught tip's retry is
#: short, and how far back it draws the tip): chosen on the validation trees (README of nav_policy)
RETRY_SHORT_FROM_DIAMETERS = 0.5
RETRY_SHORT_BACK_DIAMETERS = 0.3
#: the transit speed of ``retry-search-short-transit`` (diameters before the next bifurcation from which the wire
#: is in transit): the first value written down, screened and validated on the validation trees (README of
#: nav_policy, 2026-12-24)
TRANSIT_BEFORE_DIAMETERS = 2.0

#: the search drivers: (search on every retry, short retry, transit speed)
_SEARCH_DRIVERS = {'retry-search': (False, False, False), 'retry-search-all': (True, False, False),
                   'retry-search-short': (True, True, False), 'retry-search-short-transit': (True, True, True)}


def driver_config(name: str) -> DriverConfig:
    """:class:`DriverConfig` of a driver named in :data:`DRIVERS`; ValueError otherwise."""
    if name not in DRIVERS:
        raise ValueError(f'unknown driver {name!r}; choose from {DRIVERS}')
    if name == 'retry-turn':
        return DriverConfig(retry=True, retry_turn_deg_range=RETRY_TURN_DEG_RANGE)
    if name in _SEARCH_DRIVERS:
        every, short, transit = _SEARCH_DRIVERS[name]
        return DriverConfig(retry=True, retry_stall_turn_step_deg=RETRY_SEARCH_STEP_DEG,
                            retry_search_every_retry=every,
                            retry_short_from_diameters=RETRY_SHORT_FROM_DIAMETERS if short else math.inf,
                            retry_short_back_diameters=RETRY_SHORT_BACK_DIAMETERS,
                            transit_before_diameters=TRANSIT_BEFORE_DIAMETERS if transit else math.inf)
    return DriverConfig(retry=name == 'retry')


#: ``--driver``'s help text (``gwnav policy train|eval|table``, ``scripts/heldout_eval.py``)
DRIVER_HELP = ("insertion driver: 'paper' (random variable speed, short pull-back when caught; the paper's "
               "protocol), 'retry' (also draws the wire back out of a wrong branch and from a tip caught at a "
               "bifurcation, then advances again), 'retry-turn' (the same, and each retry turns the wire by "
               f"{RETRY_TURN_DEG_RANGE[0]:g}-{RETRY_TURN_DEG_RANGE[1]:g} degrees while it pulls back: rotate on "
               "retract), 'retry-search' (the same as 'retry', and the k-th retry of a tip caught at one "
               f"bifurcation turns the wire k x {RETRY_SEARCH_STEP_DEG:g} degrees, alternating: a search of the "
               "rolls around the one that stuck), 'retry-search-all' (the same search on every retry at a "
               "bifurcation, those out of a wrong branch too), 'retry-search-short' (the same, and a tip caught "
               f"{RETRY_SHORT_FROM_DIAMETERS:g} diameters or more into the right branch is drawn back "
               f"{RETRY_SHORT_BACK_DIAMETERS:g} diameters, not out of the bifurcation) or "
               "'retry-search-short-transit' (the same, and the wire advances at the top of the speed range "
               f"where the tip is more than {TRANSIT_BEFORE_DIAMETERS:g} diameters before the next bifurcation "
               "or past the last one: transit speed) "
               "(nav_policy.core.driver.InsertionDriver) "
               "(default: %(default)s)")
