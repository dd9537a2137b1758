//! The iceoryx2 side of servod: node, services with latest-value QoS, and the conversions
//! between wire messages and the pipeline's types. Runs only at set-up, except the two
//! `*_from_*` conversions, which are plain copies.

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use ipc_types::{screw_frame, FeatureFrame, VelocityCommand};
use nalgebra::Vector2;

use crate::core::{PointSet, MAX_POINTS};
use crate::frame::Frame;
use crate::pipeline::Command;

/// A set-up failure on the IPC side, with iceoryx2's own words.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {detail}")]
pub struct IpcError {
    /// What was being done.
    pub what: String,
    /// iceoryx2's error.
    pub detail: String,
}

fn err(what: impl Into<String>, e: impl std::fmt::Debug) -> IpcError {
    IpcError {
        what: what.into(),
        detail: format!("{e:?}"),
    }
}

/// Removes the stale resources of dead nodes (processes killed with `kill -9`), the
/// cleanup iceoryx2 offers users; returns how many were removed.
pub fn clean_up_dead_nodes() -> usize {
    let mut removed = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                removed += 1;
            }
        }
        CallbackProgression::Continue
    });
    removed
}

/// A node whose signal handling is left to signal-hook.
pub fn node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    // iceoryx2's own messages: errors only, unless IOX2_LOG_LEVEL says otherwise.
    set_log_level_from_env_or(LogLevel::Error);
    let name = NodeName::new(name).map_err(|e| err("node name", e))?;
    NodeBuilder::new()
        .name(&name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err("creating the iceoryx2 node", e))
}

/// Opens or creates a publish-subscribe service with latest-value semantics (subscriber
/// buffer 1, no history, safe overflow), retrying for up to `patience` while another
/// process cleans up or creates the same service.
pub fn latest_value_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    patience: Duration,
) -> Result<PortFactory<ipc::Service, T, ()>, IpcError> {
    let service_name = ServiceName::new(name).map_err(|e| err(format!("service name {name:?}"), e))?;
    let start = Instant::now();
    loop {
        let r = node
            .service_builder(&service_name)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create();
        match r {
            Ok(s) => return Ok(s),
            Err(e) if start.elapsed() < patience => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => return Err(err(format!("opening service {name:?}"), e)),
        }
    }
}

/// A subscriber holding only the newest sample.
pub fn latest_subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    service: &PortFactory<ipc::Service, T, ()>,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
    service
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .map_err(|e| err("creating a subscriber", e))
}

/// A publisher.
pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    service: &PortFactory<ipc::Service, T, ()>,
) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
    service
        .publisher_builder()
        .create()
        .map_err(|e| err("creating a publisher", e))
}

/// Copies a wire frame into the pipeline's frame. Never fails: validation happens later.
#[inline]
pub fn frame_from_wire(w: &FeatureFrame, out: &mut Frame) {
    out.seq = w.seq;
    out.stamp_ns = w.capture_stamp_ns;
    out.count = w.point_count as usize;
    let len = out.count.min(MAX_POINTS);
    let points: &mut PointSet = &mut out.points;
    points.len = len;
    points.valid = w.valid_mask;
    for i in 0..len {
        points.xy[i] = Vector2::new(w.points[i][0], w.points[i][1]);
    }
}

/// The wire form of a command.
#[inline]
pub fn command_to_wire(c: &Command, seq: u64, stamp_ns: u64, valid_until_ns: u64) -> VelocityCommand {
    let mut screw = [0.0; 6];
    screw.copy_from_slice(c.screw.as_slice());
    VelocityCommand {
        seq,
        frame_seq: c.frame_seq,
        stamp_ns,
        valid_until_ns,
        screw,
        error_norm: c.e_norm,
        status: c.status as u8,
        screw_frame: screw_frame::CAMERA,
        reserved: [0; 6],
    }
}
