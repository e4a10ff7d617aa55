//! Property tests of every reader: random bytes and mutations of valid files (bit flips,
//! truncations, inserted and deleted bytes and lines, numbers replaced by NaN, inf, huge or
//! negative values) never panic, and every error names the input file.
//!
//! The case count is bounded (`CASES`) so the whole file runs in a few seconds; the inputs are
//! small (images of at most 16x12 pixels, a few dozen lines).
#![allow(clippy::unwrap_used)]

mod common;

use common::{temp_dir, write_tiny_sequence};
use proptest::prelude::*;
use proptest::sample::Index;
use rodyn_geom::Image;
use rodyn_io::image_io::{
    read_depth_m, read_depth_raw, read_gray8, read_rgb, write_gray16_png, write_gray8_png, write_rgb_png,
};
use rodyn_io::{CameraConfig, IoError, PlyMesh, Sequence, SequenceOptions, Trajectory};
use std::path::{Path, PathBuf};

/// Cases per property: enough to hit every mutation kind on every part of a small file many
/// times, few enough that the file runs in seconds in the test profile.
const CASES: u32 = 256;

/// Seed of the cases, so a run is reproducible.
const SEED: u64 = 8;

fn config() -> ProptestConfig {
    // No failure files: a failure found becomes a named regression test beside the reader.
    // `PROPTEST_CASES` and `PROPTEST_RNG_SEED` still override, for longer explorations.
    let mut c = ProptestConfig { failure_persistence: None, ..ProptestConfig::default() };
    if std::env::var_os("PROPTEST_CASES").is_none() {
        c.cases = CASES;
    }
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        c.rng_seed = proptest::test_runner::RngSeed::Fixed(SEED);
    }
    c
}

/// A byte-level change of a file. Positions are `Index`es, scaled to the file's length.
#[derive(Clone, Debug)]
enum ByteEdit {
    FlipBit(Index, u8),
    SetByte(Index, u8),
    Truncate(Index),
    Insert(Index, Vec<u8>),
    Delete(Index, usize),
}

fn byte_edit() -> impl Strategy<Value = ByteEdit> {
    prop_oneof![
        (any::<Index>(), 0u8..8).prop_map(|(i, b)| ByteEdit::FlipBit(i, b)),
        (any::<Index>(), any::<u8>()).prop_map(|(i, v)| ByteEdit::SetByte(i, v)),
        any::<Index>().prop_map(ByteEdit::Truncate),
        (any::<Index>(), prop::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| ByteEdit::Insert(i, v)),
        (any::<Index>(), 1usize..32).prop_map(|(i, n)| ByteEdit::Delete(i, n)),
    ]
}

fn apply_bytes(mut bytes: Vec<u8>, edits: &[ByteEdit]) -> Vec<u8> {
    for e in edits {
        let len = bytes.len();
        match e {
            ByteEdit::FlipBit(i, b) if len > 0 => bytes[i.index(len)] ^= 1 << b,
            ByteEdit::SetByte(i, v) if len > 0 => bytes[i.index(len)] = *v,
            ByteEdit::Truncate(i) => bytes.truncate(i.index(len + 1)),
            ByteEdit::Insert(i, v) => {
                let at = i.index(len + 1);
                bytes.splice(at..at, v.iter().copied());
            }
            ByteEdit::Delete(i, n) if len > 0 => {
                let at = i.index(len);
                bytes.drain(at..(at + n).min(len));
            }
            _ => {}
        }
    }
    bytes
}

/// Numbers that readers must refuse or survive.
const NASTY_NUMBERS: &[&str] = &[
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-inf",
    "infinity",
    "1e308",
    "-1e308",
    "1e400",
    "1e-400",
    "-1",
    "-0",
    "0",
    "-5000",
    "4294967296",
    "18446744073709551616",
    "99999999999999999999999",
    "0x10",
    "1_000",
    "",
    "+",
    "-",
    ".",
    "e5",
];

