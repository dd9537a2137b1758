//! CLOCK_MONOTONIC, the time base of every message (DESIGN.md, "Conventions"), and an
//! absolute sleep on it.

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
    // Not even a system call for a deadline already past: clock_nanosleep on one still
    // sleeps until a timer interrupt (28 µs at the median in this VM, against 0.1 µs).
    if now_ns() >= deadline_ns {
        return;
    }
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

/// Waits until `fd` is readable or CLOCK_MONOTONIC reaches `deadline_ns`, whichever comes
/// first; true when readable. ppoll's timeout is relative and its precision that of a
/// timer (not the jiffy of a socket's receive timeout), so the caller still sleeps to the
/// exact deadline with [`sleep_until`] afterwards.
pub fn wait_readable_until(fd: i32, deadline_ns: u64) -> bool {
    loop {
        let now = now_ns();
        if now >= deadline_ns {
            return false;
        }
        let left = deadline_ns - now;
        let ts = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        let mut p = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        let rc = unsafe { libc::ppoll(&mut p, 1, &ts, std::ptr::null()) };
        if rc > 0 {
            return p.revents & libc::POLLIN != 0;
        }
        if rc == 0 {
            return false;
        }
        // EINTR: go round with the time that is left.
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wait_on_a_silent_descriptor_ends_at_the_deadline_and_a_readable_one_at_once() {
        let mut fds = [0i32; 2];
        // SAFETY: a pipe of two fresh descriptors.
        assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
        let deadline = now_ns() + 20_000_000;
        assert!(!wait_readable_until(fds[0], deadline));
        assert!(now_ns() >= deadline);
        // SAFETY: one byte from a valid buffer into the pipe.
        assert_eq!(unsafe { libc::write(fds[1], [1u8].as_ptr().cast(), 1) }, 1);
        let far = now_ns() + 10_000_000_000;
        assert!(wait_readable_until(fds[0], far));
        assert!(now_ns() < far, "returned at the deadline, not when readable");
        // SAFETY: closing our own descriptors.
        unsafe {
            libc::close(fds[0]);
            libc::close(fds[1]);
        }
    }

    #[test]
    fn sleep_until_does_not_return_before_the_deadline() {
        let deadline = now_ns() + 2_000_000;
        sleep_until(deadline);
        assert!(now_ns() >= deadline);
    }

    #[test]
    fn the_clock_never_goes_back() {
        let mut last = now_ns();
        for _ in 0..10_000 {
            let t = now_ns();
            assert!(t >= last);
            last = t;
        }
    }
}
