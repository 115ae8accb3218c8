//! The rasterizer against analytic answers, and glTF model layers: loading (real Khronos samples
//! from Debian's assimp-testmodels, files built here with known content, and assimp's
//! deliberately broken files), axes and winding, placement, masked rendering, and a model
//! rendered into a reference view and transferred to a new view compared with the model
//! rendered there directly.

// Pixel loops index several parallel buffers by one index, as in the library.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use bevy_layered_ibr::layer::model::{Model, ModelRenderer, Shading};
use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::placement::Placement;
use bevy_layered_ibr::raster::{
    AlphaMode, CullMode, DrawCall, Filter, RasterSettings, RasterVertex, Rasterizer, Texture, Wrap,
    encode_srgb8, srgb_decode_table,
};
use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
use bevy_layered_ibr::vision::*;
use glam::{DMat3, DQuat, DVec2, DVec3, Vec2, Vec3, Vec4};

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models")
}

fn vertex(p: [f32; 3], uv: [f32; 2]) -> RasterVertex {
    RasterVertex::new(Vec3::from_array(p), Vec2::from_array(uv), Vec4::ONE)
}

fn call<'a>(vertices: &'a [RasterVertex], indices: &'a [u32]) -> DrawCall<'a> {
    DrawCall {
        vertices,
        indices,
        texture: None,
        cull: CullMode::None,
        alpha: AlphaMode::Opaque,
    }
}

/// The ray through the centre of pixel `(x, y)` (camera frame, z = 1).
fn ray(k: &Intrinsics, x: u32, y: u32) -> DVec3 {
    k.inverse_matrix() * DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0)
}

// ---------------------------------------------------------------------------------------------
// Rasterizer: analytic cases.

