"""servod-vision on a photograph nobody here made: ViSP's AprilTag.pgm (Debian's
visp-images-data), twelve tag36h11 tags, against the corners in ViSP's own
ground_truth_detection.txt."""

import numpy as np
from common import VISP, vision

APRILTAG = VISP / "AprilTag"
IDS = range(8, 20)


def visp_corners() -> dict:
    """ViSP's corners per tag id: its file gives `36h11_id:_N` and four (row, column) pairs,
    pixel centres at half-integers (AprilTag's convention); returned as OpenCV's (u, v),
    pixel centres at integers."""
    words = (APRILTAG / "ground_truth_detection.txt").read_text().split()
    out = {}
    for i in range(0, len(words), 9):
        rc = np.array([float(w) for w in words[i + 1 : i + 9]]).reshape(4, 2)
        out[int(words[i].rsplit("_", 1)[1])] = rc[:, ::-1] - 0.5
    return out


def test_all_twelve_tags_of_visps_photograph_are_found_where_visp_found_them(tmp_path):
    assert APRILTAG.exists(), "Debian's visp-images-data is not installed"
    images = tmp_path / "images"
    images.mkdir()
    (images / "AprilTag.pgm").write_bytes((APRILTAG / "AprilTag.pgm").read_bytes())
    # A board file naming the photograph's tags, in a layout that is not the photograph's:
    # the board's homography fit must see that and keep each tag's own corners.
    tags = ", ".join(f"(id: {i}, center: ({0.2 * (i - 8):.1f}, 0.0), side: 0.05)" for i in IDS)
    board = tmp_path / "board.ron"
    board.write_text(f'(family: "tag36h11", tags: [{tags}])\n')
    frames = tmp_path / "frames.csv"
    r = vision("detect", "--target", str(board), "--images", str(images), "--frames-out", str(frames))
    assert r.returncode == 0, r.stderr
    assert "1 frames kept each tag's own corners" in r.stdout, r.stdout
    row = frames.read_text().splitlines()[1].split(",")[2:]
    pts = np.array([float(v) for v in row]).reshape(-1, 2)
    assert np.all(np.isfinite(pts)), "a tag was not found"
    truth = visp_corners()
    errors = []
    for k, tid in enumerate(IDS):
        ours = pts[4 * k : 4 * k + 4]
        for corner in truth[tid]:
            errors.append(float(np.min(np.hypot(*(ours - corner).T))))
    errors_a = np.array(errors)
    rms = float(np.sqrt(np.mean(errors_a**2)))
    print(f"AprilTag.pgm: 12 of 12 tags, corners {rms:.3f} px RMS, {errors_a.max():.3f} px max from ViSP's")
    assert rms <= 0.2 and errors_a.max() <= 0.5
