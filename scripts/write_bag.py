#!/usr/bin/env python3
"""Writes a ROS 2 bag (MCAP, CDR, zstd chunks: as rosbag2 records) from raw frames, with the
maintained writers from PyPI (`mcap`, `mcap-ros2-support`); for rodyn's bag tests.

    write_bag.py MANIFEST.json OUT.mcap

MANIFEST: {"width": W, "height": H, "k": [9 floats], "d": [5 floats], "rgb_topic": ...,
"depth_topic": ..., "info_topic": ..., "rgb_encoding": "rgb8" | "bgr8",
"frames": [{"sec": S, "nanosec": N, "rgb": "file", "depth": "file"}, ...]}; each frame's
`rgb` holds W*H*3 bytes in RGB order, `depth` W*H little-endian uint16 millimetres. With
"depth_compressed": true the depth is a `sensor_msgs/CompressedImage` in image_transport's
compressedDepth format ("16UC1; compressedDepth png": a 12-byte header, then the frame's
`depth_png`, a 16-bit PNG of the millimetres).
"""
import struct
import json
import sys

from mcap_ros2.writer import Writer

TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
SEP = "=" * 80 + "\n"
IMAGE = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
    "uint32 step\nuint8[] data\n" + SEP + HEADER + SEP + TIME
)
INFO = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
    "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
    "sensor_msgs/RegionOfInterest roi\n" + SEP + HEADER + SEP + TIME + SEP
    + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
    "uint32 width\nbool do_rectify\n"
)
COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data\n" + SEP + HEADER + SEP + TIME


def main(manifest_path, out_path):
    with open(manifest_path) as f:
        m = json.load(f)
    w, h = m["width"], m["height"]
    with open(out_path, "wb") as out:
        writer = Writer(out)
        image = writer.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        info = writer.register_msgdef("sensor_msgs/msg/CameraInfo", INFO)
        compressed = writer.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED)
        for frame in m["frames"]:
            stamp = {"sec": frame["sec"], "nanosec": frame["nanosec"]}
            t = frame["sec"] * 1_000_000_000 + frame["nanosec"]
            header = {"stamp": stamp, "frame_id": "camera_color_optical_frame"}
            with open(frame["rgb"], "rb") as f:
                rgb = f.read()
            if m["rgb_encoding"] == "bgr8":
                rgb = bytes(b for i in range(0, len(rgb), 3) for b in (rgb[i + 2], rgb[i + 1], rgb[i]))
            with open(frame["depth"], "rb") as f:
                depth = f.read()
            writer.write_message(m["info_topic"], info, {
                "header": header, "height": h, "width": w, "distortion_model": "plumb_bob",
                "d": m["d"], "k": m["k"], "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                "p": [m["k"][0], 0, m["k"][2], 0, 0, m["k"][4], m["k"][5], 0, 0, 0, 1.0, 0],
                "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
            }, log_time=t, publish_time=t)
            writer.write_message(m["rgb_topic"], image, {
                "header": header, "height": h, "width": w, "encoding": m["rgb_encoding"],
                "is_bigendian": 0, "step": w * 3, "data": rgb,
            }, log_time=t, publish_time=t)
            # The depth a few ms after the colour, as a real camera's streams come.
            dt = frame["nanosec"] + 3_000_000
            dstamp = {"sec": frame["sec"] + dt // 1_000_000_000, "nanosec": dt % 1_000_000_000}
            dheader = {"stamp": dstamp, "frame_id": "camera_color_optical_frame"}
            if m.get("depth_compressed"):
                with open(frame["depth_png"], "rb") as f:
                    # compressed_depth_image_transport's ConfigHeader: format (int32) and the two
                    # quantisation parameters of 32FC1 (float32), then the PNG.
                    data = struct.pack("<iff", 0, 0.0, 0.0) + f.read()
                writer.write_message(m["depth_topic"], compressed, {
                    "header": dheader, "format": "16UC1; compressedDepth png", "data": data,
                }, log_time=t + 3_000_000, publish_time=t + 3_000_000)
                continue
            writer.write_message(m["depth_topic"], image, {
                "header": dheader,
                "height": h, "width": w, "encoding": "16UC1", "is_bigendian": 0, "step": w * 2,
                "data": depth,
            }, log_time=t + 3_000_000, publish_time=t + 3_000_000)
        writer.finish()


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
