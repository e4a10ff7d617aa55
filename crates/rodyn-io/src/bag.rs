//! Robot recordings: ROS 2 bags in MCAP and ROS 1 bags (v2.0), their colour and depth
//! `sensor_msgs/Image` (or a `CompressedImage` colour stream) and `sensor_msgs/CameraInfo`,
//! unpacked once into a TUM-layout folder beside the bag (`BAG.frames/`), which every command
//! then reads as any sequence.
//!
//! The containers are read with Foxglove's `mcap` crate (the format's reference implementation,
//! streaming, zstd and lz4 chunks; unindexed files are read the same way) and the `rosbag` crate
//! (ROS 1: chunks raw, bz2 or lz4; the bag must be indexed, as `rosbag record` leaves it); the
//! messages (CDR for ROS 2, ROS 1's own serialisation) are decoded here for the three types. Topics are found by type and encoding (a
//! colour stream: rgb8, bgr8, rgba8, bgra8, mono8 or JPEG/PNG; a depth stream: 16UC1 in mm or
//! 32FC1 in m, or image_transport's compressedDepth (PNG), registered to the colour image) or
//! named. Colour and depth are associated by
//! their header stamps as TUM's are. 32FC1 depth is stored at 1/5000 m (to 13.1 m).
//!
//! The RealSense Viewer's recordings (`/device_0/sensor_0/Depth_0/image/data` beside
//! `/device_0/sensor_1/Color_0/image/data`) hold each sensor's own image: their depth is
//! registered to the colour camera here ([`crate::register::register_depth`]), from the two
//! streams' `info/camera_info` and `tf/N` (librealsense's extrinsics from the reference stream
//! N to each stream) and the depth units (`option/Depth Units/value`, else 1 mm), and stored
//! at 1/5000 m.

use crate::camera_config::CameraConfig;
use crate::fsutil::write_atomic;
use crate::image_io::{decode_depth_raw, decode_rgb, write_gray16_png, write_rgb_png};
use crate::{IoError, Result};
use rodyn_geom::{Image, PinholeCamera, Rgb8, Se3};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The unpacker's version in BAG.frames/unpacked.toml: a folder unpacked by an earlier one is
/// unpacked again (2: registered RealSense Viewer depth, compressedDepth).
const UNPACKER: u32 = 2;

/// Which topics to read (None: found by type and encoding).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BagTopics {
    /// The colour image topic.
    pub rgb: Option<String>,
    /// The depth image topic.
    pub depth: Option<String>,
}

