//! Epipolar and trifocal geometry against reference vectors (OpenCV on real matches, exact
//! synthetic tensors), synthetic scenes with known answers, and property tests.

use bevy_layered_ibr::camera::{Camera, Intrinsics, Pose, rotation};
use bevy_layered_ibr::error::IbrError;
use bevy_layered_ibr::geometry::*;
use glam::{DMat3, DVec2, DVec3};
use proptest::prelude::*;

/// A minimal JSON reader for the reference files (objects, arrays, numbers, strings, literals).
mod json {
    #[derive(Debug, Clone)]
    pub enum Value {
        /// `true`, `false` or `null`: the reference files only carry them in places not read.
        Literal,
        Num(f64),
        Str(String),
        Arr(Vec<Value>),
        Obj(Vec<(String, Value)>),
    }

    pub fn parse(s: &str) -> Value {
        let mut p = Parser {
            b: s.as_bytes(),
            i: 0,
        };
        let v = p.value();
        p.ws();
        assert_eq!(p.i, p.b.len(), "trailing characters in JSON");
        v
    }

    struct Parser<'a> {
        b: &'a [u8],
        i: usize,
    }

    impl Parser<'_> {
        fn ws(&mut self) {
            while self.i < self.b.len() && self.b[self.i].is_ascii_whitespace() {
                self.i += 1;
            }
        }

        fn eat(&mut self, c: u8) {
            self.ws();
            assert_eq!(
                self.b[self.i], c,
                "JSON: expected '{}' at {}",
                c as char, self.i
            );
            self.i += 1;
        }

        fn peek(&mut self) -> u8 {
            self.ws();
            self.b[self.i]
        }

        fn value(&mut self) -> Value {
            match self.peek() {
                b'{' => {
                    self.eat(b'{');
                    let mut out = Vec::new();
                    if self.peek() != b'}' {
                        loop {
                            let Value::Str(k) = self.value() else {
                                panic!("JSON: key")
                            };
                            self.eat(b':');
                            out.push((k, self.value()));
                            if self.peek() == b',' {
                                self.eat(b',');
                            } else {
                                break;
                            }
                        }
                    }
                    self.eat(b'}');
                    Value::Obj(out)
                }
                b'[' => {
                    self.eat(b'[');
                    let mut out = Vec::new();
                    if self.peek() != b']' {
                        loop {
                            out.push(self.value());
                            if self.peek() == b',' {
                                self.eat(b',');
                            } else {
                                break;
                            }
                        }
                    }
                    self.eat(b']');
                    Value::Arr(out)
                }
                b'"' => {
                    self.i += 1;
                    let mut s = String::new();
                    while self.b[self.i] != b'"' {
                        if self.b[self.i] == b'\\' {
                            self.i += 1;
                            s.push(match self.b[self.i] {
                                b'n' => '\n',
                                b't' => '\t',
                                c => c as char,
                            });
                        } else {
                            s.push(self.b[self.i] as char);
                        }
                        self.i += 1;
                    }
                    self.i += 1;
                    Value::Str(s)
                }
                b't' | b'f' | b'n' => {
                    let word: String = self.b[self.i..]
                        .iter()
                        .take_while(|c| c.is_ascii_alphabetic())
                        .map(|c| *c as char)
                        .collect();
                    self.i += word.len();
                    match word.as_str() {
                        "true" | "false" | "null" => Value::Literal,
                        w => panic!("JSON: unknown literal {w}"),
                    }
                }
                _ => {
                    let start = self.i;
                    while self.i < self.b.len()
                        && matches!(
                            self.b[self.i],
                            b'0'..=b'9' | b'-' | b'+' | b'.' | b'e' | b'E'
                        )
                    {
                        self.i += 1;
                    }
                    let text = std::str::from_utf8(&self.b[start..self.i]).unwrap();
                    Value::Num(
                        text.parse()
                            .unwrap_or_else(|_| panic!("JSON number {text}")),
                    )
                }
            }
        }
    }

    impl Value {
        pub fn get(&self, key: &str) -> &Value {
            match self {
                Value::Obj(kv) => {
                    &kv.iter()
                        .find(|(k, _)| k == key)
                        .unwrap_or_else(|| panic!("no {key}"))
                        .1
                }
                _ => panic!("not an object"),
            }
        }

        pub fn arr(&self) -> &[Value] {
            match self {
                Value::Arr(a) => a,
                _ => panic!("not an array"),
            }
        }

        pub fn num(&self) -> f64 {
            match self {
                Value::Num(v) => *v,
                _ => panic!("not a number"),
            }
        }

        pub fn nums(&self) -> Vec<f64> {
            self.arr().iter().map(Value::num).collect()
        }
    }
}

use json::Value;

fn load(name: &str) -> Value {
    let path = format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"));
    json::parse(&std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}")))
}

/// A 3x3 matrix stored row by row.
fn mat3(v: &Value) -> DMat3 {
    let r: Vec<Vec<f64>> = v.arr().iter().map(Value::nums).collect();
    DMat3::from_cols(
        DVec3::new(r[0][0], r[1][0], r[2][0]),
        DVec3::new(r[0][1], r[1][1], r[2][1]),
        DVec3::new(r[0][2], r[1][2], r[2][2]),
    )
}

fn vec3(v: &Value) -> DVec3 {
    let n = v.nums();
    DVec3::new(n[0], n[1], n[2])
}

fn points(v: &Value) -> Vec<DVec2> {
    v.arr()
        .iter()
        .map(|p| {
            let n = p.nums();
            DVec2::new(n[0], n[1])
        })
        .collect()
}

/// A tensor stored as T[i][j][k].
fn tensor(v: &Value) -> Trifocal {
    let mut t = Trifocal::ZERO;
    for (i, a) in v.arr().iter().enumerate() {
        for (j, b) in a.arr().iter().enumerate() {
            for (k, c) in b.nums().into_iter().enumerate() {
                t.t[i][j][k] = c;
            }
        }
    }
    t
}

fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    )
}

fn max_abs(m: DMat3) -> f64 {
    m.to_cols_array()
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max)
}

/// Unit-norm F difference up to sign.
fn f_distance(a: &DMat3, b: &DMat3) -> f64 {
    let n = |m: &DMat3| *m * (1.0 / m.to_cols_array().iter().map(|v| v * v).sum::<f64>().sqrt());
    let (a, b) = (n(a), n(b));
    max_abs(a - b).min(max_abs(a + b))
}

fn rotation_angle_deg(a: &DMat3, b: &DMat3) -> f64 {
    let r = *a * b.transpose();
    let c = ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

// ---------------------------------------------------------------------------------------------
// Synthetic scenes

/// SplitMix64 with uniform and Gaussian draws, so that scenes are reproducible.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn gauss(&mut self) -> f64 {
        let u = self.uniform(1e-12, 1.0);
        let v = self.uniform(0.0, 1.0);
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

const W: f64 = 640.0;
const H: f64 = 480.0;

fn inside(p: DVec2) -> bool {
    p.x >= 0.0 && p.x <= W && p.y >= 0.0 && p.y <= H
}

/// Camera 1 at the origin; camera 2 one unit to the right, verging about 12 degrees inward and
/// looking 1 unit higher than camera 1's axis at 6 units, so the axes are skew (focal length
/// recoverable).
fn verging_pair(f1: f64, f2: f64) -> (Camera, Camera) {
    let c1 = Camera::new(
        Intrinsics::new(f1, DVec2::new(320.0, 240.0)),
        Pose::IDENTITY,
    );
    let pose2 = Pose::look_at(
        DVec3::new(1.2, 0.3, 0.2),
        DVec3::new(0.0, 1.0, 6.0),
        DVec3::new(0.05, 1.0, 0.0),
    )
    .unwrap();
    let c2 = Camera::new(Intrinsics::new(f2, DVec2::new(310.0, 250.0)), pose2);
    (c1, c2)
}

/// Random scene points seen by both cameras, with their exact projections.
fn scene(c1: &Camera, c2: &Camera, n: usize, rng: &mut Rng) -> (Vec<DVec3>, Vec<Match>) {
    let mut pts = Vec::new();
    let mut matches = Vec::new();
    while matches.len() < n {
        let x = DVec3::new(
            rng.uniform(-2.0, 2.0),
            rng.uniform(-1.5, 1.5),
            rng.uniform(4.0, 10.0),
        );
        if let (Some(a), Some(b)) = (c1.project(x), c2.project(x))
            && inside(a)
            && inside(b)
        {
            pts.push(x);
            matches.push((a, b));
        }
    }
    (pts, matches)
}

fn noisy(m: &Match, sigma: f64, rng: &mut Rng) -> Match {
    (
        m.0 + sigma * DVec2::new(rng.gauss(), rng.gauss()),
        m.1 + sigma * DVec2::new(rng.gauss(), rng.gauss()),
    )
}

// ---------------------------------------------------------------------------------------------
// Trifocal reference vectors

struct Synthetic {
    k: DMat3,
    r12: DMat3,
    t12: DVec3,
    r23: DMat3,
    t23: DVec3,
    x1: Vec<DVec2>,
    x2: Vec<DVec2>,
    x3: Vec<DVec2>,
    f12: DMat3,
    seed: Trifocal,
    updated: Trifocal,
}

fn synthetic() -> Synthetic {
    let v = load("trifocal_synthetic.json");
    Synthetic {
        k: mat3(v.get("K")),
        r12: mat3(v.get("R12")),
        t12: vec3(v.get("t12")),
        r23: mat3(v.get("R23")),
        t23: vec3(v.get("t23")),
        x1: points(v.get("x1")),
        x2: points(v.get("x2")),
        x3: points(v.get("x3")),
        f12: mat3(v.get("F12")),
        seed: tensor(v.get("seed_tensor_122")),
        updated: tensor(v.get("tensor_updated")),
    }
}

#[test]
fn seed_and_avidan_shashua_update_match_the_reference_tensors() {
    let s = synthetic();
    let kinv = s.k.inverse();
    let a = s.k * s.r12 * kinv;
    let a4 = s.k * s.t12;
    let seed = Trifocal::seed(a, a4);
    let d_seed = seed.distance_up_to_scale(&s.seed);
    let updated = seed.avidan_shashua(&a, &(s.k * s.r23 * kinv), &(s.k * s.t23));
    let d_updated = updated.distance_up_to_scale(&s.updated);
    eprintln!("seed vs file {d_seed:.2e}, updated vs file {d_updated:.2e}");
    assert!(d_seed < 1e-10, "{d_seed}");
    assert!(d_updated < 1e-10, "{d_updated}");
    // The update is the tensor of the moved camera itself.
    let b = s.k * s.r23 * s.r12 * kinv;
    let b4 = s.k * (s.r23 * s.t12 + s.t23);
    let direct = Trifocal::from_cameras((a, a4), (b, b4));
    assert!(direct.distance_up_to_scale(&updated) < 1e-12);
    // The fundamental matrix implied by the tensor is the file's.
    let f = updated.fundamental_12().unwrap();
    let d_f = f_distance(&f, &s.f12);
    assert!(d_f < 1e-6, "{d_f}");
}

#[test]
fn transfer_through_the_updated_tensor_gives_the_third_view() {
    let s = synthetic();
    let kinv = s.k.inverse();
    let a = s.k * s.r12 * kinv;
    let a4 = s.k * s.t12;
    let mine = Trifocal::seed(a, a4).avidan_shashua(&a, &(s.k * s.r23 * kinv), &(s.k * s.t23));
    let mut worst = (0.0f64, 0.0f64);
    for i in 0..s.x1.len() {
        let from_file = s.updated.transfer(s.x1[i], s.x2[i], &s.f12).unwrap();
        let from_mine = mine.transfer(s.x1[i], s.x2[i], &s.f12).unwrap();
        worst.0 = worst.0.max((from_file - s.x3[i]).length());
        worst.1 = worst.1.max((from_mine - s.x3[i]).length());
    }
    eprintln!(
        "transfer error: file tensor {:.2e} px, own tensor {:.2e} px",
        worst.0, worst.1
    );
    // The file prints the tensor with 12 decimals, which leaves its smallest entries (1e-5) with
    // 7 significant digits: about 1e-7 px through the file's own numbers (numpy agrees), while
    // the tensor computed here from the file's cameras transfers to 1e-10 px.
    assert!(worst.1 < 1e-9, "{worst:?}");
    assert!(worst.0 < 1e-6, "{worst:?}");
    // The seed tensor transfers into view 2 itself.
    let seed = Trifocal::seed(a, a4);
    for i in 0..s.x1.len() {
        let back = seed.transfer(s.x1[i], s.x2[i], &s.f12).unwrap();
        assert!((back - s.x2[i]).length() < 1e-9);
    }
}

#[test]
fn tensor_from_the_reference_triplets_transfers_exactly() {
    let s = synthetic();
    let triplets: Vec<Triplet> = (0..s.x1.len())
        .map(|i| (s.x1[i], s.x2[i], s.x3[i]))
        .collect();
    let t = Trifocal::from_triplets(&triplets).unwrap();
    let d = t.distance_up_to_scale(&s.updated);
    let f12 = t.fundamental_12().unwrap();
    let worst = (0..s.x1.len())
        .map(|i| (t.transfer(s.x1[i], s.x2[i], &f12).unwrap() - s.x3[i]).length())
        .fold(0.0, f64::max);
    eprintln!("from_triplets: tensor distance {d:.2e}, transfer error {worst:.2e} px");
    assert!(worst < 1e-6, "{worst}");
    assert!(d < 1e-6, "{d}");
    // Seven triplets are enough.
    let t7 = Trifocal::from_triplets(&triplets[..7]).unwrap();
    let worst7 = (7..s.x1.len())
        .map(|i| (t7.transfer(s.x1[i], s.x2[i], &s.f12).unwrap() - s.x3[i]).length())
        .fold(0.0, f64::max);
    assert!(worst7 < 1e-6, "{worst7}");
    // Too few, or non-finite.
    assert!(
        matches!(Trifocal::from_triplets(&triplets[..6]), Err(IbrError::Degenerate(m)) if m.contains('6'))
    );
    let mut bad = triplets.clone();
    bad[3].2.y = f64::NAN;
    assert!(matches!(
        Trifocal::from_triplets(&bad),
        Err(IbrError::NonFinite(_))
    ));
}

// ---------------------------------------------------------------------------------------------
// Leuven: real matches against OpenCV 5.1

struct Leuven {
    matches: Vec<Match>,
    mask: Vec<bool>,
    f: DMat3,
    k: DMat3,
    r: DMat3,
    t: DVec3,
}

fn leuven() -> Leuven {
    let v = load("fundamental_leuven.json");
    let matches = v
        .get("matches_x1y1x2y2")
        .arr()
        .iter()
        .map(|m| {
            let n = m.nums();
            (DVec2::new(n[0], n[1]), DVec2::new(n[2], n[3]))
        })
        .collect();
    let mask = v
        .get("ransac_inlier_mask_1px")
        .nums()
        .iter()
        .map(|m| *m != 0.0)
        .collect();
    Leuven {
        matches,
        mask,
        f: mat3(v.get("F_8point_on_inliers")),
        k: mat3(v.get("K")),
        r: mat3(v.get("R_2_from_1")),
        t: vec3(v.get("t_2_from_1_unit")),
    }
}

fn inliers_of(matches: &[Match], mask: &[bool]) -> Vec<Match> {
    matches
        .iter()
        .zip(mask)
        .filter(|(_, k)| **k)
        .map(|(m, _)| *m)
        .collect()
}

#[test]
fn leuven_eight_point_on_opencv_inliers_is_opencv_f() {
    let l = leuven();
    let inl = inliers_of(&l.matches, &l.mask);
    assert_eq!(inl.len(), 198);
    let f = fundamental_8point(&inl).unwrap();
    let d = f_distance(&f, &l.f);
    // Epipolar lines of both in pixels, over the inliers.
    let line_diff = inl
        .iter()
        .map(|m| {
            let a = epipolar_line(&f, m.0).dot(m.1.extend(1.0));
            let b = epipolar_line(&l.f, m.0).dot(m.1.extend(1.0));
            (a - b).abs()
        })
        .fold(0.0, f64::max);
    let mean_sampson =
        |f: &DMat3| inl.iter().map(|m| sampson_distance(f, m)).sum::<f64>() / inl.len() as f64;
    let (mine, theirs) = (mean_sampson(&f), mean_sampson(&l.f));
    eprintln!(
        "Leuven 8-point on OpenCV inliers: max |F - F_cv| {d:.2e}, max epipolar distance \
         difference {line_diff:.2e} px, mean Sampson {mine:.4} px (OpenCV's F {theirs:.4} px)"
    );
    // Same algorithm on the same points: equal to the precision the file's F is printed with.
    assert!(d < 1e-8, "{d}");
    assert!(line_diff < 1e-3, "{line_diff}");
    assert!((mine - theirs).abs() < 1e-4);
}

#[test]
fn leuven_ransac_finds_opencv_inliers_and_pose() {
    let l = leuven();
    let fit = fundamental_ransac(&l.matches, &RansacOptions::default()).unwrap();
    let both = fit
        .inliers
        .iter()
        .zip(&l.mask)
        .filter(|(a, b)| **a && **b)
        .count();
    let either = fit
        .inliers
        .iter()
        .zip(&l.mask)
        .filter(|(a, b)| **a || **b)
        .count();
    let jaccard = both as f64 / either as f64;
    let inl = inliers_of(&l.matches, &fit.inliers);
    let mean_sampson =
        inl.iter().map(|m| sampson_distance(&fit.f, m)).sum::<f64>() / inl.len() as f64;
    // The OpenCV inliers measured against our F.
    let cv_inl = inliers_of(&l.matches, &l.mask);
    let cv_mean = cv_inl
        .iter()
        .map(|m| sampson_distance(&fit.f, m))
        .sum::<f64>()
        / cv_inl.len() as f64;
    let e = essential_from_fundamental(&fit.f, &l.k, &l.k);
    let pose = relative_pose(&e, &l.k, &l.k, &inl).unwrap();
    let rot_err = rotation_angle_deg(&pose.rotation, &l.r);
    let t_err = pose
        .translation
        .dot(l.t)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    eprintln!(
        "Leuven RANSAC: {} inliers (OpenCV 198), {both} in common, Jaccard {jaccard:.3}; mean \
         Sampson {mean_sampson:.3} px on ours, {cv_mean:.3} px on OpenCV's; |F - F_cv| {:.2e}; \
         rotation error {rot_err:.3} deg, translation angle {t_err:.3} deg",
        fit.inlier_count,
        f_distance(&fit.f, &l.f)
    );
    assert_eq!(fit.inlier_count, fit.inliers.iter().filter(|k| **k).count());
    assert!(jaccard > 0.9, "{jaccard}");
    assert!(mean_sampson < 0.5);
    assert!(cv_mean < 1.0);
    assert!(rot_err < 1.0, "{rot_err}");
    assert!(t_err < 3.0, "{t_err}");
    // The same seed gives the same answer.
    let again = fundamental_ransac(&l.matches, &RansacOptions::default()).unwrap();
    assert_eq!(again, fit);
}

// ---------------------------------------------------------------------------------------------
// Fundamental matrix on synthetic scenes

#[test]
fn eight_point_recovers_f_from_exact_matches() {
    let (c1, c2) = verging_pair(700.0, 720.0);
    let mut rng = Rng(1);
    let (_, matches) = scene(&c1, &c2, 50, &mut rng);
    let truth = fundamental_from_cameras(&c1, &c2).unwrap();
    let f = fundamental_8point(&matches).unwrap();
    let worst = matches
        .iter()
        .map(|m| sampson_distance(&f, m))
        .fold(0.0, f64::max);
    let d = f_distance(&f, &truth);
    eprintln!("8-point exact: max Sampson {worst:.2e} px, |F - F_true| {d:.2e}");
    assert!(worst < 1e-8, "{worst}");
    assert!(d < 1e-9, "{d}");
    // Rank 2, and the epipoles are the projected centres.
    let (e1, e2) = epipoles(&f).unwrap();
    assert!(
        e1.cross(c1.project_homogeneous(c2.center()).normalize())
            .length()
            < 1e-8
    );
    assert!(
        e2.cross(c2.project_homogeneous(c1.center()).normalize())
            .length()
            < 1e-8
    );
    assert!(f.determinant().abs() < 1e-15);
    // Exactly eight matches suffice.
    let f8 = fundamental_8point(&matches[..8]).unwrap();
    let worst8 = matches
        .iter()
        .map(|m| sampson_distance(&f8, m))
        .fold(0.0, f64::max);
    assert!(worst8 < 1e-6, "{worst8}");
}

#[test]
fn ransac_survives_noise_and_thirty_percent_outliers() {
    let (c1, c2) = verging_pair(700.0, 700.0);
    let mut rng = Rng(7);
    let (_, exact) = scene(&c1, &c2, 300, &mut rng);
    let truth = fundamental_from_cameras(&c1, &c2).unwrap();
    let mut matches = Vec::new();
    let mut is_inlier = Vec::new();
    for (i, m) in exact.iter().enumerate() {
        if i % 10 < 3 {
            // An outlier: the second point anywhere in the image.
            matches.push((m.0, DVec2::new(rng.uniform(0.0, W), rng.uniform(0.0, H))));
            is_inlier.push(sampson_distance(&truth, matches.last().unwrap()) < 1.5);
        } else {
            matches.push(noisy(m, 0.5, &mut rng));
            is_inlier.push(true);
        }
    }
    let opts = RansacOptions {
        threshold_px: 1.5,
        ..RansacOptions::default()
    };
    let fit = fundamental_ransac(&matches, &opts).unwrap();
    let true_in = is_inlier.iter().filter(|k| **k).count();
    let found = fit
        .inliers
        .iter()
        .zip(&is_inlier)
        .filter(|(a, b)| **a && **b)
        .count();
    let false_pos = fit
        .inliers
        .iter()
        .zip(&is_inlier)
        .filter(|(a, b)| **a && !**b)
        .count();
    let mean_noisy = (0..matches.len())
        .filter(|i| is_inlier[*i])
        .map(|i| sampson_distance(&fit.f, &matches[i]))
        .sum::<f64>()
        / true_in as f64;
    // Accuracy of F itself: the exact matches measured against the estimate.
    let mean_exact = (0..matches.len())
        .filter(|i| i % 10 >= 3)
        .map(|i| sampson_distance(&fit.f, &exact[i]))
        .sum::<f64>()
        / (0..matches.len()).filter(|i| i % 10 >= 3).count() as f64;
    eprintln!(
        "RANSAC: {found}/{true_in} true inliers found, {false_pos} outliers accepted; mean \
         Sampson of noisy inliers {mean_noisy:.3} px, of exact matches {mean_exact:.3} px"
    );
    assert!(found as f64 >= 0.95 * true_in as f64);
    assert_eq!(false_pos, 0);
    assert!(mean_noisy < 1.0);
    assert!(mean_exact < 0.3);
}

#[test]
fn bad_matches_are_errors_not_panics() {
    let (c1, c2) = verging_pair(700.0, 700.0);
    let mut rng = Rng(3);
    let (_, matches) = scene(&c1, &c2, 20, &mut rng);
    let too_few = fundamental_8point(&matches[..7]);
    assert!(
        matches!(&too_few, Err(IbrError::Degenerate(m)) if m.contains('7')),
        "{too_few:?}"
    );
    assert!(matches!(
        fundamental_ransac(&matches[..5], &RansacOptions::default()),
        Err(IbrError::Degenerate(_))
    ));
    // Collinear points in both images.
    let line: Vec<Match> = (0..20)
        .map(|i| {
            let s = i as f64;
            (
                DVec2::new(10.0 + 7.0 * s, 20.0 + 3.0 * s),
                DVec2::new(30.0 + 5.0 * s, 200.0 - 2.0 * s),
            )
        })
        .collect();
    let collinear = fundamental_8point(&line);
    assert!(
        matches!(&collinear, Err(IbrError::Degenerate(m)) if m.contains("20")),
        "{collinear:?}"
    );
    // Points of a single plane (a homography): F is not determined.
    let plane: Vec<Match> = (0..30)
        .map(|_| {
            let x = DVec3::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), 6.0);
            (c1.project(x).unwrap(), c2.project(x).unwrap())
        })
        .collect();
    assert!(matches!(
        fundamental_8point(&plane),
        Err(IbrError::Degenerate(_))
    ));
    // The same match repeated.
    assert!(matches!(
        fundamental_8point(&[matches[0]; 12]),
        Err(IbrError::Degenerate(_))
    ));
    let mut nan = matches.clone();
    nan[4].1.x = f64::NAN;
    assert!(matches!(fundamental_8point(&nan), Err(IbrError::NonFinite(m)) if m.contains('4')));
    assert!(matches!(
        fundamental_ransac(&nan, &RansacOptions::default()),
        Err(IbrError::NonFinite(_))
    ));
    let mut inf = matches.clone();
    inf[0].0.y = f64::INFINITY;
    assert!(matches!(
        fundamental_8point(&inf),
        Err(IbrError::NonFinite(_))
    ));
    let bad_opts = RansacOptions {
        threshold_px: -1.0,
        ..RansacOptions::default()
    };
    assert!(matches!(
        fundamental_ransac(&matches, &bad_opts),
        Err(IbrError::Invalid(_))
    ));
    let bad_conf = RansacOptions {
        confidence: 1.0,
        ..RansacOptions::default()
    };
    assert!(matches!(
        fundamental_ransac(&matches, &bad_conf),
        Err(IbrError::Invalid(_))
    ));
    let f = fundamental_from_cameras(&c1, &c2).unwrap();
    let k = c1.intrinsics.matrix();
    let e = essential_from_fundamental(&f, &k, &k);
    assert!(matches!(
        relative_pose(&e, &k, &k, &nan),
        Err(IbrError::NonFinite(_))
    ));
    assert!(matches!(
        relative_pose(&e, &k, &k, &[]),
        Err(IbrError::Degenerate(_))
    ));
    assert!(matches!(
        refine_focal(-1.0, &f, &matches, DVec2::ZERO, DVec2::ZERO),
        Err(IbrError::Invalid(_))
    ));
    assert!(matches!(
        refine_focal(700.0, &f, &nan, DVec2::ZERO, DVec2::ZERO),
        Err(IbrError::NonFinite(_))
    ));
}

