//! iceoryx2 ports the way every process of a servod cell opens them (DESIGN.md, "Data
//! flow"): latest-value services (subscriber buffer 1, no history, safe overflow) that
//! allow exactly one publisher, so that a second sender on `robot/command` or
//! `servo/frames` is refused instead of silently mixed in. Set-up only: nothing here runs
//! inside a real-time cycle.

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;

/// A latest-value service of payload `T`.
pub type Service<T> = PortFactory<ipc::Service, T, ()>;

/// A set-up failure on the IPC side.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// iceoryx2 refused, in its own words.
    #[error("{what}: {detail}")]
    Iceoryx {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// The service exists but was created to allow more than one publisher: some other
    /// program made it, and anyone could send on it.
    #[error(
        "service {service:?} allows {allowed} publishers, servod's services allow exactly one: \
         it was created by another program (stop that program, or use other service names)"
    )]
    SharedService {
        /// The service name.
        service: String,
        /// Its publisher limit.
        allowed: usize,
    },
    /// Another live process already publishes on the service.
    #[error(
        "service {service:?} already has a publisher: another process sends on it \
         (stop it first; a killed one is cleaned up automatically once it is reaped)"
    )]
    PublisherTaken {
        /// The service name.
        service: String,
    },
    /// Another live process already follows the service (a robot driver on the commands).
    #[error(
        "service {service:?} has another subscriber: another driver follows these commands, and two \
         arms would move (stop it first; a killed one is cleaned up automatically once it is reaped)"
    )]
    SubscriberBeside {
        /// The service name.
        service: String,
    },
}

fn err(what: impl Into<String>, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Iceoryx {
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

/// A node whose signal handling is left to the process (signal-hook).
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

/// Opens or creates the publish-subscribe service `name` with latest-value semantics and
/// one publisher at most, retrying for up to `patience` while another process cleans up or
/// creates it. An existing service that allows more than one publisher is refused.
pub fn latest_value_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    patience: Duration,
) -> Result<Service<T>, IpcError> {
    let service_name = ServiceName::new(name).map_err(|e| err(format!("service name {name:?}"), e))?;
    let start = Instant::now();
    let service = loop {
        let r = node
            .service_builder(&service_name)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(1)
            .history_size(0)
            .enable_safe_overflow(true)
            .max_publishers(1)
            .open_or_create();
        match r {
            Ok(s) => break s,
            Err(_) if start.elapsed() < patience => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(err(format!("opening service {name:?}"), e)),
        }
    };
    // Opening checks only that the service allows *at least* one publisher.
    let allowed = service.static_config().max_publishers();
    if allowed != 1 {
        return Err(IpcError::SharedService {
            service: name.to_string(),
            allowed,
        });
    }
    Ok(service)
}

/// Opens the publish-subscribe service `name` only if it exists (`Ok(None)` if not yet):
/// for a watcher, which must not create the services it only reads.
pub fn open_existing_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<Option<Service<T>>, IpcError> {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
    let service_name = ServiceName::new(name).map_err(|e| err(format!("service name {name:?}"), e))?;
    match node.service_builder(&service_name).publish_subscribe::<T>().open() {
        Ok(s) => Ok(Some(s)),
        Err(PublishSubscribeOpenError::DoesNotExist) => Ok(None),
        Err(e) => Err(err(format!("opening service {name:?}"), e)),
    }
}

/// A subscriber holding only the newest sample.
pub fn latest_subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    service: &Service<T>,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
    service
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .map_err(|e| err("creating a subscriber", e))
}

/// How long [`publisher`] keeps trying while the place may be held by a dead process.
pub const DEAD_PUBLISHER_PATIENCE: Duration = Duration::from_secs(2);

