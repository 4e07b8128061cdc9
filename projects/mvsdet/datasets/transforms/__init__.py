from .load_multiview_images import LoadMultiViewImages
from .multiview_resize_pad import MultiViewResizePad
from .multiview_sample_views import MultiViewSampleViews
from .pack_multiview_inputs import PackMultiViewInputs
from .volume_origin import VolumeOrigin

__all__ = ['LoadMultiViewImages', 'MultiViewResizePad', 'MultiViewSampleViews',
           'PackMultiViewInputs', 'VolumeOrigin']
