//! The Unix socket every running machine listens on, in a folder only its user can enter, so
//! that `segflow status` and `segflow topic` in another terminal reach a graph that listens on
//! no network endpoint, and so that external programs reach their runtime.

use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

/// Overrides where the sockets are (tests give each run its own folder).
pub const DIR_VARIABLE: &str = "SEGFLOW_RUNTIME_DIR";

/// The folder of this user's sockets: `$SEGFLOW_RUNTIME_DIR`, `$XDG_RUNTIME_DIR/segflow` or
/// `/tmp/segflow-<uid>`.
pub fn runtime_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os(DIR_VARIABLE) {
        return PathBuf::from(dir);
    }
    if let Some(dir) = std::env::var_os("XDG_RUNTIME_DIR") {
        return Path::new(&dir).join("segflow");
    }
    // SAFETY: getuid cannot fail and touches no memory.
    let uid = unsafe { libc::getuid() };
    PathBuf::from(format!("/tmp/segflow-{uid}"))
}

/// The folder of one graph's sockets (its name made safe for a path).
fn graph_dir(graph: &str) -> PathBuf {
    let safe: String = graph
        .chars()
        .map(|c| match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' | '-' | '_' | '.' => c,
            _ => '_',
        })
        .collect();
    runtime_dir().join(safe)
}

/// Makes `dir` (and its parents) for this user only; refuses one that another user owns or
/// that others may enter, since whoever reaches the socket is inside the run.
fn private_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .map_err(|e| anyhow::anyhow!("cannot make {}: {e}", dir.display()))?;
    let meta = std::fs::metadata(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    // SAFETY: getuid cannot fail and touches no memory.
    let me = unsafe { libc::getuid() };
    if meta.uid() != me {
        anyhow::bail!("{} belongs to another user", dir.display());
    }
    if meta.permissions().mode() & 0o077 != 0 {
        anyhow::bail!(
            "{} may be entered by other users (chmod 700 it)",
            dir.display()
        );
    }
    Ok(())
}

/// The socket of one running machine; its files go when it is dropped.
pub struct LocalSocket {
    /// The Zenoh endpoint, `unixsock-stream/PATH`.
    pub endpoint: String,
    path: PathBuf,
}

impl LocalSocket {
    /// The socket `machine` of `graph` listens on, named with this process's id and a count
    /// so that runs of the same graph side by side (in other processes or this one) do not
    /// collide.
    pub fn reserve(graph: &str, machine: &str) -> anyhow::Result<LocalSocket> {
        static RUNS: AtomicU32 = AtomicU32::new(0);
        let dir = graph_dir(graph);
        runtime_dir_is_private(&dir)?;
        forget_dead(&dir);
        let machine = if machine == "*" { "all" } else { machine };
        let run = RUNS.fetch_add(1, Ordering::Relaxed);
        let path = dir.join(format!("{machine}.{}-{run}.sock", std::process::id()));
        Ok(LocalSocket {
            endpoint: format!("unixsock-stream/{}", path.display()),
            path,
        })
    }
}

/// Both the user's folder and the graph's are private.
fn runtime_dir_is_private(graph_dir: &Path) -> anyhow::Result<()> {
    private_dir(&runtime_dir())?;
    private_dir(graph_dir)
}

impl Drop for LocalSocket {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
        let _ = std::fs::remove_file(lock_of(&self.path));
    }
}

/// Zenoh's lock file beside a socket, held while the socket listens.
fn lock_of(socket: &Path) -> PathBuf {
    let mut name = socket.as_os_str().to_owned();
    name.push(".lock");
    PathBuf::from(name)
}

/// The process id in a socket's name, `<machine>.<pid>-<run>.sock`.
fn pid_of(socket: &Path) -> Option<i32> {
    let stem = socket.file_name()?.to_str()?.strip_suffix(".sock")?;
    let (pid, _run) = stem.rsplit_once('.')?.1.split_once('-')?;
    pid.parse().ok()
}

fn is_running(pid: i32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    unsafe { libc::kill(pid, 0) == 0 || *libc::__errno_location() == libc::EPERM }
}

/// The sockets of `dir` whose process still runs; the others (a killed run's) are removed.
fn forget_dead(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut live = Vec::new();
    for path in entries.flatten().map(|e| e.path()) {
        let Some(pid) = pid_of(&path) else { continue };
        if is_running(pid) {
            live.push(path);
        } else {
            let _ = std::fs::remove_file(&path);
            let _ = std::fs::remove_file(lock_of(&path));
        }
    }
    live.sort();
    live
}

/// `(machine, endpoint)` of the machines of `graph` running on this computer for this user
/// (`all` for a run of every machine in one process).
pub fn running_endpoints(graph: &str) -> Vec<(String, String)> {
    forget_dead(&graph_dir(graph))
        .into_iter()
        .filter_map(|p| {
            let name = p.file_name()?.to_str()?;
            let (machine, _) = name.rsplit_once('.')?.0.rsplit_once('.')?;
            Some((
                machine.to_owned(),
                format!("unixsock-stream/{}", p.display()),
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_socket_name_gives_its_process() {
        assert_eq!(pid_of(Path::new("/x/lab-pc.4242-0.sock")), Some(4242));
        assert_eq!(pid_of(Path::new("/x/lab.pc.4242-17.sock")), Some(4242));
        assert_eq!(pid_of(Path::new("/x/lab-pc.4242-0.sock.lock")), None);
        assert_eq!(pid_of(Path::new("/x/notes.txt")), None);
    }

    #[test]
    fn a_folder_others_may_enter_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let open = dir.path().join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o755)).unwrap();
        let e = private_dir(&open).unwrap_err().to_string();
        assert!(e.contains("may be entered by other users"), "{e}");
        let made = dir.path().join("a/b");
        private_dir(&made).unwrap();
        assert_eq!(
            std::fs::metadata(&made).unwrap().permissions().mode() & 0o777,
            0o700
        );
    }

    #[test]
    fn sockets_of_dead_processes_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let mine = dir.path().join(format!("m.{}-3.sock", std::process::id()));
        // Far above any pid_max, so no such process.
        let dead = dir.path().join("m.2000000000-0.sock");
        for f in [&mine, &dead, &lock_of(&dead)] {
            std::fs::write(f, "").unwrap();
        }
        assert_eq!(forget_dead(dir.path()), vec![mine]);
        assert!(!dead.exists() && !lock_of(&dead).exists());
    }
}
