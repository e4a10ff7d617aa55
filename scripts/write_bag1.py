#!/usr/bin/env python3
"""Writes a ROS 1 bag (v2.0, lz4 chunks) from raw frames with PyPI's maintained `rosbags`
writer, for rodyn's bag tests; the manifest is write_bag.py's.

    write_bag1.py MANIFEST.json OUT.bag

With a `realsense` table in the manifest the bag has the RealSense Viewer's layout: depth in
its own camera (`depth_size`, `depth_k`, mono16 in `depth_units` metres), each stream's
`info/camera_info` and `tf/0` (`colour_tf`, `depth_tf`: the extrinsics from reference stream 0,
tx ty tz qx qy qz qw), and the depth units as `option/Depth Units/value`.
"""
import json
import sys

import numpy as np
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore


def main(manifest_path, out_path):
    with open(manifest_path) as f:
        m = json.load(f)
    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    Image, Info, Header = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CameraInfo"], T["std_msgs/msg/Header"]
    Time, Roi = T["builtin_interfaces/msg/Time"], T["sensor_msgs/msg/RegionOfInterest"]
    w, h, k = m["width"], m["height"], m["k"]
    rs = m.get("realsense")
    dw, dh = rs["depth_size"] if rs else (w, h)
    writer = Writer(out_path)
    writer.set_compression(Writer.CompressionFormat.LZ4)
    with writer:
        conns = {
            key: writer.add_connection(m[f"{key}_topic"], msgtype, typestore=ts)
            for key, msgtype in [("info", Info.__msgtype__), ("rgb", Image.__msgtype__), ("depth", Image.__msgtype__)]
            if not (rs and key == "info")
        }
        if rs:
            write_realsense_statics(writer, ts, m, rs)
        for seq, frame in enumerate(m["frames"]):
            t = frame["sec"] * 1_000_000_000 + frame["nanosec"]
            header = Header(seq=seq, stamp=Time(sec=frame["sec"], nanosec=frame["nanosec"]), frame_id="camera")
            with open(frame["rgb"], "rb") as f:
                rgb = np.frombuffer(f.read(), dtype=np.uint8)
            if m["rgb_encoding"] == "bgr8":
                rgb = rgb.reshape(-1, 3)[:, ::-1].reshape(-1).copy()
            with open(frame["depth"], "rb") as f:
                depth = np.frombuffer(f.read(), dtype=np.uint8)
            info = Info(
                header=header, height=h, width=w, distortion_model="plumb_bob",
                D=np.array(m["d"], dtype=np.float64), K=np.array(k, dtype=np.float64),
                R=np.eye(3).reshape(-1), P=np.array([k[0], 0, k[2], 0, 0, k[4], k[5], 0, 0, 0, 1, 0], dtype=np.float64),
                binning_x=0, binning_y=0, roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )
            if not rs:
                writer.write(conns["info"], t, ts.serialize_ros1(info, Info.__msgtype__))
            image = Image(header=header, height=h, width=w, encoding=m["rgb_encoding"], is_bigendian=0, step=w * 3, data=rgb)
            writer.write(conns["rgb"], t, ts.serialize_ros1(image, Image.__msgtype__))
            dt = frame["nanosec"] + 3_000_000
            dheader = Header(seq=seq, stamp=Time(sec=frame["sec"] + dt // 1_000_000_000, nanosec=dt % 1_000_000_000), frame_id="camera")
            dimage = Image(header=dheader, height=dh, width=dw, encoding="mono16" if rs else "16UC1", is_bigendian=0,
                           step=dw * 2, data=depth)
            writer.write(conns["depth"], t + 3_000_000, ts.serialize_ros1(dimage, Image.__msgtype__))


def write_realsense_statics(writer, ts, m, rs):
    """The RealSense Viewer's per-stream camera infos, extrinsics and the depth units."""
    T = ts.types
    Info, Header, Time, Roi = (T["sensor_msgs/msg/CameraInfo"], T["std_msgs/msg/Header"],
                               T["builtin_interfaces/msg/Time"], T["sensor_msgs/msg/RegionOfInterest"])
    Transform, Vector3, Quaternion, Float32 = (T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/Vector3"],
                                               T["geometry_msgs/msg/Quaternion"], T["std_msgs/msg/Float32"])
    t = m["frames"][0]["sec"] * 1_000_000_000 + m["frames"][0]["nanosec"] - 1_000_000
    header = Header(seq=0, stamp=Time(sec=0, nanosec=0), frame_id="")

    def write(topic, msg, msgtype):
        conn = writer.add_connection(topic, msgtype, typestore=ts)
        writer.write(conn, t, ts.serialize_ros1(msg, msgtype))

    for topic, (sw, sh), k, tf in [
        (m["rgb_topic"], (m["width"], m["height"]), m["k"], rs["colour_tf"]),
        (m["depth_topic"], rs["depth_size"], rs["depth_k"], rs["depth_tf"]),
    ]:
        ns = topic.rsplit("/image/data", 1)[0]
        info = Info(
            header=header, height=sh, width=sw, distortion_model="Brown Conrady", D=np.zeros(5),
            K=np.array(k, dtype=np.float64), R=np.zeros(9), P=np.zeros(12), binning_x=0, binning_y=0,
            roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )
        write(f"{ns}/info/camera_info", info, Info.__msgtype__)
        if tf is None:
            continue
        tr = Transform(translation=Vector3(x=tf[0], y=tf[1], z=tf[2]),
                       rotation=Quaternion(x=tf[3], y=tf[4], z=tf[5], w=tf[6]))
        write(f"{ns}/tf/0", tr, Transform.__msgtype__)
    sensor = m["depth_topic"].rsplit("/", 3)[0]
    write(f"{sensor}/option/Depth Units/value", Float32(data=rs["depth_units"]), Float32.__msgtype__)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
