from .indoor_anchor_free_head import IndoorAnchorFreeHead

__all__ = ['IndoorAnchorFreeHead']