/// A quad on the tilted plane `Z = 4 + 0.5 X`: every covered pixel's depth is where its ray
/// meets the plane, and the covered set is the projected quad.
#[test]
fn quad_depth_is_exact_at_every_covered_pixel() {
    let k = Intrinsics {
        focal: 70.0,
        aspect: 1.1,
        skew: 0.4,
        principal: DVec2::new(40.0, 30.0),
    };
    let plane_z = |x: f32| 4.0 + 0.5 * x;
    let corners = [[-1.5f32, -1.0], [1.5, -1.0], [1.5, 1.2], [-1.5, 1.2]];
    let verts: Vec<RasterVertex> = corners
        .iter()
        .map(|&[x, y]| vertex([x, y, plane_z(x)], [0.0, 0.0]))
        .collect();
    let mut frame = Frame::new(80, 60).unwrap();
    let stats = Rasterizer::new()
        .draw(
            &mut frame,
            &k,
            &[call(&verts, &[0, 1, 2, 0, 2, 3])],
            7,
            None,
            &RasterSettings::default(),
        )
        .unwrap();
    assert_eq!(stats.triangles, 2);
    let mut checked = 0;
    for y in 0..60 {
        for x in 0..80 {
            let d = ray(&k, x, y);
            // Z = 4 + 0.5 X with X = Z d.x: Z = 4 / (1 - 0.5 d.x).
            let z = 4.0 / (1.0 - 0.5 * d.x);
            let (px, py) = (z * d.x, z * d.y);
            let inside = px > -1.5 && px < 1.5 && py > -1.0 && py < 1.2;
            // A hundredth of a pixel of slack at the border (vertices snap to 1/256 px).
            let margin = 0.01 * z / k.focal;
            let clear = (px.abs() - 1.5).abs() > margin
                && (py + 1.0).abs() > margin
                && (py - 1.2).abs() > margin;
            let i = frame.index(x, y);
            if clear {
                assert_eq!(frame.is_covered(i), inside, "pixel ({x}, {y})");
            }
            if frame.is_covered(i) {
                assert_eq!(frame.layer[i], 7);
                let rel = (frame.depth[i] as f64 - z).abs() / z;
                assert!(
                    rel < 2e-5,
                    "pixel ({x}, {y}): depth {} vs {z}",
                    frame.depth[i]
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 1500, "{checked} pixels covered");
    assert_eq!(stats.fragments, checked);
}

/// A texture with a different colour in every texel, on a quad seen obliquely: each pixel shows
/// the texel its ray hits (perspective-correct coordinates), not the affine interpolation.
#[test]
fn texture_lookups_are_perspective_correct() {
    let (tw, th) = (16u32, 8u32);
    let texels: Vec<[u8; 4]> = (0..tw * th)
        .map(|i| [(i % tw * 16) as u8, (i / tw * 32) as u8, 200, 255])
        .collect();
    let tex = Texture::from_srgba8(tw, th, &texels)
        .unwrap()
        .with_sampler(Wrap::ClampToEdge, Wrap::ClampToEdge, Filter::Nearest)
        .with_mipmaps(false);
    // A floor-like quad receding from Z = 2 to Z = 10: strong perspective.
    let p = |u: f32, v: f32| [-2.0 + 4.0 * u, 1.0, 2.0 + 8.0 * v];
    let verts = [
        vertex(p(0.0, 0.0), [0.0, 0.0]),
        vertex(p(1.0, 0.0), [1.0, 0.0]),
        vertex(p(1.0, 1.0), [1.0, 1.0]),
        vertex(p(0.0, 1.0), [0.0, 1.0]),
    ];
    let k = Intrinsics::new(60.0, DVec2::new(48.0, 20.0));
    let mut frame = Frame::new(96, 64).unwrap();
    let mut c = call(&verts, &[0, 1, 2, 0, 2, 3]);
    c.texture = Some(&tex);
    Rasterizer::new()
        .draw(&mut frame, &k, &[c], 0, None, &RasterSettings::default())
        .unwrap();
    let (mut exact, mut affine_would_differ) = (0, 0);
    for y in 0..64 {
        for x in 0..96 {
            let i = frame.index(x, y);
            if !frame.is_covered(i) {
                continue;
            }
            // The ray meets the plane Y = 1 at t = 1 / d.y.
            let d = ray(&k, x, y);
            let hit = d / d.y;
            let (u, v) = ((hit.x + 2.0) / 4.0, (hit.z - 2.0) / 8.0);
            let (tu, tv) = (u * tw as f64, v * th as f64);
            // Skip samples within 2% of a texel border (rounding may go either way there).
            if (tu - tu.round()).abs() < 0.02 || (tv - tv.round()).abs() < 0.02 {
                continue;
            }
            let (ix, iy) = (
                (tu.floor() as u32).min(tw - 1),
                (tv.floor() as u32).min(th - 1),
            );
            let want = texels[(iy * tw + ix) as usize];
            assert_eq!(frame.color[i], want, "pixel ({x}, {y}) uv ({u:.3}, {v:.3})");
            exact += 1;
            // Screen-affine interpolation of v would put this pixel in another texel row.
            let y_near = k.focal * 1.0 / 2.0 + 20.0;
            let y_far = k.focal * 1.0 / 10.0 + 20.0;
            let v_affine = (y_near - (y as f64 + 0.5)) / (y_near - y_far);
            if (v_affine * th as f64).floor() as u32 != iy {
                affine_would_differ += 1;
            }
        }
    }
    assert!(exact > 1000, "{exact} pixels checked");
    assert!(affine_would_differ > 300, "{affine_would_differ}");
}

/// A one-texel checkerboard shrunk 4x: with mipmaps every pixel is the mean (linear 0.5, sRGB
/// 188), without them pixels alias to black or white.
#[test]
fn minified_textures_are_filtered_by_mip_levels() {
    let n = 64u32;
    let texels: Vec<[u8; 4]> = (0..n * n)
        .map(|i| {
            if (i % n + i / n).is_multiple_of(2) {
                [0, 0, 0, 255]
            } else {
                [255, 255, 255, 255]
            }
        })
        .collect();
    let tex = Texture::from_srgba8(n, n, &texels).unwrap();
    assert_eq!(tex.level_count(), 7);
    // 16x16 pixels on screen: f = 32, Z = 4, half-width 1 -> 8 px each side.
    let verts = [
        vertex([-1.0, -1.0, 4.0], [0.0, 0.0]),
        vertex([1.0, -1.0, 4.0], [1.0, 0.0]),
        vertex([1.0, 1.0, 4.0], [1.0, 1.0]),
        vertex([-1.0, 1.0, 4.0], [0.0, 1.0]),
    ];
    let k = Intrinsics::new(32.0, DVec2::new(16.0, 16.0));
    let render = |tex: &Texture| {
        let mut frame = Frame::new(32, 32).unwrap();
        let mut c = call(&verts, &[0, 1, 2, 0, 2, 3]);
        c.texture = Some(tex);
        Rasterizer::new()
            .draw(&mut frame, &k, &[c], 0, None, &RasterSettings::default())
            .unwrap();
        frame
    };
    let mipped = render(&tex);
    let aliased = render(
        &tex.clone()
            .with_sampler(Wrap::Repeat, Wrap::Repeat, Filter::Nearest)
            .with_mipmaps(false),
    );
    let (mut grey, mut extreme) = (0, 0);
    for i in 0..mipped.len() {
        if !mipped.is_covered(i) {
            continue;
        }
        assert!(
            (mipped.color[i][0] as i32 - 188).abs() <= 3,
            "{:?}",
            mipped.color[i]
        );
        grey += 1;
        let a = aliased.color[i][0];
        extreme += !(40..=215).contains(&a) as usize;
    }
    assert_eq!(grey, 256);
    assert!(extreme > 128, "{extreme} of 256 aliased pixels");
}

/// A floor triangle reaching behind the camera: it is clipped at the near plane, what remains
/// has the analytic depth, and no pixel is nearer than the plane.
#[test]
fn triangle_crossing_the_near_plane_is_clipped() {
    let k = Intrinsics::new(50.0, DVec2::new(40.0, 30.0));
    // On the plane Y = 1 (below the camera: y is down), from Z = -3 (behind) to Z = 8.
    let verts = [
        vertex([-3.0, 1.0, -3.0], [0.0, 0.0]),
        vertex([3.0, 1.0, -3.0], [0.0, 0.0]),
        vertex([0.0, 1.0, 8.0], [0.0, 0.0]),
    ];
    let near = 0.5f32;
    let mut frame = Frame::new(80, 60).unwrap();
    let stats = Rasterizer::new()
        .draw(
            &mut frame,
            &k,
            &[call(&verts, &[0, 1, 2])],
            1,
            None,
            &RasterSettings { near },
        )
        .unwrap();
    assert_eq!(stats.clipped, 1);
    let inside = |x: f64, z: f64| {
        // Edges of the XZ triangle (-3,-3), (3,-3), (0,8).
        let e = |ax: f64, az: f64, bx: f64, bz: f64| (bx - ax) * (z - az) - (bz - az) * (x - ax);
        let (a, b, c) = (
            e(-3.0, -3.0, 3.0, -3.0),
            e(3.0, -3.0, 0.0, 8.0),
            e(0.0, 8.0, -3.0, -3.0),
        );
        let m = a.min(b).min(c);
        (m, a.max(b).max(c))
    };
    let mut covered = 0;
    for y in 0..60 {
        for x in 0..80 {
            let i = frame.index(x, y);
            let d = ray(&k, x, y);
            let want = if d.y > 0.0 {
                let hit = d / d.y;
                let (m, _) = inside(hit.x, hit.z);
                Some((hit.z, m))
            } else {
                None
            };
            match want {
                // Well inside the triangle and beyond the near plane (with slack at both).
                Some((z, m)) if m > 0.2 && z > near as f64 * 1.02 => {
                    assert!(frame.is_covered(i), "pixel ({x}, {y}) at Z {z}");
                    let rel = (frame.depth[i] as f64 - z).abs() / z;
                    assert!(rel < 1e-4, "({x}, {y}): {} vs {z}", frame.depth[i]);
                }
                Some((z, m)) if m < -0.2 || z < near as f64 * 0.98 => {
                    assert!(!frame.is_covered(i), "pixel ({x}, {y}) at Z {z}");
                }
                None => assert!(!frame.is_covered(i), "pixel ({x}, {y}) above the horizon"),
                _ => {}
            }
            if frame.is_covered(i) {
                assert!(frame.depth[i] >= near * 0.999, "{}", frame.depth[i]);
                covered += 1;
            }
        }
    }
    // The bottom rows (nearest floor) are the clipped part: Z = near at y = cy + f / near.
    assert!(covered > 1000, "{covered}");
    let last_row = (30.0 + 50.0 / near as f64) as u32;
    assert!(
        last_row >= 60,
        "the clipped floor reaches the bottom of the image"
    );
}

/// Triangles entirely behind the camera or beside the image are rejected before setup.
#[test]
fn triangles_behind_or_far_outside_are_rejected() {
    let k = Intrinsics::new(50.0, DVec2::new(20.0, 20.0));
    let verts = [
        vertex([0.0, 0.0, -1.0], [0.0, 0.0]),
        vertex([1.0, 0.0, -1.0], [0.0, 0.0]),
        vertex([0.0, 1.0, -2.0], [0.0, 0.0]),
        vertex([100.0, 0.0, 1.0], [0.0, 0.0]),
        vertex([101.0, 0.0, 1.0], [0.0, 0.0]),
        vertex([100.0, 1.0, 1.0], [0.0, 0.0]),
        vertex([f32::NAN, 0.0, 1.0], [0.0, 0.0]),
    ];
    let mut frame = Frame::new(40, 40).unwrap();
    let stats = Rasterizer::new()
        .draw(
            &mut frame,
            &k,
            &[call(&verts, &[0, 1, 2, 3, 4, 5, 6, 6, 6])],
            1,
            None,
            &RasterSettings::default(),
        )
        .unwrap();
    assert_eq!(stats.rejected, 3);
    assert_eq!(frame.covered_count(), 0);
}

/// Counts, per pixel, how many of the triangles (each drawn alone) cover it.
fn coverage_counts(
    verts: &[RasterVertex],
    tris: &[[u32; 3]],
    k: &Intrinsics,
    w: u32,
    h: u32,
) -> Vec<u32> {
    let mut counts = vec![0u32; (w * h) as usize];
    let mut r = Rasterizer::new();
    for t in tris {
        let mut frame = Frame::new(w, h).unwrap();
        r.draw(
            &mut frame,
            k,
            &[call(verts, t)],
            0,
            None,
            &RasterSettings::default(),
        )
        .unwrap();
        for (c, &l) in counts.iter_mut().zip(&frame.layer) {
            *c += (l != NO_LAYER) as u32;
        }
    }
    counts
}

/// A fan whose spokes run through pixel centres (horizontal, vertical, diagonal and others),
/// with mixed windings: every pixel centre inside the polygon is covered by exactly one
/// triangle, even those exactly on a shared edge.
#[test]
fn adjacent_triangles_of_a_fan_cover_each_pixel_exactly_once() {
    // f = 32, principal (32, 32), Z = 2: pixel u maps to X = (u - 32) / 16, exact in binary.
    let k = Intrinsics::new(32.0, DVec2::new(32.0, 32.0));
    let at = |u: f32, v: f32| vertex([(u - 32.0) / 16.0, (v - 32.0) / 16.0, 2.0], [0.0, 0.0]);
    let centre = (32.5f32, 32.5f32);
    let rim: Vec<(f32, f32)> = vec![
        (56.5, 32.5),
        (54.5, 44.5),
        (48.5, 48.5),
        (40.5, 56.5),
        (32.5, 58.5),
        (21.5, 54.5),
        (12.5, 52.5),
        (8.5, 32.5),
        (10.5, 20.5),
        (16.5, 16.5),
        (32.5, 6.5),
        (44.0, 9.25),
        (52.5, 12.5),
    ];
    let mut verts = vec![at(centre.0, centre.1)];
    verts.extend(rim.iter().map(|&(u, v)| at(u, v)));
    let n = rim.len() as u32;
    let tris: Vec<[u32; 3]> = (0..n)
        .map(|i| {
            let (a, b) = (1 + i, 1 + (i + 1) % n);
            // Alternate windings: the fill rule must not depend on the submitted order.
            if i.is_multiple_of(2) {
                [0, a, b]
            } else {
                [0, b, a]
            }
        })
        .collect();
    let counts = coverage_counts(&verts, &tris, &k, 64, 64);
    assert!(counts.iter().all(|&c| c <= 1), "a pixel is covered twice");
    // Every pixel centre strictly inside the (star-shaped around the centre) polygon is covered.
    let inside_polygon = |x: f64, y: f64| {
        (0..rim.len()).all(|i| {
            let (a, b) = (rim[i], rim[(i + 1) % rim.len()]);
            let (a, b) = ((a.0 as f64, a.1 as f64), (b.0 as f64, b.1 as f64));
            // Rim is clockwise on screen (y down): inside is the positive side.
            let e = (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
            let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
            e / len > 0.01
        })
    };
    let mut on_spokes = 0;
    for y in 0..64u32 {
        for x in 0..64u32 {
            let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
            if inside_polygon(px, py) {
                assert_eq!(
                    counts[(y * 64 + x) as usize],
                    1,
                    "pixel ({x}, {y}) is a crack"
                );
                if py == 32.5 || px == 32.5 || (px - 32.5).abs() == (py - 32.5).abs() {
                    on_spokes += 1;
                }
            }
        }
    }
    assert!(
        on_spokes > 60,
        "{on_spokes} pixel centres lie exactly on shared edges"
    );
}

/// Two triangles sharing a long diagonal edge at sub-pixel positions: no pixel twice, none
/// missed, for many random-ish placements.
#[test]
fn shared_edges_at_arbitrary_positions_have_no_cracks_or_overlaps() {
    let k = Intrinsics::new(40.0, DVec2::new(24.0, 24.0));
    for s in 0..40 {
        let f = s as f32;
        let jitter = |a: f32| (a * 12.9898 + f * 78.233).sin() * 0.5;
        let q = [
            (4.0 + jitter(1.0) * 6.0, 5.0 + jitter(2.0) * 4.0),
            (44.0 + jitter(3.0) * 3.0, 3.0 + jitter(4.0) * 5.0),
            (42.0 + jitter(5.0) * 5.0, 44.0 + jitter(6.0) * 3.0),
            (6.0 + jitter(7.0) * 4.0, 40.0 + jitter(8.0) * 6.0),
        ];
        let z = [2.0f32, 3.0, 2.5, 4.0];
        let verts: Vec<RasterVertex> = q
            .iter()
            .zip(z)
            .map(|(&(u, v), z)| vertex([(u - 24.0) / 40.0 * z, (v - 24.0) / 40.0 * z, z], [0.0; 2]))
            .collect();
        let counts = coverage_counts(&verts, &[[0, 1, 2], [0, 2, 3]], &k, 48, 48);
        assert!(counts.iter().all(|&c| c <= 1), "placement {s}: overlap");
        // The quad is convex: its interior pixels are all covered.
        let mut frame = Frame::new(48, 48).unwrap();
        Rasterizer::new()
            .draw(
                &mut frame,
                &k,
                &[call(&verts, &[0, 1, 2, 0, 2, 3])],
                0,
                None,
                &RasterSettings::default(),
            )
            .unwrap();
        for (i, &c) in counts.iter().enumerate() {
            assert_eq!(c == 1, frame.is_covered(i), "placement {s}, pixel {i}");
        }
        let centre = frame.index(24, 24);
        assert!(
            frame.is_covered(centre),
            "placement {s}: crack at the diagonal"
        );
    }
}

#[test]
fn nearest_surface_wins_in_either_order_and_masks_limit_writes() {
    let k = Intrinsics::new(30.0, DVec2::new(16.0, 16.0));
    let quad = |z: f32, c: Vec4| {
        [(-1.0f32, -1.0f32), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .map(|(x, y)| RasterVertex::new(Vec3::new(x * z * 0.4, y * z * 0.4, z), Vec2::ZERO, c))
    };
    let near = quad(3.0, Vec4::new(1.0, 0.0, 0.0, 1.0));
    let far = quad(5.0, Vec4::new(0.0, 1.0, 0.0, 1.0));
    let idx = [0u32, 1, 2, 0, 2, 3];
    let render = |first: &[RasterVertex], second: &[RasterVertex], mask: Option<&[bool]>| {
        let mut f = Frame::new(32, 32).unwrap();
        let mut r = Rasterizer::new();
        for v in [first, second] {
            r.draw(
                &mut f,
                &k,
                &[call(v, &idx)],
                2,
                mask,
                &RasterSettings::default(),
            )
            .unwrap();
        }
        f
    };
    let a = render(&near, &far, None);
    let b = render(&far, &near, None);
    assert_eq!(a, b);
    assert_eq!(a.color[a.index(16, 16)], [255, 0, 0, 255]);
    assert!((a.depth[a.index(16, 16)] - 3.0).abs() < 1e-5);
    let mask: Vec<bool> = (0..32 * 32).map(|i| (i / 32) % 3 == 0).collect();
    let m = render(&far, &near, Some(&mask));
    for i in 0..m.len() {
        if mask[i] {
            assert_eq!(m.color[i], a.color[i]);
            assert_eq!(m.depth[i], a.depth[i]);
        } else {
            assert!(!m.is_covered(i));
        }
    }
}

#[test]
fn back_faces_are_culled_only_when_asked() {
    let k = Intrinsics::new(30.0, DVec2::new(16.0, 16.0));
    // Counter-clockwise as seen from the camera (the origin) when listed 0, 1, 2: on screen (y
    // down) (-1,-1) -> (-1, 1) -> (1, -1) is counter-clockwise.
    let verts = [
        vertex([-1.0, -1.0, 4.0], [0.0; 2]),
        vertex([-1.0, 1.0, 4.0], [0.0; 2]),
        vertex([1.0, -1.0, 4.0], [0.0; 2]),
    ];
    let draw = |indices: &[u32], cull: CullMode| {
        let mut f = Frame::new(32, 32).unwrap();
        let mut c = call(&verts, indices);
        c.cull = cull;
        Rasterizer::new()
            .draw(&mut f, &k, &[c], 0, None, &RasterSettings::default())
            .unwrap()
    };
    let front = draw(&[0, 1, 2], CullMode::Back);
    assert_eq!((front.culled, front.fragments > 0), (0, true));
    let back = draw(&[0, 2, 1], CullMode::Back);
    assert_eq!((back.culled, back.fragments), (1, 0));
    let both = draw(&[0, 2, 1], CullMode::None);
    assert_eq!(both.fragments, front.fragments);
}

#[test]
fn bad_draw_calls_are_errors() {
    let k = Intrinsics::new(30.0, DVec2::new(16.0, 16.0));
    let verts = [vertex([0.0, 0.0, 1.0], [0.0; 2]); 3];
    let mut f = Frame::new(8, 8).unwrap();
    let mut r = Rasterizer::new();
    let s = RasterSettings::default();
    assert!(
        r.draw(&mut f, &k, &[call(&verts, &[0, 1, 3])], 0, None, &s)
            .is_err()
    );
    assert!(
        r.draw(&mut f, &k, &[call(&verts, &[0, 1])], 0, None, &s)
            .is_err()
    );
    assert!(
        r.draw(&mut f, &k, &[call(&verts, &[0, 1, 2])], NO_LAYER, None, &s)
            .is_err()
    );
    assert!(r.draw(&mut f, &k, &[], 0, Some(&[true; 3]), &s).is_err());
    let bad_near = RasterSettings { near: f32::NAN };
    assert!(r.draw(&mut f, &k, &[], 0, None, &bad_near).is_err());
    let mut bad_k = k;
    bad_k.focal = -1.0;
    assert!(r.draw(&mut f, &bad_k, &[], 0, None, &s).is_err());
}

#[test]
fn texture_sampling_wraps_and_filters() {
    let px = [[0u8, 0, 0, 255], [255, 255, 255, 255]];
    let t = Texture::from_srgba8(2, 1, &px).unwrap();
    let lin = |v: u8| srgb_decode_table()[v as usize];
    // Bilinear halfway between the two texel centres (u = 0.5) is the mean of the linear values.
    let mid = t.sample(Vec2::new(0.5, 0.5));
    assert!((mid.x - 0.5 * (lin(0) + lin(255))).abs() < 1e-6);
    // Repeat: u = 1.25 is u = 0.25, the centre of texel 0.
    assert!((t.sample(Vec2::new(1.25, 0.5)).x - 0.0).abs() < 1e-6);
    let clamp = t
        .clone()
        .with_sampler(Wrap::ClampToEdge, Wrap::ClampToEdge, Filter::Linear);
    assert!((clamp.sample(Vec2::new(7.0, 0.5)).x - 1.0).abs() < 1e-6);
    let nearest = t.with_sampler(Wrap::MirroredRepeat, Wrap::Repeat, Filter::Nearest);
    assert_eq!(nearest.sample(Vec2::new(1.25, 0.0)).x, 1.0);
    assert_eq!(nearest.sample(Vec2::new(f32::NAN, 0.0)).x, 0.0);
    assert_eq!(encode_srgb8(lin(77)), 77);
}

// ---------------------------------------------------------------------------------------------
// glTF files built here, with known content.

fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                out.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

fn png_bytes(w: u32, h: u32, px: &[[u8; 4]]) -> Vec<u8> {
    let raw: Vec<u8> = px.iter().flatten().copied().collect();
    let img = image::RgbaImage::from_raw(w, h, raw).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// A glTF with one quad: positions, uvs, one node with the given TRS, a textured material.
fn quad_gltf(
    positions: [[f32; 3]; 4],
    node: &str,
    double_sided: bool,
    texture_png: &[u8],
) -> String {
    let mut bin = Vec::new();
    for p in positions {
        for v in p {
            bin.extend_from_slice(&v.to_le_bytes());
        }
    }
    for uv in [[0.0f32, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]] {
        for v in uv {
            bin.extend_from_slice(&v.to_le_bytes());
        }
    }
    for i in [0u16, 3, 2, 0, 2, 1] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    // JSON has no infinity: bounds are clamped (the binary data keeps the real values).
    let c = |v: f32| v.clamp(-1e30, 1e30);
    let (lo, hi) = positions
        .iter()
        .fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), p| {
            (
                [lo[0].min(c(p[0])), lo[1].min(c(p[1])), lo[2].min(c(p[2]))],
                [hi[0].max(c(p[0])), hi[1].max(c(p[1])), hi[2].max(c(p[2]))],
            )
        });
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
        "nodes":[{node}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"TEXCOORD_0":1}},"indices":2,"material":0}}]}}],
        "materials":[{{"doubleSided":{double_sided},"pbrMetallicRoughness":{{"baseColorTexture":{{"index":0}}}}}}],
        "textures":[{{"source":0,"sampler":0}}],
        "samplers":[{{"magFilter":9728,"wrapS":33071,"wrapT":33071}}],
        "images":[{{"uri":"data:image/png;base64,{png}"}}],
        "accessors":[
          {{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3","min":[{},{},{}],"max":[{},{},{}]}},
          {{"bufferView":1,"componentType":5126,"count":4,"type":"VEC2"}},
          {{"bufferView":2,"componentType":5123,"count":6,"type":"SCALAR"}}],
        "bufferViews":[
          {{"buffer":0,"byteOffset":0,"byteLength":48}},
          {{"buffer":0,"byteOffset":48,"byteLength":32}},
          {{"buffer":0,"byteOffset":80,"byteLength":12}}],
        "buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{data}"}}]}}"#,
        lo[0],
        lo[1],
        lo[2],
        hi[0],
        hi[1],
        hi[2],
        bin.len(),
        png = base64(texture_png),
        data = base64(&bin),
    )
}

