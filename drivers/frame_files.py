"""Frames from files: an organized PCD, or a folder with colour, depth and intrinsics.

Two layouts are read:

* an organized ``.pcd`` (fields ``x y z rgb``/``rgba``, row-major = image order, NaN where
  there is no depth), as the PCL test data in ``shared/data/pcl``. The intrinsics are not
  stored there; they are recovered from the points by least squares on
  ``u = fx x/z + cx`` and ``v = fy y/z + cy``;
* a folder with ``color.png`` (8-bit RGB), ``depth.png`` (16-bit, 0 = no depth) and
  ``intrinsics.json`` with ``fx, fy, cx, cy, depth_scale`` (metres per depth unit) and,
  optionally, ``T_base_camera`` (4x4, row-major).

Every failure is a :class:`uvd.FrameError` naming the file and what is wrong.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from uvd.errors import FrameError
from uvd.frame import CameraIntrinsics, RgbdFrame

#: Largest RMS reprojection residual, pixels, accepted when recovering intrinsics.
MAX_INTRINSICS_RMS_PX = 0.5


def load_frame(
    path: str | os.PathLike[str], T_base_camera: NDArray[np.float64] | None = None
) -> RgbdFrame:
    """Load a frame from ``path`` (a ``.pcd`` file or a frame folder)."""
    p = Path(path)
    if not p.exists():
        raise FrameError(f"{p}: no such file or folder (expected a .pcd file or a frame folder)")
    if p.is_dir():
        return load_frame_folder(p, T_base_camera)
    if p.suffix.lower() == ".pcd":
        return load_organized_pcd(p, T_base_camera)
    raise FrameError(
        f"{p}: unsupported input "
        "(expected a .pcd file or a folder with color.png, depth.png, intrinsics.json)"
    )


def _pcd_header(p: Path) -> dict[str, str]:
    header: dict[str, str] = {}
    try:
        with p.open("rb") as f:
            for _ in range(32):
                raw = f.readline()
                if not raw:
                    break
                line = raw.decode("ascii", errors="replace").strip()
                if not line or line.startswith("#"):
                    continue
                key, _, value = line.partition(" ")
                header[key.upper()] = value.strip()
                if key.upper() == "DATA":
                    break
    except OSError as e:
        raise FrameError(f"{p}: cannot read ({e.strerror})") from None
    for key in ("FIELDS", "WIDTH", "HEIGHT", "DATA"):
        if key not in header:
            raise FrameError(f"{p}: not a PCD file (header has no {key} line)")
    return header


def load_organized_pcd(p: Path, T_base_camera: NDArray[np.float64] | None = None) -> RgbdFrame:
    """Load an organized PCD; intrinsics recovered from the points."""
    header = _pcd_header(p)
    fields = header["FIELDS"].split()
    if not {"x", "y", "z"} <= set(fields):
        raise FrameError(f"{p}: PCD has fields {fields}, needs x y z and rgb or rgba")
    if not ({"rgb", "rgba"} & set(fields)):
        raise FrameError(f"{p}: PCD has no colour field (rgb or rgba); fields are {fields}")
    try:
        width, height = int(header["WIDTH"]), int(header["HEIGHT"])
    except ValueError:
        raise FrameError(f"{p}: WIDTH/HEIGHT are not integers") from None
    if height <= 1:
        raise FrameError(
            f"{p}: PCD is not organized (HEIGHT={height}); an image-shaped cloud is needed"
        )

    import open3d as o3d  # local: a heavy import, needed only here

    cloud = o3d.t.io.read_point_cloud(p, remove_nan_points=False, remove_infinite_points=False)
    if "positions" not in cloud.point or "colors" not in cloud.point:
        raise FrameError(f"{p}: PCD could not be decoded (corrupt or truncated data)")
    xyz = cloud.point["positions"].numpy().astype(np.float32)
    rgb = cloud.point["colors"].numpy()
    if xyz.shape[0] != width * height or rgb.shape[0] != width * height:
        raise FrameError(
            f"{p}: PCD holds {xyz.shape[0]} points, "
            f"WIDTH*HEIGHT says {width * height} (corrupt data)"
        )
    if rgb.dtype != np.uint8:
        rgb = np.clip(rgb * (255.0 if rgb.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    xyz = xyz.reshape(height, width, 3)
    color = np.ascontiguousarray(rgb.reshape(height, width, 3))
    intr = recover_intrinsics(xyz, source=str(p))
    z = xyz[..., 2].copy()
    with np.errstate(invalid="ignore"):
        z[~(np.isfinite(z) & (z > 0))] = np.nan
    return RgbdFrame(
        color=color,
        depth_m=z.astype(np.float32),
        intrinsics=intr,
        T_base_camera=T_base_camera,
        timestamp_s=p.stat().st_mtime,
        source=str(p),
    )


def recover_intrinsics(xyz: NDArray[np.float32], source: str = "points") -> CameraIntrinsics:
    """Least-squares pinhole intrinsics from an organized cloud of shape (H, W, 3)."""
    h, w, _ = xyz.shape
    z = xyz[..., 2].astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(xyz).all(axis=2) & (z > 0)
    if valid.sum() < 10:
        raise FrameError(f"{source}: fewer than 10 valid points; intrinsics cannot be recovered")
    vv, uu = np.nonzero(valid)
    xz = xyz[..., 0][valid].astype(np.float64) / z[valid]
    yz = xyz[..., 1][valid].astype(np.float64) / z[valid]
    a_u = np.stack([xz, np.ones_like(xz)], axis=1)
    a_v = np.stack([yz, np.ones_like(yz)], axis=1)
    (fx, cx), *_ = np.linalg.lstsq(a_u, uu.astype(np.float64), rcond=None)
    (fy, cy), *_ = np.linalg.lstsq(a_v, vv.astype(np.float64), rcond=None)
    res = np.concatenate([a_u @ [fx, cx] - uu, a_v @ [fy, cy] - vv])
    rms = float(math.sqrt(np.mean(res**2)))
    if not (fx > 0 and fy > 0) or rms > MAX_INTRINSICS_RMS_PX:
        raise FrameError(
            f"{source}: the points are not a pinhole projection of the image grid "
            f"(fit fx={fx:.1f}, fy={fy:.1f}, RMS {rms:.2f} px > {MAX_INTRINSICS_RMS_PX} px)"
        )
    return CameraIntrinsics(
        fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy), width=w, height=h
    )


def _read_png(path: Path, flags: int) -> NDArray[np.generic]:
    import cv2

    if not path.is_file():
        raise FrameError(f"{path}: missing")
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise FrameError(f"{path}: not a readable image (corrupt or not PNG)")
    return img


def load_frame_folder(d: Path, T_base_camera: NDArray[np.float64] | None = None) -> RgbdFrame:
    """Load ``color.png``, ``depth.png`` and ``intrinsics.json`` from folder ``d``."""
    import cv2

    ipath = d / "intrinsics.json"
    if not ipath.is_file():
        raise FrameError(f"{ipath}: missing (needs fx, fy, cx, cy, depth_scale)")
    try:
        meta = json.loads(ipath.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise FrameError(f"{ipath}: not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise FrameError(f"{ipath}: must be a JSON object with fx, fy, cx, cy, depth_scale")
    known = {"fx", "fy", "cx", "cy", "depth_scale", "T_base_camera"}
    for key in meta:
        if key not in known:
            raise FrameError(f"{ipath}: unknown key '{key}' (allowed: {', '.join(sorted(known))})")
    vals: dict[str, float] = {}
    for key in ("fx", "fy", "cx", "cy", "depth_scale"):
        v = meta.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FrameError(f"{ipath}: '{key}' must be a number, got {v!r}")
        vals[key] = float(v)
    if vals["depth_scale"] <= 0:
        raise FrameError(f"{ipath}: 'depth_scale' must be > 0 (metres per depth unit, e.g. 0.001)")

    bgr = np.asarray(_read_png(d / "color.png", cv2.IMREAD_COLOR), np.uint8)  # always 8-bit
    depth_raw = _read_png(d / "depth.png", cv2.IMREAD_UNCHANGED)
    if depth_raw.dtype != np.uint16 or depth_raw.ndim != 2:
        raise FrameError(
            f"{d / 'depth.png'}: must be a single-channel 16-bit PNG, got {depth_raw.dtype} "
            f"with shape {depth_raw.shape}"
        )
    if bgr.shape[:2] != depth_raw.shape:
        raise FrameError(
            f"{d}: color.png is {bgr.shape[1]}x{bgr.shape[0]}, depth.png is "
            f"{depth_raw.shape[1]}x{depth_raw.shape[0]}; they must match"
        )
    depth = depth_raw.astype(np.float32) * np.float32(vals["depth_scale"])
    depth[depth_raw == 0] = np.nan
    if "T_base_camera" in meta and T_base_camera is None:
        try:
            T_base_camera = np.asarray(meta["T_base_camera"], dtype=np.float64).reshape(4, 4)
        except (TypeError, ValueError):
            raise FrameError(f"{ipath}: 'T_base_camera' must be a 4x4 array of numbers") from None
    h, w = depth.shape
    try:
        intr = CameraIntrinsics(vals["fx"], vals["fy"], vals["cx"], vals["cy"], w, h)
    except FrameError as e:
        raise FrameError(f"{ipath}: {e}") from None
    return RgbdFrame(
        color=np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8),
        depth_m=depth,
        intrinsics=intr,
        T_base_camera=T_base_camera,
        timestamp_s=(d / "depth.png").stat().st_mtime,
        source=str(d),
    )


def save_frame_folder(frame: RgbdFrame, d: Path, depth_scale: float = 0.001) -> None:
    """Write ``frame`` in the folder layout (the inverse of :func:`load_frame_folder`)."""
    import cv2

    d.mkdir(parents=True, exist_ok=True)
    raw = np.where(frame.valid_depth(), np.round(frame.depth_m / depth_scale), 0)
    cv2.imwrite(str(d / "color.png"), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(d / "depth.png"), np.clip(raw, 0, 65535).astype(np.uint16))
    k = frame.intrinsics
    meta: dict[str, object] = {
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "depth_scale": depth_scale,
    }
    if frame.T_base_camera is not None:
        meta["T_base_camera"] = np.asarray(frame.T_base_camera).tolist()
    (d / "intrinsics.json").write_text(json.dumps(meta, indent=2))
