//! Registration of the 741x500 Motorcycle pair (issue 6): the whole pipeline (sparse stage,
//! free pass, F, focal, epipolar pass) and the free dense registration alone, with the time of
//! the sparse stage and per pass and pyramid level printed once before the measurements.

use std::hint::black_box;
use std::path::Path;

use bevy_layered_ibr::io::load_color;
use bevy_layered_ibr::registration::{RegistrationSettings, register_flow, register_pair};
use criterion::{Criterion, criterion_group, criterion_main};

fn registration(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/motorcycle");
    let (Ok(a), Ok(b)) = (
        load_color(root.join("left.png")),
        load_color(root.join("right.png")),
    ) else {
        eprintln!("assets/motorcycle is missing: nothing to measure");
        return;
    };
    let settings = RegistrationSettings::default();
    match register_pair(&a, &b, &settings) {
        Ok(r) => {
            println!("register_pair {}x{}: {:.3} s", a.width, a.height, r.seconds);
            match &r.geometry.sparse {
                Some(sp) => println!(
                    "  sparse stage: {} + {} corners, {} matches, {} inliers",
                    sp.corners[0], sp.corners[1], sp.matches, sp.guided_inliers
                ),
                None => println!("  sparse stage: no geometry (the dense stage ran alone)"),
            }
            for t in &r.flow.timings {
                if t.pass == 2 {
                    println!("  sparse   ({}x{}): {:.3} s", t.width, t.height, t.seconds);
                    continue;
                }
                println!(
                    "  {} level {} ({}x{}, {} control points): {:.3} s for both directions",
                    if t.pass == 0 { "free    " } else { "epipolar" },
                    t.level,
                    t.width,
                    t.height,
                    t.control_points,
                    t.seconds
                );
            }
        }
        Err(e) => {
            eprintln!("registration failed: {e}");
            return;
        }
    }
    let mut group = c.benchmark_group("registration");
    group.sample_size(10);
    group.bench_function("register_pair motorcycle 741x500", |bench| {
        bench.iter(|| black_box(register_pair(&a, &b, &settings).ok()))
    });
    group.bench_function(
        "register_flow (free pass only) motorcycle 741x500",
        |bench| bench.iter(|| black_box(register_flow(&a, &b, &settings.flow).ok())),
    );
    group.finish();
}

criterion_group!(benches, registration);
criterion_main!(benches);
