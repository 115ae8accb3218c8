//! Reading glTF 2.0 (`.gltf` with external or `data:` resources, and `.glb`) into a [`Model`].
//!
//! Every buffer, accessor and index is read with its offset, stride and range checked, so a
//! malformed file is an [`IbrError::BadFile`] naming the file and the part that is wrong.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{DMat4, DVec3, Vec2, Vec4};

use crate::io::{decode_color_with, probe_image};
use crate::limits::{FileScope, Limits};

use super::mesh::{flatten, repair_normals, triangles};
use super::uri::{decode_base64, percent_decode};
use super::*;
/// Reads one glTF document into a [`Model`].
pub(super) struct Loader<'a> {
    base_dir: &'a Path,
    source: &'a Path,
    limits: &'a Limits,
    buffers: Vec<Vec<u8>>,
    materials: Vec<MaterialData>,
    /// glTF material index (None: the default material) -> index in `materials`.
    material_map: HashMap<Option<usize>, usize>,
    textures: Vec<Texture>,
    /// glTF texture index -> index in `textures`.
    texture_map: HashMap<usize, usize>,
    warnings: Vec<String>,
    /// Vertices baked so far.
    baked: usize,
}

impl<'a> Loader<'a> {
    /// Reads the parsed document `gltf` and its buffers into a model.
    pub(super) fn read(
        gltf: &::gltf::Gltf,
        base_dir: &'a Path,
        source: &'a Path,
        limits: &'a Limits,
    ) -> Result<Model> {
        let mut loader = Loader {
            base_dir,
            source,
            limits,
            buffers: Vec::new(),
            materials: Vec::new(),
            material_map: HashMap::new(),
            textures: Vec::new(),
            texture_map: HashMap::new(),
            warnings: Vec::new(),
            baked: 0,
        };
        loader.check_images(&gltf.document)?;
        loader.load_buffers(&gltf.document, gltf.blob.as_deref())?;
        loader.load(&gltf.document)
    }

    /// Fails unless every image has a source as glTF 2.0 requires (a `uri`, or a `bufferView`
    /// with its `mimeType`): the gltf crate's `Image::source` unwraps them, and its validation
    /// lets both through (found by the fuzz target `gltf`).
    fn check_images(&self, doc: &::gltf::Document) -> Result<()> {
        for (i, image) in doc.as_json().images.iter().enumerate() {
            let problem = match (&image.buffer_view, &image.uri) {
                (Some(_), _) if image.mime_type.is_none() => {
                    "is in a bufferView but has no mimeType"
                }
                (None, None) => "has neither a uri nor a bufferView",
                _ => continue,
            };
            return Err(self.bad(format!("image {i} {problem}")));
        }
        Ok(())
    }

    fn bad(&self, reason: impl Into<String>) -> IbrError {
        IbrError::bad_file(self.source, reason)
    }

