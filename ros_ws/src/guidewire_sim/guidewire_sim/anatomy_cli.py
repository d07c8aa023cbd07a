"""``gwnav anatomy``: build the test anatomies (ybif, heart, liver), draw random trees and render anatomy files.

``register_anatomy(subparsers)`` adds the group to the top-level ``gwnav`` parser; each leaf sets
``func`` (``args.func(args)`` returns the exit code). ``main(argv)`` runs the group on its own.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from guidewire_sim.core.anatomy import ANATOMY_NAMES
from guidewire_sim.core.anatomy.random_trees import SPLIT_SIZE, SPLITS
from guidewire_sim.core.anatomy.tree import AnatomyError, VesselTree

ORGANS = ('liver', 'heart', 'none')


def _fail(message: str) -> int:
    """One-line error on stderr, exit status 2 (bad input)."""
    print(f'gwnav: error: {" ".join(str(message).split())}', file=sys.stderr)
    raise SystemExit(2)


def _load(path: str) -> VesselTree:
    """The anatomy file, or a one-line error and exit 2 (a folder, an unreadable or non-UTF-8 file included)."""
    p = Path(path)
    if p.is_dir():
        _fail(f'{path}: is a directory, not an anatomy file')
    try:
        return VesselTree.load(p)
    except AnatomyError as exc:
        _fail(str(exc))
    except UnicodeDecodeError:
        _fail(f'{path}: not a text (UTF-8 JSON) file')
    except OSError as exc:
        _fail(f'{path}: cannot read ({exc.strerror or exc})')


def _check_out_file(path: Path) -> None:
    if path.is_dir():
        _fail(f'--out {path}: is a directory')
    if not path.parent.is_dir():
        _fail(f'--out {path}: folder {path.parent} does not exist')


def _summary(tree: VesselTree) -> list[dict]:
    return [{'name': t.name, 'branch': t.branch, 'bifurcations': tree.bifurcations_to(t.name)} for t in tree.targets]


def cmd_build(args: argparse.Namespace) -> int:
    from guidewire_sim.core.anatomy.ct_trees import build_anatomy
    if args.name not in ANATOMY_NAMES:
        return _fail(f'unknown anatomy {args.name!r} (choose from {", ".join(ANATOMY_NAMES)})')
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f'--out {args.out}: exists and is not a folder')
    t0 = time.perf_counter()
    try:
        tree = build_anatomy(args.name, seed=args.seed)
    except AnatomyError as exc:
        return _fail(str(exc))
    json_path, mesh_path = out / f'{args.name}.json', out / f'{args.name}.stl'
    try:
        out.mkdir(parents=True, exist_ok=True)
        _write_atomic(json_path, lambda tmp: tree.save(tmp))
        _write_atomic(mesh_path, lambda tmp: tree.to_mesh().export(str(tmp), file_type='stl'))
    except OSError as exc:
        return _fail(f'--out {args.out}: cannot write ({exc.strerror or exc})')
    seconds = time.perf_counter() - t0
    baseline = tree.random_baseline() if tree.targets else None
    if args.json:
        print(json.dumps({'name': args.name, 'json': str(json_path), 'mesh': str(mesh_path),
                          'branches': len(tree.branches), 'targets': _summary(tree),
                          'random_baseline': baseline, 'seconds': round(seconds, 3)}))
    else:
        print(f'{args.name}: {len(tree.branches)} branches, {len(tree.targets)} targets, built in {seconds:.1f} s')
        for t in _summary(tree):
            print(f'  {t["name"]}: branch {t["branch"]}, {t["bifurcations"]} bifurcations')
        if baseline is not None:
            print(f'  random baseline (1/N) sum 2^-b = {baseline:.4f}')
        print(f'  wrote {json_path} and {mesh_path}')
    return 0


def _write_atomic(path: Path, write) -> None:
    """``write(tmp)`` to a temporary name beside ``path``, then rename: never a half-written ``path``."""
    tmp = path.with_name(f'.{path.stem}.tmp{path.suffix}')
    try:
        write(tmp)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def cmd_show(args: argparse.Namespace) -> int:
    from guidewire_sim.core.anatomy.render import render_tree_png
    tree = _load(args.file)
    png = Path(args.out) if args.out else Path(args.file).with_suffix('.png')
    if png.suffix.lower() != '.png':
        return _fail(f'--out {png}: must be a .png file')
    _check_out_file(png)
    organ = args.organ
    if organ is None:
        low = tree.name.lower()
        organ = 'heart' if 'heart' in low else 'liver' if 'liver' in low else 'none'
    try:
        _write_atomic(png, lambda tmp: render_tree_png(tree, tmp, organ=None if organ == 'none' else organ))
    except OSError as exc:
        return _fail(f'--out {png}: cannot write ({exc.strerror or exc})')
    if args.json:
        print(json.dumps({'file': str(args.file), 'png': str(png), 'organ': organ, 'branches': len(tree.branches),
                          'targets': _summary(tree)}))
    else:
        print(f'wrote {png}')
    return 0


#: panels of the overview picture of ``anatomy random`` (the first trees when there are more)
OVERVIEW_PANELS = 36


def _overview_png(trees: list[VesselTree], summaries: list[dict], path: Path) -> Path:
    """One picture of several trees: each projected on its two principal axes (its widest view), line width by
    diameter, the insertion in orange, the targets in green with their bifurcation counts."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    shown = trees[:OVERVIEW_PANELS]
    cols = min(len(shown), 6)
    rows = -(-len(shown) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    d_max = max(float(b.radius.max()) for t in shown for b in t.branches) * 2.0
    for ax, tree, summ in zip(axes.flat, shown, summaries):
        pts = tree.all_points()
        centre = pts.mean(0)
        _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
        axes2 = vt[:2].T                                        # (3, 2): the widest plane

        def proj(p, axes2=axes2, centre=centre):
            return (np.atleast_2d(p) - centre) @ axes2
        for b in tree.branches:
            q = proj(b.points)
            ax.plot(q[:, 0], q[:, 1], color='0.25', lw=0.8 + 3.5 * 2.0 * float(b.radius.mean()) / d_max,
                    solid_capstyle='round')
        for t in tree.targets:
            q = proj(t.point)[0]
            ax.scatter([q[0]], [q[1]], s=22, color='tab:green', edgecolor='k', zorder=5)
            ax.annotate(f'{t.name} ({tree.bifurcations_to(t.name)})', q, xytext=(3, 3), textcoords='offset points',
                        fontsize=6, color='darkgreen')
        q = proj(tree.insertion.point)[0]
        ax.scatter([q[0]], [q[1]], s=30, color='orange', edgecolor='k', zorder=6)
        ax.set_aspect('equal')
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f'{tree.name}\n{summ["bifurcations"]} bif., root {summ["root_diameter_mm"]:.1f} mm, '
                     f'{summ["wire"]} wire', fontsize=7)
    for ax in list(axes.flat)[len(shown):]:
        ax.axis('off')
    more = f' (the first {len(shown)} of {len(trees)})' if len(trees) > len(shown) else ''
    fig.suptitle(f'random vessel trees{more}; projected on each tree\'s widest plane', fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format='png')
    plt.close(fig)
    return path


