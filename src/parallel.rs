//! The one place the crate reaches Bevy's compute task pool, and how work is cut into bands.
//!
//! Every parallel stage (transfer bands, hole classification, the fills, rasterization, the
//! composite's per-reference drawings) runs its pieces on [`ComputeTaskPool`]. Inside a Bevy app
//! that pool is the app's; used as a plain library, the first call creates it with Bevy's
//! default size. No second thread pool (rayon or other) runs beside it.

use bevy::tasks::{ComputeTaskPool, TaskPool};

/// Bevy's compute pool, created with default settings when no Bevy app made it.
pub fn task_pool() -> &'static TaskPool {
    ComputeTaskPool::get_or_init(TaskPool::default)
}

/// How many pieces to cut `rows` rows into for the pool: a few per thread, for balance.
pub fn task_count(rows: usize) -> usize {
    (task_pool().thread_num().max(1) * 4).clamp(1, rows.max(1))
}
