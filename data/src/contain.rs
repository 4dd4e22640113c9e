//! Reading a file libhdf5 may crash on, first in a child process.
//!
//! libhdf5 trusts what it reads: byte-flipped files have made it dereference a wild pointer
//! while reading a string attribute (SIGSEGV) and made the binding ask for a 49 PB buffer
//! (abort), each killing the whole process, a sweep worker or a Python interpreter with it.
//! No error handling in Rust can catch that, so every public reader parses the file in a
//! forked child (`parse_contained`) under an address-space limit and a time limit, and the
//! child hands the finished value (or the reader's error) back through an anonymous memory
//! file (`crate::transfer`): the parent never runs libhdf5 on those bytes itself, since a
//! damaged heap does not always crash the child that has it (a parent that re-read such a
//! file aborted with glibc's "corrupted size vs. prev_size"). A child killed by a signal,
//! over the memory limit or the time limit becomes a [`DataError::Dataset`] naming the file
//! and what happened. The parent holds the HDF5 binding's global lock across the fork, so no
//! other thread is inside libhdf5 at that moment and the child never waits on a lock nobody
//! can release. A file segbench sealed is checked against its checksum first
//! (`crate::seal`). Cost: a fork and a copy of the parsed data.
//! `SEGBENCH_HDF5_IN_PROCESS=1` parses in this process instead (for debugging a reader).

use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::fd::FromRawFd;
use std::path::Path;
use std::time::{Duration, Instant};

use crate::error::DataError;
use crate::transfer::{decode, encode, Transfer};

/// The longest a checking child may take before it is killed and the file refused.
pub const CHECK_TIMEOUT: Duration = Duration::from_secs(600);

/// The time limit for a file of `size` bytes: 10 s plus 2 s per MB (a parse runs at tens of
/// MB/s, so that is a hundredfold margin), at most [`CHECK_TIMEOUT`]. A damaged file that
/// sends libhdf5 into a loop then costs seconds, not ten minutes.
pub fn check_timeout(size: u64) -> Duration {
    let secs = 10u64.saturating_add(size / 500_000);
    Duration::from_secs(secs).min(CHECK_TIMEOUT)
}

/// Address space the child may add to what it inherited, on top of 8x the file's size.
const EXTRA_ADDRESS_SPACE: u64 = 4 << 30;

/// The environment variable that turns the child off.
pub const IN_PROCESS_ENV: &str = "SEGBENCH_HDF5_IN_PROCESS";

/// How a checking child ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ChildEnd {
    /// The child sent its result.
    Clean,
    /// The child could not send its result.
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
const EXIT_SEND_FAILED: i32 = 3;
const EXIT_PANIC: i32 = 4;

/// Verifies `path`'s checksum when it has one, then runs `parse` in a forked child and
/// returns what it produced, value or error (see the module docs); an error naming the file
/// when the child crashed, hung or sent nothing readable.
pub(crate) fn parse_contained<T, F>(path: &Path, parse: F) -> Result<T, DataError>
where
    T: Transfer,
    F: FnOnce() -> Result<T, DataError>,
{
    crate::seal::verify(path)?;
    if std::env::var_os(IN_PROCESS_ENV).is_some_and(|v| v == "1") {
        return parse();
    }
    let size = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    let limit = EXTRA_ADDRESS_SPACE.saturating_add(size.saturating_mul(8));
    let mut parse = Some(parse);
    let work = || encode(&(parse.take().expect("parsed once"))());
    let timeout = check_timeout(size);
    match run_in_child(work, limit, timeout) {
        Ok((ChildEnd::Clean, bytes)) => decode(&bytes).unwrap_or_else(|| {
            Err(DataError::dataset(
                path,
                "the checking process sent back an unreadable result",
            ))
        }),
        Ok((end, _)) => Err(DataError::dataset(path, describe(end, timeout))),
        // No child could be started (fork or memfd refused): parse in this process.
        Err(_) => match parse.take() {
            Some(p) => p(),
            None => Err(DataError::dataset(path, "the checking process failed")),
        },
    }
}

