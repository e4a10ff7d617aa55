//! Dataset layouts end to end: one synthetic sequence written as a TUM folder, a Replica export
//! and a ScanNet export from the same pixels gives the same trajectory, byte for byte, under
//! `rodyn run`; `rodyn info` names each layout; a broken export fails naming the file.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use rodyn_geom::{Image, Rgb8, Se3};
use rodyn_io::image_io::{write_gray16_png, write_rgb_png};
use rodyn_io::{Sequence, SequenceOptions};
use std::fmt::Write as _;
use std::path::Path;
use std::process::{Command, Output};

fn rodyn(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rodyn")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Frame `k`'s time in the layouts without timestamps (30 Hz).
fn time_of(k: usize) -> f64 {
    k as f64 / 30.0
}

fn matrix_rows(pose: &Se3) -> Vec<String> {
    let m = pose.matrix();
    (0..4).map(|r| (0..4).map(|c| format!("{:?}", m[(r, c)])).collect::<Vec<_>>().join(" ")).collect()
}

/// Each output pixel repeated over a 2x2 block: the area resample back is exact.
fn doubled(img: &Image<Rgb8>) -> Image<Rgb8> {
    Image::from_fn(img.width() * 2, img.height() * 2, |x, y| img[(x / 2, y / 2)])
}

struct Source {
    rgb: Vec<Image<Rgb8>>,
    depth_mm: Vec<Image<u16>>,
    poses: Vec<Se3>,
    intrinsics: [f64; 4],
    size: (usize, usize),
}

/// Writes the three layouts (colour PNGs under `.jpg` names: the reader goes by content).
fn write_layouts(src: &Source, dir: &Path) {
    let [fx, fy, cx, cy] = src.intrinsics;
    let (w, h) = src.size;
    let camera = format!(
        "width = {w}\nheight = {h}\nfx = {fx:?}\nfy = {fy:?}\ncx = {cx:?}\ncy = {cy:?}\ndepth_scale = 1000.0\n"
    );
    let (tum, replica, scannet) = (dir.join("tum"), dir.join("replica"), dir.join("scannet"));
    for d in ["rgb", "depth"] {
        std::fs::create_dir_all(tum.join(d)).unwrap();
    }
    for d in ["color", "depth", "pose", "intrinsic"] {
        std::fs::create_dir_all(scannet.join(d)).unwrap();
    }
    std::fs::create_dir_all(replica.join("results")).unwrap();
    let (mut rgb_txt, mut depth_txt, mut gt_txt, mut traj) =
        (String::new(), String::new(), String::new(), String::new());
    for (k, ((rgb, depth), pose)) in src.rgb.iter().zip(&src.depth_mm).zip(&src.poses).enumerate() {
        let t = time_of(k);
        write_rgb_png(&tum.join(format!("rgb/{k}.png")), rgb).unwrap();
        write_gray16_png(&tum.join(format!("depth/{k}.png")), depth).unwrap();
        writeln!(rgb_txt, "{t:?} rgb/{k}.png").unwrap();
        writeln!(depth_txt, "{t:?} depth/{k}.png").unwrap();
        let q = pose.to_tum();
        writeln!(gt_txt, "{t:?} {}", q.map(|v| format!("{v:?}")).join(" ")).unwrap();
        write_rgb_png(&replica.join(format!("results/frame{k:06}.jpg")), rgb).unwrap();
        write_gray16_png(&replica.join(format!("results/depth{k:06}.png")), depth).unwrap();
        writeln!(traj, "{}", matrix_rows(pose).join(" ")).unwrap();
        write_rgb_png(&scannet.join(format!("color/{k}.jpg")), &doubled(rgb)).unwrap();
        write_gray16_png(&scannet.join(format!("depth/{k}.png")), depth).unwrap();
        std::fs::write(scannet.join(format!("pose/{k}.txt")), matrix_rows(pose).join("\n") + "\n").unwrap();
    }
    std::fs::write(tum.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(tum.join("depth.txt"), depth_txt).unwrap();
    std::fs::write(tum.join("groundtruth.txt"), gt_txt).unwrap();
    std::fs::write(tum.join("camera.toml"), &camera).unwrap();
    std::fs::write(replica.join("traj.txt"), traj).unwrap();
    std::fs::write(replica.join("camera.toml"), &camera).unwrap();
    let k = format!("{fx:?} 0 {cx:?} 0\n0 {fy:?} {cy:?} 0\n0 0 1 0\n0 0 0 1\n");
    std::fs::write(scannet.join("intrinsic/intrinsic_depth.txt"), k).unwrap();
}

#[test]
fn replica_and_scannet_exports_run_as_the_tum_folder_of_their_pixels() {
    let dir = rodyn_testdata::TestDir::new("layouts");
    let synth = dir.join("synth");
    let args = ["synth", "--preset", "walking_xyz", "--frames", "8", "--size", "160x120", "--exact", "--out"];
    let o = rodyn(&[&args[..], &[synth.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let seq = Sequence::open(&synth, &SequenceOptions::default()).unwrap();
    let cam = *seq.camera();
    let mut src = Source {
        rgb: Vec::new(),
        depth_mm: Vec::new(),
        poses: Vec::new(),
        intrinsics: [cam.fx, cam.fy, cam.cx, cam.cy],
        size: (cam.width, cam.height),
    };
    for i in 0..seq.len() {
        let f = seq.frame(i).unwrap();
        src.depth_mm.push(Image::from_fn(cam.width, cam.height, |x, y| (f.depth_m[(x, y)] * 1000.0).round() as u16));
        src.rgb.push(f.rgb);
        src.poses.push(f.world_from_cam_gt.unwrap());
    }
    write_layouts(&src, &dir);

    // Each opens as its layout, with every frame, its ground truth and (ScanNet) the depth
    // camera read from intrinsic_depth.txt.
    for (name, layout) in [("tum", "TUM"), ("replica", "Replica"), ("scannet", "ScanNet")] {
        let s = Sequence::open(dir.join(name), &SequenceOptions::default()).unwrap();
        assert_eq!((s.layout().name(), s.len(), s.info().frames_with_gt), (layout, 8, 8), "{name}");
        let c = s.camera();
        assert_eq!((c.width, c.height, c.fx, c.cy), (cam.width, cam.height, cam.fx, cam.cy), "{name}");
        let f = s.frame(3).unwrap();
        assert_eq!(f.rgb, src.rgb[3], "{name}: colour of frame 3");
        let gt = f.world_from_cam_gt.unwrap().distance_to(&src.poses[3]);
        assert!(gt.0 < 1e-9 && gt.1 < 1e-9, "{name}: ground truth of frame 3 {gt:?}");
        let o = rodyn(&["info", dir.join(name).to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("({layout} layout)")), "{name}");
    }
    let cfg = dir.join("small.toml");
    std::fs::write(
        &cfg,
        "threads = 2\n[preprocess]\nscale = 1.0\n[map]\nlog2_table_size = 14\n[tracking]\niterations = 6\nrays = 256\n\
         border_px = 8\n[mapping]\niterations = 5\nrays = 512\nkeyframe_rays = 1500\nfirst_frame_iterations = 60\nfirst_frame_fit_iterations = 0\n\
         first_frame_rays = 512\n",
    )
    .unwrap();
    let run = |name: &str| {
        let out = dir.join(format!("out-{name}"));
        let seq = dir.join(name);
        let args = ["run", seq.to_str().unwrap(), "--out", out.to_str().unwrap(), "--config", cfg.to_str().unwrap()];
        let o = rodyn(&[&args[..], &["--no-mesh", "--preset", "tum"]].concat());
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        std::fs::read(out.join("trajectory.txt")).unwrap()
    };
    let tum = run("tum");
    assert_eq!(String::from_utf8_lossy(&tum).lines().filter(|l| !l.starts_with('#')).count(), 8);
    assert!(run("replica") == tum, "the Replica export's trajectory differs from the TUM folder's");
    assert!(run("scannet") == tum, "the ScanNet export's trajectory differs from the TUM folder's");

    // A frame without its depth, a short traj.txt: errors naming the file.
    std::fs::remove_file(dir.join("scannet/depth/5.png")).unwrap();
    let o = rodyn(&["info", dir.join("scannet").to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("depth/5.png"), "{}", stderr(&o));
    let traj = std::fs::read_to_string(dir.join("replica/traj.txt")).unwrap();
    let short: Vec<&str> = traj.lines().take(4).collect();
    std::fs::write(dir.join("replica/traj.txt"), short.join("\n") + "\n").unwrap();
    let o = rodyn(&["info", dir.join("replica").to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("traj.txt"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
}
