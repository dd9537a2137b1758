//! The watcher thread: subscribes to each instance's Status (and its driver's health) and
//! keeps the newest of each on the board the scrapes read. It only opens services that
//! exist, so a servod that has not started yet finds its services as it would make them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::{DriverHealth, Status};
use servod_ipc::ports;

use crate::settings::Instance;

/// How often the watcher takes in what arrived.
const POLL: Duration = Duration::from_millis(50);
/// How often a missing service is looked for again.
const RETRY: Duration = Duration::from_secs(1);

/// The newest message of one service and when it arrived.
#[derive(Debug, Clone, Copy)]
pub struct Seen<T> {
    /// The newest message, once one came.
    pub last: Option<T>,
    /// When a message with a new sequence number last arrived (the exporter's clock).
    pub changed_at: Option<Instant>,
    /// The service is open (it existed when looked for).
    pub connected: bool,
}

impl<T> Default for Seen<T> {
    fn default() -> Self {
        Self {
            last: None,
            changed_at: None,
            connected: false,
        }
    }
}

impl<T> Seen<T> {
    /// Whether a new message came within `stale_after` of `now`.
    pub fn fresh(&self, now: Instant, stale_after: Duration) -> bool {
        self.changed_at
            .is_some_and(|t| now.saturating_duration_since(t) < stale_after)
    }
}

/// What is known of one instance.
#[derive(Debug, Clone, Copy, Default)]
pub struct View {
    /// servod's Status.
    pub status: Seen<Status>,
    /// The robot driver's health.
    pub driver: Seen<DriverHealth>,
}

/// The views, one per instance in the order of the settings.
pub type Board = Arc<Mutex<Vec<View>>>;

/// A copy of the board (a poisoned lock still holds whole views: they are `Copy`).
pub fn snapshot(board: &Board) -> Vec<View> {
    board.lock().unwrap_or_else(PoisonError::into_inner).clone()
}

/// Messages the watcher can follow: a sequence number and a process id.
trait Message: Copy + std::fmt::Debug + ZeroCopySend + 'static {
    fn seq(&self) -> u64;
    fn pid(&self) -> u64;
}

impl Message for Status {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn pid(&self) -> u64 {
        self.pid
    }
}

impl Message for DriverHealth {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn pid(&self) -> u64 {
        self.pid
    }
}

/// One followed service.
struct Source<T: Message> {
    what: &'static str,
    cell: String,
    name: String,
    port: Option<(ports::Service<T>, Subscriber<ipc::Service, T, ()>)>,
    next_try: Instant,
    said_waiting: bool,
    last_error: Option<String>,
}

impl<T: Message> Source<T> {
    fn new(what: &'static str, cell: &str, name: &str) -> Self {
        Self {
            what,
            cell: cell.into(),
            name: name.into(),
            port: None,
            next_try: Instant::now(),
            said_waiting: false,
            last_error: None,
        }
    }

    /// Opens the service once it exists; says once that it waits.
    fn connect(&mut self, node: &Node<ipc::Service>, now: Instant) {
        if self.port.is_some() || now < self.next_try {
            return;
        }
        self.next_try = now + RETRY;
        let opened = ports::open_existing_service::<T>(node, &self.name).and_then(|s| {
            s.map(|svc| ports::latest_subscriber(&svc).map(|sub| (svc, sub)))
                .transpose()
        });
        match opened {
            Ok(Some(port)) => {
                eprintln!(
                    "servod-exporter: cell {}: watching the {} service {:?}",
                    self.cell, self.what, self.name
                );
                self.port = Some(port);
            }
            Ok(None) if !self.said_waiting => {
                self.said_waiting = true;
                eprintln!(
                    "servod-exporter: cell {}: waiting for the {} service {:?}: it does not exist yet \
                     (is the program running with these service names, as the same user?)",
                    self.cell, self.what, self.name
                );
            }
            Ok(None) => {}
            Err(e) => {
                let e = e.to_string();
                if self.last_error.as_ref() != Some(&e) {
                    eprintln!(
                        "servod-exporter: cell {}: {} service: {e}; retrying",
                        self.cell, self.what
                    );
                    self.last_error = Some(e);
                }
            }
        }
    }

    /// Takes in the newest message, if any.
    fn poll(&mut self, seen: &mut Seen<T>, now: Instant) {
        seen.connected = self.port.is_some();
        let Some((_, sub)) = &self.port else { return };
        let mut newest = None;
        while let Ok(Some(sample)) = sub.receive() {
            newest = Some(*sample);
        }
        let Some(m) = newest else { return };
        if let Some(prev) = seen.last {
            if prev.pid() != m.pid() {
                eprintln!(
                    "servod-exporter: cell {}: the {} publisher restarted (pid {} → {}): its counters start again",
                    self.cell,
                    self.what,
                    prev.pid(),
                    m.pid()
                );
            }
        }
        if seen.last.is_none_or(|p| p.seq() != m.seq() || p.pid() != m.pid()) {
            seen.changed_at = Some(now);
        }
        seen.last = Some(m);
    }
}

struct Watched {
    status: Source<Status>,
    driver: Option<Source<DriverHealth>>,
}

/// Starts the watcher; it fills `board` (one view per instance) until `stop` is set.
/// Fails only if iceoryx2 cannot make a node at all.
pub fn spawn(instances: &[Instance], board: Board, stop: Arc<AtomicBool>) -> anyhow::Result<JoinHandle<()>> {
    let instances = instances.to_vec();
    *board.lock().unwrap_or_else(PoisonError::into_inner) = vec![View::default(); instances.len()];
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let handle = std::thread::Builder::new()
        .name("servod-exporter-watch".into())
        .spawn(move || {
            // iceoryx2's ports stay on the thread that made them.
            let mut watched: Vec<Watched> = instances
                .iter()
                .map(|i| Watched {
                    status: Source::new("status", &i.cell, &i.status_service),
                    driver: i
                        .driver_health
                        .as_deref()
                        .map(|h| Source::new("driver health", &i.cell, h)),
                })
                .collect();
            let node = match ports::node("servod-exporter") {
                Ok(n) => {
                    let _ = ready_tx.send(Ok(()));
                    n
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            while !stop.load(Ordering::Relaxed) {
                let now = Instant::now();
                let mut views = snapshot(&board);
                for (w, v) in watched.iter_mut().zip(views.iter_mut()) {
                    w.status.connect(&node, now);
                    w.status.poll(&mut v.status, now);
                    if let Some(d) = &mut w.driver {
                        d.connect(&node, now);
                        d.poll(&mut v.driver, now);
                    }
                }
                *board.lock().unwrap_or_else(PoisonError::into_inner) = views;
                std::thread::sleep(POLL);
            }
        })?;
    ready_rx.recv()??;
    Ok(handle)
}
