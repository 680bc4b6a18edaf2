"""Camera simulator: rendered frames of cooperative targets with truth labels.

Typical use (one renderer per camera, called once per frame)::

    from coopnav.sim.render import Renderer, SceneConfig, FrameInput, TargetPose

    r = Renderer(camera, SceneConfig.from_mapping(scenario.get("camera_scene")), origin.h_m, rng)
    state = r.initial_exposure_state(first_frame)
    for frame in frames:
        image, labels, state = r.render(frame, state)

Frames and units follow DESIGN §3: ``C_nc`` maps camera to NED coordinates, positions are NED
metres, pixels have their origin at the top-left pixel's centre. The modules:

- :mod:`.config` — :class:`SceneConfig` (the scenario's ``camera_scene:`` section);
- :mod:`.scene` — sky, sun, clouds, terrain, tree line, mountains, low wisps;
- :mod:`.target` — the X8 octocopter model and its supersampled rasteriser;
- :mod:`.sensor` — auto-exposure, vignetting, noise, quantisation, motion-blur kernel;
- :mod:`.renderer` — :class:`Renderer` and the frame/label types.
"""

from coopnav.sim.render.config import TERRAIN_TYPES, SceneConfig
from coopnav.sim.render.renderer import (
    BACKGROUND_CLASSES,
    BOX_COVERAGE,
    FrameInput,
    Renderer,
    TargetLabel,
    TargetPose,
)
from coopnav.sim.render.sensor import ExposureState, ae_update
from coopnav.sim.render.target import TargetModel, x8_octocopter

__all__ = [
    "SceneConfig",
    "TERRAIN_TYPES",
    "Renderer",
    "FrameInput",
    "TargetPose",
    "TargetLabel",
    "ExposureState",
    "ae_update",
    "TargetModel",
    "x8_octocopter",
    "BACKGROUND_CLASSES",
    "BOX_COVERAGE",
]
