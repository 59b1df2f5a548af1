"""Reading and writing: the project tables, other programs' formats, images, the report.

Other programs' files: import into and export from the one data model.

* :mod:`.tables` - the project tables (the solver's own CSV folder);
* :mod:`.photomodeler` - PhotoModeler's 2D/3D table exports and status report;
* :mod:`.dbat` - DBAT's XML script projects;
* :mod:`.jaicov` - JAICOV's / AICON's .ior .eor .obc .phc .scale files;
* :mod:`.colmap` - a COLMAP text model with the photos undistorted to pinhole;
* :mod:`.points_csv` - solved points with their precisions as CSV;
* :mod:`.calibration` - a camera calibration file (JSON) for camera libraries;
* :mod:`.outputs` - checking output paths before a solve, writing atomically.

Every reader either returns a whole :class:`~solver.project.Project` or raises
:class:`~solver.project.ProjectError` naming the file, the line and the
column at fault; nothing is imported half-way and nothing is changed on the
way in.  Every output is checked before the work and written atomically
(:mod:`.outputs`).
"""
