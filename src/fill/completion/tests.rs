//! Tests of the completion fill against its plain reference (`reference.rs`).

use super::*;

fn frame(w: u32, h: u32) -> Frame {
    Frame::new(w, h).unwrap()
}

fn set(f: &mut Frame, x: u32, y: u32, c: u8, z: f32, l: LayerId) {
    let i = f.index(x, y);
    f.color[i] = [c, c, c, 255];
    f.depth[i] = z;
    f.layer[i] = l;
}

/// Completes `f` with every pixel listed as possibly empty.
fn complete(c: &mut CompletionFill, f: &mut Frame) -> usize {
    let all: Vec<u32> = (0..f.len() as u32).collect();
    c.fill(f, &all, 0.05)
}

#[test]
fn a_hole_between_two_surfaces_takes_the_farther_one() {
    // Near foreground (layer 1, z = 1) left of x = 15, far background (layer 0, z = 5) right
    // of it; a hole across the edge, bordered by both on every side but the right.
    let (w, h) = (40, 30);
    let mut f = frame(w, h);
    for y in 0..h {
        for x in 0..w {
            if (10..26).contains(&x) && (8..22).contains(&y) {
                continue;
            }
            if x < 15 {
                set(&mut f, x, y, 200, 1.0, 1);
            } else {
                set(&mut f, x, y, 40, 5.0, 0);
            }
        }
    }
    let mut c = CompletionFill::new();
    assert_eq!(complete(&mut c, &mut f), 16 * 14);
    for y in 8..22 {
        for x in 10..26 {
            let i = f.index(x, y);
            assert_eq!(f.color[i], [40, 40, 40, 255], "({x}, {y})");
            assert_eq!(f.layer[i], 0);
            assert_eq!(f.depth[i], 5.0);
        }
    }
}

#[test]
fn a_hole_in_a_smooth_gradient_is_filled_with_the_gradient() {
    // Red rises by 2 a column and 1 a row, green falls by 1 a column, on one plane.
    let value = |x: u32, y: u32| [(2 * x + y) as f32, (120 - x) as f32];
    let (w, h) = (64, 48);
    let mut f = frame(w, h);
    let hole = |x: u32, y: u32| (24..40).contains(&x) && (18..30).contains(&y);
    for y in 0..h {
        for x in 0..w {
            if !hole(x, y) {
                let v = value(x, y);
                let i = f.index(x, y);
                f.color[i] = [v[0] as u8, v[1] as u8, 0, 255];
                f.depth[i] = 3.0;
                f.layer[i] = 0;
            }
        }
    }
    let mut c = CompletionFill::new();
    assert_eq!(complete(&mut c, &mut f), 16 * 12);
    let mut worst = 0.0f32;
    for y in 18..30 {
        for x in 24..40 {
            let i = f.index(x, y);
            let v = value(x, y);
            worst = worst
                .max((f.color[i][0] as f32 - v[0]).abs())
                .max((f.color[i][1] as f32 - v[1]).abs());
            assert_eq!(f.depth[i], 3.0);
        }
    }
    // The hole spans about 40 levels of red; a fill that repeats the rim or takes one mean is off
    // by more than 10 somewhere.
    assert!(worst <= GRADIENT_TOLERANCE, "worst error {worst}");
}

/// Largest error (8-bit levels) of a filled 16x12 hole in the gradient of
/// `a_hole_in_a_smooth_gradient_is_filled_with_the_gradient`.
const GRADIENT_TOLERANCE: f32 = 2.0;

#[test]
fn a_band_beyond_the_rim_shows_no_streak() {
    // The frame's left 24 columns are empty; the rim is dark but for one bright pixel. The
    // four-direction rule repeats that pixel along its row (a streak); the fill must spread
    // it and let it fade with the distance from the rim.
    let (w, h) = (64, 33);
    let mut f = frame(w, h);
    for y in 0..h {
        for x in 24..w {
            set(
                &mut f,
                x,
                y,
                if (x, y) == (24, 16) { 255 } else { 0 },
                2.0,
                0,
            );
        }
    }
    let mut c = CompletionFill::new();
    complete(&mut c, &mut f);
    let at = |x: u32, y: u32| f.color[f.index(x, y)][0];
    assert!(at(23, 16) > 0, "the bright pixel reaches its neighbour");
    for x in 0..16 {
        assert!(at(x, 16) <= at(23, 16), "no brighter far away");
    }
    assert!(
        at(4, 16) * 4 <= at(23, 16),
        "{} vs {}",
        at(4, 16),
        at(23, 16)
    );
    // Spread across rows, not along its own row only.
    assert!(at(12, 12) > 0 && at(12, 20) > 0);
}

#[test]
fn every_pixel_of_a_frame_with_one_sample_is_filled() {
    let mut f = frame(7, 5);
    set(&mut f, 3, 2, 77, 3.0, 2);
    let mut c = CompletionFill::new();
    assert_eq!(complete(&mut c, &mut f), 34);
    assert!(f.layer.iter().all(|&l| l == 2));
    assert!(f.color.iter().all(|&c| c == [77, 77, 77, 255]));
    assert_eq!(c.completed().len(), 34);
}