/// A line-level change of a text file.
#[derive(Clone, Debug)]
enum LineEdit {
    DeleteLine(Index),
    DuplicateLine(Index),
    SwapLines(Index, Index),
    InsertLine(Index, String),
    /// Replaces the k-th whitespace-separated token of a line by a nasty number.
    ReplaceToken(Index, Index, Index),
    /// Drops the tokens of a line from a point on.
    CutLine(Index, Index),
    Bytes(ByteEdit),
}

fn line_edit() -> impl Strategy<Value = LineEdit> {
    prop_oneof![
        any::<Index>().prop_map(LineEdit::DeleteLine),
        any::<Index>().prop_map(LineEdit::DuplicateLine),
        (any::<Index>(), any::<Index>()).prop_map(|(a, b)| LineEdit::SwapLines(a, b)),
        (any::<Index>(), "[ -~\t]{0,40}").prop_map(|(i, s)| LineEdit::InsertLine(i, s)),
        (any::<Index>(), any::<Index>(), any::<Index>()).prop_map(|(l, t, n)| LineEdit::ReplaceToken(l, t, n)),
        (any::<Index>(), any::<Index>()).prop_map(|(l, t)| LineEdit::CutLine(l, t)),
        byte_edit().prop_map(LineEdit::Bytes),
    ]
}

fn apply_lines(text: &str, edits: &[LineEdit]) -> Vec<u8> {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut bytes = None;
    for e in edits {
        if let LineEdit::Bytes(b) = e {
            let current = bytes.take().unwrap_or_else(|| (lines.join("\n") + "\n").into_bytes());
            bytes = Some(apply_bytes(current, std::slice::from_ref(b)));
            continue;
        }
        if let Some(b) = bytes.take() {
            // Back to lines after a byte edit (lossy: invalid UTF-8 becomes U+FFFD, which is
            // still not a number).
            lines = String::from_utf8_lossy(&b).lines().map(str::to_string).collect();
        }
        let n = lines.len();
        match e {
            LineEdit::DeleteLine(i) if n > 0 => {
                lines.remove(i.index(n));
            }
            LineEdit::DuplicateLine(i) if n > 0 => {
                let l = lines[i.index(n)].clone();
                lines.insert(i.index(n), l);
            }
            LineEdit::SwapLines(a, b) if n > 0 => lines.swap(a.index(n), b.index(n)),
            LineEdit::InsertLine(i, s) => lines.insert(i.index(n + 1), s.clone()),
            LineEdit::ReplaceToken(l, t, v) if n > 0 => {
                let line = &mut lines[l.index(n)];
                let mut tokens: Vec<String> = line.split_whitespace().map(str::to_string).collect();
                if !tokens.is_empty() {
                    let k = t.index(tokens.len());
                    tokens[k] = NASTY_NUMBERS[v.index(NASTY_NUMBERS.len())].to_string();
                    *line = tokens.join(" ");
                }
            }
            LineEdit::CutLine(l, t) if n > 0 => {
                let line = &mut lines[l.index(n)];
                let tokens: Vec<&str> = line.split_whitespace().collect();
                let keep = t.index(tokens.len() + 1);
                *line = tokens[..keep].join(" ");
            }
            _ => {}
        }
    }
    bytes.unwrap_or_else(|| (lines.join("\n") + "\n").into_bytes())
}

/// CRC-32 (IEEE, as PNG uses), bit by bit: fast enough for files of a few hundred bytes.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// Recomputes the CRC of every complete chunk of a (mutated) PNG, so that mutations reach the
/// decoder's parsing of headers and image data instead of stopping at the checksum.
fn fix_png_crcs(mut bytes: Vec<u8>) -> Vec<u8> {
    let mut at = 8;
    while at + 12 <= bytes.len() {
        let len = u32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]) as usize;
        let Some(end) = (at + 8).checked_add(len).filter(|&e| e + 4 <= bytes.len()) else { break };
        let crc = crc32(&bytes[at + 4..end]).to_be_bytes();
        bytes[end..end + 4].copy_from_slice(&crc);
        at = end + 4;
    }
    bytes
}

/// The depth scales the readers accept: finite and at least 1e-6 units per metre
/// (`MIN_DEPTH_SCALE` in camera_config.rs).
fn valid_scale(s: f64) -> bool {
    s.is_finite() && s >= 1e-6
}

