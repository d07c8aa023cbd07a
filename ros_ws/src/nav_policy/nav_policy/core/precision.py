"""The learner's torch options: fp32 matmul precision on the CPU, and the implementations of the SAC update.

Shared by the training (:mod:`.training`) and its benchmark (:mod:`.bench`).
"""
from __future__ import annotations

import contextlib

#: fp32 matmul modes of torch's oneDNN CPU backend: 'ieee' (float32) or 'bf16' (bfloat16 products, float32
#: accumulation; native on CPUs with AVX512-BF16 / AMX); 'auto' is 'bf16' where it is native, 'ieee' elsewhere
MATMUL_PRECISIONS = ('auto', 'ieee', 'bf16')
#: how the learner computes SAC's gradient step (SacConfig.update): core/sac_update.py, or SB3's SAC.train
SAC_UPDATES = ('fused', 'sb3')


def check_matmul_precision(mode: str, what: str = 'matmul precision') -> None:
    """A ``ValueError`` naming ``what`` unless ``mode`` is one of :data:`MATMUL_PRECISIONS`."""
    if mode not in MATMUL_PRECISIONS:
        raise ValueError(f'{what} must be one of {MATMUL_PRECISIONS}, got {mode!r}')


def resolve_matmul_precision(mode: str) -> str:
    """The matmul mode ``mode`` runs at: 'auto' becomes 'bf16' on a CPU with native bfloat16, 'ieee' elsewhere."""
    check_matmul_precision(mode)
    if mode == 'auto':
        return 'bf16' if native_bf16() else 'ieee'
    return mode


@contextlib.contextmanager
def matmul_precision(mode: str):
    """Run the block with torch's CPU fp32 matmuls (``Linear`` layers) at ``mode`` (resolved by
    :func:`resolve_matmul_precision`); restores the previous mode."""
    import torch
    mode = resolve_matmul_precision(mode)
    if mode == 'bf16' and not native_bf16():
        raise ValueError("matmul precision 'bf16' needs a CPU with native bfloat16 (AVX512-BF16 or AMX); "
                         "this one has none: use 'ieee'")
    backend = torch.backends.mkldnn.matmul
    before = backend.fp32_precision
    backend.fp32_precision = mode
    try:
        yield
    finally:
        backend.fp32_precision = before


def native_bf16() -> bool:
    """Whether oneDNN runs bfloat16 natively on this CPU (the motion network's inference asks the same)."""
    from fluoro_motion.core.inference import native_bf16 as motion_native_bf16
    return motion_native_bf16()
