//! The plain driver: each target as an ordinary binary, for machines where libFuzzer cannot be
//! built. It runs every file of `corpus/<target>/` (the built-in seeds are written there first),
//! then random mutations of them (bit flips, byte and number replacements, insertions, deletions,
//! duplications, splices) until its time is up; there is no coverage feedback.
//!
//! `cargo run --release --bin scene -- 300` runs the scene target for 300 s (default 60, or
//! `FUZZ_SECONDS`); `FUZZ_SEED` fixes the random seed. A panic saves the input as
//! `artifacts/<target>/crash-<hash>` and exits with status 1. So that what libFuzzer would catch
//! is caught here too, a single allocation over [`ALLOC_CAP`] (far beyond anything the targets'
//! limits allow) and an input that runs longer than [`TIMEOUT`] abort the process after writing
//! the input to `artifacts/<target>/fatal-input`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicI32, AtomicPtr, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The largest single allocation allowed (256 MiB): the targets' limits keep every buffer far
/// below it, so a larger request is a limit the readers failed to check.
pub const ALLOC_CAP: usize = 256 << 20;

/// The longest one input may run.
pub const TIMEOUT: Duration = Duration::from_secs(10);

static INPUT_PTR: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
static INPUT_LEN: AtomicUsize = AtomicUsize::new(0);
static FATAL_FD: AtomicI32 = AtomicI32::new(-1);
/// When the running input started, in milliseconds since the epoch (0: none is running).
static RUN_START_MS: AtomicU64 = AtomicU64::new(0);

/// Writes the running input to the fatal-input file and aborts, with only system calls (it runs
/// inside the allocator or beside a stuck thread).
fn fatal(message: &str) -> ! {
    let fd = FATAL_FD.load(Ordering::SeqCst);
    let (ptr, len) = (
        INPUT_PTR.load(Ordering::SeqCst),
        INPUT_LEN.load(Ordering::SeqCst),
    );
    // SAFETY: `ptr` and `len` describe the input the driver is running, which it keeps alive
    // until it clears them; the file descriptor was opened for writing at start.
    unsafe {
        if fd >= 0 && !ptr.is_null() {
            libc::ftruncate(fd, 0);
            libc::pwrite(fd, ptr.cast(), len, 0);
            libc::fsync(fd);
        }
        libc::write(2, message.as_ptr().cast(), message.len());
        libc::abort()
    }
}

/// The system allocator with a cap on one allocation.
pub struct CappedAlloc;

// SAFETY: every call is forwarded unchanged to `System`, except a request over the cap, which
// never returns.
unsafe impl GlobalAlloc for CappedAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > ALLOC_CAP {
            fatal("\nfuzz driver: an allocation over ALLOC_CAP (256 MiB): input saved\n");
        }
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > ALLOC_CAP {
            fatal("\nfuzz driver: an allocation over ALLOC_CAP (256 MiB): input saved\n");
        }
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: CappedAlloc = CappedAlloc;

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// A small xorshift generator.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Values that break readers: boundaries of integer sizes, and numbers as text.
const INTERESTING: &[&[u8]] = &[
    &[0],
    &[0xff],
    &[0x7f],
    &[0x80],
    &[0xff, 0xff, 0xff, 0xff],
    &[0x7f, 0xff, 0xff, 0xff],
    &[0x00, 0x00, 0x00, 0x00],
    &[0x00, 0x01, 0x00, 0x00],
    b"0",
    b"-1",
    b"1e308",
    b"-1e308",
    b"1e-300",
    b"NaN",
    b"inf",
    b"4294967295",
    b"18446744073709551615",
    b"3e38",
    b"65536",
    b"..",
    b"/",
    b"\"",
    b"(",
    b")",
    b"[",
    b"]",
    b",",
    b"Some(",
];

