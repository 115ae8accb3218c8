//! 3-D model layers from glTF 2.0 (paper: "the third and final type of input layer is a
//! conventional computer graphics model").
//!
//! The paper's reference index for a 3-D layer is "the reference pose at which the 3-D model will
//! be rendered using conventional 3-D graphics"; the rendered model is then "processed in exactly
//! the same manner as the other still-image-based and video-based layers". Here [`Model`] is
//! rendered by the crate's own rasterizer ([`crate::raster`]) into colour, camera-space depth and
//! layer id for any camera, so it can be drawn straight into each reference camera of the
//! background (no resampling of a resampled image) and, for interlayer holes, "at those pixels
//! only" ([`ModelRenderer::render_masked`]).
//!
//! # What is read
//! `.gltf` (JSON, with external `.bin` and image files or `data:` URIs) and `.glb` (binary)
//! files: every mesh of the default scene (or of the first scene) with its node transforms;
//! triangle lists, strips and fans (points and lines are skipped); `POSITION`, `NORMAL`,
//! `TEXCOORD_n` and `COLOR_0`, sparse accessors included; the metallic-roughness material's base
//! colour factor and base colour texture (PNG or JPEG, with its sampler's wrap modes,
//! magnification filter and whether minification uses mipmaps), alpha mode and cutoff, and
//! `doubleSided`. Everything else (PBR
//! lighting terms, texture transforms, skins, morph targets, animations, cameras) is ignored.
//! Primitives without normals get flat normals, as the specification asks; a zero normal is
//! replaced by the area-weighted normal of the faces around its vertex.
//!
//! Buffers, accessors and indices are read by this module with every offset, stride and index
//! checked, so a malformed file is an [`IbrError::BadFile`] naming the file and the part that
//! is wrong (a node cycle, an index out of range, a truncated buffer, a non-finite position),
//! never a panic.
//!
//! # Axes
//! glTF is y up with -Z forward, like Bevy. The model is converted once at load into the vision
//! axes of [`crate::camera`] (`BEVY_TO_VISION`, y down, +Z forward): a model loaded here and
//! placed with [`Placement::IDENTITY`] sits in the environment as a Bevy scene would show it to a
//! Bevy camera whose frame is the background's first reference camera.
//!
//! # Shading
//! A fixed directional light in the environment frame ([`Shading`]), evaluated per vertex as
//! `ambient + diffuse * max(n . l, 0)` (two-sided materials use `|n . l|`). Lambertian shading is
//! view independent, which is what lets a rendered reference view be transferred to another
//! viewpoint and still match the model rendered there directly.

use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3, Mat3, Vec2, Vec3, Vec4};

use crate::camera::{BEVY_TO_VISION, Camera};
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, ReferenceView};
use crate::limits::{Limits, read_regular_file};
use crate::placement::Placement;
use crate::raster::{
    AlphaMode, CullMode, DrawCall, Filter, RasterSettings, RasterStats, RasterVertex, Rasterizer,
    Texture, Wrap,
};

mod gltf;
mod mesh;
mod uri;
use self::gltf::Loader;

/// Most vertices a model may have once every node's instance of its mesh is baked (about 1 GB
/// of vertex data): a small file whose nodes instance one big mesh thousands of times must not
/// exhaust memory. The default of [`Limits::gltf_vertices`], which is what the loader checks.
pub const MAX_VERTICES: usize = 1 << 24;

/// Most texels of one base-colour texture (kept as linear floats with their mip levels: about
/// 360 MB at the limit). The default of [`Limits::texture_pixels`], which is what the loader
/// checks.
pub const MAX_TEXTURE_TEXELS: usize = 1 << 24;

/// The fixed light a model is shaded with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shading {
    /// Direction toward the light, in the environment frame (vision axes: y down, +Z forward);
    /// need not be unit length.
    pub light: DVec3,
    /// Light that reaches every surface.
    pub ambient: f32,
    /// Strength of the directional light.
    pub diffuse: f32,
}

impl Default for Shading {
    fn default() -> Self {
        // From above, a little to the left, from the viewer's side of the scene.
        Shading {
            light: DVec3::new(-0.35, -0.8, -0.5),
            ambient: 0.3,
            diffuse: 0.7,
        }
    }
}

