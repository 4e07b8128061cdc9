from .naive_backprojector import NaiveBackprojector
from .pssw_backprojector import PSSWBackprojector

__all__ = ['NaiveBackprojector', 'PSSWBackprojector']