/// Whether `path` is an MCAP bag: an `.mcap` file, or a rosbag2 folder (`metadata.yaml` and one
/// `.mcap` file).
pub fn bag_file(path: &Path) -> Option<PathBuf> {
    if path.is_file() {
        return (path.extension().is_some_and(|e| e == "mcap" || e == "bag")).then(|| path.to_path_buf());
    }
    if !path.join("metadata.yaml").is_file() {
        return None;
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files.into_iter().next()
}

/// The folder a bag's frames are unpacked into.
pub fn frames_dir(bag: &Path) -> PathBuf {
    let mut name = bag.as_os_str().to_owned();
    name.push(".frames");
    PathBuf::from(name)
}

/// Unpacks the bag into [`frames_dir`] unless it holds this bag's frames already (same size,
/// modification time and topics); returns the folder and its depth PNGs' units per metre.
pub fn unpack(bag: &Path, topics: &BagTopics) -> Result<(PathBuf, f64)> {
    let out = frames_dir(bag);
    let meta = std::fs::metadata(bag).map_err(|e| IoError::read(bag, e))?;
    let mtime = meta.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
    let stamp = format!(
        "unpacker = {UNPACKER}\nbag = {:?}\nbytes = {}\nmodified_ns = {}\nrgb_topic = {:?}\ndepth_topic = {:?}\n",
        bag.display().to_string(),
        meta.len(),
        mtime.map_or(0, |d| d.as_nanos()),
        topics.rgb,
        topics.depth
    );
    let stamp_file = out.join("unpacked.toml");
    if let Some(scale) = std::fs::read_to_string(&stamp_file)
        .ok()
        .and_then(|s| s.strip_prefix(&stamp)?.trim().strip_prefix("depth_scale = ")?.parse::<f64>().ok())
    {
        return Ok((out, scale));
    }
    let plan = survey(bag, topics)?;
    eprintln!(
        "rodyn: unpacking {} (colour {}, depth {}{}{}) into {}",
        bag.display(),
        plan.rgb.topic,
        plan.depth.topic,
        plan.info.as_ref().map(|i| format!(", camera {}", i.topic)).unwrap_or_default(),
        plan.register.as_ref().map_or(String::new(), |r| format!(
            ", depth registered from its {}x{} camera {:.1} cm from the colour camera's, {} mm units",
            r.depth_cam.width,
            r.depth_cam.height,
            100.0 * r.colour_from_depth.translation.norm(),
            (1e9 * r.units_m).round() / 1e6
        )),
        out.display()
    );
    // Into a fresh folder beside it, renamed into place once whole.
    let tmp = PathBuf::from(format!("{}.partial", out.display()));
    let _ = std::fs::remove_dir_all(&tmp);
    for d in ["rgb", "depth"] {
        std::fs::create_dir_all(tmp.join(d)).map_err(|e| IoError::write(&tmp, e))?;
    }
    let scale = plan.depth_scale();
    if let Err(e) = write_frames(bag, &plan, &tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    let stamp = format!("{stamp}depth_scale = {scale:?}\n");
    std::fs::write(tmp.join("unpacked.toml"), stamp).map_err(|e| IoError::write(&tmp, e))?;
    let _ = std::fs::remove_dir_all(&out);
    std::fs::rename(&tmp, &out).map_err(|e| IoError::write(&out, e))?;
    Ok((out, scale))
}

/// A topic of the bag and what its first message said.
#[derive(Clone, Debug)]
struct Stream {
    topic: String,
    kind: Kind,
    encoding: String,
    size: (usize, usize),
    count: usize,
    /// The first message of a camera, transform or number topic (with its wire encoding).
    first: Option<(String, Vec<u8>)>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Image,
    Compressed,
    Info,
    Transform,
    Number,
}

struct Plan {
    rgb: Stream,
    depth: Stream,
    info: Option<Stream>,
    /// A RealSense Viewer recording's depth, registered to its colour camera as it is written.
    register: Option<Registration>,
}

/// How a RealSense Viewer recording's depth images become the colour camera's.
struct Registration {
    depth_cam: PinholeCamera,
    colour_cam: PinholeCamera,
    colour_from_depth: Se3,
    /// Metres per unit of the depth images.
    units_m: f64,
}

impl Registration {
    /// A depth image of the depth camera (`units_m` per unit) as the colour camera sees it, at
    /// `depth_scale` units per metre.
    fn apply(&self, raw: &Image<u16>, depth_scale: f64) -> Image<u16> {
        let metres = Image::from_fn(raw.width(), raw.height(), |x, y| (f64::from(raw[(x, y)]) * self.units_m) as f32);
        let seen = crate::register::register_depth(&metres, &self.depth_cam, &self.colour_cam, &self.colour_from_depth);
        Image::from_fn(seen.width(), seen.height(), |x, y| depth_units(f64::from(seen[(x, y)]), depth_scale))
    }
}

/// `metres` at `depth_scale` units per metre; 0 (no depth) where it is not a positive depth
/// the 16 bits hold.
fn depth_units(metres: f64, depth_scale: f64) -> u16 {
    let units = metres * depth_scale;
    if units.is_finite() && units > 0.0 && units < 65535.5 {
        units.round() as u16
    } else {
        0
    }
}

impl Plan {
    /// Units per metre of the depth PNGs written: 16UC1 is in mm, 32FC1 metres and registered
    /// depth go to 1/5000 m.
    fn depth_scale(&self) -> f64 {
        if self.depth.encoding.starts_with("32FC1") || self.register.is_some() {
            5000.0
        } else {
            1000.0
        }
    }
}

const COLOUR: [&str; 5] = ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"];
const DEPTH: [&str; 3] = ["16UC1", "mono16", "32FC1"];

fn kind_of(schema: &str) -> Option<Kind> {
    match schema {
        "sensor_msgs/msg/Image" | "sensor_msgs/Image" => Some(Kind::Image),
        "sensor_msgs/msg/CompressedImage" | "sensor_msgs/CompressedImage" => Some(Kind::Compressed),
        "sensor_msgs/msg/CameraInfo" | "sensor_msgs/CameraInfo" => Some(Kind::Info),
        "geometry_msgs/msg/Transform" | "geometry_msgs/Transform" => Some(Kind::Transform),
        "std_msgs/msg/Float32" | "std_msgs/Float32" => Some(Kind::Number),
        _ => None,
    }
}

/// Every message of the bag with its topic, type and encoding (`cdr` or `ros1`), in file order.
fn messages(bag: &Path, each: impl FnMut(&str, &str, &str, &[u8]) -> Result<()>) -> Result<usize> {
    if bag.extension().is_some_and(|e| e == "bag") {
        ros1_messages(bag, each)
    } else {
        mcap_messages(bag, each)
    }
}

/// A ROS 1 bag's messages, through the `rosbag` crate once its header is checked here (an
/// unindexed or truncated bag's index position lies outside the file).
fn ros1_messages(bag: &Path, mut each: impl FnMut(&str, &str, &str, &[u8]) -> Result<()>) -> Result<usize> {
    let bad = |message: String| IoError::Config { path: bag.to_path_buf(), message };
    let len = std::fs::metadata(bag).map_err(|e| IoError::read(bag, e))?.len();
    let (index_pos, header_end) = ros1_index_pos(bag)?;
    if index_pos < header_end || index_pos > len {
        return Err(bad(format!(
            "a ROS 1 bag without its index (index at byte {index_pos} of {len}: unindexed or truncated); \
             `rosbag reindex` it"
        )));
    }
    let reader = rosbag::RosBag::new(bag).map_err(|e| bad(format!("not a ROS 1 bag: {e}")))?;
    let mut topics: std::collections::HashMap<u32, (String, String)> = std::collections::HashMap::new();
    let mut n = 0;
    for record in reader.chunk_records() {
        let record = record.map_err(|e| bad(format!("corrupt ROS 1 bag after {n} messages: {e}")))?;
        let rosbag::ChunkRecord::Chunk(chunk) = record else { continue };
        for m in chunk.messages() {
            match m.map_err(|e| bad(format!("corrupt ROS 1 bag after {n} messages: {e}")))? {
                rosbag::MessageRecord::Connection(c) => {
                    topics.insert(c.id, (c.topic.to_string(), c.tp.to_string()));
                }
                rosbag::MessageRecord::MessageData(d) => {
                    let (topic, tp) = topics
                        .get(&d.conn_id)
                        .ok_or_else(|| bad(format!("a message of unknown connection {}", d.conn_id)))?;
                    each(topic, tp, "ros1", d.data)?;
                    n += 1;
                }
            }
        }
    }
    Ok(n)
}

/// The index position of a ROS 1 bag's header record (its `index_pos` field) and where that
/// record ends (the chunks start there).
fn ros1_index_pos(bag: &Path) -> Result<(u64, u64)> {
    use std::io::Read;
    let bad = |message: &str| IoError::Config { path: bag.to_path_buf(), message: message.into() };
    let mut f = std::fs::File::open(bag).map_err(|e| IoError::read(bag, e))?;
    let mut head = vec![0u8; 13 + 4];
    f.read_exact(&mut head).map_err(|_| bad("not a ROS 1 bag (shorter than its header)"))?;
    if &head[..13] != b"#ROSBAG V2.0\n" {
        return Err(bad("not a ROS 1 bag v2.0 (bad magic)"));
    }
    let n = u32::from_le_bytes([head[13], head[14], head[15], head[16]]) as usize;
    if n > 4096 {
        return Err(bad("not a ROS 1 bag (its header record is too long)"));
    }
    let mut header = vec![0u8; n + 4];
    f.read_exact(&mut header).map_err(|_| bad("truncated in its header"))?;
    let data_len = u32::from_le_bytes([header[n], header[n + 1], header[n + 2], header[n + 3]]);
    let header_end = 13 + 4 + n as u64 + 4 + u64::from(data_len);
    let mut at = 0;
    while at + 4 <= n {
        let len = u32::from_le_bytes([header[at], header[at + 1], header[at + 2], header[at + 3]]) as usize;
        let field = header.get(at + 4..at + 4 + len).ok_or_else(|| bad("a malformed header field"))?;
        if let Some(v) = field.strip_prefix(b"index_pos=") {
            let v: [u8; 8] = v.try_into().map_err(|_| bad("a malformed index_pos"))?;
            return Ok((u64::from_le_bytes(v), header_end));
        }
        at += 4 + len;
    }
    Err(bad("a bag header without index_pos"))
}

/// An MCAP file's messages.
fn mcap_messages(bag: &Path, mut each: impl FnMut(&str, &str, &str, &[u8]) -> Result<()>) -> Result<usize> {
    let file = std::fs::File::open(bag).map_err(|e| IoError::read(bag, e))?;
    // A corrupt length must not overflow or allocate terabytes: records (decompressed chunks
    // too) are at most 64x the file, between 64 MiB and 4 GiB.
    let file_len = file.metadata().map_err(|e| IoError::read(bag, e))?.len();
    let limit = file_len.saturating_mul(64).clamp(64 << 20, 4 << 30) as usize;
    let options = mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(limit);
    let reader = mcap::io::MessageReader::new_with_options(std::io::BufReader::new(file), options);
    let mut n = 0;
    for m in reader {
        let m = m.map_err(|e| IoError::Config {
            path: bag.to_path_buf(),
            message: format!("corrupt or truncated MCAP after {n} messages: {e}"),
        })?;
        let schema = m.channel.schema.as_ref().map_or("", |s| s.name.as_str());
        each(&m.channel.topic, schema, &m.channel.message_encoding, &m.data)?;
        n += 1;
    }
    Ok(n)
}

/// First pass: the image and camera-info topics, and which to read.
fn survey(bag: &Path, topics: &BagTopics) -> Result<Plan> {
    let mut streams: BTreeMap<String, Stream> = BTreeMap::new();
    messages(bag, |topic, schema, encoding, data| {
        let Some(kind) = kind_of(schema) else { return Ok(()) };
        if encoding != "cdr" && encoding != "ros1" {
            return Err(bad_message(bag, topic, format!("message encoding {encoding:?}; expected \"cdr\" (ROS 2)")));
        }
        if let Some(s) = streams.get_mut(topic) {
            s.count += 1;
            return Ok(());
        }
        let wire = encoding;
        let (encoding, size) = match kind {
            Kind::Image => {
                let m = parse_image(data, encoding).map_err(|e| bad_message(bag, topic, e))?;
                (m.encoding, (m.width, m.height))
            }
            Kind::Compressed => {
                (parse_compressed(data, encoding).map_err(|e| bad_message(bag, topic, e))?.format, (0, 0))
            }
            Kind::Info => {
                let c = parse_camera_info(data, encoding).map_err(|e| bad_message(bag, topic, e))?;
                (c.distortion_model, (c.width, c.height))
            }
            Kind::Transform => ("transform".to_string(), (0, 0)),
            Kind::Number => ("number".to_string(), (0, 0)),
        };
        let first =
            matches!(kind, Kind::Info | Kind::Transform | Kind::Number).then(|| (wire.to_string(), data.to_vec()));
        let stream = Stream { topic: topic.to_string(), kind, encoding, size, count: 1, first };
        streams.insert(topic.to_string(), stream);
        Ok(())
    })?;
    let listing = || {
        streams
            .values()
            .map(|s| format!("{} ({}, {} messages)", s.topic, s.encoding, s.count))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let pick = |named: &Option<String>, what: &str, fits: &dyn Fn(&Stream) -> bool, words: &[&str]| -> Result<Stream> {
        if let Some(t) = named {
            let s = streams.get(t).ok_or_else(|| IoError::Config {
                path: bag.to_path_buf(),
                message: format!("no image topic {t:?} (image and camera topics: {})", listing()),
            })?;
            if !fits(s) {
                return Err(bad_message(bag, t, format!("encoding {:?} is not a {what} image", s.encoding)));
            }
            return Ok(s.clone());
        }
        let mut fitting: Vec<&Stream> = streams.values().filter(|s| fits(s)).collect();
        // Prefer a topic whose name says what it is (colour over infrared, aligned depth).
        fitting.sort_by_key(|s| (!words.iter().any(|w| s.topic.contains(w)), s.encoding == "mono8", s.topic.clone()));
        fitting.first().map(|s| (*s).clone()).ok_or_else(|| IoError::Config {
            path: bag.to_path_buf(),
            message: format!("no {what} image topic (image and camera topics: {})", listing()),
        })
    };
    let compressed_depth = |s: &Stream| s.kind == Kind::Compressed && s.encoding.contains("compressedDepth");
    let colour = |s: &Stream| {
        (s.kind == Kind::Image && COLOUR.contains(&s.encoding.as_str()))
            || (s.kind == Kind::Compressed && !compressed_depth(s))
    };
    let rgb = pick(&topics.rgb, "colour", &colour, &["color", "colour", "rgb"])?;
    let depth_fits =
        |s: &Stream| (s.kind == Kind::Image && DEPTH.contains(&s.encoding.as_str())) || compressed_depth(s);
    let depth = pick(&topics.depth, "depth (16UC1 or 32FC1, or compressedDepth)", &depth_fits, &["aligned", "depth"])?;
    // The RealSense Viewer records each sensor's own stream: its depth is registered here.
    if let Some(register) = realsense_registration(bag, &streams, &rgb, &depth)? {
        let info = streams.get(&format!("{}/info/camera_info", stream_ns(&rgb.topic))).cloned();
        return Ok(Plan { rgb, depth, info, register: Some(register) });
    }
    if rgb.kind == Kind::Image && depth.kind == Kind::Image && depth.size != rgb.size {
        return Err(IoError::Config {
            path: bag.to_path_buf(),
            message: format!(
                "depth {} is {}x{} and colour {} {}x{}: rodyn needs depth registered to the colour image \
                 (record the aligned depth, e.g. RealSense's aligned_depth_to_color)",
                depth.topic, depth.size.0, depth.size.1, rgb.topic, rgb.size.0, rgb.size.1
            ),
        });
    }
    // The colour camera's info: the same namespace and size first.
    let ns = |t: &str| t.rsplit_once('/').map_or(String::new(), |(a, _)| a.to_string());
    // (The size of an image decoded only when written is not known yet.)
    let size = [&depth, &rgb].into_iter().find(|s| s.kind == Kind::Image).map(|s| s.size);
    let mut infos: Vec<&Stream> =
        streams.values().filter(|s| s.kind == Kind::Info && size.is_none_or(|z| s.size == z)).collect();
    infos.sort_by_key(|s| (!ns(&rgb.topic).starts_with(&ns(&s.topic)), s.topic.clone()));
    let info = infos.first().map(|s| (*s).clone());
    Ok(Plan { rgb, depth, info, register: None })
}

/// A RealSense Viewer stream's namespace: `/device_0/sensor_0/Depth_0` of its
/// `.../image/data`.
fn stream_ns(topic: &str) -> &str {
    topic.strip_suffix("/image/data").unwrap_or(topic)
}

/// The registration of a RealSense Viewer recording's depth (`/device_N/sensor_S/Depth_I/...`)
/// to its colour stream; None for other depth topics.
fn realsense_registration(
    bag: &Path,
    streams: &BTreeMap<String, Stream>,
    rgb: &Stream,
    depth: &Stream,
) -> Result<Option<Registration>> {
    let viewer = |t: &str, kind: &str| t.starts_with("/device_") && t.contains(kind) && t.ends_with("/image/data");
    if !viewer(&depth.topic, "/Depth_") {
        return Ok(None);
    }
    let missing = |what: String| IoError::Config {
        path: bag.to_path_buf(),
        message: format!(
            "{} is a RealSense Viewer depth stream; registering it to the colour image needs {what}",
            depth.topic
        ),
    };
    if depth.kind != Kind::Image || !matches!(depth.encoding.as_str(), "16UC1" | "mono16") {
        return Err(missing(format!("16-bit depth images (found {})", depth.encoding)));
    }
    if !viewer(&rgb.topic, "/Color_") || rgb.kind != Kind::Image {
        return Err(missing(format!("its colour stream /device_N/sensor_S/Color_I/image/data (found {})", rgb.topic)));
    }
    let (dns, cns) = (stream_ns(&depth.topic), stream_ns(&rgb.topic));
    let first = |topic: &str| -> Result<(&str, &[u8])> {
        let s = streams.get(topic).ok_or_else(|| missing(topic.to_string()))?;
        let (wire, data) = s.first.as_ref().ok_or_else(|| missing(topic.to_string()))?;
        Ok((wire.as_str(), data.as_slice()))
    };
    let camera = |ns: &str| -> Result<PinholeCamera> {
        let topic = format!("{ns}/info/camera_info");
        let (wire, data) = first(&topic)?;
        let info = parse_camera_info(data, wire).map_err(|e| bad_message(bag, &topic, e))?;
        let cfg = info.config(1000.0).map_err(|e| bad_message(bag, &topic, e))?;
        cfg.camera().map_err(|e| bad_message(bag, &topic, e))
    };
    let (depth_cam, colour_cam) = (camera(dns)?, camera(cns)?);
    if (depth_cam.width, depth_cam.height) != depth.size || (colour_cam.width, colour_cam.height) != rgb.size {
        return Err(missing("camera infos of the images' sizes".into()));
    }
    // Each stream's extrinsics from the same reference stream: `tf/N`, N the reference's index.
    let tf_of = |ns: &str| -> Vec<&Stream> {
        let prefix = format!("{ns}/tf/");
        streams.values().filter(|s| s.kind == Kind::Transform && s.topic.starts_with(&prefix)).collect()
    };
    let (dtf, ctf) = (tf_of(dns), tf_of(cns));
    let reference = |s: &Stream| s.topic.rsplit('/').next().unwrap_or("").to_string();
    let pair = dtf.iter().find_map(|d| ctf.iter().find(|c| reference(c) == reference(d)).map(|c| (*d, *c)));
    let Some((dtf, ctf)) = pair else {
        return Err(missing(format!("{dns}/tf/N and {cns}/tf/N from one reference stream N")));
    };
    let transform = |s: &Stream| -> Result<Se3> {
        let (wire, data) = first(&s.topic)?;
        parse_transform(data, wire).map_err(|e| bad_message(bag, &s.topic, e))
    };
    let colour_from_depth = transform(ctf)? * transform(dtf)?.inverse();
    let sensor = dns.rsplit_once('/').map_or(dns, |(a, _)| a);
    let units_topic = format!("{sensor}/option/Depth Units/value");
    let units_m = match streams.get(&units_topic).and_then(|s| s.first.as_ref()) {
        Some((wire, data)) => parse_f32(data, wire).map_err(|e| bad_message(bag, &units_topic, e))? as f64,
        None => 0.001,
    };
    if !(units_m.is_finite() && units_m > 0.0 && units_m < 1.0) {
        return Err(bad_message(bag, &units_topic, format!("depth units {units_m} m")));
    }
    Ok(Some(Registration { depth_cam, colour_cam, colour_from_depth, units_m }))
}

/// `geometry_msgs/Transform` (translation, then the rotation's x y z w) as the motion it is.
fn parse_transform(data: &[u8], encoding: &str) -> Result<Se3, String> {
    let mut c = Cdr::new(data, encoding)?;
    let v: Vec<f64> = (0..7).map(|_| c.f64()).collect::<Result<_, _>>()?;
    Se3::from_tum([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]])
        .ok_or_else(|| format!("not a rigid motion: translation {:?}, rotation {:?}", &v[..3], &v[3..]))
}

/// `std_msgs/Float32`.
fn parse_f32(data: &[u8], encoding: &str) -> Result<f32, String> {
    Ok(f32::from_bits(Cdr::new(data, encoding)?.u32()?))
}

/// Second pass: the frames and lists (stamps of the headers), and the camera file.
fn write_frames(bag: &Path, plan: &Plan, out: &Path) -> Result<()> {
    let (mut rgb_txt, mut depth_txt) = (String::from("# from "), String::from("# from "));
    let _ = writeln!(rgb_txt, "{} {}", bag.display(), plan.rgb.topic);
    let _ = writeln!(depth_txt, "{} {}", bag.display(), plan.depth.topic);
    let (mut n_rgb, mut n_depth) = (0usize, 0usize);
    let mut camera: Option<CameraInfo> = None;
    let depth_scale = plan.depth_scale();
    messages(bag, |topic, _, encoding, data| {
        let err = |e: String| bad_message(bag, topic, e);
        if topic == plan.rgb.topic {
            let (stamp, rgb) = if plan.rgb.kind == Kind::Compressed {
                let m = parse_compressed(data, encoding).map_err(err)?;
                (m.stamp, decode_rgb(Path::new(topic), m.data)?)
            } else {
                let m = parse_image(data, encoding).map_err(err)?;
                (m.stamp, colour_image(&m).map_err(|e| bad_message(bag, topic, e))?)
            };
            let name = format!("rgb/{n_rgb:06}.png");
            write_rgb_png(&out.join(&name), &rgb)?;
            let _ = writeln!(rgb_txt, "{} {name}", stamp_text(stamp));
            n_rgb += 1;
        } else if topic == plan.depth.topic {
            let (stamp, depth) = if plan.depth.kind == Kind::Compressed {
                let m = parse_compressed(data, encoding).map_err(err)?;
                (m.stamp, compressed_depth_image(&m, depth_scale).map_err(err)?)
            } else {
                let m = parse_image(data, encoding).map_err(err)?;
                let depth = depth_image(&m, depth_scale).map_err(err)?;
                let depth = match &plan.register {
                    Some(r) => r.apply(&depth, depth_scale),
                    None => depth,
                };
                (m.stamp, depth)
            };
            let name = format!("depth/{n_depth:06}.png");
            write_gray16_png(&out.join(&name), &depth)?;
            let _ = writeln!(depth_txt, "{} {name}", stamp_text(stamp));
            n_depth += 1;
        } else if plan.info.as_ref().is_some_and(|i| i.topic == topic) && camera.is_none() {
            camera = Some(parse_camera_info(data, encoding).map_err(err)?);
        }
        Ok(())
    })?;
    std::fs::write(out.join("rgb.txt"), rgb_txt).map_err(|e| IoError::write(out, e))?;
    std::fs::write(out.join("depth.txt"), depth_txt).map_err(|e| IoError::write(out, e))?;
    if let (Some(c), Some(topic)) = (camera, plan.info.as_ref().map(|i| &i.topic)) {
        let cfg = c.config(depth_scale).map_err(|e| bad_message(bag, topic, e))?;
        let file = out.join("camera.toml");
        write_atomic(&file, |w| write!(w, "# from {} {topic}\n{}", bag.display(), cfg.to_toml()))?;
    }
    Ok(())
}

fn bad_message(bag: &Path, topic: &str, message: impl std::fmt::Display) -> IoError {
    IoError::Config { path: bag.to_path_buf(), message: format!("topic {topic}: {message}") }
}

/// A header stamp as TUM writes times: seconds with nine decimals.
fn stamp_text((sec, nsec): (i32, u32)) -> String {
    format!("{sec}.{nsec:09}")
}

/// A message reader: CDR (XCDR1, ROS 2: primitives aligned to their size from the payload's
/// start) or ROS 1's serialisation (little-endian, packed, a sequence number in the header).
struct Cdr<'a> {
    data: &'a [u8],
    pos: usize,
    little: bool,
    ros1: bool,
}

impl<'a> Cdr<'a> {
    /// A reader of a message in `encoding` (`cdr` or `ros1`).
    fn new(data: &'a [u8], encoding: &str) -> Result<Self, String> {
        if encoding == "ros1" {
            return Ok(Self { data, pos: 0, little: true, ros1: true });
        }
        match data.get(..4) {
            Some([0, 1, _, _]) => Ok(Self { data: &data[4..], pos: 0, little: true, ros1: false }),
            Some([0, 0, _, _]) => Ok(Self { data: &data[4..], pos: 0, little: false, ros1: false }),
            _ => Err("not a CDR message (bad encapsulation header)".into()),
        }
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8], String> {
        let align = if self.ros1 { 1 } else { align };
        self.pos = self.pos.div_ceil(align) * align;
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len()).ok_or("message ends early")?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1, 1)?[0])
    }

    fn u32(&mut self) -> Result<u32, String> {
        let b: [u8; 4] = self.take(4, 4)?.try_into().map_err(|_| "message ends early")?;
        Ok(if self.little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    }

    fn f64(&mut self) -> Result<f64, String> {
        let b: [u8; 8] = self.take(8, 8)?.try_into().map_err(|_| "message ends early")?;
        Ok(if self.little { f64::from_le_bytes(b) } else { f64::from_be_bytes(b) })
    }

    fn string(&mut self) -> Result<String, String> {
        let n = self.u32()? as usize;
        let s = self.take(n, 1)?;
        Ok(String::from_utf8_lossy(s.strip_suffix(&[0]).unwrap_or(s)).into_owned())
    }

    fn bytes(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        self.take(n, 1)
    }

    /// `std_msgs/Header`: the stamp (ROS 1's sequence number and the frame id are skipped).
    fn header(&mut self) -> Result<(i32, u32), String> {
        if self.ros1 {
            self.u32()?;
        }
        let sec = self.u32()? as i32;
        let nsec = self.u32()?;
        self.string()?;
        Ok((sec, nsec))
    }
}

