//! Who owns the bus. iceoryx2's only access control is file ownership and permissions
//! under its root directory (`/tmp/iceoryx2` by default; `/run/servod/iceoryx2` with
//! deploy/iceoryx2.toml). A cell works only when every process runs as the user that owns
//! that directory: a process of another user either cannot open the services or, as root,
//! leaves files behind that the cell's user can no longer clean up. This module tells
//! which case the calling process is in, with a message that says what to do.

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use iceoryx2::prelude::*;

/// The bus is owned by another user than the caller.
#[derive(Debug, thiserror::Error)]
pub enum BusOwnerError {
    /// The caller is not the owner of the iceoryx2 root.
    #[error(
        "the iceoryx2 root {root} belongs to {owner} (uid {owner_uid}) but this process runs as uid {uid}: \
         run it as the cell's user, e.g. `sudo -u {owner} …`"
    )]
    NotTheOwner {
        /// The root directory.
        root: PathBuf,
        /// Its owner's name (or uid).
        owner: String,
        /// Its owner's uid.
        owner_uid: u32,
        /// The caller's effective uid.
        uid: u32,
    },
    /// A directory under the root belongs to another user (typically root, after an
    /// iceoryx2 program ran once with sudo): the cell's user cannot create nodes there.
    #[error(
        "{path} belongs to {owner} (uid {owner_uid}), not to uid {uid}: a process of another user used this \
         bus. Remove it as that user (or `chown -R {uid} {root}`), then start again"
    )]
    ForeignEntry {
        /// The foreign directory.
        path: PathBuf,
        /// The iceoryx2 root.
        root: PathBuf,
        /// Its owner's name (or uid).
        owner: String,
        /// Its owner's uid.
        owner_uid: u32,
        /// The caller's effective uid.
        uid: u32,
    },
}

/// The iceoryx2 root directory of the global configuration.
pub fn root() -> PathBuf {
    // The global configuration is read here first: iceoryx2's own messages as for a node.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    PathBuf::from(Config::global_config().global.root_path().to_string())
}

fn user_name(uid: u32) -> String {
    // SAFETY: getpwuid returns null or a pointer to a static record valid until the next
    // call; the name is copied out at once.
    unsafe {
        let pw = libc::getpwuid(uid);
        if pw.is_null() || (*pw).pw_name.is_null() {
            return uid.to_string();
        }
        std::ffi::CStr::from_ptr((*pw).pw_name).to_string_lossy().into_owned()
    }
}

fn euid() -> u32 {
    // SAFETY: plain syscall without arguments.
    unsafe { libc::geteuid() }
}

/// Checks that the caller owns `root` (when it exists), for tools that must act as the
/// cell's user (servoctl).
pub fn check_caller_owns(root: &Path) -> Result<(), BusOwnerError> {
    let uid = euid();
    match std::fs::metadata(root) {
        Ok(m) if m.uid() != uid => Err(BusOwnerError::NotTheOwner {
            root: root.to_path_buf(),
            owner: user_name(m.uid()),
            owner_uid: m.uid(),
            uid,
        }),
        _ => Ok(()),
    }
}

/// Checks that `root` and its direct subdirectories belong to the caller (servod at start),
/// so that a foreign leftover is reported by name instead of surfacing later as an
/// unexplained iceoryx2 error.
pub fn check_no_foreign_entries(root: &Path) -> Result<(), BusOwnerError> {
    check_caller_owns(root)?;
    let uid = euid();
    let Ok(entries) = std::fs::read_dir(root) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let path = e.path();
        if let Ok(m) = std::fs::symlink_metadata(&path) {
            if m.is_dir() && m.uid() != uid {
                return Err(BusOwnerError::ForeignEntry {
                    path,
                    root: root.to_path_buf(),
                    owner: user_name(m.uid()),
                    owner_uid: m.uid(),
                    uid,
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::chown;

    #[test]
    fn a_directory_of_another_user_is_named_in_the_error() {
        let d = tempfile_dir();
        std::fs::create_dir(d.join("nodes")).unwrap();
        assert!(check_no_foreign_entries(&d).is_ok());
        if euid() != 0 {
            return; // only root can give a directory away
        }
        chown(d.join("nodes"), Some(65534), None).unwrap();
        let e = check_no_foreign_entries(&d).unwrap_err().to_string();
        assert!(e.contains("nodes") && e.contains("65534"), "{e}");
        chown(&d, Some(65534), None).unwrap();
        let e = check_caller_owns(&d).unwrap_err().to_string();
        assert!(e.contains("sudo -u"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    fn tempfile_dir() -> PathBuf {
        let d = std::env::temp_dir().join(format!("servod-ipc-bus-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir(&d).unwrap();
        d
    }
}