/// A file in the case's folder (`temp_dir` gives each case an empty one, removed after it).
fn case_file(dir: &Path, name: &str) -> PathBuf {
    dir.join(name)
}

/// The result of reading `path` is a value or an error that names `path`.
fn assert_names_file<T>(result: Result<T, IoError>, path: &Path) -> Result<(), TestCaseError> {
    if let Err(e) = result {
        let message = e.to_string();
        prop_assert!(
            message.contains(&path.display().to_string()),
            "error does not name {}: {message}",
            path.display()
        );
    }
    Ok(())
}

/// Valid inputs the mutations start from.
struct Bases {
    rgb_png: Vec<u8>,
    rgba_png: Vec<u8>,
    gray16_png: Vec<u8>,
    gray8_png: Vec<u8>,
    jpegs: Vec<Vec<u8>>,
}

/// The bases, made once (tests run on parallel threads; one folder, written once).
fn bases() -> &'static Bases {
    static BASES: std::sync::OnceLock<Bases> = std::sync::OnceLock::new();
    BASES.get_or_init(make_bases)
}

fn make_bases() -> Bases {
    let dir = temp_dir("fuzz-bases");
    let rgb = Image::from_fn(16, 12, |x, y| [(x * 16) as u8, (y * 20) as u8, 77]);
    write_rgb_png(&dir.join("rgb.png"), &rgb).unwrap();
    write_gray16_png(&dir.join("d.png"), &Image::from_fn(16, 12, |x, y| (x * 1000 + y) as u16)).unwrap();
    write_gray8_png(&dir.join("m.png"), &Image::from_fn(16, 12, |x, y| (x + y) as u8)).unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let jpegs = ["tiny.jpg", "tiny_progressive.jpg", "tiny_gray.jpg"].map(|n| std::fs::read(data.join(n)).unwrap());
    Bases {
        rgb_png: std::fs::read(dir.join("rgb.png")).unwrap(),
        rgba_png: rgba_png(),
        gray16_png: std::fs::read(dir.join("d.png")).unwrap(),
        gray8_png: std::fs::read(dir.join("m.png")).unwrap(),
        jpegs: jpegs.to_vec(),
    }
}

/// An RGBA PNG (the writers only write RGB/gray), encoded with the png crate directly.
fn rgba_png() -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, 4, 3);
    enc.set_color(png::ColorType::Rgba);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().unwrap();
    w.write_image_data(&(0..48).map(|v| v as u8 * 5).collect::<Vec<_>>()).unwrap();
    w.finish().unwrap();
    out
}