/// What a crashed or hung checking child says about the file.
fn describe(end: ChildEnd, timeout: Duration) -> String {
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
            timeout.as_secs()
        ),
        ChildEnd::Panicked => "reading it panicked in a checking process".into(),
        ChildEnd::Error => "the checking process could not send back what it read".into(),
        ChildEnd::Clean => unreachable!("not a failure"),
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
/// `work`, writes its bytes to `out` and exits with the outcome; never returns.
fn child<F: FnOnce() -> Vec<u8>>(work: F, out: &File, base: Option<u64>, extra: u64) -> ! {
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
        Ok(bytes) => {
            let mut out = out;
            if out.write_all(&bytes).is_ok() {
                EXIT_CLEAN
            } else {
                EXIT_SEND_FAILED
            }
        }
        Err(_) => EXIT_PANIC,
    };
    // SAFETY: ends the child at once, as intended.
    unsafe { libc::_exit(code) }
}

/// An anonymous in-memory file (`memfd_create`) the child writes its result into.
fn result_file() -> std::io::Result<File> {
    // SAFETY: a valid NUL-terminated name; the returned descriptor is owned by the File.
    let fd = unsafe { libc::memfd_create(c"segbench-contain".as_ptr(), libc::MFD_CLOEXEC) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: `fd` is a fresh descriptor nothing else owns.
    Ok(unsafe { File::from_raw_fd(fd) })
}

/// Runs `work` in a forked child limited to `extra` bytes of new address space and
/// `timeout` of wall time; returns how it ended and the bytes it sent.
fn run_in_child<F>(work: F, extra: u64, timeout: Duration) -> std::io::Result<(ChildEnd, Vec<u8>)>
where
    F: FnOnce() -> Vec<u8>,
{
    let base = mapped_bytes();
    let mut out = result_file()?;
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
            child(work, &out, base, extra);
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
            return Ok((ChildEnd::TimedOut, Vec::new()));
        }
        let wait = if t0.elapsed() < Duration::from_millis(50) {
            Duration::from_micros(200)
        } else {
            Duration::from_millis(5)
        };
        std::thread::sleep(wait);
    }
    let end = if libc::WIFSIGNALED(status) {
        ChildEnd::Signal(libc::WTERMSIG(status))
    } else {
        match libc::WEXITSTATUS(status) {
            EXIT_CLEAN => ChildEnd::Clean,
            EXIT_PANIC => ChildEnd::Panicked,
            _ => ChildEnd::Error,
        }
    };
    let mut bytes = Vec::new();
    if end == ChildEnd::Clean {
        out.seek(SeekFrom::Start(0))?;
        out.read_to_end(&mut bytes)?;
    }
    Ok((end, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMIT: u64 = 1 << 30;

    #[test]
    fn a_crash_or_hang_in_the_child_is_reported_and_the_parent_lives() {
        let secs = Duration::from_secs(30);
        assert_eq!(
            run_in_child(|| vec![7], LIMIT, secs).unwrap(),
            (ChildEnd::Clean, vec![7])
        );
        assert_eq!(
            run_in_child(|| panic!("boom"), LIMIT, secs).unwrap().0,
            ChildEnd::Panicked
        );
        let segv = || {
            // A real invalid access (`raise` would be swallowed by std's stack-overflow
            // handler, which only acts on faults).
            // SAFETY: deliberately crashes the child.
            unsafe { std::ptr::null_mut::<u8>().write_volatile(1) };
            vec![1]
        };
        assert_eq!(
            run_in_child(segv, LIMIT, secs).unwrap().0,
            ChildEnd::Signal(libc::SIGSEGV)
        );
        let hang = || loop {
            std::thread::sleep(Duration::from_millis(10));
        };
        assert_eq!(
            run_in_child(hang, LIMIT, Duration::from_millis(300))
                .unwrap()
                .0,
            ChildEnd::TimedOut
        );
        assert!(describe(ChildEnd::Signal(libc::SIGSEGV), secs).contains("SIGSEGV"));
        assert_eq!(check_timeout(20_000), Duration::from_secs(10));
        assert_eq!(check_timeout(18_000_000), Duration::from_secs(46));
        assert_eq!(check_timeout(u64::MAX), CHECK_TIMEOUT);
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
                || hdf5::sync::sync(|| hdf5::sync::sync(|| vec![1])),
                LIMIT,
                Duration::from_secs(10),
            )
            .unwrap()
            .0;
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
                vec![v[v.len() - 1]]
            },
            LIMIT,
            Duration::from_secs(30),
        )
        .unwrap()
        .0;
        assert_eq!(end, ChildEnd::Signal(libc::SIGABRT), "{end:?}");
    }
}
