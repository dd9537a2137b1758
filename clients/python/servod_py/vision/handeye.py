"""Hand-eye calibration: the camera's pose on the flange, ᶠT_c (servod's
`robot.camera_in_flange`), from views of a fixed target taken at several flange poses.

Each view gives the flange's pose in the robot's base, ᵇT_f (from the robot), and the
target's pose in the camera, ᶜT_t (solvePnP on the undistorted corners). The unknown X =
ᶠT_c is the same in every view, and so is the target's pose in the base,
ᵇT_t = ᵇT_f X ᶜT_t: OpenCV's calibrateHandEye solves AX = XB for it with five methods.
Each method's X is judged by how well it predicts every view: the target's pose in the base
averaged over the views, brought back into each camera through ᵇT_f X, and its corners
reprojected against the detected ones (pixels, one unit for rotation and translation). The
method with the smallest reprojection RMS is kept.
"""

import math

import cv2
import numpy as np

METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}

#: A pose set is refused unless its relative rotations reach this angle about two axes this
#: far apart: with rotations about one axis only, X's translation along it is unobservable.
MIN_ROTATION_DEG = 5.0
MIN_AXIS_SPREAD_DEG = 20.0


class HandEyeError(Exception):
    """A pose set or a result that cannot give a trustworthy hand-eye transform."""


def pose(r: np.ndarray, t) -> np.ndarray:
    """The 4×4 rigid transform of rotation r and translation t (array-like)."""
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, np.ravel(t)
    return m


def inverse(m: np.ndarray) -> np.ndarray:
    return pose(m[:3, :3].T, -m[:3, :3].T @ m[:3, 3])


def rotation_deg(r: np.ndarray) -> float:
    return math.degrees(float(np.linalg.norm(cv2.Rodrigues(r)[0])))


def board_in_camera(image_pts: np.ndarray, board_pts: np.ndarray, k: np.ndarray) -> np.ndarray:
    """ᶜT_t from undistorted pixels of the target's planar points (board frame, z = 0):
    IPPE's planar solution refined by Levenberg–Marquardt."""
    obj = np.column_stack([board_pts, np.zeros(len(board_pts))]).astype(np.float64)
    img = np.asarray(image_pts, dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise HandEyeError("solvePnP found no pose for the target")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, None, rvec, tvec)
    return pose(cv2.Rodrigues(rvec)[0], tvec)


def check_motions(flange: list[np.ndarray]) -> None:
    """Refuses a pose set whose rotations cannot determine X."""
    if len(flange) < 3:
        raise HandEyeError(f"{len(flange)} usable poses: at least 3 are needed (more than 8 for a good result)")
    axes = []
    for i in range(len(flange)):
        for j in range(i + 1, len(flange)):
            rel = flange[i][:3, :3].T @ flange[j][:3, :3]
            rv = cv2.Rodrigues(rel)[0].ravel()
            if np.linalg.norm(rv) >= math.radians(MIN_ROTATION_DEG):
                axes.append(rv / np.linalg.norm(rv))
    if not axes:
        raise HandEyeError(
            f"the flange turned less than {MIN_ROTATION_DEG:g}° between every two poses: X's rotation and translation "
            "are not observable from translations alone"
        )
    spread = max(math.degrees(math.acos(min(1.0, abs(float(a @ b))))) for a in axes for b in axes)
    if spread < MIN_AXIS_SPREAD_DEG:
        raise HandEyeError(
            f"every rotation between poses is about nearly one axis (within {spread:.1f}°; need {MIN_AXIS_SPREAD_DEG:g}°): "
            "X's translation along it is not observable; tilt the flange about two different axes"
        )


def mean_pose(poses: list[np.ndarray]) -> np.ndarray:
    """The rotation nearest the average of the rotations (SVD), the mean translation."""
    u, _, vt = np.linalg.svd(sum(p[:3, :3] for p in poses))
    r = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return pose(r, np.mean([p[:3, 3] for p in poses], axis=0))


def judge(
    x: np.ndarray, flange: list[np.ndarray], target: list[np.ndarray], views: list[tuple[np.ndarray, np.ndarray]], k: np.ndarray
) -> dict:
    """How well X predicts the views: reprojection RMS (px) of the targets' corners from the
    target's mean pose in the base, and that pose's spread over the views (mm, degrees)."""
    in_base = [f @ x @ t for f, t in zip(flange, target, strict=True)]
    mean = mean_pose(in_base)
    sq = []
    for f, (img, obj) in zip(flange, views, strict=True):
        predicted = inverse(f @ x) @ mean
        rvec = cv2.Rodrigues(predicted[:3, :3])[0]
        obj3 = np.column_stack([obj, np.zeros(len(obj))])
        px = cv2.projectPoints(obj3, rvec, predicted[:3, 3], k, None)[0].reshape(-1, 2)
        sq += list(np.sum((px - img) ** 2, axis=1))
    return {
        "reprojection_rms_px": float(math.sqrt(np.mean(sq))),
        "target_spread_mm": float(1e3 * np.sqrt(np.mean([np.sum((p[:3, 3] - mean[:3, 3]) ** 2) for p in in_base]))),
        "target_spread_deg": float(np.sqrt(np.mean([rotation_deg(mean[:3, :3].T @ p[:3, :3]) ** 2 for p in in_base]))),
    }


def solve(flange: list[np.ndarray], views: list[tuple[np.ndarray, np.ndarray]], k: np.ndarray) -> tuple[str, np.ndarray, dict]:
    """(method, X = ᶠT_c, report) from the flange poses ᵇT_f and the views (undistorted
    pixels, board points) taken at them."""
    check_motions(flange)
    target = [board_in_camera(img, obj, k) for img, obj in views]
    results, failed = {}, {}
    for name, method in METHODS.items():
        try:
            r, t = cv2.calibrateHandEye(
                [f[:3, :3] for f in flange],
                [f[:3, 3] for f in flange],
                [c[:3, :3] for c in target],
                [c[:3, 3] for c in target],
                method=method,
            )
        except cv2.error as e:
            failed[name] = str(e).strip().splitlines()[-1][:160]
            continue
        x = pose(r, t)
        if not np.all(np.isfinite(x)):
            failed[name] = "a non-finite result"
            continue
        results[name] = (x, judge(x, flange, target, views, k))
    if not results:
        raise HandEyeError("no method of calibrateHandEye gave a finite result")
    best = min(results, key=lambda n: results[n][1]["reprojection_rms_px"])
    report = {
        "method": best,
        "poses": len(flange),
        "methods": {n: j for n, (_, j) in results.items()},
        "failed": failed,
    }
    return best, results[best][0], report


def plan(n: int, pivot_m: float, tilt_deg: float = 15.0, roll_deg: float = 20.0) -> list[np.ndarray]:
    """`n` flange motions relative to the start pose (flange frame): turns about a point
    `pivot_m` ahead of the flange on its z axis (towards the target), so the target stays
    in view, about axes spread all round, with rolls about the view axis between them."""
    out = []
    for i in range(n):
        phi = 2.0 * math.pi * i / n
        tilt = math.radians(tilt_deg * (0.6 if i % 2 else 1.0))
        roll = math.radians(roll_deg * ((i % 3) - 1))
        r = cv2.Rodrigues(np.array([math.cos(phi), math.sin(phi), 0.0]) * tilt)[0] @ cv2.Rodrigues(np.array([0, 0, roll]))[0]
        c = np.array([0.0, 0.0, pivot_m])
        out.append(pose(r, c - r @ c))
    return out
