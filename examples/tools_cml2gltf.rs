//! Converts a molecule in Chemical Markup Language (CML, as Avogadro ships them) into a
//! ball-and-stick glTF binary (`.glb`) for a 3-D model layer.
//!
//! ```text
//! cargo run --release --example tools_cml2gltf -- caffeine.cml assets/models/caffeine.glb
//! ```
//!
//! Each atom is a sphere coloured by element (CPK-like colours) with a radius proportional to its
//! covalent radius; each bond is two half-cylinders, each coloured like the atom it touches;
//! double and triple bonds are two or three thinner parallel cylinders. Coordinates stay in
//! ångström (1 glTF unit = 1 Å), the molecule's own axes; place and scale it in the scene.
//!
//! Only what CML molecules files need is read: `<atom id elementType x3 y3 z3>` and
//! `<bond atomRefs2 order>` elements (no general XML parser: attributes in double or single
//! quotes, self-closing or not).

use std::collections::HashMap;
use std::f32::consts::PI;
use std::process::ExitCode;

use glam::{Quat, Vec3};

struct Atom {
    element: String,
    position: Vec3,
}

struct Bond {
    a: usize,
    b: usize,
    order: u32,
}

/// The attributes of every `<tag ...>` element, in document order.
fn elements(xml: &str, tag: &str) -> Vec<HashMap<String, String>> {
    let mut out = Vec::new();
    let open = format!("<{tag}");
    let mut rest = xml;
    while let Some(start) = rest.find(&open) {
        let after = &rest[start + open.len()..];
        // `<atomArray` starts with `<atom` too: the tag name must end here.
        if !after.starts_with(|c: char| c.is_whitespace() || c == '/' || c == '>') {
            rest = after;
            continue;
        }
        let Some(end) = after.find('>') else { break };
        out.push(attributes(&after[..end]));
        rest = &after[end..];
    }
    out
}

fn attributes(s: &str) -> HashMap<String, String> {
    let mut map = HashMap::new();
    let mut rest = s;
    while let Some(eq) = rest.find('=') {
        let name = rest[..eq].trim().trim_start_matches('/').to_string();
        let value_part = rest[eq + 1..].trim_start();
        let Some(quote) = value_part
            .chars()
            .next()
            .filter(|c| *c == '"' || *c == '\'')
        else {
            break;
        };
        let Some(close) = value_part[1..].find(quote) else {
            break;
        };
        map.insert(
            name.rsplit(char::is_whitespace)
                .next()
                .unwrap_or("")
                .to_string(),
            value_part[1..1 + close].to_string(),
        );
        rest = &value_part[close + 2..];
    }
    map
}

fn parse(xml: &str) -> Result<(Vec<Atom>, Vec<Bond>), String> {
    let mut atoms = Vec::new();
    let mut ids = HashMap::new();
    for (i, a) in elements(xml, "atom").into_iter().enumerate() {
        let get = |k: &str| -> Result<f32, String> {
            a.get(k)
                .ok_or_else(|| format!("atom {i} has no {k}"))?
                .parse::<f32>()
                .map_err(|e| format!("atom {i}: bad {k}: {e}"))
                .and_then(|v| {
                    if v.is_finite() {
                        Ok(v)
                    } else {
                        Err(format!("atom {i}: {k} is not finite"))
                    }
                })
        };
        let position = Vec3::new(get("x3")?, get("y3")?, get("z3")?);
        let element = a
            .get("elementType")
            .cloned()
            .ok_or_else(|| format!("atom {i} has no elementType"))?;
        if let Some(id) = a.get("id") {
            ids.insert(id.clone(), atoms.len());
        }
        atoms.push(Atom { element, position });
    }
    if atoms.is_empty() {
        return Err("no <atom> with 3-D coordinates (x3, y3, z3)".into());
    }
    let mut bonds = Vec::new();
    for (i, b) in elements(xml, "bond").into_iter().enumerate() {
        let refs = b
            .get("atomRefs2")
            .ok_or_else(|| format!("bond {i} has no atomRefs2"))?;
        let ends: Vec<&str> = refs.split_whitespace().collect();
        let [ra, rb] = ends[..] else {
            return Err(format!("bond {i}: atomRefs2 {refs:?} must name two atoms"));
        };
        let find = |r: &str| {
            ids.get(r)
                .copied()
                .ok_or_else(|| format!("bond {i} refers to unknown atom {r:?}"))
        };
        let order = match b.get("order").map(String::as_str) {
            Some("2") | Some("D") => 2,
            Some("3") | Some("T") => 3,
            _ => 1,
        };
        bonds.push(Bond {
            a: find(ra)?,
            b: find(rb)?,
            order,
        });
    }
    Ok((atoms, bonds))
}