#[test]
fn coincident_cameras_are_degenerate() {
    let (c1, _) = verging_pair(700.0, 700.0);
    // Rotated about its own centre: a pure homography, no epipolar geometry.
    let spun = Camera::new(
        c1.intrinsics,
        Pose::new(rotation(DVec3::Y, 0.2), DVec3::ZERO),
    );
    assert!(matches!(
        fundamental_from_cameras(&c1, &spun),
        Err(IbrError::Degenerate(_))
    ));
    assert!(matches!(
        fundamental_from_cameras(&c1, &c1),
        Err(IbrError::Degenerate(_))
    ));
    let k = c1.intrinsics.matrix();
    assert!(matches!(
        fundamental_from_relative_pose(&k, &k, &Pose::IDENTITY),
        Err(IbrError::Degenerate(_))
    ));
    // Matches of a rotation-only pair: the homography leaves F undetermined.
    let mut rng = Rng(5);
    let matches: Vec<Match> = (0..40)
        .filter_map(|_| {
            let x = DVec3::new(
                rng.uniform(-2.0, 2.0),
                rng.uniform(-1.5, 1.5),
                rng.uniform(4.0, 10.0),
            );
            Some((c1.project(x)?, spun.project(x)?))
        })
        .collect();
    assert!(matches!(
        fundamental_8point(&matches),
        Err(IbrError::Degenerate(_))
    ));
    // Triangulating with one camera twice has no finite answer.
    let p = c1.projection();
    assert!(triangulate(p, p, DVec2::new(100.0, 100.0), DVec2::new(100.0, 100.0)).is_none());
    let mut nan_cam = c1;
    nan_cam.pose.translation.x = f64::NAN;
    assert!(matches!(
        fundamental_from_cameras(&c1, &nan_cam),
        Err(IbrError::NonFinite(_))
    ));
}