struct ImageMsg<'a> {
    stamp: (i32, u32),
    height: usize,
    width: usize,
    encoding: String,
    big_endian: bool,
    step: usize,
    data: &'a [u8],
}

fn parse_image<'a>(data: &'a [u8], encoding: &str) -> Result<ImageMsg<'a>, String> {
    let mut c = Cdr::new(data, encoding)?;
    let stamp = c.header()?;
    let (height, width) = (c.u32()? as usize, c.u32()? as usize);
    let encoding = c.string()?;
    let big_endian = c.u8()? != 0;
    let step = c.u32()? as usize;
    let data = c.bytes()?;
    if width == 0 || height == 0 {
        return Err(format!("an empty {width}x{height} image"));
    }
    if step.checked_mul(height).is_none_or(|n| n > data.len()) {
        return Err(format!("{width}x{height} {encoding} with step {step} needs more than its {} bytes", data.len()));
    }
    Ok(ImageMsg { stamp, height, width, encoding, big_endian, step, data })
}

struct CompressedMsg<'a> {
    stamp: (i32, u32),
    format: String,
    data: &'a [u8],
}

fn parse_compressed<'a>(data: &'a [u8], encoding: &str) -> Result<CompressedMsg<'a>, String> {
    let mut c = Cdr::new(data, encoding)?;
    let stamp = c.header()?;
    let format = c.string()?;
    Ok(CompressedMsg { stamp, format, data: c.bytes()? })
}

