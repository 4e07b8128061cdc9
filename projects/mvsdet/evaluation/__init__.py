from .depth_metric import DepthMetric
from .multiview_indoor_metric import MultiViewIndoorMetric

__all__ = ['DepthMetric', 'MultiViewIndoorMetric']
