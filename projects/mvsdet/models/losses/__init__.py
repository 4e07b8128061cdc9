from .rotated_iou_3d_loss_cpu import RotatedIoU3DLossCPU

__all__ = ['RotatedIoU3DLossCPU']
