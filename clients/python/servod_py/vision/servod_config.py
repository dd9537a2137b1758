"""servod.ron, read and written through servod itself (`servod config get|set`), never as
text (DESIGN.md)."""

import json
import os
import shutil
import subprocess

from servod_py.vision.errors import InputError


def servod_config(*argv: str) -> str:
    """Runs `servod config ARGV…` ($SERVOD_BIN, else servod on PATH); its output, or the
    reason it refused as an InputError."""
    binary = os.environ.get("SERVOD_BIN") or shutil.which("servod")
    if not binary:
        raise InputError("servod not found: put it on PATH or set SERVOD_BIN (servod.ron is read and written through it)")
    try:
        r = subprocess.run([binary, "config", *argv], capture_output=True, text=True, timeout=60)
    except OSError as e:
        raise InputError(f"{binary}: {e.strerror}") from None
    if r.returncode != 0:
        raise InputError(r.stderr.strip().removeprefix("servod: ") or f"servod config {argv[0]} failed")
    return r.stdout


def read_config(path):
    """The target's point count and the frames service of a valid servod configuration."""
    data = json.loads(servod_config("get", "--config", path))
    return len(data["target"]["desired"]), data["services"]["frames"]


def check_count(target, count, path):
    if count != target.point_count:
        raise InputError(
            f"{path}: target.desired has {count} points but {target.path} gives {target.point_count} "
            "(teach the goal with this target first)"
        )
