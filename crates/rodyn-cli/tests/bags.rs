//! Bags: the TUM slice written as a ROS 2 bag (MCAP) and as a ROS 1 bag by the maintained
//! Python writers (`scripts/write_bag.py`: `mcap`, `mcap-ros2-support`, zstd chunks as rosbag2
//! records; `scripts/write_bag1.py`: `rosbags`, lz4 chunks) runs as the TUM folder written from
//! the bag's own pixels, byte for byte; a RealSense Viewer layout (depth in its own camera) is
//! registered to the colour camera; topics are found or named; truncated bags and wrong topics
//! fail naming the file and topic.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use rodyn_geom::{Distortion, Image, PinholeCamera, Se3};
use rodyn_io::image_io::{write_gray16_png, write_rgb_png};
use rodyn_io::register::register_depth;
use rodyn_io::{Sequence, SequenceOptions};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn rodyn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rodyn")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Python with the bag writers, or None (a failure under RODYN_REQUIRE_BAGS, which the README
/// test command sets after installing them).
fn bag_writer() -> Option<PathBuf> {
    let ok = Command::new("python3")
        .args(["-c", "import mcap_ros2.writer, rosbags.rosbag1"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/write_bag.py"));
    }
    assert!(
        std::env::var_os("RODYN_REQUIRE_BAGS").is_none(),
        "the bag writers are required (RODYN_REQUIRE_BAGS): pip install mcap mcap-ros2-support rosbags"
    );
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED: no python3 with mcap-ros2-support and rosbags (scripts/test.sh installs them)"
    );
    None
}

