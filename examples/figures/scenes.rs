//! The figures that show scenes: Figure 3 (a tilted camera), Figure 5 (3-D models with an
//! image-based background), Figure 6 (a painting with a hand-made depth map) and the
//! self-calibration scene.

use std::fmt::Write as _;

use super::*;

/// Figure 3: a view, and the same view with the virtual camera rolled about its optical axis.
pub(super) fn figure3(g: &mut Gallery, repeats: usize) -> Result<(), Error> {
    eprintln!("figure 3: a tilted camera (assets/multilayer.ron)");
    const FRAME: u32 = 0;
    const ROLL_DEG: f64 = 12.0;
    let l = load("multilayer.ron", None)?;
    let size = l.panel_size();
    let mut r = EnvironmentRenderer::new();
    let pose = l.scene.camera_path.pose_at(FRAME);
    let straight = render(
        &mut r,
        &l,
        &l.camera(pose, size),
        size,
        &l.settings,
        repeats,
    )?;
    // A roll is a rotation about the camera's own z axis, applied after the path's pose.
    let roll = Pose::new(rotation(DVec3::Z, ROLL_DEG.to_radians()), DVec3::ZERO);
    let rolled_pose = roll.compose(&pose);
    let tilted = render(
        &mut r,
        &l,
        &l.camera(rolled_pose, size),
        size,
        &l.settings,
        repeats,
    )?;
    let _ = writeln!(
        g.md,
        "\n## Figure 3: a tilted camera\n\n\
         **Paper:** a background of papers on a desk with one independent foreground object (a\n\
         whale); at the bottom right the virtual camera has been tilted.\n\n\
         **Here:** `assets/multilayer.ron` ({} layers: the Middlebury Motorcycle as background,\n\
         cut-outs in front of it and among its surfaces), frame {FRAME} of its path at\n\
         {}x{}, then the same camera rolled by {ROLL_DEG} degrees about its optical axis. The\n\
         scene's own settings.",
        l.drawn, size.0, size.1
    );
    g.picture(
        &strip(&[straight.picture, tilted.picture]),
        "fig3_tilt.png",
        "Figure 3 analogue: the view, and the view with the camera rolled",
    )?;
    let _ = writeln!(
        g.md,
        "| | paper | ours |\n|---|---|---|\n\
         | frame time, straight | not given | {:.1} ms |\n\
         | frame time, rolled | not given | {:.1} ms |",
        straight.seconds * 1e3,
        tilted.seconds * 1e3
    );
    Ok(())
}

/// Figure 5: an image-based background with 3-D model layers in front of and behind it, the
/// background from a pair with ground-truth disparity, then registered from the photographs.
pub(super) fn figure5(g: &mut Gallery, repeats: usize) -> Result<(), Error> {
    eprintln!("figure 5: models with an image-based background (assets/figure5.ron)");
    let frames_of = |count: u32| vec![0, count / 4, count / 2];
    let (panels, times, l) = layered_panels("figure5.ron", frames_of, repeats)?;
    let size = l.panel_size();
    let frames = frames_of(l.scene.frame_count().max(1));
    let _ = writeln!(
        g.md,
        "\n## Figure 5: 3-D models with an image-based background\n\n\
         **Paper:** (a) the background layer (an arch, from two photographs) alone; (b) with a\n\
         buddha model; (c) the buddha turned; (d) a slight tilt of the camera, the buddha moved\n\
         and a molecule added behind the arch. The background \"wriggles\" where inexact\n\
         correspondence misplaces it.\n\n\
         **Here:** `assets/figure5.ron` at {}x{}: (a) the background layer alone (the Middlebury\n\
         Motorcycle with its ground-truth disparity), frame {}; (b-d) with a caffeine molecule in\n\
         front and a textured box partly behind the motorcycle, frames {}, {} and {} of the path.\n\
         The scene's settings.",
        size.0, size.1, frames[0], frames[0], frames[1], frames[2]
    );
    g.picture(
        &grid(panels, 2),
        "fig5_models.png",
        "Figure 5 analogue: background alone, then with two glTF models from three frames",
    )?;
    times_table(g, &times);

    eprintln!("figure 5 from the photographs alone (assets/figure5_photos.ron)");
    // Two panels keep the gallery small: the background alone and the middle frame.
    let (panels, times, l) = layered_panels("figure5_photos.ron", |c| vec![c / 4], repeats)?;
    let _ = writeln!(
        g.md,
        "\n### The background registered from the two photographs alone\n\n\
         **Here:** `assets/figure5_photos.ron`, the same models and camera path (the background\n\
         alone at frame {f}, then the whole scene at frame {f}), with the\n\
         background a `Photographs` layer: the two Motorcycle photographs and their calibration,\n\
         no disparity map. The registration (hierarchical spline-based flow, RANSAC `F`, pose)\n\
         finds the correspondence that the layer's depth comes from: this is the paper's\n\
         setting, where the background wriggles where the correspondence is wrong.",
        f = l.scene.frame_count().max(1) / 4
    );
    for reg in &l.registrations {
        let r = &reg.report;
        let _ = writeln!(
            g.md,
            "\nRegistration of `{}` in this run ({}): {:.1} % of the pixels have a reliable \
             match; `F` from {} of {} samples, Sampson RMS {:.3} px.",
            reg.name,
            if r.from_cache() {
                "read from its cache"
            } else {
                "computed"
            },
            100.0 * r.reliable_share,
            r.geometry.inliers,
            r.geometry.samples,
            r.geometry.sampson_rms
        );
    }
    g.picture(
        &grid(panels, 2),
        "fig5_photos.png",
        "Figure 5 analogue with the background registered from the photographs: background \
         alone, then with two glTF models",
    )?;
    times_table(g, &times);
    Ok(())
}