#[test]
fn an_empty_frame_stays_empty_and_covered_pixels_are_never_written() {
    let mut f = frame(4, 4);
    let mut c = CompletionFill::new();
    assert_eq!(complete(&mut c, &mut f), 0);
    assert!(f.layer.iter().all(|&l| l == NO_LAYER));
    set(&mut f, 1, 1, 9, 1.0, 0);
    // A list that omits some empty pixels leaves them alone.
    let list: Vec<u32> = (0..8).collect();
    let n = c.fill(&mut f, &list, 0.05);
    assert_eq!(n, 7);
    assert_eq!(f.covered_count(), 8);
}

/// A deterministic pseudo-random frame: surfaces at a few depths, holes in blobs and a
/// border band.
fn random_frame(w: u32, h: u32, seed: u64) -> Frame {
    let mut s = seed;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let mut f = frame(w, h);
    for y in 0..h {
        for x in 0..w {
            let r = next();
            let band = x < 3 || y + 2 >= h;
            let blob = ((x / 5 + y / 4) as u64 + (r >> 60)).is_multiple_of(5);
            if band || blob || r.is_multiple_of(7) {
                continue;
            }
            let layer = ((x / 9 + y / 7) % 3) as LayerId;
            let z = 1.0 + layer as f32 * 2.0 + (r >> 40) as f32 / (1u64 << 24) as f32 * 0.02;
            let i = f.index(x, y);
            f.color[i] = [(r >> 8) as u8, (r >> 16) as u8, (r >> 24) as u8, 255];
            f.depth[i] = z;
            f.layer[i] = layer;
        }
    }
    f
}

#[test]
fn the_fast_fill_matches_the_plain_reference() {
    // The last frame's band is one large hole among many small ones; it is filled on the
    // pool and on one thread.
    for (w, h, seed) in [
        (37, 23, 1),
        (64, 48, 7),
        (5, 90, 3),
        (90, 4, 11),
        (400, 300, 5),
    ] {
        let mut base = random_frame(w, h, seed);
        if w >= 400 {
            for y in 0..h {
                for x in 0..w {
                    if x < 300 && y > 20 {
                        let i = base.index(x, y);
                        base.layer[i] = NO_LAYER;
                    }
                }
            }
        }
        let holes: Vec<u32> = (0..base.len() as u32)
            .filter(|&p| base.layer[p as usize] == NO_LAYER)
            .collect();
        let mut fast = base.clone();
        let mut serial = base.clone();
        let mut plain = base.clone();
        let n = CompletionFill::new().fill(&mut fast, &holes, 0.05);
        crate::parallel::set_serial(true);
        let s = CompletionFill::new().fill(&mut serial, &holes, 0.05);
        crate::parallel::set_serial(false);
        let m = complete_reference(&mut plain, 0.05);
        assert_eq!(n, m, "{w}x{h}");
        assert_eq!(s, m, "{w}x{h}");
        assert_eq!(n, holes.len(), "{w}x{h}: every hole filled");
        assert!(fast == plain, "{w}x{h}: fast and plain differ");
        assert!(serial == plain, "{w}x{h}: one thread and plain differ");
    }
}
/// The empty pixels of `f`, row-major.
fn empty_pixels(f: &Frame) -> Vec<u32> {
    (0..f.len() as u32)
        .filter(|&p| f.layer[p as usize] == NO_LAYER)
        .collect()
}

/// Resets [`crate::parallel::set_serial`] when dropped, so that a failing assertion does not
/// leave the other tests on one thread.
struct SerialGuard;

impl Drop for SerialGuard {
    fn drop(&mut self) {
        crate::parallel::set_serial(false);
    }
}

#[test]
fn a_list_in_any_order_with_repeats_fills_as_the_sorted_one() {
    for (w, h, seed) in [(64, 48, 7), (300, 200, 13)] {
        let base = random_frame(w, h, seed);
        let sorted = empty_pixels(&base);
        // Reversed, every third pixel repeated, interleaved with covered pixels.
        let mut messy: Vec<u32> = sorted.iter().rev().copied().collect();
        messy.extend(sorted.iter().step_by(3).copied());
        messy.extend((0..base.len() as u32).step_by(5));
        let mut plain = base.clone();
        let m = complete_reference(&mut plain, 0.05);
        for list in [&sorted, &messy] {
            let mut f = base.clone();
            let n = CompletionFill::new().fill(&mut f, list, 0.05);
            assert_eq!(n, m, "{w}x{h}");
            assert!(f == plain, "{w}x{h}: differs from the plain reference");
        }
    }
}

