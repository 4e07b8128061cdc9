import warnings

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS


@TRANSFORMS.register_module()
class MultiViewSampleViews(BaseTransform):
    """Choose the source views (detection inputs) and held-out target views (rendering loss).

    Args:
        num_views: source views N.
        num_target_views: target views T, never among the sources (0 = none).
        mode: 'random' (training: uniform without replacement, sorted in time) or 'even'
            (evenly spaced in time, deterministic; targets sit between sources).
        seed: for 'random', None draws from numpy's global RNG (mmengine seeds it per worker); an
            int makes each scene's draw a fixed function of (seed, scene id).

    When a scene has fewer frames than N + T: the T targets are reserved first, the N sources are
    then drawn from the remaining frames **with replacement** and a warning names the scene. A
    scene with no frame left for a source raises an error.

    Adds ``view_idx`` (N,) and ``target_idx`` (T,) frame indices.
    """

    def __init__(self, num_views: int, num_target_views: int = 0, mode: str = 'random',
                 seed: int = None):
        if mode not in ('random', 'even'):
            raise ValueError(f"mode must be 'random' or 'even', got {mode!r}")
        if num_views < 1 or num_target_views < 0:
            raise ValueError('num_views must be >= 1 and num_target_views >= 0')
        self.num_views, self.num_target_views, self.mode, self.seed = \
            num_views, num_target_views, mode, seed

    def _rng(self, results):
        if self.seed is None:
            return np.random
        return np.random.default_rng([self.seed, *map(ord, str(results.get('scene_id', '')))])

    def transform(self, results: dict) -> dict:
        F = len(results['img_paths'])
        N, T = self.num_views, self.num_target_views
        scene = results.get('scene_id', '?')
        if F <= T:
            raise ValueError(f'scene {scene}: {F} frames, but {T} target views were requested and '
                             'at least one frame must remain for the sources')
        if self.mode == 'even':
            if F >= N + T:
                src = np.round(np.linspace(0, F - 1, N)).astype(int) if N > 1 else np.array([0])
                if len(np.unique(src)) < N:  # dense scenes: fall back to exact spacing
                    src = np.arange(N) * (F // N)
                free = np.setdiff1d(np.arange(F), src)
                # targets: the free frames nearest to the midpoints between sources, spread evenly
                tgt = free[np.round(np.linspace(0, len(free) - 1, T + 2)[1:-1]).astype(int)] \
                    if T else np.zeros(0, int)
            else:
                tgt = np.round(np.linspace(0, F - 1, T + 2)[1:-1]).astype(int) if T else \
                    np.zeros(0, int)
                rest = np.setdiff1d(np.arange(F), tgt)
                src = rest[np.floor(np.linspace(0, len(rest), N, endpoint=False)).astype(int)]
                warnings.warn(f'scene {scene}: {F} frames for {N} source + {T} target views; '
                              'sources repeat frames (sampled with replacement)')
        else:
            rng = self._rng(results)
            if F >= N + T:
                pick = rng.choice(F, N + T, replace=False)
                src, tgt = np.sort(pick[:N]), np.sort(pick[N:])
            else:
                tgt = np.sort(rng.choice(F, T, replace=False)) if T else np.zeros(0, int)
                rest = np.setdiff1d(np.arange(F), tgt)
                src = np.sort(rng.choice(rest, N, replace=len(rest) < N))
                warnings.warn(f'scene {scene}: {F} frames for {N} source + {T} target views; '
                              'sources sampled with replacement')
        results['view_idx'] = np.asarray(src, dtype=np.int64)
        results['target_idx'] = np.asarray(tgt, dtype=np.int64)
        return results

    def __repr__(self):
        return (f'{self.__class__.__name__}(num_views={self.num_views}, '
                f'num_target_views={self.num_target_views}, mode={self.mode!r})')