/// Figure 6: a painting with a hand-made depth map as the background, cut-outs in front.
pub(super) fn figure6(g: &mut Gallery, repeats: usize) -> Result<(), Error> {
    eprintln!("figure 6: a painting with a hand-made depth map (assets/figure6.ron)");
    let frames_of = |count: u32| vec![0, count / 3, 2 * count / 3];
    let (panels, times, l) = layered_panels("figure6.ron", frames_of, repeats)?;
    let size = l.panel_size();
    let frames = frames_of(l.scene.frame_count().max(1));
    let _ = writeln!(
        g.md,
        "\n## Figure 6: a painting as the background, cut-outs in front\n\n\
         **Paper:** (a) a Monet painting as the background, \"just a single layer with depth\";\n\
         (b) a cut-out added, at another viewpoint; (c, d) another cut-out jumping out of the\n\
         painting's bush, at other viewpoints. The gaps are the depth discontinuities within the\n\
         painting's layer.\n\n\
         **Here:** `assets/figure6.ron` at {}x{}: Van Gogh's *The Starry Night* (public domain;\n\
         the digitised image is from a Debian package, see `assets/painting/README.md`) with a\n\
         depth map made by hand by `tools/make_painting_depth.py` (a far sky, a level ground up\n\
         to the hills, the cypress as a vertical plane), and two cut-outs from\n\
         `assets/cutouts/` in front of it: a cat over the village, a coin with a bump profile in\n\
         the sky. (a) The painting alone at frame {}; (b-d) with the cut-outs, frames {}, {} and\n\
         {} of the path. The scene's settings (completion on: the gaps the painting's depth\n\
         steps open are filled from their farther side).",
        size.0, size.1, frames[0], frames[0], frames[1], frames[2]
    );
    g.picture(
        &grid(panels, 2),
        "fig6_painting.png",
        "Figure 6 analogue: a painting with a hand-made depth map alone, then with two \
         cut-outs from three viewpoints",
    )?;
    times_table(g, &times);
    Ok(())
}

