"""Several policies as one controller: the mean of their actions.

Seeds of one training recipe differ tree by tree (nav_policy README, "Seeds of the shipped recipe"); averaging
their deterministic actions is the plain way to use several of them at once. Named in ``load_policy`` (and so
in ``gwnav policy eval|table --policy`` and the node's ``policy`` parameter) as ``A.zip+B.zip+...``; a member
may be anything ``load_policy`` takes but another ensemble.
"""
from __future__ import annotations

import numpy as np

from .controller import policy_action

#: joins the members' specs in one policy spec: ``A.zip+B.zip+rule:-0.15``
ENSEMBLE_SEPARATOR = '+'


def is_ensemble_spec(text: str) -> bool:
    return ENSEMBLE_SEPARATOR in text


def split_ensemble_spec(text: str) -> list[str]:
    """``'a.zip+b.zip'`` -> ``['a.zip', 'b.zip']``; ValueError on an empty member or fewer than two."""
    members = [m.strip() for m in text.split(ENSEMBLE_SEPARATOR)]
    if len(members) < 2 or any(not m for m in members):
        raise ValueError(f"an ensemble is two or more policies joined by '{ENSEMBLE_SEPARATOR}', got {text!r}")
    return members


class PolicyEnsemble:
    """The mean action of ``members`` (SB3 models, via ``predict``, or callables ``obs -> action``).

    Each member's action is its own (deterministic when asked), in [-1, 1]; the mean of actions in [-1, 1] is in
    [-1, 1] again (the clip only absorbs rounding), so nothing is rescaled. It has SB3's ``predict`` signature,
    so it goes wherever a policy goes (the env's evaluation, ``NavigationController``)."""

    def __init__(self, members: list) -> None:
        if len(members) < 2:
            raise ValueError(f'an ensemble needs two or more policies, got {len(members)}')
        self.members = list(members)

    def actions(self, obs, deterministic: bool = True) -> np.ndarray:
        """Every member's action for ``obs``: (M, action_dim); ValueError when their shapes differ or one is
        not finite."""
        acts = [np.asarray(policy_action(m, obs, deterministic), dtype=np.float64).reshape(-1)
                for m in self.members]
        shapes = {a.shape for a in acts}
        if len(shapes) != 1:
            raise ValueError(f'ensemble members give actions of different shapes: {sorted(shapes)}')
        stacked = np.stack(acts)
        if not np.all(np.isfinite(stacked)):
            raise ValueError(f'an ensemble member gave a non-finite action: {stacked.tolist()}')
        return stacked

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3's signature: (mean action as float32 (action_dim,), None)."""
        mean = self.actions(observation, deterministic).mean(axis=0)
        return np.clip(mean, -1.0, 1.0).astype(np.float32), None
