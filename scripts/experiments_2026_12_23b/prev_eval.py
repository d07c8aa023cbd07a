"""A stall up to EXT diameters past the previous bifurcation (beyond the stall zone, where the driver only pulls
back) starts a short retry with the search turn at that bifurcation (a prototype, not in the driver).
python prev_eval.py EXT_DIAMETERS CONDITION CELLS [IDX,...|-]"""
import math
import sys

import numpy as np
from common import parse_idx, run_cells

import nav_policy.core.env as env_mod
from nav_policy.core.driver import InsertionDriver
from nav_policy.core.env import EnvConfig, GuidewireNavEnv

EXT = float(sys.argv[1])


class PreviousJunctionDriver(InsertionDriver):
    path = None           # the observation builder's PathPolyline, set by the patched step

    def reset(self, rng):
        super().reset(rng)
        self.previous_retries = 0

    def _start_previous_retry(self, k, past):
        cfg = self.config
        self._retry_left_s, self._retry_junction = cfg.retry_max_s, k
        self._retry_back_to = past - cfg.retry_short_back_diameters
        self._retract_left_s = 0.0
        self._tips.clear()
        self.retries += 1
        self.previous_retries += 1
        if k != self._search_junction:
            self._search_junction, self._search_count = k, 0
        self._search_count += 1
        if self._search_sign == 0.0:
            self._search_sign = 1.0 if self._rng.random() < 0.5 else -1.0
        n = self._search_count
        sign = self._search_sign * (1.0 if n % 2 else -1.0)
        self._turn_left_rad = sign * n * math.radians(cfg.retry_stall_turn_step_deg)
        return -cfg.retry_speed_mm_s

    def _retry_command(self, ob):          # InsertionDriver._retry_command with the branch marked NEW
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
            return 0.0
        if ob.wrong_branch_diameters >= cfg.retry_trigger_diameters:
            return self._start_retry(ob)
        if self._pulling_back():
            return -self.speed_mm_s
        if self._stalled(s, lambda a, b: b - a):
            lo, hi = cfg.retry_stall_zone_diameters
            if lo <= ob.past_junction_diameters <= hi:
                return self._start_retry(ob)
            k = ob.next_junction - 1                                                       # NEW
            if k >= 0 and self.path is not None:
                past = (s - self.path.junction_arc_mm[k]) / self.path.junctions[k].diameter_mm
                if hi < past <= EXT:
                    return self._start_previous_retry(k, past)
            self._retract_left_s = max(cfg.retract_s, self._pushed_mm / self.speed_mm_s)
        return self.speed_mm_s


env_mod.InsertionDriver = PreviousJunctionDriver
plain_step = GuidewireNavEnv.step


def step(self, action):
    self._driver.path = self._obs.path
    return plain_step(self, action)


GuidewireNavEnv.step = step
counts = []
run_cells(EnvConfig.with_driver('retry-search-short'), sys.argv[2], sys.argv[3],
          parse_idx(sys.argv[4] if len(sys.argv) > 4 else None), ext_diameters=EXT,
          per_episode=lambda env: counts.append(env._driver.previous_retries))
print(f'previous-bifurcation retries per episode {np.mean(counts):.2f}')
