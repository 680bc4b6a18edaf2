"""Whole-flight validation and summary (the logic behind ``coopnav validate DIR``).

:func:`validate_flight` checks every file a flight declares and collects *all* errors (one per
failed check and file) instead of stopping at the first file: flight.yaml, every table and
sensor.yaml of every declared sensor, ground truth, labels, relative and link files, and the
image frames. Beyond the per-file rules of :mod:`coopnav.io.csvio` it checks what needs two
files:

- every frame listed in ``cam<k>/data.csv`` exists; images on disk that are not listed are
  reported; every PNG's header size and bit depth, and a full decode of a sample of frames
  (first, last and about 20 in between), against ``cam<k>/sensor.yaml``;
- each stream's median sample rate against ``rate_hz`` of its sensor.yaml (timestamps in µs or
  ms instead of ns trip it), and its time span against ``duration_s`` of flight.yaml;
- GNSS fixes and link positions within 500 km of the flight origin (lat/lon in radians, or a
  wrong origin, trip it);
- gyro rates against the attitude changes of the ground truth (or of the AHRS): rates in deg/s
  give a ratio of ~57 even when every rate is small enough to pass the range check;
- label targets against flight.yaml and label/ground-truth timestamps against the frame list;
- folders and files that flight.yaml does not declare (data that would be silently ignored).

:func:`summarize_flight` returns, for printing, the vehicles, their sensors and per stream the
row count, duration and rate, the relative/link files, and the image count and size.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from coopnav.io.csvio import check_table_file
from coopnav.io.flight import (
    FLIGHT_YAML,
    Flight,
    FlightMeta,
    check_flight_meta,
    frame_subset_errors,
    label_errors,
    label_pixel_limits,
    png_header,
)
from coopnav.io.schema import (
    SENSOR_YAML_KIND,
    DatasetError,
    resolve_stream,
    sensor_files,
    sensor_prefix,
)
from coopnav.io.yamlio import check_yaml_file

__all__ = ["validate_flight", "summarize_flight", "MAX_DISTANCE_FROM_ORIGIN_M"]

#: GNSS fixes and link positions farther than this from the origin are reported.
MAX_DISTANCE_FROM_ORIGIN_M = 500e3
_EARTH_R = 6371e3
_TIME_MARGIN_NS = 60 * 10**9  # streams may start/stop up to a minute outside [0, duration]
_FRAME_SAMPLES = 20  # frames fully decoded per camera (plus first and last)
_MAX_PER_CHECK = 5  # individually reported frames per image check


class _Validator:
    def __init__(self, root: Path, meta: FlightMeta):
        self.root = root
        self.meta = meta
        self.errors: list[DatasetError] = []

    # -- helpers
    def add(self, errs) -> None:
        self.errors.extend(errs)

    def table(self, rel: str, kind: str, *, required: bool, limits=None):
        path = self.root / rel
        if not path.exists() and not required:
            return None
        cols, errs = check_table_file(path, kind, name=rel, limits=limits)
        self.add(errs)
        # Cross-file checks run on clean tables only: a broken file is reported once.
        return cols if not errs else None

    def yaml(self, rel: str, kind: str, *, required: bool):
        path = self.root / rel
        if not path.exists() and not required:
            return None
        d, errs, _ = check_yaml_file(path, kind, name=rel)
        self.add(errs)
        return d if not errs else None

    # -- cross-file checks
    def time_span(self, rel: str, t: np.ndarray) -> None:
        lo = -_TIME_MARGIN_NS
        hi = int(round(self.meta.duration_s * 1e9)) + _TIME_MARGIN_NS
        bad = np.flatnonzero((t < lo) | (t > hi))
        if bad.size:
            i = int(bad[0])
            self.errors.append(DatasetError(
                rel, i + 2, "t_ns", f"{int(t[i])} ns is outside the flight (0 to duration_s = "
                f"{self.meta.duration_s:g} s, t_ns counted from gps_start)"))

    def rate(self, rel: str, t: np.ndarray, rate_hz: float | None, yaml_rel: str) -> None:
        if rate_hz is None:
            return
        tu = np.unique(t)
        if tu.size < 3:
            return
        dt = float(np.median(np.diff(tu))) * 1e-9
        measured = 1.0 / dt
        if not 0.5 <= measured / rate_hz <= 2.0:
            self.errors.append(DatasetError(
                rel, None, "t_ns", f"median sample interval {dt:.6g} s ({measured:.6g} Hz) "
                f"disagrees with rate_hz {rate_hz:g} of {yaml_rel} (timestamps not in ns?)"))

    def near_origin(self, rel: str, cols) -> None:
        o = self.meta.origin
        dlat = np.radians(cols["lat_deg"] - o.lat_deg)
        dlon = np.radians(cols["lon_deg"] - o.lon_deg) * math.cos(math.radians(o.lat_deg))
        d = _EARTH_R * np.hypot(dlat, dlon)
        bad = np.flatnonzero(d > MAX_DISTANCE_FROM_ORIGIN_M)
        if bad.size:
            i = int(bad[0])
            self.errors.append(DatasetError(
                rel, i + 2, "lat_deg", f"position ({cols['lat_deg'][i]:.6f}, "
                f"{cols['lon_deg'][i]:.6f}) deg is {d[i] / 1e3:.0f} km from the flight origin "
                f"({o.lat_deg:.6f}, {o.lon_deg:.6f}): lat/lon in radians, or a wrong origin?"))

    def gyro_units(self, imu_rel: str, imu, q_rel: str, q) -> None:
        # Compare |integral of w over ~1 s| with the rotation angle between attitudes 1 s apart;
        # both agree within a small factor for any motion, and are ~57x apart for deg/s.
        t_q = q["t_ns"]
        t_w = imu["t_ns"]
        if t_q.size < 3 or t_w.size < 3:
            return
        lo, hi = max(t_q[0], t_w[0]), min(t_q[-1], t_w[-1])
        starts = np.arange(lo, hi - 10**9, 10**9, dtype=np.int64)
        if starts.size < 5:
            return
        qq = np.stack([q["q_w"], q["q_x"], q["q_y"], q["q_z"]], axis=-1)
        qq = qq / np.linalg.norm(qq, axis=-1, keepdims=True)
        i0 = np.clip(np.searchsorted(t_q, starts), 0, t_q.size - 1)
        i1 = np.clip(np.searchsorted(t_q, starts + 10**9), 0, t_q.size - 1)
        dot = np.abs(np.einsum("ij,ij->i", qq[i0], qq[i1]))
        ang = 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
        w = np.stack([imu["w_x"], imu["w_y"], imu["w_z"]], axis=-1)
        ts = (t_w - t_w[0]) * 1e-9
        dts = np.diff(ts)
        cum = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (w[1:] + w[:-1]) * dts[:, None],
                                                           axis=0)])
        ta, tb = (t_q[i0] - t_w[0]) * 1e-9, (t_q[i1] - t_w[0]) * 1e-9
        integ = np.stack([np.interp(tb, ts, cum[:, k]) - np.interp(ta, ts, cum[:, k])
                          for k in range(3)], axis=-1)
        sel = ang > 0.1
        if sel.sum() < 5:
            return
        ratio = float(np.median(np.linalg.norm(integ[sel], axis=-1) / ang[sel]))
        if ratio > 10.0:
            self.errors.append(DatasetError(
                imu_rel, None, "w_x", f"integrated gyro rates are {ratio:.3g} times the attitude "
                f"changes of {q_rel} (57.3 = deg/s where rad/s belong?)"))
        elif ratio < 0.1:
            self.errors.append(DatasetError(
                imu_rel, None, "w_x", f"integrated gyro rates are only {ratio:.3g} times the "
                f"attitude changes of {q_rel}: wrong gyro units?"))

    def frames(self, vehicle: str, cam: str, cols, resolution) -> None:
        import cv2

        csv_rel = f"{vehicle}/{cam}/data.csv"
        data_rel = f"{vehicle}/{cam}/data"
        names = cols["filename"].tolist()
        data_dir = self.root / data_rel
        try:
            present = set(os.listdir(data_dir))
        except (FileNotFoundError, NotADirectoryError):
            present = set()
            if names:
                self.errors.append(DatasetError(data_rel, None, None,
                                                f"missing image folder ({len(names)} frames "
                                                f"listed in {csv_rel})"))
                return
        missing = [i for i, n in enumerate(names) if n not in present]
        for i in missing[:_MAX_PER_CHECK]:
            self.errors.append(DatasetError(csv_rel, i + 2, "filename",
                                            f"frame file missing: {data_rel}/{names[i]}"))
        if len(missing) > _MAX_PER_CHECK:
            self.errors.append(DatasetError(csv_rel, None, "filename",
                                            f"... and {len(missing) - _MAX_PER_CHECK} more "
                                            "listed frames missing"))
        listed = set(names)
        extra = sorted(p for p in present if p not in listed and not p.startswith("."))
        if extra:
            self.errors.append(DatasetError(data_rel, None, None,
                                            f"{len(extra)} file(s) not listed in {csv_rel}, "
                                            f"e.g. {extra[0]}"))
        if resolution is None:
            return
        w, h = resolution
        yaml_rel = f"{vehicle}/{cam}/sensor.yaml"
        bad: list[DatasetError] = []
        exist = [i for i, n in enumerate(names) if n in present]
        for i in exist:
            hdr = png_header(data_dir / names[i])
            if hdr is None:
                continue  # not a PNG: the sampled decode below judges it
            if (hdr[0], hdr[1]) != (w, h) or hdr[2] != 8:
                bad.append(DatasetError(
                    f"{data_rel}/{names[i]}", None, None,
                    f"image is {hdr[0]}x{hdr[1]} px, {hdr[2]}-bit; {yaml_rel} says {w}x{h} "
                    f"(8-bit) (listed on {csv_rel}:{i + 2})"))
        if exist:
            k = max(1, math.ceil(len(exist) / _FRAME_SAMPLES))
            sample = sorted(set(exist[::k]) | {exist[0], exist[-1]})
            for i in sample:
                p = data_dir / names[i]
                img = cv2.imdecode(np.fromfile(p, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
                rel = f"{data_rel}/{names[i]}"
                if img is None:
                    bad.append(DatasetError(rel, None, None, f"unreadable image (listed on "
                                            f"{csv_rel}:{i + 2})"))
                elif img.shape[:2] != (h, w) or img.dtype != np.uint8:
                    msg = (f"image is {img.shape[1]}x{img.shape[0]} px {img.dtype}; {yaml_rel} "
                           f"says {w}x{h} (uint8) (listed on {csv_rel}:{i + 2})")
                    if not any(e.file == rel for e in bad):
                        bad.append(DatasetError(rel, None, None, msg))
        self.errors.extend(bad[:_MAX_PER_CHECK])
        if len(bad) > _MAX_PER_CHECK:
            self.errors.append(DatasetError(data_rel, None, None,
                                            f"... and {len(bad) - _MAX_PER_CHECK} more bad "
                                            "images"))

    def undeclared(self, folder: str, allowed: set[str], what: str) -> None:
        d = self.root / folder if folder else self.root
        if not d.is_dir():
            return
        for entry in sorted(os.listdir(d)):
            if entry.startswith(".") or entry in allowed:
                continue
            rel = f"{folder}/{entry}" if folder else entry
            self.errors.append(DatasetError(rel, None, None, f"not declared in {FLIGHT_YAML} "
                                            f"({what}): its data would be ignored"))

    # -- per vehicle
    def vehicle(self, v) -> None:
        vdir = self.root / v.name
        if not vdir.is_dir():
            self.errors.append(DatasetError(v.name, None, None, "missing vehicle folder"))
            return
        self.undeclared(v.name, set(v.sensors) | {"groundtruth"},
                        f"vehicles[{self.meta.vehicle_names.index(v.name)}].sensors")
        loaded: dict[str, Any] = {}
        for sensor in v.sensors:
            prefix = sensor_prefix(sensor)
            kind_name, yaml_required = SENSOR_YAML_KIND[prefix]
            yaml_rel = f"{v.name}/{sensor}/sensor.yaml"
            y = self.yaml(yaml_rel, kind_name, required=yaml_required)
            required, optional = sensor_files(sensor)
            for stream, req in [(s, True) for s in required] + [(s, False) for s in optional]:
                rel_in_vehicle, kind = resolve_stream(stream)
                rel = f"{v.name}/{rel_in_vehicle}"
                cols = self.table(rel, kind.name, required=req)
                if cols is None:
                    continue
                loaded[stream] = (rel, cols)
                self.time_span(rel, cols["t_ns"])
                if y is not None:
                    rate = y.get("rate_hz")
                    if kind.name in ("gnss_raw", "gnss_sky"):
                        rate = y.get("raw_rate_hz", rate)
                    self.rate(rel, cols["t_ns"], rate, yaml_rel)
                if kind.name == "gnss_fix":
                    self.near_origin(rel, cols)
            if prefix == "cam" and sensor in loaded and self.meta.images:
                res = tuple(y["resolution"]) if y is not None else None
                self.frames(v.name, sensor, loaded[sensor][1], res)
        self.groundtruth(v, loaded)

    def groundtruth(self, v, loaded) -> None:
        gdir = self.root / v.name / "groundtruth"
        if not gdir.is_dir():
            gt = None
        else:
            allowed = {"data.csv", "clock.csv"}
            for cam in v.sensors_of("cam"):
                allowed |= {f"{cam}.csv", f"{cam}.yaml"}
            self.undeclared(f"{v.name}/groundtruth", allowed, "ground-truth files")
            gt_rel = f"{v.name}/groundtruth/data.csv"
            gt = self.table(gt_rel, "groundtruth", required=False)
            if gt is not None:
                self.time_span(gt_rel, gt["t_ns"])
            ck_rel = f"{v.name}/groundtruth/clock.csv"
            ck = self.table(ck_rel, "groundtruth_clock", required=False)
            if ck is not None:
                self.time_span(ck_rel, ck["t_ns"])
            for cam in v.sensors_of("cam"):
                rel = f"{v.name}/groundtruth/{cam}.csv"
                cols = self.table(rel, "groundtruth_cam", required=False)
                frames = loaded.get(cam)
                if cols is not None and frames is not None:
                    self.add(frame_subset_errors(cols["t_ns"], frames[1]["t_ns"], rel,
                                                 frames[0]))
                self.yaml(f"{v.name}/groundtruth/{cam}.yaml", "groundtruth_camera",
                          required=False)
        for imu in v.sensors_of("imu"):
            if imu not in loaded:
                continue
            imu_rel, imu_cols = loaded[imu]
            if gt is not None:
                self.gyro_units(imu_rel, imu_cols, f"{v.name}/groundtruth/data.csv", gt)
            else:
                for ahrs in v.sensors_of("ahrs"):
                    if ahrs in loaded:
                        self.gyro_units(imu_rel, imu_cols, loaded[ahrs][0], loaded[ahrs][1])
                        break

    def labels(self) -> None:
        ldir = self.root / "labels"
        if not ldir.is_dir():
            return
        cams = {v.name: v.sensors_of("cam") for v in self.meta.vehicles}
        self.undeclared("labels", {n for n, c in cams.items() if c}, "labels of vehicles "
                        "with a camera")
        for v in self.meta.vehicles:
            if not cams[v.name] or not (ldir / v.name).is_dir():
                continue
            self.undeclared(f"labels/{v.name}", {f"{c}.csv" for c in cams[v.name]},
                            f"cameras of {v.name}")
            for cam in cams[v.name]:
                rel = f"labels/{v.name}/{cam}.csv"
                if not (self.root / rel).exists():
                    continue
                y_path = self.root / v.name / cam / "sensor.yaml"
                y, yerrs, _ = check_yaml_file(y_path, "camera_sensor")
                limits = label_pixel_limits(*y["resolution"]) if y and not yerrs else None
                cols = self.table(rel, "labels", required=True, limits=limits)
                if cols is None:
                    continue
                frames_rel = f"{v.name}/{cam}/data.csv"
                frames, ferrs = check_table_file(self.root / frames_rel, "cam", name=frames_rel)
                ft = frames["t_ns"] if frames is not None and not ferrs else None
                self.add(label_errors(cols, v, self.meta.vehicle_names, ft, rel, frames_rel))

    def pairs(self) -> None:
        for folder, entries, kind in (("relative", self.meta.relative, "relative"),
                                      ("links", self.meta.links, "link")):
            declared = set()
            for e in entries:
                declared.add(e.file)
                cols = self.table(e.file, kind, required=True)
                if cols is not None:
                    self.time_span(e.file, cols["t_ns"])
                    if kind == "link":
                        self.near_origin(e.file, cols)
            names = {f.split("/", 1)[1] for f in declared if f.count("/") == 1}
            self.undeclared(folder, names, f"{folder} entries")

    def run(self) -> list[DatasetError]:
        for v in self.meta.vehicles:
            self.vehicle(v)
        self.labels()
        self.pairs()
        self.yaml("map.yaml", "city_map", required=False)  # the optional city model
        return self.errors


def validate_flight(root: str | os.PathLike) -> list[DatasetError]:
    """Check a whole flight folder; return every problem found (empty list: valid).

    Parameters
    ----------
    root : path-like
        The flight folder (with ``flight.yaml``).

    Returns
    -------
    list of DatasetError
        Each names the file (relative to ``root``), the line and the field where known.
        If flight.yaml itself is invalid only its errors are returned (nothing else can be
        located without it).
    """
    root = Path(root)
    if not root.is_dir():
        return [DatasetError(str(root), None, None, "not a folder")]
    meta, errs = check_flight_meta(root)
    if meta is None:
        return errs
    return _Validator(root, meta).run()


# ------------------------------------------------------------------------------------ summary
def _stream_stats(rel: str, cols) -> dict[str, Any]:
    t = cols["t_ns"]
    n = int(t.size)
    out: dict[str, Any] = {"file": rel, "rows": n}
    tu = np.unique(t)
    if tu.size != n:
        out["epochs"] = int(tu.size)
    dur = float(t[-1] - t[0]) * 1e-9 if n else 0.0
    out["duration_s"] = dur
    out["rate_hz"] = (tu.size - 1) / dur if dur > 0 else None
    return out


def _try_stats(rel: str, fn) -> dict[str, Any]:
    try:
        return _stream_stats(rel, fn())
    except (DatasetError, ValueError) as e:
        return {"file": rel, "error": str(e)}


def summarize_flight(root: str | os.PathLike) -> dict[str, Any]:
    """What a flight contains, as plain JSON-ready data.

    Returns
    -------
    dict
        ``root``, ``format_version``, ``generator``, ``scenario``, ``seed``, ``duration_s``,
        ``gps_start``, ``origin``; ``vehicles``: name → {``role``, ``sensors``, ``targets``,
        ``streams``: stream → {``file``, ``rows``, [``epochs``], ``duration_s``, ``rate_hz``}
        (or {``file``, ``error``}), ``images``: camera → {``count``, ``width``, ``height``},
        ``labels``: camera → stream stats}; ``relative`` and ``links``: lists of
        {``base``/``rover`` or ``from``/``to``, ``file``, ``rows``, ``duration_s``,
        ``rate_hz``}.

    Raises
    ------
    DatasetError
        If the folder or its flight.yaml is unusable (a broken data file is reported in its
        entry instead).
    """
    fl = Flight.open(root)
    m = fl.meta
    out: dict[str, Any] = {
        "root": str(Path(root)),
        "format_version": m.format_version,
        "generator": {"name": m.generator.name, "version": m.generator.version},
        "scenario": m.scenario,
        "seed": m.seed,
        "duration_s": m.duration_s,
        "gps_start": {"week": m.gps_start.week, "tow_s": m.gps_start.tow_s},
        "origin": {"lat_deg": m.origin.lat_deg, "lon_deg": m.origin.lon_deg,
                   "h_m": m.origin.h_m},
        "vehicles": {},
        "relative": [],
        "links": [],
    }
    for v in m.vehicles:
        streams: dict[str, Any] = {}
        images: dict[str, Any] = {}
        labels: dict[str, Any] = {}
        names = []
        for sensor in v.sensors:
            req, opt = sensor_files(sensor)
            names += list(req) + [s for s in opt if fl.stream_path(v.name, s).exists()]
        gt = ["groundtruth", "groundtruth/clock"] + [f"groundtruth/{c}"
                                                      for c in v.sensors_of("cam")]
        names += [s for s in gt if (fl.root / v.name / resolve_stream(s)[0]).exists()]
        for s in names:
            rel = f"{v.name}/{resolve_stream(s)[0]}"
            streams[s] = _try_stats(rel, lambda s=s, n=v.name: fl.table(n, s))
        for cam in v.sensors_of("cam"):
            entry: dict[str, Any] = {}
            try:
                entry["count"] = int(fl.frame_times(v.name, cam).size)
            except (DatasetError, ValueError) as e:
                entry["error"] = str(e)
            try:
                w, h = fl.sensor_yaml(v.name, cam)["resolution"]
                entry["width"], entry["height"] = int(w), int(h)
            except (DatasetError, ValueError) as e:
                entry.setdefault("error", str(e))
            images[cam] = entry
            lrel = f"labels/{v.name}/{cam}.csv"
            if (fl.root / lrel).exists():
                labels[cam] = _try_stats(lrel, lambda c=cam, n=v.name: fl.labels(n, c))
        out["vehicles"][v.name] = {
            "role": v.role,
            "sensors": list(v.sensors),
            "targets": list(v.targets),
            "streams": streams,
            "images": images,
            "labels": labels,
        }
    for r in m.relative:
        st = _try_stats(r.file, lambda r=r: fl.relative(r.base, r.rover))
        out["relative"].append({"base": r.base, "rover": r.rover, **st})
    for k in m.links:
        st = _try_stats(k.file, lambda k=k: fl.link(k.src, k.dst))
        out["links"].append({"from": k.src, "to": k.dst, **st})
    return out
