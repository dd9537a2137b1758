"""What the tracker's tests share: the repository's files, servod-vision and servod run as
a user runs them (processes, with the exit code and both streams)."""

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
SHIPPED_BOARD = REPO / "deploy/board.ron"
SHIPPED_CONFIG = REPO / "deploy/servod.ron"
VISP = Path("/usr/share/visp-images-data/ViSP-images")


def servod_bin() -> str:
    """servod as `cargo build --release` leaves it (the README's test command builds it
    first), or $SERVOD_BIN."""
    path = os.environ.get("SERVOD_BIN") or str(REPO / "target/release/servod")
    assert os.access(path, os.X_OK), f"{path}: no servod binary (cargo build --release first, or set SERVOD_BIN)"
    return path


def vision(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """servod-vision ARGV… in this environment, servod named for its configuration calls."""
    env = dict(os.environ, SERVOD_BIN=servod_bin())
    return subprocess.run(
        [sys.executable, "-m", "servod_py.vision.app", *argv], capture_output=True, text=True, timeout=timeout, env=env
    )
