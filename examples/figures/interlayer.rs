//! Figure 4: the holes of a view, then forward against inverse mapping for the interlayer
//! holes.

use std::fmt::Write as _;

use super::*;

/// Figure 4: the holes, then forward against inverse mapping for the interlayer holes.
pub(super) fn figure4(g: &mut Gallery, repeats: usize) -> Result<(), Error> {
    eprintln!("figure 4: forward against inverse mapping (assets/multilayer.ron, 320x240)");
    const SIZE: (u32, u32) = (320, 240);
    let l = load("multilayer.ron", None)?;
    let mut r = EnvironmentRenderer::new();
    let mut forward = l.settings;
    forward.interlayer = InterlayerFill::Forward;
    // Completion off: what the interlayer fill leaves stays visible, as in the paper.
    forward.render.completion = false;
    let mut inverse = forward;
    inverse.interlayer = InterlayerFill::Inverse;
    let mut layers = forward;
    layers.interlayer = InterlayerFill::InverseLayers;

    // The frame of the path (eight evenly spaced candidates) that opens the most interlayer
    // holes shows the fills best.
    let count = l.scene.frame_count().max(1);
    let mut best = (0u32, 0usize);
    for k in 0..8u32.min(count) {
        let f = k * count / 8u32.min(count);
        r.invalidate();
        r.render(&l.env, &l.path_camera(f, SIZE), SIZE.0, SIZE.1, &forward)?;
        let n = r.stats().render.holes.pixels(HoleKind::Interlayer);
        if n > best.1 {
            best = (f, n);
        }
    }
    let frame = best.0;
    let camera = l.path_camera(frame, SIZE);
    let mut timed = |name: &str, settings: &ViewSettings| -> Result<Rendered, Error> {
        let v = render(&mut r, &l, &camera, SIZE, settings, repeats)?;
        eprintln!(
            "  frame {frame}: {name} {:.1} ms (interlayer {:.2} ms)",
            v.seconds * 1e3,
            v.times.interlayer.as_secs_f64() * 1e3
        );
        Ok(v)
    };
    let fwd = timed("forward", &forward)?;
    let inv = timed("inverse into the composite", &inverse)?;
    let own = timed("inverse into the layers' own views", &layers)?;
    let to_rgba4 = |p: &Picture| -> Vec<[u8; 4]> {
        p.rgba
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect()
    };
    let against_forward = |other: &Rendered| {
        if !fwd.interlayer_mask.iter().any(|&m| m) {
            return "no interlayer pixels".to_string();
        }
        match psnr(
            &to_rgba4(&fwd.picture),
            &to_rgba4(&other.picture),
            Some(&fwd.interlayer_mask),
        ) {
            Ok(p) if p.is_finite() => format!("{p:.1} dB"),
            Ok(_) => "identical".to_string(),
            Err(e) => format!("not computed ({e})"),
        }
    };
    let (agree_inv, agree_own) = (against_forward(&inv), against_forward(&own));
    // Where (d) departs from (b): interlayer pixels more than 40 levels apart in a channel.
    let is_far = |other: &Rendered, i: usize| {
        let (a, b) = (
            &fwd.picture.rgba[i * 4..i * 4 + 3],
            &other.picture.rgba[i * 4..i * 4 + 3],
        );
        fwd.interlayer_mask[i] && (0..3).any(|c| a[c].abs_diff(b[c]) > 40)
    };
    // Of (d)'s far pixels, those showing the same layer as (b), nearer.
    let same_nearer = (0..fwd.layer.len())
        .filter(|&i| is_far(&own, i) && own.layer[i] == fwd.layer[i] && own.depth[i] < fwd.depth[i])
        .count();
    let far_apart = |other: &Rendered| {
        let far = fwd
            .interlayer_mask
            .iter()
            .enumerate()
            .filter(|&(i, &m)| {
                let (a, b) = (
                    &fwd.picture.rgba[i * 4..i * 4 + 3],
                    &other.picture.rgba[i * 4..i * 4 + 3],
                );
                m && (0..3).any(|c| a[c].abs_diff(b[c]) > 40)
            })
            .count();
        (far, fwd.interlayer_mask.iter().filter(|&&m| m).count())
    };
    let (far_inv, far_own) = (far_apart(&inv), far_apart(&own));
    let stage = [&fwd, &inv, &own].map(|v| v.times.interlayer.as_secs_f64() * 1e3);
    let seconds = [&fwd, &inv, &own].map(|v| v.seconds);
    let _ = writeln!(
        g.md,
        "\n## Figure 4: interlayer holes, forward against inverse mapping\n\n\
         **Paper:** (a) the forward transfer of the cached composite into a new view, no hole\n\
         filling; (b) the interlayer holes filled by forward mapping of the layers' unexposed\n\
         pixels; (c) filled by inverse mapping (epipolar search), which blurs edges or offsets\n\
         texture and is slower: 0.9 frames/s against 2.5 frames/s for forward mapping at 320x240.\n\n\
         **Here:** `assets/multilayer.ron`, frame {frame} of its path (of eight evenly spaced\n\
         frames, the one with the most interlayer hole pixels: {}) at {}x{}. (a) The holes the\n\
         transfer left, before any filling: intralayer yellow, interlayer magenta, exterior blue,\n\
         covered pixels grey; (b) `ViewSettings::interlayer = InterlayerFill::Forward`;\n\
         (c) `InterlayerFill::Inverse`, the epipolar search in the layers' drawings into the\n\
         composite's reference views (the data (b) transfers, so (b) and (c) agree by\n\
         construction); (d) `InterlayerFill::InverseLayers`, the paper's inverse mapping: the\n\
         epipolar search in each layer's own views (its image and depth at its own resolution).\n\
         All with `RenderSettings::completion = false`, so that what the interlayer fill leaves\n\
         shows in the scene's background colour; otherwise the scene's settings.",
        best.1, SIZE.0, SIZE.1
    );
    g.picture(
        &grid(vec![fwd.holes, fwd.picture, inv.picture, own.picture], 2),
        "fig4_interlayer.png",
        "Figure 4 analogue: holes before filling, forward mapping, inverse mapping into the \
         composite, inverse mapping into the layers' own views",
    )?;
    let fps = |s: f64| if s > 0.0 { 1.0 / s } else { f64::INFINITY };
    let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
    let _ = writeln!(
        g.md,
        "| | paper | ours |\n|---|---|---|\n\
         | frames/s, forward mapping (b) | 2.5 | {:.1} |\n\
         | frames/s, inverse mapping into the composite (c) | | {:.1} |\n\
         | frames/s, inverse mapping into the layers (d) | 0.9 | {:.1} |\n\
         | forward / inverse frames/s | 2.8 | {:.2} (c), {:.2} (d) |\n\
         | interlayer stage: (b), (c), (d) | not given | {:.2}, {:.2}, {:.2} ms |\n\
         | PSNR of (c) against (b), interlayer pixels | not given | {agree_inv} |\n\
         | PSNR of (d) against (b), interlayer pixels | not given | {agree_own} |\n\
         | interlayer pixels more than 40 levels from (b) | | {} of {} (c), {} of {} (d) |\n\n\
         The PSNR rows measure how far the fills differ where the holes were, not which is\n\
         right: this scene has no exact render. (d) takes any sample of a layer's own views\n\
         that lands on the hole pixel, frontmost first, where (b) and (c) take only the samples\n\
         the composite hides. Of its {} pixels far from (b), {same_nearer} show the same layer\n\
         as (b) at a nearer depth: a sample of that layer's own view that the composite shows\n\
         elsewhere (forward mapping transfers only the hidden ones) and whose footprint,\n\
         stretched across a depth step, covers the hole pixel: the edge spreads into the\n\
         disocclusion, the edge blur the paper describes.\n\n\
         Against an exact render, on a ray-cast layered scene (a textured slanted plane and two\n\
         cut-out cards, both references ray-cast), the\n\
         test `inverse_mapping_into_the_layers_own_views_scores_within_a_db_of_the_forward_fill`\n\
         (`tests/pipeline/environment.rs`, `cargo test --release --test pipeline environment:: -- --nocapture`)\n\
         scores the disoccluded pixels of two views; it asserts (d) within 1 dB of (b).",
        fps(seconds[0]),
        fps(seconds[1]),
        fps(seconds[2]),
        ratio(fps(seconds[0]), fps(seconds[1])),
        ratio(fps(seconds[0]), fps(seconds[2])),
        stage[0],
        stage[1],
        stage[2],
        far_inv.0,
        far_inv.1,
        far_own.0,
        far_own.1,
        far_own.0,
    );
    Ok(())
}
