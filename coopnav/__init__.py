"""coopnav — cooperative UAV navigation: simulator, datasets, pipelines, CLI.

``coopnav`` glues the two standalone packages together: ``vision`` (detection and tracking of
a cooperative UAV in camera frames) and ``filters`` (error-state EKFs and factor graphs). It
owns geodesy and frames, the flight dataset format, the simulator, scenario presets, pipelines,
Monte Carlo campaigns, reports and the command line. Conventions: DESIGN §3 and
``docs/conventions.md``.
"""

__version__ = "0.1.0"
