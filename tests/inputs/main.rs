//! The tests of everything the library reads, in one binary (each test binary links Bevy through
//! the crate, so one binary links it once): image and depth files, video clips, scene files,
//! photograph registration, the photographs scenes, and the corpus of broken inputs. Run one
//! file's tests with a filter, e.g. `cargo test --release --test inputs broken_inputs::`.

mod broken_inputs;
#[path = "../common/mod.rs"]
mod common;
mod io;
mod photo_pair;
mod registration;
mod scene;
mod video;
