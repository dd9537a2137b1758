//! Real-time plumbing: the monotonic clock, absolute sleeps, and the process set-up done
//! once before the first cycle (memory locking, stack prefault, CPU pinning, SCHED_FIFO).

/// CLOCK_MONOTONIC now, ns.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (TIMER_ABSTIME, so no
/// drift), resuming after signals. `clock_nanosleep` returns its error number rather than
/// setting errno.
#[inline]
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// What the real-time set-up achieved; each failure is a warning, not an error.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtState {
    /// mlockall succeeded.
    pub memory_locked: bool,
    /// Pinned to the configured core.
    pub pinned: bool,
    /// SCHED_FIFO in force.
    pub fifo: bool,
}

impl RtState {
    /// Bit field as in `Status::rt_flags`.
    pub fn flags(&self) -> u8 {
        self.fifo as u8 | (self.memory_locked as u8) << 1 | (self.pinned as u8) << 2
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleep_until_does_not_return_before_the_deadline() {
        let t = now_ns() + 2_000_000;
        sleep_until(t);
        assert!(now_ns() >= t);
        // A deadline in the past returns at once.
        sleep_until(1);
    }
}