fn mutate(rng: &mut Rng, input: &mut Vec<u8>, corpus: &[Vec<u8>]) {
    for _ in 0..1 + rng.below(8) {
        let n = input.len();
        match rng.below(9) {
            0 if n > 0 => {
                let i = rng.below(n);
                input[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                input[i] = rng.next() as u8;
            }
            2 => {
                let v = INTERESTING[rng.below(INTERESTING.len())];
                let i = rng.below(n + 1);
                if rng.below(2) == 0 && i + v.len() <= n {
                    input[i..i + v.len()].copy_from_slice(v);
                } else {
                    input.splice(i..i, v.iter().copied());
                }
            }
            3 if n > 0 => {
                let i = rng.below(n);
                let len = 1 + rng.below((n - i).min(64));
                input.drain(i..i + len);
            }
            4 if n > 0 => {
                let i = rng.below(n);
                let len = 1 + rng.below((n - i).min(64));
                let copy: Vec<u8> = input[i..i + len].to_vec();
                let at = rng.below(n + 1);
                input.splice(at..at, copy);
            }
            5 => {
                let at = rng.below(n + 1);
                let bytes: Vec<u8> = (0..1 + rng.below(8)).map(|_| rng.next() as u8).collect();
                input.splice(at..at, bytes);
            }
            6 if !corpus.is_empty() => {
                // Splice: this input's head, another's tail.
                let other = &corpus[rng.below(corpus.len())];
                let cut = rng.below(n + 1);
                let from = rng.below(other.len() + 1);
                input.truncate(cut);
                input.extend_from_slice(&other[from..]);
            }
            7 => {
                // A decimal number in text replaced by another.
                let digits: Vec<usize> = (0..n).filter(|&i| input[i].is_ascii_digit()).collect();
                if !digits.is_empty() {
                    let i = digits[rng.below(digits.len())];
                    let mut end = i;
                    while end < n && (input[end].is_ascii_digit() || input[end] == b'.') {
                        end += 1;
                    }
                    let v = INTERESTING[8 + rng.below(INTERESTING.len() - 8)];
                    input.splice(i..end, v.iter().copied());
                }
            }
            _ => {
                if n > 1 {
                    input.truncate(rng.below(n));
                }
            }
        }
        if input.len() > 1 << 20 {
            input.truncate(1 << 20);
        }
    }
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Runs `input` through `target` with the watchdog and the fatal-input pointer set; `false` if
/// it panicked.
fn run_one(target: fn(&[u8]), input: &[u8]) -> bool {
    INPUT_PTR.store(input.as_ptr().cast_mut(), Ordering::SeqCst);
    INPUT_LEN.store(input.len(), Ordering::SeqCst);
    RUN_START_MS.store(now_ms(), Ordering::SeqCst);
    let ok = std::panic::catch_unwind(|| target(input)).is_ok();
    RUN_START_MS.store(0, Ordering::SeqCst);
    INPUT_PTR.store(std::ptr::null_mut(), Ordering::SeqCst);
    ok
}

fn read_corpus(dir: &Path) -> Vec<Vec<u8>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.sort();
    files
        .iter()
        .filter(|p| {
            p.metadata()
                .is_ok_and(|m| m.is_file() && m.len() <= 1 << 20)
        })
        .filter_map(|p| std::fs::read(p).ok())
        .collect()
}

/// Runs target `name` as described in the module documentation.
pub fn main(name: &str, target: fn(&[u8])) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let corpus_dir = root.join("corpus").join(name);
    let artifacts = root.join("artifacts").join(name);
    let seconds: u64 = std::env::args()
        .nth(1)
        .or_else(|| std::env::var("FUZZ_SECONDS").ok())
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    let seed = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| now_ms() | 1);
    if let Err(e) = std::fs::create_dir_all(&corpus_dir).and(std::fs::create_dir_all(&artifacts)) {
        eprintln!("fuzz driver: cannot create {}: {e}", artifacts.display());
        std::process::exit(2);
    }
    for (i, s) in crate::seeds::seeds(name).iter().enumerate() {
        let path = corpus_dir.join(format!("seed-{i}"));
        if !path.exists() {
            let _ = std::fs::write(&path, s);
        }
    }
    let fatal_path = artifacts.join("fatal-input");
    if let Ok(c) = std::ffi::CString::new(fatal_path.to_string_lossy().as_bytes()) {
        // SAFETY: a plain open(2) of a NUL-terminated path.
        let fd = unsafe { libc::open(c.as_ptr(), libc::O_WRONLY | libc::O_CREAT, 0o644) };
        FATAL_FD.store(fd, Ordering::SeqCst);
    }
    std::thread::spawn(|| {
        loop {
            std::thread::sleep(Duration::from_millis(100));
            let start = RUN_START_MS.load(Ordering::SeqCst);
            if start != 0 && now_ms().saturating_sub(start) > TIMEOUT.as_millis() as u64 {
                fatal("\nfuzz driver: one input ran over TIMEOUT (10 s): input saved\n");
            }
        }
    });
    let crash = |input: &[u8]| -> ! {
        let path = artifacts.join(format!("crash-{:016x}", fnv(input)));
        let _ = std::fs::write(&path, input);
        eprintln!(
            "fuzz driver: target {name} panicked; input saved as {}",
            path.display()
        );
        std::process::exit(1);
    };
    let corpus = read_corpus(&corpus_dir);
    if corpus.is_empty() {
        eprintln!("fuzz driver: no corpus in {}", corpus_dir.display());
        std::process::exit(2);
    }
    for input in &corpus {
        if !run_one(target, input) {
            crash(input);
        }
    }
    let start = Instant::now();
    let deadline = Duration::from_secs(seconds);
    let mut rng = Rng(seed);
    let mut runs: u64 = 0;
    while start.elapsed() < deadline {
        for _ in 0..64 {
            let mut input = corpus[rng.below(corpus.len())].clone();
            mutate(&mut rng, &mut input, &corpus);
            if !run_one(target, &input) {
                crash(&input);
            }
            runs += 1;
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "fuzz driver: target {name}: {} corpus inputs, {runs} mutated inputs in {secs:.1} s \
         ({:.0}/s), seed {seed}: no panic, no allocation over {} MiB, no input over {} s",
        corpus.len(),
        runs as f64 / secs.max(1e-9),
        ALLOC_CAP >> 20,
        TIMEOUT.as_secs()
    );
}