#[test]
fn the_tum_slice_as_a_ros2_bag_runs_as_the_tum_folder_of_its_pixels() {
    let Some(script) = bag_writer() else { return };
    let Some(tum) = rodyn_testdata::tum_slice() else { return };
    let dir = rodyn_testdata::TestDir::new("bags");
    let seq = Sequence::open(&tum, &SequenceOptions::default()).unwrap();
    let cfg = seq.camera_config().clone();
    let (w, h) = (cfg.width, cfg.height);
    // The bag's pixels: colour as recorded, depth in millimetres (a bag's 16UC1), stamps as
    // seconds and nanoseconds; the TUM folder is written from exactly these.
    let raw = dir.join("raw");
    let folder = dir.join("folder");
    for d in [raw.clone(), folder.join("rgb"), folder.join("depth")] {
        std::fs::create_dir_all(d).unwrap();
    }
    let (mut frames, mut rgb_txt, mut depth_txt) = (Vec::new(), String::new(), String::new());
    for i in 0..8 {
        let f = seq.frame(i).unwrap();
        let sec = f.timestamp_s.floor() as i64;
        let nsec = ((f.timestamp_s - sec as f64) * 1e9).round() as i64;
        let mm = Image::from_fn(w, h, |x, y| (f.depth_m[(x, y)] * 1000.0).round() as u16);
        let rgb_bytes: Vec<u8> = f.rgb.data().iter().flatten().copied().collect();
        let depth_bytes: Vec<u8> = mm.data().iter().flat_map(|v| v.to_le_bytes()).collect();
        let (rgb_file, depth_file) = (raw.join(format!("{i}.rgb")), raw.join(format!("{i}.depth")));
        std::fs::write(&rgb_file, rgb_bytes).unwrap();
        std::fs::write(&depth_file, depth_bytes).unwrap();
        let depth_png = folder.join(format!("depth/{i}.png"));
        frames.push(serde_json::json!({"sec": sec, "nanosec": nsec, "rgb": rgb_file, "depth": depth_file, "depth_png": depth_png}));
        write_rgb_png(&folder.join(format!("rgb/{i}.png")), &f.rgb).unwrap();
        write_gray16_png(&folder.join(format!("depth/{i}.png")), &mm).unwrap();
        writeln!(rgb_txt, "{sec}.{nsec:09} rgb/{i}.png").unwrap();
        let d = nsec + 3_000_000;
        writeln!(depth_txt, "{}.{:09} depth/{i}.png", sec + d / 1_000_000_000, d % 1_000_000_000).unwrap();
    }
    std::fs::write(folder.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(folder.join("depth.txt"), depth_txt).unwrap();
    let camera = rodyn_io::CameraConfig { depth_scale: 1000.0, ..cfg.clone() };
    std::fs::write(folder.join("camera.toml"), camera.to_toml()).unwrap();
    let manifest = |encoding: &str| {
        serde_json::json!({
            "width": w, "height": h,
            "k": [cfg.fx, 0.0, cfg.cx, 0.0, cfg.fy, cfg.cy, 0.0, 0.0, 1.0],
            "d": [cfg.k1, cfg.k2, cfg.p1, cfg.p2, cfg.k3],
            "rgb_topic": "/camera/color/image_raw",
            "depth_topic": "/camera/aligned_depth_to_color/image_raw",
            "info_topic": "/camera/color/camera_info",
            "rgb_encoding": encoding,
            "frames": frames,
        })
    };
    let write_bag = |name: &str, encoding: &str, ext: &str| {
        let m = dir.join(format!("{name}.json"));
        std::fs::write(&m, manifest(encoding).to_string()).unwrap();
        let bag = dir.join(format!("{name}.{ext}"));
        let script = if ext == "bag" { script.with_file_name("write_bag1.py") } else { script.clone() };
        let o = Command::new("python3").args([script.as_os_str(), m.as_os_str(), bag.as_os_str()]).output().unwrap();
        assert!(o.status.success(), "{}: {}", script.display(), stderr(&o));
        bag
    };
    let bag = write_bag("slice", "rgb8", "mcap");
    let bgr = write_bag("slice-bgr", "bgr8", "mcap");
    let ros1 = write_bag("slice-ros1", "bgr8", "bag");
    // Depth as image_transport's compressedDepth (a 16-bit PNG of the millimetres).
    let mut packed = manifest("rgb8");
    packed["depth_compressed"] = true.into();
    packed["depth_topic"] = "/camera/aligned_depth_to_color/image_raw/compressedDepth".into();
    let (m, cdepth) = (dir.join("cdepth.json"), dir.join("cdepth.mcap"));
    std::fs::write(&m, packed.to_string()).unwrap();
    let o = Command::new("python3").args([script.as_os_str(), m.as_os_str(), cdepth.as_os_str()]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));

    // `rodyn check` unpacks it and finds the topics and the camera by type.
    let o = rodyn(&["check", bag.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("/camera/color/image_raw") && err.contains("aligned_depth_to_color"), "{err}");
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(out.contains("8 associated") && out.contains(&format!("fx {}", cfg.fx)), "{out}");
    assert!(out.contains("depth scale   1000 units per metre"), "{out}");

    let small = dir.join("small.toml");
    std::fs::write(
        &small,
        "threads = 2\n[map]\nlog2_table_size = 14\n[tracking]\niterations = 6\nrays = 256\n[mapping]\niterations = 5\n\
         rays = 512\nkeyframe_rays = 1500\nfirst_frame_iterations = 60\nfirst_frame_fit_iterations = 0\nfirst_frame_rays = 512\n",
    )
    .unwrap();
    let run = |seq: &Path, name: &str| {
        let out = dir.join(name);
        let args = ["run", seq.to_str().unwrap(), "--out", out.to_str().unwrap(), "--config", small.to_str().unwrap()];
        let o = rodyn(&[&args[..], &["--no-mesh", "--no-seg", "--preset", "tum"]].concat());
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        std::fs::read(out.join("trajectory.txt")).unwrap()
    };
    let expected = run(&folder, "out-folder");
    assert!(run(&bag, "out-bag") == expected, "the bag's trajectory differs from its pixels' TUM folder's");
    assert!(run(&bgr, "out-bgr") == expected, "a bgr8 bag's trajectory differs");
    assert!(run(&ros1, "out-ros1") == expected, "the ROS 1 bag's trajectory differs");
    assert!(run(&cdepth, "out-cdepth") == expected, "the compressedDepth bag's trajectory differs");
    let o = rodyn(&["check", ros1.to_str().unwrap()]);
    assert!(o.status.success() && String::from_utf8_lossy(&o.stdout).contains("8 associated"), "{}", stderr(&o));
    // The RealSense Viewer's layout: depth in its own camera (480x360, f = 400), 5 cm and 3
    // degrees from the colour camera, in units of 0.1 mm; both streams' extrinsics given from a
    // third reference stream, as librealsense writes them (p_stream = R p_ref + t).
    let colour_cam = PinholeCamera::new(w, h, cfg.fx, cfg.fy, cfg.cx, cfg.cy, Distortion::none()).unwrap();
    let depth_cam = PinholeCamera::new(480, 360, 400.0, 400.0, 239.5, 179.5, Distortion::none()).unwrap();
    let (a, b) = (1.5f64.to_radians(), 0.5f64.to_radians());
    let colour_from_depth = Se3::from_tum([-0.05, 0.01, 0.005], [0.0, a.sin(), 0.0, a.cos()]).unwrap();
    let depth_from_ref = Se3::from_tum([0.02, -0.01, 0.003], [b.sin(), 0.0, 0.0, b.cos()]).unwrap();
    let colour_from_ref = colour_from_depth * depth_from_ref;
    let mut viewer_frames = Vec::new();
    for (i, frame) in frames.iter().enumerate() {
        let f = seq.frame(i).unwrap();
        let own = register_depth(&f.depth_m, &colour_cam, &depth_cam, &colour_from_depth.inverse());
        let units: Vec<u8> = own
            .data()
            .iter()
            .flat_map(|v| if *v < 6.5 { ((v * 10000.0).round() as u16).to_le_bytes() } else { [0, 0] })
            .collect();
        let file = raw.join(format!("{i}.viewer-depth"));
        std::fs::write(&file, units).unwrap();
        let mut fr = frame.clone();
        fr["depth"] = file.to_str().unwrap().into();
        viewer_frames.push(fr);
    }
    let mut viewer = manifest("rgb8");
    viewer["rgb_topic"] = "/device_0/sensor_1/Color_0/image/data".into();
    viewer["depth_topic"] = "/device_0/sensor_0/Depth_0/image/data".into();
    viewer["frames"] = viewer_frames.into();
    viewer["realsense"] = serde_json::json!({
        "depth_size": [480, 360], "depth_k": [400.0, 0.0, 239.5, 0.0, 400.0, 179.5, 0.0, 0.0, 1.0],
        "depth_units": 0.0001, "colour_tf": colour_from_ref.to_tum(), "depth_tf": depth_from_ref.to_tum(),
    });
    let writer = script.with_file_name("write_bag1.py");
    let write_viewer = |name: &str, m: &serde_json::Value| {
        let (json, bag) = (dir.join(format!("{name}.json")), dir.join(format!("{name}.bag")));
        std::fs::write(&json, m.to_string()).unwrap();
        let o = Command::new("python3").args([writer.as_os_str(), json.as_os_str(), bag.as_os_str()]).output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        bag
    };
    // The share of the slice's own depths (registered to colour) that come back, and of those
    // the share within 2 cm.
    let compare = |bag: &Path| -> (f64, f64) {
        let unpacked = Sequence::open(bag, &SequenceOptions::default()).unwrap();
        let (mut both, mut close, mut theirs) = (0usize, 0usize, 0usize);
        for i in 0..8 {
            let (x, y) = (unpacked.frame(i).unwrap().depth_m, seq.frame(i).unwrap().depth_m);
            assert_eq!((x.width(), x.height()), (w, h));
            for (&p, &q) in x.data().iter().zip(y.data()) {
                theirs += usize::from(q > 0.0 && q < 6.5);
                if p > 0.0 && q > 0.0 {
                    both += 1;
                    close += usize::from((p - q).abs() < 0.02);
                }
            }
        }
        (both as f64 / theirs as f64, close as f64 / both.max(1) as f64)
    };
    let rs = write_viewer("viewer", &viewer);
    let o = rodyn(&["check", rs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(out.contains("8 associated") && out.contains("depth scale   5000 units per metre"), "{out}");
    let err = stderr(&o);
    assert!(err.contains("registered from its 480x360 camera 5.1 cm") && err.contains("0.1 mm units"), "{err}");
    let (back, close) = compare(&rs);
    eprintln!("registered: {:.1}% of the slice's depths back, {:.1}% of them within 2 cm", 100.0 * back, 100.0 * close);
    assert!(back > 0.85 && close > 0.95, "{back} back, {close} close");
    // The other reading of the extrinsics (reference from stream) must not pass the same bound.
    let mut inverted = viewer.clone();
    inverted["realsense"]["colour_tf"] = colour_from_ref.inverse().to_tum().into();
    inverted["realsense"]["depth_tf"] = depth_from_ref.inverse().to_tum().into();
    let (_, wrong) = compare(&write_viewer("viewer-inverted", &inverted));
    eprintln!("with the extrinsics inverted: {:.1}% within 2 cm", 100.0 * wrong);
    assert!(wrong < 0.9, "inverted extrinsics still give {wrong}: the test cannot tell the directions apart");
    // Without its colour stream's extrinsics the depth cannot be registered: refused, naming them.
    viewer["realsense"]["colour_tf"] = serde_json::Value::Null;
    let o = rodyn(&["check", write_viewer("viewer-no-tf", &viewer).to_str().unwrap()]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("RealSense Viewer") && err.contains("Color_0/tf/N"), "{err}");
    // A ROS 1 bag cut short loses its index: refused, naming it.
    let bytes = std::fs::read(&ros1).unwrap();
    let cut1 = dir.join("cut1.bag");
    std::fs::write(&cut1, &bytes[..bytes.len() / 2]).unwrap();
    let o = rodyn(&["check", cut1.to_str().unwrap()]);
    let err = stderr(&o);
    assert!(
        !o.status.success() && err.contains("cut1.bag") && err.contains("reindex") && !err.contains("panicked"),
        "{err}"
    );

    // Named topics: a colour topic as depth is refused, naming the topic and its encoding.
    let o = rodyn(&["check", bag.to_str().unwrap(), "--depth-topic", "/camera/color/image_raw"]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("/camera/color/image_raw") && err.contains("rgb8"), "{err}");
    let o = rodyn(&["check", bag.to_str().unwrap(), "--rgb-topic", "/nope"]);
    assert!(!o.status.success() && stderr(&o).contains("/nope"), "{}", stderr(&o));
    // A truncated bag: an error naming it, no panic, nothing unpacked.
    let bytes = std::fs::read(&bag).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = rodyn(&["check", cut.to_str().unwrap()]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("cut.mcap") && !err.contains("panicked"), "{err}");
    assert!(!dir.join("cut.mcap.frames").exists() && !dir.join("cut.mcap.frames.partial").exists(), "no frames folder");
}