def cmd_random(args: argparse.Namespace) -> int:
    from guidewire_sim.core.anatomy.random_trees import (
        RandomTreeError,
        distribution_summary,
        tree_for_split,
        tree_summary,
    )
    if args.index < 0:
        return _fail(f'--index must be >= 0, got {args.index}')
    if args.count < 1:
        return _fail(f'--count must be >= 1, got {args.count}')
    if args.index + args.count > SPLIT_SIZE:
        return _fail(f'--index + --count must be <= {SPLIT_SIZE} (the size of a split), got {args.index + args.count}')
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f'--out {args.out}: exists and is not a folder')
    t0 = time.perf_counter()
    trees, summaries = [], []
    for i in range(args.index, args.index + args.count):
        try:
            tree = tree_for_split(args.split, i)
        except RandomTreeError as exc:
            print(f'gwnav: error: {" ".join(str(exc).split())}', file=sys.stderr)
            return 1
        trees.append(tree)
        summaries.append(tree_summary(tree))
    seconds = time.perf_counter() - t0
    png, summary_path = out / 'overview.png', out / 'summary.json'
    report = {'split': args.split, 'index': args.index, 'count': args.count, 'seconds': round(seconds, 3),
              'distribution': distribution_summary(summaries), 'trees': summaries}
    try:
        out.mkdir(parents=True, exist_ok=True)
        for tree in trees:
            _write_atomic(out / f'{tree.name}.json', lambda tmp, tree=tree: tree.save(tmp))
        _write_atomic(png, lambda tmp: _overview_png(trees, summaries, tmp))
        _write_atomic(summary_path, lambda tmp: tmp.write_text(json.dumps(report, indent=1)))
    except OSError as exc:
        return _fail(f'--out {args.out}: cannot write ({exc.strerror or exc})')
    if args.json:
        print(json.dumps({'split': args.split, 'index': args.index, 'count': args.count, 'out': str(out),
                          'files': [str(out / f'{t.name}.json') for t in trees], 'png': str(png),
                          'summary': str(summary_path), 'distribution': report['distribution'],
                          'seconds': round(seconds, 3)}))
    else:
        for s in summaries:
            angles = [d['angle_deg'] for j in s['junctions'] for d in j['daughters']]
            print(f'{s["name"]}: {s["bifurcations"]} bifurcations (depth {s["depth"]}), '
                  f'root {s["root_diameter_mm"]:.2f} mm ({s["wire"]} wire), {len(s["targets"])} targets, '
                  f'daughter angles {min(angles):.0f}-{max(angles):.0f} deg')
        print(f'wrote {len(trees)} trees, {png} and {summary_path} in {seconds:.1f} s')
    return 0


