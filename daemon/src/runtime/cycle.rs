//! Steps 0 and 2–5 of a cycle: frames drained (or answered as they are announced), the
//! pipeline run, the command sent, compute time and frame age recorded.

use iceoryx2::prelude::*;
use ipc_types::{histogram, VelocityCommand};

use super::metrics::Interval;
use super::rt::{now_ns, wait_readable_until};
use super::setup::{CommandPublisher, FrameEvent, FrameSubscriber, HealthSubscriber, StateSubscriber};
use crate::config::Config;
use crate::cycle::frame::Frame;
use crate::cycle::pipeline::Pipeline;
use crate::cycle::wire;

/// When the next frame is expected, for the spin phase: the last frame's publish stamp (the
/// tracker's CLOCK_MONOTONIC, whichever path took the frame) plus a running mean of the
/// frame period (frames closer than 100 µs or further than 1 s apart are not counted).
#[derive(Default)]
pub(super) struct FramePace {
    last: Option<u64>,
    period: Option<u64>,
    /// The window around the current expectation has been spun already.
    spun: bool,
}

impl FramePace {
    fn published(&mut self, now: u64) {
        if let Some(gap) = self
            .last
            .map(|l| now.saturating_sub(l))
            .filter(|g| (100_000..1_000_000_000).contains(g))
        {
            // A mean over ~8 frames: follows a changed camera rate within a few frames.
            self.period = Some(self.period.map_or(gap, |p| p - p / 8 + gap / 8));
        }
        self.last = Some(now);
        self.spun = false;
    }

    fn spun(&mut self) {
        self.spun = true;
    }

    /// [from, to] to busy-wait in, `spin_ns` on each side of the expected arrival.
    fn spin_window(&self, spin_ns: u64) -> Option<(u64, u64)> {
        let expected = self.last? + self.period?;
        (spin_ns > 0 && !self.spun).then(|| (expected.saturating_sub(spin_ns), expected + spin_ns))
    }
}

/// Steps 2–5 of a cycle: the loop's ports, pipeline and frame buffer.
pub(super) struct Cycle<'a> {
    pub(super) frames: &'a FrameSubscriber,
    pub(super) states: Option<&'a StateSubscriber>,
    pub(super) health: Option<&'a HealthSubscriber>,
    pub(super) commands: &'a CommandPublisher,
    pub(super) cfg: &'a Config,
    pub(super) pipeline: Pipeline,
    pub(super) frame: Frame,
    pub(super) seq: u64,
    /// `run.notify_commands`: the notifier of `<commands>/sent`.
    pub(super) sent: Option<&'a iceoryx2::port::notifier::Notifier<ipc::Service>>,
    /// When the next frame is expected (the spin phase).
    pub(super) pace: FramePace,
}

impl Cycle<'_> {
    /// Step 2: drains the frames into the buffer, keeping the newest; its publish stamp if
    /// a new frame came.
    #[inline]
    pub(super) fn drain(&mut self) -> Option<u64> {
        let mut published = None;
        while let Ok(Some(sample)) = self.frames.receive() {
            wire::frame_from_wire(&sample, &mut self.frame);
            published = Some(sample.publish_stamp_ns);
        }
        if let Some(p) = published {
            self.pace.published(p);
        }
        published
    }

    /// Step 0 with `run.trigger: Frame`: until `deadline`, answers each announced frame at
    /// once (with `spin_us`, busy-waiting around the frame's expected arrival).
    ///
    /// ppoll right up to the deadline: a frame is answered wherever it falls in the period.
    /// (A 50 µs margin slept out with clock_nanosleep made frames in it wait for the tick:
    /// publish → sent p99 was cyclictest's + 20–37 µs. ppoll's timeout is as precise as
    /// clock_nanosleep's, provided nothing sleeps again on a deadline already past:
    /// `sleep_until` returns at once there.)
    #[inline]
    pub(super) fn answer_frames_until(&mut self, (listener, fd): &FrameEvent, deadline: u64, interval: &mut Interval) {
        loop {
            let spin = self
                .pace
                .spin_window(self.cfg.run.spin_ns)
                .filter(|&(from, _)| from < deadline);
            let readable = wait_readable_until(*fd, spin.map_or(deadline, |(from, _)| from));
            let arrived = if readable {
                let mut woke = false;
                let _ = listener.try_wait(|_| woke = true);
                woke
            } else if let Some((_, to)) = spin {
                self.pace.spun();
                // Shared memory only: a new sample shows without a system call.
                let to = to.min(deadline);
                while !self.frames.has_samples().unwrap_or(false) && now_ns() < to {
                    std::hint::spin_loop();
                }
                let _ = listener.try_wait(|_| {});
                true
            } else {
                return;
            };
            // A wake-up without a new frame (a stranger's notifier) sends nothing.
            if let Some(published) = arrived.then(|| self.drain()).flatten() {
                let now = now_ns();
                self.compute_and_send(now, Some(published), interval);
            }
        }
    }

    /// Steps 3–5 at `now`: the law and the safety (the same code as `servod replay`), the
    /// command sent, compute time and frame age recorded. `published`: the new frame's
    /// publish stamp, if one came.
    #[inline]
    pub(super) fn compute_and_send(
        &mut self,
        now: u64,
        published: Option<u64>,
        interval: &mut Interval,
    ) -> crate::cycle::pipeline::Command {
        // The camera's measured pose (latest value: at most one new state per cycle).
        // "From the future" is judged against the clock read after the state was received:
        // a state published while this cycle was preempted after `now` is not early.
        if let Some(states) = self.states {
            while let Ok(Some(s)) = states.receive() {
                let sample = wire::robot_from_wire(&s, s.header().publisher_id().value());
                let _ = self.pipeline.observe_robot(now_ns().max(now), &sample);
            }
        }
        // The driver's limits (its health, about ten times a second).
        if let Some(health) = self.health {
            while let Ok(Some(h)) = health.receive() {
                self.pipeline.observe_driver(&wire::driver_limits_from_wire(&h));
            }
        }
        let cmd = self.pipeline.tick(now, published.is_some().then_some(&self.frame));
        self.seq += 1;
        let cfg = self.cfg;
        send(
            self.commands,
            &cmd,
            cfg.hand_eye.as_ref(),
            self.seq,
            self.pipeline.command_validity_ns(cfg.run.command_validity_ns),
        );
        let sent = now_ns();
        if let Some(n) = &self.sent {
            let _ = n.notify();
        }
        interval.record(histogram::COMPUTE, sent - now);
        if let Some(p) = published {
            interval.record(histogram::FRAME_AGE, sent.saturating_sub(self.frame.stamp_ns));
            interval.record(histogram::PUBLISH_TO_SEND, sent.saturating_sub(p));
        }
        cmd
    }
}

#[inline]
pub(super) fn send(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, VelocityCommand, ()>,
    cmd: &crate::cycle::pipeline::Command,
    hand_eye: Option<&crate::core::hand_eye::HandEye>,
    seq: u64,
    validity_ns: u64,
) {
    let now = now_ns();
    if let Ok(sample) = publisher.loan_uninit() {
        let _ = sample
            .write_payload(wire::command_to_wire(
                cmd,
                hand_eye,
                seq,
                now,
                now.saturating_add(validity_ns),
            ))
            .send();
    }
}
