"""Policies by name: the one parser of the policy-name mini-language, and the fixed Omega rule it can name.

A policy name (``gwnav policy eval|table|validate --policy``, the warm start's teacher, the node's ``policy``
parameter) is one of:

* ``rule[:THRESHOLD[,ZETA[,ZETA_RATE]]]``: the fixed :class:`OmegaRule` (defaults: threshold -0.15, no zeta gate);
* ``A+B+...``: the mean of the actions of two or more policies named so (:class:`~.ensemble.PolicyEnsemble`);
  a file whose name has a ``+`` is that file;
* anything else: an SB3 policy file (``.zip``).

:func:`parse_policy_spec` parses a name into a :class:`RuleSpec`, :class:`FileSpec` or :class:`EnsembleSpec`
(ValueError with a one-line message for a bad one); :func:`load_policy` builds the policy.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .ensemble import PolicyEnsemble
from .observation import ObservationConfig

#: the shipped policy (trained by the command in its training.json)
DEFAULT_POLICY = Path(__file__).resolve().parent.parent / 'models' / 'sac_policy.zip'

#: default omega threshold of :class:`OmegaRule` (below it the tip already bends away from the wrong branch)
OMEGA_RULE_THRESHOLD = -0.15


class OmegaRule:
    """A fixed baseline controller on the paper's Omega: turn at full speed (``rate`` of the action range) while
    ``omega > threshold`` (the tip does not yet bend away from the wrong branch), hold still otherwise.

    It uses only omega, so it shows what the rest of Omega (zeta, lambda, d_v) and learning add; on the CT
    trees it is also a check that the observation carries what a controller needs.

    ``zeta_threshold`` (None: off) adds a second reason to turn, at ``zeta_rate`` (default ``rate``):
    ``zeta_t[0] < zeta_threshold``, the distal tip tangent not yet along the path's centerline one diameter
    ahead. Within a diameter of a bifurcation that centerline lies in the branch towards the target, so the
    gated rule keeps turning until the tip points into that branch, not only away from the wrong one (omega
    says nothing about the right branch where the two daughters are not opposite around the parent; nav_policy
    README, "Junction by junction")."""

    def __init__(self, threshold: float = OMEGA_RULE_THRESHOLD, rate: float = 1.0,
                 observation: ObservationConfig = ObservationConfig(), zeta_threshold: float | None = None,
                 zeta_rate: float | None = None) -> None:
        if not (math.isfinite(threshold) and -1.0 <= threshold <= 1.0):
            raise ValueError(f'rule threshold must be in [-1, 1], got {threshold}')
        if not (math.isfinite(rate) and -1.0 <= rate <= 1.0 and rate != 0.0):
            raise ValueError(f'rule rate must be in [-1, 1] and not 0, got {rate}')
        if zeta_threshold is not None and not (math.isfinite(zeta_threshold) and -1.0 <= zeta_threshold <= 1.0):
            raise ValueError(f'rule zeta threshold must be in [-1, 1], got {zeta_threshold}')
        if zeta_rate is not None and not (math.isfinite(zeta_rate) and -1.0 <= zeta_rate <= 1.0 and zeta_rate != 0.0):
            raise ValueError(f'rule zeta rate must be in [-1, 1] and not 0, got {zeta_rate}')
        self.threshold, self.rate = float(threshold), float(rate)
        self.zeta_threshold = None if zeta_threshold is None else float(zeta_threshold)
        self.zeta_rate = self.rate if zeta_rate is None else float(zeta_rate)
        names = observation.names()
        self.omega_index, self.zeta_index = names.index('omega'), names.index('zeta_t[0]')

    def __call__(self, obs) -> np.ndarray:
        o = np.asarray(obs, float).reshape(1, -1)
        return self.batch_actions(o)[0].astype(np.float32)

    def batch_actions(self, obs):
        """The rule's actions (B, 1) for observations (B, n): a numpy array or a torch tensor, same kind and
        dtype out (the warm start's regularisation evaluates it on replay batches)."""
        towards_wrong = (obs[:, self.omega_index] > self.threshold)[:, None]
        action = towards_wrong * self.rate
        if self.zeta_threshold is not None:
            off_path = (obs[:, self.zeta_index] < self.zeta_threshold)[:, None]
            action = action + (off_path & ~towards_wrong) * self.zeta_rate
        if isinstance(obs, np.ndarray):
            return action.astype(obs.dtype)
        return action.to(obs.dtype)    # a torch tensor

    def spec(self) -> str:
        """The ``rule:THRESHOLD[,ZETA[,ZETA_RATE]]`` text that builds this rule (``load_policy``,
        ``--warm-start-rule``); those build rules turning at full speed (``rate`` 1)."""
        text = f'rule:{self.threshold:g}'
        if self.zeta_threshold is not None:
            text += f',{self.zeta_threshold:g}' + ('' if self.zeta_rate == self.rate else f',{self.zeta_rate:g}')
        return text


#: the text that names an :class:`OmegaRule` instead of a policy file: ``rule[:THRESHOLD[,ZETA[,ZETA_RATE]]]``
RULE_PREFIX = 'rule'
#: joins the members of an ensemble in one policy name: ``A.zip+B.zip+rule:-0.15``
ENSEMBLE_SEPARATOR = '+'
_RULE_SYNTAX = 'rule[:THRESHOLD[,ZETA[,ZETA_RATE]]]'


@dataclass(frozen=True)
class RuleSpec:
    threshold: float = OMEGA_RULE_THRESHOLD
    zeta_threshold: float | None = None
    zeta_rate: float | None = None

    def build(self) -> OmegaRule:
        return OmegaRule(self.threshold, zeta_threshold=self.zeta_threshold, zeta_rate=self.zeta_rate)


@dataclass(frozen=True)
class FileSpec:
    path: str


@dataclass(frozen=True)
class EnsembleSpec:
    members: tuple[RuleSpec | FileSpec, ...]


def parse_policy_spec(text: str, is_file=os.path.isfile) -> RuleSpec | FileSpec | EnsembleSpec:
    """The policy name ``text`` parsed (the module's docstring); ValueError, one line, for a bad one. The rule's
    numbers are checked as :class:`OmegaRule` checks them. ``is_file(text)``: whether ``text`` is a file (a file
    whose name has a '+' is that file, not an ensemble)."""
    text = text.strip()
    if ENSEMBLE_SEPARATOR in text and not is_file(text):
        members = [m.strip() for m in text.split(ENSEMBLE_SEPARATOR)]
        if len(members) < 2 or any(not m for m in members):
            raise ValueError(f"an ensemble is two or more policies joined by '{ENSEMBLE_SEPARATOR}', got {text!r}")
        return EnsembleSpec(tuple(parse_policy_spec(m, is_file=lambda _: True) for m in members))
    if text == RULE_PREFIX or text.startswith(RULE_PREFIX + ':'):
        numbers = text[len(RULE_PREFIX) + 1:]
        try:
            values = [float(p) for p in numbers.split(',')] if numbers else []
        except ValueError:
            raise ValueError(f'a rule is {_RULE_SYNTAX} with numbers, got {numbers!r}') from None
        if len(values) > 3:
            raise ValueError(f'a rule is {_RULE_SYNTAX}, got {len(values)} numbers in {numbers!r}')
        spec = RuleSpec(values[0] if values else OMEGA_RULE_THRESHOLD,
                        values[1] if len(values) >= 2 else None, values[2] if len(values) == 3 else None)
        spec.build()                # its numbers checked here: one-line ValueError
        return spec
    if not text:
        raise ValueError('empty policy name: a policy file, rule[:...] or A+B')
    return FileSpec(text)


def load_policy(text: str):
    """The policy named ``text``: an :class:`OmegaRule`, a :class:`~.ensemble.PolicyEnsemble`, or an SB3 model on
    the CPU (one torch thread); FileNotFoundError for a missing file, ValueError for a bad name."""
    return _build(parse_policy_spec(text))


def _build(spec):
    if isinstance(spec, EnsembleSpec):
        return PolicyEnsemble([_build(m) for m in spec.members])
    if isinstance(spec, RuleSpec):
        return spec.build()
    p = Path(spec.path)
    if not p.is_file():
        raise FileNotFoundError(f'policy file not found: {p}')
    import torch
    from stable_baselines3 import SAC
    torch.set_num_threads(1)
    return SAC.load(str(p), device='cpu')


def is_rule_spec(text: str) -> bool:
    """Whether ``text`` names an Omega rule (not checking its numbers)."""
    return text == RULE_PREFIX or text.startswith(RULE_PREFIX + ':')


def rule_from_spec(text: str) -> OmegaRule:
    """``rule[:THRESHOLD[,ZETA[,ZETA_RATE]]]`` -> :class:`OmegaRule` (the warm start's teacher); ValueError for
    anything else."""
    spec = parse_policy_spec(text, is_file=lambda _: True)
    if not isinstance(spec, RuleSpec):
        raise ValueError(f'a rule is {_RULE_SYNTAX}, got {text!r}')
    return spec.build()


def parse_rule(numbers: str) -> OmegaRule:
    """``THRESHOLD[,ZETA[,ZETA_RATE]]`` (the part after ``rule:``; empty: the defaults) -> :class:`OmegaRule`."""
    return rule_from_spec(f'{RULE_PREFIX}:{numbers}')


def split_ensemble_spec(text: str) -> list[str]:
    """``'a.zip+b.zip'`` -> ``['a.zip', 'b.zip']``; ValueError on an empty member or fewer than two."""
    members = [m.strip() for m in text.split(ENSEMBLE_SEPARATOR)]
    parse_policy_spec(text, is_file=lambda _: False)
    if len(members) < 2:
        raise ValueError(f"an ensemble is two or more policies joined by '{ENSEMBLE_SEPARATOR}', got {text!r}")
    return members


#: attribute of a saved SB3 model holding its learned-insertion interface (a dict; core.learned_training sets it)
LEARNED_INTERFACE_ATTRIBUTE = 'gwnav_learned_insertion'


def policy_interface(policy):
    """The :class:`~.learned_insertion.LearnedInsertion` a policy was trained with, or None for a rotation-only
    policy (the paper's interface: an insertion driver advances the wire). An ensemble's members must agree.
    ValueError for a two-action model without its interface, or an unknown action size."""
    from .learned_insertion import LearnedInsertion
    if isinstance(policy, PolicyEnsemble):
        kinds = {repr(policy_interface(m)) for m in policy.members}
        if len(kinds) != 1:
            raise ValueError('an ensemble mixes policies of different action interfaces')
        return policy_interface(policy.members[0])
    space = getattr(policy, 'action_space', None)
    if space is None:
        return None                               # a rule: rotation only
    if space.shape == (1,):
        return None
    if space.shape != (2,):
        raise ValueError(f'a policy with {space.shape} actions: expected 1 (rotation) or 2 (insertion, rotation)')
    data = getattr(policy, LEARNED_INTERFACE_ATTRIBUTE, None)
    if data is None:
        raise ValueError('a two-action policy without its learned-insertion interface (not made by gwnav policy '
                         'learn)')
    return LearnedInsertion.from_dict(dict(data))


def env_config_for(policy, driver: str | None = None):
    """The :class:`~.env.EnvConfig` ``policy`` acts in: its learned interface, or the insertion driver ``driver``
    (default: the default driver) for a rotation-only policy."""
    from .driver import DEFAULT_DRIVER
    from .env import EnvConfig
    learned = policy_interface(policy)
    if learned is not None:
        return EnvConfig(learned=learned)
    return EnvConfig.with_driver(driver or DEFAULT_DRIVER)
