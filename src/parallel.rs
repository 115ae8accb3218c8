//! The one place the crate reaches a task pool, and how work is cut into bands.
//!
//! Every parallel stage (transfer bands, hole classification, the fills, rasterization, the
//! composite's per-reference drawings) runs its pieces on [`task_pool`]: Bevy's
//! [`ComputeTaskPool`]. Inside a Bevy app that pool is the app's; used as a plain library, the
//! first call creates it with Bevy's default size. No second thread pool (rayon or other) runs
//! beside it.
//!
//! [`set_serial`] runs every stage on the calling thread alone instead (a pool with no threads
//! of its own, whose scopes the caller works through): to measure what the threads bring, or
//! to keep a process to one core.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

use bevy_tasks::{ComputeTaskPool, TaskPool, TaskPoolBuilder};

static SERIAL: AtomicBool = AtomicBool::new(false);
static SERIAL_POOL: OnceLock<TaskPool> = OnceLock::new();

/// The pool the stages run on: Bevy's compute pool (created with default settings when no Bevy
/// app made it), or the calling thread alone after [`set_serial`]`(true)`.
pub fn task_pool() -> &'static TaskPool {
    if SERIAL.load(Ordering::Relaxed) {
        // No threads: `scope` then runs every spawned task on the thread that called it.
        SERIAL_POOL.get_or_init(|| TaskPoolBuilder::new().num_threads(0).build())
    } else {
        ComputeTaskPool::get_or_init(TaskPool::default)
    }
}

/// Runs every later stage on the calling thread only (`true`) or on Bevy's compute pool again
/// (`false`, the default). Process-wide; the renders give the same pixels either way
/// (`tests/pipeline/environment.rs`, `serial_and_parallel_renders_agree`, checks it).
pub fn set_serial(serial: bool) {
    SERIAL.store(serial, Ordering::Relaxed);
}

/// Whether [`set_serial`] is on.
pub fn is_serial() -> bool {
    SERIAL.load(Ordering::Relaxed)
}

/// How many pieces to cut `rows` rows into for the pool: a few per thread, for balance.
pub(crate) fn task_count(rows: usize) -> usize {
    (task_pool().thread_num().max(1) * 4).clamp(1, rows.max(1))
}
