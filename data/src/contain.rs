//! Reading a file libhdf5 may crash on, first in a child process.
//!
//! libhdf5 trusts what it reads: byte-flipped files have made it dereference a wild pointer
//! while reading a string attribute (SIGSEGV) and made the binding ask for a 49 PB buffer
//! (abort), each killing the whole process, a sweep worker or a Python interpreter with it.
//! No error handling in Rust can catch that, so every public reader first parses the file
//! completely in a forked child (`check_in_child`) under an address-space limit and a
//! time limit, and the parent reads it only when the child finished cleanly. A child killed
//! by a signal, over the memory limit or the time limit becomes a [`DataError::Dataset`]
//! naming the file and what happened; a child that found an ordinary error lets the parent
//! read the file again to report that error itself. The parent holds the HDF5 binding's
//! global lock across the fork, so no other thread is inside libhdf5 at that moment and the
//! child never waits on a lock nobody can release. Cost: the file is parsed twice (a few ms
//! per MB). `SEGBENCH_HDF5_IN_PROCESS=1` skips the child (for debugging a reader).

use std::path::Path;
use std::time::{Duration, Instant};

use crate::error::DataError;

/// How long the checking child may take before it is killed and the file refused.
pub const CHECK_TIMEOUT: Duration = Duration::from_secs(600);

/// Address space the child may add to what it inherited, on top of 8x the file's size.
const EXTRA_ADDRESS_SPACE: u64 = 4 << 30;

/// The environment variable that turns the child off.
pub const IN_PROCESS_ENV: &str = "SEGBENCH_HDF5_IN_PROCESS";

/// How a checking child ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ChildEnd {
    /// The parse succeeded.
    Clean,
    /// The parse returned an error (the parent reads again to report it).
    Error,
    /// The parse panicked.
    Panicked,
    /// Killed by this signal.
    Signal(i32),
    /// Still running at the time limit.
    TimedOut,
}

/// Exit codes of the child.
const EXIT_CLEAN: i32 = 0;
const EXIT_ERROR: i32 = 3;
const EXIT_PANIC: i32 = 4;

/// Parses `path` with `parse` in a forked child first (see the module docs). `Ok` when the
/// child finished cleanly or found an ordinary error (the caller's own read then reports
/// it); an error naming the file when the child crashed or hung.
pub(crate) fn check_in_child<F>(path: &Path, parse: F) -> Result<(), DataError>
where
    F: FnOnce() -> bool,
{
    if std::env::var_os(IN_PROCESS_ENV).is_some_and(|v| v == "1") {
        return Ok(());
    }
    let size = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    let limit = EXTRA_ADDRESS_SPACE.saturating_add(size.saturating_mul(8));
    match run_in_child(parse, limit, CHECK_TIMEOUT) {
        Ok(ChildEnd::Clean | ChildEnd::Error) => Ok(()),
        Ok(end) => Err(DataError::dataset(path, describe(end))),
        // No child could be started (fork refused): read in this process, as before.
        Err(_) => Ok(()),
    }
}

/// What a crashed or hung checking child says about the file.
fn describe(end: ChildEnd) -> String {
    match end {
        ChildEnd::Signal(sig) => format!(
            "reading it crashed the HDF5 library in a checking process (signal {sig}{}); the \
             file is corrupt or not what it claims to be",
            signal_name(sig)
                .map(|n| format!(", {n}"))
                .unwrap_or_default()
        ),
        ChildEnd::TimedOut => format!(
            "reading it did not finish within {} s in a checking process; the file is corrupt \
             or far larger than it looks",
            CHECK_TIMEOUT.as_secs()
        ),
        ChildEnd::Panicked => "reading it panicked in a checking process".into(),
        ChildEnd::Clean | ChildEnd::Error => unreachable!("not a failure"),
    }
}

fn signal_name(sig: i32) -> Option<&'static str> {
    Some(match sig {
        libc::SIGSEGV => "SIGSEGV: invalid memory access",
        libc::SIGABRT => "SIGABRT: aborted, e.g. a failed allocation",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGILL => "SIGILL",
        libc::SIGKILL => "SIGKILL: killed, e.g. out of memory",
        _ => return None,
    })
}

/// The address space this process has mapped now (bytes), from `/proc/self/statm`.
fn mapped_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().next()?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    Some(pages * u64::try_from(page).ok()?)
}

/// The checking child: silences its stderr, caps its address space at `base + extra`, runs
/// `work` and exits with its outcome; never returns.
fn child<F: FnOnce() -> bool>(work: F, base: Option<u64>, extra: u64) -> ! {
    // The parent reports what happened; the child's own messages (an allocator's "memory
    // allocation of N bytes failed", a panic) would only repeat it.
    // SAFETY: open / dup2 on valid arguments; a failure leaves stderr as it was.
    unsafe {
        let null = libc::open(c"/dev/null".as_ptr(), libc::O_WRONLY);
        if null >= 0 {
            libc::dup2(null, 2);
        }
    }
    if let Some(base) = base {
        let cap = base.saturating_add(extra);
        let lim = libc::rlimit {
            rlim_cur: cap as libc::rlim_t,
            rlim_max: cap as libc::rlim_t,
        };
        // SAFETY: plain syscall on a valid struct.
        unsafe { libc::setrlimit(libc::RLIMIT_AS, &lim) };
    }
    let code = match std::panic::catch_unwind(std::panic::AssertUnwindSafe(work)) {
        Ok(true) => EXIT_CLEAN,
        Ok(false) => EXIT_ERROR,
        Err(_) => EXIT_PANIC,
    };
    // SAFETY: ends the child at once, as intended.
    unsafe { libc::_exit(code) }
}