def register_anatomy(subparsers) -> argparse.ArgumentParser:
    """Add ``anatomy build`` / ``random`` / ``show`` to the ``gwnav`` subparsers; returns the group parser."""
    parser = subparsers.add_parser('anatomy', help='build, draw at random and render vessel-tree anatomies',
                                   description='Build the test anatomies, draw random trees and render '
                                               'guidewire-anatomy/1 files.')
    sub = parser.add_subparsers(dest='anatomy_command', metavar='COMMAND')
    sub.required = True
    b = sub.add_parser('build', help='build ybif, heart or liver and write NAME.json and NAME.stl',
                       description='Build an anatomy and write DIR/NAME.json (guidewire-anatomy/1) and DIR/NAME.stl.')
    b.add_argument('name', metavar='NAME', help=f'one of {", ".join(ANATOMY_NAMES)}')
    b.add_argument('--seed', type=int, default=0, help='random seed of the tree growth (default 0)')
    b.add_argument('--out', default='anatomies', metavar='DIR', help='output folder (default ./anatomies)')
    b.add_argument('--json', action='store_true', help='print one JSON object instead of text')
    b.set_defaults(func=cmd_build)
    r = sub.add_parser('random', help='random vessel trees of a split: NAME.json each, overview.png, summary.json',
                       description='Draw random vessel trees (random_trees.py: 2-4 bifurcations, curved approaches, '
                                   'daughter angles 20-120 deg, diameters 3-8 mm) of a split and write '
                                   'DIR/random-SPLIT-I.json (guidewire-anatomy/1) per tree, DIR/overview.png and '
                                   'DIR/summary.json (per tree and over all: angles, bends, diameters, wires).')
    r.add_argument('--split', choices=tuple(SPLITS), default='train',
                   help='seed range: train, validation or test (never overlapping; default train)')
    r.add_argument('--index', type=int, default=0, help='index of the first tree in the split (default 0)')
    r.add_argument('--count', type=int, default=1, help='number of trees (default 1)')
    r.add_argument('--out', default='anatomies/random', metavar='DIR',
                   help='output folder (default ./anatomies/random)')
    r.add_argument('--json', action='store_true', help='print one JSON object instead of text')
    r.set_defaults(func=cmd_random)
    s = sub.add_parser('show', help='render an anatomy file to PNG',
                       description='Render orthogonal views of an anatomy file (insertion, targets, paths).')
    s.add_argument('file', metavar='FILE', help='guidewire-anatomy/1 JSON file')
    s.add_argument('--out', metavar='PNG', help='output image (default FILE with .png)')
    s.add_argument('--organ', choices=ORGANS, default=None,
                   help='CT organ outline to draw (default: from the anatomy name, else none)')
    s.add_argument('--json', action='store_true', help='print one JSON object instead of text')
    s.set_defaults(func=cmd_show)
    return parser


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):   # one line, exit 2, like the gwnav dispatcher
        _fail(message)


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog='gwnav')
    subparsers = parser.add_subparsers(dest='command', metavar='GROUP', parser_class=_Parser)
    subparsers.required = True
    register_anatomy(subparsers)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == '__main__':
    sys.exit(main())
