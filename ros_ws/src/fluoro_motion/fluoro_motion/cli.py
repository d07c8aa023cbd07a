"""``gwnav motion``: training data of the motion network (``dataset``) and the breathing test sequence
(``testseq``). ``add_dataset_commands(sub)`` adds those two to a ``motion`` subparsers action, so the network's
own commands (``train``, ``eval``) can be added beside them in :func:`register_motion`. Heavy imports stay inside
the command functions so ``gwnav --help`` is fast."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from guidewire_common.core.cli_checks import nonfinite_option

PACKAGE_DIR = Path(__file__).resolve().parent
#: the shipped weights (see models/README.md for the command that made them)
DEFAULT_MODEL = PACKAGE_DIR / 'models' / 'motion_net.pt'


def _error(msg: str) -> int:
    """One-line error on stderr (a library's multi-line message folded onto one line); exit status 2."""
    print(f'gwnav: error: {" ".join(str(msg).split())}', file=sys.stderr)
    return 2


def _dataset_dir(path: str, what: str) -> str | None:
    """The one-line reason when ``path`` is not a folder (a missing one is the reader's to report)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        return f'{what} {path}: not a folder'
    return None


def cmd_dataset(args) -> int:
    bad = nonfinite_option(args, 'max_amplitude', 'sigma_mm', 'wire_probability', 'noise_probability', 'lao', 'cranial',
                           'prior_probability', 'biplane_lao')
    if bad:
        return _error(bad)
    if Path(args.out).exists() and not Path(args.out).is_dir():
        return _error(f'--out {args.out}: not a folder')
    if args.samples < 1:
        return _error('--samples must be >= 1')
    if args.image_size not in (64, 128, 256):
        return _error('--image-size must be 64, 128 or 256')
    if not 0 <= args.workers <= 64:
        return _error('--workers must be in [0, 64]')
    import dataclasses

    import torch

    from .core.breathing_prior import BreathingPriorConfig
    from .core.dataset import FOCUS_BOX_MM, MOTION_VIEW, DatasetConfig, generate_dataset
    from .core.random_fields import RandomFieldConfig
    torch.set_num_threads(1)
    field_overrides = {}
    if args.sigma_mm is not None:
        field_overrides['sigma_mm'] = tuple(args.sigma_mm)
    if args.control_points is not None:
        field_overrides['control_points'] = tuple(args.control_points)
    try:
        config = DatasetConfig(seed=args.seed, shard_size=args.shard_size, image_binning=256 // args.image_size,
                               carm=dataclasses.replace(MOTION_VIEW, lao_deg=args.lao, cranial_deg=args.cranial),
                               field=dataclasses.replace(RandomFieldConfig(), max_amplitude_mm=args.max_amplitude,
                                                         **field_overrides),
                               wire_probability=args.wire_probability, noise_probability=args.noise_probability,
                               focus_box_mm=None if args.whole_roi else FOCUS_BOX_MM,
                               static_bones=not args.moving_bones,
                               prior=BreathingPriorConfig(probability=args.prior_probability),
                               carm_b=None if args.biplane_lao is None else dataclasses.replace(
                                   MOTION_VIEW, lao_deg=args.biplane_lao, cranial_deg=0.0))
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
    bad = nonfinite_option(args, 'cycles', 'dose', 'lao', 'cranial')
    if bad:
        return _error(bad)
    if Path(args.out).exists() and not Path(args.out).is_dir():
        return _error(f'--out {args.out}: not a folder')
    if args.image_size not in (64, 128, 256):
        return _error('--image-size must be 64, 128 or 256')
    import dataclasses

    import torch

    from .core.dataset import MOTION_VIEW
    from .core.testseq import BreathingSequenceConfig, build_test_sequence
    torch.set_num_threads(1)
    try:
        config = BreathingSequenceConfig(frames=args.frames, cycles=args.cycles, seed=args.seed,
                                         carm=dataclasses.replace(MOTION_VIEW, lao_deg=args.lao,
                                                                  cranial_deg=args.cranial),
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


def cmd_train(args) -> int:
    bad = (nonfinite_option(args, 'epochs', 'lr', 'width', 'max_minutes') or _dataset_dir(args.data, '--data')
           or _dataset_dir(args.out, '--out'))
    if bad:
        return _error(bad)
    if args.init_from is not None and not Path(args.init_from).is_file():
        return _error(f'--init-from {args.init_from}: no such file')
    import dataclasses

    from .core.dataset import read_manifest
    from .core.network import MotionNetConfig
    from .core.training import TrainConfig, train
    try:
        manifest = read_manifest(args.data)
        h, w = manifest['image']['shape']
        grid_zyx = manifest['dvf']['grid']['shape_zyx']
        net = dataclasses.replace(MotionNetConfig(), image_hw=(h, w), grid_shape=tuple(grid_zyx[::-1]),
                                  encoder_width=args.width, decoder_width=args.width,
                                  views=2 if 'P_b' in manifest else 1)     # a biplane dataset: a biplane network
        config = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                             threads=args.threads, val_shards=args.val_shards, val_samples=args.val_samples,
                             eval_every_steps=args.eval_every, checkpoint_every_steps=args.checkpoint_every,
                             log_every_steps=args.log_every, warmup_steps=args.warmup)
        command = 'gwnav motion train ' + ' '.join(sys.argv[3:]) if sys.argv[1:3] == ['motion', 'train'] else None
        summary = train(args.data, args.out, config, net, max_minutes=args.max_minutes,
                        stop_after_steps=args.max_steps, progress=not args.quiet,
                        command=command, init_from=args.init_from)
    except (ValueError, FloatingPointError, OSError, KeyError) as exc:
        return _error(f'{type(exc).__name__}: {exc}' if isinstance(exc, KeyError) else str(exc))
    if args.json:
        print(json.dumps({k: summary[k] for k in ('out', 'step', 'total_steps', 'complete', 'epochs',
                                                   'train_seconds', 'seconds_per_step', 'best_validation',
                                                   'selected_on', 'final_validation')}))
    else:
        state = 'done' if summary['complete'] else 'stopped (run the same command to resume)'
        print(f'{summary["out"]}: {state} at step {summary["step"]}/{summary["total_steps"]} '
              f'({summary["epochs"]:.2f} epochs, {summary["train_seconds"] / 60:.1f} min of training); best '
              f'validation {summary["selected_on"]} {summary["best_validation"]:.2f} mm')
    return 0


def cmd_eval(args) -> int:
    bad = _dataset_dir(args.out, '--out') or (_dataset_dir(args.sequence, '--sequence') if args.sequence else None)
    if bad:
        return _error(bad)
    if not Path(args.model).is_file():
        return _error(f'--model {args.model}: no such file')
    if args.frames is not None and args.frames < 1:
        return _error('--frames must be >= 1')
    from .core.patients import MAX_TEST_PATIENTS
    if not 0 <= args.patients <= MAX_TEST_PATIENTS:
        return _error(f'--patients must be in [0, {MAX_TEST_PATIENTS}], got {args.patients}')
    if not 1 <= args.patient_frames <= 10_000:
        return _error(f'--patient-frames must be in [1, 10000], got {args.patient_frames}')
    if args.patients_dir is not None and args.patients:
        bad = _dataset_dir(args.patients_dir, '--patients-dir')
        if bad:
            return _error(bad)
    import numpy as np
    import torch

    from .core.evaluation import evaluate_patients, evaluate_sequence, plot_patients, plot_sequence
    from .core.model_io import MotionPredictor, load_model, training_data_config
    from .core.patients import PatientFamilyConfig, held_out_patient
    from .core.testseq import BreathingSequenceConfig, build_test_sequence, ensure_patient_sequences
    torch.set_num_threads(1)
    out = Path(args.out)
    try:
        model, provenance = load_model(args.model)
        predictor = MotionPredictor(model, along_ray=args.along_ray, precision=args.precision)
        sequence = args.sequence
        if sequence is None:
            # the model's own C-arm pose and image size: the sequence is a deterministic function of them
            data = training_data_config(provenance)
            config = BreathingSequenceConfig(image_binning=data.image_binning, seed=args.seed, carm=data.carm,
                                             carm_b=data.carm_b)
            sequence = out / ('testseq' if data.carm_b is None else 'testseq_biplane')
            if not (sequence / 'manifest.json').exists():
                build_test_sequence(sequence, config, progress=not args.quiet)
        frames = None
        if args.frames is not None:
            # evenly spaced over the whole sequence (not a multiple of the 10-frame breathing period)
            frames = sorted({int(round(v)) for v in np.linspace(0, 49, min(args.frames, 50))})
        result = evaluate_sequence(predictor, sequence, frames, progress=not args.quiet)
        patients = None
        if args.patients:
            data = training_data_config(provenance)
            family = PatientFamilyConfig()
            base = BreathingSequenceConfig(frames=args.patient_frames, image_binning=data.image_binning,
                                           carm=data.carm, carm_b=data.carm_b)
            cohort = [held_out_patient(i, family) for i in range(args.patients)]
            root = (Path(args.patients_dir) if args.patients_dir is not None
                    else out / ('patients' if data.carm_b is None else 'patients_biplane'))
            dirs = ensure_patient_sequences(root, cohort, base, progress=not args.quiet)
            patients = evaluate_patients(predictor, [d for d, _ in dirs], progress=not args.quiet)
            patients.update({'family': family.to_dict(), 'dir': str(root),
                             'rendered_now': sum(new for _, new in dirs),
                             'sequence_config': {**base.to_dict(), 'seed': 'the patient seed'}})
    except (ValueError, OSError) as exc:
        return _error(str(exc))
    out.mkdir(parents=True, exist_ok=True)
    png = plot_sequence(result, out / 'motion_eval.png')
    result.pop('_arrays')
    result.update({'model': str(args.model), 'figure': str(png)})
    if patients is not None:
        patients['figure'] = str(plot_patients(patients, result, out / 'motion_eval_patients.png'))
        result['held_out_patients'] = patients
    (out / 'motion_eval.json').write_text(json.dumps(result, indent=1))
    if args.json:
        print(json.dumps(result))
    else:
        t, d = result['tre_centerline_mm'], result['mean_displacement_mm']['centerline']
        m = result['tre_mesh_mm']
        ax = ', '.join(f'{k} {v:.2f}' for k, v in result['tre_axis_mm'].items())
        print(f'{result["frames"]} frames: centerline TRE {t["mean"]:.2f} +- {t["std"]:.2f} mm ({ax}), mesh TRE '
              f'{m["mean"]:.2f} +- {m["std"]:.2f} mm, displacement {d["mean"]:.2f} +- {d["std"]:.2f} mm; '
              f'inference {result["inference_ms"]:.1f} ms/frame on 1 core ({result["precision"]}); {png}')
        if patients is not None:
            t, d = patients['pooled']['tre_centerline_mm'], patients['pooled']['displacement_mm']
            ax = ', '.join(f'{k} {v:.2f}' for k, v in t['axis'].items())
            print(f'{patients["patients"]} held-out patients: centerline TRE {t["mean"]:.2f} +- {t["std"]:.2f} mm '
                  f'({ax}), displacement {d["mean"]:.2f} +- {d["std"]:.2f} mm; {patients["figure"]}')
    return 0


def add_dataset_commands(sub) -> None:
    """Add ``dataset`` and ``testseq`` to the ``motion`` group's subparsers action."""
    d = sub.add_parser('dataset', help='(deformed DRR, displacement field) training pairs, sharded',
                       description='Random diffeomorphic fields, the deformed non-contrast DRR for the fixed C-arm '
                                   'pose, optional guidewire and noise; sharded .npz + manifest.json; resumable; '
                                   'one worker process per core.')
    d.add_argument('--samples', type=int, default=18000, help='number of samples (default 18000, as the paper)')
    d.add_argument('--out', required=True, help='output folder (an existing dataset there is completed)')
    d.add_argument('--seed', type=int, default=0, help='seed of the random fields and noise (default 0)')
    d.add_argument('--shard-size', type=int, default=250, help='samples per shard file (default 250)')
    d.add_argument('--workers', type=int, default=2, help='worker processes (default 2; 0: in this process)')
    d.add_argument('--image-size', type=int, default=128, help='64, 128 (default) or 256 pixels')
    d.add_argument('--max-amplitude', type=float, default=25.0, help='max velocity amplitude, mm (default 25)')
    d.add_argument('--sigma-mm', type=float, nargs=2, default=None, metavar=('LO', 'HI'),
                   help='range of the kernels\' standard deviations, mm (default 25 80)')
    d.add_argument('--control-points', type=int, nargs=2, default=None, metavar=('LO', 'HI'),
                   help='range of the number of kernels (default 3 10)')
    d.add_argument('--wire-probability', type=float, default=0.5, help='share of samples with a guidewire')
    d.add_argument('--noise-probability', type=float, default=0.9, help='share of samples with quantum noise')
    d.add_argument('--whole-roi', action='store_true',
                   help='place and normalise the random kernels over the whole ROI instead of the vein focus box')
    d.add_argument('--moving-bones', action='store_true',
                   help='let the random fields move the skeleton and body wall too (no sliding weight map)')
    d.add_argument('--prior-probability', type=float, default=0.0, metavar='P',
                   help='share of samples drawn from the physiological breathing prior (the simulator\'s sliding '
                        'breathing model with randomised amplitudes, lags and falloffs; their whole 3D field is a '
                        'training target); default 0: random fields only, as the paper')
    d.add_argument('--biplane-lao', type=float, default=None, metavar='DEG',
                   help='biplane: render every sample in a second C-arm at this LAO angle too (0: frontal, AP); '
                        'a network trained on it takes both frames and sees all three axes (default: one view)')
    d.add_argument('--lao', type=float, default=90.0,
                   help='C-arm LAO angle, deg (default 90: lateral, the plane of breathing motion)')
    d.add_argument('--cranial', type=float, default=0.0, help='C-arm cranial angle, deg (default 0)')
    d.add_argument('--quiet', action='store_true', help='no progress bar')
    d.add_argument('--json', action='store_true', help='print one JSON object')
    d.set_defaults(func=cmd_dataset)
    t = sub.add_parser('testseq', help='breathing test sequence with ground-truth centerlines and mesh',
                       description='Render 5 breathing cycles (50 frames) of the breathing model, with the true '
                                   'displacement field, displaced centerlines and vessel mesh of the liver tree.')
    t.add_argument('--out', required=True, help='output folder')
    t.add_argument('--frames', type=int, default=50, help='frames (default 50, as the paper)')
    t.add_argument('--cycles', type=float, default=5.0, help='breathing cycles covered (default 5)')
    t.add_argument('--seed', type=int, default=0, help='noise seed')
    t.add_argument('--image-size', type=int, default=128, help='64, 128 (default) or 256 pixels')
    t.add_argument('--dose', type=float, default=4e5, help='unattenuated photons per mm^2 (default 4e5)')
    t.add_argument('--lao', type=float, default=90.0,
                   help='C-arm LAO angle, deg (default 90: lateral, the plane of breathing motion)')
    t.add_argument('--cranial', type=float, default=0.0, help='C-arm cranial angle, deg (default 0)')
    t.add_argument('--quiet', action='store_true', help='no progress bar')
    t.add_argument('--json', action='store_true', help='print one JSON object')
    t.set_defaults(func=cmd_testseq)


def add_train_command(sub) -> None:
    from .core.train_config import TrainConfig
    d = TrainConfig()
    p = sub.add_parser('train', help='train the motion network on a dataset (resumable)',
                       description='Train the 2D-encoder / back-projection / 3D-decoder network with the in-plane '
                                   'MSE loss. Writes checkpoint.pt (resume: run the same command again), best.pt '
                                   'and final.pt model files, log.csv, loss.png and training.json to --out.')
    p.add_argument('--data', required=True, help='dataset folder of `gwnav motion dataset`')
    p.add_argument('--out', required=True, help='output folder')
    p.add_argument('--epochs', type=float, default=d.epochs,
                   help=f'passes over the training split (default {d.epochs:g})')
    p.add_argument('--batch-size', type=int, default=d.batch_size, help=f'default {d.batch_size}')
    p.add_argument('--lr', type=float, default=d.lr, help=f'peak Adam learning rate (default {d.lr:g})')
    p.add_argument('--warmup', type=int, default=d.warmup_steps, help=f'warm-up steps (default {d.warmup_steps})')
    p.add_argument('--seed', type=int, default=d.seed, help=f'seed of the weights and batches (default {d.seed})')
    p.add_argument('--threads', type=int, default=d.threads, help='torch threads (default 1)')
    p.add_argument('--width', type=float, default=1.0, help='channel-width multiplier of the network (default 1)')
    p.add_argument('--val-shards', type=int, default=d.val_shards, help='last shards held out (default 2)')
    p.add_argument('--val-samples', type=int, default=d.val_samples, help='validation samples (default 250)')
    p.add_argument('--eval-every', type=int, default=d.eval_every_steps, help='steps between validations')
    p.add_argument('--checkpoint-every', type=int, default=d.checkpoint_every_steps, help='steps between checkpoints')
    p.add_argument('--log-every', type=int, default=d.log_every_steps, help='steps between log rows')
    p.add_argument('--max-minutes', type=float, default=None, help='stop with a checkpoint after this wall time')
    p.add_argument('--max-steps', type=int, default=None, help='stop with a checkpoint after this many steps')
    p.add_argument('--init-from', default=None, help='model file whose weights start the run (fine-tuning)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(func=cmd_train)


def add_eval_command(sub) -> None:
    p = sub.add_parser('eval', help='TRE of a motion network on the breathing test sequence',
                       description='Predict the displacement field from every frame of the breathing test sequence '
                                   '(5 cycles, 50 frames, never used in training); TRE of the hepatic-vein '
                                   'centerlines and mesh, per axis, against the uncorrected displacement; '
                                   'inference time on one core. Writes motion_eval.json and motion_eval.png. '
                                   'With --patients N, also the same on N held-out breathing patients (per '
                                   'patient and pooled; motion_eval_patients.png).')
    p.add_argument('--model', default=str(DEFAULT_MODEL), help='model file (default: the shipped weights)')
    p.add_argument('--sequence', default=None,
                   help='test-sequence folder (default: render it into OUT/testseq for the model\'s C-arm pose)')
    p.add_argument('--out', default='out/motion_eval', help='output folder (default out/motion_eval)')
    p.add_argument('--frames', type=int, default=None, help='evaluate an evenly spaced subset of N frames')
    p.add_argument('--seed', type=int, default=0, help='noise seed of a rendered sequence (default 0)')
    p.add_argument('--along-ray', choices=('auto', 'zero', 'keep'), default='auto',
                   help='along-ray component of the prediction: auto (default: kept for a biplane network, which '
                        'sees it, zero for one view, which cannot), zero or keep')
    p.add_argument('--patients', type=int, default=0, metavar='N',
                   help='also evaluate N held-out breathing patients (0, the default: off): periods 3-6 s, IS '
                        '8-25 mm, AP 2-12 mm, LR 0-4 mm, axis lags, irregular cycles, drift; seeds 10000+i, '
                        'kept for testing. Their sequences are rendered into --patients-dir and reused when '
                        'present with the same configuration; adds held_out_patients to the JSON and '
                        'motion_eval_patients.png')
    p.add_argument('--patient-frames', type=int, default=50, metavar='F',
                   help='frames per patient over 5 nominal breathing cycles (default 50)')
    p.add_argument('--patients-dir', default=None, metavar='DIR',
                   help='folder of the patients\' sequences, one subfolder per patient (default OUT/patients)')
    p.add_argument('--precision', choices=('auto', 'bf16', 'fp32'), default='auto',
                   help='inference precision, timed and evaluated: auto (default: bf16 where the CPU has native '
                        'bf16 convolutions, else fp32), bf16 or fp32')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(func=cmd_eval)


def register_motion(subparsers) -> argparse.ArgumentParser:
    """The ``motion`` group; returns its parser."""
    p = subparsers.add_parser('motion', help='3D vessel motion from fluoroscopy: data, training, evaluation',
                              description='Motion network: training pairs, the breathing test sequence, '
                                          'training and evaluation.')
    sub = p.add_subparsers(dest='motion_command', metavar='COMMAND')
    add_dataset_commands(sub)
    add_train_command(sub)
    add_eval_command(sub)
    return p
