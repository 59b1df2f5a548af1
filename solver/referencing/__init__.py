"""Referencing: the targets detected on the photos become marks of named points.

* ``loop.reference``: orients the photos from coded targets or seed marks
  through ``solver.pipeline.solve`` and names every other target from the
  predictions of known points or as a new point seen on three or more photos;
* ``matching``: the geometry of that (pure functions over arrays);
* ``commands``: ``python -m solver detect`` and ``targets-sheet``, and
  ``detect_photos`` (the detector over a project's photos).

One layer above the pipeline (it calls the solve), below the command line.
Nothing is imported here, so that the command line can register its commands
without loading the detector.
"""
