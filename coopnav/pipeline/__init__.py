"""End-to-end pipelines on flight folders and recorded sequences.

- :mod:`coopnav.pipeline.track` — the vision front-end on a flight: navigation hints from the
  flight's own data, ``results/track.csv``, the paper's metrics (``coopnav track``).
- :mod:`coopnav.pipeline.sweep` — parameter sweeps (the paper's Figures 13–14,
  ``coopnav sweep``).
- :mod:`coopnav.pipeline.realseq` — the front-end on real footage with ground-truth boxes and
  simulated hints (``coopnav track-sequence``).

Modules are imported on demand (``from coopnav.pipeline.track import run_tracker``): OpenCV
and the flight reader load only when a pipeline runs.
"""
