"""Checkpoint checks for tools/train.py and tools/test.py.

mmengine loads every checkpoint with ``strict=False`` and only logs what did not fit, so testing an
ImVoxelNet checkpoint with the MVSDet config scores a randomly initialised depth neck, and a corrupt
file fails inside the unpickler without naming itself. These helpers turn both into one clear error.
"""
import os.path as osp
from typing import Dict, Iterable

import torch

# modules that exist only for training: a checkpoint may have them or not whatever the config says
TRAINING_ONLY_PREFIXES = ('render_head.',)


def read_checkpoint(path: str, flag: str) -> dict:
    """Load a checkpoint on the CPU, or raise a ValueError / FileNotFoundError naming ``path`` and
    the argument ``flag`` it came from. -> the checkpoint dict (with a ``state_dict``)."""
    if not osp.isfile(path):
        raise FileNotFoundError(f'{flag} {path}: no such checkpoint file')
    try:
        ckpt = torch.load(path, map_location='cpu', weights_only=False)
    except Exception as e:  # noqa: BLE001 - UnpicklingError, zip reader errors, EOFError, ...
        first = str(e).splitlines()[0] if str(e) else ''
        raise ValueError(f'{flag} {path} is not a readable checkpoint (corrupt or truncated?): '
                         f'{type(e).__name__}: {first}') from None
    if isinstance(ckpt, dict) and 'state_dict' not in ckpt and ckpt and \
            all(isinstance(v, torch.Tensor) for v in ckpt.values()):
        ckpt = dict(state_dict=ckpt)  # a bare state dict
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get('state_dict'), dict):
        raise ValueError(f'{flag} {path}: expected an mmengine checkpoint (a dict with '
                         f'"state_dict"), got {type(ckpt).__name__}')
    return ckpt


def _strip(keys: Iterable[str]) -> Dict[str, str]:
    return {k[len('module.'):] if k.startswith('module.') else k: k for k in keys}


def checkpoint_mismatch(model_state: Dict[str, torch.Tensor],
                        ckpt_state: Dict[str, torch.Tensor]) -> dict:
    """What does not fit between a model's and a checkpoint's state dicts, training-only modules
    aside. -> dict(missing=[keys], unexpected=[keys], shape=[(key, model shape, ckpt shape)])."""
    m, c = _strip(model_state), _strip(ckpt_state)

    def used(k):
        return not k.startswith(TRAINING_ONLY_PREFIXES)

    missing = sorted(k for k in m if k not in c and used(k))
    unexpected = sorted(k for k in c if k not in m and used(k))
    shape = sorted((k, tuple(model_state[m[k]].shape), tuple(ckpt_state[c[k]].shape))
                   for k in m if k in c and used(k)
                   and tuple(model_state[m[k]].shape) != tuple(ckpt_state[c[k]].shape))
    return dict(missing=missing, unexpected=unexpected, shape=shape)


def check_checkpoint_fits(model: torch.nn.Module, ckpt: dict, path: str, flag: str,
                          allow_flag: str = None) -> None:
    """Raise a ValueError naming ``path`` when the checkpoint's weights do not fit ``model``
    (missing keys, unexpected keys or other shapes), listing the first of each."""
    model = getattr(model, 'module', model)  # DDP / MMDistributedDataParallel
    bad = checkpoint_mismatch(model.state_dict(), ckpt['state_dict'])
    if not any(bad.values()):
        return
    parts = []
    for name in ('missing', 'unexpected'):
        if bad[name]:
            parts.append(f'{len(bad[name])} {name} keys ({", ".join(bad[name][:3])}'
                         f'{", ..." if len(bad[name]) > 3 else ""})')
    if bad['shape']:
        k, a, b = bad['shape'][0]
        parts.append(f'{len(bad["shape"])} keys of another shape ({k}: model {list(a)}, '
                     f'checkpoint {list(b)})')
    hint = f'; pass {allow_flag} to load the parts that fit on purpose' if allow_flag else ''
    raise ValueError(f'{flag} {path} does not fit the model of this config: '
                     + '; '.join(parts) + hint)


def load_checked(model: torch.nn.Module, path: str, flag: str) -> dict:
    """Load the checkpoint at ``path`` into ``model`` after :func:`check_checkpoint_fits` (so a
    checkpoint of another model is an error naming it, not random weights; training-only modules
    may be absent on either side). ``module.`` prefixes are stripped. -> the checkpoint dict."""
    ckpt = read_checkpoint(path, flag)
    check_checkpoint_fits(model, ckpt, path, flag)
    state = {k: ckpt['state_dict'][orig] for k, orig in _strip(ckpt['state_dict']).items()}
    getattr(model, 'module', model).load_state_dict(state, strict=False)
    return ckpt


def release_checkpoint(ckpt: dict, drop_training_only: bool = True, **meta) -> dict:
    """The part of a training checkpoint a release needs: the weights (``module.`` prefixes of a
    wrapped model removed; training-only modules dropped when ``drop_training_only``) and the
    ``meta`` (mmengine's, plus ``meta``'s keys: config text, commit, scores, ...). The optimizer,
    scheduler and message-hub states are left out, so ``tools/test.py`` loads the result as it
    is but a run cannot resume from it. ckpt: as :func:`read_checkpoint` returns it."""
    state = {k: ckpt['state_dict'][orig] for k, orig in _strip(ckpt['state_dict']).items()
             if not (drop_training_only and k.startswith(TRAINING_ONLY_PREFIXES))}
    return dict(meta=dict(ckpt.get('meta') or {}, **meta), state_dict=state)