#[test]
fn the_jpeg_fixtures_decode_to_their_pattern() {
    // JPEG is lossy: 4:2:0 chroma and quality 90 leave errors of a few levels on this smooth
    // pattern; 24 levels is far below what a wrong channel order or size would give.
    const JPEG_LEVELS: i32 = 24;
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    for name in ["tiny.jpg", "tiny_progressive.jpg"] {
        let img = read_rgb(&data.join(name)).unwrap();
        assert_eq!((img.width(), img.height()), (24, 16), "{name}");
        for (x, y) in [(0, 0), (12, 8), (23, 15), (5, 11)] {
            let want = [10 * x as i32, 15 * y as i32, 128];
            let got = img[(x, y)].map(i32::from);
            assert!((0..3).all(|c| (got[c] - want[c]).abs() <= JPEG_LEVELS), "{name} ({x}, {y}): {got:?} vs {want:?}");
        }
    }
    let gray = read_rgb(&data.join("tiny_gray.jpg")).unwrap();
    let p = gray[(12, 3)].map(i32::from);
    assert!(p[0] == p[1] && p[1] == p[2] && (p[0] - 120).abs() <= JPEG_LEVELS, "{p:?}");
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn images_from_random_bytes(bytes in prop::collection::vec(any::<u8>(), 0..256), header in 0usize..3) {
        let dir = temp_dir("fuzz-random-image");
        let path = case_file(&dir, "random.png");
        // Random bytes behind a PNG or JPEG signature reach the decoders, not only the sniffing.
        let prefix: &[u8] = [&b""[..], b"\x89PNG\r\n\x1a\n", b"\xFF\xD8\xFF"][header];
        std::fs::write(&path, [prefix, &bytes].concat()).unwrap();
        assert_names_file(read_rgb(&path), &path)?;
        assert_names_file(read_depth_raw(&path), &path)?;
        assert_names_file(read_gray8(&path), &path)?;
    }

    #[test]
    fn mutated_images(which in 0usize..7, edits in prop::collection::vec(byte_edit(), 1..5), fix_crcs in any::<bool>()) {
        let b = bases();
        let base = match which {
            0 => &b.rgb_png,
            1 => &b.rgba_png,
            2 => &b.gray16_png,
            3 => &b.gray8_png,
            k => &b.jpegs[k - 4],
        };
        let dir = temp_dir("fuzz-mutated-image");
        let path = case_file(&dir, "mutated.img");
        let mutated = apply_bytes(base.clone(), &edits);
        std::fs::write(&path, if fix_crcs && which < 4 { fix_png_crcs(mutated) } else { mutated }).unwrap();
        assert_names_file(read_rgb(&path), &path)?;
        assert_names_file(read_depth_raw(&path), &path)?;
        assert_names_file(read_depth_m(&path, 5000.0, Some(65535)), &path)?;
        assert_names_file(read_gray8(&path), &path)?;
    }

    #[test]
    fn depth_scale_values(scale in prop_oneof![any::<f64>(), Just(0.0), Just(-1.0), Just(f64::NAN), Just(f64::INFINITY), Just(1e-300)]) {
        let b = bases();
        let dir = temp_dir("fuzz-depth-scale");
        let path = case_file(&dir, "d.png");
        std::fs::write(&path, &b.gray16_png).unwrap();
        match read_depth_m(&path, scale, None) {
            Ok(img) => {
                prop_assert!(valid_scale(scale), "accepted depth_scale {scale}");
                prop_assert!(img.data().iter().all(|d| d.is_finite() && *d >= 0.0), "non-finite depth at scale {scale}");
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains("depth_scale") && m.contains(&path.display().to_string()), "{m}");
            }
        }
    }

    #[test]
    fn mutated_sequence_lists(file in 0usize..4, edits in prop::collection::vec(line_edit(), 1..5)) {
        let dir = temp_dir("fuzz-sequence");
        write_tiny_sequence(&dir, 5, 8, 6);
        let name = ["rgb.txt", "depth.txt", "groundtruth.txt", "camera.toml"][file];
        let path = dir.join(name);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, apply_lines(&text, &edits)).unwrap();
        match Sequence::open(&dir, &SequenceOptions::default()) {
            Ok(seq) => {
                // Whatever the lists now say, loading each frame gives a frame or an error naming
                // one of its two files.
                for (i, entry) in seq.entries().iter().enumerate() {
                    if let Err(e) = seq.frame(i) {
                        let m = e.to_string();
                        let names = |p: &Path| m.contains(&p.display().to_string());
                        prop_assert!(names(&entry.rgb_path) || names(&entry.depth_path), "frame {i}: {m}");
                    }
                }
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains(&dir.display().to_string()), "error names no file of the sequence: {m}");
                if let IoError::Parse { path: p, .. } = &e {
                    prop_assert_eq!(p, &path, "a parse error in another file than the mutated one");
                }
            }
        }
    }

    #[test]
    fn mutated_trajectories(edits in prop::collection::vec(line_edit(), 1..6)) {
        let dir = temp_dir("fuzz-trajectory");
        let path = case_file(&dir, "traj.txt");
        let text = "# ground truth\n1305031228.5331 1.2933 0.6479 1.5589 0.6614 0.6499 -0.2930 -0.2330\n\
                    1305031228.5432 1.2929 0.6487 1.5584 0.6632 0.6477 -0.2895 -0.2386\n\
                    1305031228.5532 1.2925, 0.6495, 1.5579, 0.6650, 0.6456, -0.2860, -0.2441\r\n\
                    \n1305031228.5633 1.2921 0.6503 1.5574 0.6668 0.6434 -0.2826 -0.2496\n";
        std::fs::write(&path, apply_lines(text, &edits)).unwrap();
        match Trajectory::read_tum(&path) {
            Ok(t) => {
                prop_assert!(!t.is_empty());
                for p in &t.poses {
                    let v = p.world_from_cam.to_tum();
                    prop_assert!(p.timestamp_s.is_finite() && v.iter().all(|x| x.is_finite()), "non-finite pose {v:?}");
                    let qn = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]).sqrt();
                    prop_assert!((qn - 1.0).abs() < 1e-9, "quaternion norm {qn}");
                }
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains(&path.display().to_string()), "{m}");
            }
        }
    }

    #[test]
    fn random_text_trajectories(text in "[0-9eE+\\-. naif#,\t\r\n]{0,200}") {
        let dir = temp_dir("fuzz-trajectory-random");
        let path = case_file(&dir, "random.txt");
        std::fs::write(&path, &text).unwrap();
        assert_names_file(Trajectory::read_tum(&path), &path)?;
    }

    #[test]
    fn mutated_ply(binary in any::<bool>(), edits in prop::collection::vec(byte_edit(), 1..5), line_edits in prop::collection::vec(line_edit(), 0..3)) {
        let dir = temp_dir("fuzz-ply");
        let path = case_file(&dir, "mesh.ply");
        let bytes = if binary {
            let mesh = PlyMesh {
                vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.5], [1.0, 1.0, 0.0]],
                normals: vec![[0.0, 0.0, 1.0]; 4],
                colors: vec![[200, 10, 7]; 4],
                faces: vec![[0, 1, 2], [1, 3, 2]],
            };
            mesh.write(&path).unwrap();
            apply_bytes(std::fs::read(&path).unwrap(), &edits)
        } else {
            let text = "ply\nformat ascii 1.0\ncomment made by the fuzz test\nelement vertex 4\nproperty float x\n\
                        property float y\nproperty double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
                        property float confidence\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n\
                        0 0 0 1 2 3 0.5\n1 0 0 4 5 6 0.5\n0 1 0.5 7 8 9 1\n1 1 0 0 0 0 1\n3 0 1 2\n4 0 1 3 2\n";
            apply_bytes(apply_lines(text, &line_edits), &edits)
        };
        std::fs::write(&path, bytes).unwrap();
        match PlyMesh::read(&path) {
            Ok(m) => {
                let n = m.vertices.len();
                prop_assert!(m.faces.iter().flatten().all(|&i| (i as usize) < n), "face past {n} vertices");
                prop_assert!(m.normals.is_empty() || m.normals.len() == n);
                prop_assert!(m.colors.is_empty() || m.colors.len() == n);
            }
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.contains(&path.display().to_string()), "{msg}");
            }
        }
    }

    #[test]
    fn random_ply_headers(count in prop_oneof![Just("0".to_string()), Just("18446744073709551615".to_string()), Just("4000000000".to_string()), "[0-9]{1,12}"],
                          props in prop::collection::vec(0usize..6, 0..4), body in prop::collection::vec(any::<u8>(), 0..64), ascii in any::<bool>()) {
        // Element counts far beyond what the body can hold, elements without properties, and
        // list properties with huge or negative counts must end quickly with an error.
        let dir = temp_dir("fuzz-ply-header");
        let path = case_file(&dir, "header.ply");
        let kinds = ["property float x\nproperty float y\nproperty float z\n", "property list uchar int vertex_indices\n",
                     "property list int int vertex_indices\n", "property double confidence\n",
                     "property list float float vertex_indices\n", ""];
        let mut header = format!("ply\nformat {} 1.0\n", if ascii { "ascii" } else { "binary_little_endian" });
        header += &format!("element vertex {count}\n{}", kinds[0]);
        header += &format!("element face {count}\n");
        for k in &props {
            header += kinds[*k];
        }
        header += &format!("element other {count}\nend_header\n");
        std::fs::write(&path, [header.as_bytes(), &body].concat()).unwrap();
        assert_names_file(PlyMesh::read(&path), &path)?;
    }

    #[test]
    fn mutated_camera_files(edits in prop::collection::vec(line_edit(), 1..5)) {
        let dir = temp_dir("fuzz-camera");
        let path = case_file(&dir, "camera.toml");
        let text = "width = 640\nheight = 480\nfx = 517.3\nfy = 516.5\ncx = 318.6\ncy = 255.3\nk1 = 0.2624\n\
                    k2 = -0.9531\np1 = -0.0054\np2 = 0.0026\nk3 = 1.1633\ndepth_scale = 5000.0\ndepth_invalid = 65535\n";
        std::fs::write(&path, apply_lines(text, &edits)).unwrap();
        match CameraConfig::read_toml(&path) {
            Ok(c) => {
                prop_assert!(c.camera().is_ok());
                prop_assert!(valid_scale(c.depth_scale));
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains(&path.display().to_string()), "{m}");
            }
        }
    }

    #[test]
    fn random_camera_values(values in prop::collection::vec(prop_oneof![any::<f64>(), Just(f64::NAN), Just(0.0), Just(-1.0), Just(1e300), (1.0f64..1000.0)], 7),
                            size in prop::collection::vec(prop_oneof![Just(0i64), Just(-1), Just(640), any::<i64>()], 2)) {
        let dir = temp_dir("fuzz-camera-values");
        let path = case_file(&dir, "camera.toml");
        // TOML spells NaN and infinities `nan`, `inf`, `-inf`.
        let num = |v: f64| if v.is_nan() { "nan".to_string() } else if v.is_infinite() { if v > 0.0 { "inf".into() } else { "-inf".into() } } else { format!("{v:?}") };
        let text = format!("width = {}\nheight = {}\nfx = {}\nfy = {}\ncx = {}\ncy = {}\nk1 = {}\nk2 = {}\ndepth_scale = {}\n",
                           size[0], size[1], num(values[0]), num(values[1]), num(values[2]), num(values[3]), num(values[4]), num(values[5]), num(values[6]));
        std::fs::write(&path, &text).unwrap();
        match CameraConfig::read_toml(&path) {
            Ok(c) => {
                prop_assert!(c.width > 0 && c.height > 0 && c.fx > 0.0 && c.fy > 0.0 && c.fx.is_finite() && c.fy.is_finite());
                prop_assert!(c.cx.is_finite() && c.cy.is_finite() && c.k1.is_finite() && c.k2.is_finite());
                prop_assert!(valid_scale(c.depth_scale));
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains(&path.display().to_string()), "{m}");
                let fields = ["width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "depth_scale"];
                prop_assert!(fields.iter().any(|f| m.contains(f)), "error names no field: {m}");
            }
        }
    }

    #[test]
    fn open_options(max_diff in prop_oneof![any::<f64>(), Just(f64::NAN), Just(-0.01), Just(0.0), Just(1e308), (0.0f64..0.1)],
                    scale in prop_oneof![Just(None), any::<f64>().prop_map(Some), Just(Some(0.0)), Just(Some(f64::NAN)), (1.0f64..1e4).prop_map(Some)]) {
        let dir = temp_dir("fuzz-options");
        write_tiny_sequence(&dir, 3, 8, 6);
        let options = SequenceOptions { max_time_diff_s: max_diff, depth_scale: scale, ..Default::default() };
        match Sequence::open(&dir, &options) {
            Ok(seq) => {
                prop_assert!(max_diff.is_finite() && (0.0..=1.0).contains(&max_diff));
                prop_assert!(scale.is_none_or(valid_scale));
                for i in 0..seq.len() {
                    let f = seq.frame(i).unwrap();
                    prop_assert!(f.depth_m.data().iter().all(|d| d.is_finite()));
                }
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains("max_time_diff_s") || m.contains("depth_scale") || m.contains(&dir.display().to_string()), "{m}");
                prop_assert!(!(max_diff.is_finite() && (0.0..=1.0).contains(&max_diff) && scale.is_none_or(valid_scale))
                    || m.contains("no colour frame has a depth frame"), "valid options refused: {m}");
            }
        }
    }
}
