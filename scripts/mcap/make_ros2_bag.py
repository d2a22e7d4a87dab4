"""Write a ROS 2 bag the way ROS tools do, with the Python `mcap` and `mcap-ros2-support`
packages (not with findernet's writer): KITTI scans as sensor_msgs/msg/PointCloud2 on
/velodyne_points (x, y, z, intensity as float32 plus a uint16 ring, so the reader must skip a
field), and their poses as nav_msgs/msg/Odometry on /odom.

    make_ros2_bag.py OUT.mcap SCAN.bin [SCAN.bin ...]
"""
import sys

import numpy as np
from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"
# The message definitions the two top-level types depend on (ros2msg text, as `ros2 bag` stores them).
DEFS = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "sensor_msgs/PointField": "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\n"
    "uint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "geometry_msgs/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
}


def msgdef(top, deps):
    return top + "".join(f"{SEP}MSG: {d}\n{DEFS[d]}" for d in deps)


POINT_CLOUD2 = msgdef(
    "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n"
    "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    ["std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/PointField"],
)
ODOMETRY = msgdef(
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
    "geometry_msgs/TwistWithCovariance twist\n",
    ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose",
     "geometry_msgs/Point", "geometry_msgs/Quaternion", "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist",
     "geometry_msgs/Vector3"],
)


def main():
    out, scans = sys.argv[1], sys.argv[2:]
    with open(out, "wb") as f:
        w = Writer(f)
        cloud_schema = w.register_msgdef("sensor_msgs/msg/PointCloud2", POINT_CLOUD2)
        odom_schema = w.register_msgdef("nav_msgs/msg/Odometry", ODOMETRY)
        dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2")])
        for k, path in enumerate(scans):
            raw = np.fromfile(path, dtype="<f4").reshape(-1, 4)
            rec = np.zeros(len(raw), dtype=dtype)
            for i, name in enumerate(["x", "y", "z", "intensity"]):
                rec[name] = raw[:, i]
            rec["ring"] = np.arange(len(raw)) % 64
            t = 1_000_000_000 * (k + 1)
            header = {"stamp": {"sec": k + 1, "nanosec": 0}, "frame_id": "velodyne"}
            fields = [
                {"name": n, "offset": o, "datatype": d, "count": 1}
                for n, o, d in [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("ring", 16, 4)]
            ]
            msg = {
                "header": header, "height": 1, "width": len(rec), "fields": fields, "is_bigendian": False,
                "point_step": dtype.itemsize, "row_step": dtype.itemsize * len(rec), "data": rec.tobytes(),
                "is_dense": True,
            }
            w.write_message("/velodyne_points", cloud_schema, msg, log_time=t, publish_time=t)
            pose = {"position": {"x": float(k), "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
            odom = {
                "header": {"stamp": {"sec": k + 1, "nanosec": 0}, "frame_id": "odom"}, "child_frame_id": "velodyne",
                "pose": {"pose": pose, "covariance": [0.0] * 36},
                "twist": {"twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                          "covariance": [0.0] * 36},
            }
            w.write_message("/odom", odom_schema, odom, log_time=t, publish_time=t)
        w.finish()
    print(f"wrote {len(scans)} scans to {out}")


if __name__ == "__main__":
    main()
