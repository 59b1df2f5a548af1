"""Numerical methods that know nothing of photogrammetry (the generic Levenberg-Marquardt)."""