struct CameraInfo {
    width: usize,
    height: usize,
    distortion_model: String,
    d: Vec<f64>,
    k: [f64; 9],
}

fn parse_camera_info(data: &[u8], encoding: &str) -> Result<CameraInfo, String> {
    let mut c = Cdr::new(data, encoding)?;
    c.header()?;
    let (height, width) = (c.u32()? as usize, c.u32()? as usize);
    let distortion_model = c.string()?;
    let n = c.u32()? as usize;
    if n > 64 {
        return Err(format!("{n} distortion coefficients"));
    }
    let d = (0..n).map(|_| c.f64()).collect::<Result<Vec<_>, _>>()?;
    let mut k = [0.0; 9];
    for v in &mut k {
        *v = c.f64()?;
    }
    Ok(CameraInfo { width, height, distortion_model, d, k })
}

impl CameraInfo {
    /// The camera file of this info: K's focal lengths and centre, Brown-Conrady distortion
    /// (plumb_bob, or rational_polynomial without its k4-k6).
    fn config(&self, depth_scale: f64) -> Result<CameraConfig, String> {
        let d = |i: usize| self.d.get(i).copied().unwrap_or(0.0);
        let plumb = matches!(self.distortion_model.as_str(), "plumb_bob" | "" | "none");
        let rational = self.distortion_model == "rational_polynomial" && (5..8).all(|i| d(i) == 0.0);
        if !(plumb || rational || self.d.iter().all(|&v| v == 0.0)) {
            return Err(format!(
                "distortion model {:?} with coefficients {:?}: rodyn models plumb_bob (k1 k2 p1 p2 k3)",
                self.distortion_model, self.d
            ));
        }
        Ok(CameraConfig {
            width: self.width,
            height: self.height,
            fx: self.k[0],
            fy: self.k[4],
            cx: self.k[2],
            cy: self.k[5],
            k1: d(0),
            k2: d(1),
            p1: d(2),
            p2: d(3),
            k3: d(4),
            depth_scale,
            depth_invalid: None,
        })
    }
}

