"""ROS bag converter: fixtures written with rosbags' own writers (ROS 1, ROS 2 sqlite3 + mcap)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys import Stores

import converters
from converters import BadInputError
from converters.rosbag import typestore
from ctxlog.log import LogReader, Topic

from .fixtures import T0, raven_state

pytestmark = pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")
N = 40
DT = 10_000_000  # 100 Hz


def _hdr(ts, t, i, ros1):
    T = ts.types
    extra = {"seq": i} if ros1 else {}
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9),
                                    frame_id="base", **extra)


def _raven(ts, name, i, t, st, ros1):
    T = ts.types
    z = np.zeros
    f32 = np.float32
    return T[name](
        hdr=_hdr(ts, t, i, ros1), runlevel=int(st["runlevel"][i]), sublevel=0, last_seq=i,
        type=z(2, np.int32), pos=st["pos"][i].astype(np.int32), ori=st["ori"][i].astype(f32),
        ori_d=z(18, f32), pos_d=st["pos_d"][i].astype(np.int32),
        dt=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=1_000_000),
        encVals=z(16, np.int32), dac_val=z(16, np.int32), tau=z(16, f32), mpos=z(16, f32),
        jpos=st["jpos"][i].astype(f32), mvel=z(16, f32), mvel_d=z(16, f32), jvel=z(16, f32),
        mpos_d=z(16, f32), jpos_d=z(16, f32), grasp_d=st["grasp_d"][i].astype(f32),
        encoffsets=z(16, f32), current_cmd=z(16, np.int32), err_msg=z(1024, np.uint8),
        sim_mpos=z(3, f32), sim_mvel=z(3, f32), sim_jpos=z(3, f32), seg_label=int(st["seg_label"][i]))


def _messages(ts, ros1, raven_name, st):
    T = ts.types
    for i in range(N):
        t = T0 + i * DT
        hdr = _hdr(ts, t, i, ros1)
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=0.01 * i, y=0.02, z=0.03),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        tf = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=-0.01 * i, y=0.0, z=0.0),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=1.0, w=0.0))
        jpg = cv2.imencode(".jpg", np.full((24, 32, 3), 8 * i % 255, np.uint8))[1].ravel()
        raw = np.full((24, 32, 3), 3 * i, np.uint8)
        yield t, {
            "/ravenstate": _raven(ts, raven_name, i, t, st, ros1),
            "/psm1/pose": T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose),
            "/psm2/tf": T["geometry_msgs/msg/TransformStamped"](header=hdr, child_frame_id="tool",
                                                                  transform=tf),
            "/psm1/joint_states": T["sensor_msgs/msg/JointState"](
                header=hdr, name=["a", "b"], position=np.array([0.1 * i, 0.2]),
                velocity=np.array([1.0, 2.0]), effort=np.zeros(0)),
            "/camera/left/compressed": T["sensor_msgs/msg/CompressedImage"](header=hdr, format="jpeg",
                                                                           data=jpg),
            "/camera/right/image_raw": T["sensor_msgs/msg/Image"](
                header=hdr, height=24, width=32, encoding="rgb8", is_bigendian=0, step=96,
                data=raw.ravel()),
        }


def _types(raven_name):
    return {"/ravenstate": raven_name, "/psm1/pose": "geometry_msgs/msg/PoseStamped",
            "/psm2/tf": "geometry_msgs/msg/TransformStamped",
            "/psm1/joint_states": "sensor_msgs/msg/JointState",
            "/camera/left/compressed": "sensor_msgs/msg/CompressedImage",
            "/camera/right/image_raw": "sensor_msgs/msg/Image"}


def write_ros1(path, topics=None):
    ts = typestore(Stores.ROS1_NOETIC)
    st = raven_state(N, rate_hz=100.0)
    types = _types("raven_2/msg/raven_state")
    with Bag1Writer(path) as w:
        conns = {tp: w.add_connection(tp, ty, typestore=ts) for tp, ty in types.items()
                 if topics is None or tp in topics}
        for t, msgs in _messages(ts, True, "raven_2/msg/raven_state", st):
            for tp, m in msgs.items():
                if tp in conns:
                    w.write(conns[tp], t + 1000, ts.serialize_ros1(m, types[tp]))
    return st


def write_ros2(path, storage=StoragePlugin.SQLITE3, version=9):
    ts = typestore(Stores.ROS2_HUMBLE)
    st = raven_state(N, rate_hz=100.0)
    types = _types("raven_2/msg/RavenState")  # ROS 2 type names must be CamelCase (mcap_ros2)
    with Bag2Writer(path, version=version, storage_plugin=storage) as w:
        conns = {tp: w.add_connection(tp, ty, typestore=ts) for tp, ty in types.items()}
        for t, msgs in _messages(ts, False, "raven_2/msg/RavenState", st):
            for tp, m in msgs.items():
                w.write(conns[tp], t + 1000, ts.serialize_cdr(m, types[tp]))
    return st


def _check(out, st, report):
    keep = st["runlevel"] == 3
    assert report.dropped.get("runlevel not in [2, 3]") == 10
    with LogReader(out) as r:
        left = r.kinematics(Topic.KIN_LEFT)
        right = r.kinematics(Topic.KIN_RIGHT)
        frames = list(r.frames("/camera/left"))
        raw_frames = list(r.frames("/camera/right"))
        labels = r.labels(Topic.LABEL_SUBTASK)
        prov = r.metadata()["ctxlog.provenance"]
    # raven_state wins for the arms (it carries everything)
    assert len(left) == keep.sum()
    np.testing.assert_array_equal(left.t_ns, T0 + np.flatnonzero(keep) * DT)  # header stamps
    np.testing.assert_allclose(left.position, st["pos"][keep, :3] * 1e-6)
    np.testing.assert_allclose(right.joint_positions, np.deg2rad(st["jpos"][keep, 8:].astype(np.float32)),
                               rtol=1e-6)
    np.testing.assert_array_equal(labels.at(left.t_ns), st["seg_label"][keep])
    assert len(frames) == len(raw_frames) == N
    assert frames[0].t_ns == T0 and frames[0].image().shape == (24, 32, 3)
    assert abs(int(raw_frames[5].image()[0, 0, 0]) - 15) <= 2
    assert "source_files" in prov


def test_ros1_bag(tmp_path):
    bag = tmp_path / "raven.bag"
    st = write_ros1(bag)
    assert converters.detect(bag) == "rosbag"
    out = tmp_path / "r1.mcap"
    rep = converters.convert(bag, out)
    _check(out, st, rep)
    assert any("/ravenstate" in n and "raven" in n for n in rep.notes)


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_ros2_bags(tmp_path, storage):
    bag = tmp_path / f"r2_{storage.name.lower()}"
    st = write_ros2(bag, storage)
    assert converters.detect(bag) == "rosbag"
    assert ("rosbag", bag) in converters.discover(tmp_path)
    out = tmp_path / "r2.mcap"
    rep = converters.convert(bag, out, time_source="receive")
    with LogReader(out) as r:
        left = r.kinematics(Topic.KIN_LEFT)
    assert left.t_ns[0] == T0 + 10 * DT + 1000  # receive time
    out2 = tmp_path / "r2s.mcap"
    _check(out2, st, converters.convert(bag, out2))
    assert rep.format == "rosbag"


def test_topic_map_pose_and_joints(tmp_path):
    bag = tmp_path / "p.bag"
    write_ros1(bag, topics={"/psm1/pose", "/psm2/tf", "/psm1/joint_states", "/camera/left/compressed"})
    tm = tmp_path / "map.toml"
    tm.write_text('[topics]\n"/psm1/pose" = "right"\n"/psm1/joint_states" = "right"\n'
                  '"/psm2/tf" = "left"\n"/camera/left/compressed" = "camera:endoscope"\n')
    out = tmp_path / "p.mcap"
    rep = converters.convert(bag, out, topic_map=tm)
    assert rep.rows[Topic.KIN_RIGHT] == N and rep.rows["/camera/endoscope"] == N
    with LogReader(out) as r:
        right = r.kinematics(Topic.KIN_RIGHT)
        left = r.kinematics(Topic.KIN_LEFT)
    np.testing.assert_allclose(right.position[:, 0], 0.01 * np.arange(N))
    np.testing.assert_allclose(right.joint_positions[:, 0], 0.1 * np.arange(N))
    np.testing.assert_allclose(right.joint_velocities[0], [1.0, 2.0])
    np.testing.assert_allclose(left.position[:, 0], -0.01 * np.arange(N))
    np.testing.assert_allclose(np.abs(left.orientation[:, 2]), 1.0)
    bad = tmp_path / "bad.toml"
    bad.write_text('[topics]\n"/psm1/pose" = "elbow"\n')
    with pytest.raises(BadInputError, match="role 'elbow' is not one of"):
        converters.convert(bag, tmp_path / "x.mcap", topic_map=bad)


def test_not_a_bag(tmp_path):
    p = tmp_path / "fake.bag"
    p.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 10)
    with pytest.raises(BadInputError, match="cannot read as a ROS bag"):
        converters.convert(p, tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("drop", ["raven", "all"])
def test_ros2_bag_without_raven_definition(tmp_path, drop):
    import sqlite3

    bag = tmp_path / "nodef"
    st = write_ros2(bag)
    db = next(bag.glob("*.db3"))
    con = sqlite3.connect(db)
    con.execute("DELETE FROM message_definitions" + (" WHERE topic_type LIKE 'raven%'" if drop == "raven" else ""))
    con.commit()
    con.close()
    out = tmp_path / "n.mcap"
    rep = converters.convert(bag, out)
    _check(out, st, rep)
    if drop == "raven":
        assert any("shipped raven_state.msg" in n for n in rep.notes)


def test_lone_ros2_mcap_file(tmp_path):
    bag = tmp_path / "r2m"
    st = write_ros2(bag, StoragePlugin.MCAP)
    f = next(bag.glob("*.mcap"))
    assert converters.detect(f) == "mcap" and converters.mcap_profile(f) == "ros2"
    out = tmp_path / "lone.mcap"
    _check(out, st, converters.convert(f, out))


def test_bag_duplicate_and_backward_stamps(tmp_path):
    from converters import StrictModeError

    ts = typestore(Stores.ROS1_NOETIC)
    T = ts.types
    bag = tmp_path / "d.bag"
    stamps = [T0 + i * DT for i in range(10)]
    stamps[4] = stamps[3]  # duplicated
    stamps[7], stamps[8] = stamps[8], stamps[7]  # backwards
    with Bag1Writer(bag) as w:
        c = w.add_connection("/psm1/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for i, t in enumerate(stamps):
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=float(i), y=0.0, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
            m = T["geometry_msgs/msg/PoseStamped"](header=_hdr(ts, t, i, True), pose=pose)
            w.write(c, T0 + i * DT, ts.serialize_ros1(m, "geometry_msgs/msg/PoseStamped"))
    rep = converters.convert(bag, tmp_path / "d.mcap")
    assert {r["kind"] for r in rep.repairs} == {"sorted_timestamps", "dropped_duplicate_stamps"}
    with LogReader(tmp_path / "d.mcap") as r:
        k = r.kinematics(Topic.KIN_LEFT)
        assert "ctxlog.repairs" in r.metadata()
    assert len(k) == 9 and np.all(np.diff(k.t_ns) > 0)
    np.testing.assert_allclose(k.position[:, 0], [0, 1, 2, 3, 5, 6, 8, 7, 9])
    with pytest.raises(StrictModeError, match=r"/psm1/pose: .*backwards"):
        converters.convert(bag, tmp_path / "s.mcap", strict=True)
    assert not (tmp_path / "s.mcap").exists()
