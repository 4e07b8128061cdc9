from .mobilenet_v2_imagenet import MobileNetV2ImageNet

__all__ = ['MobileNetV2ImageNet']
