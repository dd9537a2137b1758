"""What the bridge measures of its own control cycles: the callback's time histogram and the
robot's late and missed periods (Timing), and the per-cycle log written at exit (CycleLog)."""

import math

import numpy as np

from servod_py.rigid import quaternion_xyzw


class Timing:
    """Durations of the bridge's own work per cycle (a fixed 1 µs histogram up to 20 ms, so
    memory does not grow with the run) and the cycles the robot saw late."""

    BINS = 20_000

    def __init__(self):
        self.histogram = np.zeros(self.BINS + 1, dtype=np.int64)
        self.max_us = 0.0
        self.cycles = 0
        self.late = 0  # robot time advanced by more than one period between two reads
        self.missed = 0  # periods the robot had to extrapolate
        self.min_success_rate = 1.0
        self.clocks: dict[int, tuple[float, float]] = {}  # motion -> (robot s, wall s) so far

    def motion_clock(self, motion: int, robot_s: float, wall_s: float) -> None:
        """How long motion `motion` has run by the robot's clock and by the bridge's: a
        simulator that runs slower than real time shows it here."""
        self.clocks[motion] = (robot_s, wall_s)

    def record(self, us: float) -> None:
        self.histogram[min(int(us), self.BINS)] += 1
        self.max_us = max(self.max_us, us)
        self.cycles += 1

    def success_rate(self, rate) -> None:
        if rate is not None and math.isfinite(rate):
            self.min_success_rate = min(self.min_success_rate, float(rate))

    def percentile(self, p: float) -> float:
        total = int(self.histogram.sum())
        if total == 0:
            return 0.0
        return float(np.searchsorted(np.cumsum(self.histogram), math.ceil(total * p / 100.0)))

    def summary(self) -> dict:
        return {
            "cycles": self.cycles,
            "late_cycles": self.late,
            "missed_periods": self.missed,
            "callback_us_p50": self.percentile(50),
            "callback_us_p99": self.percentile(99),
            "callback_us_max": self.max_us,
            "min_command_success_rate": self.min_success_rate,
            "motion_robot_s": sum(r for r, _ in self.clocks.values()),
            "motion_wall_s": sum(w for _, w in self.clocks.values()),
        }


class CycleLog:
    """What the bridge did in each control cycle, in a buffer allocated at start (nothing
    grows in the loop); written as CSV at exit. Full after `capacity` cycles.

    t_s is the robot's time (its periods, 1 ms each); wall_s the bridge's clock when the
    state arrived (CLOCK_MONOTONIC). On a real robot the two advance together; a simulator
    whose physics runs apart from its protocol's cycle (franka-sim) can move the arm for
    longer than the periods it reports, which only wall_s shows."""

    COLUMNS = (
        "t_s,seq,refused,target_vx,target_vy,target_vz,target_wx,target_wy,target_wz,"
        "sent_vx,sent_vy,sent_vz,sent_wx,sent_wy,sent_wz,ee_x,ee_y,ee_z,ee_qx,ee_qy,ee_qz,ee_qw,wall_s"
    )

    def __init__(self, capacity: int):
        self.rows = np.zeros((capacity, len(self.COLUMNS.split(","))))
        self.n = 0

    def add(self, t_s, seq, refused, target, sent, o_t_ee, wall_ns) -> None:
        if self.n == len(self.rows):
            return
        row = self.rows[self.n]
        row[0], row[1], row[2] = t_s, seq, refused
        row[3:9] = target
        row[9:15] = sent
        row[15:18] = o_t_ee[:3, 3]
        row[18:22] = quaternion_xyzw(o_t_ee[:3, :3]) if np.all(np.isfinite(o_t_ee)) else np.nan
        row[22] = wall_ns * 1e-9
        self.n += 1

    def write(self, path) -> None:
        np.savetxt(path, self.rows[: self.n], delimiter=",", header=self.COLUMNS, comments="", fmt="%.17g")
