from .multiview_data_preprocessor import MultiViewDataPreprocessor
from .multiview_det3d_dataset import MultiViewDet3DDataset
from .transforms import (LoadMultiViewImages, MultiViewResizePad, MultiViewSampleViews,
                         PackMultiViewInputs, VolumeOrigin)

__all__ = ['MultiViewDataPreprocessor', 'MultiViewDet3DDataset', 'LoadMultiViewImages',
           'MultiViewResizePad', 'MultiViewSampleViews', 'PackMultiViewInputs', 'VolumeOrigin']
