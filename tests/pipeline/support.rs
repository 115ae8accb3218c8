//! Helpers shared by the pipeline tests.

use std::sync::{Mutex, MutexGuard};

use bevy_layered_ibr::parallel::set_serial;

/// `set_serial` is process-wide and the tests of this binary run on many threads at once: the
/// tests that compare the pool with one thread take turns through this lock, so another test
/// cannot switch the mode between their two runs.
static POOL_MODE: Mutex<()> = Mutex::new(());

/// A test's turn at switching the compute pool: held while it runs the same work on the pool and
/// on one thread; the pool is back on all threads when it ends, even if an assertion fails.
pub struct PoolTurn {
    _turn: MutexGuard<'static, ()>,
}

impl PoolTurn {
    /// Waits for the turn (a test that panicked while holding it does not block the others).
    pub fn take() -> Self {
        PoolTurn {
            _turn: POOL_MODE.lock().unwrap_or_else(|e| e.into_inner()),
        }
    }

    /// Runs the later stages on the calling thread alone (`true`) or on the pool (`false`).
    pub fn set_serial(&self, serial: bool) {
        set_serial(serial);
    }
}

impl Drop for PoolTurn {
    fn drop(&mut self) {
        set_serial(false);
    }
}