/// Runs `work` in a forked child limited to `extra` bytes of new address space and
/// `timeout` of wall time; returns how it ended.
fn run_in_child<F>(work: F, extra: u64, timeout: Duration) -> std::io::Result<ChildEnd>
where
    F: FnOnce() -> bool,
{
    let base = mapped_bytes();
    // The fork happens with the HDF5 binding's (reentrant) lock held, so no other thread is
    // inside libhdf5 at that moment, and the child runs the parse *inside* that critical
    // section and `_exit`s there: its HDF5 calls re-enter a lock it already owns and it never
    // releases it. Releasing it in the child would be unsafe: when other parent threads were
    // queued on the lock at fork time, parking_lot may hand the lock to one of them (threads
    // that do not exist in the child), and the child's next HDF5 call waits forever.
    let pid = hdf5::sync::sync(|| {
        // SAFETY: the child runs only the parse below and `_exit`s without running
        // destructors or atexit handlers, so it never touches state another parent thread
        // was changing.
        let pid = unsafe { libc::fork() };
        if pid == 0 {
            child(work, base, extra);
        }
        pid
    });
    if pid < 0 {
        return Err(std::io::Error::last_os_error());
    }
    let t0 = Instant::now();
    let mut status = 0;
    loop {
        // SAFETY: waits for our own child; `status` is a valid out pointer.
        let rc = unsafe { libc::waitpid(pid, &mut status, libc::WNOHANG) };
        if rc == pid {
            break;
        }
        if rc < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        if t0.elapsed() > timeout {
            // SAFETY: signals and reaps our own child.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
                libc::waitpid(pid, &mut status, 0);
            }
            return Ok(ChildEnd::TimedOut);
        }
        let wait = if t0.elapsed() < Duration::from_millis(50) {
            Duration::from_micros(200)
        } else {
            Duration::from_millis(5)
        };
        std::thread::sleep(wait);
    }
    Ok(if libc::WIFSIGNALED(status) {
        ChildEnd::Signal(libc::WTERMSIG(status))
    } else {
        match libc::WEXITSTATUS(status) {
            EXIT_CLEAN => ChildEnd::Clean,
            EXIT_PANIC => ChildEnd::Panicked,
            _ => ChildEnd::Error,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMIT: u64 = 1 << 30;

    #[test]
    fn a_crash_or_hang_in_the_child_is_reported_and_the_parent_lives() {
        let secs = Duration::from_secs(30);
        assert_eq!(run_in_child(|| true, LIMIT, secs).unwrap(), ChildEnd::Clean);
        assert_eq!(
            run_in_child(|| false, LIMIT, secs).unwrap(),
            ChildEnd::Error
        );
        assert_eq!(
            run_in_child(|| panic!("boom"), LIMIT, secs).unwrap(),
            ChildEnd::Panicked
        );
        let segv = || {
            // A real invalid access (`raise` would be swallowed by std's stack-overflow
            // handler, which only acts on faults).
            // SAFETY: deliberately crashes the child.
            unsafe { std::ptr::null_mut::<u8>().write_volatile(1) };
            true
        };
        assert_eq!(
            run_in_child(segv, LIMIT, secs).unwrap(),
            ChildEnd::Signal(libc::SIGSEGV)
        );
        let hang = || loop {
            std::thread::sleep(Duration::from_millis(10));
        };
        assert_eq!(
            run_in_child(hang, LIMIT, Duration::from_millis(300)).unwrap(),
            ChildEnd::TimedOut
        );
        assert!(describe(ChildEnd::Signal(libc::SIGSEGV)).contains("SIGSEGV"));
    }

    /// Other threads queued on the HDF5 lock at fork time once left the child waiting
    /// forever for a lock handed to a thread that does not exist in it.
    #[test]
    fn forks_while_other_threads_wait_on_the_hdf5_lock_never_hang() {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads: Vec<_> = (0..3)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        hdf5::sync::sync(|| std::thread::sleep(Duration::from_micros(300)));
                    }
                })
            })
            .collect();
        for i in 0..200 {
            let end = run_in_child(
                || hdf5::sync::sync(|| hdf5::sync::sync(|| true)),
                LIMIT,
                Duration::from_secs(10),
            )
            .unwrap();
            assert_eq!(end, ChildEnd::Clean, "fork {i}");
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in threads {
            t.join().unwrap();
        }
    }

    #[test]
    fn the_child_cannot_allocate_past_its_limit() {
        // A 64 GiB buffer, as a forged size would ask for: the child aborts (or its
        // allocation fails), and only the child.
        let end = run_in_child(
            || {
                // black_box: the optimiser may not elide the allocation.
                let v = std::hint::black_box(vec![1u8; std::hint::black_box(64usize << 30)]);
                v[v.len() - 1] == 1
            },
            LIMIT,
            Duration::from_secs(30),
        )
        .unwrap();
        assert_eq!(end, ChildEnd::Signal(libc::SIGABRT), "{end:?}");
    }
}
