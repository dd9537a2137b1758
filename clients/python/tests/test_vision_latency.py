"""servod-vision run --source sim as a process: each frame is published a camera's latency
after its capture (DESIGN.md: the tracker stamps at capture), without lowering the rate."""

import json
import os
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
# servod-vision runs in the tracker's environment (OpenCV), not in this one (README, "Install").
VISION_PYTHON = os.environ.get("SERVOD_PYTHON", str(ROOT / ".venv/bin/python"))
# servod itself reads and writes servod.ron (built by the README's test command before pytest).
SERVOD_BIN = os.environ.get("SERVOD_BIN", str(ROOT / "target/release/servod"))


def servod_config(*argv):
    r = subprocess.run([SERVOD_BIN, "config", *argv], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout


CAMERA = {"fx": 600.0, "fy": 600.0, "skew": 0.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
BOARD_TO_WORLD = [[-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]


def run_sim(tmp_path, latency_ms=None, extra=(), seconds=3.0, during=None, masks=None, summary=None):
    """Runs the tracker on the sim source for `seconds` while publishing a fixed robot state;
    returns (exit code, stderr, [(capture ns, publish ns, seen ns)]). `during(sim_path)` is
    called on every round of the loop; `masks` collects (capture ns, valid mask); `summary`
    (a dict) gets the run's closing JSON line."""
    import iceoryx2 as iox2

    from servod_py.bus import latest_value_service
    from servod_py.messages import ROBOT_BODY_CAMERA, FeatureFrame, RobotState

    prefix = f"pytest-vision/{os.getpid()}/{tmp_path.name}"
    config = tmp_path / "servod.ron"
    # The shipped configuration with a goal of 16 points (the board's 4 tags) and our service.
    config.write_text((ROOT / "deploy/servod.ron").read_text(encoding="utf-8"), encoding="utf-8")
    desired = [[200.0 + 20.0 * (i % 4), 150.0 + 30.0 * (i // 4) + (i % 4) ** 2] for i in range(16)]
    servod_config("set", "--config", str(config), "--", "target.desired", json.dumps(desired))
    servod_config("set", "--config", str(config), "--", "services.frames", json.dumps(f"{prefix}/frames"))
    sim = {"camera": CAMERA, "board_to_world": BOARD_TO_WORLD}
    if latency_ms is not None:
        sim["latency_ms"] = latency_ms
    (tmp_path / "sim.json").write_text(json.dumps(sim), encoding="utf-8")

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    states = latest_value_service(node, f"{prefix}/state", RobotState).publisher_builder().create()
    frames = latest_value_service(node, f"{prefix}/frames", FeatureFrame).subscriber_builder().buffer_size(1).create()
    # The camera 0.5 m in front of the board, looking at it.
    state = RobotState(seq=1, stamp_ns=time.clock_gettime_ns(time.CLOCK_MONOTONIC), body=ROBOT_BODY_CAMERA)
    state.position[:] = [0.0, 0.0, -0.5]
    state.orientation[:] = [0.0, 0.0, 0.0, 1.0]
    states.loan_uninit().write_payload(state).send()
    argv = [VISION_PYTHON, "-m", "servod_py.vision.app", "run", "--target", str(ROOT / "deploy/board.ron")]
    argv += ["--config", str(config), "--source", "sim", "--sim", str(tmp_path / "sim.json")]
    argv += ["--state", f"{prefix}/state", "--duration", str(seconds), "--quiet", *extra]
    env = dict(os.environ, SERVOD_BIN=SERVOD_BIN)
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    seen = []
    deadline = time.monotonic() + seconds + 30
    while proc.poll() is None and time.monotonic() < deadline:
        state.seq += 1
        state.stamp_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        states.loan_uninit().write_payload(state).send()
        s = frames.receive()
        while s is not None:
            f = s.payload().contents
            seen.append((f.capture_stamp_ns, f.publish_stamp_ns, time.clock_gettime_ns(time.CLOCK_MONOTONIC)))
            if masks is not None:
                masks.append((f.capture_stamp_ns, f.valid_mask))
            s = frames.receive()
        if during is not None:
            during(tmp_path / "sim.json")
        time.sleep(0.002)
    if proc.poll() is None:
        proc.kill()
    out, err = proc.communicate(timeout=10)
    if summary is not None and out.strip():
        summary.update(json.loads(out.strip().splitlines()[-1]))
    return proc.returncode, err, seen


def ages_ms(seen):
    return sorted((p - c) * 1e-6 for c, p, _ in seen)


def test_the_sim_camera_publishes_each_frame_its_latency_after_capture_at_the_full_rate(tmp_path):
    code, err, seen = run_sim(tmp_path, latency_ms=70.0)
    assert code == 0, err
    ages = ages_ms(seen)
    assert len(ages) > 40, f"{len(ages)} frames in 3 s"
    # Never before the latency; at most a few ms after it (the loop's wake-up on a loaded VM).
    assert ages[0] >= 70.0, ages[:5]
    assert ages[len(ages) // 2] < 80.0, ages

    # Pipelined like a camera: the latency does not lower the rate. Judged against the same
    # tracker without latency on this machine (25 fps asked; a loaded 2-core VM gives less),
    # each the better of two runs, taken in turns, so that a busy moment of the machine
    # slows one run of each rather than deciding the comparison.
    def rate(frames):
        return (len(frames) - 1) / ((frames[-1][0] - frames[0][0]) * 1e-9)

    with_latency, without = [rate(seen)], []
    for k in range(2):
        (tmp_path / f"none{k}").mkdir()
        code, err, prompt = run_sim(tmp_path / f"none{k}", latency_ms=0.0)
        assert code == 0, err
        without.append(rate(prompt))
        if k == 0:
            (tmp_path / "again").mkdir()
            code, err, again = run_sim(tmp_path / "again", latency_ms=70.0)
            assert code == 0, err
            with_latency.append(rate(again))
    assert max(with_latency) > 0.85 * max(without), f"{with_latency} fps with 70 ms latency, {without} without"


def test_without_latency_in_the_description_the_sim_uses_a_cameras_60_ms_and_the_flag_overrides_it(tmp_path):
    (tmp_path / "default").mkdir()
    code, err, seen = run_sim(tmp_path / "default", seconds=2.0)
    assert code == 0, err
    ages = ages_ms(seen)
    # Never before 60 ms; the median late only by what a slow VM's render and detection add
    # (up to 20 ms measured on a loaded 2-core VM).
    assert ages and ages[0] >= 60.0 and ages[len(ages) // 2] < 80.0, ages
    (tmp_path / "none").mkdir()
    code, err, seen = run_sim(tmp_path / "none", latency_ms=60.0, extra=("--latency-ms", "0"), seconds=2.0)
    assert code == 0, err
    ages = ages_ms(seen)
    # Published straight after the detection: sooner than the 60 ms the description asks,
    # which the run above never was.
    assert ages and ages[0] < 60.0, ages


@pytest.mark.parametrize("flag, sim", [(("--latency-ms", "-5"), None), (("--latency-ms", "nan"), None), ((), 2000.0)])
def test_a_latency_out_of_range_is_refused_with_exit_2(tmp_path, flag, sim):
    code, err, seen = run_sim(tmp_path, latency_ms=sim, extra=flag, seconds=1.0)
    assert code == 2, err
    assert "latency" in err, err
    assert not seen


def test_a_tag_hidden_while_running_leaves_the_mask_for_that_time_only(tmp_path):
    """The description's occlude_at, written while the tracker runs, hides the tag then."""
    window: dict[str, int] = {}

    def hide_tag_2(sim_path):
        if not window and time.monotonic() > started + 1.0:
            at = time.monotonic() + 0.5
            window["from_ns"], window["to_ns"] = int(at * 1e9), int((at + 0.8) * 1e9)
            spec = json.loads(sim_path.read_text(encoding="utf-8"))
            spec["occlude_at"] = [[2, at, 0.8]]
            tmp = sim_path.with_suffix(".tmp")
            tmp.write_text(json.dumps(spec), encoding="utf-8")
            tmp.replace(sim_path)

    masks: list = []
    started = time.monotonic()
    code, err, seen = run_sim(tmp_path, latency_ms=0.0, seconds=3.5, during=hide_tag_2, masks=masks)
    assert code == 0, err
    tag_2 = 0xF << 8  # points 8-11: the third tag's corners
    inside = [m for c, m in masks if window["from_ns"] + 50_000_000 <= c <= window["to_ns"] - 50_000_000]
    outside = [m for c, m in masks if c < window["from_ns"] - 50_000_000 or c > window["to_ns"] + 50_000_000]
    assert len(inside) >= 10 and len(outside) >= 20, (len(inside), len(outside))
    assert all(m & tag_2 == 0 for m in inside), [hex(m) for m in inside]
    assert all(m == 0xFFFF for m in outside), [hex(m) for m in outside]


@pytest.mark.parametrize("latency_ms", [0.0, 70.0])
def test_the_closing_summary_splits_capture_to_publication_into_source_processing_and_the_held_latency(tmp_path, latency_ms):
    """The run's own account of each frame's time against the stamps the frames carry on the
    bus: capture -> publication as the subscriber sees it, of which the held latency is no
    part of the processing."""
    summary: dict = {}
    code, err, seen = run_sim(tmp_path, latency_ms=latency_ms, extra=("--latency-ms", str(latency_ms)), summary=summary)
    assert code == 0, err
    assert summary["frames"] >= len(seen) > 40, (summary, len(seen))
    bus = ages_ms(seen)
    assert abs(summary["capture_to_publish_ms_p50"] - bus[len(bus) // 2]) < 1.0, (summary, bus[len(bus) // 2])
    assert summary["latency_ms"] == latency_ms
    assert 0.0 < summary["processing_ms_p50"] < 40.0 and 0.0 < summary["source_ms_p50"] < 40.0, summary
    assert summary["detection_ms_p50"] <= summary["processing_ms_p50"], summary
    if latency_ms:
        assert summary["capture_to_publish_ms_p50"] >= latency_ms > summary["processing_ms_p50"], summary
    else:
        # Published at once: capture -> publication is the source's time and the processing.
        total = summary["source_ms_p50"] + summary["processing_ms_p50"]
        assert abs(summary["capture_to_publish_ms_p50"] - total) < 0.25 * total + 0.5, summary
