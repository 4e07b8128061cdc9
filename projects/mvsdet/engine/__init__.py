from . import compat

compat.apply()

from .learning_curve_hook import LearningCurveHook  # noqa: E402,F401  (after the fixes)
