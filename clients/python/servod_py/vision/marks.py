"""Mark targets (the paper's Section VI: white marks whose centres of gravity are the
features) and their tracker.

A mark target file (RON) lists each mark's centre (metres, on its plane: (x, y), or
(x, y, z) for marks on several planes) and radius, and where the marks are in the first
image, as a user picks them (`seeds`, pixels, in the marks' order: point i is mark i):

    (marks: [(center: (-0.05, -0.05), radius: 0.008), …], seeds: Some([(84.5, 179.0), …]))

Each frame, every mark is looked for in a window around its predicted position (constant
velocity over the last two frames): the mark is the bright connected component holding the
brightest pixel near the prediction, at a threshold half-way between that peak and the
window's dark level (each mark's own grey levels, as ViSP's vpDot2 chooses them), and its
centre of gravity is the grey-level moment of the component grown by a pixel, the dark
level subtracted, so that a pixel half covered by the mark counts half. A mark is not seen in a frame (never guessed)
when no component is near, when its area changes by more than half, when it touches the
window's or the image's border (leaving the view, merging with something), or when two
marks pick the same component. A lost mark is searched for in a window twice as large,
around its last position carried by the affine motion of the other marks (of its plane,
where three are seen) since it was last seen, its area scaled by that motion's; without
three such marks, around its last position for a second of frames, then given up. A mark
whose component holds another's predicted position is two marks merged: neither.

Marks on several planes cross in the image by parallax, and a mark that lost its own blob
may find a neighbour's. The target's 3-D geometry is known, so every frame the found marks
must be the images of their centres through one projective camera P (3×4, the direct
linear transform of seven or more marks, no intrinsics needed): the mark farthest from P
fitted to the others is dropped while it is more than `CONSISTENT_PX` off, and P of the
last frame gives each lost mark's predicted position, however long it has been lost.

The centroid of an imaged disc is not the image of its centre: perspective moves it by
about f (r/Z)² tan θ (0.08 px on average, 0.26 px at most over the tests' views). Where
four or more marks of one plane are seen, the tracker corrects it: the plane's homography
H from the marks' centroids, then each centroid less the offset between the centre of the
ellipse H makes of the mark's circle (the centroid of a filled ellipse is its centre) and
H of the mark's centre. The offset is smooth in H, so the centroids' own bias in H leaves
no visible error. It needs the file's radii and spacing to be the target's: a plane whose
marks' image areas disagree with those the file predicts through H is left uncorrected
(and counted). `correct_perspective=False` publishes the raw centroids.
"""

import math

import cv2
import numpy as np
import servod_marks as native

from servod_py import ron
from servod_py.vision.errors import InputError