// ---------------------------------------------------------------------------------------------
// Essential matrix and pose

#[test]
fn relative_pose_from_exact_f_is_the_true_pose() {
    let (c1, c2) = verging_pair(700.0, 700.0);
    let mut rng = Rng(11);
    let (pts, matches) = scene(&c1, &c2, 40, &mut rng);
    let f = fundamental_8point(&matches).unwrap();
    let (k1, k2) = (c1.intrinsics.matrix(), c2.intrinsics.matrix());
    let pose = relative_pose(
        &essential_from_fundamental(&f, &k1, &k2),
        &k1,
        &k2,
        &matches,
    )
    .unwrap();
    let truth = c1.relative_pose(&c2);
    let scale = truth.translation.length();
    assert!(rotation_angle_deg(&pose.rotation, &truth.rotation) < 1e-6);
    assert!((pose.translation - truth.translation / scale).length() < 1e-8);
    // Triangulation with that pose gives the scene up to the baseline's scale.
    let p1 = (k1, DVec3::ZERO);
    let p2 = (k2 * pose.rotation, k2 * pose.translation);
    for (x, m) in pts.iter().zip(&matches) {
        let got = triangulate(p1, p2, m.0, m.1).unwrap() * scale;
        assert!((got - *x).length() < 1e-6 * x.length(), "{got} vs {x}");
    }
    // Only one of the four decompositions has the points in front.
    let e = essential_from_fundamental(&f, &k1, &k2);
    let in_front: Vec<usize> = decompose_essential(&e)
        .iter()
        .map(|cand| {
            let q2 = (k2 * cand.rotation, k2 * cand.translation);
            matches
                .iter()
                .filter(|m| {
                    triangulate(p1, q2, m.0, m.1)
                        .is_some_and(|x| x.z > 0.0 && cand.transform_point(x).z > 0.0)
                })
                .count()
        })
        .collect();
    // The others put every point behind one camera or both (the twisted pair, the reflection).
    assert_eq!(
        in_front.iter().filter(|n| **n == matches.len()).count(),
        1,
        "{in_front:?}"
    );
    assert_eq!(
        in_front.iter().filter(|n| **n == 0).count(),
        3,
        "{in_front:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// Focal length

#[test]
fn focal_lengths_from_verging_cameras() {
    let (c1, c2) = verging_pair(700.0, 820.0);
    let (p1, p2) = (c1.intrinsics.principal, c2.intrinsics.principal);
    let f = fundamental_from_cameras(&c1, &c2).unwrap();
    let (f1, f2) = bougnoux(&f, p1, p2).unwrap();
    eprintln!("Bougnoux on exact F: {f1:.6} {f2:.6} (700, 820)");
    assert!((f1 / 700.0 - 1.0).abs() < 1e-6 && (f2 / 820.0 - 1.0).abs() < 1e-6);
    // Swapping the images swaps the answer.
    let (g2, g1) = bougnoux(&f.transpose(), p2, p1).unwrap();
    assert!((g1 - f1).abs() < 1e-6 && (g2 - f2).abs() < 1e-6);

    // From 8-point on matches with 0.1 px noise (in 20 trials of this set-up the worst error
    // was 0.64 %; at 0.5 px the standard deviation is about 2 %, see the calibration test).
    let mut rng = Rng(21);
    let (_, exact) = scene(&c1, &c2, 300, &mut rng);
    let noisy_m: Vec<Match> = exact.iter().map(|m| noisy(m, 0.1, &mut rng)).collect();
    let fe = fundamental_8point(&noisy_m).unwrap();
    let (n1, n2) = bougnoux(&fe, p1, p2).unwrap();
    eprintln!("Bougnoux on noisy 8-point F: {n1:.2} {n2:.2}");
    assert!((n1 / 700.0 - 1.0).abs() < 0.01 && (n2 / 820.0 - 1.0).abs() < 0.01);
}

#[test]
fn equal_focal_length_by_kruppa_and_refinement() {
    let (c1, c2) = verging_pair(760.0, 760.0);
    let (p1, p2) = (c1.intrinsics.principal, c2.intrinsics.principal);
    let f = fundamental_from_cameras(&c1, &c2).unwrap();
    let k = kruppa_equal_focal(&f, p1, p2).unwrap();
    let (b1, b2) = bougnoux(&f, p1, p2).unwrap();
    eprintln!("Kruppa on exact F: {k:.6}; Bougnoux {b1:.6} {b2:.6}");
    assert!((k / 760.0 - 1.0).abs() < 1e-6);

    let mut rng = Rng(31);
    let (_, exact) = scene(&c1, &c2, 200, &mut rng);
    // Exact matches, start 10 % off either way.
    for start in [760.0 * 1.1, 760.0 * 0.9] {
        let fit = refine_focal(start, &f, &exact, p1, p2).unwrap();
        eprintln!("refine from {start}: {fit:?}");
        assert!((fit.focal / 760.0 - 1.0).abs() < 1e-4, "{fit:?}");
        assert!(fit.reprojection_rms < 1e-4);
        let truth = c1.relative_pose(&c2);
        assert!(rotation_angle_deg(&fit.pose.rotation, &truth.rotation) < 1e-3);
    }
    // Matches with 0.1 px noise, F from them.
    let (_, exact) = scene(&c1, &c2, 500, &mut rng);
    let noisy_m: Vec<Match> = exact.iter().map(|m| noisy(m, 0.1, &mut rng)).collect();
    let fe = fundamental_8point(&noisy_m).unwrap();
    let kn = kruppa_equal_focal(&fe, p1, p2).unwrap();
    let fit = refine_focal(760.0 * 1.1, &fe, &noisy_m, p1, p2).unwrap();
    eprintln!(
        "noisy: Kruppa {kn:.2}, refine {:.2} +- {:.2}, rms {:.3}",
        fit.focal, fit.uncertainty, fit.reprojection_rms
    );
    assert!((kn / 760.0 - 1.0).abs() < 0.01, "{kn}");
    assert!((fit.focal / 760.0 - 1.0).abs() < 0.01, "{fit:?}");
    // Reprojection error of 0.1 px noise in both images (one residual dof out of four per match).
    assert!(
        fit.reprojection_rms < 0.1 && fit.reprojection_rms > 0.02,
        "{}",
        fit.reprojection_rms
    );
    assert!(fit.uncertainty < 0.005 * 760.0);
}

#[test]
fn focal_uncertainty_is_calibrated() {
    // Over repeated noisy scenes the spread of the refined focal length matches the standard
    // deviation refine_focal reports (within a factor of two either way).
    let (c1, c2) = verging_pair(760.0, 760.0);
    let (p1, p2) = (c1.intrinsics.principal, c2.intrinsics.principal);
    let mut rng = Rng(99);
    let (mut sq_err, mut sum_unc, mut runs) = (0.0, 0.0, 0.0);
    for _ in 0..12 {
        let (_, exact) = scene(&c1, &c2, 200, &mut rng);
        let noisy_m: Vec<Match> = exact.iter().map(|m| noisy(m, 0.5, &mut rng)).collect();
        let fe = fundamental_8point(&noisy_m).unwrap();
        let fit = refine_focal(836.0, &fe, &noisy_m, p1, p2).unwrap();
        sq_err += (fit.focal - 760.0).powi(2);
        sum_unc += fit.uncertainty;
        runs += 1.0;
    }
    let (rms, unc) = ((sq_err / runs).sqrt(), sum_unc / runs);
    eprintln!("focal error rms {rms:.2} px, mean reported uncertainty {unc:.2} px");
    assert!(rms / unc > 0.5 && rms / unc < 2.0, "{rms} vs {unc}");
}

#[test]
fn rectified_pair_has_no_focal_length() {
    let k = Intrinsics::new(700.0, DVec2::new(320.0, 240.0));
    let c1 = Camera::new(k, Pose::IDENTITY);
    let c2 = Camera::new(k, Pose::new(DMat3::IDENTITY, DVec3::new(-1.0, 0.0, 0.0)));
    let f = fundamental_from_cameras(&c1, &c2).unwrap();
    let p = k.principal;
    assert!(
        matches!(bougnoux(&f, p, p), Err(IbrError::Degenerate(_))),
        "{:?}",
        bougnoux(&f, p, p)
    );
    assert!(matches!(
        kruppa_equal_focal(&f, p, p),
        Err(IbrError::Degenerate(_))
    ));
    let mut rng = Rng(41);
    let (_, exact) = scene(&c1, &c2, 100, &mut rng);
    let r = refine_focal(770.0, &f, &exact, p, p);
    eprintln!("rectified refine: {r:?}");
    assert!(matches!(r, Err(IbrError::Degenerate(_))));
    // Nearly parallel (0.5 degree of vergence, no vertical offset) with noise: no number either.
    let c3 = Camera::new(
        k,
        Pose::new(
            rotation(DVec3::Y, -0.5f64.to_radians()),
            DVec3::new(-1.0, 0.0, 0.0),
        ),
    );
    let (_, exact3) = scene(&c1, &c3, 200, &mut rng);
    let noisy3: Vec<Match> = exact3.iter().map(|m| noisy(m, 0.5, &mut rng)).collect();
    let f3 = fundamental_8point(&noisy3).unwrap();
    let r3 = refine_focal(770.0, &f3, &noisy3, p, p);
    eprintln!("near-parallel refine: {r3:?}");
    assert!(r3.is_err());
}

#[test]
fn tensor_degeneracies_are_errors() {
    let a = DMat3::from_cols(
        DVec3::new(1.0, 0.02, 1e-4),
        DVec3::new(-0.01, 1.0, 0.0),
        DVec3::new(5.0, -3.0, 1.0),
    );
    let a4 = DVec3::new(400.0, 20.0, 0.1);
    // Camera 3 whose principal plane is x = 5 in camera 1's frame.
    let b = DMat3::from_cols(
        DVec3::new(1.0, 0.0, 1.0),
        DVec3::new(0.0, 1.0, 0.0),
        DVec3::new(0.0, 0.0, 0.0),
    );
    let b4 = DVec3::new(0.0, 0.0, -5.0);
    let t = Trifocal::from_cameras((a, a4), (b, b4));
    let f12 = skew(a4) * a;
    let proj = |m: &DMat3, m4: DVec3, x: DVec3| {
        let h = *m * x + m4;
        DVec2::new(h.x / h.z, h.y / h.z)
    };
    // A point on that plane transfers to infinity in image 3.
    let x = DVec3::new(5.0, 1.0, 10.0);
    let (x1, x2) = (DVec2::new(0.5, 0.1), proj(&a, a4, x));
    let r = t.transfer(x1, x2, &f12);
    assert!(matches!(r, Err(IbrError::Degenerate(_))), "{r:?}");
    // x1 at the epipole of image 1 has no epipolar line.
    let e1 = -(a.inverse() * a4);
    let at_epipole = DVec2::new(e1.x / e1.z, e1.y / e1.z);
    assert!(matches!(
        t.transfer(at_epipole, x2, &f12),
        Err(IbrError::Degenerate(_))
    ));
    assert!(projective_depth(&a, &a4, at_epipole, x2).is_none());
    // x2 at the epipole of image 2: the projective depth is undefined.
    let e2 = DVec2::new(a4.x / a4.z, a4.y / a4.z);
    assert!(projective_depth(&a, &a4, x1, e2).is_none());
    assert!(projective_depth(&a, &a4, DVec2::new(f64::NAN, 0.0), x2).is_none());
    assert!(matches!(
        t.transfer(DVec2::new(f64::NAN, 0.0), x2, &f12),
        Err(IbrError::NonFinite(_))
    ));
    // A zero a4 does not determine the third camera.
    assert!(matches!(
        t.third_camera(&a, &DVec3::ZERO),
        Err(IbrError::Degenerate(_))
    ));
    // Seven triplets on one line do not determine a tensor.
    let line: Vec<Triplet> = (0..9)
        .map(|i| {
            let s = i as f64;
            (
                DVec2::new(s, 2.0 * s),
                DVec2::new(3.0 * s, s + 1.0),
                DVec2::new(s, 5.0 - s),
            )
        })
        .collect();
    assert!(matches!(
        Trifocal::from_triplets(&line),
        Err(IbrError::Degenerate(_))
    ));
}

// ---------------------------------------------------------------------------------------------
// Property tests: tensor transfer against direct projection

fn camera_strategy() -> impl Strategy<Value = (f64, DVec3, f64, DVec3)> {
    (
        300.0..1000.0f64,
        (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64),
        -0.5..0.5f64,
        (-1.0..1.0f64, -1.0..1.0f64, -0.5..0.5f64),
    )
        .prop_map(|(f, (ax, ay, az), angle, (tx, ty, tz))| {
            (f, DVec3::new(ax, ay, az), angle, DVec3::new(tx, ty, tz))
        })
}

fn build(f: f64, axis: DVec3, angle: f64, t: DVec3) -> Camera {
    Camera::new(
        Intrinsics::new(f, DVec2::new(320.0, 240.0)),
        Pose::new(rotation(axis, angle), t),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn tensor_transfer_equals_reprojection(
        f1 in 300.0..1000.0f64,
        cam2 in camera_strategy(),
        cam3 in camera_strategy(),
        pts in prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, 2.0..20.0f64), 5..30),
        scale in prop_oneof![-10.0..-0.1f64, 0.1..10.0f64],
    ) {
        let c1 = Camera::new(Intrinsics::new(f1, DVec2::new(320.0, 240.0)), Pose::IDENTITY);
        let c2 = build(cam2.0, cam2.1, cam2.2, cam2.3);
        let c3 = build(cam3.0, cam3.1, cam3.2, cam3.3);
        prop_assume!(cam2.3.length() > 0.05);
        let k1inv = c1.intrinsics.inverse_matrix();
        // Cameras in the tensor's frame, P1 = [I | 0] on pixels of view 1.
        let p2 = (c2.intrinsics.matrix() * c2.pose.rotation * k1inv, c2.intrinsics.matrix() * c2.pose.translation);
        let p3 = (c3.intrinsics.matrix() * c3.pose.rotation * k1inv, c3.intrinsics.matrix() * c3.pose.translation);
        let t = Trifocal::from_cameras(p2, p3).scaled(scale);
        let f12 = fundamental_from_cameras(&c1, &c2).unwrap();
        let (b, b4) = t.third_camera(&p2.0, &p2.1).unwrap();
        // [B | b4] is camera 3 up to the tensor's scale.
        let (b_n, b4_n) = (b * (1.0 / scale), b4 * (1.0 / scale));
        prop_assert!(max_abs(b_n - p3.0) < 1e-8 * max_abs(p3.0), "{b_n} vs {}", p3.0);
        prop_assert!((b4_n - p3.1).length() < 1e-8 * p3.1.length().max(1.0));
        for (u, v, z) in pts {
            let x = DVec3::new(u * z * 0.5, v * z * 0.4, z);
            prop_assume!(c2.depth_of(x) > 0.5 && c3.depth_of(x) > 0.5);
            let x1 = c1.project(x).unwrap();
            let x2 = c2.project(x).unwrap();
            let want = c3.project(x).unwrap();
            let got = t.transfer(x1, x2, &f12).unwrap();
            prop_assert!((got - want).length() < 1e-3, "{got} vs {want}");
            // The factored form of the renderer: B x + rho b4 with rho = 1 / Z1.
            let rho = projective_depth(&p2.0, &p2.1, x1, x2).unwrap();
            prop_assert!((rho * z - 1.0).abs() < 1e-6, "rho {rho} z {z}");
            let h = b * x1.extend(1.0) + rho * b4;
            let factored = DVec2::new(h.x / h.z, h.y / h.z);
            prop_assert!((factored - got).length() < 1e-6, "{factored} vs {got}");
        }
    }

    #[test]
    fn avidan_shashua_update_is_the_moved_camera(
        f in 300.0..1000.0f64,
        cam2 in camera_strategy(),
        motion in camera_strategy(),
    ) {
        prop_assume!(cam2.3.length() > 0.05);
        let k = Intrinsics::new(f, DVec2::new(320.0, 240.0)).matrix();
        let kinv = k.inverse();
        let (r12, t12) = (rotation(cam2.1, cam2.2), cam2.3);
        let (r23, t23) = (rotation(motion.1, motion.2), motion.3);
        let a = k * r12 * kinv;
        let a4 = k * t12;
        let g = Trifocal::seed(a, a4).avidan_shashua(&a, &(k * r23 * kinv), &(k * t23));
        let direct = Trifocal::from_cameras((a, a4), (k * r23 * r12 * kinv, k * (r23 * t12 + t23)));
        prop_assert!(g.distance_up_to_scale(&direct) < 1e-10);
    }
}

#[test]
fn skew_helper_matches_cross_product() {
    // The tests' own [v]_x must agree with the crate's conventions for the checks above.
    let v = DVec3::new(0.3, -1.2, 2.0);
    let w = DVec3::new(-0.7, 0.4, 0.1);
    assert!((skew(v) * w - v.cross(w)).length() < 1e-15);
    let s = synthetic();
    let f = skew(s.k * s.t12) * s.k * s.r12 * s.k.inverse();
    assert!(f_distance(&f, &s.f12) < 1e-6);
}