    fn load(mut self, doc: &::gltf::Document) -> Result<Model> {
        let roots = root_nodes(doc);
        let mut primitives = Vec::new();
        // Explicit stack (no recursion: a deep chain of nodes must not overflow the stack) and a
        // visit mark: in a valid file every node has at most one parent, so a second visit
        // means a cycle or a shared child.
        let node_count = doc.nodes().len();
        let mut visited = vec![false; node_count];
        let mut stack: Vec<(usize, DMat4)> = roots
            .into_iter()
            .rev()
            .map(|n| (n, DMat4::IDENTITY))
            .collect();
        while let Some((index, parent)) = stack.pop() {
            let Some(node) = doc.nodes().nth(index) else {
                return Err(self.bad(format!("node {index} does not exist")));
            };
            if std::mem::replace(&mut visited[index], true) {
                return Err(self.bad(format!(
                    "node {index}{} is reached twice: the node hierarchy has a cycle or a node with two parents",
                    name_suffix(node.name())
                )));
            }
            let local =
                DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from)));
            let world = parent * local;
            if !world.is_finite() {
                return Err(self.bad(format!(
                    "node {index}{}: non-finite transform",
                    name_suffix(node.name())
                )));
            }
            if let Some(mesh) = node.mesh() {
                self.load_mesh(&mesh, &world, &mut primitives)?;
            }
            let children: Vec<usize> = node.children().map(|c| c.index()).collect();
            for c in children.into_iter().rev() {
                stack.push((c, world));
            }
        }
        if primitives.iter().all(|p: &Primitive| p.indices.is_empty()) {
            return Err(self.bad("the scene has no triangles to draw"));
        }
        Ok(Model {
            source: self.source.to_path_buf(),
            primitives,
            materials: self.materials,
            textures: self.textures,
            warnings: self.warnings,
            shading: Shading::default(),
        })
    }

    fn load_buffers(&mut self, doc: &::gltf::Document, blob: Option<&[u8]>) -> Result<()> {
        let mut buffers = Vec::new();
        for buffer in doc.buffers() {
            let i = buffer.index();
            let data = match buffer.source() {
                ::gltf::buffer::Source::Bin => blob.map(<[u8]>::to_vec).ok_or_else(|| {
                    self.bad(format!(
                        "buffer {i} refers to the GLB binary chunk, which is missing"
                    ))
                })?,
                ::gltf::buffer::Source::Uri(uri) => self.read_uri(uri, &format!("buffer {i}"))?,
            };
            if data.len() < buffer.length() {
                return Err(self.bad(format!(
                    "buffer {i} has {} bytes but declares {}",
                    data.len(),
                    buffer.length()
                )));
            }
            buffers.push(data);
        }
        self.buffers = buffers;
        Ok(())
    }

    /// The bytes of a `data:` URI or of a file relative to the model.
    fn read_uri(&self, uri: &str, what: &str) -> Result<Vec<u8>> {
        if let Some(rest) = uri.strip_prefix("data:") {
            let Some((header, payload)) = rest.split_once(',') else {
                return Err(self.bad(format!("{what}: data URI without a comma")));
            };
            return if header.ends_with(";base64") {
                decode_base64(payload)
                    .map_err(|e| self.bad(format!("{what}: bad base64 data: {e}")))
            } else {
                percent_decode(payload).map_err(|e| self.bad(format!("{what}: {e}")))
            };
        }
        if uri.contains("://") {
            return Err(self.bad(format!(
                "{what}: unsupported URI {uri:?} (only relative paths and data: URIs)"
            )));
        }
        let decoded = percent_decode(uri).map_err(|e| self.bad(format!("{what}: {e}")))?;
        let rel = String::from_utf8(decoded)
            .map_err(|_| self.bad(format!("{what}: URI {uri:?} is not UTF-8 once decoded")))?;
        // Checked again once open: a link swapped in after the check is not read.
        let scope = FileScope::new(self.source, self.base_dir, self.limits);
        Ok(scope.read(Path::new(&rel))?.0)
    }

    fn load_mesh(
        &mut self,
        mesh: &::gltf::Mesh<'_>,
        world: &DMat4,
        out: &mut Vec<Primitive>,
    ) -> Result<()> {
        let m3 = DMat3::from_mat4(*world);
        let det = m3.determinant();
        if !(det.abs() > 1e-300) {
            // A node scaled to zero hides its mesh.
            return Ok(());
        }
        // Positions go through the node transform, then into vision axes; normals through the
        // inverse transpose.
        let s = BEVY_TO_VISION;
        let pos_m = DMat4::from_mat3(s) * *world;
        let normal_m = s * m3.inverse().transpose();
        let mirrored = det < 0.0;
        for (pi, prim) in mesh.primitives().enumerate() {
            let what = format!(
                "mesh {}{} primitive {pi}",
                mesh.index(),
                name_suffix(mesh.name())
            );
            let mode = prim.mode();
            use ::gltf::mesh::Mode;
            if !matches!(
                mode,
                Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
            ) {
                self.warnings
                    .push(format!("{what}: {mode:?} primitives are not drawn"));
                continue;
            }
            let Some(pos_acc) = prim.get(&::gltf::Semantic::Positions) else {
                self.warnings
                    .push(format!("{what}: no POSITION attribute, skipped"));
                continue;
            };
            // Checked before the vertices are read: a small file whose nodes instance one big
            // mesh many times must not bake them all.
            Limits::check(
                self.source,
                format!("{what}: the vertices once the meshes are instanced by their nodes"),
                "gltf_vertices",
                (self.baked as u64).saturating_add(pos_acc.count() as u64),
                self.limits.gltf_vertices,
            )?;
            let raw_pos = self.read_floats(&pos_acc, 3, false, &format!("{what} POSITION"))?;
            let n = raw_pos.len() / 3;
            let mut positions = Vec::with_capacity(n);
            for (k, c) in raw_pos.chunks_exact(3).enumerate() {
                if !c.iter().all(|v| v.is_finite()) {
                    return Err(IbrError::NonFinite(format!(
                        "{}: {what} POSITION {k} is ({}, {}, {})",
                        self.source.display(),
                        c[0],
                        c[1],
                        c[2]
                    )));
                }
                let p = pos_m.transform_point3(DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64));
                positions.push(p.as_vec3());
            }
            let order: Vec<u32> = match prim.indices() {
                Some(acc) => self.read_indices(&acc, &format!("{what} indices"))?,
                None => (0..n as u32).collect(),
            };
            if let Some(&bad) = order.iter().find(|&&i| i as usize >= n) {
                return Err(self.bad(format!("{what}: index {bad} out of range ({n} vertices)")));
            }
            let mut indices = match triangles(mode, &order) {
                Ok(t) => t,
                Err(e) => return Err(self.bad(format!("{what}: {e}"))),
            };
            if mirrored {
                for t in indices.chunks_exact_mut(3) {
                    t.swap(1, 2);
                }
            }
            let material = self.material(&prim.material())?;
            let mat = self.materials.get(material).cloned().unwrap_or_default();
            let uvs = match mat.texture {
                Some((_, set)) => match prim.get(&::gltf::Semantic::TexCoords(set)) {
                    Some(acc) => {
                        let uv =
                            self.read_floats(&acc, 2, true, &format!("{what} TEXCOORD_{set}"))?;
                        if uv.len() / 2 != n {
                            return Err(self.bad(format!(
                                "{what}: TEXCOORD_{set} has {} entries for {n} vertices",
                                uv.len() / 2
                            )));
                        }
                        uv.chunks_exact(2).map(|c| Vec2::new(c[0], c[1])).collect()
                    }
                    None => {
                        self.warnings.push(format!(
                            "{what}: the material's texture reads TEXCOORD_{set}, which the primitive lacks; drawn untextured"
                        ));
                        Vec::new()
                    }
                },
                None => Vec::new(),
            };
            let colors = match prim.get(&::gltf::Semantic::Colors(0)) {
                Some(acc) => {
                    let dims = match acc.dimensions() {
                        ::gltf::accessor::Dimensions::Vec3 => 3,
                        ::gltf::accessor::Dimensions::Vec4 => 4,
                        d => {
                            return Err(self
                                .bad(format!("{what}: COLOR_0 must be VEC3 or VEC4, not {d:?}")));
                        }
                    };
                    let c = self.read_floats(&acc, dims, true, &format!("{what} COLOR_0"))?;
                    if c.len() / dims != n {
                        return Err(self.bad(format!(
                            "{what}: COLOR_0 has {} entries for {n} vertices",
                            c.len() / dims
                        )));
                    }
                    c.chunks_exact(dims)
                        .map(|c| Vec4::new(c[0], c[1], c[2], if dims == 4 { c[3] } else { 1.0 }))
                        .collect()
                }
                None => Vec::new(),
            };
            let normals = match prim.get(&::gltf::Semantic::Normals) {
                Some(acc) => {
                    let raw = self.read_floats(&acc, 3, false, &format!("{what} NORMAL"))?;
                    if raw.len() / 3 != n {
                        return Err(self.bad(format!(
                            "{what}: NORMAL has {} entries for {n} vertices",
                            raw.len() / 3
                        )));
                    }
                    Some(
                        raw.chunks_exact(3)
                            .map(|c| {
                                (normal_m * DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64))
                                    .normalize_or_zero()
                                    .as_vec3()
                            })
                            .collect::<Vec<_>>(),
                    )
                }
                None => None,
            };
            let mut p = Primitive {
                positions,
                normals: Vec::new(),
                uvs,
                colors,
                indices,
                material,
            };
            match normals {
                Some(normals) => {
                    p.normals = normals;
                    repair_normals(&mut p);
                }
                None => flatten(&mut p),
            }
            self.baked += p.positions.len();
            out.push(p);
        }
        Ok(())
    }

    /// The index (in `self.materials`) of a glTF material, converting it on first use.
    fn material(&mut self, m: &::gltf::Material<'_>) -> Result<usize> {
        if let Some(&i) = self.material_map.get(&m.index()) {
            return Ok(i);
        }
        let pbr = m.pbr_metallic_roughness();
        let f = pbr.base_color_factor();
        let what = match m.index() {
            Some(i) => format!("material {i}{}", name_suffix(m.name())),
            None => "default material".to_string(),
        };
        if !f.iter().all(|v| v.is_finite()) {
            return Err(IbrError::NonFinite(format!(
                "{}: {what} base colour factor",
                self.source.display()
            )));
        }
        let texture = match pbr.base_color_texture() {
            Some(info) => Some((self.texture(&info.texture(), &what)?, info.tex_coord())),
            None => None,
        };
        let alpha = match m.alpha_mode() {
            ::gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
            ::gltf::material::AlphaMode::Mask => AlphaMode::Mask {
                cutoff: m.alpha_cutoff().unwrap_or(0.5),
            },
            ::gltf::material::AlphaMode::Blend => AlphaMode::Blend,
        };
        let data = MaterialData {
            base_color: Vec4::from_array(f),
            texture,
            double_sided: m.double_sided(),
            alpha,
        };
        self.materials.push(data);
        let i = self.materials.len() - 1;
        self.material_map.insert(m.index(), i);
        Ok(i)
    }

    fn texture(&mut self, t: &::gltf::Texture<'_>, what: &str) -> Result<usize> {
        if let Some(&i) = self.texture_map.get(&t.index()) {
            return Ok(i);
        }
        let image = t.source();
        let label = format!("{what} base colour texture (image {})", image.index());
        let (bytes, name) = match image.source() {
            ::gltf::image::Source::View { view, .. } => {
                let data = self.view_bytes(&view, &label)?;
                (
                    data.to_vec(),
                    self.source
                        .with_extension(format!("glb#image{}", image.index())),
                )
            }
            ::gltf::image::Source::Uri { uri, .. } => {
                let name = if uri.starts_with("data:") {
                    PathBuf::from(format!("{}#image{}", self.source.display(), image.index()))
                } else {
                    self.base_dir.join(uri)
                };
                (self.read_uri(uri, &label)?, name)
            }
        };
        // The texel count from the header, before decoding.
        let header = probe_image(&bytes, &name, self.limits)?;
        Limits::check(
            &name,
            format!(
                "{label}: the texels of a {}x{} texture",
                header.width, header.height
            ),
            "texture_pixels",
            header.pixels(),
            self.limits.texture_pixels,
        )?;
        let img = decode_color_with(&bytes, &name, self.limits)?;
        let sampler = t.sampler();
        let wrap = |w: ::gltf::texture::WrappingMode| match w {
            ::gltf::texture::WrappingMode::ClampToEdge => Wrap::ClampToEdge,
            ::gltf::texture::WrappingMode::MirroredRepeat => Wrap::MirroredRepeat,
            ::gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
        };
        let filter = match sampler.mag_filter() {
            Some(::gltf::texture::MagFilter::Nearest) => Filter::Nearest,
            _ => Filter::Linear,
        };
        // Mipmaps unless the sampler asks for plain nearest or linear minification.
        let mipmaps = !matches!(
            sampler.min_filter(),
            Some(::gltf::texture::MinFilter::Nearest | ::gltf::texture::MinFilter::Linear)
        );
        let tex = Texture::from_srgba8(img.width, img.height, &img.pixels)?
            .with_sampler(wrap(sampler.wrap_s()), wrap(sampler.wrap_t()), filter)
            .with_mipmaps(mipmaps);
        self.textures.push(tex);
        let i = self.textures.len() - 1;
        self.texture_map.insert(t.index(), i);
        Ok(i)
    }

    /// The bytes of a buffer view, bounds-checked.
    fn view_bytes(&self, view: &::gltf::buffer::View<'_>, what: &str) -> Result<&[u8]> {
        let b = view.buffer().index();
        let data = self
            .buffers
            .get(b)
            .ok_or_else(|| self.bad(format!("{what}: buffer {b} does not exist")))?;
        view.offset()
            .checked_add(view.length())
            .and_then(|end| data.get(view.offset()..end))
            .ok_or_else(|| {
                self.bad(format!(
                    "{what}: buffer view {} ({} bytes at {}) runs past the end of buffer {b} ({} bytes)",
                    view.index(),
                    view.length(),
                    view.offset(),
                    data.len()
                ))
            })
    }

    /// Reads a float accessor of `dims` components per element. Integer components are
    /// normalised when `normalized_ints` (texture coordinates and colours); otherwise only
    /// 32-bit floats are accepted.
    fn read_floats(
        &self,
        acc: &::gltf::Accessor<'_>,
        dims: usize,
        normalized_ints: bool,
        what: &str,
    ) -> Result<Vec<f32>> {
        use ::gltf::accessor::DataType;
        let got = dims_of(acc.dimensions());
        if got != Some(dims) {
            return Err(self.bad(format!(
                "{what}: accessor {} is {:?}, expected {dims} components",
                acc.index(),
                acc.dimensions()
            )));
        }
        let ty = acc.data_type();
        if !normalized_ints && ty != DataType::F32 {
            return Err(self.bad(format!(
                "{what}: accessor {} has {ty:?} components; only 32-bit floats are supported here",
                acc.index()
            )));
        }
        if ty == DataType::U32 {
            return Err(self.bad(format!(
                "{what}: accessor {} has U32 components",
                acc.index()
            )));
        }
        let raw = self.read_components(acc, dims, what)?;
        Ok(raw
            .chunks_exact(component_size(ty))
            .map(|c| component_value(ty, c))
            .collect())
    }

    /// Reads a scalar index accessor (U8, U16 or U32).
    fn read_indices(&self, acc: &::gltf::Accessor<'_>, what: &str) -> Result<Vec<u32>> {
        use ::gltf::accessor::DataType;
        if dims_of(acc.dimensions()) != Some(1) {
            return Err(self.bad(format!("{what}: accessor {} is not SCALAR", acc.index())));
        }
        let ty = acc.data_type();
        if !matches!(ty, DataType::U8 | DataType::U16 | DataType::U32) {
            return Err(self.bad(format!(
                "{what}: accessor {} has {ty:?} components; indices must be unsigned",
                acc.index()
            )));
        }
        Limits::check(
            self.source,
            format!("{what}: the indices of accessor {}", acc.index()),
            "gltf_indices",
            acc.count() as u64,
            self.limits.gltf_indices,
        )?;
        let raw = self.read_components(acc, 1, what)?;
        Ok(raw
            .chunks_exact(component_size(ty))
            .map(|c| match c {
                [a] => *a as u32,
                [a, b] => u16::from_le_bytes([*a, *b]) as u32,
                [a, b, c, d] => u32::from_le_bytes([*a, *b, *c, *d]),
                _ => 0,
            })
            .collect())
    }

    /// The packed little-endian bytes of every element of an accessor (sparse substitution
    /// applied), `count * dims * component size` bytes.
    fn read_components(
        &self,
        acc: &::gltf::Accessor<'_>,
        dims: usize,
        what: &str,
    ) -> Result<Vec<u8>> {
        let ty = acc.data_type();
        let elem = dims * component_size(ty);
        let count = acc.count();
        // Before anything is allocated, whatever the accessor's data (a view, none, sparse).
        Limits::check(
            self.source,
            format!("{what}: the elements of accessor {}", acc.index()),
            "gltf_accessor_elements",
            count as u64,
            self.limits.gltf_accessor_elements,
        )?;
        let total = count
            .checked_mul(elem)
            .ok_or_else(|| self.bad(format!("{what}: accessor {} is too large", acc.index())))?;
        let mut out = match acc.view() {
            Some(view) => {
                let data = self.view_bytes(&view, what)?;
                let stride = view.stride().unwrap_or(elem);
                if stride < elem {
                    return Err(self.bad(format!(
                        "{what}: byte stride {stride} is smaller than an element ({elem} bytes)"
                    )));
                }
                let need = if count == 0 {
                    Some(0)
                } else {
                    (count - 1)
                        .checked_mul(stride)
                        .and_then(|v| v.checked_add(elem))
                        .and_then(|v| v.checked_add(acc.offset()))
                };
                match need {
                    Some(need) if need <= data.len() => {}
                    _ => {
                        return Err(self.bad(format!(
                            "{what}: accessor {} ({count} elements of {elem} bytes, stride {stride}, offset {}) runs past the end of its buffer view ({} bytes)",
                            acc.index(),
                            acc.offset(),
                            data.len()
                        )));
                    }
                }
                let mut out = Vec::with_capacity(total);
                for k in 0..count {
                    let s = acc.offset() + k * stride;
                    out.extend_from_slice(&data[s..s + elem]);
                }
                out
            }
            // No buffer view: the elements start as zeros (sparse values may replace some).
            // The element count is within the limit checked above, sparse or not.
            None => {
                if acc.sparse().is_none()
                    && total
                        > self
                            .buffers
                            .iter()
                            .map(Vec::len)
                            .sum::<usize>()
                            .max(1 << 20)
                            .saturating_mul(4)
                {
                    return Err(self.bad(format!(
                        "{what}: accessor {} without data claims {count} elements",
                        acc.index()
                    )));
                }
                vec![0u8; total]
            }
        };
        if let Some(sparse) = acc.sparse() {
            self.apply_sparse(&sparse, elem, count, &mut out, what)?;
        }
        Ok(out)
    }

    fn apply_sparse(
        &self,
        sparse: &::gltf::accessor::sparse::Sparse<'_>,
        elem: usize,
        count: usize,
        out: &mut [u8],
        what: &str,
    ) -> Result<()> {
        use ::gltf::accessor::sparse::IndexType;
        let n = sparse.count();
        let idx = sparse.indices();
        let isize = match idx.index_type() {
            IndexType::U8 => 1,
            IndexType::U16 => 2,
            IndexType::U32 => 4,
        };
        let idx_bytes = self.view_bytes(&idx.view(), what)?;
        let idx_data = n
            .checked_mul(isize)
            .and_then(|len| idx.offset().checked_add(len).map(|end| (idx.offset(), end)))
            .and_then(|(s, e)| idx_bytes.get(s..e))
            .ok_or_else(|| {
                self.bad(format!("{what}: sparse indices run past their buffer view"))
            })?;
        let values = sparse.values();
        let val_bytes = self.view_bytes(&values.view(), what)?;
        let val_data = n
            .checked_mul(elem)
            .and_then(|len| {
                values
                    .offset()
                    .checked_add(len)
                    .map(|end| (values.offset(), end))
            })
            .and_then(|(s, e)| val_bytes.get(s..e))
            .ok_or_else(|| self.bad(format!("{what}: sparse values run past their buffer view")))?;
        for (k, (ib, vb)) in idx_data
            .chunks_exact(isize)
            .zip(val_data.chunks_exact(elem))
            .enumerate()
        {
            let i = match ib {
                [a] => *a as usize,
                [a, b] => u16::from_le_bytes([*a, *b]) as usize,
                [a, b, c, d] => u32::from_le_bytes([*a, *b, *c, *d]) as usize,
                _ => usize::MAX,
            };
            if i >= count {
                return Err(self.bad(format!(
                    "{what}: sparse entry {k} targets element {i} of {count}"
                )));
            }
            out[i * elem..(i + 1) * elem].copy_from_slice(vb);
        }
        Ok(())
    }
}