/// A material as the rasterizer uses it.
#[derive(Clone, Debug, PartialEq)]
struct MaterialData {
    base_color: Vec4,
    /// Index into [`Model::textures`] and the texture-coordinate set it reads.
    texture: Option<(usize, u32)>,
    double_sided: bool,
    alpha: AlphaMode,
}

impl Default for MaterialData {
    fn default() -> Self {
        // glTF's default material: white, single sided, opaque.
        MaterialData {
            base_color: Vec4::ONE,
            texture: None,
            double_sided: false,
            alpha: AlphaMode::Opaque,
        }
    }
}

/// One drawable primitive with its node transform baked in, in the model frame (vision axes).
#[derive(Clone, Debug, PartialEq)]
struct Primitive {
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    /// Empty when the material has no texture (or the primitive lacks the coordinates).
    uvs: Vec<Vec2>,
    /// Linear RGBA; empty means white.
    colors: Vec<Vec4>,
    indices: Vec<u32>,
    material: usize,
}

/// A glTF model ready to render.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    source: PathBuf,
    primitives: Vec<Primitive>,
    materials: Vec<MaterialData>,
    textures: Vec<Texture>,
    warnings: Vec<String>,
    /// The light it is shaded with.
    pub shading: Shading,
}

impl Model {
    /// Reads a `.gltf` or `.glb` file (recognised by content); external buffers and images are
    /// resolved relative to its folder.
    pub fn load(path: impl AsRef<Path>) -> Result<Model> {
        Model::load_with(path, &Limits::default())
    }

    /// [`Model::load`] under `limits`: file sizes, vertex, index and accessor counts, texture
    /// sizes, and where its external files may be ([`Limits::files`]).
    pub fn load_with(path: impl AsRef<Path>, limits: &Limits) -> Result<Model> {
        let path = path.as_ref();
        let bytes = read_regular_file(path, limits.file_bytes)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Model::from_slice_with(&bytes, &base, path, limits)
    }

    /// Parses glTF or GLB bytes; relative URIs are resolved against `base_dir`, and `source`
    /// names the model in errors.
    pub fn from_slice(bytes: &[u8], base_dir: &Path, source: &Path) -> Result<Model> {
        Model::from_slice_with(bytes, base_dir, source, &Limits::default())
    }

    /// [`Model::from_slice`] under `limits`.
    pub fn from_slice_with(
        bytes: &[u8],
        base_dir: &Path,
        source: &Path,
        limits: &Limits,
    ) -> Result<Model> {
        let invalid = |e: ::gltf::Error| {
            IbrError::bad_file(source, format!("not a valid glTF 2.0 file: {e}"))
        };
        // gltf 1.4's GLB reader takes the 12-byte header off the header's total length
        // unchecked (an overflow panic under overflow checks, found by cargo-fuzz).
        if let Some(length) = bytes.strip_prefix(b"glTF").and_then(|r| r.get(4..8)) {
            let total = u32::from_le_bytes([length[0], length[1], length[2], length[3]]);
            if total < 12 {
                return Err(IbrError::bad_file(
                    source,
                    format!("GLB header length {total} is shorter than the 12-byte header"),
                ));
            }
        }
        let ::gltf::Gltf { document, blob } =
            ::gltf::Gltf::from_slice_without_validation(bytes).map_err(invalid)?;
        let json = document.into_json();
        // gltf-json 1.4's validation indexes the accessors with a primitive's POSITION index
        // unchecked (a panic, found by tests/inputs/broken_inputs.rs): check it before validating.
        for (m, mesh) in json.meshes.iter().enumerate() {
            for (p, prim) in mesh.primitives.iter().enumerate() {
                for (semantic, index) in &prim.attributes {
                    if index.value() >= json.accessors.len() {
                        return Err(IbrError::bad_file(
                            source,
                            format!(
                                "mesh {m} primitive {p}: attribute {semantic:?} refers to accessor {}, \
                                 which does not exist ({} accessors)",
                                index.value(),
                                json.accessors.len()
                            ),
                        ));
                    }
                }
            }
        }
        let document = ::gltf::Document::from_json(json).map_err(invalid)?;
        Loader::read(&::gltf::Gltf { document, blob }, base_dir, source, limits)
    }

    /// The file the model was read from.
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// Number of vertices over all drawn primitives (node instances counted separately).
    pub fn vertex_count(&self) -> usize {
        self.primitives.iter().map(|p| p.positions.len()).sum()
    }