class MarkTarget:
    def __init__(self, centres: np.ndarray, radii: np.ndarray, seeds: np.ndarray | None, path: str = "marks") -> None:
        self.centres, self.radii, self.seeds, self.path = centres, radii, seeds, path
        if not 1 <= len(centres) <= 64:
            raise InputError(f"{path}: 1 to 64 marks (servod takes 64 points at most)")
        if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(radii)) and np.all(radii > 0)):
            raise InputError(f"{path}: mark centres must be finite and radii positive")
        if seeds is not None and (seeds.shape != (len(centres), 2) or not np.all(np.isfinite(seeds))):
            raise InputError(f"{path}: seeds must give one finite (u, v) per mark ({len(centres)})")

    @property
    def point_count(self) -> int:
        return len(self.centres)

    def render(self, px_per_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """White discs on a black ground (one mark's diameter of black around them), drawn
        at 16× and area-averaged, and the 3×3 map from the plane's metres to its pixels."""
        if np.any(self.centres[:, 2] != 0.0):
            raise InputError(f"{self.path}: marks on several planes cannot be printed as one image")
        if not (math.isfinite(px_per_mm) and 0.5 <= px_per_mm <= 100):
            raise InputError("--px-per-mm must be in [0.5, 100]")
        s = px_per_mm * 1000.0
        m = 2.0 * float(self.radii.max())
        x0, y0 = self.centres[:, 0].min() - self.radii.max() - m, self.centres[:, 1].min() - self.radii.max() - m
        x1, y1 = self.centres[:, 0].max() + self.radii.max() + m, self.centres[:, 1].max() + self.radii.max() + m
        w, h = int(math.ceil((x1 - x0) * s)), int(math.ceil((y1 - y0) * s))
        f = 16
        big = np.zeros((h * f, w * f), np.uint8)
        for (x, y, _), r in zip(self.centres, self.radii, strict=True):
            # Pixel edge e is at f·e in the big image, whose pixel centres are half-integers.
            c = (round((f * (x - x0) * s - 0.5) * 16), round((f * (y - y0) * s - 0.5) * 16))
            cv2.circle(big, c, round(f * r * s * 16), 255, -1, lineType=cv2.LINE_8, shift=4)
        img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
        return img, np.array([[s, 0, -x0 * s - 0.5], [0, s, -y0 * s - 0.5], [0, 0, 1]])

    def planes(self) -> list[float]:
        """The planes' heights z (metres, in the target's frame), in order."""
        return [float(z) for z in np.unique(self.centres[:, 2])]

    def plates(self, px_per_mm: float) -> list[tuple[float, np.ndarray, np.ndarray]]:
        """One printable plate per plane: (z, image, map from the plane's (x, y) metres to
        the image's pixels), as `render` makes them."""
        out = []
        for z in self.planes():
            on = self.centres[:, 2] == z
            flat = np.column_stack([self.centres[on, :2], np.zeros(int(on.sum()))])
            img, to_px = MarkTarget(flat, self.radii[on], None, self.path).render(px_per_mm)
            out.append((z, img, to_px))
        return out

    @staticmethod
    def is_marks_file(path: str) -> bool:
        try:
            return "marks" in ron.loads(open(path, encoding="utf-8").read())
        except (OSError, ValueError, TypeError):
            return False

    @staticmethod
    def load(path: str) -> "MarkTarget":
        data = ron.load_file(path, InputError)
        if not isinstance(data, dict) or set(data) - {"marks", "seeds"} or "marks" not in data:
            raise InputError(f"{path}: a mark target has `marks: [...]` and optionally `seeds: Some([...])`")
        try:
            centres = np.array([list(m["center"]) + [0.0] * (3 - len(m["center"])) for m in data["marks"]], dtype=np.float64)
            radii = np.array([float(m["radius"]) for m in data["marks"]])
            seeds = None if data.get("seeds") is None else np.array(data["seeds"], dtype=np.float64).reshape(-1, 2)
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"{path}: cannot read the marks (expected (center: (x, y), radius: r)): {e}") from None
        return MarkTarget(centres, radii, seeds, path)


def centroid(
    grey: np.ndarray, near: np.ndarray, half: int, area: float | None = None, others: np.ndarray | None = None
) -> tuple[np.ndarray, float] | str:
    """The white mark nearest `near` in the window of half-size `half` around it, of about
    `area` px when known: (centre of gravity, area), or why there is none. Marks are the
    bright components at a threshold half-way between the window's dark level (its lower
    quartile) and its brightest (3×3 mean); one that runs into the window's edge (merged
    with something brighter than the surround) is looked for again at three quarters. A
    component that also holds one of the `others` (the other marks' predicted positions,
    (n, 2)) is two marks merged in the image: neither. The centre is the grey moment of the
    component grown by a pixel, the dark level subtracted. Compiled (`servod_marks`, the
    crate in clients/python/native): the pixels' loops were most of a frame's time."""
    got = native.centroid(
        np.ascontiguousarray(grey, dtype=np.uint8),
        (float(near[0]), float(near[1])),
        int(half),
        area,
        None if others is None else np.ascontiguousarray(others, dtype=np.float64),
    )
    if isinstance(got, str):
        return got
    return np.array(got[:2]), got[2]