/// The root nodes of the default scene, of the first scene if none is marked default, or (a
/// file without scenes) every node that is nobody's child.
fn root_nodes(doc: &::gltf::Document) -> Vec<usize> {
    if let Some(scene) = doc.default_scene().or_else(|| doc.scenes().next()) {
        return scene.nodes().map(|n| n.index()).collect();
    }
    let mut is_child = vec![false; doc.nodes().len()];
    for n in doc.nodes() {
        for c in n.children() {
            if let Some(flag) = is_child.get_mut(c.index()) {
                *flag = true;
            }
        }
    }
    (0..is_child.len()).filter(|&i| !is_child[i]).collect()
}

fn name_suffix(name: Option<&str>) -> String {
    name.map(|n| format!(" ({n:?})")).unwrap_or_default()
}

fn dims_of(d: ::gltf::accessor::Dimensions) -> Option<usize> {
    use ::gltf::accessor::Dimensions;
    match d {
        Dimensions::Scalar => Some(1),
        Dimensions::Vec2 => Some(2),
        Dimensions::Vec3 => Some(3),
        Dimensions::Vec4 => Some(4),
        _ => None,
    }
}

fn component_size(ty: ::gltf::accessor::DataType) -> usize {
    use ::gltf::accessor::DataType;
    match ty {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    }
}

/// A float or normalised integer component (glTF's normalisation rules).
fn component_value(ty: ::gltf::accessor::DataType, c: &[u8]) -> f32 {
    use ::gltf::accessor::DataType;
    match (ty, c) {
        (DataType::F32, [a, b, c, d]) => f32::from_le_bytes([*a, *b, *c, *d]),
        (DataType::U8, [a]) => *a as f32 / 255.0,
        (DataType::I8, [a]) => (*a as i8 as f32 / 127.0).max(-1.0),
        (DataType::U16, [a, b]) => u16::from_le_bytes([*a, *b]) as f32 / 65535.0,
        (DataType::I16, [a, b]) => (i16::from_le_bytes([*a, *b]) as f32 / 32767.0).max(-1.0),
        _ => 0.0,
    }
}
