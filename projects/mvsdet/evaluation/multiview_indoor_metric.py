"""mmdet3d's IndoorMetric with the mean taken over the classes the split's GT contains."""
from typing import Dict

import numpy as np
from mmdet3d.evaluation.metrics import IndoorMetric
from mmdet3d.registry import METRICS
from mmengine.logging import MMLogger, print_log


@METRICS.register_module()
class MultiViewIndoorMetric(IndoorMetric):
    """IndoorMetric whose ``mAP_<thr>`` / ``mAR_<thr>`` average the classes present in the GT.

    mmdet3d gives a class that is predicted but absent from every GT box of the split an AP of NaN
    (0 positives), so on a split without, say, curtains its mean is NaN although the other classes
    have APs. Here the means are over the classes with at least one GT box (named in the log, with
    those left out); the per-class ``<class>_AP_<thr>`` / ``_rec_`` figures stay as mmdet3d gives
    them. ``num_classes_evaluated`` records how many classes the means cover.
    """

    def compute_metrics(self, results: list) -> Dict[str, float]:
        ret = super().compute_metrics(results)
        classes = list(self.dataset_meta['classes'])
        present = sorted({int(l) for ann, _ in results
                          for l in np.asarray(ann['gt_labels_3d']).reshape(-1) if l >= 0})
        names = [classes[i] for i in present]
        absent = [c for i, c in enumerate(classes) if i not in present]
        for thr in self.iou_thr:
            for mean_key, cls_key in ((f'mAP_{thr:.2f}', 'AP'), (f'mAR_{thr:.2f}', 'rec')):
                vals = [ret.get(f'{c}_{cls_key}_{thr:.2f}', 0.0) for c in names]
                ret[mean_key] = float(np.mean(vals)) if vals else float('nan')
        ret['num_classes_evaluated'] = float(len(names))
        print_log(f'MultiViewIndoorMetric: means over the {len(names)} of {len(classes)} classes '
                  f'with GT boxes in this split'
                  + (f' (left out, no GT box: {", ".join(absent)})' if absent else '') + ': '
                  + ', '.join(f'mAP_{t:.2f} {ret[f"mAP_{t:.2f}"]:.4f}' for t in self.iou_thr),
                  logger=MMLogger.get_current_instance())
        return ret