/// The service's one publisher. While another live process holds that place this fails
/// with [`IpcError::PublisherTaken`]; a dead holder's place is freed by dead-node cleanup,
/// tried again for up to [`DEAD_PUBLISHER_PATIENCE`].
pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    service: &Service<T>,
) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
    let patience = DEAD_PUBLISHER_PATIENCE;
    let start = Instant::now();
    loop {
        match service.publisher_builder().create() {
            Ok(p) => return Ok(p),
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                if start.elapsed() >= patience {
                    return Err(IpcError::PublisherTaken {
                        service: service.name().as_str().to_string(),
                    });
                }
                clean_up_dead_nodes();
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => return Err(err("creating a publisher", e)),
        }
    }
}

/// The service's one subscriber, for a robot driver on the command service: one arm
/// follows one servod. Refused while another subscriber is there (checked before joining,
/// so that servod never sees two; and after, for two drivers starting at once). A dead
/// holder's place is freed by dead-node cleanup, tried again for up to
/// [`DEAD_PUBLISHER_PATIENCE`].
pub fn sole_subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    service: &Service<T>,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
    let beside = || IpcError::SubscriberBeside {
        service: service.name().as_str().to_string(),
    };
    let start = Instant::now();
    while subscriber_count(service) > 0 {
        if start.elapsed() >= DEAD_PUBLISHER_PATIENCE {
            return Err(beside());
        }
        clean_up_dead_nodes();
        std::thread::sleep(Duration::from_millis(20));
    }
    let subscriber = latest_subscriber(service)?;
    if subscriber_count(service) > 1 {
        return Err(beside());
    }
    Ok(subscriber)
}

/// How many publishers the service has now (servod reports it in Status).
pub fn publisher_count<T: std::fmt::Debug + ZeroCopySend + 'static>(service: &Service<T>) -> usize {
    service.dynamic_config().number_of_publishers()
}

/// How many subscribers the service has now.
pub fn subscriber_count<T: std::fmt::Debug + ZeroCopySend + 'static>(service: &Service<T>) -> usize {
    service.dynamic_config().number_of_subscribers()
}

/// An event service (wake-ups without payload).
pub type EventService = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// The event a tracker notifies right after publishing a frame on `frames`, so that a
/// servod with `run.trigger: Frame` computes at once instead of at its next tick.
pub fn frame_event_name(frames: &str) -> String {
    format!("{frames}/arrived")
}

/// Opens or creates the event service `name`, retrying for up to `patience`. Notifiers
/// cannot send data: the worst a stranger's notifier can do is wake servod, which then
/// finds no new frame and goes back to waiting.
pub fn event_service(node: &Node<ipc::Service>, name: &str, patience: Duration) -> Result<EventService, IpcError> {
    let service_name = ServiceName::new(name).map_err(|e| err(format!("service name {name:?}"), e))?;
    let start = Instant::now();
    loop {
        match node.service_builder(&service_name).event().open_or_create() {
            Ok(s) => return Ok(s),
            Err(_) if start.elapsed() < patience => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(err(format!("opening event service {name:?}"), e)),
        }
    }
}

/// A frame publisher's notifier on the frame event of `frames` (see [`frame_event_name`]).
pub fn frame_notifier(
    node: &Node<ipc::Service>,
    frames: &str,
    patience: Duration,
) -> Result<iceoryx2::port::notifier::Notifier<ipc::Service>, IpcError> {
    notifier(node, &frame_event_name(frames), patience)
}

/// The event servod notifies after each command it sends on `commands` (with
/// `run.notify_commands`), for a robot driver that waits instead of polling.
pub fn command_event_name(commands: &str) -> String {
    format!("{commands}/sent")
}

/// A notifier on the event service `name`.
pub fn notifier(
    node: &Node<ipc::Service>,
    name: &str,
    patience: Duration,
) -> Result<iceoryx2::port::notifier::Notifier<ipc::Service>, IpcError> {
    event_service(node, name, patience)?
        .notifier_builder()
        .create()
        .map_err(|e| err("creating a notifier", e))
}
