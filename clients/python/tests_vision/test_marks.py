"""Mark targets (marks.py): ViSP's mire-2 sequence (Debian's visp-images-data: 501 frames
of a target with four white dots filmed by a moving camera) tracked from clicked seeds
through `servod-vision detect`, checked against OpenCV's blob detector and the dots'
geometry; rendered marks against the exact centroid of each projected disc; bad input."""

import math

import cv2
import numpy as np
import pytest
from common import REPO, VISP, vision

from servod_py.vision.marks import MarkTarget, MarkTracker, consistent, ellipse_centre, project
from servod_py.vision.sim import PlatesRenderer, Renderer, apply_homography, intrinsics, plane_homography

MIRE2 = VISP / "mire-2"
# Where a user clicks on the four dots of the first frame (to a pixel or two).
SEEDS = [(85.0, 179.0), (215.0, 167.0), (242.0, 248.0), (93.0, 266.0)]


def four_dots(tmp_path, seeds) -> str:
    text = (REPO / "deploy/marks-four.ron").read_text().rstrip().rstrip(")")
    p = tmp_path / "marks.ron"
    p.write_text(text + f"    seeds: Some([{', '.join(f'({u}, {v})' for u, v in seeds)}]),\n)\n")
    return str(p)


def blobs(img):
    """OpenCV's SimpleBlobDetector: bright blobs of a dot's size (an independent finder)."""
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor, p.blobColor = True, 255
    p.filterByArea, p.minArea, p.maxArea = True, 30, 400
    p.filterByCircularity = p.filterByConvexity = p.filterByInertia = False
    return np.array([k.pt for k in cv2.SimpleBlobDetector_create(p).detect(img)])


def test_mire2s_four_dots_are_tracked_through_every_frame_without_a_loss_or_a_swap(tmp_path):
    assert MIRE2.exists(), "Debian's visp-images-data is not installed"
    frames = tmp_path / "frames.csv"
    r = vision("detect", "--target", four_dots(tmp_path, SEEDS), "--images", str(MIRE2), "--frames-out", str(frames))
    assert r.returncode == 0, r.stderr
    print(r.stdout)
    rows = [line.split(",") for line in frames.read_text().splitlines()[1:]]
    pts = np.array([[float(v) for v in row[2:]] for row in rows]).reshape(len(rows), 4, 2)
    assert len(pts) == 501 and np.all(np.isfinite(pts)), "a dot was lost"
    assert "0 losses" in r.stdout
    # No swap: the four dots keep their order round the quadrilateral (the sign of its
    # area) and none jumps by more than the dots' spacing allows between frames.
    x, y = pts[..., 0], pts[..., 1]
    area = 0.5 * (x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1)
    assert np.all(np.sign(area) == np.sign(area[0]))
    steps = np.hypot(*np.moveaxis(np.diff(pts, axis=0), -1, 0))
    assert steps.max() < 20.0
    # Against OpenCV's blob detector, frame by frame.
    near = []
    for i, p in enumerate(sorted(MIRE2.glob("image.*.pgm"))):
        kp = blobs(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))
        near += [float(np.min(np.hypot(*(kp - q).T))) for q in pts[i]]
    near_a = np.array(near)
    second = pts[2:] - 2 * pts[1:-1] + pts[:-2]
    smooth = np.sqrt(np.mean(np.sum(second**2, axis=2), axis=0))
    print(
        f"mire-2: 501/501 frames, blob detector within {np.median(near_a):.3f} px (median), "
        f"{100 * np.mean(near_a < 0.5):.1f} % within 0.5 px; smoothness (RMS second difference) {np.round(smooth, 2).tolist()} px"
    )
    # The blob detector thresholds at many levels and, where a dot nears the board's light
    # edge, merges it with the edge at the low ones: its centre is off there, not ours.
    assert np.median(near_a) <= 0.05 and np.mean(near_a < 0.5) >= 0.85


def disc_centroid(h, centre, radius, n=2000):
    """The exact centroid of the image of a disc under the homography h: the polygon of
    its boundary's images (shoelace formula)."""
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    p = apply_homography(h, np.column_stack([centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)]))
    x, y, xn, yn = p[:, 0], p[:, 1], np.roll(p[:, 0], -1), np.roll(p[:, 1], -1)
    cross = x * yn - xn * y
    a = cross.sum() / 2
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6 * a)


