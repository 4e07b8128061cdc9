from .load_multiview_images import LoadMultiViewImages
from .multiview_global_rotation import MultiViewGlobalRotation
from .multiview_horizontal_flip import MultiViewHorizontalFlip
from .multiview_photometric_jitter import MultiViewPhotometricJitter
from .multiview_resize_pad import MultiViewResizePad
from .multiview_sample_views import MultiViewSampleViews
from .pack_multiview_inputs import PackMultiViewInputs
from .volume_origin import VolumeOrigin

__all__ = ['LoadMultiViewImages', 'MultiViewGlobalRotation', 'MultiViewHorizontalFlip',
           'MultiViewPhotometricJitter', 'MultiViewResizePad', 'MultiViewSampleViews',
           'PackMultiViewInputs', 'VolumeOrigin']
