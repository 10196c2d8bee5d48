"""ChArUco board detection for calibration: corners, the board's pose, and what went wrong.

The board (:class:`BoardSpec`) is OpenCV's own ``cv2.aruco.CharucoBoard``; its frame has
its origin at the outer corner of the first square, x along ``squares_x``, y along
``squares_y`` (down the board's image), z into the board (metres). :func:`detect` finds the
inner chessboard corners with ``cv2.aruco.CharucoDetector`` and the board's pose in the
camera's optical frame with ``cv2.solvePnP`` (iterative, all corners), and says why a view is
unusable (no board, too few corners, reprojection error too large).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvd.frame import CameraIntrinsics

__all__ = [
    "DICTIONARIES",
    "BoardSpec",
    "Detection",
    "board_image",
    "detect",
    "draw_detection",
    "guess_dictionary",
]

#: the ArUco dictionaries a board may use (OpenCV's predefined names)
DICTIONARIES = tuple(f"DICT_{b}X{b}_{n}" for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)) + (
    "DICT_ARUCO_ORIGINAL",
)


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: squares across (x) and down (y), square and marker sides (m), the
    ArUco dictionary's name and whether it uses OpenCV's pre-4.6 (legacy) pattern."""

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str
    legacy: bool = False

    @property
    def size_m(self) -> tuple[float, float]:
        """(width along x, height along y) of the squares' area, m."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard``."""
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        b = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, d
        )
        b.setLegacyPattern(self.legacy)
        return b

    def corners_m(self) -> NDArray[np.float64]:
        """(N, 3) inner corners in the board frame, in corner-id order, m."""
        return np.asarray(self.board().getChessboardCorners(), np.float64).reshape(-1, 3)


def board_image(spec: BoardSpec, px_per_square: int = 100) -> NDArray[np.uint8]:
    """The board as OpenCV draws it (``generateImage``, no margin): (H, W) uint8, the pixel
    at continuous coordinates (u, v) showing the board point (u, v) / px_per_square x
    square_m."""
    w, h = spec.squares_x * px_per_square, spec.squares_y * px_per_square
    img = spec.board().generateImage((w, h), marginSize=0, borderBits=1)
    return np.asarray(img, np.uint8)


@dataclass(frozen=True)
class Detection:
    """One view's detection. ``ok``: usable for calibration; else ``reason`` says why.

    Attributes:
        ids: Shape (K,), the detected inner corners' ids.
        image_points: Shape (K, 2), their sub-pixel positions, px.
        markers: How many ArUco markers were found.
        T_camera_board: Shape (4, 4), the board in the camera's optical frame, or None.
        reprojection_px: RMS reprojection error of the pose, px (NaN without a pose).
    """

    ids: NDArray[np.int32]
    image_points: NDArray[np.float64]
    markers: int
    T_camera_board: NDArray[np.float64] | None
    reprojection_px: float
    reason: str = ""

    @property
    def ok(self) -> bool:
        return not self.reason and self.T_camera_board is not None


def _gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    import cv2

    if image.ndim == 2:
        return image
    return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), np.uint8)


def detect(
    image: NDArray[np.uint8],
    intrinsics: CameraIntrinsics,
    spec: BoardSpec,
    min_corners: int = 12,
    max_reprojection_px: float = 1.0,
    distortion: NDArray[np.float64] | None = None,
) -> Detection:
    """The board's corners and pose in ``image`` (RGB (H, W, 3) or gray (H, W))."""
    import cv2

    gray = _gray(image)
    board = spec.board()
    det = cv2.aruco.CharucoDetector(board)
    cc, ci, mc, mi = det.detectBoard(gray)
    markers = 0 if mi is None else len(mi)
    empty_i, empty_p = np.zeros(0, np.int32), np.zeros((0, 2), np.float64)
    if ci is None or len(ci) == 0:
        why = "no board seen" if markers == 0 else f"{markers} markers but no corners"
        return Detection(empty_i, empty_p, markers, None, float("nan"), why)
    ids = np.asarray(ci, np.int32).reshape(-1)
    pts = np.asarray(cc, np.float64).reshape(-1, 2)
    if len(ids) < min_corners:
        return Detection(
            ids, pts, markers, None, float("nan"), f"{len(ids)} corners (under {min_corners})"
        )
    obj = spec.corners_m()[ids]
    k = intrinsics.as_matrix()
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, pts, k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return Detection(ids, pts, markers, None, float("nan"), "solvePnP found no pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, pts, k, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - pts) ** 2, axis=1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = np.asarray(tvec, np.float64).reshape(3)
    if err > max_reprojection_px:
        return Detection(
            ids, pts, markers, T, err, f"reprojection {err:.2f} px (over {max_reprojection_px:g})"
        )
    return Detection(ids, pts, markers, T, err)


def guess_dictionary(image: NDArray[np.uint8], spec: BoardSpec, min_markers: int = 4) -> str | None:
    """The dictionary (other than ``spec.dictionary``) whose markers ``image`` shows, when
    one shows at least ``min_markers`` (for a 'wrong dictionary' message), else None."""
    import cv2

    gray = _gray(image)
    best, best_n = None, min_markers - 1
    for name in DICTIONARIES:
        if name == spec.dictionary:
            continue
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        _, ids, _ = cv2.aruco.ArucoDetector(d).detectMarkers(gray)
        n = 0 if ids is None else len(ids)
        if n > best_n:
            best, best_n = name, n
    return best


def draw_detection(image: NDArray[np.uint8], d: Detection) -> NDArray[np.uint8]:
    """A BGR copy of ``image`` (RGB) with the detected corners (green: a usable view, red:
    left out) and the verdict drawn."""
    import cv2

    bgr = (
        cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        if image.ndim == 3
        else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    )
    if len(d.ids):
        cv2.aruco.drawDetectedCornersCharuco(
            bgr,
            d.image_points.reshape(-1, 1, 2).astype(np.float32),
            d.ids.reshape(-1, 1),
            (0, 255, 0) if d.ok else (0, 0, 255),
        )
    label = "ok" if d.ok else d.reason
    cv2.putText(bgr, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 255, 255), 2)
    return np.asarray(bgr, np.uint8)