def test_rendered_marks_centroids_are_the_exact_centroids_of_the_projected_discs():
    target = MarkTarget.load(str(REPO / "deploy/marks-four.ron"))
    img, to_px = target.render(10.0)
    k = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)
    renderer = Renderer(img, to_px, (640, 480), background=0)
    rng = np.random.default_rng(2)
    err, bias = [], []
    for _ in range(30):
        tilt, az = math.radians(rng.uniform(0, 50)), rng.uniform(0, 2 * math.pi)
        r = cv2.Rodrigues(np.array([math.cos(az), math.sin(az), 0.0]) * tilt)[0]
        h = plane_homography(
            k, r, r @ np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), -rng.uniform(0.3, 0.6)]), np.eye(4)
        )
        frame = renderer.render(h, blur_px=0.7, noise_grey=1.0, rng=rng)
        centres = apply_homography(h, target.centres[:, :2])
        seeded = MarkTarget(target.centres, target.radii, centres + rng.uniform(-1.5, 1.5, centres.shape))
        pts, mask, _ = MarkTracker(seeded, correct_perspective=False).track(frame)
        assert mask == 0xF
        for i, (c, rad) in enumerate(zip(target.centres, target.radii, strict=True)):
            exact = disc_centroid(h, c[:2], rad)
            err.append(float(np.hypot(*(pts[i] - exact))))
            bias.append(float(np.hypot(*(exact - centres[i]))))
    rms = float(np.sqrt(np.mean(np.square(err))))
    print(
        f"marks: centroid {rms:.4f} px RMS from the projected disc's; the disc's centroid is "
        f"{np.mean(bias):.3f} px (mean) / {np.max(bias):.3f} px (max) from the image of its centre"
    )
    assert rms <= 0.05


def test_corrected_for_perspective_the_marks_points_are_the_images_of_their_centres():
    # Views as above, tilted up to 60°; the truth is each mark's centre through the true
    # projection.
    k = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)
    rng = np.random.default_rng(5)
    four = MarkTarget.load(str(REPO / "deploy/marks-four.ron"))
    img, to_px = four.render(10.0)
    renderer = Renderer(img, to_px, (640, 480), background=0)
    raw: list[float] = []
    corrected: list[float] = []
    for _ in range(30):
        tilt, az = math.radians(rng.uniform(0, 60)), rng.uniform(0, 2 * math.pi)
        r = cv2.Rodrigues(np.array([math.cos(az), math.sin(az), 0.0]) * tilt)[0]
        h = plane_homography(
            k, r, r @ np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), -rng.uniform(0.3, 0.6)]), np.eye(4)
        )
        frame = renderer.render(h, blur_px=0.7, noise_grey=1.0, rng=rng)
        truth = apply_homography(h, four.centres[:, :2])
        seeded = MarkTarget(four.centres, four.radii, truth + rng.uniform(-1.5, 1.5, truth.shape))
        for correct, out in ((False, raw), (True, corrected)):
            pts, mask, _ = MarkTracker(seeded, correct_perspective=correct).track(frame)
            assert mask == 0xF
            out.extend(np.hypot(*(pts - truth).T).tolist())
    rms = [float(np.sqrt(np.mean(np.square(e)))) for e in (raw, corrected)]
    print(
        f"marks, images of the centres: raw centroids {rms[0]:.4f} px RMS, {max(raw):.3f} px max; "
        f"corrected {rms[1]:.4f} px RMS, {max(corrected):.3f} px max"
    )
    assert rms[1] <= 0.05 and max(corrected) <= 0.15
    assert rms[1] < 0.5 * rms[0], "the correction must remove most of the bias"


def test_the_correction_is_exact_for_a_disc_whose_centroid_is_known():
    # The ellipse's centre against the exact centroid of the projected disc (shoelace).
    k = intrinsics(700.0, 700.0, 0.0, 320.0, 240.0)
    r = cv2.Rodrigues(np.array([0.6, -0.3, 0.1]))[0]
    h = plane_homography(k, r, r @ np.array([0.01, -0.02, -0.35]), np.eye(4))
    for centre, radius in (((0.0, 0.0), 0.01), ((0.05, -0.03), 0.006), ((-0.04, 0.05), 0.012)):
        e = ellipse_centre(h, np.array(centre), radius)
        assert e is not None
        assert np.hypot(*(e - disc_centroid(h, centre, radius, n=20000))) < 1e-6


