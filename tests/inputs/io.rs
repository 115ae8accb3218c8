//! Image input and output: PFM orientation and byte order, 16-bit PNG scaling, the bundled
//! Middlebury disparity, and clear errors (never panics) on missing, corrupt or oversized files.

use std::path::{Path, PathBuf};

use crate::common::asset;
use bevy_layered_ibr::error::IbrError;
use bevy_layered_ibr::io::{
    ColorImage, FloatImage, MapEncoding, decode_color, decode_gray_png, decode_pfm,
    decode_scalar_map, disparity_to_depth, encode_pfm, load_color, load_gray_png, load_pfm,
    load_pfm_map, load_scalar_map, write_pfm, write_png_gray16, write_png_rgba,
};
use proptest::prelude::*;

/// A fresh directory for this test's files.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ibr-io-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn bad_file_reason(err: IbrError, path: &Path) -> String {
    match err {
        IbrError::BadFile { path: p, reason } => {
            assert_eq!(p, path, "the error names the file");
            reason
        }
        other => panic!("expected BadFile for {}, got {other:?}", path.display()),
    }
}

#[test]
fn pfm_rows_are_stored_bottom_up_and_read_top_down() {
    // 3x2, every value distinct, so any flip or transpose shows.
    let img = FloatImage::new(3, 2, 1, vec![1.0, 2.0, 3.0, 4.0, 5.0, f32::INFINITY]).unwrap();
    let bytes = encode_pfm(&img);
    let header = b"Pf\n3 2\n-1\n";
    assert_eq!(&bytes[..header.len()], header);
    let floats: Vec<f32> = bytes[header.len()..]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    // The file starts with the image's bottom row.
    assert_eq!(floats, vec![4.0, 5.0, f32::INFINITY, 1.0, 2.0, 3.0]);
    assert_eq!(decode_pfm(&bytes, "mem.pfm").unwrap(), img);

    let dir = scratch("pfm");
    let path = dir.join("round.pfm");
    write_pfm(&path, &img).unwrap();
    assert_eq!(load_pfm(&path).unwrap(), img);
    let map = load_pfm_map(&path, &MapEncoding::default()).unwrap();
    assert_eq!(map.get(0, 0), Some(1.0));
    assert_eq!(map.get(2, 0), Some(3.0));
    assert_eq!(map.get(0, 1), Some(4.0));
    assert_eq!(map.get(2, 1), None, "inf is invalid");
    assert_eq!(map.valid_count(), 5);
}

