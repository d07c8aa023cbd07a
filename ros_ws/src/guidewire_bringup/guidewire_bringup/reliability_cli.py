"""``gwnav reliability``: the simulator soak (``sim-soak``), the malformed-message fuzzer (``fuzz``) and the
figures of their long forms (``report``). Until guidewire_bringup's setup.py carries the entry point
``reliability = guidewire_bringup.reliability_cli:register_reliability`` (group ``gwnav.groups``), run it as
``python -m guidewire_bringup.reliability_cli ...``. Heavy imports stay inside the command functions."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from guidewire_bringup.reliability.output import check_out_path, error, jsonable, write_json_atomic

SCENE_NAMES = ('ybif', 'heart', 'liver')


def _parse_split(text: str) -> dict[str, int]:
    """``ybif=600000,liver=250000`` -> dict; raises ValueError with a one-line reason."""
    split: dict[str, int] = {}
    for item in text.split(','):
        name, sep, n = item.partition('=')
        name = name.strip()
        if not sep or name not in SCENE_NAMES:
            raise ValueError(f'--split: {item!r} is not SCENE=STEPS with SCENE in {", ".join(SCENE_NAMES)}')
        try:
            steps = int(n)
        except ValueError:
            raise ValueError(f'--split: steps of {name} must be an integer, got {n!r}') from None
        if steps < 1:
            raise ValueError(f'--split: steps of {name} must be >= 1, got {steps}')
        split[name] = steps
    return split


def soak_split(args) -> dict[str, int]:
    from guidewire_bringup.reliability.soak import LONG_SPLIT
    if args.split:
        return _parse_split(args.split)
    if args.long:
        return dict(LONG_SPLIT)
    scenes = [s.strip() for s in args.scenes.split(',')]
    bad = [s for s in scenes if s not in SCENE_NAMES]
    if bad or not scenes:
        raise ValueError(f'--scenes: unknown scene(s) {bad}; choose from {", ".join(SCENE_NAMES)}')
    if args.steps < 1:
        raise ValueError(f'--steps must be >= 1, got {args.steps}')
    return {s: args.steps for s in dict.fromkeys(scenes)}


def print_soak(res: dict) -> None:
    for name, r in res['scenes'].items():
        print(f'{name:6s} {r["steps"]:8d} steps {r["episodes"]:5d} episodes  NaN {r["nan_steps"]}  '
              f'exceptions {len(r["exceptions"])}  max penetration {r["max_penetration_mm"]:.4f} mm '
              f'(> {r["tolerance_mm"]} mm: {r["steps_outside"]} steps, {r["nodes_outside"]} node-steps; '
              f'out of vessel {r["out_of_vessel_steps"]})  non-converged {r["non_converged_steps"]}  '
              f'{r["steps_per_s"]:.0f} steps/s')
        for nc in r['non_converged'][:20]:
            print(f'   non-converged: {nc}')
    print(f'{"PASS" if res["ok"] else "FAIL"}: {res["steps"]} steps in {res["wall_s"]:.0f} s')


def cmd_sim_soak(args) -> int:
    try:
        split = soak_split(args)
    except ValueError as exc:
        return error(str(exc))
    if not args.tolerance >= 0:
        return error(f'--tolerance must be >= 0, got {args.tolerance}')
    bad_out = check_out_path(args.out)
    if bad_out:
        return error(bad_out)
    from guidewire_bringup.reliability.soak import run_soak
    res = run_soak(split, seed=args.seed, moving=not args.static, tolerance_mm=args.tolerance,
                   progress=not args.quiet, episode_end=args.episode_end)
    if args.out:
        write_json_atomic(args.out, res)
    if args.json:
        print(json.dumps(jsonable(res)))
    else:
        print_soak(res)
    return 0 if res['ok'] else 1


def _add_soak_args(p: argparse.ArgumentParser) -> None:
    from guidewire_bringup.reliability.soak import CONTACT_TOLERANCE_MM, EPISODE_ENDS
    p.add_argument('--scenes', default=','.join(SCENE_NAMES), help='comma-separated scenes (default: all three)')
    p.add_argument('--steps', type=int, default=3000, help='random command steps per scene (default 3000)')
    p.add_argument('--split', default=None,
                   help='steps per scene, e.g. ybif=600000,liver=250000,heart=150000 (overrides --scenes/--steps)')
    p.add_argument('--long', action='store_true', help='the long form: 10^6 steps (ybif 600k, liver 250k, heart 150k)')
    p.add_argument('--seed', type=int, default=0, help='seed of the random commands or malformed messages (default 0)')
    p.add_argument('--static', action='store_true', help='no vessel motion (default: each scene moves)')
    p.add_argument('--tolerance', type=float, default=CONTACT_TOLERANCE_MM,
                   help=f'contact tolerance in mm beyond the lumen (default {CONTACT_TOLERANCE_MM})')
    p.add_argument('--episode-end', choices=EPISODE_ENDS, default='judge',
                   help='judge: episodes end at their outcome (as in the node); physics: only when the wire leaves '
                        'the vessel, jams or after 3000 steps (the random walk goes deeper)')
    p.add_argument('--out', default=None, help='also write the JSON result to this file (written atomically)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--quiet', action='store_true', help='no progress bar')


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an integer: {text!r}') from None
    if v < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {v}')
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not v > 0 or v == float('inf'):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text}')
    return v


def _domain_id(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an integer: {text!r}') from None
    if not 0 <= v <= 232:
        raise argparse.ArgumentTypeError(f'must be in 0..232, got {v}')
    return v


def _add_fuzz_args(p: argparse.ArgumentParser) -> None:
    from guidewire_bringup.reliability.report import PRESETS
    p.add_argument('--preset', choices=sorted(PRESETS), default=None,
                   help='a node of the graph started with its companions (the simulator feeding it valid traffic)')
    p.add_argument('--node', default=None, help='node name (default: the preset, or the executable\'s name)')
    p.add_argument('--with', dest='companions', action='append', default=[], metavar='CMD',
                   help='a companion command started first (a quoted command line; repeatable)')
    p.add_argument('--count', type=_positive_int, default=200, help='malformed messages to send (default 200)')
    p.add_argument('--rate', type=_positive_float, default=200.0, help='messages per second (default 200)')
    p.add_argument('--seed', type=int, default=0, help='seed of the random commands or malformed messages (default 0)')
    p.add_argument('--topics', default=None, help='only these subscribed topics (comma-separated, e.g. /joint_states)')
    p.add_argument('--exclude-case', dest='exclude_cases', action='append', default=[], metavar='TEXT',
                   help='leave out the cases whose name contains TEXT (a known culprit, to explore the rest; '
                        'repeatable), e.g. e+308')
    p.add_argument('--isolate', type=int, default=8,
                   help='on a failure, replay the last N messages one by one into a fresh node to find the one that '
                        'does it (needs a started node; 0: no)')
    p.add_argument('--domain-id', type=_domain_id, default=None,
                   help='ROS domain of the fuzzer and the nodes it starts (default: a free private one in 215..232 '
                        'for started nodes, the environment\'s for --node)')
    p.add_argument('--start-timeout', type=_positive_float, default=120.0,
                   help='s to wait for the node to appear and publish (default 120)')
    p.add_argument('--check-s', type=_positive_float, default=3.0, help='window of the publishing check, s (default 3)')
    p.add_argument('--out', default=None, help='also write the JSON result to this file (written atomically)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('command', nargs=argparse.REMAINDER, help='-- EXECUTABLE [ARGS...]: the node to start')


def print_fuzz(r: dict) -> None:
    if r['verdict'] in ('not_installed', 'did_not_start'):
        print(f'{r["node"]}: {r["verdict"].replace("_", " ")} ({r["reason"]})')
        return
    print(f'{r["node"]}: {r["verdict"].upper()}  {r["messages_sent"]} malformed messages on '
          f'{len(r["topics"])} topic(s), {r["crashes"]} crash(es); alive {r["alive"]}, in graph {r["in_graph"]}, '
          f'{r["warnings_logged"]} warnings logged, {r["seconds"]:.0f} s')
    for t, info in r['topics'].items():
        print(f'   {t} ({info["type"]}): {info["sent"]} sent, {info["cases"]} cases')
    for t in r['live_topics']:
        print(f'   publishes {t}: {r["before"][t]} before, {r["after"].get(t, 0)} after')
    c = r.get('culprit')
    if c and 'topic' in c:
        print(f'   culprit ({c["verdict"]}) on {c["topic"]}, case {c["case"]}: {c["message"]}')
    elif c:
        print(f'   {c["verdict"]}: the smallest failing run has {c["messages"]} messages: {"; ".join(c["cases"][:8])}')
    elif r['verdict'] != 'ok':
        print('   no single message or run reproduced it in isolation; last messages sent: '
              + '; '.join(f'{m["topic"]}: {m["case"]}' for m in r.get('last_messages', [])))


def cmd_fuzz(args) -> int:
    from guidewire_bringup.reliability import report as rp
    from guidewire_bringup.reliability.fuzz import FuzzConfig, run_fuzz
    command = list(args.command)
    if command and command[0] == '--':
        command = command[1:]
    if args.preset and (command or args.companions):
        return error('--preset takes no COMMAND and no --with')
    if args.isolate < 0:
        return error(f'--isolate must be >= 0, got {args.isolate}')
    bad_out = check_out_path(args.out)
    if bad_out:
        return error(bad_out)
    import shlex
    try:
        if args.preset:
            command = list(rp.PRESETS[args.preset][0])
            companions = [list(c) for c in rp.PRESETS[args.preset][1]]
        else:
            companions = [shlex.split(c) for c in args.companions]
            if any(not c for c in companions):
                return error('--with: empty command')
        command = rp.resolve_command(command) if command else None
        companions = [rp.resolve_command(c) for c in companions]
    except (FileNotFoundError, ValueError) as exc:
        return error(str(exc))
    node = args.node or args.preset or (Path(command[0]).name if command else None)
    if node is None:
        return error('give --preset, a COMMAND after --, or --node NAME of a running graph')
    topics = tuple(t.strip() for t in args.topics.split(',') if t.strip()) if args.topics else ()
    try:
        cfg = FuzzConfig(count=args.count, rate_hz=args.rate, seed=args.seed, start_timeout_s=args.start_timeout,
                         check_s=args.check_s, isolate=args.isolate if command else 0, topics=topics,
                         exclude_cases=tuple(args.exclude_cases))
    except ValueError as exc:
        return error(str(exc))
    domain = args.domain_id if args.domain_id is not None else (rp.private_domain_id() if command else None)
    try:
        res = run_fuzz(node, cfg, command=command, companions=companions, domain_id=domain,
                       progress=not args.quiet)
    except ValueError as exc:       # --topics the node does not subscribe to
        return error(str(exc))
    except (TimeoutError, RuntimeError) as exc:
        print(f'gwnav: error: {str(exc).splitlines()[0]}', file=sys.stderr)
        return 1
    res['domain_id'] = domain
    if args.out:
        write_json_atomic(args.out, res)
    if args.json:
        print(json.dumps(jsonable(res)))
    else:
        print_fuzz(res)
    return 0 if res['verdict'] == 'ok' else 1


def _add_report_args(p: argparse.ArgumentParser) -> None:
    from guidewire_bringup.reliability.report import LONG_FUZZ_COUNT, PRESETS
    p.add_argument('--soak-split', default=None,
                   help='soak steps per scene (default the long form ybif=600000,liver=250000,heart=150000)')
    p.add_argument('--fuzz-count', type=_positive_int, default=LONG_FUZZ_COUNT,
                   help=f'malformed messages per node (default {LONG_FUZZ_COUNT})')
    p.add_argument('--nodes', default=','.join(PRESETS), help='comma-separated node presets to fuzz (default all)')
    p.add_argument('--exclude-case', dest='exclude_cases', action='append', default=[], metavar='TEXT',
                   help='fuzz cases to leave out (a name substring; repeatable)')
    p.add_argument('--isolate', type=int, default=8,
                   help='on a failure, replay the last N messages one by one, then bisect (0: no; default 8)')
    p.add_argument('--skip-soak', action='store_true', help='leave out the simulator soak')
    p.add_argument('--skip-fuzz', action='store_true', help='leave out the fuzzer')
    p.add_argument('--seed', type=int, default=0, help='seed of the random commands or malformed messages (default 0)')
    p.add_argument('--out', default=None, help='also write the JSON result to this file (written atomically)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--quiet', action='store_true', help='no progress bars')


def cmd_report(args) -> int:
    from guidewire_bringup.reliability.report import PRESETS, run_report
    from guidewire_bringup.reliability.soak import LONG_SPLIT
    try:
        split = None if args.skip_soak else (_parse_split(args.soak_split) if args.soak_split else dict(LONG_SPLIT))
    except ValueError as exc:
        return error(str(exc))
    nodes = [n.strip() for n in args.nodes.split(',') if n.strip()]
    bad = [n for n in nodes if n not in PRESETS]
    if bad or not nodes:
        return error(f'--nodes: unknown node(s) {bad}; choose from {", ".join(PRESETS)}')
    if args.isolate < 0:
        return error(f'--isolate must be >= 0, got {args.isolate}')
    if args.skip_soak and args.skip_fuzz:
        return error('--skip-soak and --skip-fuzz together leave nothing to run')
    bad_out = check_out_path(args.out)
    if bad_out:
        return error(bad_out)
    res = run_report(split, None if args.skip_fuzz else args.fuzz_count, nodes, seed=args.seed,
                     progress=not args.quiet, exclude_cases=tuple(args.exclude_cases), isolate=args.isolate)
    if args.out:
        write_json_atomic(args.out, res)
    if args.json:
        print(json.dumps(jsonable(res)))
    else:
        if 'soak' in res:
            print_soak(res['soak'])
        for r in res.get('fuzz', {}).values():
            print_fuzz(r)
        if 'fuzz' in res:
            print(f'fuzz: {res["fuzz_messages_sent"]} malformed messages, {res["fuzz_crashes"]} crashes, '
                  f'failures: {res["fuzz_failures"] or "none"}')
        print('PASS' if res['ok'] else 'FAIL')
    return 0 if res['ok'] else 1


def register_reliability(subparsers) -> None:
    grp = subparsers.add_parser('reliability', help='reliability: simulator soak, malformed-message fuzzer, report',
                                description='Reliability tools of the graph (issue 39).')
    sub = grp.add_subparsers(title='commands', dest='reliability_command')
    soak = sub.add_parser('sim-soak', help='random command steps through the scenes: NaN, penetration, convergence',
                          description='N random command steps (insertion/rotation with reversals, holds and '
                                      'commands beyond the clamp) through the moving scenes; episodes restart when '
                                      'they end. Exit 0 when no NaN, no exception and no wire outside the lumen '
                                      'beyond the tolerance; 1 otherwise; 2 on bad arguments.')
    _add_soak_args(soak)
    soak.set_defaults(func=cmd_sim_soak)
    fuzz = sub.add_parser('fuzz', help='malformed messages on every topic a node subscribes to; is it alive after?',
                          description='Publish malformed messages (wrong sizes, empty arrays, NaN/Inf, huge values, '
                                      'wrong encodings and frames, out-of-order stamps, wrong-length commands) on '
                                      'every topic the node subscribes to (found in the graph), then check that its '
                                      'process lives, it is in the graph and it still publishes. The node: a '
                                      '--preset, a COMMAND after "--" (started by the fuzzer in a private ROS '
                                      'domain unless --domain-id), or --node NAME of a running graph (the '
                                      'environment\'s ROS_DOMAIN_ID). Exit 0 if it survived, 1 if not, 2 on bad '
                                      'arguments.')
    _add_fuzz_args(fuzz)
    fuzz.set_defaults(func=cmd_fuzz)
    rep = sub.add_parser('report', help='the long forms (10^6-step soak, fuzzer on every installed node): all figures',
                         description='Run the long forms and print every figure: the simulator soak (default 10^6 '
                                     'steps: ybif 600k, liver 250k, heart 150k) and the fuzzer against every node '
                                     'preset that is installed (default 10,000 messages each).')
    _add_report_args(rep)
    rep.set_defaults(func=cmd_report)


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry (``python -m guidewire_bringup.reliability_cli``) with the same parser as ``gwnav``."""
    from guidewire_bringup.cli import GwnavParser
    parser = GwnavParser(prog='gwnav', description='gwnav reliability (stand-alone)')
    register_reliability(parser.add_subparsers(dest='_gwnav_group'))
    args = parser.parse_args(['reliability', *(sys.argv[1:] if argv is None else argv)])
    func = getattr(args, 'func', None)
    if func is None:
        getattr(args, '_gwnav_parser', parser).print_help(sys.stderr)
        return 2
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print('gwnav: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
