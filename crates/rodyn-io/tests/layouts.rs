//! Replica, ScanNet and ICL-NUIM folders: recognised by their files, their cameras and depth scales,
//! frames in number order, ground truth, and bad exports.
#![allow(clippy::unwrap_used)]

use rodyn_geom::Image;
use rodyn_io::image_io::write_gray16_png;
use rodyn_io::{CameraSource, Layout, Sequence, SequenceOptions};
use std::path::Path;

fn matrix(tx: f64) -> [[f64; 4]; 4] {
    [[1.0, 0.0, 0.0, tx], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
}

fn line(m: &[[f64; 4]; 4]) -> String {
    m.iter().flatten().map(|v| v.to_string()).collect::<Vec<_>>().join(" ")
}

fn touch(path: &Path) {
    std::fs::write(path, b"").unwrap();
}

#[test]
fn a_replica_export_has_the_renders_camera_and_its_frames_in_number_order() {
    let dir = rodyn_testdata::TestDir::new("layout-replica");
    let results = dir.join("results");
    std::fs::create_dir_all(&results).unwrap();
    let mut traj = String::new();
    for k in 0..12 {
        touch(&results.join(format!("frame{k:06}.jpg")));
        touch(&results.join(format!("depth{k:06}.png")));
        traj += &(line(&matrix(k as f64)) + "\n");
    }
    touch(&results.join("notes.jpg"));
    std::fs::write(dir.join("traj.txt"), traj).unwrap();
    let seq = Sequence::open(&dir, &SequenceOptions::default()).unwrap();
    assert_eq!(seq.layout(), Layout::Replica);
    let (cam, cfg) = (seq.camera(), seq.camera_config());
    assert_eq!((cam.width, cam.height, cam.fx, cam.cx, cam.cy), (1200, 680, 600.0, 599.5, 339.5));
    assert_eq!(cfg.depth_scale, 6553.5);
    assert_eq!(seq.len(), 12, "notes.jpg is not a frame");
    let e = &seq.entries()[10];
    assert!(e.rgb_path.ends_with("frame000010.jpg") && e.depth_path.ends_with("depth000010.png"));
    assert_eq!(e.timestamp_s, 10.0 / 30.0);
    let t = e.world_from_cam_gt.unwrap().matrix();
    assert_eq!(t[(0, 3)], 10.0, "frame 10 has traj.txt's line 10");
    // A preset or --depth-scale still wins over the layout's camera.
    let options = SequenceOptions { depth_scale: Some(1000.0), ..SequenceOptions::default() };
    assert_eq!(Sequence::open(&dir, &options).unwrap().camera_config().depth_scale, 1000.0);
    let fr1 =
        SequenceOptions { camera: CameraSource::Preset(rodyn_io::CameraPreset::Fr1), ..SequenceOptions::default() };
    assert_eq!(Sequence::open(&dir, &fr1).unwrap().camera().width, 640);
    // A bad line of traj.txt and a missing depth image name their file.
    std::fs::write(dir.join("traj.txt"), "1 2 3\n").unwrap();
    let e = Sequence::open(&dir, &SequenceOptions::default()).unwrap_err().to_string();
    assert!(e.contains("traj.txt:1") && e.contains("16 numbers"), "{e}");
    std::fs::remove_file(dir.join("traj.txt")).unwrap();
    let seq = Sequence::open(&dir, &SequenceOptions::default()).unwrap();
    assert_eq!(seq.info().frames_with_gt, 0, "without traj.txt no ground truth");
    std::fs::remove_file(results.join("depth000003.png")).unwrap();
    let e = Sequence::open(&dir, &SequenceOptions::default()).unwrap_err().to_string();
    assert!(e.contains("depth000003.png") && e.contains("frame000003.jpg"), "{e}");
}

#[test]
fn a_scannet_export_has_its_depth_camera_and_lost_poses_are_frames_without_ground_truth() {
    let dir = rodyn_testdata::TestDir::new("layout-scannet");
    for d in ["color", "depth", "pose", "intrinsic"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    for k in 0..3 {
        touch(&dir.join(format!("color/{k}.jpg")));
        write_gray16_png(&dir.join(format!("depth/{k}.png")), &Image::filled(8, 6, 1500u16)).unwrap();
        let m = matrix(k as f64);
        let rows: Vec<String> = m.iter().map(|r| r.map(|v| v.to_string()).join(" ")).collect();
        let text = if k == 1 { "-inf -inf -inf -inf\n".repeat(4) } else { rows.join("\n") };
        std::fs::write(dir.join(format!("pose/{k}.txt")), text).unwrap();
    }
    let k = "577.5 0 318.9 0\n0 578.7 242.7 0\n0 0 1 0\n0 0 0 1\n";
    std::fs::write(dir.join("intrinsic/intrinsic_depth.txt"), k).unwrap();
    let seq = Sequence::open(&dir, &SequenceOptions::default()).unwrap();
    assert_eq!(seq.layout(), Layout::ScanNet);
    let cam = seq.camera();
    assert_eq!((cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy), (8, 6, 577.5, 578.7, 318.9, 242.7));
    assert_eq!(seq.camera_config().depth_scale, 1000.0);
    let gt: Vec<bool> = seq.entries().iter().map(|e| e.world_from_cam_gt.is_some()).collect();
    assert_eq!(gt, [true, false, true], "frame 1's pose is -inf: lost");
    assert!(seq.frame(0).is_err(), "the empty colour file is an error, not a panic");
    std::fs::write(dir.join("intrinsic/intrinsic_depth.txt"), "577.5 0 318.9\n").unwrap();
    let e = Sequence::open(&dir, &SequenceOptions::default()).unwrap_err().to_string();
    assert!(e.contains("intrinsic_depth.txt") && e.contains("4x4"), "{e}");
}

#[test]
fn an_icl_nuim_folder_has_the_renders_camera_and_ground_truth_by_frame_number() {
    // An ICL-NUIM folder written from the real TUM slice's first frames (same PNG formats,
    // same depth units), ground truth for frames 1-3 as the release has it (none for frame 0).
    let Some(tum) = rodyn_testdata::tum_slice() else { return };
    let src = Sequence::open(&tum, &SequenceOptions::default()).unwrap();
    let dir = rodyn_testdata::TestDir::new("layout-icl");
    for d in ["rgb", "depth"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    let (mut gt, mut assoc) = (String::new(), String::new());
    for k in 0..4 {
        let e = &src.entries()[k];
        std::fs::copy(&e.rgb_path, dir.join(format!("rgb/{k}.png"))).unwrap();
        std::fs::copy(&e.depth_path, dir.join(format!("depth/{k}.png"))).unwrap();
        assoc += &format!("{k} depth/{k}.png {k} rgb/{k}.png\n");
        if k > 0 {
            let p = e.world_from_cam_gt.unwrap().to_tum();
            gt += &format!("{k} {} {} {} {} {} {} {}\n", p[0], p[1], p[2], p[3], p[4], p[5], p[6]);
        }
    }
    std::fs::write(dir.join("associations.txt"), assoc).unwrap();
    std::fs::write(dir.join("livingRoom0.gt.freiburg"), &gt).unwrap();
    let seq = Sequence::open(&dir, &SequenceOptions::default()).unwrap();
    assert_eq!(seq.layout(), Layout::IclNuim);
    let cam = seq.camera();
    assert_eq!((cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy), (640, 480, 481.2, 480.0, 319.5, 239.5));
    assert_eq!(seq.camera_config().depth_scale, 5000.0);
    assert_eq!(seq.len(), 4);
    assert_eq!(seq.entries()[2].timestamp_s, 2.0 / 30.0);
    let has_gt: Vec<bool> = seq.entries().iter().map(|e| e.world_from_cam_gt.is_some()).collect();
    assert_eq!(has_gt, [false, true, true, true], "frame N has the line numbered N");
    let (a, b) = (seq.entries()[3].world_from_cam_gt.unwrap(), src.entries()[3].world_from_cam_gt.unwrap());
    assert!((a.translation - b.translation).norm() < 1e-9);
    let (f, g) = (seq.frame(3).unwrap(), src.frame(3).unwrap());
    assert!(f.rgb == g.rgb && f.depth_m == g.depth_m, "the same pixels and depths as the TUM frame");
    // Without associations.txt the ground-truth file alone marks the layout.
    std::fs::remove_file(dir.join("associations.txt")).unwrap();
    assert_eq!(Sequence::open(&dir, &SequenceOptions::default()).unwrap().layout(), Layout::IclNuim);
    // A first column that is not a frame number, and two ground-truth files, name the files.
    std::fs::write(dir.join("livingRoom0.gt.freiburg"), gt.replacen("1 ", "1.5 ", 1)).unwrap();
    let e = Sequence::open(&dir, &SequenceOptions::default()).unwrap_err().to_string();
    assert!(e.contains("livingRoom0.gt.freiburg") && e.contains("frame number"), "{e}");
    let twice = format!("{gt}{}", gt.lines().next().unwrap());
    std::fs::write(dir.join("livingRoom0.gt.freiburg"), twice).unwrap();
    let e = Sequence::open(&dir, &SequenceOptions::default()).unwrap_err().to_string();
    assert!(e.contains("livingRoom0.gt.freiburg") && e.contains("frame 1 has two lines"), "{e}");
    std::fs::write(dir.join("livingRoom0.gt.freiburg"), &gt).unwrap();
    std::fs::write(dir.join("livingRoom1.gt.freiburg"), &gt).unwrap();
    let e = Sequence::open(&dir, &SequenceOptions::default()).unwrap_err().to_string();
    assert!(e.contains("livingRoom0.gt.freiburg") && e.contains("livingRoom1.gt.freiburg"), "{e}");
}