#[test]
fn pfm_big_endian_colour_and_crlf_are_read() {
    // PF (3 channels), positive scale = big endian, 2x1 pixels, "\r\n" before the data.
    let values = [0.5f32, -1.0, 2.0, 3.25, f32::NAN, 7.0];
    let mut bytes = b"PF\n2 1\n1.0\r\n".to_vec();
    for v in values {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    let img = decode_pfm(&bytes, "be.pfm").unwrap();
    assert_eq!((img.width, img.height, img.channels), (2, 1, 3));
    assert_eq!(img.pixel(0, 0).unwrap(), &[0.5, -1.0, 2.0]);
    assert_eq!(img.pixel(1, 0).unwrap()[0], 3.25);
    assert!(img.pixel(1, 0).unwrap()[1].is_nan());
    // A colour PFM is not a depth map.
    let reason = bad_file_reason(
        decode_scalar_map(&bytes, "be.pfm", &MapEncoding::default()).unwrap_err(),
        Path::new("be.pfm"),
    );
    assert!(reason.contains("one channel"), "{reason}");
    // Round trip of a 3-channel image through the little-endian writer.
    assert_eq!(
        decode_pfm(&encode_pfm(&img), "x").unwrap().data[..3],
        img.data[..3]
    );
}

#[test]
fn motorcycle_disparity_has_the_known_properties() {
    let map = load_pfm_map(asset("motorcycle/disp_left.pfm"), &MapEncoding::default()).unwrap();
    assert_eq!((map.width, map.height), (741, 500));
    let (lo, hi) = map.valid_range().unwrap();
    assert!(
        (7.0..7.5).contains(&lo) && (59.5..60.5).contains(&hi),
        "{lo}..{hi}"
    );
    let invalid = 1.0 - map.valid_count() as f64 / map.values.len() as f64;
    assert!((0.06..0.09).contains(&invalid), "{invalid}");
    // Orientation: the floor at the bottom of the picture is near (large disparity), the wall at
    // the top far. Read upside down, this would be the other way round.
    let map = &map;
    let mean_rows = |rows: std::ops::Range<u32>| {
        let v: Vec<f32> = rows
            .flat_map(|y| (0..741).filter_map(move |x| map.get(x, y)))
            .collect();
        v.iter().sum::<f32>() / v.len() as f32
    };
    let (top, bottom) = (mean_rows(0..50), mean_rows(450..500));
    assert!(bottom > 2.0 * top, "top {top}, bottom {bottom}");
    // Depth from disparity with the Middlebury calibration (mm): Z = f b / (d + doffs).
    let z = disparity_to_depth(hi as f64, 994.978, 193.001, 31.086).unwrap();
    assert!((z - 994.978 * 193.001 / (hi as f64 + 31.086)).abs() < 1e-9);
    assert!(disparity_to_depth(-31.086, 994.978, 193.001, 31.086).is_none());
    assert!(disparity_to_depth(f64::INFINITY, 994.978, 193.001, 31.086).is_none());
}

#[test]
fn sixteen_bit_png_is_scaled_and_zero_is_invalid() {
    let dir = scratch("png16");
    let path = dir.join("depth.png");
    // Values above 255 and up to u16::MAX: an 8-bit path would clip them.
    let raw = vec![0u16, 1000, 65535, 4321, 300, 0];
    write_png_gray16(&path, 3, 2, &raw).unwrap();
    let enc = MapEncoding {
        scale: 0.001,
        invalid: Some(0),
    };
    let map = load_gray_png(&path, &enc).unwrap();
    assert_eq!((map.width, map.height), (3, 2));
    assert_eq!(map.get(0, 0), None);
    assert!((map.get(1, 0).unwrap() - 1.0).abs() < 1e-6);
    assert!((map.get(2, 0).unwrap() - 65.535).abs() < 1e-4);
    assert!((map.get(0, 1).unwrap() - 4.321).abs() < 1e-6);
    assert_eq!(map.valid_count(), 4);
    // Detected by content, whatever the extension says.
    let renamed = dir.join("depth.pfm");
    std::fs::copy(&path, &renamed).unwrap();
    assert_eq!(load_scalar_map(&renamed, &enc).unwrap(), map);
    // Without an invalid value, 0 is a measurement.
    let all = load_gray_png(
        &path,
        &MapEncoding {
            scale: 2.0,
            invalid: None,
        },
    )
    .unwrap();
    assert_eq!(all.get(0, 0), Some(0.0));
    assert_eq!(all.get(1, 0), Some(2000.0));
    // Scale 0 or negative is a clear parameter error.
    for scale in [0.0, -1.0, f64::NAN] {
        let err = load_gray_png(
            &path,
            &MapEncoding {
                scale,
                invalid: Some(0),
            },
        )
        .unwrap_err();
        assert!(
            matches!(err, IbrError::Invalid(ref m) if m.contains("scale")),
            "{err}"
        );
    }
}

#[test]
fn colour_png_round_trips_and_is_refused_as_depth() {
    let dir = scratch("rgba");
    let path = dir.join("c.png");
    let pixels = vec![
        [255, 0, 0, 255],
        [0, 255, 0, 128],
        [0, 0, 255, 0],
        [9, 8, 7, 6],
    ];
    write_png_rgba(&path, 2, 2, &pixels).unwrap();
    assert_eq!(
        load_color(&path).unwrap(),
        ColorImage::new(2, 2, pixels).unwrap()
    );
    let reason = bad_file_reason(
        load_gray_png(&path, &MapEncoding::default()).unwrap_err(),
        &path,
    );
    assert!(reason.contains("grey channel"), "{reason}");
    // The bundled RGB photo loads as opaque RGBA.
    let left = load_color(asset("motorcycle/left.png")).unwrap();
    assert_eq!((left.width, left.height), (741, 500));
    assert!(left.pixels.iter().all(|p| p[3] == 255));
}

#[test]
fn missing_and_corrupt_files_name_the_file() {
    let missing = asset("no/such/file.png");
    match load_color(&missing).unwrap_err() {
        IbrError::Io { path, .. } => assert_eq!(path, missing),
        other => panic!("{other:?}"),
    }
    assert!(matches!(load_pfm(&missing), Err(IbrError::Io { .. })));

    let dir = scratch("corrupt");
    let good = std::fs::read(asset("motorcycle/left.png")).unwrap();
    let truncated = dir.join("truncated.png");
    std::fs::write(&truncated, &good[..good.len() / 3]).unwrap();
    let err = load_color(&truncated).unwrap_err();
    assert!(err.to_string().contains("truncated.png"), "{err}");
    bad_file_reason(err, &truncated);

    let garbage = dir.join("garbage.png");
    std::fs::write(&garbage, b"this is not an image at all").unwrap();
    let reason = bad_file_reason(load_color(&garbage).unwrap_err(), &garbage);
    assert!(reason.contains("PNG or JPEG"), "{reason}");

    // A PNG signature followed by a damaged header chunk.
    let mut broken = good[..64].to_vec();
    broken[20] ^= 0xff;
    let p = dir.join("broken.png");
    std::fs::write(&p, &broken).unwrap();
    bad_file_reason(load_color(&p).unwrap_err(), &p);
}

#[test]
fn huge_headers_fail_before_allocating() {
    let p = Path::new("huge.pfm");
    // Within the dimension limit but the data is missing: refused by length, not by a failed
    // 3 GB allocation.
    let reason = bad_file_reason(
        decode_pfm(b"PF\n16384 16384\n-1\n\0\0\0\0", p).unwrap_err(),
        p,
    );
    assert!(reason.contains("truncated"), "{reason}");
    let reason = bad_file_reason(decode_pfm(b"Pf\n100000 2\n-1\n", p).unwrap_err(), p);
    assert!(reason.contains("outside"), "{reason}");
    let reason = bad_file_reason(decode_pfm(b"Pf\n2 2\n0\n", p).unwrap_err(), p);
    assert!(reason.contains("byte order"), "{reason}");
    let reason = bad_file_reason(decode_pfm(b"Pf\n2 x\n-1\n", p).unwrap_err(), p);
    assert!(reason.contains("height"), "{reason}");

    // A PNG whose IHDR claims 16384x16384 (CRC fixed up so that only the size is wrong).
    // It is followed by a small IDAT and IEND, so that the header parses.
    let mut png = std::fs::read(asset("motorcycle/left.png")).unwrap()[..33].to_vec();
    png[16..20].copy_from_slice(&16384u32.to_be_bytes());
    png[20..24].copy_from_slice(&16384u32.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    let tail_at = png.len();
    push_chunk(
        &mut png,
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    push_chunk(&mut png, b"IEND", &[]);
    let q = Path::new("huge.png");
    let reason = bad_file_reason(decode_color(&png, q).unwrap_err(), q);
    assert!(reason.contains("16384x16384"), "{reason}");
    // One beyond the limit is refused by the size check.
    png[16..20].copy_from_slice(&16385u32.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    bad_file_reason(decode_color(&png, q).unwrap_err(), q);
    // Without the tail the header is cut short: still a clean error.
    bad_file_reason(decode_color(&png[..tail_at], q).unwrap_err(), q);
}

fn push_chunk(png: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    png.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let start = png.len();
    png.extend_from_slice(kind);
    png.extend_from_slice(data);
    let crc = crc32(&png[start..]);
    png.extend_from_slice(&crc.to_be_bytes());
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn small_pfm() -> Vec<u8> {
    let data: Vec<f32> = (0..4 * 3).map(|i| i as f32 * 0.5).collect();
    encode_pfm(&FloatImage::new(4, 3, 1, data).unwrap())
}

fn small_png() -> Vec<u8> {
    let dir = scratch("fuzz-src");
    let path = dir.join("s.png");
    let raw: Vec<u16> = (0..5 * 4).map(|i| i * 1000).collect();
    write_png_gray16(&path, 5, 4, &raw).unwrap();
    std::fs::read(path).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Arbitrary bytes never panic any reader.
    #[test]
    fn readers_survive_random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let p = Path::new("fuzz");
        let _ = decode_pfm(&bytes, p);
        let _ = decode_color(&bytes, p);
        let _ = decode_gray_png(&bytes, p, &MapEncoding::default());
        let _ = decode_scalar_map(&bytes, p, &MapEncoding::default());
    }

    /// Random headers followed by random bytes, so the PFM parser gets past its magic.
    #[test]
    fn pfm_survives_random_headers(w in 0u32..40_000, h in 0u32..40_000, scale in -3.0f32..3.0,
                                   tail in proptest::collection::vec(any::<u8>(), 0..200)) {
        let mut bytes = format!("Pf\n{w} {h}\n{scale}\n").into_bytes();
        bytes.extend_from_slice(&tail);
        if let Ok(img) = decode_pfm(&bytes, "fuzz") {
            prop_assert_eq!(img.data.len(), (w * h) as usize);
        }
    }

    /// Every prefix of a valid file that cuts into its data is an error (a PNG missing only its
    /// 12-byte IEND chunk is complete and may load); flipped bits never panic.
    #[test]
    fn truncated_or_flipped_files_fail_cleanly(cut in 0usize..1000, at in 0usize..1000, bit in 0u8..8) {
        let p = Path::new("fuzz");
        let pfm = small_pfm();
        let c = cut % pfm.len();
        prop_assert!(decode_pfm(&pfm[..c], p).is_err());
        let png = small_png();
        let c = cut % (png.len() - 12);
        prop_assert!(decode_gray_png(&png[..c], p, &MapEncoding::default()).is_err());
        let mut flipped = png.clone();
        let i = at % flipped.len();
        flipped[i] ^= 1 << bit;
        let _ = decode_gray_png(&flipped, p, &MapEncoding::default());
        let _ = decode_color(&flipped, p);
        let mut flipped = pfm.clone();
        let i = at % 12;
        flipped[i] ^= 1 << bit;
        let _ = decode_pfm(&flipped, p);
    }
}

#[test]
fn jpeg_colour_images_load_as_opaque_rgba() {
    let (w, h) = (32u32, 16u32);
    let rgb: Vec<u8> = (0..w * h)
        .flat_map(|i| [(i % w * 8) as u8, (i / w * 16) as u8, 128])
        .collect();
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95)
        .encode(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .unwrap();
    let img = decode_color(&bytes, "mem.jpg").unwrap();
    assert_eq!((img.width, img.height), (w, h));
    // Lossy, but close to the smooth gradient it encoded.
    for (p, c) in img.pixels.iter().zip(rgb.chunks_exact(3)) {
        assert_eq!(p[3], 255);
        for k in 0..3 {
            assert!((p[k] as i32 - c[k] as i32).abs() <= 12, "{p:?} vs {c:?}");
        }
    }
    // Truncated JPEG data is a clean error.
    assert!(decode_color(&bytes[..bytes.len() / 2], "mem.jpg").is_err());
}