def test_marks_without_seeds_or_lost_are_refused_or_masked_never_guessed(tmp_path):
    r = vision(
        "detect", "--target", str(REPO / "deploy/marks-four.ron"), "--images", str(MIRE2), "--frames-out", str(tmp_path / "f.csv")
    )
    assert r.returncode == 2 and "seeds" in r.stderr and not (tmp_path / "f.csv").exists()
    target = MarkTarget.load(four_dots(tmp_path, SEEDS))
    tracker = MarkTracker(target)
    first = cv2.imread(str(MIRE2 / "image.0001.pgm"), cv2.IMREAD_GRAYSCALE)
    assert tracker.track(first)[1] == 0xF
    # A frame without the target: every point masked.
    pts, mask, _ = tracker.track(np.full_like(first, 40))
    assert mask == 0 and np.all(np.isnan(pts))
    # Two marks painted into one blob: the merged one is not either of them.
    merged = first.copy()
    cv2.line(merged, (85, 179), (215, 167), 255, 14)
    tracker = MarkTracker(target)
    tracker.track(first)
    pts, mask, _ = tracker.track(merged)
    assert mask & 0b11 == 0, "a merged blob was reported as a mark"


@pytest.mark.parametrize("name", ["marks-four.ron", "marks-table-i.ron"])
def test_the_shipped_mark_targets_load(name):
    t = MarkTarget.load(str(REPO / "deploy" / name))
    assert t.point_count == (4 if name == "marks-four.ron" else 12) and t.seeds is None


def plates_in_view(plates):
    """A renderer of `plates` (MarkTarget.plates) into a 640×480 camera, and each plate's
    frame in the target's (moved by its height along z)."""
    raised = [np.eye(4) for _ in plates]
    for m, (z, _, _) in zip(raised, plates, strict=True):
        m[2, 3] = z
    return PlatesRenderer([(img, to_px) for _, img, to_px in plates], (640, 480)), raised


def twelve_mark_paths(rng, paths, frames):
    """Camera paths (camera → world poses), each from the Table I goal (0.6 m in front of
    the target, looking along +z, every mark clear of the others) to a pose tilted up to
    25° and moved a few centimetres, in equal steps."""
    for _ in range(paths):
        axis = rng.uniform(-1, 1, 3)
        axis *= math.radians(rng.uniform(10, 25)) / np.linalg.norm(axis)
        shift = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.0])
        path = []
        for s in np.linspace(0.0, 1.0, frames):
            r = cv2.Rodrigues(s * axis)[0]
            path.append((r, s * shift - r @ np.array([0.0, 0.0, 0.6])))
        yield path


def test_the_twelve_marks_on_three_plates_are_rendered_and_tracked_to_the_images_of_their_centres():
    # The truth: each mark's 3-D centre through the pinhole, not the plates' homographies
    # the renderer used. One tracker per path, seeded a pixel or two off in its first view.
    target = MarkTarget.load(str(REPO / "deploy/marks-table-i.ron"))
    plates = target.plates(8.0)
    assert [z for z, _, _ in plates] == [-0.04, 0.0, 0.04]
    renderer, raised = plates_in_view(plates)
    k = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)
    rng = np.random.default_rng(11)
    err: list[float] = []
    overlapped = clear_missed = 0
    for path in twelve_mark_paths(rng, 6, 30):
        tracker = None
        for r, p in path:
            frame = renderer.render([plane_homography(k, r, p, m) for m in raised], blur_px=0.5, noise_grey=1.0, rng=rng)
            cam = (target.centres - p) @ r  # world → camera: rᵀ (x − p), row-wise
            truth = (cam @ k.T)[:, :2] / cam[:, 2:3]
            if tracker is None:
                seeds = truth + rng.uniform(-1.5, 1.5, truth.shape)
                tracker = MarkTracker(MarkTarget(target.centres, target.radii, seeds))
            pts, mask, _ = tracker.track(frame)
            # Marks of different planes overlap in some views (parallax): such a mark may
            # be masked, never misplaced; one clear of the others by 4 px is found.
            radius = 800.0 * target.radii / cam[:, 2]
            gap = np.hypot(*(truth[:, None] - truth[None]).T) - radius[:, None] - radius[None]
            np.fill_diagonal(gap, np.inf)
            clear = gap.min(axis=1) > 4.0
            seen = np.array([bool(mask >> i & 1) for i in range(12)])
            overlapped += int((~clear).sum())
            clear_missed += int((clear & ~seen).sum())
            err.extend(np.hypot(*(pts[seen] - truth[seen]).T).tolist())
    rms = float(np.sqrt(np.mean(np.square(err))))
    print(
        f"twelve marks on three plates: {rms:.4f} px RMS, {max(err):.3f} px max from the images of the centres "
        f"({len(err)} marks seen; {overlapped} overlapping another in the image, {clear_missed} clear but missed)"
    )
    assert rms <= 0.05 and max(err) <= 0.2
    assert clear_missed == 0


