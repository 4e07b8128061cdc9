import torch
from mmdet3d.registry import MODELS
from mmengine.model import BaseDataPreprocessor


@MODELS.register_module()
class MultiViewDataPreprocessor(BaseDataPreprocessor):
    """Normalise and stack multi-view batches.

    In: ``data['inputs']``: per scene a dict from ``PackMultiViewInputs`` (a list of them, or
    mmengine's ``pseudo_collate`` dict of per-scene lists).
    Out: ``inputs`` dict of batched tensors on the model's device:
      ``imgs`` (B, N, 3, H, W) float, normalised with ``mean`` / ``std`` (RGB, 0-255 scale);
      ``cam2img`` (B, N, 3, 3) for the input size; ``cam2world`` (B, N, 4, 4) axis-aligned frame;
      ``depths`` (B, N, H, W) and ``target_imgs`` (B, T, 3, h, w) in [0, 1] when present, with
      ``target_cam2img`` / ``target_cam2world``.
    Scenes of one batch must have equal view counts (the samplers always give exactly N).
    """

    def __init__(self, mean=(123.675, 116.28, 103.53), std=(58.395, 57.12, 57.375)):
        super().__init__()
        self.register_buffer('mean', torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer('std', torch.tensor(std).view(1, 3, 1, 1), persistent=False)

    def forward(self, data: dict, training: bool = False) -> dict:
        data = self.cast_data(data)
        inputs = data['inputs']
        if isinstance(inputs, dict):
            # mmengine's pseudo_collate gives a dict of per-scene lists
            keys = list(inputs)
            n = len(inputs[keys[0]])
            inputs = [{k: inputs[k][i] for k in keys} for i in range(n)]
        keys = inputs[0].keys()
        for i, x in enumerate(inputs):
            if x.keys() != keys:
                raise ValueError(f'batch element {i} has inputs {sorted(x)}, expected {sorted(keys)}')
            if x['imgs'].shape[0] != x['cam2img'].shape[0] or \
                    x['imgs'].shape[0] != x['cam2world'].shape[0]:
                raise ValueError(f'batch element {i}: {x["imgs"].shape[0]} images but '
                                 f'{x["cam2img"].shape[0]} intrinsics and '
                                 f'{x["cam2world"].shape[0]} poses')
        shapes = {tuple(x['imgs'].shape) for x in inputs}
        if len(shapes) != 1:
            raise ValueError(f'scenes of one batch need equal view counts and sizes, got {shapes}')
        out = {}
        imgs = torch.stack([x['imgs'] for x in inputs]).float()
        B, N = imgs.shape[:2]
        out['imgs'] = ((imgs.flatten(0, 1) - self.mean) / self.std).view_as(imgs)
        for k in keys:
            if k == 'imgs':
                continue
            v = torch.stack([x[k] for x in inputs])
            out[k] = v.float() / 255.0 if k == 'target_imgs' else v.float()
        return dict(inputs=out, data_samples=data.get('data_samples'))
