""":func:`write_bag`: any sequence as a bag in the Ouster driver's layout (:data:`OUSTER_FIELDS`), so the
whole reading path is exercised with simulated data.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from lo_core.atomic import staged_directory
from lo_core.se3 import quat_from_rotation
from lo_core.sequence import Sequence
from lo_core.sources.bag_files import IMU, POINTCLOUD2, TF_MESSAGE
from lo_core.sources.pointcloud2 import FIELD_TYPES
from lo_core.sources.rosbag import GROUND_TRUTH_NAME
from lo_core.trajectory_files import write_trajectory
from lo_core.types import ImuNoise, NS_PER_S, Scan

TF_STATIC_TOPIC = "/tf_static"
STORAGES = ("sqlite3", "mcap", "ros1")
#: topics and frames written by :func:`write_bag`, as the Ouster ROS driver names them
OUSTER_CLOUD_TOPIC = "/os_cloud_node/points"
OUSTER_IMU_TOPIC = "/os_cloud_node/imu"
OUSTER_SENSOR_FRAME, OUSTER_LIDAR_FRAME, OUSTER_IMU_FRAME = "os_sensor", "os_lidar", "os_imu"
ROS1_BAG_NAME = "recording.bag"
#: The Ouster driver's point (ouster_ros ``Point``): PCL's padded xyz, 48 bytes a point.
OUSTER_FIELDS = (
    ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("t", 20, 6),
    ("reflectivity", 24, 4), ("ring", 26, 4), ("ambient", 28, 4), ("range", 32, 6),
)

OUSTER_POINT_STEP = 48


def bag_typestore(storage: str):
    """The type store write_bag serialises with: ROS 2 Humble, or ROS 1 Noetic plus tf2_msgs."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if storage != "ros1":
        return get_typestore(Stores.ROS2_HUMBLE)
    store = get_typestore(Stores.ROS1_NOETIC)
    if TF_MESSAGE not in store.types:  # Noetic's store lacks tf2_msgs
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MESSAGE))
    return store


