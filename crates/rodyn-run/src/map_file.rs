//! The map folder of a run (`OUT/map`): `field.rfld` (the neural field, `rodyn_field::Field::save`)
//! and `map.toml` (layout version, the processed camera, every keyframe's frame, time and pose),
//! and the mesh a run writes from it (OUT/mesh.ply).

use anyhow::{bail, Context, Result};
use rodyn_field::Field;
use rodyn_geom::{Distortion, PinholeCamera, Se3};
use rodyn_io::PlyMesh;
use rodyn_slam::{extract_mesh, Mesh, Slam, Views};
use std::path::Path;

/// Version of the map folder's layout (`map/map.toml`, `map/field.rfld`).
pub const MAP_VERSION: u32 = 1;

/// map.toml of a run.
pub fn map_toml(slam: &Slam) -> String {
    let c = slam.camera();
    let parameters = slam.field().map_or(0, |f| f.params().len());
    let mut s = format!(
        "# rodyn map (rodyn run): the field is field.rfld; keyframe poses are world_from_cam, TUM order tx ty tz qx qy qz qw\nversion = {MAP_VERSION}\nfield_parameters = {parameters}\n\n[camera]\nwidth = {}\nheight = {}\nfx = {:?}\nfy = {:?}\ncx = {:?}\ncy = {:?}\n",
        c.width, c.height, c.fx, c.fy, c.cx, c.cy
    );
    for kf in slam.keyframes().keyframes() {
        let p = kf.world_from_cam.to_tum();
        s += &format!(
            "\n[[keyframes]]\nframe = {}\ntimestamp_s = {:?}\npose = [{:?}, {:?}, {:?}, {:?}, {:?}, {:?}, {:?}]\n",
            kf.frame, kf.timestamp_s, p[0], p[1], p[2], p[3], p[4], p[5], p[6]
        );
    }
    s
}

/// The mesh as a PLY file; returns it as written.
pub fn write_ply(mesh: Mesh, path: &Path) -> Result<PlyMesh> {
    let ply = PlyMesh { vertices: mesh.vertices, normals: mesh.normals, colors: mesh.colours, faces: mesh.triangles };
    ply.write(path).with_context(|| format!("writing {}", path.display()))?;
    Ok(ply)
}

/// Writes the run's mesh (from its keyframes' views) to `path`.
pub fn write_slam_mesh(slam: &mut Slam, path: &Path) -> Result<PlyMesh> {
    let poses: Vec<Se3> = slam.keyframes().keyframes().iter().map(|k| k.world_from_cam).collect();
    let camera = *slam.camera();
    let cfg = slam.config().clone();
    let Some(field) = slam.field().cloned() else { bail!("no map to mesh (no frame was processed)") };
    let views = Views { camera: &camera, poses: &poses, far_m: cfg.render.far_m };
    let mesh = extract_mesh(slam.engine_mut(), &field, &views, &cfg.mesh)?;
    write_ply(mesh, path)
}

/// A saved map: the field and what map.toml says.
pub struct SavedMap {
    /// The field.
    pub field: Field,
    /// The processed camera.
    pub camera: PinholeCamera,
    /// Keyframes: frame, timestamp, world_from_cam.
    pub keyframes: Vec<(usize, f64, Se3)>,
}

/// Reads a map folder (OUT/map, or the run folder OUT).
pub fn read_map(path: &Path) -> Result<SavedMap> {
    let dir = if path.join("map.toml").is_file() { path.to_path_buf() } else { path.join("map") };
    let toml_path = dir.join("map.toml");
    let aside = dir.with_file_name("map.old");
    if !dir.exists() && aside.join("map.toml").is_file() {
        bail!(
            "{}: missing; the run stopped while replacing its map: {} holds the one before (rename it to map)",
            dir.display(),
            aside.display()
        );
    }
    let text = std::fs::read_to_string(&toml_path).with_context(|| {
        format!("reading {} (a rodyn map folder holds map.toml and field.rfld)", toml_path.display())
    })?;
    let doc: toml::Value = toml::from_str(&text).with_context(|| format!("parsing {}", toml_path.display()))?;
    let version = doc.get("version").and_then(toml::Value::as_integer).unwrap_or(-1);
    if version != MAP_VERSION as i64 {
        bail!("{}: map version {version}, this build reads version {MAP_VERSION}", toml_path.display());
    }
    let num = |t: &toml::Value, k: &str| -> Result<f64> {
        t.get(k)
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
            .with_context(|| format!("{}: missing number `{k}`", toml_path.display()))
    };
    let cam = doc.get("camera").with_context(|| format!("{}: no [camera]", toml_path.display()))?;
    let camera = PinholeCamera::new(
        num(cam, "width")? as usize,
        num(cam, "height")? as usize,
        num(cam, "fx")?,
        num(cam, "fy")?,
        num(cam, "cx")?,
        num(cam, "cy")?,
        Distortion::none(),
    )
    .with_context(|| format!("{}: [camera]", toml_path.display()))?;
    let mut keyframes = Vec::new();
    for (i, kf) in
        doc.get("keyframes").and_then(toml::Value::as_array).map(Vec::as_slice).unwrap_or(&[]).iter().enumerate()
    {
        let pose: Vec<f64> = kf
            .get("pose")
            .and_then(toml::Value::as_array)
            .map(|a| a.iter().filter_map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64))).collect())
            .unwrap_or_default();
        let p = (pose.len() == 7)
            .then(|| Se3::from_tum([pose[0], pose[1], pose[2]], [pose[3], pose[4], pose[5], pose[6]]))
            .flatten()
            .with_context(|| {
                format!("{}: keyframe {i}: `pose` must be 7 numbers tx ty tz qx qy qz qw", toml_path.display())
            })?;
        let frame = num(kf, "frame")?;
        if !(frame >= 0.0 && frame.fract() == 0.0) {
            bail!("{}: keyframe {i}: `frame` {frame} is not a frame index", toml_path.display());
        }
        keyframes.push((frame as usize, num(kf, "timestamp_s")?, p));
    }
    let field_path = dir.join("field.rfld");
    let field = Field::load(&field_path)?;
    // (Maps written before the count was recorded have none to compare.)
    let expected = doc.get("field_parameters").map(|_| num(&doc, "field_parameters")).transpose()?;
    if let Some(expected) = expected.filter(|&e| e != field.params().len() as f64) {
        bail!(
            "{} has {} parameters, {} says {expected}: the two files are not from the same run",
            field_path.display(),
            field.params().len(),
            toml_path.display()
        );
    }
    Ok(SavedMap { field, camera, keyframes })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_map_left_aside_by_a_stopped_swap_is_named() {
        // `write_map` moves OUT/map to OUT/map.old before OUT/map.partial takes its place; a
        // run stopped between the two leaves no map, and reading it says where the old one is.
        let out = rodyn_testdata::TestDir::new("map-aside");
        std::fs::create_dir_all(out.join("map.old")).unwrap();
        std::fs::write(out.join("map.old/map.toml"), "version = 1\n").unwrap();
        let e = format!("{:#}", read_map(&out).err().unwrap());
        assert!(e.contains("map.old") && e.contains("rename it to map"), "{e}");
    }
}