fn colour_image(m: &ImageMsg<'_>) -> Result<Image<Rgb8>, String> {
    let (channels, order): (usize, [usize; 3]) = match m.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        e => return Err(format!("colour encoding {e:?}; expected one of {COLOUR:?}")),
    };
    if m.step < m.width * channels {
        return Err(format!("step {} is under a {}-pixel row of {}", m.step, m.width, m.encoding));
    }
    Ok(Image::from_fn(m.width, m.height, |x, y| {
        let p = &m.data[y * m.step + x * channels..];
        order.map(|c| p[c])
    }))
}

/// image_transport's compressedDepth (`16UC1; compressedDepth png`: millimetres;
/// `32FC1; compressedDepth png`: inverse depth quantised as `a / depth + b`): a 12-byte header
/// (the format, then `a` and `b` as float32), then a 16-bit PNG. Written at `depth_scale` units
/// per metre.
fn compressed_depth_image(m: &CompressedMsg<'_>, depth_scale: f64) -> Result<Image<u16>, String> {
    let kind = m.format.split(';').next().unwrap_or("").trim();
    if !m.format.contains("png") && m.format.contains("rvl") {
        return Err(format!("format {:?}: RVL-compressed depth is not read (record it as png)", m.format));
    }
    if m.data.len() < 12 {
        return Err(format!("a compressedDepth message of {} bytes has no 12-byte header", m.data.len()));
    }
    let f32_at = |i: usize| f32::from_le_bytes([m.data[i], m.data[i + 1], m.data[i + 2], m.data[i + 3]]);
    let raw = decode_depth_raw(Path::new("its PNG"), &m.data[12..]).map_err(|e| e.to_string())?;
    match kind {
        "16UC1" | "mono16" => Ok(raw),
        "32FC1" => {
            let (a, b) = (f32_at(4) as f64, f32_at(8) as f64);
            Ok(Image::from_fn(raw.width(), raw.height(), |x, y| {
                let v = f64::from(raw[(x, y)]);
                depth_units(if v > b && v != 0.0 { a / (v - b) } else { 0.0 }, depth_scale)
            }))
        }
        _ => Err(format!("compressedDepth of {kind:?}; expected 16UC1 or 32FC1")),
    }
}