def test_marks_merged_in_the_first_image_are_found_once_they_part():
    # Mark 0 (plane z = 0) hides mark 4 (z = 0.08) exactly in the first view; the camera
    # then slides sideways and parallax parts them. Merged, neither is reported; parted,
    # both are found where their centres project, carried from their seeds by the motion
    # of the other marks of their planes.
    near = [(0.0, 0.0), (-0.06, -0.05), (0.06, -0.05), (0.0, 0.06)]
    far = [(0.0, 0.0), (-0.08, 0.07), (0.08, 0.07), (0.0, -0.09)]
    centres = np.array([(x, y, 0.0) for x, y in near] + [(x * 1.16, y * 1.16, 0.08) for x, y in far])
    target = MarkTarget(centres, np.full(8, 0.005), None)
    plates = target.plates(8.0)
    renderer, raised = plates_in_view(plates)
    k = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)
    rng = np.random.default_rng(3)
    tracker = None
    masks, errs = [], []
    for cx in np.linspace(0.0, 0.12, 41):
        p = np.array([cx, 0.0, -0.5])
        frame = renderer.render([plane_homography(k, np.eye(3), p, m) for m in raised], blur_px=0.5, noise_grey=1.0, rng=rng)
        cam = centres - p
        truth = (cam @ k.T)[:, :2] / cam[:, 2:3]
        if tracker is None:
            assert np.hypot(*(truth[0] - truth[4])) < 1e-9  # one blob in the first image
            tracker = MarkTracker(MarkTarget(centres, target.radii, truth.copy()))
        pts, mask, _ = tracker.track(frame)
        masks.append(mask)
        seen = np.array([bool(mask >> i & 1) for i in range(8)])
        errs.extend(np.hypot(*(pts[seen] - truth[seen]).T).tolist())
    assert masks[0] & 0b10001 == 0, "a merged blob was reported as a mark"
    assert all(m == 0xFF for m in masks[-10:]), [bin(m) for m in masks]
    assert max(errs) <= 0.2, max(errs)


def table_i_path(frames):
    """Camera poses (camera → world) in equal steps from the Table I start to the goal of
    servo-demo --twelve-marks: the goal 0.6 m in front of the target, upside down as
    servod_sim's look_at makes it; the start x = R x* + t away, uθ = (28.1, −33.8, 96.1)°,
    t = 0.4 m along (−0.11, 0.99, 0.10) (paper Table I)."""
    rot = cv2.Rodrigues(np.radians([28.1, -33.8, 96.1]))[0]
    t = np.array([-0.11, 0.99, 0.10])
    t *= 0.4 / np.linalg.norm(t)
    r_goal, p_goal = np.diag([-1.0, -1.0, 1.0]), np.array([0.0, 0.0, -0.6])
    r_start, p_start = r_goal @ rot.T, p_goal - r_goal @ rot.T @ t
    turn = cv2.Rodrigues(r_start.T @ r_goal)[0].ravel()
    for s in np.linspace(0.0, 1.0, frames):
        yield r_start @ cv2.Rodrigues(s * turn)[0], (1 - s) * p_start + s * p_goal