def ellipse_centre(h: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray | None:
    """The centre of the ellipse that the homography `h` (plane metres to pixels) makes of
    the circle of `centre` and `radius` on the plane: the circle's conic C mapped to
    H⁻ᵀ C H⁻¹, whose centre x solves C'₂ₓ₂ x = −c'. None for a degenerate image."""
    e = native.ellipse_centre(np.ascontiguousarray(h, dtype=np.float64), (float(centre[0]), float(centre[1])), float(radius))
    return None if e is None else np.array(e)


def image_area(h: np.ndarray, centre: np.ndarray, radius: float) -> float:
    """The image area of a small disc through `h`: π r² |det J| of the homography's
    Jacobian at the disc's centre."""
    return float(
        native.image_area(np.ascontiguousarray(h, dtype=np.float64), (float(centre[0]), float(centre[1])), float(radius))
    )


def perspective_offsets(target: MarkTarget, pts: np.ndarray, seen: np.ndarray, areas: np.ndarray) -> tuple[np.ndarray, bool]:
    """Per mark, centroid − image of the centre under each plane's homography fitted to the
    seen centroids (the normalised DLT; zero for a mark whose plane has fewer than four
    marks seen, or whose marks' areas `areas` (px) disagree with the file's geometry, outside
    0.8–1.25×); and whether any plane was left uncorrected for that disagreement.
    Compiled (`servod_marks`)."""
    bits = sum(1 << i for i in np.flatnonzero(seen))
    flat, disagrees = native.perspective_offsets(
        np.ascontiguousarray(target.centres, dtype=np.float64),
        np.ascontiguousarray(target.radii, dtype=np.float64),
        np.ascontiguousarray(np.nan_to_num(pts), dtype=np.float64),
        int(bits),
        np.ascontiguousarray(areas, dtype=np.float64),
    )
    return np.array(flat).reshape(-1, 2), bool(disagrees)


#: A found mark farther than this from the image of its centre through the projective
#: camera fitted to the other marks is not that mark (px; the raw centroids' perspective
#: bias is at most 0.3 px, a neighbour's blob several px away).
CONSISTENT_PX = 1.0

#: The fewest marks that test one another: P has 11 degrees of freedom, six marks fix it.
CONSISTENT_MIN = 7


def projective_camera(centres: np.ndarray, pts: np.ndarray) -> np.ndarray | None:
    """P (3×4) with pts ∝ P [centres; 1] in least squares of the algebraic error, the points
    and centres normalised first (Hartley & Zisserman Alg. 7.1); None when degenerate."""

    def normaliser(x: np.ndarray) -> np.ndarray:
        c = x.mean(axis=0)
        d = float(np.sqrt(np.mean(np.sum((x - c) ** 2, axis=1))))
        if not d > 1e-12:
            raise np.linalg.LinAlgError
        t = np.eye(x.shape[1] + 1)
        t[:-1, :-1] *= math.sqrt(x.shape[1]) / d
        t[:-1, -1] = -c * math.sqrt(x.shape[1]) / d
        return t

    try:
        tx, tp = normaliser(centres), normaliser(pts)
    except np.linalg.LinAlgError:
        return None
    xh = (tx @ np.column_stack([centres, np.ones(len(centres))]).T).T
    ph = (tp @ np.column_stack([pts, np.ones(len(pts))]).T).T
    rows = []
    for x, (u, v, _) in zip(xh, ph, strict=True):
        rows.append(np.concatenate([np.zeros(4), -x, v * x]))
        rows.append(np.concatenate([x, np.zeros(4), -u * x]))
    _, sv, vt = np.linalg.svd(np.array(rows))
    if not sv[-2] > 1e-9 * sv[0]:
        return None  # the centres do not fix P (coplanar, or too few)
    p = np.linalg.inv(tp) @ vt[-1].reshape(3, 4) @ tx
    return p if np.all(np.isfinite(p)) else None


def project(p: np.ndarray, centres: np.ndarray) -> np.ndarray:
    q = np.column_stack([centres, np.ones(len(centres))]) @ p.T
    return q[:, :2] / q[:, 2:3]


def consistent(centres: np.ndarray, pts: np.ndarray, found: list[int]) -> tuple[list[int], np.ndarray | None]:
    """The marks of `found` that one projective camera explains to within `CONSISTENT_PX`
    (each judged against P fitted to the others, the worst dropped first), and that P; all
    of `found` and None when too few marks, or coplanar ones, cannot test one another."""
    keep = list(found)
    if len(keep) >= CONSISTENT_MIN:
        # Most frames: P through all of them leaves every one well within the bound.
        p = projective_camera(centres[keep], pts[keep])
        if p is None:
            return keep, None
        if np.all(np.hypot(*(project(p, centres[keep]) - pts[keep]).T) <= 0.5 * CONSISTENT_PX):
            return keep, p
    while len(keep) >= CONSISTENT_MIN:
        worst, worst_px = -1, CONSISTENT_PX
        for k, i in enumerate(keep):
            others = keep[:k] + keep[k + 1 :]
            p = projective_camera(centres[others], pts[others])
            if p is None:
                return list(found), None
            e = float(np.hypot(*(project(p, centres[[i]])[0] - pts[i])))
            if e > worst_px:
                worst, worst_px = i, e
        if worst < 0:
            return keep, projective_camera(centres[keep], pts[keep])
        keep.remove(worst)
    return list(found), None


class MarkTracker:
    def __init__(
        self, target: MarkTarget, camera=None, seeds: np.ndarray | None = None, correct_perspective: bool = True
    ) -> None:
        seeds = seeds if seeds is not None else target.seeds
        if seeds is None:
            raise InputError(f"{target.path}: no seeds: give where the marks are in the first image (seeds: Some([...]))")
        self.target = target
        self.lens = camera if camera is not None and camera.has_distortion else None
        n = len(target.centres)
        self.history: list[list[np.ndarray]] = [[np.asarray(s, dtype=np.float64)] for s in seeds]
        self.area: list[float | None] = [None] * n
        self.half = [30] * n  # the window's half-size, px; then set from each mark's size
        self.lost_for = [0] * n
        # Every mark's raw centroid in the last frame (NaN: not seen; before the first
        # frame, the seeds), and for a lost mark that array as it was in the last frame that
        # saw it: a mark hidden from the first frame on (merged with another) is carried
        # from its seed.
        self.last = np.array(seeds, dtype=np.float64).reshape(n, 2)
        self.anchor: list[np.ndarray | None] = [None] * n
        self.losses = 0
        #: The projective camera of the last frame (marks on several planes, seven seen), or None.
        self.camera_p: np.ndarray | None = None
        #: Marks found but dropped as inconsistent with the others.
        self.inconsistent = 0
        self.correct_perspective = correct_perspective
        #: Frames in which the file's geometry disagreed with the marks' image areas, so
        #: that a plane was left uncorrected.
        self.geometry_disagreed = 0

    def carried(self, i: int) -> tuple[np.ndarray, float] | None:
        """Where lost mark i is now and how its image area changed: its last position
        carried by the affine map that takes the other marks (those of its plane where three
        are seen) from the frame that last saw it to the last frame, and that map's
        determinant; None without three marks seen in both."""
        anchor = self.anchor[i]
        if anchor is None:
            return None
        common = np.isfinite(anchor[:, 0]) & np.isfinite(self.last[:, 0])
        common[i] = False
        # The marks of its own plane where three are seen: another plane's move differently
        # (parallax), which is when marks overlap in the image.
        same = common & (self.target.centres[:, 2] == self.target.centres[i, 2])
        common = same if same.sum() >= 3 else common
        if common.sum() < 3:
            return None
        a = np.column_stack([anchor[common], np.ones(int(common.sum()))])
        m, *_ = np.linalg.lstsq(a, self.last[common], rcond=None)
        return np.array([*anchor[i], 1.0]) @ m, abs(float(np.linalg.det(m[:2, :2])))

    def track(self, grey: np.ndarray) -> tuple[np.ndarray, int, bool]:
        """(points (n, 2), NaN where not seen; mask; False: marks never run a detector)."""
        if grey.ndim == 3:
            grey = cv2.cvtColor(grey, cv2.COLOR_BGR2GRAY)
        n = len(self.target.centres)
        found: dict[int, tuple[np.ndarray, float]] = {}
        guesses = np.full((n, 2), np.nan)
        areas_now = list(self.area)
        carried = [False] * n
        for i, h in enumerate(self.history):
            if h and self.lost_for[i] == 0:
                guesses[i] = 2.0 * h[-1] - h[-2] if len(h) == 2 else h[-1]
            elif h and self.camera_p is not None and self.lens is None:
                # Where the last frame's camera puts it, however long it was lost, and the
                # size it gives its disc (through the homography P makes of its plane).
                guesses[i] = project(self.camera_p, self.target.centres[[i]])[0]
                carried[i] = True
                p, (x, y, z) = self.camera_p, self.target.centres[i]
                plane = np.column_stack([p[:, 0], p[:, 1], z * p[:, 2] + p[:, 3]])
                areas_now[i] = image_area(plane, np.array([x, y]), float(self.target.radii[i]))
            elif h:
                moved = self.carried(i)
                guesses[i] = h[-1] if moved is None else moved[0]
                prior = self.area[i]
                if moved is not None:
                    carried[i] = True
                    areas_now[i] = None if prior is None else prior * moved[1]
        for i in range(n):
            h = self.history[i]
            if not h:
                continue
            moving = len(h) == 2 and self.lost_for[i] == 0
            guess = guesses[i]
            # The window holds the mark, a jump as large as the last motion, and more once lost.
            speed = float(np.hypot(*(h[-1] - h[-2]))) if moving else 0.0
            half = int(min((self.half[i] + 2 * speed) * (2 if self.lost_for[i] else 1), 90))
            others = np.delete(guesses, i, axis=0)
            got = centroid(grey, guess, half, areas_now[i], others[np.isfinite(others[:, 0])])
            if isinstance(got, str):
                continue  # another blob, a split or a merge, gone: not this mark
            found[i] = got
        # Two marks on one blob: neither is trusted.
        for i in list(found):
            for j in list(found):
                if i < j and i in found and j in found and np.hypot(*(found[i][0] - found[j][0])) < 1.0:
                    del found[i], found[j]
        # One projective camera must explain the marks found (those on several planes).
        raw = np.full((n, 2), np.nan)
        for i, (c, _) in found.items():
            raw[i] = c
        if self.lens is not None:
            raw = self.lens.undistort(raw)  # P is a pinhole's
        keep, self.camera_p = consistent(self.target.centres, raw, sorted(found))
        for i in set(found) - set(keep):
            del found[i]
            self.inconsistent += 1
        pts = np.full((n, 2), np.nan)
        areas = np.zeros(n)
        mask = 0
        for i in range(n):
            if i not in found and self.lost_for[i] == 0 and self.history[i]:
                self.anchor[i] = self.last.copy()
        for i in range(n):
            if i in found:
                c, area = found[i]
                pts[i], areas[i] = c, area
                mask |= 1 << i
                self.history[i] = (self.history[i] + [c])[-2:] if self.lost_for[i] == 0 else [c]
                before = self.area[i]
                self.area[i] = area if before is None else 0.8 * before + 0.2 * area
                # A window that holds the mark and a jump of more than its size: 2.5 radii + 6 px.
                self.half[i] = int(np.clip(2.5 * math.sqrt(area / math.pi) + 6, 8, 60))
                self.lost_for[i] = 0
            elif self.history[i]:
                self.losses += self.lost_for[i] == 0
                self.lost_for[i] += 1
                self.history[i] = self.history[i][-1:]
                if self.lost_for[i] > 25 and not carried[i]:
                    self.history[i] = []  # given up: nothing tells where it went
        self.last = pts.copy()
        if self.lens is not None:
            pts = self.lens.undistort(pts)
        if self.correct_perspective:
            seen = np.array([bool(mask >> i & 1) for i in range(n)])
            offsets, disagrees = perspective_offsets(self.target, pts, seen, areas)
            pts = pts - offsets
            self.geometry_disagreed += disagrees
        return pts, mask, False
