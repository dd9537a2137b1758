//! The loop's set-up: its iceoryx2 ports (made before the real-time set-up, so that
//! mlockall covers their mappings) and the real-time set-up itself.

use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::{DriverHealth, FeatureFrame, RobotState, VelocityCommand};
use servod_ipc::ports;

use super::rt::{self, RtState};
use super::RunError;
use crate::config::{Config, Trigger};

pub(super) type FrameSubscriber = iceoryx2::port::subscriber::Subscriber<ipc::Service, FeatureFrame, ()>;
pub(super) type StateSubscriber = iceoryx2::port::subscriber::Subscriber<ipc::Service, RobotState, ()>;
pub(super) type HealthSubscriber = iceoryx2::port::subscriber::Subscriber<ipc::Service, DriverHealth, ()>;
pub(super) type CommandPublisher = iceoryx2::port::publisher::Publisher<ipc::Service, VelocityCommand, ()>;
pub(super) type FrameEvent = (iceoryx2::port::listener::Listener<ipc::Service>, i32);

/// The loop's iceoryx2 ports, made before the real-time set-up.
pub(super) struct Ports {
    pub(super) _node: Node<ipc::Service>,
    pub(super) frames_service: ports::Service<FeatureFrame>,
    pub(super) commands_service: ports::Service<VelocityCommand>,
    pub(super) frames: FrameSubscriber,
    pub(super) commands: CommandPublisher,
    /// Robot state is optional: without it the frame-age compensation uses the commanded
    /// screws (`robot.compensation`), so a service servod cannot join is a warning.
    pub(super) states: Option<(ports::Service<RobotState>, StateSubscriber)>,
    /// The driver's health, for the limits it publishes; optional like the robot state
    /// (without it servod's own limits alone apply, and Status says so).
    pub(super) health: Option<(ports::Service<DriverHealth>, HealthSubscriber)>,
    /// `run.notify_commands`: the notifier of `<commands>/sent`.
    pub(super) sent: Option<iceoryx2::port::notifier::Notifier<ipc::Service>>,
    /// `run.trigger: Frame`: the listener of the event trackers notify after publishing a
    /// frame, and its descriptor.
    pub(super) frame_event: Option<FrameEvent>,
}

pub(super) fn open_ports(cfg: &Config) -> Result<Ports, RunError> {
    let node = ports::node("servod")?;
    let patience = Duration::from_secs(3);
    let frames_service = ports::latest_value_service::<FeatureFrame>(&node, &cfg.services.frames, patience)?;
    let commands_service = ports::latest_value_service::<VelocityCommand>(&node, &cfg.services.commands, patience)?;
    let frames = ports::latest_subscriber(&frames_service)?;
    let commands = ports::publisher(&commands_service)?;
    let states = optional_subscriber::<RobotState>(
        &node,
        &cfg.services.robot_state,
        "no robot state",
        "frames are brought to now with the commanded screws",
    );
    let health = optional_subscriber::<DriverHealth>(
        &node,
        &cfg.services.driver_health,
        "no driver health",
        "a driver's own limits cannot be kept to",
    );
    let _ = frames.update_connections();
    let _ = commands.update_connections();
    if let Some((_, sub)) = &states {
        let _ = sub.update_connections();
    }
    if let Some((_, sub)) = &health {
        let _ = sub.update_connections();
    }
    let sent = if cfg.run.notify_commands {
        Some(ports::notifier(
            &node,
            &ports::command_event_name(&cfg.services.commands),
            patience,
        )?)
    } else {
        None
    };
    let frame_event = match cfg.run.trigger {
        Trigger::Timer => None,
        Trigger::Frame => {
            let listener = ports::event_service(&node, &ports::frame_event_name(&cfg.services.frames), patience)?
                .listener_builder()
                .create()
                .map_err(|e| ports::IpcError::Iceoryx {
                    what: "creating the frame-event listener".into(),
                    detail: format!("{e:?}"),
                })?;
            // Waited on with ppoll: the listener's own timed wait ends up to a jiffy (4 ms
            // measured) late, too coarse for the 1 kHz deadline.
            // SAFETY: the descriptor stays open as long as the listener, which outlives the loop.
            let fd = unsafe { listener.file_descriptor().native_handle() };
            Some((listener, fd))
        }
    };
    Ok(Ports {
        _node: node,
        frames_service,
        commands_service,
        frames,
        commands,
        states,
        health,
        sent,
        frame_event,
    })
}

/// A subscriber to a service the loop can do without: `None`, with a warning that says
/// what is missing and what the loop does instead, when servod cannot join it.
fn optional_subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    missing: &str,
    instead: &str,
) -> Option<(
    ports::Service<T>,
    iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
)> {
    ports::latest_value_service::<T>(node, name, Duration::from_secs(3))
        .and_then(|service| ports::latest_subscriber(&service).map(|sub| (service, sub)))
        .map_err(|e| eprintln!("servod: warning: {missing} on {name:?} ({e}); {instead}"))
        .ok()
}

/// Memory locking, stack prefault, pinning and SCHED_FIFO, each with a clear warning when
/// not permitted (the loop still runs, with a weaker timing guarantee).
pub(super) fn real_time_setup(cfg: &Config) -> RtState {
    let mut rt = RtState::default();
    if cfg.run.lock_memory {
        match rt::lock_memory() {
            Ok(()) => rt.memory_locked = true,
            Err(e) => eprintln!("servod: warning: mlockall failed ({e}); page faults may add latency"),
        }
    }
    rt::prefault_stack(512 * 1024);
    if let Err(e) = rt::no_timer_slack() {
        eprintln!("servod: warning: timer slack unchanged ({e}); wake-ups may be up to 50 µs late");
    }
    if let Some(cpu) = cfg.run.cpu {
        match rt::pin_to(cpu) {
            Ok(()) => rt.pinned = true,
            Err(e) => eprintln!("servod: warning: {e}; running unpinned"),
        }
    }
    if let Some(p) = cfg.run.fifo_priority {
        match rt::set_fifo(p) {
            Ok(()) => rt.fifo = true,
            Err(e) => {
                eprintln!("servod: warning: SCHED_FIFO priority {p} refused ({e}); running with the default scheduler")
            }
        }
    }
    if let Some(us) = cfg.run.cpu_dma_latency_us {
        match rt::limit_cpu_idle_latency(us) {
            Ok(f) => rt.idle_request = Some(f),
            Err(e) => eprintln!(
                "servod: warning: /dev/cpu_dma_latency refused ({e}); idle CPUs may take longer to wake (deploy/60-servod-cpu-dma-latency.rules gives the servod group access)"
            ),
        }
    }
    rt
}