/// A depth image in units of `1 / depth_scale` m (0: none), from 16UC1 or mono16 (mm) or 32FC1 (m).
fn depth_image(m: &ImageMsg<'_>, depth_scale: f64) -> Result<Image<u16>, String> {
    let bytes = match m.encoding.as_str() {
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        e => return Err(format!("depth encoding {e:?}; expected 16UC1 or mono16 (mm) or 32FC1 (m)")),
    };
    if m.step < m.width * bytes {
        return Err(format!("step {} is under a {}-pixel row of {}", m.step, m.width, m.encoding));
    }
    Ok(Image::from_fn(m.width, m.height, |x, y| {
        let p = &m.data[y * m.step + x * bytes..];
        if bytes == 2 {
            let b = [p[0], p[1]];
            if m.big_endian {
                u16::from_be_bytes(b)
            } else {
                u16::from_le_bytes(b)
            }
        } else {
            let b = [p[0], p[1], p[2], p[3]];
            let metres = if m.big_endian { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) };
            depth_units(f64::from(metres), depth_scale)
        }
    }))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn compressed_depth_decodes_millimetres_and_quantised_inverse_depth() {
        let dir = rodyn_testdata::TestDir::new("compressed-depth");
        let png = dir.join("d.png");
        write_gray16_png(&png, &Image::from_fn(3, 2, |x, _| [0u16, 150, 40][x])).unwrap();
        let mut data = [0i32.to_le_bytes(), 100f32.to_le_bytes(), 100f32.to_le_bytes()].concat();
        data.extend(std::fs::read(&png).unwrap());
        let msg = |format: &str, data: &[u8]| -> Result<Image<u16>, String> {
            let owned = CompressedMsg { stamp: (0, 0), format: format.into(), data };
            compressed_depth_image(&owned, 5000.0)
        };
        // 16UC1: the PNG's values as they are (millimetres).
        assert_eq!(msg("16UC1; compressedDepth png", &data).unwrap().data(), &[0, 150, 40, 0, 150, 40]);
        // 32FC1: depth = a / (v - b) = 100 / 50 = 2 m at v = 150; none at 0 or below b.
        assert_eq!(msg("32FC1; compressedDepth png", &data).unwrap().data(), &[0, 10000, 0, 0, 10000, 0]);
        let e = msg("16UC1; compressedDepth rvl", &data).unwrap_err();
        assert!(e.contains("RVL"), "{e}");
        assert!(msg("16UC1; compressedDepth png", &data[..8]).unwrap_err().contains("12-byte header"));
        assert!(msg("8UC1; compressedDepth png", &data).unwrap_err().contains("8UC1"));
        assert!(msg("16UC1; compressedDepth png", &data[..40]).is_err(), "a cut PNG is an error, not a panic");
    }
}
