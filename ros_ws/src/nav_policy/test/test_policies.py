"""The policy-name mini-language (nav_policy.core.policies): one parser for ``rule:T,Z,R``, ``A+B`` and files."""
import math

import pytest

from nav_policy.core.ensemble import PolicyEnsemble
from nav_policy.core.policies import (
    DEFAULT_POLICY,
    EnsembleSpec,
    FileSpec,
    OmegaRule,
    RuleSpec,
    load_policy,
    parse_policy_spec,
    rule_from_spec,
)


@pytest.mark.unit
@pytest.mark.parametrize('text, want', [
    ('rule', RuleSpec()),
    ('rule:', RuleSpec()),
    ('rule:-0.3', RuleSpec(-0.3)),
    ('rule:-0.15,0.2', RuleSpec(-0.15, 0.2)),
    ('rule:-0.15,0.2,0.25', RuleSpec(-0.15, 0.2, 0.25)),
    (' rule:-0.5 ', RuleSpec(-0.5)),
    ('a.zip', FileSpec('a.zip')),
    ('rules.zip', FileSpec('rules.zip')),
    ('a.zip+rule:-0.5', EnsembleSpec((FileSpec('a.zip'), RuleSpec(-0.5)))),
    ('rule + rule:-0.5 + b.zip', EnsembleSpec((RuleSpec(), RuleSpec(-0.5), FileSpec('b.zip')))),
])
def test_policy_names_parse(text, want):
    assert parse_policy_spec(text, is_file=lambda _: False) == want


@pytest.mark.unit
@pytest.mark.parametrize('text, match', [
    ('rule:x', 'with numbers'),
    ('rule:1,2,3,4', '4 numbers'),
    ('rule:2', 'threshold'),
    ('rule:-0.1,5', 'zeta threshold'),
    ('rule:-0.1,0.2,0', 'zeta rate'),
    ('a+', 'ensemble'),
    ('+b', 'ensemble'),
    ('a++b', 'ensemble'),
    (' + ', 'ensemble'),
    ('', 'empty policy name'),
    ('a.zip+rule:x', 'with numbers'),
])
def test_bad_policy_names_are_one_line_errors(text, match):
    with pytest.raises(ValueError, match=match) as err:
        parse_policy_spec(text, is_file=lambda _: False)
    assert '\n' not in str(err.value)


@pytest.mark.unit
def test_a_file_whose_name_has_a_plus_is_that_file(tmp_path):
    f = tmp_path / 'seed0+bc6.zip'
    f.write_bytes(b'')
    assert parse_policy_spec(str(f)) == FileSpec(str(f))
    # (as a member of an ensemble it is split like any name: members of ensembles have no '+')
    assert parse_policy_spec(str(f) + '+rule').members[-1] == RuleSpec()


@pytest.mark.unit
def test_names_build_their_policies():
    rule = load_policy('rule:-0.2,0.3')
    assert isinstance(rule, OmegaRule) and rule.spec() == 'rule:-0.2,0.3'
    assert rule_from_spec(rule.spec()).spec() == rule.spec()
    ens = load_policy('rule+rule:-0.5')
    assert isinstance(ens, PolicyEnsemble) and [m.threshold for m in ens.members] == [-0.15, -0.5]
    with pytest.raises(FileNotFoundError, match='policy file not found'):
        load_policy('/no/such/policy.zip')
    with pytest.raises(ValueError, match='a rule is'):
        rule_from_spec('a.zip')
    assert DEFAULT_POLICY.is_file() and math.isfinite(RuleSpec().threshold)
