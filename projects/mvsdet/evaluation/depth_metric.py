from typing import Sequence

import torch
from mmdet3d.registry import METRICS
from mmengine.evaluator import BaseMetric


@METRICS.register_module()
class DepthMetric(BaseMetric):
    """Depth quality of the predicted expected depth, and PSNR of rendered target views.

    Reads ``pred_depth`` / ``gt_depth`` (N, h, w) from each data sample (the detector puts GT
    depth at the feature map's pixel centres). Pixels count where GT > 0 and finite. Reports
    ``depth_rmse`` (metres, over all valid pixels of all scenes: sqrt of the pooled mean squared
    error), ``depth_absrel`` (pooled mean |pred - gt| / gt), ``depth_rmse_best_constant`` (the
    RMSE of the best single constant depth on the same pixels, i.e. the GT's pooled standard
    deviation: a depth that learned nothing scores no better) and, when samples carry
    ``render_psnr``, its mean.
    """

    default_prefix = ''

    def process(self, data_batch, data_samples: Sequence[dict]) -> None:
        for s in data_samples:
            r = {}
            if 'pred_depth' in s and 'gt_depth' in s:
                p, g = s['pred_depth'].float().cpu(), s['gt_depth'].float().cpu()
                ok = torch.isfinite(g) & (g > 0)
                err = (p - g)[ok]
                gv = g[ok].double()
                r.update(sq=float((err ** 2).sum()), rel=float((err.abs() / g[ok]).sum()),
                         n=int(ok.sum()), g1=float(gv.sum()), g2=float((gv * gv).sum()))
            if 'render_psnr' in s:
                r['psnr'] = float(s['render_psnr'])
            self.results.append(r)

    def compute_metrics(self, results) -> dict:
        out = {}
        n = sum(r.get('n', 0) for r in results)
        if n:
            out['depth_rmse'] = (sum(r['sq'] for r in results if 'n' in r) / n) ** 0.5
            out['depth_absrel'] = sum(r['rel'] for r in results if 'n' in r) / n
            g1 = sum(r['g1'] for r in results if 'n' in r) / n
            g2 = sum(r['g2'] for r in results if 'n' in r) / n
            out['depth_rmse_best_constant'] = max(g2 - g1 * g1, 0.0) ** 0.5
        psnr = [r['psnr'] for r in results if 'psnr' in r]
        if psnr:
            out['render_psnr'] = sum(psnr) / len(psnr)
        return out
