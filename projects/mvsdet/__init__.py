"""MVSDet plugin for mmdet3d. Importing it registers every module and applies stack fixes."""
from . import engine  # noqa: F401  (compatibility fixes first: they patch the stack)
from . import datasets, evaluation, models  # noqa: F401

__version__ = '0.1.0'

# What `make setup` checks is registered (tools/misc/check_install.py).
EXPECTED_DATASETS = ['MultiViewDet3DDataset']
EXPECTED_TRANSFORMS = ['MultiViewSampleViews', 'LoadMultiViewImages', 'MultiViewResizePad',
                       'VolumeOrigin', 'PackMultiViewInputs', 'MultiViewPhotometricJitter',
                       'MultiViewGlobalRotation', 'MultiViewHorizontalFlip']
EXPECTED_MODELS = ['MultiViewDataPreprocessor', 'MVSDet', 'MVSNeck', 'PSSWBackprojector',
                   'NaiveBackprojector', 'NeRFDetBackprojector', 'IndoorAnchorFreeHead',
                   'TorchRotatedIoU3DLoss', 'PhotometricWarpLoss', 'MobileNetV2ImageNet',
                   'GaussianRenderHead', 'NeRFRenderHead']
EXPECTED_METRICS = ['DepthMetric', 'MultiViewIndoorMetric']
EXPECTED_HOOKS = ['LearningCurveHook']