/// Unlit-looking render: ambient 1, no directional light, so colours are the texture's.
fn flat(mut m: Model) -> Model {
    m.shading = Shading {
        ambient: 1.0,
        diffuse: 0.0,
        ..Shading::default()
    };
    m
}

/// A 2x2 texture: red, green / blue, white (top row first).
fn quadrant_png() -> Vec<u8> {
    png_bytes(
        2,
        2,
        &[
            [255, 0, 0, 255],
            [0, 255, 0, 255],
            [0, 0, 255, 255],
            [255, 255, 255, 255],
        ],
    )
}

/// glTF is y up, -Z forward: a quad facing +Z (counter-clockwise seen from +Z), its texture's
/// first row at the top, seen by a Bevy-style camera on +Z looking down -Z, appears upright,
/// unmirrored and front-facing.
#[test]
fn gltf_axes_winding_and_texture_rows_match_a_bevy_camera() {
    // Corners listed top-left, top-right, bottom-right, bottom-left in glTF axes; uv (0, 0) is
    // the top-left. Indices 0,3,2 and 0,2,1 are counter-clockwise seen from +Z.
    let pos = [
        [-1.0, 1.0, 0.0],
        [1.0, 1.0, 0.0],
        [1.0, -1.0, 0.0],
        [-1.0, -1.0, 0.0],
    ];
    let json = quad_gltf(pos, r#"{"mesh":0}"#, false, &quadrant_png());
    let model =
        flat(Model::from_slice(json.as_bytes(), Path::new("."), Path::new("quad.gltf")).unwrap());
    // The Bevy camera at (0, 0, 3) with the identity rotation, in the vision axes of the world
    // (BEVY_TO_VISION): centre (0, 0, -3), looking along +Z.
    let camera = Camera::new(
        Intrinsics::new(40.0, DVec2::new(32.0, 32.0)),
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.0, 0.0, -3.0)),
    );
    let mut frame = Frame::new(64, 64).unwrap();
    let stats = model
        .render(&camera, &Placement::IDENTITY, 64, 64, 1, &mut frame)
        .unwrap();
    assert_eq!(stats.culled, 0, "the front face was culled");
    let at = |x, y| frame.color[frame.index(x, y)];
    assert_eq!(at(26, 26), [255, 0, 0, 255], "top left");
    assert_eq!(at(38, 26), [0, 255, 0, 255], "top right");
    assert_eq!(at(26, 38), [0, 0, 255, 255], "bottom left");
    assert_eq!(at(38, 38), [255, 255, 255, 255], "bottom right");
    assert!((frame.depth[frame.index(32, 32)] - 3.0).abs() < 1e-5);
    // Seen from behind (-Z), the single-sided quad disappears; double-sided, it is mirrored.
    let behind = Camera::new(
        camera.intrinsics,
        Pose::from_center(
            DMat3::from_rotation_y(std::f64::consts::PI),
            DVec3::new(0.0, 0.0, 3.0),
        ),
    );
    let s = model
        .render(&behind, &Placement::IDENTITY, 64, 64, 1, &mut frame)
        .unwrap();
    assert_eq!((s.culled, frame.covered_count()), (2, 0));
    let json2 = quad_gltf(pos, r#"{"mesh":0}"#, true, &quadrant_png());
    let two =
        flat(Model::from_slice(json2.as_bytes(), Path::new("."), Path::new("q.gltf")).unwrap());
    two.render(&behind, &Placement::IDENTITY, 64, 64, 1, &mut frame)
        .unwrap();
    assert_eq!(frame.color[frame.index(26, 26)], [0, 255, 0, 255]);
}

