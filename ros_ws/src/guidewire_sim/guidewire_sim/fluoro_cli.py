"""``gwnav fluoro``: simulated fluoroscopy of the diffdrr CT. ``render`` (PNG frames of a breathing sequence, and a
contact sheet of inhale/exhale, non-contrast beside contrast) and ``bench`` (ms per deformed frame on one core,
accuracy against diffdrr and the reference ray marcher). Heavy imports stay inside the command functions."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

SIZES = (64, 128, 256)
MODES = ('non-contrast', 'contrast')


def _error(msg: str) -> int:
    print(f'gwnav: error: {" ".join(str(msg).split())}', file=sys.stderr)
    return 2


def _check_outputs(args) -> str | None:
    """Where ``render`` writes must be writable before any frame is rendered (nothing half-written)."""
    frames_dir = Path(args.frames_dir)
    if frames_dir.exists() and not frames_dir.is_dir():
        return f'--frames-dir {args.frames_dir}: exists and is not a folder'
    if args.out is not None:
        out = Path(args.out)
        if out.is_dir():
            return f'--out {args.out}: is a directory'
        if out.suffix.lower() != '.png':
            return f'--out {args.out}: must be a .png file'
        if not out.parent.is_dir():
            return f'--out {args.out}: folder {out.parent} does not exist'
    return None


def _check_common(args) -> str | None:
    if args.size not in SIZES:
        return f'--size must be one of {SIZES}'
    if not 1 <= args.threads <= 64:
        return '--threads must be in [1, 64]'
    return None


def _liver_dome_mm():
    """Top of the CT's liver (mean of the liver voxels within 2 mm of its highest one), patient mm."""
    from guidewire_sim.core.imaging.ct import load_ct
    ct = load_ct()
    import numpy as np
    pts = ct.voxel_to_patient(np.argwhere(ct.mask('liver')))
    return pts[pts[:, 2] >= pts[:, 2].max() - 2.0].mean(0)


