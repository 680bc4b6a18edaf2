"""The vision front-end on real footage with ground-truth boxes (``coopnav track-sequence``).

A recorded sequence (a video file or a folder of images) has no navigation data, so the hints
the front-end needs are simulated from the ground truth, with errors drawn to follow the seed
paper's statistics. Everything is seeded (``seed``); the same inputs give the same results.

Camera
    A pinhole of ``focal_px`` (default 1000 px, the paper's camera) with the principal point at
    the image centre and no distortion; body axes forward-right-down with the camera looking
    forward (the simulator's mount). The true camera attitude is level, looking north.

Truth
    The box centre of the ground truth ``(x + w/2, y + h/2)`` (xywh: top-left corner and size,
    0-based pixels; YOLO: normalised centre and size, ``class cx cy w h``). A box with a
    non-positive size (or a missing line) is "target absent".

Range hint ("the target's expected size stands in for the range hint")
    ``range = f · target_span_m / w_box``: the range at which a target of the parameters'
    ``target_span_m`` would appear as wide as the box (the box width smoothed by a running
    median over ±0.5 s, since single boxes jitter by ±2 px), times ``1 + N(0, range_noise)``
    per frame (default 3 %, a DGPS range error of a few metres). The database is the first
    frame's crop (below), so only the *ratio* of the ranges matters: it scales the template
    and the morphological element with the target's apparent size.

Attitude hint (paper Tables 3 and 4)
    The relative position is the true LOS times the range, exact; all the hint error is put in
    the tracker's attitude, as the paper found it there. The attitude hint is the truth rotated
    by a yaw error (about the camera's y axis) and a pitch error (about its x axis) that shift
    the predicted pixel by ``e_u``, ``e_v`` (truth − prediction). Each is a first-order
    Gauss–Markov process in pixels with the mean and standard deviation of the chosen flight
    of Table 3 (``profile``; default ``ft1``: e_u 325.2 ± 235.0 px, e_v −4.3 ± 29.2 px) and a
    correlation time chosen so that its change over 1 s has the standard deviation of Table 4
    (ft1: 28.3 px in u, 11.7 px in v): ``τ = −1 / ln(1 − s₄² / (2 σ₃²))`` (ft1: 138 s and 12 s).
    The first value is drawn from the stationary distribution.

Relative velocity hint
    The derivative of the true relative position (centred difference of the median-smoothed
    track over ±0.5 s) plus white noise of ``velocity_noise_mps`` (default 0.1 m/s, a GNSS
    velocity error) per axis.

Template
    The detector's database is the first frame's box with a 4 px margin (the database's
    margin), its centre the box centre, its range the first frame's range hint. Ranges beyond
    a factor ``template_range_factor`` of it have no template (``no_template_for_range``).

Start
    The track starts at the first frame's box (:meth:`vision.tracker.Tracker.start`: the
    template matched within ±3 px of the box centre), the start the peer trackers get; after
    a track loss the detector searches the hinted stripe as on a flight.

Mask
    The top ``mask_top`` rows (default 90: the Anti-UAV overlay text) and the static overlay
    (:func:`overlay_mask`: pixels near-white in every one of the first ``overlay_frames``
    frames — the reticle of the Anti-UAV recordings) are excluded from every search. The
    target's polarity (dark or bright) comes from the first box's template (below).

Replay parameters (:func:`replay_params`, where the caller left the defaults)
    Ground-to-air footage is not the paper's air-to-air setting: the target crosses masts,
    towers, tree lines and cloud edges, and the video runs at 25 Hz instead of 1 Hz. Four
    settings follow from that, each derived rather than tuned (they were worked out on seq18
    and seq40 of the development set; seq05 was held out and stays at 100 % CD):
    line-element hat filters (``hat_shape='lines'``: thin elongated clutter is background),
    the first box's template as an anchor when the track's own template fails
    (``tr_anchor``), the target's polarity from the first box, and a tracking window of
    ±4σ of the hint's one-frame prediction error (:func:`replay_window_px`; 46 × 20 px for
    ft1 at 25 fps). ``replay_defaults=False`` runs the paper's settings instead.

Metrics: the paper's, on frames 1…N−1 (frame 0 gives the start to every tracker alike).

Track deletion: ``N_d`` follows the frame rate with 1 s of coasting
(:meth:`~vision.params.TrackerParams.for_rate`, ``coast_s``; 25 frames at 25 fps) unless set
with ``--set N_d=…``. The hint's attitude-change error grows like Table 4's 1-s figure times
√t, so after ~1 s of coasting the prediction has left the paper's 50×50 window (28 px for
ft1's profile); coasting longer lets the window drift onto clutter (measured on seq18: 3 s
of coasting put the track on the tower's lights).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "HINT_PROFILES",
    "FrameSource",
    "SequenceHints",
    "open_frames",
    "overlay_mask",
    "read_ground_truth",
    "rate_params",
    "replay_params",
    "replay_window_px",
    "run_sequence",
    "simulate_hints",
    "sequence_camera",
    "gm_time_constant",
    "truth_centres",
]

#: Paper Table 3 (mean, std of truth − prediction, detection) and Table 4 (std, tracking),
#: px: ``{profile: ((mu_u, sd_u, mu_v, sd_v), (s4_u, s4_v))}``.
HINT_PROFILES = {
    "ft1": ((325.2, 235.0, -4.3, 29.2), (28.3, 11.7)),
    "ft2": ((383.7, 448.8, -16.8, 67.1), (14.3, 10.5)),
    "ft3": ((247.0, 300.7, -5.3, 20.6), (13.5, 11.1)),
}
#: Body ← camera rotation of a forward-looking camera (camera z = body x, x = body y, y = body z).
C_BC_FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")


# ------------------------------------------------------------------------------ inputs
def read_ground_truth(path: str | os.PathLike, fmt: str = "xywh",
                      image_size: tuple[int, int] | None = None) -> np.ndarray:
    """Ground-truth boxes, one per frame, as ``(x, y, w, h)`` px (NaN rows: target absent).

    Parameters
    ----------
    path : path-like
        Text file, one line per frame in frame order. ``xywh``: ``x y w h`` (top-left corner
        and size, px; commas or blanks). ``yolo``: ``class cx cy w h`` normalised to the image
        size (needs ``image_size``). Empty lines and lines with a non-positive size mean
        "absent"; ``#`` starts a comment.
    fmt : {'xywh', 'yolo'}
    image_size : (width, height), optional

    Raises
    ------
    ValueError
        Naming the file and line: a line that does not parse, a wrong field count.
    """
    if fmt not in ("xywh", "yolo"):
        raise ValueError(f"--gt-format: {fmt!r} must be 'xywh' or 'yolo'")
    if fmt == "yolo" and image_size is None:
        raise ValueError("yolo ground truth needs the image size")
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the ground truth ({exc.strerror})") from None
    rows = []
    for k, line in enumerate(text.splitlines(), start=1):
        s = line.split("#", 1)[0].replace(",", " ").split()
        if not s:
            rows.append((np.nan,) * 4)
            continue
        want = 4 if fmt == "xywh" else 5
        if len(s) != want:
            raise ValueError(f"{p}:{k}: expected {want} numbers ({fmt}), got {len(s)}")
        try:
            vals = [float(x) for x in s]
        except ValueError:
            raise ValueError(f"{p}:{k}: not numbers: {line.strip()!r}") from None
        if not all(math.isfinite(v) for v in vals):
            rows.append((np.nan,) * 4)
            continue
        if fmt == "yolo":
            W, H = image_size
            _, cx, cy, w, h = vals
            x, y, w, h = (cx - w / 2) * W, (cy - h / 2) * H, w * W, h * H
        else:
            x, y, w, h = vals
        rows.append((x, y, w, h) if w > 0 and h > 0 else (np.nan,) * 4)
    if not rows:
        raise ValueError(f"{p}: no ground-truth lines")
    return np.array(rows, dtype=float)


@dataclass
class FrameSource:
    """Frames of a video file or an image folder, read in order (grey uint8)."""

    path: Path
    files: tuple[Path, ...] | None
    fps: float
    size: tuple[int, int]  # (width, height)
    count: int

    def __iter__(self):
        import cv2

        if self.files is not None:
            for f in self.files:
                img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
                yield img  # None when unreadable
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            for _ in range(self.count):
                ok, img = cap.read()
                if not ok:
                    yield None
                    continue
                yield cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        finally:
            cap.release()


def open_frames(path: str | os.PathLike, fps: float | None = None) -> FrameSource:
    """Open a video file or a folder of images (sorted by name).

    Raises
    ------
    ValueError
        Missing path, no images, a video OpenCV cannot open.
    """
    import cv2

    p = Path(path)
    if p.is_dir():
        files = tuple(sorted(f for f in p.iterdir() if f.suffix.lower() in _IMAGE_EXT))
        if not files:
            raise ValueError(f"{p}: no image files ({', '.join(_IMAGE_EXT)})")
        first = None
        for f in files:
            first = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if first is not None:
                break
        if first is None:
            raise ValueError(f"{p}: no readable image")
        return FrameSource(p, files, float(fps or 25.0), (first.shape[1], first.shape[0]),
                           len(files))
    if not p.is_file():
        raise ValueError(f"{p}: no such video file or image folder")
    cap = cv2.VideoCapture(str(p))
    try:
        if not cap.isOpened():
            raise ValueError(f"{p}: OpenCV cannot open this video")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        rate = float(fps or cap.get(cv2.CAP_PROP_FPS) or 25.0)
    finally:
        cap.release()
    if n <= 0 or w <= 0 or h <= 0:
        raise ValueError(f"{p}: the video reports no frames")
    return FrameSource(p, None, rate, (w, h), n)


# ------------------------------------------------------------------------------ hints
def gm_time_constant(sigma: float, step_std_1s: float) -> float:
    """Correlation time (s) of a Gauss–Markov process of std ``sigma`` whose 1-s change has
    std ``step_std_1s``: ``−1 / ln(1 − s² / (2σ²))`` (inf when ``s = 0``)."""
    if not (sigma > 0 and step_std_1s >= 0):
        raise ValueError(f"sigma {sigma}, step_std_1s {step_std_1s}: must be > 0 and >= 0")
    r = step_std_1s**2 / (2.0 * sigma**2)
    if r >= 1.0:
        return 1e-9  # white: the 1-s change is as large as the process allows
    if r == 0.0:
        return math.inf
    return -1.0 / math.log1p(-r)


def sequence_camera(width: int, height: int, focal_px: float = 1000.0):
    """Pinhole camera of the replay (centre principal point, no distortion)."""
    from vision.camera import PinholeCamera

    return PinholeCamera(int(width), int(height), float(focal_px), float(focal_px),
                         (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True)
class SequenceHints:
    """Simulated navigation hints per frame (module docstring).

    Attributes
    ----------
    C_nb : ndarray, shape (N, 3, 3)
        Hinted attitude (body → NED).
    rho_n : ndarray, shape (N, 3)
        Relative position, m (NaN rows where the target is absent).
    rho_n_rate : ndarray, shape (N, 3)
        Relative velocity, m/s.
    range_m : ndarray, shape (N,)
        Range hint, m.
    err_uv : ndarray, shape (N, 2)
        The simulated prediction error (truth − prediction) in px, for checking.
    """

    C_nb: np.ndarray
    rho_n: np.ndarray
    rho_n_rate: np.ndarray
    range_m: np.ndarray
    err_uv: np.ndarray


def _running_median(x: np.ndarray, half: int) -> np.ndarray:
    out = np.full_like(x, np.nan)
    for i in range(x.size):
        w = x[max(0, i - half): i + half + 1]
        w = w[np.isfinite(w)]
        if w.size:
            out[i] = np.median(w)
    return out


def _axis_rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == 0:
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 1:
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def simulate_hints(boxes: np.ndarray, camera, fps: float, rng: np.random.Generator,
                   profile: str = "ft1", target_span_m: float = 0.8,
                   range_noise: float = 0.03, velocity_noise_mps: float = 0.1
                   ) -> SequenceHints:
    """Hints from ground-truth boxes with the paper's error statistics (module docstring).

    Parameters
    ----------
    boxes : ndarray, shape (N, 4)
        ``(x, y, w, h)`` per frame, px (NaN rows: absent).
    camera : PinholeCamera
    fps : float
        Frame rate, Hz.
    rng : numpy.random.Generator
    profile : {'ft1', 'ft2', 'ft3'}
    target_span_m, range_noise, velocity_noise_mps : float
    """
    if profile not in HINT_PROFILES:
        raise ValueError(f"--hint-profile: {profile!r} not in {sorted(HINT_PROFILES)}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: {fps!r} must be > 0")
    b = np.asarray(boxes, dtype=float)
    n = b.shape[0]
    dt = 1.0 / fps
    (mu_u, sd_u, mu_v, sd_v), (s4_u, s4_v) = HINT_PROFILES[profile]
    f = float(camera.fu)
    uv = truth_centres(b)
    present = np.all(np.isfinite(b), axis=1)
    half = max(1, int(round(0.5 * fps)))
    w_s = _running_median(b[:, 2], half)
    range_true = f * target_span_m / w_s
    range_hint = range_true * (1.0 + range_noise * rng.standard_normal(n))
    los_c = np.full((n, 3), np.nan)
    if present.any():
        los_c[present] = camera.unproject(uv[present])
    C_nb_true = np.eye(3)
    rho_true = (C_nb_true @ C_BC_FORWARD @ los_c.T).T * range_true[:, None]
    # Relative velocity: centred difference of the (median-smoothed) track.
    rs = np.stack([_running_median(rho_true[:, k], half) for k in range(3)], -1)
    rate = np.full((n, 3), np.nan)
    for i in range(n):
        a, c = max(0, i - half), min(n - 1, i + half)
        if c > a and np.all(np.isfinite(rs[a])) and np.all(np.isfinite(rs[c])):
            rate[i] = (rs[c] - rs[a]) / ((c - a) * dt)
    rate = rate + velocity_noise_mps * rng.standard_normal((n, 3))
    # Gauss–Markov errors in px.
    err = np.zeros((n, 2))
    for j, (mu, sd, s4) in enumerate(((mu_u, sd_u, s4_u), (mu_v, sd_v, s4_v))):
        tau = gm_time_constant(sd, s4)
        phi = math.exp(-dt / tau) if math.isfinite(tau) else 1.0
        q = sd * math.sqrt(max(1.0 - phi * phi, 0.0))
        x = mu + sd * rng.standard_normal()
        for i in range(n):
            if i:
                x = mu + phi * (x - mu) + q * rng.standard_normal()
            err[i, j] = x
    # The hinted camera is rotated so that the target is predicted at truth − err: a camera
    # believed turned right by a (about its y axis) predicts the target f·tan(a) px further
    # left, so believing it turned by atan(e_u/f) about y and by −atan(e_v/f) about x moves
    # the prediction by −e (checked in tests/coopnav/test_realseq.py).
    C_nb = np.empty((n, 3, 3))
    for i in range(n):
        R = _axis_rot(1, math.atan(err[i, 0] / f)) @ _axis_rot(0, -math.atan(err[i, 1] / f))
        C_nb[i] = C_nb_true @ C_BC_FORWARD @ R @ C_BC_FORWARD.T
    return SequenceHints(C_nb, rho_true, rate, range_hint, err)


def overlay_mask(src: FrameSource, n_frames: int = 50, level: int = 235) -> np.ndarray | None:
    """Burned-in overlay (reticle, text) as the pixels at ``level`` or brighter in every one
    of the first ``n_frames`` frames, dilated by one pixel; None if no frame is readable.

    A recorded overlay is drawn in full white on every frame, while a moving target is
    bright in a few frames only. Static bright background (a lamp, a saturated roof) is
    masked too, which costs nothing: it could only be a false candidate for a bright target.
    """
    import cv2

    lo = None
    for k, img in enumerate(src):
        if k >= n_frames:
            break
        if img is None:
            continue
        lo = img.copy() if lo is None else np.minimum(lo, img)
    if lo is None:
        return None
    m = (lo >= level).astype(np.uint8)
    return cv2.dilate(m, np.ones((3, 3), np.uint8)).astype(bool)


# ------------------------------------------------------------------------------ running
def _template_from_box(frame: np.ndarray, box, margin: int = 4):
    x, y, w, h = (float(v) for v in box)
    H, W = frame.shape
    x0, y0 = int(math.floor(x)) - margin, int(math.floor(y)) - margin
    x1, y1 = int(math.ceil(x + w)) + margin, int(math.ceil(y + h)) + margin
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 - x0 < 3 or y1 - y0 < 3:
        raise ValueError(f"the first frame's box {box} leaves no template inside the image")
    crop = np.ascontiguousarray(frame[y0:y1, x0:x1])
    centre = (x + w / 2.0 - 0.5 - x0, y + h / 2.0 - 0.5 - y0)
    return crop, centre


#: Half-width of the tracking window in standard deviations of the one-frame prediction error.
WINDOW_SIGMAS = 4.0
_REPLAY_KEYS = ("hat_shape", "tr_anchor", "polarity", "W_u_tr", "W_v_tr", "tr_register")


def replay_window_px(profile: str, fps: float, min_wh_px=(0.0, 0.0),
                     max_px: int = 50) -> tuple[int, int]:
    """Tracking window ``(W_u_tr, W_v_tr)`` covering the hint's one-frame prediction error.

    The eq. (4) prediction carries the change of the attitude error over one frame; the
    simulated one (:func:`simulate_hints`) changes by Table 4's 1-s standard deviation
    ``s₄`` times ``√Δt`` (its correlation time is far longer than a frame: a random walk),
    5.7 × 2.3 px at 25 fps for ft1. The window spans ``±WINDOW_SIGMAS`` of that per axis, at
    least the target's size (a window narrower than the box it searches for means nothing),
    at most ``max_px`` (the paper's 50 px, chosen for its 1-Hz frames). A window larger than
    the error only lets the morphological filter find clutter: on the development sequences
    the paper's 50 px in v let it lock onto a mast 30 px above the target.

    Parameters
    ----------
    profile : {'ft1', 'ft2', 'ft3'}
    fps : float
        Frame rate, Hz.
    min_wh_px : (float, float)
        Smallest window (the target's box size), px.
    max_px : int

    Returns
    -------
    (int, int)
        Even window sizes, px.
    """
    if profile not in HINT_PROFILES:
        raise ValueError(f"--hint-profile: {profile!r} not in {sorted(HINT_PROFILES)}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: {fps!r} must be > 0")
    s4 = HINT_PROFILES[profile][1]
    out = []
    for s, lo in zip(s4, min_wh_px):
        half = max(WINDOW_SIGMAS * s / math.sqrt(fps), 0.5 * float(lo), 1.0)
        out.append(int(min(2 * math.ceil(half), max_px)))
    return out[0], out[1]


def replay_params(params, fps: float, profile: str, first_crop: np.ndarray | None = None,
                  first_box=None, keep=()):
    """The tracker's parameters for a replay of ground-to-air footage (``track-sequence``).

    Each is applied only where ``params`` holds the :class:`~vision.params.TrackerParams`
    default and the caller did not name it in ``keep`` (a value the caller set is kept, even
    when it equals the default: ``--set hat_shape=rect``):

    * ``hat_shape='lines'``: line-element hat filters
      (:func:`vision.morphology.line_hat_filter`) for matching and the morphological filter.
      Ground-to-air footage puts the target across masts, towers, tree lines and cloud edges,
      which a rectangle's top-hat keeps at full contrast next to the target (measured on the
      development sequences: the first box's template scores > 0.86 at the true position in
      64 % of the frames with the rectangle, 99 % with the lines, on the one with a tower and
      trees; CD 80 → 94 %).
    * ``tr_anchor=True``: the first box's template (the database's) is tried where the
      track's own template fails (:func:`vision.tracker._anchor_match`): after the target has
      crossed clutter the template cut on it no longer fits.
    * ``polarity``: the first box's (dark or bright, :func:`vision.morphology.
      template_polarity`) rather than each template's own: the target's polarity does not
      change within a recording, while a template cut on clutter (bright treetops around a
      bright target) can read as "unclear" and switch the matching to grey levels.
    * ``W_u_tr``, ``W_v_tr``: :func:`replay_window_px` (the one-frame hint error at the
      video's rate instead of the paper's 1 Hz).
    * ``tr_register=False``: no background registration (:mod:`vision.registration`). The
      replay's attitude hint is the truth plus a drawn error, not a camera's motion, and at
      25–30 frames/s its one-frame error is a few pixels, inside the window above; the
      registration would cost ~1.5 ms a frame where the speed criterion (10× CSRT) is met
      by a thin margin on one sequence.

    Parameters
    ----------
    params : TrackerParams
    fps : float
    profile : str
    first_crop : ndarray, optional
        The first box's template (grey), for the polarity.
    first_box : (x, y, w, h), optional
        The first box, for the smallest window.
    keep : iterable of str
        Parameters the caller set explicitly (never replaced).

    Returns
    -------
    TrackerParams
    """
    from vision.morphology import template_polarity
    from vision.params import TrackerParams

    d = TrackerParams()
    keep = frozenset(keep)

    def free(*names):  # at the default and not set by the caller
        return all(n not in keep and getattr(params, n) == getattr(d, n) for n in names)

    ch: dict[str, Any] = {}
    if free("hat_shape"):
        ch["hat_shape"] = "lines"
    if free("tr_anchor"):
        ch["tr_anchor"] = True
    if free("tr_register"):
        ch["tr_register"] = False
    if free("polarity") and first_crop is not None:
        pol = template_polarity(first_crop)
        if pol in ("dark", "bright"):
            ch["polarity"] = pol
    if free("W_u_tr", "W_v_tr"):
        wh = (0.0, 0.0) if first_box is None else (float(first_box[2]), float(first_box[3]))
        ch["W_u_tr"], ch["W_v_tr"] = replay_window_px(profile, fps, wh, d.W_u_tr)
    return params.replace(**ch)


@dataclass(frozen=True)
class _FirstFrameSelector:
    image: np.ndarray
    range_m: float
    centre_px: tuple[float, float]
    factor: float

    def __call__(self, range_m: float):
        if not (math.isfinite(range_m) and range_m > 0):
            return None
        if not (self.range_m / self.factor <= range_m <= self.range_m * self.factor):
            return None
        return self.image, self.range_m, self.centre_px


def rate_params(params, fps: float, coast_s: float = 3.0, keep=()):
    """``params`` with the frame-count parameters of :meth:`TrackerParams.for_rate` for
    ``fps`` (``N_d``, ``mf_chain_n``), except those named in ``keep`` (set by the caller)."""
    rated = params.for_rate(fps, coast_s)
    keep = set(keep or ())
    return params.replace(**{k: getattr(rated, k) for k in ("N_d", "mf_chain_n")
                             if k not in keep})


def run_sequence(path: str | os.PathLike, gt: str | os.PathLike, gt_format: str = "xywh",
                 params=None, *, seed: int = 0, focal_px: float = 1000.0, mask_top: int = 90,
                 fps: float | None = None, profile: str = "ft1", range_noise: float = 0.03,
                 velocity_noise_mps: float = 0.1, template_range_factor: float = 3.0,
                 set_rate: bool = True, threads: int | None = 1,
                 out: str | os.PathLike | None = None, overlay_frames: int = 50,
                 max_frames: int | None = None, coast_s: float = 1.0, progress: bool = False,
                 replay_defaults: bool = True, explicit=()) -> tuple[list, dict[str, Any]]:
    """Run the front-end on a recorded sequence and score it against its ground truth.

    Parameters
    ----------
    path : path-like
        Video file or image folder.
    gt : path-like
        Ground-truth file (:func:`read_ground_truth`).
    gt_format : {'xywh', 'yolo'}
    params : TrackerParams, optional
        Default: the paper's settings (with ``N_d`` and ``mf_chain_n`` for the frame rate when
        ``set_rate``).
    seed : int
        Seed of the hint errors.
    focal_px, mask_top, fps, profile, range_noise, velocity_noise_mps, template_range_factor
        See the module docstring.
    set_rate : bool
        Replace ``N_d`` and ``mf_chain_n`` by those of ``params.for_rate(fps, coast_s)``
        (not those in ``explicit``).
    coast_s : float
        Coasting time before a track is deleted, s (module docstring).
    replay_defaults : bool
        Apply :func:`replay_params` (line-element hat filters, the anchor template, the
        target's polarity from the first box, the tracking window from the hint statistics)
        to the parameters the caller left at their defaults.
    explicit : iterable of str
        Parameters the caller set explicitly (``--set``): :func:`replay_params` keeps them
        even where they equal the default.
    overlay_frames : int
        Mask the static overlay found in the first this many frames (:func:`overlay_mask`);
        0: no overlay mask.
    max_frames : int, optional
        Process only the first frames (and ground-truth lines).
    threads : int or None
        OpenCV threads while tracking.
    out : path-like, optional
        Write the per-frame results there (the ``track.csv`` format, target ``target``).
    progress : bool

    Returns
    -------
    results : list of TrackResult
        One per frame.
    metrics : dict
        The ``coopnav track`` keys over frames 1…N−1 plus ``sequence``, ``seed``, ``profile``.

    Raises
    ------
    ValueError
        Unreadable inputs (named), ground truth and frames of different lengths, no box in
        the first frame.
    """
    import cv2  # noqa: F401  (fail early with the import error rather than mid-run)

    from vision.metrics import evaluate_arrays
    from vision.params import TrackerParams
    from vision.tracker import TargetInput, Tracker

    src = open_frames(path, fps)
    if max_frames is not None:
        if int(max_frames) < 2:
            raise ValueError(f"max_frames: {max_frames} must be >= 2")
        src = replace(src, count=min(src.count, int(max_frames)),
                      files=None if src.files is None else src.files[: int(max_frames)])
    boxes = read_ground_truth(gt, gt_format, src.size)
    n = src.count
    if max_frames is not None:
        boxes = boxes[:n]
    if boxes.shape[0] < n:
        boxes = np.vstack([boxes, np.full((n - boxes.shape[0], 4), np.nan)])
    elif boxes.shape[0] > n:
        raise ValueError(f"{gt}: {boxes.shape[0]} ground-truth lines for {n} frames of {path}")
    if not np.all(np.isfinite(boxes[0])):
        raise ValueError(f"{gt}:1: the first frame needs a box (it starts every tracker)")
    params = params if params is not None else TrackerParams()
    if set_rate:
        params = rate_params(params, src.fps, coast_s, explicit)
    first = next(iter(src), None)
    if first is None:
        raise ValueError(f"{path}: the first frame is unreadable")
    crop, centre = _template_from_box(first, boxes[0])
    if replay_defaults:
        params = replay_params(params, src.fps, profile, crop, boxes[0], keep=explicit)
    camera = sequence_camera(src.size[0], src.size[1], focal_px)
    rng = np.random.default_rng(seed)
    hints = simulate_hints(boxes, camera, src.fps, rng, profile, params.target_span_m,
                           range_noise, velocity_noise_mps)
    mask = None
    if mask_top > 0:
        mask = np.ones((src.size[1], src.size[0]), bool)
        mask[: int(mask_top)] = False
    if overlay_frames > 0:
        ov = overlay_mask(src, overlay_frames)
        if ov is not None and ov.any():
            mask = (np.ones(ov.shape, bool) if mask is None else mask) & ~ov
    trk = Tracker(params, valid_mask=mask)
    results = []
    selector = None
    elapsed = 0.0
    it = iter(src)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, total=n, desc=f"track {Path(path).name}", unit="frame", leave=False)
    from coopnav.pipeline.track import _Threads

    with _Threads(threads):
        for i, img in enumerate(it):
            if i >= n:
                break
            if i == 0:
                if img is None:
                    raise ValueError(f"{path}: the first frame is unreadable")
                selector = _FirstFrameSelector(crop, float(hints.range_m[0]), centre,
                                               float(template_range_factor))
            r = hints.rho_n[i]
            have = np.all(np.isfinite(r)) and np.isfinite(hints.range_m[i])
            q = hints.rho_n_rate[i]
            target = TargetInput(selector, rho_n=r if have else None,
                                 range_m=float(hints.range_m[i]) if have else None,
                                 rho_n_rate=q if np.all(np.isfinite(q)) else None)
            t = i / src.fps
            t0 = time.process_time()
            if i == 0:
                # The start the peer trackers get: the first box (Tracker.start).
                res = {"target": trk.start(t, img, camera, C_BC_FORWARD, hints.C_nb[i],
                                           "target", target, truth_centres(boxes[:1])[0])}
            else:
                res = trk.step(t, img, camera, C_BC_FORWARD, hints.C_nb[i], {"target": target})
            elapsed += time.process_time() - t0  # CPU time: one core, whatever the load
            results.append(res["target"])
    if len(results) < n:  # a video shorter than it said: the rest are unreadable frames
        n = len(results)
        boxes = boxes[:n]
    if out is not None:
        from coopnav.pipeline.track import write_track_csv

        write_track_csv(out, results, [int(round(i / src.fps * 1e9)) for i in range(n)])
    truth = truth_centres(boxes)
    present = np.all(np.isfinite(boxes), axis=1)
    sl = slice(1, n)
    res1 = results[1:]
    m = evaluate_arrays(
        np.array([r.declared for r in res1], bool), np.array([r.method for r in res1]),
        np.array([r.u for r in res1]), np.array([r.v for r in res1]), present[sl],
        truth[sl, 0], truth[sl, 1], int(sum(r.template_updated for r in res1)), params.tau_pix)
    d = m.to_dict()
    keys = ("frames", "CD", "MD", "FA", "WD", "FA_WD", "N_upd", "err_u_mean_px", "err_u_std_px",
            "err_v_mean_px", "err_v_std_px", "action")
    metrics = {k: d[k] for k in keys}
    metrics["fps"] = n / elapsed if elapsed > 0 else float("nan")
    metrics["ms_per_frame"] = 1e3 * elapsed / n if n else float("nan")
    metrics["params"] = {k: getattr(params, k) for k in _REPLAY_KEYS}
    metrics.update({"n_in": d["n_in"], "n_out": d["n_out"], "n_err": d["n_err"],
                    "table8": d["table8"], "sequence": str(path), "seed": int(seed),
                    "profile": profile, "video_fps": src.fps, "N_d": params.N_d,
                    "hint_err_u_mean_px": float(np.mean(hints.err_uv[:, 0])),
                    "hint_err_v_std_px": float(np.std(hints.err_uv[:, 1]))})
    return results, metrics


def truth_centres(boxes: Sequence) -> np.ndarray:
    """Box centres ``(u, v)`` in the pixel-centre convention (origin at the top-left pixel's
    centre): ``x + w/2 − 0.5``."""
    b = np.asarray(boxes, dtype=float)
    return np.stack([b[:, 0] + b[:, 2] / 2.0 - 0.5, b[:, 1] + b[:, 3] / 2.0 - 0.5], -1)
