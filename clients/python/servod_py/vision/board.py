"""The fiducial target of servod-vision: a board file (DESIGN.md, "Fiducial targets"),
its validation, the printable image, and the exact position of every corner.

Board frame: x to the right and y down as seen in the board image, metres, z into the
board. Tag k of the file gives points 4k ... 4k+3: its outer corners top-left, top-right,
bottom-right, bottom-left as seen in the board image.
"""

import math

import cv2
import numpy as np

from servod_py import ron

# Tag families OpenCV's ArUco module reads, by the names a board file uses.
FAMILIES = {
    "tag36h11": cv2.aruco.DICT_APRILTAG_36h11,
    "tag25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "tag16h5": cv2.aruco.DICT_APRILTAG_16h5,
    "aruco4x4_50": cv2.aruco.DICT_4X4_50,
    "aruco5x5_100": cv2.aruco.DICT_5X5_100,
    "aruco6x6_250": cv2.aruco.DICT_6X6_250,
}


class BoardError(Exception):
    """A board file that cannot be used, with the reason."""


class Board:
    """Tags of one family on a plane."""

    def __init__(self, family: str, tags: list[tuple[int, float, float, float]], path: str = "board") -> None:
        if family not in FAMILIES:
            raise BoardError(f"{path}: unknown tag family {family!r}; known: {', '.join(sorted(FAMILIES))}")
        self.family, self.path = family, path
        self.dictionary = cv2.aruco.getPredefinedDictionary(FAMILIES[family])
        self.cells = self.dictionary.markerSize + 2  # data bits and the black border
        if not tags:
            raise BoardError(f"{path}: no tags")
        if 4 * len(tags) > 64:
            raise BoardError(f"{path}: {len(tags)} tags give {4 * len(tags)} points; servod takes 64 at most")
        seen = set()
        for i, (tid, cx, cy, side) in enumerate(tags):
            if tid in seen:
                raise BoardError(f"{path}: tag {i}: id {tid} appears twice")
            seen.add(tid)
            if tid >= self.dictionary.bytesList.shape[0]:
                raise BoardError(f"{path}: tag {i}: id {tid} is not in {family}")
            if not (all(math.isfinite(v) for v in (cx, cy, side)) and 0.0 < side <= 10.0):
                raise BoardError(f"{path}: tag {i}: centre and side must be finite, side in (0, 10] m")
        # Tags must keep one cell of white between them (their quiet zones), or the
        # detector and the edge fit see one tag's border inside the other's.
        for i in range(len(tags)):
            for j in range(i + 1, len(tags)):
                a, b = tags[i], tags[j]
                gap = max(a[3], b[3]) / self.cells
                sep_x = abs(a[1] - b[1]) - (a[3] + b[3]) / 2
                sep_y = abs(a[2] - b[2]) - (a[3] + b[3]) / 2
                if max(sep_x, sep_y) < gap:
                    raise BoardError(f"{path}: tags {i} (id {a[0]}) and {j} (id {b[0]}) overlap or are closer than one cell")
        self.tags = tags

    @staticmethod
    def load(path: str) -> "Board":
        data = ron.load_file(path, BoardError)
        if not isinstance(data, dict) or "family" not in data:
            raise BoardError(f'{path}: no family: "..." field')
        if set(data) != {"family", "tags"}:
            raise BoardError(f"{path}: cannot read the fields {sorted(set(data) - {'family', 'tags'}) or 'without tags'}")
        tags = []
        for i, t in enumerate(data["tags"] if isinstance(data["tags"], list) else [None]):
            try:
                if not isinstance(t, dict) or set(t) != {"id", "center", "side"}:
                    raise ValueError
                (cx, cy), tid = t["center"], t["id"]
                if not isinstance(tid, int):
                    raise ValueError
                tags.append((tid, float(cx), float(cy), float(t["side"])))
            except (ValueError, TypeError):
                raise BoardError(f"{path}: cannot read tag {i} {t!r} (expected (id: N, center: (x, y), side: s))") from None
        return Board(str(data["family"]), tags, path)

    @property
    def point_count(self) -> int:
        return 4 * len(self.tags)

    def corners(self) -> np.ndarray:
        """(4n, 2) array of the outer corners in the board frame, metres, in point order."""
        out = []
        for _, cx, cy, side in self.tags:
            h = side / 2
            out += [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]
        return np.array(out, dtype=np.float64)

    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): the tags' bounding box with a margin of 1.5 cells."""
        c = self.corners()
        m = 1.5 * max(t[3] for t in self.tags) / self.cells
        return c[:, 0].min() - m, c[:, 1].min() - m, c[:, 0].max() + m, c[:, 1].max() + m

    def render(self, px_per_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """The board image (uint8, white ground) and the 3×3 map from board metres to its
        pixel coordinates (OpenCV's convention: the centre of the top-left pixel is (0, 0))."""
        if not (math.isfinite(px_per_mm) and 0.5 <= px_per_mm <= 100):
            raise BoardError("--px-per-mm must be in [0.5, 100]")
        s = px_per_mm * 1000.0
        x0, y0, x1, y1 = self.extent()
        w, h = int(math.ceil((x1 - x0) * s)), int(math.ceil((y1 - y0) * s))
        img = np.full((h, w), 255, np.uint8)
        to_px = np.array([[s, 0, -x0 * s - 0.5], [0, s, -y0 * s - 0.5], [0, 0, 1]])
        for _, (tid, cx, cy, side) in zip(range(len(self.tags)), self.tags, strict=False):
            n = int(round(side * s))
            if abs(side * s - n) > 1e-6 * n or n % self.cells:
                raise BoardError(
                    f"tag id {tid}: side {side} m is {side * s:g} px at {px_per_mm} px/mm; "
                    f"it must be a whole multiple of {self.cells} px (choose another --px-per-mm)"
                )
            left, top = (cx - side / 2 - x0) * s, (cy - side / 2 - y0) * s
            if abs(left - round(left)) > 1e-6 or abs(top - round(top)) > 1e-6:
                raise BoardError(f"tag id {tid}: its corners do not fall on the pixel grid at {px_per_mm} px/mm")
            marker = cv2.aruco.generateImageMarker(self.dictionary, tid, n, borderBits=1)
            img[int(round(top)) : int(round(top)) + n, int(round(left)) : int(round(left)) + n] = marker
        return img, to_px
