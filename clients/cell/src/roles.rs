//! The processes of a simulated cell as library entry points, so that one executable can
//! play each of them in a child process of its own (a multi-call binary). `servo-demo` and
//! `servo-bench` re-execute themselves as `--role NAME ARGS…`: a fresh clone needs to build
//! nothing but the binary it runs, and every role still lives in its own process, talking
//! to the others over shared memory only.

use std::ffi::OsString;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use servod_mocks::{mock_robot, mock_tracker};

/// The flag that introduces a role on the command line of a multi-call binary.
pub const ROLE_FLAG: &str = "--role";

static SELF_LAUNCH: AtomicBool = AtomicBool::new(false);

/// Whether this process starts its cell's roles by re-executing itself (set by
/// [`dispatch`]); otherwise [`crate::cell`] runs the sibling binaries.
pub fn self_launch() -> bool {
    SELF_LAUNCH.load(Ordering::Relaxed)
}

/// An entry point of a role: its command line (argv[0] first) to its exit code.
pub type Entry = fn(Vec<OsString>) -> ExitCode;

/// Call first in a multi-call binary's `main`. When the command line is `--role NAME ARGS…`
/// this runs that role and returns its exit code; otherwise it marks the process as a
/// launcher of itself and returns `None`. `servod` is one of the roles: the launcher passes
/// servod's own command line as `servod`, so the controller that runs is the one users
/// deploy.
pub fn dispatch(servod: Entry) -> Option<ExitCode> {
    let mut args: Vec<OsString> = std::env::args_os().collect();
    if args.get(1).is_none_or(|a| a != ROLE_FLAG) {
        SELF_LAUNCH.store(true, Ordering::Relaxed);
        return None;
    }
    let Some(role) = args.get(2).and_then(|r| r.to_str()).map(str::to_owned) else {
        eprintln!("{ROLE_FLAG} needs a role name: servod, mock-robot or mock-tracker");
        return Some(ExitCode::from(2));
    };
    // argv[0] becomes the role's name, as if its own binary ran.
    args.drain(0..2);
    args[0] = OsString::from(&role);
    Some(match role.as_str() {
        "servod" => servod(args),
        "mock-robot" => mock_robot::main(args),
        "mock-tracker" => mock_tracker::main(args),
        other => {
            eprintln!("unknown role {other:?}: servod, mock-robot or mock-tracker");
            ExitCode::from(2)
        }
    })
}
