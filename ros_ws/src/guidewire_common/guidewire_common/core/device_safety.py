"""The device's safety layer: what every robot driver on ``guidewire_controller/commands`` applies, simulated or
real (``guidewire_sim_node`` runs it; a real driver must behave the same). It never chooses a branch: it only
validates commands, stops the wire when commands stop, and backs off when the wire is pushed too hard.

- **Validation**: a command is two finite numbers within the device's speed limits; anything else is rejected
  (the caller warns, throttled) and the last valid command stays in force only until the watchdog trips.
- **Watchdog**: no valid command for more than ``command_timeout_s`` (of the device's clock): zero velocity from the
  first step after the timeout (within one step), state ``watchdog`` until a new command arrives.
- **Force limit**: a proximal push force above ``max_push_force_n``: insertion stops, the wire retracts
  ``retract_mm`` at ``retract_speed_mm_s`` (no rotation), then the device holds (zero velocity) until the next
  command arrives after the retraction, and follows commands again.

Units: mm, mm/s, rad/s, N, s (the node converts the SI command message).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

STATES = ('ok', 'watchdog', 'force_limit', 'hold')


@dataclass(frozen=True)
class SafetyConfig:
    command_timeout_s: float = 0.5
    max_insertion_mm_s: float = 50.0       #: |insertion speed| the device accepts
    max_rotation_rad_s: float = 4.0 * math.pi
    #: 0 = no force limit. Free navigation stays below ~0.3 N, but the policy's insertion driver pushes a caught
    #: tip beyond 1 N in the heart (a 1 N limit tripped in 5 of 20 beating-heart episodes and cost the
    #: target T4 all of its 5): the default sits just below the simulated drive's own 2 N stall force
    max_push_force_n: float = 1.9
    retract_mm: float = 2.0
    retract_speed_mm_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ('command_timeout_s', 'max_insertion_mm_s', 'max_rotation_rad_s', 'retract_mm',
                     'retract_speed_mm_s', 'max_push_force_n'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'SafetyConfig.{name} must be finite and >= 0, got {v}')
        if self.max_push_force_n > 0 and self.retract_speed_mm_s <= 0:
            raise ValueError('SafetyConfig.retract_speed_mm_s must be > 0 with a force limit')


@dataclass(frozen=True)
class SafeCommand:
    insertion_mm_s: float
    rotation_rad_s: float
    state: str                 #: one of STATES
    reason: str = ''


class DeviceSafety:
    """Feed it valid commands (:meth:`accept`) and ask each step what to apply (:meth:`apply`)."""

    def __init__(self, config: SafetyConfig = SafetyConfig()) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self._command = (0.0, 0.0)
        self._command_time_s = -math.inf
        self._retract_until_s: float | None = None
        self._hold_since_s: float | None = None
        self.state = 'watchdog'

    def release(self) -> None:
        """End a force-limit retraction or hold (the wire was reset to the insertion point)."""
        self._retract_until_s = None
        self._hold_since_s = None

    def validate(self, insertion_mm_s: float, rotation_rad_s: float) -> tuple[float, float]:
        """The command if the device can take it; ValueError with the reason otherwise."""
        v, w = float(insertion_mm_s), float(rotation_rad_s)
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f'non-finite command [{v}, {w}]')
        c = self.config
        if abs(v) > c.max_insertion_mm_s:
            raise ValueError(f'insertion {v:.1f} mm/s beyond the device limit {c.max_insertion_mm_s:.1f} mm/s')
        if abs(w) > c.max_rotation_rad_s:
            raise ValueError(f'rotation {w:.2f} rad/s beyond the device limit {c.max_rotation_rad_s:.2f} rad/s')
        return v, w

    def accept(self, t_s: float, insertion_mm_s: float, rotation_rad_s: float) -> None:
        """A new command at device time ``t_s`` (validated: ValueError if not valid)."""
        self._command = self.validate(insertion_mm_s, rotation_rad_s)
        self._command_time_s = float(t_s)

    def apply(self, t_s: float, proximal_force_n: float) -> SafeCommand:
        """What the device applies this step."""
        c = self.config
        if self._retract_until_s is not None:
            if t_s < self._retract_until_s:
                return self._set(-c.retract_speed_mm_s, 0.0, 'force_limit', 'retracting after the force limit')
            self._retract_until_s = None
            self._hold_since_s = t_s
        if self._hold_since_s is not None:
            if self._command_time_s <= self._hold_since_s:
                return self._set(0.0, 0.0, 'hold', 'holding after a force-limit retraction until a new command')
            self._hold_since_s = None
        if t_s - self._command_time_s > c.command_timeout_s:
            return self._set(0.0, 0.0, 'watchdog', f'no command for more than {c.command_timeout_s:g} s')
        v, w = self._command
        if c.max_push_force_n > 0 and math.isfinite(proximal_force_n) and proximal_force_n > c.max_push_force_n \
                and v > 0:
            self._retract_until_s = t_s + c.retract_mm / c.retract_speed_mm_s
            return self._set(-c.retract_speed_mm_s, 0.0, 'force_limit',
                             f'push force {proximal_force_n:.2f} N above {c.max_push_force_n:.2f} N')
        return self._set(v, w, 'ok')

    def _set(self, v: float, w: float, state: str, reason: str = '') -> SafeCommand:
        self.state = state
        return SafeCommand(v, w, state, reason)
