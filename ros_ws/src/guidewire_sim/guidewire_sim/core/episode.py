"""Episode outcome, the same definition everywhere (ARCHITECTURE.md "Episode outcome").

Success: the tip comes within the vessel radius of the target point while inside the target's branch.
Failure: the tip goes more than one vessel diameter past a bifurcation into a branch that is not on the
path to the target, or the wire leaves the vessel. Timeout: neither within a time limit derived from the
path length and the insertion speed.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from .anatomy import VesselTree, _closest_on_polyline


class Outcome(str, Enum):
    RUNNING = 'running'
    SUCCESS = 'success'
    FAILURE = 'failure'
    TIMEOUT = 'timeout'


def path_length_mm(tree: VesselTree, target: str) -> float:
    """Centerline length from the insertion point to a target along its branch path."""
    path = tree.target_path(target)
    total = 0.0
    for pos, bid in enumerate(path):
        b = tree.branch(bid)
        s = b.arc_length
        if pos == 0:
            k, t, _, _ = _closest_on_polyline(b.points, tree.insertion.point)
        else:
            k, t = 0, 0.0
        s_in = s[k] + t * (s[k + 1] - s[k])
        if pos + 1 < len(path):
            j = tree.junction_of(path[pos + 1])
            s_out = s[j.index] + j.t * (s[j.index + 1] - s[j.index])
        else:
            k2, t2, _, _ = _closest_on_polyline(b.points, tree.target(target).point)
            s_out = s[k2] + t2 * (s[k2 + 1] - s[k2])
        total += max(0.0, s_out - s_in)
    return float(total)


def time_limit_s(tree: VesselTree, target: str, insertion_mm_s: float, factor: float = 2.0,
                 margin_s: float = 2.0) -> float:
    """Time limit of an episode: ``factor`` times the time to push the wire along the path, plus a margin."""
    return factor * path_length_mm(tree, target) / max(insertion_mm_s, 1e-6) + margin_s


@dataclass
class EpisodeJudge:
    """Decides the outcome from the tip position in the *current* (moved) tree."""

    target: str
    time_limit_s: float

    def outcome(self, tree_now: VesselTree, tip_mm: np.ndarray, time_s: float,
                out_of_vessel: bool = False) -> Outcome:
        if out_of_vessel:
            return Outcome.FAILURE
        tgt = tree_now.target(self.target)
        path = tree_now.target_path(self.target)
        cp = tree_now.closest(tip_mm)
        radius_t = tree_now.closest(tgt.point, branches=[tgt.branch]).radius_mm
        if cp.branch == tgt.branch and np.linalg.norm(tip_mm - tgt.point) <= radius_t:
            return Outcome.SUCCESS
        b = tree_now.branch(cp.branch)
        s = b.arc_length
        s_tip = s[cp.index] + cp.t * (s[cp.index + 1] - s[cp.index])
        if cp.branch not in path:
            # a wrong branch (or a descendant of one): fail once more than a diameter into it
            if s_tip > 2.0 * cp.radius_mm or tree_now.branch(cp.branch).parent not in path:
                return Outcome.FAILURE
        else:
            pos = path.index(cp.branch)
            if pos + 1 < len(path):
                j = tree_now.junction_of(path[pos + 1])
                s_j = s[j.index] + j.t * (s[j.index + 1] - s[j.index])
                # went on along this branch past the junction the path leaves it at
                if s_tip - s_j > 2.0 * cp.radius_mm and s_j < s[-1] - 1e-6:
                    return Outcome.FAILURE
        if time_s > self.time_limit_s:
            return Outcome.TIMEOUT
        return Outcome.RUNNING