/// Node transforms (translation, rotation, scale, and a mirroring scale that flips the winding)
/// move the quad where their product says, and a mirrored node is still front-facing.
#[test]
fn node_transforms_are_applied_and_mirroring_keeps_front_faces() {
    let pos = [
        [-1.0, 1.0, 0.0],
        [1.0, 1.0, 0.0],
        [1.0, -1.0, 0.0],
        [-1.0, -1.0, 0.0],
    ];
    let camera = Camera::new(
        Intrinsics::new(40.0, DVec2::new(32.0, 32.0)),
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.0, 0.0, -6.0)),
    );
    // Parent: translate by (1, 0.5, -1) (glTF axes); child: scale 0.5.
    let nodes = r#"{"translation":[1.0,0.5,-1.0],"children":[1]},{"mesh":0,"scale":[0.5,0.5,0.5]}"#;
    let json = quad_gltf(pos, nodes, false, &quadrant_png());
    let model =
        flat(Model::from_slice(json.as_bytes(), Path::new("."), Path::new("n.gltf")).unwrap());
    let (lo, hi) = model.bounds();
    // glTF (x, y, z) -> vision (x, -y, -z): x in [0.5, 1.5], y in [-1, 0], z = 1.
    assert!((lo - DVec3::new(0.5, -1.0, 1.0)).length() < 1e-6, "{lo}");
    assert!((hi - DVec3::new(1.5, 0.0, 1.0)).length() < 1e-6, "{hi}");
    let mut frame = Frame::new(64, 64).unwrap();
    model
        .render(&camera, &Placement::IDENTITY, 64, 64, 1, &mut frame)
        .unwrap();
    // Centre of the quad: vision (1, -0.5, 1), depth 7: pixel (32 + 40/7, 32 - 20/7).
    let (x, y) = ((32.0 + 40.0 / 7.0) as u32, (32.0 - 20.0 / 7.0) as u32);
    assert!(frame.is_covered(frame.index(x, y)));
    assert!((frame.depth[frame.index(x, y)] - 7.0).abs() < 1e-4);
    // Mirror x: the texture flips left-right, the face stays visible.
    let mirrored = r#"{"mesh":0,"scale":[-1.0,1.0,1.0]}"#;
    let jm = quad_gltf(pos, mirrored, false, &quadrant_png());
    let mm = flat(Model::from_slice(jm.as_bytes(), Path::new("."), Path::new("m.gltf")).unwrap());
    let s = mm
        .render(&camera, &Placement::IDENTITY, 64, 64, 1, &mut frame)
        .unwrap();
    assert_eq!(s.culled, 0);
    assert_eq!(
        frame.color[frame.index(28, 29)],
        [0, 255, 0, 255],
        "mirrored top left"
    );
}