/// The self-calibration scene: an unrectified pair whose focal length is recovered.
pub(super) fn self_calibration(g: &mut Gallery, repeats: usize) -> Result<(), Error> {
    eprintln!("self-calibration (assets/leuven_photos.ron)");
    let l = load("leuven_photos.ron", None)?;
    let reference = ReferenceCalibration::load(asset("opencv/leuven_calibration.ron"))?;
    let size = l.panel_size();
    let count = l.scene.frame_count().max(1);
    // A view between the two photographs, and the view from camera 2 (the path's farthest).
    let frames = [count / 4, count / 2];
    let mut r = EnvironmentRenderer::new();
    // The two photographs as they were given, then views of the layer made from them.
    let mut panels = Vec::new();
    for photo in ["opencv/leuvenA.jpg", "opencv/leuvenB.jpg"] {
        panels.push(Picture::scaled(&load_color(asset(photo))?, size));
    }
    let mut times = Vec::new();
    for &f in &frames {
        let v = render(
            &mut r,
            &l,
            &l.path_camera(f, size),
            size,
            &l.settings,
            repeats,
        )?;
        times.push((format!("frame {f}"), v.seconds));
        panels.push(v.picture);
    }
    let _ = writeln!(
        g.md,
        "\n## Self-calibration: a focal length recovered from two photographs\n\n\
         **Paper:** the image-based layers come from two photographs whose camera geometry is\n\
         \"known or computed\"; real images need correspondence and camera geometry recovered\n\
         from them.\n\n\
         **Here:** `assets/leuven_photos.ron`: two unrectified photographs of a street in Leuven\n\
         (OpenCV's sample, `assets/opencv/README.md`) as a `Photographs` layer with no\n\
         calibration at all. The registration recovers `F`, the focal length (equal focal\n\
         lengths, principal points at the image centres: Kruppa's equations, refined by the\n\
         reprojection error) and the pose. Top: the two photographs; bottom: the layer rendered\n\
         from frames {} and {} of the scene's path at {}x{} (from camera 1 toward camera 2 as\n\
         the registration placed it, then from there: compare it with the second photograph). Only\n\
         the pixels with a reliable match have a depth (the share is in the table below: the\n\
         pair's wide baseline and 25 degrees of rotation leave much of it unmatched); what\n\
         completion fills from the farther side shows as a blur of the matched pixels\n\
         around it, blocky where they are sparse.",
        frames[0], frames[1], size.0, size.1
    );
    g.picture(
        &grid(panels, 2),
        "selfcal_leuven.png",
        "Self-calibration: the two Leuven photographs, then the layer made from them with its \
         recovered focal length from two frames",
    )?;
    let _ = writeln!(
        g.md,
        "| | reference | recovered in this run |\n|---|---|---|"
    );
    for reg in &l.registrations {
        let rep = &reg.report;
        let geo = &rep.geometry;
        let kref = reference.intrinsics1.focal;
        let focal = match &geo.focal {
            FocalEstimate::Recovered {
                focal,
                uncertainty,
                reprojection_rms,
                ..
            } => format!(
                "{focal:.1} +- {uncertainty:.1} px ({:+.1} %; reprojection RMS \
                 {reprojection_rms:.3} px)",
                100.0 * (focal / kref - 1.0)
            ),
            FocalEstimate::Known { focal } => format!("{focal:.1} px (given, not recovered)"),
            FocalEstimate::NotRecoverable { reason, assumed } => {
                format!("not recoverable ({reason}); {assumed:.1} px assumed")
            }
        };
        let _ = writeln!(
            g.md,
            "| focal length | {kref:.1} px (OpenCV's calibration, `essential_mat_data.txt`) \
             | {focal} |"
        );
        if let Some(pose) = reference.pose {
            let _ = writeln!(
                g.md,
                "| pose of camera 2 | OpenCV's `recoverPose` on SIFT matches | rotation {:.2} \
                 deg from it, translation direction {:.2} deg |",
                rotation_angle_deg(&geo.pose.rotation, &pose.rotation),
                translation_angle_deg(geo.pose.translation, pose.translation)
            );
        }
        let _ = writeln!(
            g.md,
            "| reliable matches | | {:.1} % of the pixels |\n\
             | `F` | | {} of {} samples inliers, Sampson RMS {:.3} px |\n\
             | registration | | {:.2} s ({}) |",
            100.0 * rep.reliable_share,
            geo.inliers,
            geo.samples,
            geo.sampson_rms,
            rep.registration_seconds,
            if rep.from_cache() {
                "the recorded time: read from its cache"
            } else {
                "computed in this run"
            }
        );
    }
    let _ = writeln!(g.md);
    times_table(g, &times);
    Ok(())
}