def test_along_the_table_i_motion_marks_that_cross_by_parallax_are_masked_never_swapped():
    # From the Table I start to the goal, marks of different planes pass over one another
    # (5 and 8, 7 and 10 for a second) and mark 11 leaves the image. A mark that lost its
    # own blob used to take a neighbour's (mark 8 5-7 px off, 7 and 10 swapped, 36 px):
    # each found mark must now be its centre's image through the one projective camera
    # that explains the others, and a lost mark is looked for where the last frame's camera
    # puts it.
    target = MarkTarget.load(str(REPO / "deploy/marks-table-i.ron"))
    renderer, raised = plates_in_view(target.plates(8.0))
    k = intrinsics(812.0, 795.0, 0.0, 331.0, 247.0)
    rng = np.random.default_rng(5)
    tracker = None
    misplaced, masks = [], []
    for j, (r, p) in enumerate(table_i_path(90)):
        frame = renderer.render([plane_homography(k, r, p, m) for m in raised], blur_px=0.5, noise_grey=1.0, rng=rng)
        cam = (target.centres - p) @ r
        truth = (cam @ k.T)[:, :2] / cam[:, 2:3]
        if tracker is None:
            tracker = MarkTracker(MarkTarget(target.centres, target.radii, truth + rng.uniform(-1.5, 1.5, truth.shape)))
        pts, mask, _ = tracker.track(frame)
        masks.append(mask)
        err = np.hypot(*(pts - truth).T)
        misplaced += [(j, i, round(float(err[i]), 2)) for i in range(12) if mask >> i & 1 and err[i] > 0.5]
    assert tracker is not None
    print(f"Table I path: {tracker.inconsistent} marks dropped as inconsistent, {tracker.losses} losses")
    assert not misplaced, misplaced
    # Found again once they part, and at the goal all of them.
    assert all(m == 0xFFF for m in masks[-15:]), [bin(m) for m in masks[-15:]]
    assert sum(bin(m).count("1") for m in masks) > 0.8 * 12 * len(masks)


def test_one_projective_camera_must_explain_the_marks_found():
    # Twelve marks on three planes through a known camera: exact, every mark kept and P
    # projects them; one moved by 5 px (a neighbour's blob) is the one dropped.
    target = MarkTarget.load(str(REPO / "deploy/marks-table-i.ron"))
    k = intrinsics(812.0, 795.0, 0.0, 331.0, 247.0)
    r, p = next(iter(table_i_path(90)))
    cam = (target.centres - p) @ r
    truth = (cam @ k.T)[:, :2] / cam[:, 2:3]
    keep, cam_p = consistent(target.centres, truth, list(range(12)))
    assert keep == list(range(12)) and cam_p is not None
    assert np.abs(project(cam_p, target.centres) - truth).max() < 1e-6
    moved = truth.copy()
    moved[7] += (3.0, 4.0)
    keep, _ = consistent(target.centres, moved, list(range(12)))
    assert keep == [i for i in range(12) if i != 7], keep
    # Marks on one plane cannot test one another this way: all kept, no camera.
    flat = target.centres[:4]
    assert consistent(np.vstack([flat, flat + (0.2, 0.0, 0.0)]), np.vstack([truth[:4], truth[:4] + 50.0]), list(range(8))) == (
        list(range(8)),
        None,
    )


def test_a_blob_beside_a_hidden_mark_is_not_taken_for_it():
    # The goal view; mark 9's disc painted over and a disc of its size drawn 6 px off (as a
    # neighbouring mark that crossed it would be): the tracker masks mark 9 rather than
    # report the other blob, and finds it again when its disc is back.
    target = MarkTarget.load(str(REPO / "deploy/marks-table-i.ron"))
    renderer, raised = plates_in_view(target.plates(8.0))
    k = intrinsics(812.0, 795.0, 0.0, 331.0, 247.0)
    rng = np.random.default_rng(2)
    r, p = np.diag([-1.0, -1.0, 1.0]), np.array([0.0, 0.0, -0.6])
    cam = (target.centres - p) @ r
    truth = (cam @ k.T)[:, :2] / cam[:, 2:3]
    radius_px = 812.0 * float(target.radii[9]) / float(cam[9, 2])
    tracker = MarkTracker(MarkTarget(target.centres, target.radii, truth.copy()))
    masks = []
    for j in range(12):
        frame = renderer.render([plane_homography(k, r, p, m) for m in raised], blur_px=0.5, noise_grey=1.0, rng=rng)
        if 3 <= j < 8:
            c = tuple(int(v) for v in np.rint(truth[9]))
            cv2.circle(frame, c, int(radius_px) + 3, int(np.median(frame)), -1)
            cv2.circle(frame, (c[0] + 6, c[1]), int(radius_px), 255, -1)
        pts, mask, _ = tracker.track(frame)
        masks.append(mask)
        if mask >> 9 & 1:
            assert np.hypot(*(pts[9] - truth[9])) < 0.5, (j, pts[9], truth[9])
    assert all(m >> 9 & 1 == 0 for m in masks[3:8]), [bin(m) for m in masks]
    assert masks[-1] == 0xFFF and tracker.inconsistent >= 1, (bin(masks[-1]), tracker.inconsistent)
