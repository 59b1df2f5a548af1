"""Referencing: the targets detected on the photos become marks of named points.

``loop.reference`` orients the photos from coded targets or seed marks
through ``solver.pipeline.solve`` and names every other target from the
predictions of known points or as a new point seen on three or more photos
(``matching``); ``photos.detect_photos`` runs the detector over a project's
photos.  One layer above the pipeline (it calls the solve), below the command
line.
"""
from .loop import SOURCES, Referencing, reference  # noqa: F401