/// sRGB colour and covalent radius (Å) of an element.
fn element_style(e: &str) -> ([u8; 3], f32) {
    match e {
        "H" => ([235, 235, 235], 0.31),
        "C" => ([80, 80, 80], 0.76),
        "N" => ([48, 80, 248], 0.71),
        "O" => ([230, 25, 25], 0.66),
        "F" | "Cl" => ([40, 220, 40], 0.64),
        "S" => ([240, 200, 30], 1.05),
        "P" => ([255, 128, 0], 1.07),
        "Br" => ([160, 40, 40], 1.20),
        "I" => ([148, 0, 148], 1.39),
        _ => ([255, 120, 200], 1.0),
    }
}

fn srgb_to_linear(v: u8) -> f32 {
    let v = v as f32 / 255.0;
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// A unit sphere (positions double as normals) and a unit cylinder along +Y from 0 to 1.
struct Geometry {
    positions: Vec<f32>,
    normals: Vec<f32>,
    indices: Vec<u16>,
}

fn sphere(segments: u32, rings: u32) -> Geometry {
    let mut g = Geometry {
        positions: vec![],
        normals: vec![],
        indices: vec![],
    };
    for r in 0..=rings {
        let theta = PI * r as f32 / rings as f32;
        for s in 0..=segments {
            let phi = 2.0 * PI * s as f32 / segments as f32;
            let n = Vec3::new(
                theta.sin() * phi.cos(),
                theta.cos(),
                -theta.sin() * phi.sin(),
            );
            g.positions.extend_from_slice(&n.to_array());
            g.normals.extend_from_slice(&n.to_array());
        }
    }
    let row = segments + 1;
    for r in 0..rings {
        for s in 0..segments {
            let (a, b) = (r * row + s, (r + 1) * row + s);
            // Counter-clockwise seen from outside.
            g.indices
                .extend([a, b, a + 1, a + 1, b, b + 1].map(|i| i as u16));
        }
    }
    g
}

fn cylinder(segments: u32) -> Geometry {
    let mut g = Geometry {
        positions: vec![],
        normals: vec![],
        indices: vec![],
    };
    for s in 0..=segments {
        let phi = 2.0 * PI * s as f32 / segments as f32;
        let n = Vec3::new(phi.cos(), 0.0, -phi.sin());
        for y in [0.0, 1.0] {
            g.positions.extend_from_slice(&[n.x, y, n.z]);
            g.normals.extend_from_slice(&n.to_array());
        }
    }
    for s in 0..segments {
        let (a, b) = (2 * s, 2 * s + 2);
        g.indices
            .extend([a, b, a + 1, a + 1, b, b + 1].map(|i| i as u16));
    }
    g
}

/// Appends `bytes` to the binary buffer at a 4-byte boundary; returns (offset, length).
fn push(bin: &mut Vec<u8>, bytes: &[u8]) -> (usize, usize) {
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let off = bin.len();
    bin.extend_from_slice(bytes);
    (off, bytes.len())
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn u16_bytes(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn build_glb(atoms: &[Atom], bonds: &[Bond], name: &str) -> Vec<u8> {
    let mut bin = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut add_geometry = |g: &Geometry| -> (usize, usize, usize) {
        let base = accessors.len();
        let (po, pl) = push(&mut bin, &f32_bytes(&g.positions));
        let (no, nl) = push(&mut bin, &f32_bytes(&g.normals));
        let (io, il) = push(&mut bin, &u16_bytes(&g.indices));
        let vcount = g.positions.len() / 3;
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in g.positions.chunks_exact(3) {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let v = views.len();
        views.push(format!(
            r#"{{"buffer":0,"byteOffset":{po},"byteLength":{pl},"target":34962}}"#
        ));
        views.push(format!(
            r#"{{"buffer":0,"byteOffset":{no},"byteLength":{nl},"target":34962}}"#
        ));
        views.push(format!(
            r#"{{"buffer":0,"byteOffset":{io},"byteLength":{il},"target":34963}}"#
        ));
        accessors.push(format!(
            r#"{{"bufferView":{v},"componentType":5126,"count":{vcount},"type":"VEC3","min":[{},{},{}],"max":[{},{},{}]}}"#,
            lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
        ));
        accessors.push(format!(
            r#"{{"bufferView":{},"componentType":5126,"count":{vcount},"type":"VEC3"}}"#,
            v + 1
        ));
        accessors.push(format!(
            r#"{{"bufferView":{},"componentType":5123,"count":{},"type":"SCALAR"}}"#,
            v + 2,
            g.indices.len()
        ));
        (base, base + 1, base + 2)
    };
    let sph = add_geometry(&sphere(24, 16));
    let cyl = add_geometry(&cylinder(16));

    // One material per element, and a sphere and a cylinder mesh per material.
    let mut elements: Vec<&str> = atoms.iter().map(|a| a.element.as_str()).collect();
    elements.sort();
    elements.dedup();
    let mut materials = Vec::new();
    let mut meshes = Vec::new();
    for e in &elements {
        let (rgb, _) = element_style(e);
        let [r, g, b] = rgb.map(srgb_to_linear);
        materials.push(format!(
            r#"{{"name":"{e}","pbrMetallicRoughness":{{"baseColorFactor":[{r},{g},{b},1.0],"metallicFactor":0.0,"roughnessFactor":0.6}}}}"#
        ));
        let m = materials.len() - 1;
        for (kind, (p, n, i)) in [("atom", sph), ("bond", cyl)] {
            meshes.push(format!(
                r#"{{"name":"{kind} {e}","primitives":[{{"attributes":{{"POSITION":{p},"NORMAL":{n}}},"indices":{i},"material":{m}}}]}}"#
            ));
        }
    }
    let mesh_of = |e: &str, bond: bool| {
        elements.iter().position(|x| *x == e).unwrap_or(0) * 2 + bond as usize
    };

    let mut nodes = Vec::new();
    for (i, a) in atoms.iter().enumerate() {
        let (_, cov) = element_style(&a.element);
        let r = 0.22 + 0.25 * cov;
        let p = a.position;
        nodes.push(format!(
            r#"{{"name":"{} {}","mesh":{},"translation":[{},{},{}],"scale":[{r},{r},{r}]}}"#,
            a.element,
            i + 1,
            mesh_of(&a.element, false),
            p.x,
            p.y,
            p.z
        ));
    }
    for bond in bonds {
        let (pa, pb) = (atoms[bond.a].position, atoms[bond.b].position);
        let d = pb - pa;
        let len = d.length();
        if len < 1e-4 {
            continue;
        }
        let dir = d / len;
        let rot = Quat::from_rotation_arc(Vec3::Y, dir);
        // Parallel strands for multiple bonds, offset perpendicular to the bond.
        let side = dir.any_orthonormal_vector();
        let (radius, spacing) = match bond.order {
            1 => (0.09, 0.0),
            2 => (0.06, 0.09),
            _ => (0.05, 0.11),
        };
        for strand in 0..bond.order {
            let offset = side * spacing * (strand as f32 - (bond.order - 1) as f32 * 0.5);
            for (start, atom) in [(pa, bond.a), (pa + d * 0.5, bond.b)] {
                let t = start + offset;
                nodes.push(format!(
                    r#"{{"mesh":{},"translation":[{},{},{}],"rotation":[{},{},{},{}],"scale":[{radius},{},{radius}]}}"#,
                    mesh_of(&atoms[atom].element, true),
                    t.x,
                    t.y,
                    t.z,
                    rot.x,
                    rot.y,
                    rot.z,
                    rot.w,
                    len * 0.5
                ));
            }
        }
    }
    let roots: Vec<String> = (0..nodes.len()).map(|i| i.to_string()).collect();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let json = format!(
        r#"{{"asset":{{"version":"2.0","generator":"bevy_layered_ibr cml2gltf","copyright":"{name}: see assets/models/README.md"}},"scene":0,"scenes":[{{"nodes":[{}]}}],"nodes":[{}],"meshes":[{}],"materials":[{}],"accessors":[{}],"bufferViews":[{}],"buffers":[{{"byteLength":{}}}]}}"#,
        roots.join(","),
        nodes.join(","),
        meshes.join(","),
        materials.join(","),
        accessors.join(","),
        views.join(","),
        bin.len()
    );
    let mut json = json.into_bytes();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

/// Converts a Chemical Markup Language molecule into a binary glTF of balls and sticks.
#[derive(clap::Parser, Debug)]
struct Cli {
    /// The molecule (.cml).
    input: String,
    /// The binary glTF to write (.glb).
    output: String,
}

fn main() -> ExitCode {
    let Cli { input, output } = clap::Parser::parse();
    let (input, output) = (&input, &output);
    let xml = match std::fs::read_to_string(input) {
        Ok(x) => x,
        Err(e) => {
            eprintln!("cannot read {input}: {e}");
            return ExitCode::FAILURE;
        }
    };
    let (atoms, bonds) = match parse(&xml) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("{input}: {e}");
            return ExitCode::FAILURE;
        }
    };
    let name = std::path::Path::new(input)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let glb = build_glb(&atoms, &bonds, &name);
    if let Err(e) = std::fs::write(output, &glb) {
        eprintln!("cannot write {output}: {e}");
        return ExitCode::FAILURE;
    }
    // Read it back with the crate's loader: the converter's output must be a valid model.
    match bevy_layered_ibr::layer::model::Model::load(output) {
        Ok(m) => {
            println!(
                "{output}: {} atoms, {} bonds -> {} triangles, {} bytes",
                atoms.len(),
                bonds.len(),
                m.triangle_count(),
                glb.len()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("the written file does not load: {e}");
            ExitCode::FAILURE
        }
    }
}
