"""The self-calibrating bundle adjustment: observation equations, normal equations, datum,
precision, blunder detection."""
from .bundle import adjust  # noqa: F401
