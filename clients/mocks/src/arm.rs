//! mock-robot's own checks, shared with no one (least of all servod's safety stage): the
//! gate that admits or refuses each command, the publisher that owns the arm, and the
//! arm's velocity and acceleration limits.

use ipc_types::{DriverHealth, VelocityCommand};
use nalgebra::Vector6;

/// What arrives on the command service, judged by the arm's own gate.
pub(crate) struct Intake {
    pub(crate) gate: Gate,
    pub(crate) owner: Owner,
    pub(crate) refused: [u64; Refusal::COUNT],
    /// The newest admitted command, if the newest sample was admitted.
    pub(crate) newest: Option<VelocityCommand>,
    /// A refusal ended the motion: no command is obeyed until the arm is at rest.
    pub(crate) motion_ended: bool,
}

impl Intake {
    /// Takes every new sample: each is judged once, and a refused one leaves no command in
    /// force.
    pub(crate) fn receive(
        &mut self,
        commands: &iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, VelocityCommand, ()>,
        now: u64,
        health: &mut DriverHealth,
    ) {
        while let Ok(Some(s)) = commands.receive() {
            let c = *s;
            let publisher = s.header().publisher_id().value();
            // Judged by the clock read after it was taken: a command published while this
            // cycle was delayed after `now` was read is not from the future.
            let now = now.max(servod_ipc::clock::now_ns());
            match self.gate.admit(&c, now, &self.owner, publisher) {
                Ok(()) => {
                    self.owner.obeyed(publisher, c.seq);
                    self.newest = Some(c);
                    health.commands_accepted += 1;
                }
                Err(r) => {
                    self.refused[r as usize] += 1;
                    health.commands_refused += 1;
                    self.newest = None;
                    self.motion_ended = true;
                }
            }
        }
    }
}

/// Why the robot refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Refusal {
    NonFinite = 0,
    SeqNotIncreasing,
    FromTheFuture,
    Expired,
    TooFarAhead,
    TooOld,
    WrongFrame,
    RetiredPublisher,
    OverLimit,
}

impl Refusal {
    pub(crate) const COUNT: usize = 9;
    pub(crate) const ALL: [Refusal; Self::COUNT] = [
        Refusal::NonFinite,
        Refusal::SeqNotIncreasing,
        Refusal::FromTheFuture,
        Refusal::Expired,
        Refusal::TooFarAhead,
        Refusal::TooOld,
        Refusal::WrongFrame,
        Refusal::RetiredPublisher,
        Refusal::OverLimit,
    ];
    pub(crate) fn name(self) -> &'static str {
        match self {
            Refusal::NonFinite => "non_finite",
            Refusal::SeqNotIncreasing => "seq_not_increasing",
            Refusal::FromTheFuture => "from_the_future",
            Refusal::Expired => "expired",
            Refusal::TooFarAhead => "valid_until_too_far_ahead",
            Refusal::TooOld => "too_old",
            Refusal::WrongFrame => "wrong_screw_frame",
            Refusal::RetiredPublisher => "retired_publisher",
            Refusal::OverLimit => "over_limit",
        }
    }
}

/// The robot's own admission rules for a command.
pub(crate) struct Gate {
    /// The arm's speed limits, norms of v and ω (m/s, rad/s), as the Franka bridge's: a screw beyond them is refused, not
    /// scaled, as the Franka bridge does.
    pub(crate) max_speed: (f64, f64),
    /// The one screw frame obeyed (`ipc_types::screw_frame`): the camera's, or the flange's
    /// in the flange mode.
    pub(crate) frame: u8,
    pub(crate) max_age_ns: u64,
    pub(crate) max_validity_ns: u64,
    pub(crate) future_tolerance_ns: u64,
}

/// Who sends the commands being obeyed, by iceoryx2's publisher id.
#[derive(Default)]
pub(crate) struct Owner {
    pub(crate) current: Option<u128>,
    pub(crate) last_seq: u64,
    /// Publishers replaced by a newer one, the most recent `RETIRED` of them.
    pub(crate) retired: [Option<u128>; Owner::RETIRED],
    pub(crate) next: usize,
}

impl Owner {
    pub(crate) const RETIRED: usize = 16;

    pub(crate) fn is_retired(&self, publisher: u128) -> bool {
        self.retired.contains(&Some(publisher))
    }

    /// The last seq obeyed from `publisher`, if it is the one being obeyed.
    pub(crate) fn last_seq_of(&self, publisher: u128) -> Option<u64> {
        (self.current == Some(publisher)).then_some(self.last_seq)
    }

    pub(crate) fn obeyed(&mut self, publisher: u128, seq: u64) {
        if self.current != Some(publisher) {
            if let Some(old) = self.current {
                self.retired[self.next] = Some(old);
                self.next = (self.next + 1) % Self::RETIRED;
            }
            self.current = Some(publisher);
        }
        self.last_seq = seq;
    }
}

impl Gate {
    pub(crate) fn admit(&self, c: &VelocityCommand, now: u64, owner: &Owner, publisher: u128) -> Result<(), Refusal> {
        if !c.screw.iter().all(|v| v.is_finite()) {
            return Err(Refusal::NonFinite);
        }
        if c.screw_frame != self.frame {
            return Err(Refusal::WrongFrame);
        }
        let (lin, ang) = self.max_speed;
        let norm = |a: &[f64]| a.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm(&c.screw[..3]) > lin || norm(&c.screw[3..]) > ang {
            return Err(Refusal::OverLimit);
        }
        if owner.is_retired(publisher) {
            return Err(Refusal::RetiredPublisher);
        }
        if owner.last_seq_of(publisher).is_some_and(|last| c.seq <= last) {
            return Err(Refusal::SeqNotIncreasing);
        }
        if c.stamp_ns > now.saturating_add(self.future_tolerance_ns) {
            return Err(Refusal::FromTheFuture);
        }
        if c.valid_until_ns.saturating_sub(now) > self.max_validity_ns {
            return Err(Refusal::TooFarAhead);
        }
        if now > c.valid_until_ns {
            return Err(Refusal::Expired);
        }
        if now.saturating_sub(c.stamp_ns) > self.max_age_ns {
            return Err(Refusal::TooOld);
        }
        Ok(())
    }

    pub(crate) fn still_valid(&self, c: &VelocityCommand, now: u64) -> bool {
        now <= c.valid_until_ns && now.saturating_sub(c.stamp_ns) <= self.max_age_ns
    }
}

/// The arm's own acceleration limits (not servod's), per axis; its speed limits are the
/// gate's.
pub(crate) struct ArmLimits {
    pub(crate) decel_linear: f64,
    pub(crate) decel_angular: f64,
    pub(crate) accel_linear: f64,
    pub(crate) accel_angular: f64,
}

impl ArmLimits {
    /// One step towards `target`: each axis changes by at most its acceleration · dt.
    pub(crate) fn approach(&self, v: &Vector6<f64>, target: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let step = dt * if i < 3 { self.accel_linear } else { self.accel_angular };
            v[i] + (target[i] - v[i]).clamp(-step, step)
        })
    }

    /// One step of a stop: each axis moves towards zero by at most its deceleration · dt.
    pub(crate) fn decelerate(&self, v: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let step = dt * if i < 3 { self.decel_linear } else { self.decel_angular };
            v[i].signum() * (v[i].abs() - step).max(0.0)
        })
    }
}
