//! Real-time plumbing: the process set-up done once before the first cycle (memory locking,
//! stack prefault, CPU pinning, SCHED_FIFO, the CPU idle-latency request).

pub use servod_ipc::clock::{now_ns, sleep_until, wait_readable_until};

/// What the real-time set-up achieved; each failure is a warning, not an error.
#[derive(Debug, Default)]
pub struct RtState {
    /// mlockall succeeded.
    pub memory_locked: bool,
    /// Pinned to the configured core.
    pub pinned: bool,
    /// SCHED_FIFO in force.
    pub fifo: bool,
    /// The open PM QoS request (`/dev/cpu_dma_latency`); it holds while the file is open.
    pub idle_request: Option<std::fs::File>,
}

impl RtState {
    /// Bit field as in `Status::rt_flags`.
    pub fn flags(&self) -> u8 {
        use ipc_types::rt_flags::{FIFO, IDLE_LIMITED, MEMORY_LOCKED, PINNED};
        [
            (self.fifo, FIFO),
            (self.memory_locked, MEMORY_LOCKED),
            (self.pinned, PINNED),
            (self.idle_request.is_some(), IDLE_LIMITED),
        ]
        .iter()
        .fold(0, |f, &(on, bit)| if on { f | bit } else { f })
    }
}

/// Locks current and future pages (call after the shared-memory ports exist, so their
/// mappings are locked too).
pub fn lock_memory() -> Result<(), std::io::Error> {
    // SAFETY: plain syscall with flag arguments.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Touches `bytes` of stack so that page faults happen now, not in the loop.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    let buf = [0u8; CHUNK];
    std::hint::black_box(&buf);
    if bytes > CHUNK {
        prefault_stack(bytes - CHUNK);
    }
}

/// Pins the calling thread to `cpu`.
pub fn pin_to(cpu: usize) -> Result<(), String> {
    let ids = core_affinity::get_core_ids().unwrap_or_default();
    let id = ids
        .iter()
        .find(|c| c.id == cpu)
        .ok_or_else(|| format!("core {cpu} not available (have {})", ids.len()))?;
    if core_affinity::set_for_current(*id) {
        Ok(())
    } else {
        Err(format!("could not pin to core {cpu}"))
    }
}

/// Switches the calling thread to SCHED_FIFO at `priority`.
/// Timer slack of the calling thread to 1 ns. A SCHED_OTHER thread's timers may fire up to
/// 50 µs late by default (the kernel groups wake-ups); SCHED_FIFO threads have none.
pub fn no_timer_slack() -> Result<(), std::io::Error> {
    // SAFETY: plain prctl with integer arguments.
    if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// SCHED_FIFO at `priority` for the calling thread.
pub fn set_fifo(priority: i32) -> Result<(), std::io::Error> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is valid; pthread_self() is the calling thread.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

/// Asks the kernel (PM QoS) to keep every CPU out of idle states whose exit takes longer
/// than `us`, for as long as the returned file stays open. In a VM with the haltpoll idle
/// driver, 0 makes an idle vCPU poll instead of halting: a timer wake-up measured 20.6 /
/// 33 µs p50 / p99 with it against 38 / 135 µs without (clock_nanosleep at SCHED_FIFO).
pub fn limit_cpu_idle_latency(us: u32) -> Result<std::fs::File, std::io::Error> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency")?;
    // The device takes the limit as a binary 32-bit integer.
    f.write_all(&(us as i32).to_ne_bytes())?;
    Ok(f)
}