    /// Number of triangles over all drawn primitives.
    pub fn triangle_count(&self) -> usize {
        self.primitives.iter().map(|p| p.indices.len() / 3).sum()
    }

    /// Number of drawn primitives (a mesh used by two nodes counts twice).
    pub fn primitive_count(&self) -> usize {
        self.primitives.len()
    }

    /// Number of base-colour textures decoded.
    pub fn texture_count(&self) -> usize {
        self.textures.len()
    }

    /// What was read but could not be used as the file asked (a texture whose coordinates are
    /// missing, skipped point or line primitives, ...).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The axis-aligned bounds of the model in its own frame (vision axes), `(min, max)`.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for p in self.primitives.iter().flat_map(|p| &p.positions) {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        (lo.as_dvec3(), hi.as_dvec3())
    }

    /// Centre and radius of a sphere around the model (the centre of its bounds).
    pub fn bounding_sphere(&self) -> (DVec3, f64) {
        let (lo, hi) = self.bounds();
        let c = 0.5 * (lo + hi);
        let r = self
            .primitives
            .iter()
            .flat_map(|p| &p.positions)
            .map(|p| (p.as_dvec3() - c).length())
            .fold(0.0, f64::max);
        (c, r)
    }

    /// Renders the model placed by `placement` into a cleared `width x height` frame seen by
    /// `camera`, every covered pixel tagged `layer`.
    pub fn render(
        &self,
        camera: &Camera,
        placement: &Placement,
        width: u32,
        height: u32,
        layer: LayerId,
        out: &mut Frame,
    ) -> Result<RasterStats> {
        ModelRenderer::new().render(self, camera, placement, width, height, layer, out)
    }

    /// Renders into `out` at the pixels where `mask` is set only, depth-tested against what
    /// `out` holds there (uncovered pixels are infinitely far). For filling interlayer holes.
    pub fn render_masked(
        &self,
        camera: &Camera,
        placement: &Placement,
        layer: LayerId,
        mask: &[bool],
        out: &mut Frame,
    ) -> Result<RasterStats> {
        ModelRenderer::new().render_masked(self, camera, placement, layer, mask, out)
    }

    /// The model rendered by `camera` as a reference view (the paper's 3-D layer at its
    /// reference pose).
    pub fn reference_view(
        &self,
        camera: &Camera,
        placement: &Placement,
        width: u32,
        height: u32,
        layer: LayerId,
    ) -> Result<ReferenceView> {
        let mut frame = Frame::new(width, height)?;
        self.render(camera, placement, width, height, layer, &mut frame)?;
        ReferenceView::new(*camera, frame)
    }
}

/// Renders models, reusing its vertex and rasterizer buffers from call to call.
#[derive(Debug, Default)]
pub struct ModelRenderer {
    rasterizer: Rasterizer,
    vertices: Vec<RasterVertex>,
    /// Rasterizer parameters (near plane).
    pub settings: RasterSettings,
}

impl ModelRenderer {
    /// A renderer with empty buffers and default settings.
    pub fn new() -> Self {
        ModelRenderer::default()
    }

    /// See [`Model::render`].
    #[allow(clippy::too_many_arguments)]
    pub fn render(
        &mut self,
        model: &Model,
        camera: &Camera,
        placement: &Placement,
        width: u32,
        height: u32,
        layer: LayerId,
        out: &mut Frame,
    ) -> Result<RasterStats> {
        if out.width() != width || out.height() != height {
            out.resize(width, height)?;
        } else {
            out.clear();
        }
        self.draw(model, camera, placement, layer, None, out)
    }

    /// See [`Model::render_masked`].
    pub fn render_masked(
        &mut self,
        model: &Model,
        camera: &Camera,
        placement: &Placement,
        layer: LayerId,
        mask: &[bool],
        out: &mut Frame,
    ) -> Result<RasterStats> {
        self.draw(model, camera, placement, layer, Some(mask), out)
    }