/// The 4-connected sets of empty pixels of `f`, each sorted.
fn holes_of(f: &Frame) -> Vec<Vec<u32>> {
    let (w, h) = (f.width() as usize, f.height() as usize);
    let mut seen = vec![false; f.len()];
    let mut out = Vec::new();
    for s in empty_pixels(f) {
        if seen[s as usize] {
            continue;
        }
        seen[s as usize] = true;
        let (mut stack, mut hole) = (vec![s as usize], Vec::new());
        while let Some(i) = stack.pop() {
            hole.push(i as u32);
            let (x, y) = (i % w, i / w);
            let next = [
                (x > 0).then(|| i - 1),
                (x + 1 < w).then(|| i + 1),
                (y > 0).then(|| i - w),
                (y + 1 < h).then(|| i + w),
            ];
            for j in next.into_iter().flatten() {
                if f.layer[j] == NO_LAYER && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        hole.sort_unstable();
        out.push(hole);
    }
    out
}

#[test]
fn pixels_left_out_of_the_list_stay_empty_and_no_stale_scratch_is_read() {
    let (w, h) = (160, 120);
    let base = random_frame(w, h, 21);
    let empty = empty_pixels(&base);
    // Scratch dirtied by another frame of the same size, filled whole.
    let other = random_frame(w, h, 22);
    let dirty = |c: &mut CompletionFill| {
        let mut o = other.clone();
        let list = empty_pixels(&o);
        assert!(c.fill(&mut o, &list, 0.05) > 0);
    };
    let mut used = CompletionFill::new();
    dirty(&mut used);
    // Every other hole left out whole: the listed ones are filled as the plain reference
    // fills them (holes are independent), the others stay empty.
    let holes = holes_of(&base);
    let mut listed: Vec<u32> = holes.iter().step_by(2).flatten().copied().collect();
    listed.sort_unstable();
    let mut plain = base.clone();
    complete_reference(&mut plain, 0.05);
    let mut f = base.clone();
    assert_eq!(used.fill(&mut f, &listed, 0.05), listed.len());
    for &p in &empty {
        let i = p as usize;
        if listed.binary_search(&p).is_ok() {
            assert_eq!(
                (f.color[i], f.depth[i].to_bits(), f.layer[i]),
                (plain.color[i], plain.depth[i].to_bits(), plain.layer[i]),
                "pixel {p}"
            );
        } else {
            assert_eq!(f.layer[i], NO_LAYER, "pixel {p} was not listed");
        }
    }
    // Pixels left out inside holes (every seventh): the walks end at them, on fresh and on
    // used scratch alike, on the pool and on one thread.
    let some: Vec<u32> = empty
        .iter()
        .copied()
        .filter(|p| !p.is_multiple_of(7))
        .collect();
    let mut fresh = base.clone();
    let n = CompletionFill::new().fill(&mut fresh, &some, 0.05);
    assert_eq!(n, some.len());
    let _guard = SerialGuard;
    for serial in [false, true] {
        crate::parallel::set_serial(serial);
        let mut again = base.clone();
        dirty(&mut used);
        assert_eq!(used.fill(&mut again, &some, 0.05), n);
        assert!(
            again == fresh,
            "serial {serial}: used scratch changed the fill"
        );
    }
    for &p in empty.iter().filter(|p| p.is_multiple_of(7)) {
        assert_eq!(
            fresh.layer[p as usize], NO_LAYER,
            "pixel {p} was not listed"
        );
    }
}

#[test]
fn a_thin_hole_across_a_large_frame_holds_memory_along_the_hole_not_its_box() {
    // A two-pixel-high staircase from corner to corner of a 3000 x 1500 frame: its box is
    // the frame, its pixels 6000. A pyramid stored over the box would hold
    // 1500 x 750 cells at level 1 alone, 32 bytes each with their stamps.
    let (w, h) = (3000u32, 1500u32);
    let mut base = frame(w, h);
    for y in 0..h {
        for x in 0..w {
            let layer = (x / 700 % 2) as LayerId;
            set(
                &mut base,
                x,
                y,
                (x * 7 + y * 3) as u8,
                2.0 + layer as f32 + x as f32 * 1e-4,
                layer,
            );
        }
    }
    for x in 0..w {
        for y in [x / 2, x / 2 + 1] {
            let i = base.index(x, y.min(h - 1));
            base.layer[i] = NO_LAYER;
        }
    }
    let holes = empty_pixels(&base);
    let mut plain = base.clone();
    complete_reference(&mut plain, 0.05);
    let dense = (w as usize / 2) * (h as usize / 2) * 32;
    let _guard = SerialGuard;
    for serial in [false, true] {
        crate::parallel::set_serial(serial);
        let mut f = base.clone();
        let mut c = CompletionFill::new();
        assert_eq!(c.fill(&mut f, &holes, 0.05), holes.len());
        assert!(
            f == plain,
            "serial {serial}: differs from the plain reference"
        );
        let bytes = c.pyramid_bytes();
        // Pages of 8 x 8 cells (2 KiB) along the hole, each level's few per page the
        // staircase crosses: about 1.9 MB here (313 bytes a pixel), against 36 MB for level
        // 1 stored over the box.
        assert!(
            bytes * 16 < dense && bytes < 512 * holes.len(),
            "serial {serial}: {bytes} bytes for {} pixels (box {dense})",
            holes.len()
        );
    }
}
