//! The mesh fixes a glTF primitive gets after reading: strips and fans as triangle lists (one
//! winding), zero normals repaired, and flat shading for a primitive without normals.

use super::*;

/// Triangle list from a triangle list, strip or fan's vertex order.
pub(super) fn triangles(
    mode: ::gltf::mesh::Mode,
    order: &[u32],
) -> std::result::Result<Vec<u32>, String> {
    use ::gltf::mesh::Mode;
    let n = order.len();
    let mut out = Vec::new();
    match mode {
        Mode::Triangles => {
            if !n.is_multiple_of(3) {
                return Err(format!("{n} vertices is not a whole number of triangles"));
            }
            out.extend_from_slice(order);
        }
        Mode::TriangleStrip => {
            for i in 0..n.saturating_sub(2) {
                // Every other triangle of a strip is reversed to keep one winding.
                if i.is_multiple_of(2) {
                    out.extend_from_slice(&[order[i], order[i + 1], order[i + 2]]);
                } else {
                    out.extend_from_slice(&[order[i + 1], order[i], order[i + 2]]);
                }
            }
        }
        Mode::TriangleFan => {
            for i in 1..n.saturating_sub(1) {
                out.extend_from_slice(&[order[0], order[i], order[i + 1]]);
            }
        }
        other => return Err(format!("{other:?} is not a triangle mode")),
    }
    Ok(out)
}

/// Replaces zero normals by the area-weighted normal of the faces around the vertex.
pub(super) fn repair_normals(p: &mut Primitive) {
    if p.normals.iter().all(|n| *n != Vec3::ZERO) {
        return;
    }
    let mut acc = vec![Vec3::ZERO; p.positions.len()];
    for t in p.indices.chunks_exact(3) {
        let [a, b, c] = [t[0] as usize, t[1] as usize, t[2] as usize];
        let (Some(pa), Some(pb), Some(pc)) =
            (p.positions.get(a), p.positions.get(b), p.positions.get(c))
        else {
            continue;
        };
        let n = (*pb - *pa).cross(*pc - *pa);
        for v in [a, b, c] {
            if let Some(x) = acc.get_mut(v) {
                *x += n;
            }
        }
    }
    for (n, a) in p.normals.iter_mut().zip(acc) {
        if *n == Vec3::ZERO {
            *n = a.normalize_or_zero();
        }
    }
}

/// Gives every triangle its own three vertices with the face normal (glTF: a primitive without
/// normals is flat shaded).
pub(super) fn flatten(p: &mut Primitive) {
    let mut positions = Vec::with_capacity(p.indices.len());
    let mut normals = Vec::with_capacity(p.indices.len());
    let mut uvs = Vec::new();
    let mut colors = Vec::new();
    for t in p.indices.chunks_exact(3) {
        let v: Vec<usize> = t.iter().map(|&i| i as usize).collect();
        let pos: Vec<Vec3> = v
            .iter()
            .map(|&i| p.positions.get(i).copied().unwrap_or_default())
            .collect();
        let n = (pos[1] - pos[0]).cross(pos[2] - pos[0]).normalize_or_zero();
        for (k, &i) in v.iter().enumerate() {
            positions.push(pos[k]);
            normals.push(n);
            if !p.uvs.is_empty() {
                uvs.push(p.uvs.get(i).copied().unwrap_or_default());
            }
            if !p.colors.is_empty() {
                colors.push(p.colors.get(i).copied().unwrap_or(Vec4::ONE));
            }
        }
    }
    p.indices = (0..positions.len() as u32).collect();
    p.positions = positions;
    p.normals = normals;
    p.uvs = uvs;
    p.colors = colors;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strips_and_fans_become_lists_with_one_winding() {
        use ::gltf::mesh::Mode;
        assert_eq!(
            triangles(Mode::TriangleStrip, &[0, 1, 2, 3]).unwrap(),
            vec![0, 1, 2, 2, 1, 3]
        );
        assert_eq!(
            triangles(Mode::TriangleFan, &[0, 1, 2, 3]).unwrap(),
            vec![0, 1, 2, 0, 2, 3]
        );
        assert!(triangles(Mode::Triangles, &[0, 1]).is_err());
    }
}