class _BagWriter:
    """One writer interface over rosbags' ROS 1 and ROS 2 writers."""

    def __init__(self, path: Path, storage: str):
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

        self.storage = storage
        self.store = bag_typestore(storage)
        self.types = self.store.types
        if storage == "ros1":
            self.writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.seq = 0

    def __enter__(self):
        self.writer.open()
        return self

    def __exit__(self, *exc):
        self.writer.__exit__(*exc)
        return False

    def connection(self, topic: str, msgtype: str, latched: bool = False):
        if self.storage == "ros1":
            return self.writer.add_connection(topic, msgtype, typestore=self.store, latching=1 if latched else None)
        qos = ()
        if latched:
            from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

            never = QosTime(0, 0)
            qos = (Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, never, never,
                       QosLiveliness.AUTOMATIC, never, False),)
        return self.writer.add_connection(topic, msgtype, typestore=self.store, offered_qos_profiles=qos)

    def header(self, stamp_ns: int, frame_id: str):
        Time, Header = self.types["builtin_interfaces/msg/Time"], self.types["std_msgs/msg/Header"]
        stamp = Time(sec=int(stamp_ns // NS_PER_S), nanosec=int(stamp_ns % NS_PER_S))
        if self.storage == "ros1":
            self.seq += 1
            return Header(seq=self.seq, stamp=stamp, frame_id=frame_id)
        return Header(stamp=stamp, frame_id=frame_id)

    def write(self, connection, record_ns: int, msg) -> None:
        if self.storage == "ros1":
            data = self.store.serialize_ros1(msg, connection.msgtype)
        else:
            data = self.store.serialize_cdr(msg, connection.msgtype)
        self.writer.write(connection, int(record_ns), data)


def pointcloud2_message(bag: _BagWriter, stamp_ns: int, frame_id: str, cloud: np.ndarray, height: int, width: int):
    """A PointCloud2 holding the structured array ``cloud`` (little-endian, one field per dtype field)."""
    T = bag.types
    PointField = T["sensor_msgs/msg/PointField"]
    codes = {v: k for k, v in FIELD_TYPES.items()}
    fields = []
    for name in cloud.dtype.names:
        base, offset = cloud.dtype.fields[name][:2]
        count = 1
        if base.subdtype is not None:
            base, shape = base.subdtype
            count = int(np.prod(shape))
        fields.append(PointField(name=name, offset=offset, datatype=codes[base.newbyteorder("<").str[1:]], count=count))
    return T[POINTCLOUD2](
        header=bag.header(stamp_ns, frame_id), height=height, width=width, fields=fields,
        is_bigendian=False, point_step=cloud.dtype.itemsize, row_step=cloud.dtype.itemsize * width,
        data=np.frombuffer(np.ascontiguousarray(cloud).tobytes(), dtype=np.uint8), is_dense=False,
    )


def ouster_cloud(scan: Scan, rows: int, columns: int) -> np.ndarray:
    """``scan`` as the Ouster driver lays it out: rows x columns, zeros where a return is missing."""
    dtype = np.dtype({
        "names": [f[0] for f in OUSTER_FIELDS],
        "formats": ["<" + FIELD_TYPES[f[2]] for f in OUSTER_FIELDS],
        "offsets": [f[1] for f in OUSTER_FIELDS],
        "itemsize": OUSTER_POINT_STEP,
    })
    if len(scan) and (scan.row.max() >= rows or scan.col.max() >= columns or scan.row.min() < 0 or scan.col.min() < 0):
        raise ValueError(f"scan at {scan.stamp_ns} ns has points outside the {rows} x {columns} image")
    t_ns = np.round(scan.t * NS_PER_S)
    if len(scan) and (t_ns.min() < 0 or t_ns.max() > np.iinfo(np.uint32).max):
        raise ValueError(f"scan at {scan.stamp_ns} ns has point times outside 0..4.29 s of its stamp")
    cloud = np.zeros(rows * columns, dtype=dtype)
    cloud["ring"] = np.repeat(np.arange(rows, dtype=np.uint16), columns)
    pixel = scan.row.astype(np.int64) * columns + scan.col
    points = scan.points.astype(np.float32)
    cloud["x"][pixel], cloud["y"][pixel], cloud["z"][pixel] = points[:, 0], points[:, 1], points[:, 2]
    cloud["intensity"][pixel] = scan.intensity
    cloud["t"][pixel] = t_ns.astype(np.uint32)
    cloud["reflectivity"][pixel] = np.clip(np.round(scan.intensity), 0, 65535).astype(np.uint16)
    cloud["range"][pixel] = np.round(np.linalg.norm(scan.points, axis=1) * 1000.0).astype(np.uint32)
    return cloud


def imu_message(bag: _BagWriter, stamp_ns: int, gyro: np.ndarray, accel: np.ndarray, noise: ImuNoise):
    T = bag.types
    Vector3, Quaternion = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    unknown_orientation = np.zeros(9)
    unknown_orientation[0] = -1.0  # REP 145: no orientation estimate
    gyro_var = np.eye(3).ravel() * noise.gyro_noise**2 * noise.rate_hz
    accel_var = np.eye(3).ravel() * noise.accel_noise**2 * noise.rate_hz
    return T[IMU](
        header=bag.header(stamp_ns, OUSTER_IMU_FRAME),
        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=unknown_orientation,
        angular_velocity=Vector3(x=float(gyro[0]), y=float(gyro[1]), z=float(gyro[2])),
        angular_velocity_covariance=gyro_var,
        linear_acceleration=Vector3(x=float(accel[0]), y=float(accel[1]), z=float(accel[2])),
        linear_acceleration_covariance=accel_var,
    )


def tf_static_message(bag: _BagWriter, stamp_ns: int, transforms: list[tuple[str, str, np.ndarray]]):
    """A TFMessage of ``(parent, child, parent_T_child)`` transforms."""
    T = bag.types
    out = []
    for parent, child, pose in transforms:
        q = quat_from_rotation(np.ascontiguousarray(pose[:3, :3], dtype=np.float64))
        t = pose[:3, 3]
        out.append(T["geometry_msgs/msg/TransformStamped"](
            header=bag.header(stamp_ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
                rotation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
            ),
        ))
    return T[TF_MESSAGE](transforms=out)


def write_bag(
    seq: Sequence,
    out: Path,
    *,
    limit: int | None = None,
    storage: str = "sqlite3",
    progress: Callable[[int, int], None] | None = None,
    replace: bool = False,
) -> Path:
    """Export ``seq`` (its first ``limit`` scans and the IMU/ground truth they span) as a bag.

    ``OUT`` is a ROS 2 bag directory (``storage`` sqlite3 or mcap), or for
    ``ros1`` a directory holding ``recording.bag``; either way with
    ``ground_truth.csv`` (evalio CSV, ``world_T_imu``) in it. Topics:
    :data:`OUSTER_CLOUD_TOPIC` (PointCloud2, :data:`OUSTER_FIELDS`, organised
    rows x columns, header stamp = start of the sweep, recorded at its end),
    :data:`OUSTER_IMU_TOPIC` (Imu) and ``/tf_static`` (``os_sensor -> os_imu``
    identity, ``os_sensor -> os_lidar`` = ``imu_T_lidar``). Written to a
    temporary sibling and renamed into place: a failure leaves nothing.
    """
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {', '.join(STORAGES)}, not {storage!r}")
    out = Path(out)
    count = seq.scan_count() if limit is None else min(limit, seq.scan_count())
    # a ROS 2 bag directory must not exist before rosbags' writer creates it
    with staged_directory(out, replace, create=storage == "ros1") as staged:
        bag_path = staged / ROS1_BAG_NAME if storage == "ros1" else staged
        _write_messages(seq, bag_path, storage, count, progress, staged)
    return out


def _write_messages(seq: Sequence, bag_path: Path, storage: str, count: int, progress, staged: Path) -> None:
    lidar = seq.lidar
    sweep_ns = int(round(NS_PER_S / lidar.rate_hz))
    imu = seq.imu()
    with _BagWriter(bag_path, storage) as bag:
        tf_conn = bag.connection(TF_STATIC_TOPIC, TF_MESSAGE, latched=True)
        cloud_conn = bag.connection(OUSTER_CLOUD_TOPIC, POINTCLOUD2)
        imu_conn = bag.connection(OUSTER_IMU_TOPIC, IMU) if len(imu) else None
        imu_next = 0

        def imu_until(stamp_ns: int) -> None:
            nonlocal imu_next
            while imu_conn is not None and imu_next < len(imu) and imu.stamps_ns[imu_next] <= stamp_ns:
                s = int(imu.stamps_ns[imu_next])
                bag.write(imu_conn, s, imu_message(bag, s, imu.gyro[imu_next], imu.accel[imu_next], seq.imu_noise))
                imu_next += 1

        end_ns = None
        for k, scan in enumerate(seq.scans(count)):
            if k == 0:
                start_ns = min(scan.stamp_ns, int(imu.stamps_ns[0]) if len(imu) else scan.stamp_ns)
                bag.write(tf_conn, start_ns, tf_static_message(bag, start_ns, [
                    (OUSTER_SENSOR_FRAME, OUSTER_IMU_FRAME, np.eye(4)),
                    (OUSTER_SENSOR_FRAME, OUSTER_LIDAR_FRAME, np.asarray(seq.imu_T_lidar, dtype=np.float64)),
                ]))
            # recorded when the driver publishes it, at the end of the sweep, after the IMU samples up to then;
            # the last sweep's end is also where the IMU stops, as in the lo-bench folder export
            end_ns = scan.stamp_ns + sweep_ns
            imu_until(end_ns)
            bag.write(cloud_conn, end_ns, pointcloud2_message(
                bag, scan.stamp_ns, OUSTER_LIDAR_FRAME, ouster_cloud(scan, lidar.rows, lidar.columns),
                lidar.rows, lidar.columns))
            if progress:
                progress(k + 1, count)
        if end_ns is None:
            raise ValueError(f"{seq.name}: no scans to write")

    gt = seq.ground_truth()
    gt = gt.slice(0, int(np.searchsorted(gt.stamps_ns, end_ns, side="left")))
    gt.metadata = {"type": "ground_truth", "sequence": seq.name}
    write_trajectory(gt, staged / GROUND_TRUTH_NAME, format="evalio")
