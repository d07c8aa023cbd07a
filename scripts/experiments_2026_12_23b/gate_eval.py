"""Motion-gated insertion (a prototype, not in the driver): hold the advance while the tip is within ZONE of the
next bifurcation and that bifurcation (on the controller's centerlines) moves faster than FRAC of its fastest
speed in the last MAX_WINDOW_S and than FLOOR_MM_S, at most MAX_HOLD_S per bifurcation.
python gate_eval.py gate|base CONDITION CELLS [IDX,...|-]  (base: retry-search-short unchanged)"""
import math
import sys
from collections import deque

import numpy as np
from common import parse_idx, run_cells

import nav_policy.core.env as env_mod
from nav_policy.core.driver import InsertionDriver
from nav_policy.core.env import EnvConfig, GuidewireNavEnv

ZONE = (-1.0, 0.5)        # diameters relative to the next bifurcation
WINDOW_S = 0.1            # the bifurcation's speed from its displacement over this window
MAX_WINDOW_S = 2.0        # its running maximum over this long
FRAC = 0.5                # hold while the speed > FRAC * running maximum ...
FLOOR_MM_S = 3.0          # ... and > this
MAX_HOLD_S = 1.5          # per bifurcation


class GatedDriver(InsertionDriver):
    path = None           # the observation builder's PathPolyline, set by the patched step

    def reset(self, rng):
        super().reset(rng)
        self._points = deque(maxlen=max(1, int(round(WINDOW_S / self.dt_s))) + 1)
        self._speeds = deque(maxlen=max(1, int(round(MAX_WINDOW_S / self.dt_s))))
        self._junction = None
        self._held = {}
        self.holds_s = 0.0

    def _speed(self, ob):
        k = ob.next_junction
        if self.path is None or k >= len(self.path.junctions):
            return 0.0, 0.0
        if k != self._junction:
            self._junction = k
            self._points.clear()
            self._speeds.clear()
        self._points.append(np.array(self.path.junction_points[k], float))
        if len(self._points) < 2:
            return 0.0, 0.0
        speed = float(np.linalg.norm(self._points[-1] - self._points[0])) / ((len(self._points) - 1) * self.dt_s)
        self._speeds.append(speed)
        return speed, max(self._speeds)

    def _retry_command(self, ob):
        v = super()._retry_command(ob)
        speed, fastest = self._speed(ob)
        past, k = ob.past_junction_diameters, ob.next_junction
        advancing = v > 0 and self._retry_left_s <= 0 and self._turn_left_rad == 0 and self._retract_left_s <= 0
        if (advancing and math.isfinite(past) and ZONE[0] <= past <= ZONE[1] and ob.wrong_branch_diameters == 0.0
                and speed > FLOOR_MM_S and speed > FRAC * fastest and self._held.get(k, 0.0) < MAX_HOLD_S):
            self._held[k] = self._held.get(k, 0.0) + self.dt_s
            self.holds_s += self.dt_s
            self._tips.clear()            # the stall watch pauses while held
            return 0.0
        return v


mode, holds = sys.argv[1], []
if mode == 'gate':
    env_mod.InsertionDriver = GatedDriver
    plain_step = GuidewireNavEnv.step

    def step(self, action):
        self._driver.path = self._obs.path
        return plain_step(self, action)

    GuidewireNavEnv.step = step
run_cells(EnvConfig.with_driver('retry-search-short'), sys.argv[2], sys.argv[3],
          parse_idx(sys.argv[4] if len(sys.argv) > 4 else None), mode=mode,
          per_episode=lambda env: holds.append(getattr(env._driver, 'holds_s', 0.0)))
print(f'mean hold per episode {np.mean(holds):.3f} s')
