from .photometric_warp_loss import PhotometricWarpLoss
from .rotated_iou_3d_loss_cpu import RotatedIoU3DLossCPU

__all__ = ['PhotometricWarpLoss', 'RotatedIoU3DLossCPU']
