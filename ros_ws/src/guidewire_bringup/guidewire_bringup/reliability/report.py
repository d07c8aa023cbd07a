"""Presets of the fuzzer (which node, started how, fed by which companions) and the long forms of the reliability
report (``gwnav reliability report``): the 10^6-step simulator soak and the fuzzer against every node installed.

A preset runs its node on the simulator's truth topics beside a ``guidewire_sim_node`` (so a controller or a
perception node has valid traffic to keep publishing with, and the fuzzer's base messages are real ones); nodes
not installed (no executable in the environment) are listed as ``not_installed``, so new nodes are covered as
soon as their package installs them.
"""
from __future__ import annotations

import errno
import fcntl
import os
import shutil
import sys
import tempfile
from pathlib import Path

#: the scenario parameter file every preset starts its nodes with (the one scripts/run_graph.sh uses for ybif)
SCENARIO = Path(__file__).resolve().parents[1] / 'config' / 'ybif.yaml'
_P = ('--ros-args', '--params-file', str(SCENARIO))
SIM = ('guidewire_sim_node', *_P)
CARM = ('carm_sim_node', *_P)
TRUTH_REMAPS = ('-r', 'guidewire/tip_shape:=guidewire/shape_truth', '-r',
                'vessels/centerlines:=vessels/centerlines_truth')

#: node -> (its command, companion commands)
PRESETS: dict[str, tuple[tuple[str, ...], tuple[tuple[str, ...], ...]]] = {
    'guidewire_sim_node': (SIM, ()),
    'nav_policy_node': (('nav_policy_node', *_P, *TRUTH_REMAPS), (SIM,)),
    'carm_sim_node': (CARM, (SIM,)),
    'fbg_shape_node': (('fbg_shape_node', *_P), (SIM,)),
    'fluoro_motion_node': (('fluoro_motion_node', *_P), (SIM, CARM)),
}

#: messages per node in the long form of the fuzzer
LONG_FUZZ_COUNT = 10_000
#: ROS domain ids the fuzzer takes for the nodes it starts itself (the tests take 1..101; these are also safe
#: on Linux's port layout), one held per process with a lock file
DOMAIN_IDS = range(215, 233)
_held: dict[int, int] = {}


def resolve(executable: str) -> str | None:
    """A node executable's path: this environment's bin folder first, then PATH; None if absent."""
    if os.sep in executable:
        return executable if os.access(executable, os.X_OK) and not os.path.isdir(executable) else None
    here = Path(sys.prefix) / 'bin' / executable
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    return shutil.which(executable)


def resolve_command(cmd) -> list[str]:
    cmd = list(cmd)
    path = resolve(cmd[0])
    if path is None:
        raise FileNotFoundError(f'executable {cmd[0]!r} not found (not in {Path(sys.prefix) / "bin"} nor on PATH)')
    return [path, *cmd[1:]]


def private_domain_id() -> int:
    """A domain id of :data:`DOMAIN_IDS` no other process here holds (held for the life of this process)."""
    if _held:
        return next(iter(_held))
    for domain_id in DOMAIN_IDS:
        fd = os.open(Path(tempfile.gettempdir()) / f'gwnav-ros-domain-{domain_id}.lock', os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                continue
            raise
        _held[domain_id] = fd
        return domain_id
    raise RuntimeError(f'no free ROS domain id in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1}')


def fuzz_preset(name: str, cfg, progress: bool = False, domain_id: int | None = None) -> dict:
    """Run the fuzzer on preset ``name`` in ``domain_id`` (default: a private one); ``{'verdict':
    'not_installed'}`` when its executables are not installed."""
    from guidewire_bringup.reliability.fuzz import run_fuzz
    command, companions = PRESETS[name]
    try:
        cmd = resolve_command(command)
        comps = [resolve_command(c) for c in companions]
    except FileNotFoundError as exc:
        return {'node': name, 'verdict': 'not_installed', 'reason': str(exc), 'messages_sent': 0, 'crashes': 0}
    try:
        return run_fuzz(name, cfg, command=cmd, companions=comps,
                        domain_id=private_domain_id() if domain_id is None else domain_id, progress=progress)
    except (RuntimeError, TimeoutError) as exc:    # the node did not start (or never published): no fuzzing done
        lines = str(exc).strip().splitlines()
        return {'node': name, 'verdict': 'did_not_start', 'reason': lines[0] if lines else type(exc).__name__,
                'log_tail': '\n'.join(lines[-5:]), 'messages_sent': 0, 'crashes': 0}


def run_report(soak_split: dict[str, int] | None, fuzz_count: int | None, nodes=tuple(PRESETS), seed: int = 0,
               progress: bool = False, exclude_cases: tuple[str, ...] = (), isolate: int = 8) -> dict:
    """The long forms: the soak over ``soak_split`` (None: skipped) and ``fuzz_count`` messages per node (None:
    skipped); every figure, and ``ok``."""
    out: dict = {'seed': seed, 'exclude_cases': list(exclude_cases)}
    if soak_split:
        from guidewire_bringup.reliability.soak import run_soak
        out['soak'] = run_soak(soak_split, seed=seed, progress=progress)
    if fuzz_count:
        from guidewire_bringup.reliability.fuzz import FuzzConfig
        cfg = FuzzConfig(count=fuzz_count, seed=seed, exclude_cases=exclude_cases, isolate=isolate)
        out['fuzz'] = {name: fuzz_preset(name, cfg, progress) for name in nodes}
        runs = [r for r in out['fuzz'].values() if r['verdict'] not in ('not_installed', 'did_not_start')]
        out['fuzz_messages_sent'] = sum(r['messages_sent'] for r in runs)
        out['fuzz_crashes'] = sum(r['crashes'] for r in runs)
        out['fuzz_failures'] = sorted(n for n, r in out['fuzz'].items() if r['verdict'] not in ('ok', 'not_installed'))
    out['ok'] = bool(out.get('soak', {}).get('ok', True) and not out.get('fuzz_failures'))
    return out
