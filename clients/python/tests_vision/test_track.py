"""Tag tracking (track.py) on rendered sequences whose truth is the homography that drew
each frame: the tracked corners as accurate as detection with far fewer detections; a
hidden tag, a tag replaced by another and a jump of the camera give masked points or
re-detected ones, never a wrong point."""

import numpy as np
import pytest
from common import SHIPPED_BOARD

from servod_py.vision.bench import smooth_path
from servod_py.vision.board import Board
from servod_py.vision.sim import Renderer, apply_homography, intrinsics
from servod_py.vision.track import TagTracker

K = intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)


def path(n, jump_at=None):
    """The benchmark's smooth path in front of the board (25 fps), with a jump at `jump_at`."""
    return smooth_path(K, n, jump_at=jump_at)


@pytest.fixture(scope="module")
def board():
    return Board.load(str(SHIPPED_BOARD))


def render(board, hs, hide=None, swap=None):
    """Frames of the homographies; `hide` (tag index, frames) paints over a tag; `swap`
    (board, frames) draws another board (another id in one place) in those frames."""
    img, to_px = board.render(8.0)
    r = other = Renderer(img, to_px, (640, 480))
    if swap:
        img2, to_px2 = swap[0].render(8.0)
        other = Renderer(img2, to_px2, (640, 480))
    rng = np.random.default_rng(4)
    frames = []
    for i, h in enumerate(hs):
        occluders = []
        if hide and i in hide[1]:
            q = board.corners()[4 * hide[0] : 4 * hide[0] + 4]
            occluders.append(apply_homography(h, q.mean(axis=0) + 1.3 * (q - q.mean(axis=0))))
        renderer = other if swap and i in swap[1] else r
        frames.append(renderer.render(h, blur_px=0.5, noise_grey=1.0, occluders=occluders, rng=rng))
    return frames


def run(board, frames, hs):
    tracker = TagTracker(board)
    errors, masks = [], []
    for f, h in zip(frames, hs, strict=True):
        pts, mask, _ = tracker.track(f)
        truth = apply_homography(h, board.corners())
        seen = ~np.isnan(pts[:, 0])
        assert mask == sum(1 << i for i in range(len(seen)) if seen[i])
        errors += list(np.hypot(*(pts[seen] - truth[seen]).T))
        masks.append(mask)
    return tracker, np.array(errors), masks


def test_a_tracked_sequence_is_as_accurate_as_detection_with_a_detection_in_fifty_frames(board):
    hs = path(150)
    tracker, err, masks = run(board, render(board, hs), hs)
    rms = float(np.sqrt(np.mean(err**2)))
    print(f"150 frames: {rms:.4f} px RMS, {err.max():.3f} px max, {tracker.counts.detections} full detections")
    assert all(m == 0xFFFF for m in masks)
    assert rms <= 0.05 and err.max() <= 0.3
    assert tracker.counts.detections <= 3  # the first frame and the periodic verification


def test_a_hidden_tag_is_masked_and_found_again_within_the_retry_interval(board):
    hs = path(90)
    hidden = range(30, 50)
    tracker, err, masks = run(board, render(board, hs, hide=(2, hidden)), hs)
    assert err.max() <= 0.3, "a wrong point while a tag was hidden"
    tag2 = 0xF << 8
    assert all(masks[i] & tag2 == 0 for i in hidden)
    back = next(i for i in range(50, 90) if masks[i] & tag2)
    assert back <= 50 + tracker.retry_every, f"found again at frame {back}"
    assert all(m == 0xFFFF for m in masks[back:])
    # While hidden, not a detection per frame.
    assert tracker.counts.detections <= 2 + len(hidden) // tracker.retry_every + 2


def test_a_tag_replaced_by_another_one_is_dropped_by_its_bits(board):
    # The same board with tag index 1's id changed: tracking it would follow the impostor.
    tags = list(board.tags)
    tid, cx, cy, side = tags[1]
    tags[1] = (tid + 20, cx, cy, side)
    impostor = Board(board.family, tags)
    hs = path(60)
    swapped = range(25, 60)
    tracker, err, masks = run(board, render(board, hs, swap=(impostor, swapped)), hs)
    assert all(masks[i] & (0xF << 4) == 0 for i in swapped), "the impostor's corners were reported as tag 1"
    assert all(masks[i] & ~(0xF << 4) & 0xFFFF == 0xFFFF & ~(0xF << 4) for i in swapped)
    assert tracker.counts.identity_failures >= 1 and err.max() <= 0.3


def test_a_jump_of_the_camera_is_detected_again_in_the_same_frame(board):
    hs = path(40, jump_at=20)
    tracker, err, masks = run(board, render(board, hs), hs)
    assert err.max() <= 0.3 and all(m == 0xFFFF for m in masks)
    assert tracker.counts.detections >= 2  # the jump needed the detector


def test_a_tag_leaving_the_image_is_masked_before_its_edges_leave_rather_than_fitted_to_the_border(board):
    # Frames 200-275 of the benchmark's path: tag index 3 leaves the image at the bottom.
    hs = smooth_path(K, 276)[200:]
    tracker, err, masks = run(board, render(board, hs), hs)
    tag3 = [apply_homography(h, board.corners()[12:16]) for h in hs]
    truth_out = [i for i, c in enumerate(tag3) if not np.all((c > 2) & (c < [637, 477]))]
    assert truth_out, "the path does not take tag 3 out of the image"
    print(f"{len(truth_out)} frames with tag 3 partly out; max error {err.max():.3f} px")
    assert err.max() <= 0.3
    assert all(masks[i] & (0xF << 12) == 0 for i in truth_out)
