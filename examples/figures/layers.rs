//! Figure 7: twelve layers, the cached composite against the direct method, and its bar
//! chart.

use std::fmt::Write as _;

use super::*;

/// Figure 7: twelve layers, the cached composite against the direct method.
pub(super) fn figure7(g: &mut Gallery, repeats: usize) -> Result<(), Error> {
    eprintln!("figure 7: cached against direct (assets/twelve_layers.ron)");
    const COUNTS: [usize; 4] = [1, 4, 8, 12];
    const SIZES: [(u32, u32); 2] = [(320, 240), (640, 480)];
    let all = load("twelve_layers.ron", None)?;
    let size = all.panel_size();
    let count = all.scene.frame_count().max(1);
    // The original view and the path's farthest frame from it (the side view).
    let side = (0..count)
        .max_by(|&a, &b| {
            let d = |f| all.scene.camera_path.pose_at(f).center().length();
            d(a).total_cmp(&d(b))
        })
        .unwrap_or(0);
    let mut r = EnvironmentRenderer::new();
    let original = render(
        &mut r,
        &all,
        &all.path_camera(0, size),
        size,
        &all.settings,
        1,
    )?;
    let side_view = render(
        &mut r,
        &all,
        &all.path_camera(side, size),
        size,
        &all.settings,
        1,
    )?;

    // Timed frames: four evenly spaced along the path.
    let frames: Vec<u32> = (0..4u32.min(count)).map(|i| i * count / 4).collect();
    let mut rows = Vec::new();
    for &n in &COUNTS {
        let l = if n >= all.scene.layers.len() {
            None
        } else {
            Some(load("twelve_layers.ron", Some(n))?)
        };
        let l = l.as_ref().unwrap_or(&all);
        for &sz in &SIZES {
            let mut per_method = [0.0f64; 2];
            for (m, method) in [RenderMethod::Cached, RenderMethod::Direct]
                .into_iter()
                .enumerate()
            {
                let mut settings = l.settings;
                settings.method = method;
                let mut t = Vec::new();
                for &f in &frames {
                    t.push(
                        render(&mut r, l, &l.path_camera(f, sz), sz, &settings, repeats)?.seconds,
                    );
                }
                per_method[m] = median(t);
            }
            eprintln!(
                "  {n} layer(s) at {}x{}: cached {:.1} ms, direct {:.1} ms",
                sz.0,
                sz.1,
                per_method[0] * 1e3,
                per_method[1] * 1e3
            );
            rows.push(Row {
                layers: n,
                drawn: l.drawn,
                size: sz,
                cached: per_method[0],
                direct: per_method[1],
            });
        }
    }

    let _ = writeln!(
        g.md,
        "\n## Figure 7: twelve layers, cached composite against direct\n\n\
         **Paper:** twelve layers, the original view and a side view; 0.30 s per frame with the\n\
         cached composite against 0.35 s layer by layer (100 runs).\n\n\
         **Here:** `assets/twelve_layers.ron` (the Motorcycle and eleven cut-outs) at {}x{}, the\n\
         original view (frame 0) and the side view (frame {side}, the path's farthest from it).",
        size.0, size.1
    );
    g.picture(
        &strip(&[original.picture, side_view.picture]),
        "fig7_twelve_layers.png",
        "Figure 7 analogue: twelve layers, original and side view",
    )?;
    let _ = writeln!(
        g.md,
        "Frame times (median over frames {frames:?} of the path, each the median of {repeats}\n\
         fresh renders) of `RenderMethod::Cached` against `RenderMethod::Direct`, the\n\
         environment built from the first N layers of the scene, the scene's other settings. In\n\
         the chart each pair of bars is one row of the table, in its order: cached blue, direct\n\
         orange, one grey line every 10 ms.",
    );
    g.picture(
        &bar_chart(&rows),
        "fig7_chart.png",
        "Figure 7 chart: cached (blue) against direct (orange) frame times",
    )?;
    let _ = writeln!(
        g.md,
        "| layers | size | cached | direct | direct / cached |\n|---|---|---|---|---|\n\
         | 12 (paper) | not given | 300 ms | 350 ms | 1.17 |"
    );
    for Row {
        layers: n,
        drawn: d,
        size: sz,
        cached: c,
        direct: di,
    } in &rows
    {
        let _ = writeln!(
            g.md,
            "| {n}{} | {}x{} | {:.1} ms | {:.1} ms | {:.2} |",
            if d != n {
                format!(" ({d} drawn)")
            } else {
                String::new()
            },
            sz.0,
            sz.1,
            c * 1e3,
            di * 1e3,
            if *c > 0.0 { di / c } else { f64::NAN }
        );
    }
    Ok(())
}

/// One measured configuration of Figure 7: median frame times in seconds.
pub(super) struct Row {
    /// Layers asked for (the first N of the scene).
    pub(super) layers: usize,
    /// Layers that loaded and were drawn.
    pub(super) drawn: usize,
    pub(super) size: (u32, u32),
    pub(super) cached: f64,
    pub(super) direct: f64,
}

/// Pairs of bars (cached, direct) for each row, heights proportional to the times, with a grey
/// line every 10 ms. Plain rectangles: the numbers are in the table beside it.
pub(super) fn bar_chart(rows: &[Row]) -> Picture {
    const W: u32 = 640;
    const H: u32 = 240;
    const MARGIN: u32 = 10;
    const CACHED: [u8; 4] = [31, 119, 180, 255];
    const DIRECT: [u8; 4] = [255, 127, 14, 255];
    let mut p = Picture::filled(W, H, [255; 4]);
    let max = rows
        .iter()
        .map(|r| r.cached.max(r.direct))
        .fold(0.0f64, f64::max)
        .max(1e-6);
    let plot_h = (H - 2 * MARGIN) as f64;
    let y_of = |s: f64| H - MARGIN - ((s / max) * plot_h).round() as u32;
    let mut ms = 0.010;
    while ms < max {
        let y = y_of(ms);
        p.rect(MARGIN, y, W - MARGIN, y + 1, [200, 200, 200, 255]);
        ms += 0.010;
    }
    let groups = rows.len().max(1) as u32;
    let slot = (W - 2 * MARGIN) / groups;
    let bar = (slot / 3).max(1);
    for (i, r) in rows.iter().enumerate() {
        let x = MARGIN + i as u32 * slot + slot / 6;
        p.rect(x, y_of(r.cached), x + bar, H - MARGIN, CACHED);
        p.rect(x + bar, y_of(r.direct), x + 2 * bar, H - MARGIN, DIRECT);
    }
    p.rect(
        MARGIN,
        H - MARGIN,
        W - MARGIN,
        H - MARGIN + 1,
        [0, 0, 0, 255],
    );
    p
}
