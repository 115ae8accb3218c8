//! Tests of the gallery's picture layout, the bar chart and the median.

use super::layers::{Row, bar_chart};
use super::*;

fn at(p: &Picture, x: u32, y: u32) -> [u8; 4] {
    let i = (y as usize * p.width as usize + x as usize) * 4;
    [p.rgba[i], p.rgba[i + 1], p.rgba[i + 2], p.rgba[i + 3]]
}

#[test]
fn strip_places_panels_left_to_right_with_a_gap_on_white() {
    const RED: [u8; 4] = [255, 0, 0, 255];
    const BLUE: [u8; 4] = [0, 0, 255, 255];
    let s = strip(&[Picture::filled(2, 1, RED), Picture::filled(3, 2, BLUE)]);
    assert_eq!((s.width, s.height), (2 + GAP + 3, 2));
    assert_eq!(at(&s, 0, 0), RED);
    assert_eq!(at(&s, 1, 0), RED);
    // Below the shorter panel, and in the gap: white.
    assert_eq!(at(&s, 0, 1), [255; 4]);
    assert_eq!(at(&s, 2, 0), [255; 4]);
    assert_eq!(at(&s, 2 + GAP, 0), BLUE);
    assert_eq!(at(&s, 2 + GAP + 2, 1), BLUE);
}

#[test]
fn grid_puts_rows_of_panels_one_under_the_other() {
    const RED: [u8; 4] = [255, 0, 0, 255];
    const BLUE: [u8; 4] = [0, 0, 255, 255];
    const GREEN: [u8; 4] = [0, 255, 0, 255];
    let g = grid(
        vec![
            Picture::filled(2, 2, RED),
            Picture::filled(3, 1, BLUE),
            Picture::filled(1, 3, GREEN),
        ],
        2,
    );
    // Two rows: red and blue (2 high), then green alone (3 high).
    assert_eq!((g.width, g.height), (2 + GAP + 3, 2 + GAP + 3));
    assert_eq!(at(&g, 1, 1), RED);
    assert_eq!(at(&g, 2 + GAP, 0), BLUE);
    assert_eq!(at(&g, 2 + GAP, 1), [255; 4]);
    assert_eq!(at(&g, 0, 2), [255; 4]);
    assert_eq!(at(&g, 0, 2 + GAP), GREEN);
    assert_eq!(at(&g, 0, 2 + GAP + 2), GREEN);
    assert_eq!(at(&g, 1, 2 + GAP), [255; 4]);
}

/// Rows of `p` in column `x` that have colour `c`.
fn column_count(p: &Picture, x: u32, c: [u8; 4]) -> u32 {
    (0..p.height).filter(|&y| at(p, x, y) == c).count() as u32
}

#[test]
fn bar_heights_are_proportional_to_the_times() {
    let rows = [
        Row {
            layers: 1,
            drawn: 1,
            size: (320, 240),
            cached: 0.010,
            direct: 0.040,
        },
        Row {
            layers: 12,
            drawn: 12,
            size: (320, 240),
            cached: 0.020,
            direct: 0.030,
        },
    ];
    let p = bar_chart(&rows);
    let cached = [31, 119, 180, 255];
    let direct = [255, 127, 14, 255];
    // The tallest bar (40 ms) spans the whole plot; the others a share of it.
    let heights = |color| -> Vec<u32> {
        let mut runs = Vec::new();
        let mut prev = 0;
        for x in 0..p.width {
            let h = column_count(&p, x, color);
            if h > 0 && prev == 0 {
                runs.push(h);
            }
            prev = h;
        }
        runs
    };
    let (c, d) = (heights(cached), heights(direct));
    assert_eq!(c.len(), 2);
    assert_eq!(d.len(), 2);
    let full = d[0] as f64;
    for (h, s) in [(c[0], 0.25), (c[1], 0.5), (d[1], 0.75)] {
        assert!(
            (h as f64 / full - s).abs() < 0.01,
            "{h} of {full}, expected {s}"
        );
    }
}

#[test]
fn median_of_an_odd_and_an_empty_set() {
    assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
    assert_eq!(median(Vec::new()), 0.0);
}