#[test]
fn non_finite_positions_are_errors_naming_the_file() {
    let pos = [
        [-1.0, 1.0, 0.0],
        [f32::INFINITY, 1.0, 0.0],
        [1.0, -1.0, 0.0],
        [-1.0, -1.0, 0.0],
    ];
    let json = quad_gltf(pos, r#"{"mesh":0}"#, false, &quadrant_png());
    match Model::from_slice(json.as_bytes(), Path::new("."), Path::new("inf.gltf")) {
        Err(IbrError::NonFinite(m)) => {
            assert!(m.contains("inf.gltf") && m.contains("POSITION 1"), "{m}")
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("an infinite position was accepted"),
    }
}

// ---------------------------------------------------------------------------------------------
// Real models.

#[test]
fn box_textured_reads_the_same_as_gltf_glb_and_embedded() {
    let camera = Camera::new(
        Intrinsics::from_fov(0.9, 96, 72),
        Pose::look_at(DVec3::new(1.2, -1.0, -2.0), DVec3::ZERO, DVec3::Y).unwrap(),
    );
    let render = |p: PathBuf| {
        let m = Model::load(&p).unwrap();
        assert_eq!(
            (m.triangle_count(), m.texture_count()),
            (12, 1),
            "{}",
            p.display()
        );
        let mut f = Frame::new(96, 72).unwrap();
        m.render(&camera, &Placement::IDENTITY, 96, 72, 3, &mut f)
            .unwrap();
        f
    };
    let a = render(models().join("BoxTextured/BoxTextured.gltf"));
    let b = render(models().join("BoxTextured.glb"));
    let c = render(models().join("BoxTexturedEmbedded.gltf"));
    // The binary and embedded files are the same model with the same sampler.
    assert!(b == c, "the .glb and the embedded .gltf render differently");
    // The .gltf's sampler clamps and mirrors where the others repeat: same geometry, other
    // texels where the coordinates leave [0, 1].
    assert!(a.layer == b.layer && a.depth == b.depth);
    // Three faces of the cube are visible from a corner, and they are textured (many colours).
    let mut colours: Vec<[u8; 4]> = a
        .color
        .iter()
        .zip(&a.layer)
        .filter(|(_, l)| **l == 3)
        .map(|(c, _)| *c)
        .collect();
    assert!(colours.len() > 1500, "{}", colours.len());
    colours.sort();
    colours.dedup();
    assert!(colours.len() > 50, "{} colours", colours.len());
}

#[test]
fn engine_and_molecule_load_with_their_geometry() {
    let engine = Model::load(models().join("2CylinderEngine.glb")).unwrap();
    // About 56k distinct vertices; meshes used by several nodes are baked once per node here.
    assert_eq!(engine.triangle_count(), 121_496);
    assert!(engine.vertex_count() > 56_000);
    let mol = Model::load(models().join("caffeine.glb")).unwrap();
    // Caffeine: 24 atoms and 25 bonds (4 double) -> 24 spheres + 2 * (21 + 2 * 4) half-cylinders.
    assert_eq!(mol.primitive_count(), 24 + 2 * (21 + 2 * 4));
    let (c, r) = mol.bounding_sphere();
    assert!(c.length() < 1.0 && r > 3.0 && r < 6.0, "{c} {r}");
}

/// assimp's broken files: every one is an error (or, where the file is usable, a model), never a
/// panic, and errors name the file.
#[test]
fn malformed_gltf_files_give_errors_not_panics() {
    let dir = models().join("malformed");
    let must_fail = [
        "BoxWithInfinites.glb",
        "IncorrectVertexArrays/Cube.gltf",
        "IndexOutOfRange/IndexOutOfRange.gltf",
        "IndexOutOfRange/AllIndicesOutOfRange.gltf",
        "MissingBin/BoxTextured.gltf",
        "RecursiveNodes/RecursiveNodes.gltf",
        "SchemaFailures/sceneWrongType.gltf",
        "TestNoRootNode/NoScene.gltf",
        "TestNoRootNode/SceneWithoutNodes.gltf",
        "wrongTypes/badArray.gltf",
        "wrongTypes/badNumber.gltf",
        "wrongTypes/badObject.gltf",
        "wrongTypes/badString.gltf",
        "wrongTypes/badUint.gltf",
    ];
    for f in must_fail {
        let path = dir.join(f);
        let result = std::panic::catch_unwind(|| Model::load(&path));
        let Ok(result) = result else {
            panic!("{f} panicked");
        };
        let err = result.err().unwrap_or_else(|| panic!("{f} loaded"));
        let msg = err.to_string();
        let name = Path::new(f).file_name().unwrap().to_str().unwrap();
        let missing_bin = f.starts_with("MissingBin");
        assert!(
            msg.contains(name) || (missing_bin && msg.contains("BoxTextured0.bin")),
            "{f}: {msg}"
        );
    }
    let index = Model::load(dir.join("IndexOutOfRange/IndexOutOfRange.gltf")).unwrap_err();
    assert!(
        index
            .to_string()
            .contains("index 255 out of range (24 vertices)"),
        "{index}"
    );
    let cycle = Model::load(dir.join("RecursiveNodes/RecursiveNodes.gltf")).unwrap_err();
    assert!(cycle.to_string().contains("cycle"), "{cycle}");
    // Usable despite their flaws: zero and non-unit normals (repaired), a texture coordinate
    // set the primitive lacks (drawn untextured, with a warning), an optional extension of the
    // wrong type (ignored).
    let normals = Model::load(dir.join("BoxBadNormals.glb")).unwrap();
    assert_eq!(normals.triangle_count(), 12);
    let texcoord = Model::load(dir.join("texcoord_crash.gltf")).unwrap();
    assert!(
        texcoord.warnings().iter().any(|w| w.contains("TEXCOORD_0")),
        "{:?}",
        texcoord.warnings()
    );
    Model::load(dir.join("wrongTypes/badExtension.gltf")).unwrap();
}

/// Truncated and corrupted copies of real files: errors, never panics.
#[test]
fn corrupted_bytes_never_panic() {
    for file in [
        "BoxTextured.glb",
        "2CylinderEngine.glb",
        "BoxTexturedEmbedded.gltf",
    ] {
        let bytes = std::fs::read(models().join(file)).unwrap();
        let n = bytes.len();
        let mut cases: Vec<Vec<u8>> = [0, 4, 11, 12, 19, 20, 100, n / 3, n / 2, n - 1]
            .iter()
            .filter(|&&k| k < n)
            .map(|&k| bytes[..k].to_vec())
            .collect();
        let mut state = 0x2545_f491_u32;
        for _ in 0..60 {
            let mut b = bytes.clone();
            for _ in 0..8 {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                let i = state as usize % n;
                b[i] = b[i].wrapping_add((state >> 24) as u8 | 1);
            }
            cases.push(b);
        }
        for (c, b) in cases.iter().enumerate() {
            let r = std::panic::catch_unwind(|| {
                Model::from_slice(b, &models(), Path::new(file)).map(|m| {
                    // Whatever loads must render without panicking too.
                    let cam = Camera::new(
                        Intrinsics::from_fov(1.0, 32, 24),
                        Pose::look_at(DVec3::new(0.0, -1.0, -4.0), DVec3::ZERO, DVec3::Y).unwrap(),
                    );
                    let mut f = Frame::new(32, 24).unwrap();
                    let _ = m.render(&cam, &Placement::IDENTITY, 32, 24, 1, &mut f);
                })
            });
            assert!(r.is_ok(), "{file} case {c} panicked");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Placement, masks, and transfer of a rendered reference view.

/// Rendering the placed model from camera C1 is rendering the unplaced model from the camera
/// C0 with `place_camera(C0) = C1`, with depths scaled by the placement's scale.
#[test]
fn placement_is_a_similarity_of_the_model() {
    let model = flat(Model::load(models().join("BoxTextured.glb")).unwrap());
    let c0 = Camera::new(
        Intrinsics::from_fov(0.9, 80, 60),
        Pose::look_at(DVec3::new(1.0, -1.2, -2.2), DVec3::ZERO, DVec3::Y).unwrap(),
    );
    let p = Placement::new(
        DQuat::from_euler(glam::EulerRot::YXZ, 0.7, -0.3, 0.2),
        DVec3::new(0.5, -0.2, 3.0),
        1.8,
    );
    let c1 = p.place_camera(&c0);
    let mut a = Frame::new(80, 60).unwrap();
    let mut b = Frame::new(80, 60).unwrap();
    model
        .render(&c0, &Placement::IDENTITY, 80, 60, 1, &mut a)
        .unwrap();
    model.render(&c1, &p, 80, 60, 1, &mut b).unwrap();
    let mut differ = 0;
    for i in 0..a.len() {
        if a.is_covered(i) && b.is_covered(i) {
            let rel = (b.depth[i] / (1.8 * a.depth[i]) - 1.0).abs();
            assert!(rel < 1e-4, "pixel {i}: {} vs {}", b.depth[i], a.depth[i]);
        }
        differ += (a.is_covered(i) != b.is_covered(i)) as usize;
    }
    // Float rounding of the composed transform may move a border pixel or two.
    assert!(differ < 8, "{differ} pixels differ in coverage");
    let p = psnr(
        &a.color,
        &b.color,
        Some(
            &a.layer
                .iter()
                .zip(&b.layer)
                .map(|(x, y)| *x != NO_LAYER && *y != NO_LAYER)
                .collect::<Vec<_>>(),
        ),
    )
    .unwrap();
    assert!(p > 45.0, "{p} dB");
}

/// Interlayer filling "rasterizes the model at those pixels only": a masked render is the full
/// render on the masked pixels, depth-tested against what the frame already holds.
#[test]
fn masked_render_fills_only_masked_pixels_and_respects_depth() {
    let model = Model::load(models().join("caffeine.glb")).unwrap();
    let placement = Placement::new(DQuat::IDENTITY, DVec3::new(0.0, 0.0, 12.0), 1.0);
    let camera = Camera::new(Intrinsics::from_fov(0.8, 120, 90), Pose::IDENTITY);
    let mut full = Frame::new(120, 90).unwrap();
    model
        .render(&camera, &placement, 120, 90, 4, &mut full)
        .unwrap();
    assert!(full.covered_count() > 1500);
    // The frame to fill: a wall at depth 12 everywhere (layer 9), except for the "holes".
    let mut frame = Frame::new(120, 90).unwrap();
    let hole: Vec<bool> = (0..frame.len())
        .map(|i| (i % 120 / 10 + i / 120 / 10).is_multiple_of(2))
        .collect();
    for i in 0..frame.len() {
        if !hole[i] || i % 7 == 0 {
            frame.color[i] = [9, 9, 9, 255];
            frame.depth[i] = 12.0;
            frame.layer[i] = 9;
        }
    }
    let before = frame.clone();
    let mut renderer = ModelRenderer::new();
    let stats = renderer
        .render_masked(&model, &camera, &placement, 4, &hole, &mut frame)
        .unwrap();
    let mut written = 0;
    for i in 0..frame.len() {
        let expect_model = hole[i]
            && full.is_covered(i)
            && (!before.is_covered(i) || full.depth[i] < before.depth[i]);
        if expect_model {
            assert_eq!(
                (frame.layer[i], frame.color[i], frame.depth[i]),
                (4, full.color[i], full.depth[i]),
                "pixel {i}"
            );
            written += 1;
        } else {
            assert_eq!(
                (frame.layer[i], frame.color[i]),
                (before.layer[i], before.color[i]),
                "pixel {i}"
            );
        }
    }
    // Fragments count every write, including those a nearer triangle later overwrote.
    assert!(stats.fragments >= written);
    assert!(written > 500, "{written}");
}

/// The model (layer 1) in front of a wall (layer 0) with a colour gradient, as one camera
/// sees them: the wall drawn by the rasterizer, then the model depth-tested into the same frame.
fn model_before_wall(
    model: &Model,
    placement: &Placement,
    camera: &Camera,
    w: u32,
    h: u32,
) -> Frame {
    let corners = [[-8.0, -6.0], [8.0, -6.0], [8.0, 6.0], [-8.0, 6.0]];
    let colours = [
        [0.9, 0.2, 0.1],
        [0.2, 0.8, 0.2],
        [0.1, 0.3, 0.9],
        [0.8, 0.8, 0.3],
    ];
    let wall: Vec<RasterVertex> = corners
        .iter()
        .zip(colours)
        .map(|(&[x, y], [r, g, b])| {
            let p = camera.pose.transform_point(DVec3::new(x, y, 7.0)).as_vec3();
            RasterVertex::new(p, Vec2::ZERO, Vec4::new(r, g, b, 1.0))
        })
        .collect();
    let mut frame = Frame::new(w, h).unwrap();
    Rasterizer::new()
        .draw(
            &mut frame,
            &camera.intrinsics,
            &[call(&wall, &[0, 1, 2, 0, 2, 3])],
            0,
            None,
            &RasterSettings::default(),
        )
        .unwrap();
    ModelRenderer::new()
        .draw(model, camera, placement, 1, None, &mut frame)
        .unwrap();
    frame
}

/// The paper's 3-D layer: the model rendered at its reference pose becomes part of a reference
/// view (colour + depth, here with a wall behind it), which the renderer transfers to a new
/// view; that must look like the scene rendered at the new view directly. With one reference,
/// what it does not see (the side of an atom, wall behind a bond) is a hole the fill invents;
/// a second reference supplies most of it.
#[test]
fn rendered_reference_views_transfer_like_a_direct_render() {
    let (w, h) = (320, 240);
    let k = Intrinsics::from_fov(0.9, w, h);
    let reference = Camera::new(k, Pose::IDENTITY);
    let second = Camera::new(k, Pose::new(DMat3::IDENTITY, DVec3::new(-0.15, 0.0, 0.0)));
    // A new view between the two and a little in front, turned slightly.
    let virtual_camera = Camera::new(
        k,
        Pose::new(
            DMat3::from_rotation_y(-0.03) * DMat3::from_rotation_x(0.02),
            DVec3::new(-0.07, 0.03, -0.1),
        ),
    );
    // (model, scale, least PSNR with one reference and with two). The molecule's thin bonds
    // and many silhouettes make it the harder case: most of its error is on edge pixels.
    let cases = [
        ("BoxTextured.glb", 1.0, [33.0, 33.0]),
        ("caffeine.glb", 0.25, [25.0, 26.0]),
    ];
    let mut renderer = ViewRenderer::new();
    for (name, scale, least_db) in cases {
        let model = Model::load(models().join(name)).unwrap();
        let placement = Placement::new(
            DQuat::from_euler(glam::EulerRot::YXZ, 0.6, 0.35, 0.0),
            DVec3::new(0.0, 0.0, 3.0),
            scale,
        );
        let views = [reference, second].map(|c| {
            ReferenceView::new(c, model_before_wall(&model, &placement, &c, w, h)).unwrap()
        });
        let direct = model_before_wall(&model, &placement, &virtual_camera, w, h);
        let on_model: Vec<bool> = direct.layer.iter().map(|&l| l == 1).collect();
        let model_pixels = on_model.iter().filter(|&&b| b).count();
        for (n, refs) in [&views[..1], &views[..]].into_iter().enumerate() {
            let refs: Vec<&ReferenceView> = refs.iter().collect();
            // Completion off: the holes the transfer and the EWA leave are left to the
            // environment's interlayer fill; compare the rest.
            let no_completion = RenderSettings {
                completion: false,
                ..RenderSettings::default()
            };
            let out = renderer
                .render(&refs, &virtual_camera, w, h, &no_completion)
                .unwrap();
            let filled = |i: usize| out.frame.is_covered(i);
            let all: Vec<bool> = (0..direct.len()).map(filled).collect();
            let model_mask: Vec<bool> = (0..direct.len())
                .map(|i| on_model[i] && filled(i))
                .collect();
            let wrong_layer = (0..direct.len())
                .filter(|&i| filled(i) && out.frame.layer[i] != direct.layer[i])
                .count();
            let p_all = psnr(&direct.color, &out.frame.color, Some(&all)).unwrap();
            let p_model = psnr(&direct.color, &out.frame.color, Some(&model_mask)).unwrap();
            println!(
                "{name}, {} reference(s): {p_model:.2} dB over the model's {model_pixels} pixels, \
                 {p_all:.2} dB over the whole view; {wrong_layer} pixels show the other layer, {} unfilled",
                refs.len(),
                direct.len() - all.iter().filter(|&&b| b).count()
            );
            assert!(
                p_model > least_db[n],
                "{name}, {} refs: {p_model:.2} dB",
                refs.len()
            );
            assert!(
                p_all > least_db[n],
                "{name}, {} refs: {p_all:.2} dB",
                refs.len()
            );
            assert!(
                (wrong_layer as f64) < 0.15 * model_pixels as f64,
                "{name}: {wrong_layer}"
            );
        }
    }
}
