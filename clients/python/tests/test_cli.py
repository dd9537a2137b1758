"""servod-franka bridge as a process, like a user: what it refuses at start (exit 2, with
the reason), before it ever connects to a robot."""

import os
import subprocess
import sys

import pytest


def bridge(*extra, timeout=30):
    return subprocess.run(
        [sys.executable, "-m", "servod_py.franka.cli", "bridge", "--connect-timeout-s", "0.5", *extra],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    "argv, reason",
    [
        (["--max-validity-ms", "5000"], "at most 1000"),
        (["--max-command-age-ms", "1500"], "at most 1000"),
        (["--camera-in-flange", "0 0 0 50 0 0"], "longer than 2 m"),
        (["--camera-in-flange", "0 0 4 0 0 0.05"], "beyond π"),
        (["--simulated-camera-in-flange", "0 0 0 0 0 3"], "longer than 2 m"),
        (["--end-effector", "0 0 0 0 0 0.9"], "longer than 0.5 m"),
        (["--camera-in-flange", "0 0 nan 0 0 0"], "finite"),
        (["--max-linear", "4"], "Franka's own"),
        (["--simulated-camera-state", "sim/camera"], "needs --simulated-camera-in-flange"),
        # Only the operator recovers from a safety reflex or limit.
        (["--recover", "--auto-recover", "cartesian_reflex"], "only the operator"),
        (["--recover", "--auto-recover", "joint_reflex"], "only the operator"),
        (["--recover", "--auto-recover", "self_collision_avoidance_violation"], "only the operator"),
        (["--recover", "--auto-recover", "joint_position_limits_violation"], "only the operator"),
        (["--recover", "--auto-recover", "power_limit_violation"], "only the operator"),
        (["--recover", "--auto-recover", "force_control_safety_violation"], "only the operator"),
        (["--recover", "--auto-recover", "tau_j_range_violation"], "only the operator"),
        (["--recover", "--auto-recover", "joint_velocity_violation"], "only the operator"),
        (["--recover", "--auto-recover", "communication_constraints", "--auto-recover", "x"], "not a libfranka error"),
        (["--recover-budget", "-1"], "--recover-budget"),
        (["--recover-window-s", "0"], "--recover-window-s"),
    ],
)
def test_a_bad_setting_is_refused_at_start_with_the_reason(argv, reason):
    r = bridge(*argv)
    assert r.returncode == 2, r.stderr
    assert reason in r.stderr, r.stderr


def test_a_command_service_that_admits_two_publishers_is_refused():
    import iceoryx2 as iox2

    from servod_py.messages import VelocityCommand

    name = f"pytest-franka/{os.getpid()}/command"
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    service = (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(VelocityCommand)
        .subscriber_max_buffer_size(1)
        .history_size(0)
        .enable_safe_overflow(True)
        .max_publishers(2)
        .create()
    )
    r = bridge("--commands", name, "--state", name + "-state")
    assert r.returncode == 2, r.stderr
    assert "admits 2 publishers" in r.stderr, r.stderr
    del service


def refusal(capsys, *argv):
    """What cli.parse says exiting 2 (argparse), or None when it accepts: no process, and
    nothing connects to a robot whatever the check does."""
    from servod_py.franka.cli import parse

    try:
        parse(["bridge", *argv])
    except SystemExit as e:
        assert e.code == 2
        return capsys.readouterr().err
    return None


ANCHOR = " ".join(str(float(x)) for x in (1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1))
SIMULATOR_FLAGS = [
    ["--follow-wall-clock"],
    ["--simulated-camera-in-flange", "0 0 0 0 0 0.05"],
    ["--simulated-camera-in-flange", "0 0 0 0 0 0.05", "--simulated-camera-state", "sim/camera"],
    ["--anchor", ANCHOR],
]


@pytest.mark.parametrize("flags", SIMULATOR_FLAGS)
@pytest.mark.parametrize("robot", ["172.16.0.2", "10.0.0.2", "fr3.local", "::2", "128.0.0.1"])
def test_simulator_options_are_refused_against_a_robot_that_is_not_on_this_host(capsys, flags, robot):
    why = refusal(capsys, "--robot", robot, *flags)
    assert why is not None and "for simulators only" in why and flags[0] in why, why


@pytest.mark.parametrize("flags", SIMULATOR_FLAGS)
@pytest.mark.parametrize("robot", ["127.0.0.1", "127.4.5.6", "::1", "[::1]", "localhost", "LOCALHOST"])
def test_a_loopback_robot_takes_the_simulator_options(capsys, flags, robot):
    assert refusal(capsys, "--robot", robot, *flags) is None


@pytest.mark.parametrize("robot", ["172.16.0.2", "fr3.local", "::2", "128.0.0.1", "localhost.example.com", ""])
def test_a_real_robot_without_simulator_options_is_accepted_and_not_loopback(capsys, robot):
    from servod_py.franka.cli import is_loopback

    assert refusal(capsys, "--robot", robot) is None
    assert not is_loopback(robot)