def cmd_render(args) -> int:
    bad = _check_common(args)
    if bad is None and not 1 <= args.frames <= 2000:
        bad = '--frames must be in [1, 2000]'
    if bad is None and not 0 < args.cycles < 1e6:
        bad = f'--cycles must be a finite number > 0, got {args.cycles}'
    if bad is None and not 0 <= args.dose < 1e15:
        bad = f'--dose must be a finite number >= 0 (0: no quantum noise), got {args.dose}'
    if bad is None:
        bad = _check_outputs(args)
    if bad:
        return _error(bad)
    import numpy as np
    import torch

    from guidewire_sim.core.anatomy.motion_models import BreathingField
    from guidewire_sim.core.imaging.carm import CArm, CArmConfig
    from guidewire_sim.core.imaging.drr import (
        DRRConfig,
        SeparableFieldOnGrid,
        SlabProjector,
        ct_attenuation,
        ct_field_grid,
    )
    from guidewire_sim.core.imaging.fluoro_image import (
        contact_sheet_png,
        display_window,
        photons_per_pixel,
        quantum_noise,
        simulated_wire_shapes,
        to_uint8,
        wire_line_integral,
    )
    torch.set_num_threads(args.threads)
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.image as mpimg
    t0 = time.perf_counter()
    modes = MODES if args.mode == 'both' else (args.mode,)
    carm = CArm(CArmConfig().binned(256 // args.size))
    projectors = {m: SlabProjector(carm, ct_attenuation(DRRConfig(contrast=m == 'contrast')),
                                   DRRConfig(contrast=m == 'contrast', oversample=args.oversample)) for m in modes}
    field = BreathingField.from_ct()
    sampler = SeparableFieldOnGrid(field, ct_field_grid(ct_attenuation(DRRConfig())))
    period = field.config.period_s
    start = period if args.wire else 0.0        # with a wire: one breathing cycle of insertion first
    times = start + np.arange(args.frames) * (args.cycles * period / args.frames)
    sheet_times = np.array([start, start + period / 2.0])     # inhale (level 1), exhale (level 0)
    wires = {}
    if args.wire:
        all_t = np.unique(np.concatenate([times, sheet_times]))
        wires = dict(zip(all_t.round(6), simulated_wire_shapes(all_t, insert_until_s=min(3.0, period))))
    gen = torch.Generator().manual_seed(args.seed)
    photons = photons_per_pixel(carm, args.dose) if args.dose > 0 else None
    windows = {}

    def frame(mode: str, t: float):
        img = projectors[mode].render(sampler.at(float(t)))
        if args.wire:
            img = img + wire_line_integral(carm, wires[round(float(t), 6)])
        clean = img
        if photons is not None:
            img = quantum_noise(img, photons, gen)
        if mode not in windows:
            windows[mode] = display_window(clean)
        return to_uint8(img, windows[mode])

    frames_dir = Path(args.frames_dir)
    try:
        frames_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _error(f'--frames-dir {args.frames_dir}: cannot create ({exc.strerror or exc})')
    files = []
    render_s = []
    for i, t in enumerate(times):
        for m in modes:
            r0 = time.perf_counter()
            png = frame(m, t)
            render_s.append(time.perf_counter() - r0)
            path = frames_dir / f'{m}_{i:03d}.png'
            mpimg.imsave(path, png, cmap='gray', vmin=0, vmax=255)
            files.append(str(path))
    sheet = None
    if args.out:
        sheet = Path(args.out)
        panels = [[frame(m, t) for m in modes] for t in sheet_times]
        columns = list(modes)
        if len(modes) == 2:
            # what the contrast agent adds (noise-free, own window): the enhanced vessels
            diffs = [(projectors['contrast'].render(sampler.at(float(t)))
                      - projectors['non-contrast'].render(sampler.at(float(t)))).numpy() for t in sheet_times]
            win = (0.0, max(float(np.percentile(np.concatenate([d.ravel() for d in diffs]), 99.9)), 1e-3))
            for row, d in zip(panels, diffs):
                row.append(255 - to_uint8(d, win))
            columns.append('contrast minus non-contrast (bright: added)')
        dome = _liver_dome_mm()
        v = [float(carm.project(dome + field.displacement(dome[None], float(t)))[0][0, 1]) for t in sheet_times]
        contact_sheet_png(sheet, panels, ['inhale', 'exhale'], columns,
                          title=f'DRR of the diffdrr CT, breathing model, {args.size}x{args.size}, AP'
                                + (', simulated guidewire' if args.wire else '')
                                + (f', {args.dose:.0f} photons/mm$^2$' if photons else ''),
                          hlines=[(v[0], 'tab:orange', 'liver dome, inhale'), (v[1], 'tab:cyan', 'liver dome, exhale')])
    summary = {'frames': int(args.frames), 'modes': list(modes), 'size': args.size, 'times_s': times.tolist(),
               'frames_dir': str(frames_dir), 'files': len(files), 'sheet': str(sheet) if sheet else None,
               'wire': bool(args.wire), 'dose_per_mm2': args.dose, 'threads': args.threads,
               'ms_per_frame_mean': 1000.0 * float(np.mean(render_s)), 'seconds': time.perf_counter() - t0,
               'geometry': carm.to_dict()}
    (frames_dir / 'render.json').write_text(json.dumps(summary, indent=1))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f'wrote {len(files)} frames to {frames_dir}' + (f' and {sheet}' if sheet else '')
              + f' in {summary["seconds"]:.1f} s ({summary["ms_per_frame_mean"]:.0f} ms per frame with noise)')
    return 0


def cmd_bench(args) -> int:
    bad = _check_common(args)
    if bad is None and not 3 <= args.frames <= 10_000:
        bad = '--frames must be in [3, 10000]'
    if bad:
        return _error(bad)
    import numpy as np
    import torch

    from guidewire_sim.core.anatomy.motion_models import BreathingField
    from guidewire_sim.core.imaging.carm import CArm, CArmConfig
    from guidewire_sim.core.imaging.drr import (
        DRRConfig,
        SeparableFieldOnGrid,
        SlabProjector,
        ct_attenuation,
        ct_field_grid,
        relative_mad,
        render_diffdrr,
        render_reference,
    )
    from guidewire_sim.core.imaging.fluoro_image import photons_per_pixel, quantum_noise, wire_line_integral
    torch.set_num_threads(args.threads)
    cfg = DRRConfig(contrast=args.mode == 'contrast')
    vol = ct_attenuation(cfg)
    carm = CArm(CArmConfig().binned(256 // args.size))
    proj = SlabProjector(carm, vol, cfg)
    field = BreathingField.from_ct()
    sampler = SeparableFieldOnGrid(field, ct_field_grid(vol))
    times = np.arange(args.frames) * (field.config.period_s / args.frames)
    for t in times[:2]:
        proj.render(sampler.at(float(t)))
    total, render_only = [], []
    for t in times:
        t0 = time.perf_counter()
        dvf = sampler.at(float(t))
        t1 = time.perf_counter()
        proj.render(dvf)
        t2 = time.perf_counter()
        total.append(t2 - t0)
        render_only.append(t2 - t1)
    # overlay + noise on top (a straight 200 mm wire through the isocenter)
    iso = np.asarray(carm.config.isocenter_mm)
    wire = iso + np.linspace(-100, 100, 201)[:, None] * np.array([0.3, 0.0, 1.0]) / np.hypot(0.3, 1.0)
    gen = torch.Generator().manual_seed(0)
    img = proj.render(sampler.at(0.0))
    extra = []
    for _ in range(5):
        t0 = time.perf_counter()
        quantum_noise(img + wire_line_integral(carm, wire), photons_per_pixel(carm, 4e5), gen)
        extra.append(time.perf_counter() - t0)
    ms = np.array(total) * 1000.0
    res = {'ms_per_frame': float(np.median(ms)), 'ms_per_frame_min': float(ms.min()),
           'ms_per_frame_p90': float(np.percentile(ms, 90)),
           'ms_render_only': float(np.median(render_only) * 1000.0),
           'ms_wire_and_noise': float(np.median(extra) * 1000.0),
           'resolution': [carm.config.height_px, carm.config.width_px], 'threads': torch.get_num_threads(),
           'frames': int(args.frames), 'mode': args.mode, 'slabs': int(proj.planes.shape[0]),
           'slab_mm': cfg.slab_mm, 'precompute_s': proj.precompute_s,
           'motion': 'BreathingField (one cycle), field on an 8 mm grid'}
    if not args.no_accuracy:
        small = CArm(CArmConfig().binned(4))
        psmall = SlabProjector(small, vol, cfg)
        t0 = time.perf_counter()
        dd = render_diffdrr(small, vol, 'siddon')
        exhale = sampler.at(field.config.period_s / 2.0)
        ref = render_reference(small, vol, exhale)
        res['accuracy'] = {
            'size': list(small.shape),
            'static_vs_diffdrr_siddon_rel_mad': relative_mad(psmall.render(), dd),
            'deformed_vs_reference_rel_mad': relative_mad(psmall.render(exhale), ref),
            'motion_effect_rel_mad': relative_mad(psmall.render(), ref),
            'seconds': time.perf_counter() - t0}
    if args.json:
        print(json.dumps(res))
    else:
        print(f'{res["ms_per_frame"]:.1f} ms per deformed {args.size}x{args.size} frame (median of {args.frames}, '
              f'min {res["ms_per_frame_min"]:.1f}, {res["threads"]} thread), {res["slabs"]} slabs; '
              f'+{res["ms_wire_and_noise"]:.1f} ms wire and noise')
        if 'accuracy' in res:
            a = res['accuracy']
            print(f'accuracy at {a["size"]}: vs diffdrr {100 * a["static_vs_diffdrr_siddon_rel_mad"]:.2f} %, '
                  f'deformed vs reference {100 * a["deformed_vs_reference_rel_mad"]:.2f} % of the dynamic range '
                  f'(motion itself {100 * a["motion_effect_rel_mad"]:.2f} %)')
    return 0


def register_fluoro(subparsers) -> None:
    p = subparsers.add_parser('fluoro', help='simulated fluoroscopy (DRRs) of the CT: frames and speed',
                              description='Simulated fluoroscopy of the diffdrr CT (DRR, guidewire, noise).')
    sub = p.add_subparsers(dest='fluoro_command', metavar='COMMAND')
    r = sub.add_parser('render', help='PNG frames of a breathing sequence (+ inhale/exhale contact sheet)',
                       description='Render the breathing CT: PNG frames per mode, and with --out a contact sheet of '
                                   'the inhale and exhale frames, non-contrast beside contrast.')
    r.add_argument('--frames', type=int, default=16, help='frames (default 16)')
    r.add_argument('--cycles', type=float, default=1.0, help='breathing cycles covered (default 1)')
    r.add_argument('--size', type=int, default=256, help='image size, 64, 128 or 256 (default 256)')
    r.add_argument('--mode', choices=('both',) + MODES, default='both',
                   help='contrast, non-contrast or both (default: %(default)s)')
    r.add_argument('--dose', type=float, default=4e5,
                   help='unattenuated photons per mm^2 (default 4e5; 0: no quantum noise)')
    r.add_argument('--wire', action='store_true', help='draw a guidewire simulated in the breathing liver (T1)')
    r.add_argument('--oversample', type=int, default=1, choices=(1, 2, 3, 4), help='sub-rays per pixel and axis')
    r.add_argument('--seed', type=int, default=0, help='noise seed')
    r.add_argument('--threads', type=int, default=1, help='torch threads (default 1)')
    r.add_argument('--frames-dir', default='out/fluoro', help='folder of the frame PNGs (default out/fluoro)')
    r.add_argument('--out', default=None, help='contact-sheet PNG (e.g. docs/img/fluoro_breathing.png)')
    r.add_argument('--json', action='store_true', help='print one JSON object')
    r.set_defaults(func=cmd_render)
    b = sub.add_parser('bench', help='ms per deformed frame on one core, accuracy vs diffdrr',
                       description='Time the fast renderer on breathing-deformed frames (one torch thread), and '
                                   'check it against diffdrr (static) and the reference ray marcher (deformed).')
    b.add_argument('--size', type=int, default=256, help='image size, 64, 128 or 256 (default 256)')
    b.add_argument('--frames', type=int, default=30, help='timed frames (default 30)')
    b.add_argument('--mode', choices=MODES, default='non-contrast', help='rendering mode (default: %(default)s)')
    b.add_argument('--threads', type=int, default=1, help='torch threads (default 1)')
    b.add_argument('--no-accuracy', action='store_true', help='skip the 64x64 accuracy checks (~5 s)')
    b.add_argument('--json', action='store_true', help='print one JSON object')
    b.set_defaults(func=cmd_bench)
