"""Approximations of every photo and point without control (Hattori & Myint).
"""
from .network import approximate  # noqa: F401
