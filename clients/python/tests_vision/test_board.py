"""Board files (board.py): the shipped board, and what a bad file is refused for."""

from pathlib import Path

import numpy as np
import pytest

from servod_py.vision.board import Board, BoardError

SHIPPED = Path(__file__).resolve().parents[3] / "deploy/board.ron"
TAG = "(id: {}, center: ({}, 0), side: 0.05)"


def test_the_shipped_board_has_four_tags_whose_corners_are_squares_of_the_given_side():
    b = Board.load(str(SHIPPED))
    assert b.family == "tag36h11" and len(b.tags) == 4
    c = b.corners()
    assert c.shape == (16, 2)
    for k, (_, cx, cy, side) in enumerate(b.tags):
        q = c[4 * k : 4 * k + 4]
        # Top-left, top-right, bottom-right, bottom-left, centred on the tag's centre.
        assert np.allclose(q.mean(axis=0), [cx, cy])
        assert np.allclose(q[1] - q[0], [side, 0.0]) and np.allclose(q[3] - q[0], [0.0, side])


@pytest.mark.parametrize(
    "text, reason",
    [
        ('(family: "tag99", tags: [(id: 0, center: (0, 0), side: 0.05)])', "unknown tag family"),
        (f'(family: "tag36h11", tags: [{TAG.format(3, 0)}, {TAG.format(3, 0.2)}])', "appears twice"),
        (f'(family: "tag36h11", tags: [{TAG.format(0, 0)}, {TAG.format(1, 0.03)}])', "overlap"),
        ('(family: "tag36h11", tags: [(id: 0, center: (0, 0), side: 0)])', "side in (0, 10]"),
        ('(family: "tag36h11", tags: [(id: 0, centre: (0, 0), side: 0.05)])', "cannot read"),
        ("(tags: [])", "no family"),
    ],
)
def test_a_bad_board_is_refused_with_the_reason(tmp_path, text, reason):
    p = tmp_path / "board.ron"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(BoardError) as e:
        Board.load(str(p))
    assert reason in str(e.value), str(e.value)
