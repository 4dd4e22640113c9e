//! Upper bounds of the counts a user types (`collect --episodes`, `eval --episodes`,
//! `--n-envs`, a sweep's `demos` and `[eval]`), one per count, checked with the values before
//! any compute. Without them a typo such as `--episodes 1000000000000` reached an allocation
//! and aborted the process (or had the kernel's OOM killer stop the machine), and a sweep
//! passed `--dry-run` with it and failed only after collecting and training. Each bound is far
//! above any real use; the message names it.

/// Most demos one `collect` (or one sweep demo count) gathers. Collect seeds demo `i` from
/// 0 upwards and tries at most `2 n + 20` seeds, so this bound also keeps every demo seed
/// below the evaluation seeds (100000 + i); robomimic's largest split is 200 demos per task.
pub const MAX_DEMOS: usize = 10_000;
/// Most evaluation episodes of one `eval` (or one sweep cell).
pub const MAX_EPISODES: usize = 100_000;
/// Most episodes one evaluation traces (`--trace`, `[eval] trace`): a SegDiff trace is
/// ~0.3-1 MB on disk and a few MB in memory while its episode runs.
pub const MAX_TRACE: usize = 1_000;
/// Most worker processes of one `sweep --jobs` / `regress --jobs` run.
pub const MAX_JOBS: usize = 256;
/// Most environments stepped in lockstep by one process.
pub const MAX_ENVS: usize = 1_024;

/// `accepted` text of a count in `1 ..= max`.
pub fn range(max: usize) -> String {
    format!("an integer in 1 ..= {max}")
}
