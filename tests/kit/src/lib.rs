//! Child processes for tests: every wait has a deadline, and a child is killed when its
//! guard is dropped — also when the test panics — so a failing test never leaves a servod
//! or a tracker running into the next one.
#![warn(missing_docs)]

use std::io::Read;
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

/// A running child that is killed (SIGKILL) and reaped when dropped.
#[derive(Debug)]
pub struct Guard {
    child: Option<Child>,
}

impl Guard {
    /// Spawns `cmd`; panics with the program's name if it cannot start.
    pub fn spawn(cmd: &mut Command) -> Self {
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("starting {:?}: {e}", cmd.get_program()));
        Guard { child: Some(child) }
    }

    /// The child's pid.
    pub fn id(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    /// The child itself (for its pipes).
    pub fn child(&mut self) -> &mut Child {
        self.child.as_mut().expect("running")
    }

    /// Sends `signal` to the child.
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.id() as i32, signal) };
    }

    /// Waits for the child to exit; past `limit` it is killed and this panics.
    pub fn wait_within(&mut self, limit: Duration) -> ExitStatus {
        let child = self.child.as_mut().expect("running");
        let deadline = Instant::now() + limit;
        loop {
            if let Some(st) = child.try_wait().expect("try_wait") {
                self.child = None;
                return st;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                self.child = None;
                panic!("a child process did not exit within {limit:?}: killed");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits for the child within `limit` and returns what it wrote (stdout and stderr must
    /// have been piped).
    pub fn output_within(mut self, limit: Duration) -> Output {
        let child = self.child.as_mut().expect("running");
        let out = child.stdout.take().map(drain);
        let err = child.stderr.take().map(drain);
        let status = self.wait_within(limit);
        Output {
            status,
            stdout: out.map_or_else(Vec::new, |h| h.join().unwrap_or_default()),
            stderr: err.map_or_else(Vec::new, |h| h.join().unwrap_or_default()),
        }
    }
}

fn drain<R: Read + Send + 'static>(mut r: R) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = r.read_to_end(&mut v);
        v
    })
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Runs `cmd` to completion within `limit` (killed and a panic past it), capturing its output.
pub fn output_within(cmd: &mut Command, limit: Duration) -> Output {
    Guard::spawn(cmd.stdout(Stdio::piped()).stderr(Stdio::piped())).output_within(limit)
}

/// What a process wrote, stdout then stderr, as text (for assertions and their messages).
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_past_its_deadline_is_killed_and_the_wait_panics() {
        let r = std::panic::catch_unwind(|| output_within(Command::new("sleep").arg("30"), Duration::from_millis(200)));
        assert!(r.is_err());
    }

    #[test]
    fn a_dropped_guard_kills_its_child() {
        let g = Guard::spawn(Command::new("sleep").arg("30"));
        let pid = g.id() as i32;
        drop(g);
        // SAFETY: signal 0 only probes whether the pid exists.
        assert_ne!(unsafe { libc::kill(pid, 0) }, 0, "the child still runs");
    }

    #[test]
    fn output_is_captured() {
        let o = output_within(
            Command::new("sh").args(["-c", "echo out; echo err >&2"]),
            Duration::from_secs(10),
        );
        assert!(o.status.success());
        assert_eq!(
            (o.stdout.as_slice(), o.stderr.as_slice()),
            (&b"out\n"[..], &b"err\n"[..])
        );
        assert_eq!(text(&o), "out\nerr\n");
    }
}
