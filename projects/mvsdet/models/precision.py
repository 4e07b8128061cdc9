"""Mixed precision for the convolution stacks only (``MVSDet(autocast=...)``).

The model's time goes into convolutions: the 2D backbone and FPN, MVSNeck's matching reduction
and 3D U-Net, the 3D neck and the head's output convolutions. Those run under ``torch.autocast``
at the chosen dtype; what lies between them (camera math, plane-sweep warps, the variance cost,
the sparse lifting, softmaxes, the rasterizer and every loss) gets float32 tensors and runs in
float32, because each stack's outputs are cast back to float32 where the stack ends. That is
narrower than wrapping the whole forward in autocast (what mmengine's ``AmpOptimWrapper`` does on
a GPU), where every matmul and everything computed from a half-precision output would follow.
Inside the stacks the normalisation layers take float32 inputs (:func:`norms_in_float32`), as
mixed-precision training usually keeps batch statistics; on the releases' val batches this made
no measurable difference either way (docs/results.md, "Mixed precision").
"""
import contextlib
import warnings
from typing import Optional, Union

import torch
from torch import nn

AUTOCAST_DTYPES = ('bfloat16', 'float16')


def autocast_dtype(name: Optional[str], owner: str) -> Optional[torch.dtype]:
    """A config's ``autocast`` value (None, 'bfloat16' or 'float16') -> the torch dtype or None;
    anything else raises a ValueError naming ``owner``."""
    if name is None:
        return None
    if name not in AUTOCAST_DTYPES:
        raise ValueError(f'{owner}: autocast must be None or one of {AUTOCAST_DTYPES}, got '
                         f'{name!r}')
    return getattr(torch, name)


def bf16_native() -> bool:
    """Whether oneDNN has native bfloat16 kernels on this CPU (AVX-512 BF16 or AMX). Without them
    a bf16 convolution is emulated and runs tens of times slower than float32 (an AVX2 CPU)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def check_cpu_bf16(dtype: Optional[torch.dtype], device, owner: str) -> None:
    """Warn once per process where ``dtype`` is bfloat16 on a CPU without native kernels."""
    global _warned
    if dtype is torch.bfloat16 and torch.device(device).type == 'cpu' and not _warned \
            and not bf16_native():
        _warned = True
        warnings.warn(f"{owner}: autocast='bfloat16' on a CPU without native bfloat16 kernels "
                      '(oneDNN reports none): the convolutions are emulated, many times slower '
                      'than float32; set model.autocast=None on this machine')


_warned = False


def conv_autocast(dtype: Optional[torch.dtype], device: Union[str, torch.device]):
    """The context a convolution stack runs in: ``torch.autocast`` at ``dtype`` on ``device``'s
    type, or no context at all for None, so that an enclosing autocast (an AMP optimizer
    wrapper's) still applies; a disabled ``torch.autocast`` would switch that one off."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=dtype)


NORMS = (nn.modules.batchnorm._BatchNorm, nn.GroupNorm, nn.LayerNorm)


def _float_inputs(module, args):
    return to_float(args)


def norms_in_float32(module: nn.Module) -> int:
    """Make every normalisation layer in ``module`` cast its inputs to float32 (a forward
    pre-hook): under autocast it then normalises in float32 and the next convolution casts
    down again. -> the number of layers hooked."""
    n = 0
    for m in module.modules():
        if isinstance(m, NORMS):
            m.register_forward_pre_hook(_float_inputs)
            n += 1
    return n


def to_float(x):
    """Tensors (or nested lists / tuples of them) of a reduced float dtype -> float32; others as
    they are. Where a convolution stack ends, so that what follows runs in float32."""
    if isinstance(x, (list, tuple)):
        return type(x)(to_float(t) for t in x)
    if torch.is_tensor(x) and x.dtype in (torch.bfloat16, torch.float16):
        return x.float()
    return x


# MVSDet's parts that hold parameters, in the order the forward runs them
PARAMETER_GROUPS = ('backbone', 'neck', 'depth_neck', 'backprojector', 'neck_3d', 'bbox_head',
                    'render_head')


def compare_gradients(got: dict, want: dict, groups=PARAMETER_GROUPS) -> dict:
    """Two ``{parameter name: gradient}`` dicts -> per group (a name prefix such as 'backbone',
    matched as 'backbone.'): the cosine between the group's gradients concatenated, and the
    L2 norm of their difference relative to ``want``'s, as ``{group: {'cosine', 'rel_l2'}}``.
    A group without parameters in ``want`` is left out. How far a lower precision (or another
    kernel) turns a training step, one number per part of the model."""
    out = {}
    for g in groups:
        keys = [k for k in want if k.startswith(g + '.')]
        if not keys:
            continue
        missing = [k for k in keys if k not in got]
        if missing:
            raise KeyError(f'compare_gradients: {len(missing)} gradients of {g!r} only on one '
                           f'side, e.g. {missing[0]!r}')
        a = torch.cat([got[k].flatten().double() for k in keys])
        b = torch.cat([want[k].flatten().double() for k in keys])
        out[g] = dict(cosine=float(torch.nn.functional.cosine_similarity(a, b, dim=0)),
                      rel_l2=float((a - b).norm() / b.norm().clamp(min=1e-30)))
    return out