    /// Draws the model into `out` without clearing it (depth-tested against its content), at
    /// the masked pixels only when a mask is given.
    pub fn draw(
        &mut self,
        model: &Model,
        camera: &Camera,
        placement: &Placement,
        layer: LayerId,
        mask: Option<&[bool]>,
        out: &mut Frame,
    ) -> Result<RasterStats> {
        camera.validate()?;
        placement.validate()?;
        // Model -> camera: X_c = R_c (s R_p X + t_p) + t_c.
        let rc = camera.pose.rotation;
        let m = (rc * placement.rotation * placement.scale).as_mat3();
        let t = (rc * placement.translation + camera.pose.translation).as_vec3();
        let normal_to_world = placement.rotation.as_mat3();
        let light = placement_light(&model.shading);
        let total: usize = model.primitives.iter().map(|p| p.positions.len()).sum();
        self.vertices.clear();
        self.vertices.resize(total, RasterVertex::default());
        let mut ranges = Vec::with_capacity(model.primitives.len());
        let mut start = 0;
        for p in &model.primitives {
            let material = model.materials.get(p.material).cloned().unwrap_or_default();
            ranges.push((start, start + p.positions.len(), material));
            start += p.positions.len();
        }
        let shade =
            |p: &Primitive, first: usize, material: &MaterialData, out: &mut [RasterVertex]| {
                shade_vertices(
                    p,
                    first,
                    material,
                    &m,
                    t,
                    &normal_to_world,
                    light,
                    &model.shading,
                    out,
                )
            };
        let pool = crate::parallel::task_pool();
        if total < 8192 || pool.thread_num() <= 1 {
            for (p, (s, e, material)) in model.primitives.iter().zip(&ranges) {
                shade(p, 0, material, &mut self.vertices[*s..*e]);
            }
        } else {
            // One task per primitive, the big ones cut into pieces of a few thousand vertices.
            let shade = &shade;
            pool.scope(|scope| {
                let mut rest: &mut [RasterVertex] = &mut self.vertices;
                for (p, (s, e, material)) in model.primitives.iter().zip(&ranges) {
                    let (mine, tail) = std::mem::take(&mut rest).split_at_mut(e - s);
                    rest = tail;
                    for (k, piece) in mine.chunks_mut(SHADE_CHUNK).enumerate() {
                        scope.spawn(async move { shade(p, k * SHADE_CHUNK, material, piece) });
                    }
                }
            });
        }
        let calls: Vec<DrawCall<'_>> = model
            .primitives
            .iter()
            .zip(&ranges)
            .map(|(p, (s, e, material))| DrawCall {
                vertices: &self.vertices[*s..*e],
                indices: &p.indices,
                texture: material
                    .texture
                    .filter(|_| !p.uvs.is_empty())
                    .and_then(|(t, _)| model.textures.get(t)),
                cull: if material.double_sided {
                    CullMode::None
                } else {
                    CullMode::Back
                },
                alpha: material.alpha,
            })
            .collect();
        self.rasterizer
            .draw(out, &camera.intrinsics, &calls, layer, mask, &self.settings)
    }
}

fn placement_light(shading: &Shading) -> Vec3 {
    shading.light.normalize_or(DVec3::NEG_Y).as_vec3()
}

/// Vertices shaded per task.
const SHADE_CHUNK: usize = 4096;

/// Shades vertices `first..first + out.len()` of a primitive into `out`.
#[allow(clippy::too_many_arguments)]
fn shade_vertices(
    p: &Primitive,
    first: usize,
    material: &MaterialData,
    m: &Mat3,
    t: Vec3,
    normal_to_world: &Mat3,
    light: Vec3,
    shading: &Shading,
    out: &mut [RasterVertex],
) {
    let positions = p.positions.get(first..).unwrap_or_default();
    for ((i, pos), o) in (first..).zip(positions).zip(out.iter_mut()) {
        let n = *normal_to_world * p.normals.get(i).copied().unwrap_or(Vec3::ZERO);
        let ndl = n.dot(light);
        let lambert = if material.double_sided {
            ndl.abs()
        } else {
            ndl.max(0.0)
        };
        let shade = shading.ambient + shading.diffuse * lambert;
        let vc = p.colors.get(i).copied().unwrap_or(Vec4::ONE);
        let c = material.base_color * vc;
        *o = RasterVertex {
            position: *m * *pos + t,
            uv: p.uvs.get(i).copied().unwrap_or(Vec2::ZERO),
            color: Vec4::new(c.x * shade, c.y * shade, c.z * shade, c.w),
        };
    }
}
