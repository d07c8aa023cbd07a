"""``gwnav motion``: training data of the motion network (``dataset``) and the breathing test sequence
(``testseq``). ``add_dataset_commands(sub)`` adds those two to a ``motion`` subparsers action, so the network's
own commands (``train``, ``eval``) can be added beside them in :func:`register_motion`. Heavy imports stay inside
the command functions so ``gwnav --help`` is fast."""
from __future__ import annotations

import argparse
import json
import sys


def _error(msg: str) -> int:
    print(f'gwnav: error: {msg}', file=sys.stderr)
    return 2


def cmd_dataset(args) -> int:
    if args.samples < 1:
        return _error('--samples must be >= 1')
    if args.image_size not in (64, 128, 256):
        return _error('--image-size must be 64, 128 or 256')
    if not 0 <= args.workers <= 64:
        return _error('--workers must be in [0, 64]')
    import dataclasses

    import torch

    from .core.dataset import DatasetConfig, generate_dataset
    from .core.random_fields import RandomFieldConfig
    torch.set_num_threads(1)
    try:
        config = DatasetConfig(seed=args.seed, shard_size=args.shard_size, image_binning=256 // args.image_size,
                               field=dataclasses.replace(RandomFieldConfig(), max_amplitude_mm=args.max_amplitude),
                               wire_probability=args.wire_probability, noise_probability=args.noise_probability)
        summary = generate_dataset(args.out, args.samples, config, workers=args.workers, progress=not args.quiet)
    except ValueError as exc:
        return _error(str(exc))
    if args.json:
        print(json.dumps(summary))
    else:
        rate = summary['samples_per_s']
        print(f'{summary["out"]}: {summary["samples"]} samples in {summary["shards"]} shards '
              f'({summary["shards_skipped"]} already there); generated {summary["samples_generated"]} in '
              f'{summary["seconds"]:.1f} s' + (f' ({rate:.2f} samples/s)' if rate else ''))
    return 0


def cmd_testseq(args) -> int:
    if args.image_size not in (64, 128, 256):
        return _error('--image-size must be 64, 128 or 256')
    import torch

    from .core.testseq import BreathingSequenceConfig, build_test_sequence
    torch.set_num_threads(1)
    try:
        config = BreathingSequenceConfig(frames=args.frames, cycles=args.cycles, seed=args.seed,
                                         image_binning=256 // args.image_size, dose_per_mm2=args.dose)
    except ValueError as exc:
        return _error(str(exc))
    manifest = build_test_sequence(args.out, config, progress=not args.quiet)
    summary = {'out': args.out, 'frames': manifest['frames'], 'cycles': manifest['cycles'],
               'image_shape': manifest['image']['shape'], 'displacement': manifest['displacement'],
               'seconds': manifest['seconds']}
    if args.json:
        print(json.dumps(summary))
    else:
        d = manifest['displacement']['centerlines']
        print(f'{args.out}: {manifest["frames"]} frames over {manifest["cycles"]:g} breathing cycles; centerline '
              f'displacement {d["mean_mm"]:.2f} +- {d["std_mm"]:.2f} mm (max {d["max_mm"]:.1f}); '
              f'{manifest["seconds"]:.1f} s')
    return 0


def add_dataset_commands(sub) -> None:
    """Add ``dataset`` and ``testseq`` to the ``motion`` group's subparsers action."""
    d = sub.add_parser('dataset', help='(deformed DRR, displacement field) training pairs, sharded',
                       description='Random diffeomorphic fields, the deformed non-contrast DRR for the fixed C-arm '
                                   'pose, optional guidewire and noise; sharded .npz + manifest.json; resumable; '
                                   'one worker process per core.')
    d.add_argument('--samples', type=int, default=18000, help='number of samples (default 18000, as the paper)')
    d.add_argument('--out', required=True, help='output folder (an existing dataset there is completed)')
    d.add_argument('--seed', type=int, default=0)
    d.add_argument('--shard-size', type=int, default=250, help='samples per shard file (default 250)')
    d.add_argument('--workers', type=int, default=2, help='worker processes (default 2; 0: in this process)')
    d.add_argument('--image-size', type=int, default=128, help='64, 128 (default) or 256 pixels')
    d.add_argument('--max-amplitude', type=float, default=25.0, help='max velocity amplitude, mm (default 25)')
    d.add_argument('--wire-probability', type=float, default=0.5, help='share of samples with a guidewire')
    d.add_argument('--noise-probability', type=float, default=0.9, help='share of samples with quantum noise')
    d.add_argument('--quiet', action='store_true', help='no progress bar')
    d.add_argument('--json', action='store_true', help='print one JSON object')
    d.set_defaults(func=cmd_dataset)
    t = sub.add_parser('testseq', help='breathing test sequence with ground-truth centerlines and mesh',
                       description='Render 5 breathing cycles (50 frames) of the breathing model, with the true '
                                   'displacement field, displaced centerlines and vessel mesh of the liver tree.')
    t.add_argument('--out', required=True, help='output folder')
    t.add_argument('--frames', type=int, default=50)
    t.add_argument('--cycles', type=float, default=5.0)
    t.add_argument('--seed', type=int, default=0, help='noise seed')
    t.add_argument('--image-size', type=int, default=128, help='64, 128 (default) or 256 pixels')
    t.add_argument('--dose', type=float, default=4e5, help='unattenuated photons per mm^2 (default 4e5)')
    t.add_argument('--quiet', action='store_true', help='no progress bar')
    t.add_argument('--json', action='store_true', help='print one JSON object')
    t.set_defaults(func=cmd_testseq)


def register_motion(subparsers) -> argparse.ArgumentParser:
    """The ``motion`` group; returns its parser."""
    p = subparsers.add_parser('motion', help='3D vessel motion from fluoroscopy: data (and later train, eval)',
                              description='Motion network data: training pairs and the breathing test sequence.')
    sub = p.add_subparsers(dest='motion_command', metavar='COMMAND')
    add_dataset_commands(sub)
    return p
