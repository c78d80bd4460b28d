"""ROS bags (ROS 1 ``.bag``, ROS 2 folders with sqlite3 or mcap storage) -> canonical logs.

Read with rosbags' ``AnyReader``. Message types understood:

* ``raven_2/raven_state`` (ROS 2 spelling ``raven_2/msg/RavenState`` also accepted): both arms,
  same units and mapping as the Raven CSV converter; ctxlog ships the msg definition
  (``converters/msg/raven_state.msg``) for bags that lack one;
* ``sensor_msgs/JointState`` -> ``joint_positions`` (rad/m) and ``joint_velocities``;
* ``geometry_msgs/PoseStamped`` and ``TransformStamped`` -> ``position`` (m) + ``orientation``;
* ``sensor_msgs/Image`` and ``CompressedImage`` -> ``/camera/<name>`` JPEG frames (streamed).

A topic map (TOML) says which topic is which arm or camera::

    [topics]
    "/ravenstate" = "raven"            # raven_state: both arms
    "/psm1/pose" = "left"              # also right, master_left, master_right
    "/psm1/joint_states" = "left"
    "/endoscope/image/compressed" = "camera:endoscope"
    "/tf" = "ignore"

Without one, obvious names are recognised (left/psm1/gold, right/psm2/green, master, camera
topics named by their path) and the choice is printed. Messages are decoded one by one (rosbags
does that anyway); the numpy arrays are built once per topic. Frames are written as they are read.
"""

from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ctxlog.log import Kinematics, Labels, LogWriter, Topic

from .common import (
    ConversionReport,
    Repairs,
    dedupe_sort,
    listed,
    listed_s,
    mean_rate,
    write_provenance,
)
from .errors import BadInputError
from .raven import ARRAY_WIDTH, DEFAULT_RUNLEVELS, SUBTASK_NAMES, arm_kinematics, arm_metadata

MSG_DIR = Path(__file__).parent / "msg"
RAVEN_TYPES = ("raven_2/msg/raven_state", "raven_2/msg/RavenState")
POSE = "geometry_msgs/msg/PoseStamped"
TRANSFORM = "geometry_msgs/msg/TransformStamped"
JOINTS = "sensor_msgs/msg/JointState"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
ROLES = ("left", "right", "master_left", "master_right")


def raven_msgdef() -> str:
    return (MSG_DIR / "raven_state.msg").read_text()


def typestore(store: str = "ros2_humble") -> Any:
    """A rosbags typestore with the shipped raven_state definition registered (both spellings)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores(store) if not isinstance(store, Stores) else store)
    text = raven_msgdef()
    ts.register({k: v for name in RAVEN_TYPES for k, v in get_types_from_msg(text, name).items()})
    return ts


def read_topic_map(path: str | os.PathLike[str] | None) -> dict[str, str]:
    if path is None:
        return {}
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise BadInputError(f"{p}: topic map not found") from None
    except tomllib.TOMLDecodeError as err:
        raise BadInputError(f"{p}: not valid TOML ({err})") from None
    topics = data.get("topics")
    if not isinstance(topics, dict):
        raise BadInputError(f"{p}: expected a [topics] table mapping topic -> role")
    out = {}
    for t, role in topics.items():
        role = str(role)
        if role not in (*ROLES, "raven", "ignore") and not re.fullmatch(r"camera:[\w\-]+", role):
            raise BadInputError(f"{p}: topic {t!r}: role {role!r} is not one of "
                                f"{', '.join(ROLES)}, raven, camera:<name>, ignore")
        out[t] = role
    return out


def _add_missing_raven_types(reader: Any, notes: list[str]) -> None:
    """AnyReader uses its default typestore only when *no* connection has a definition; register
    the shipped raven_state for bags that define every type but that one."""
    from rosbags.typesys import get_types_from_msg

    missing = sorted({c.msgtype for c in reader.connections
                      if c.msgtype.split("/")[-1].lower() in ("raven_state", "ravenstate")
                      and c.msgtype not in reader.typestore.fielddefs})
    for name in missing:
        reader.typestore.register(get_types_from_msg(raven_msgdef(), name))
        notes.append(f"{name}: no definition in the bag, using ctxlog's shipped raven_state.msg")


def _guess_role(topic: str, msgtype: str) -> str | None:
    t = topic.lower()
    if msgtype in RAVEN_TYPES:
        return "raven"
    if msgtype in (IMAGE, COMPRESSED):
        parts = [p for p in re.split(r"[/_]", t) if p and p not in
                 ("camera", "image", "raw", "compressed", "image_raw", "rect", "color")]
        return "camera:" + ("_".join(parts) or "camera")
    master = "master" in t or "mtm" in t
    if re.search(r"left|psm1|gold|(^|[/_])l($|[/_])", t):
        return "master_left" if master else "left"
    if re.search(r"right|psm2|green|(^|[/_])r($|[/_])", t):
        return "master_right" if master else "right"
    return None


def _stamp(msg: Any) -> int | None:
    h = getattr(msg, "header", None) or getattr(msg, "hdr", None)
    if h is None:
        return None
    return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)


def _to_bgr(msg: Any, where: str) -> np.ndarray:
    import cv2

    enc = msg.encoding.lower()
    ch = {"rgb8": 3, "bgr8": 3, "mono8": 1, "8uc1": 1, "8uc3": 3, "rgba8": 4, "bgra8": 4}.get(enc)
    if ch is None:
        raise BadInputError(f"{where}: image encoding {msg.encoding!r} not supported "
                            f"(expected rgb8, bgr8, mono8, rgba8 or bgra8)")
    data = np.asarray(msg.data, np.uint8)
    img = data.reshape(msg.height, msg.step)[:, :msg.width * ch].reshape(msg.height, msg.width, ch)
    if enc == "rgb8":
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if enc == "rgba8":
        return cv2.cvtColor(img, cv2.COLOR_RGBA2BGR)
    if enc == "bgra8":
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


def convert_rosbag(srcs: str | os.PathLike[str] | list[Any], dst: str | os.PathLike[str], *,
                   time_source: str = "stamp", topic_map: str | os.PathLike[str] | None = None,
                   runlevels: tuple[int, ...] | None = DEFAULT_RUNLEVELS, strict: bool = False,
                   force: bool = False, jpeg_quality: int = 90, **_: Any) -> ConversionReport:
    """Convert one or more bags (merged on one clock) to ``dst``."""
    import cv2
    from rosbags.highlevel import AnyReader, AnyReaderError

    paths = [Path(s) for s in (srcs if isinstance(srcs, list | tuple) else [srcs])]
    if time_source not in ("stamp", "receive"):
        raise BadInputError(f"time source must be 'stamp' or 'receive', got {time_source!r}")
    roles_given = read_topic_map(topic_map)
    repairs = Repairs(strict=strict)
    report = ConversionReport("rosbag", [str(p) for p in paths], str(dst))
    try:
        reader = AnyReader(paths, default_typestore=typestore())
        reader.open()
    except (AnyReaderError, Exception) as err:  # rosbags raises several types for bad input
        raise BadInputError(f"{', '.join(map(str, paths))}: cannot read as a ROS bag ({err})") from None
    try:
        is_ros1 = bool(getattr(reader, "is2", True) is False)
        _add_missing_raven_types(reader, report.notes)
        roles: dict[str, str] = {}
        for c in reader.connections:
            if c.topic in roles:
                continue
            role = roles_given.get(c.topic) if roles_given else None
            if role is None and c.topic not in roles_given:
                guess = _guess_role(c.topic, c.msgtype)
                if guess is not None and c.msgtype in (*RAVEN_TYPES, POSE, TRANSFORM, JOINTS, IMAGE,
                                                       COMPRESSED):
                    role = guess
                    report.notes.append(f"{c.topic} ({c.msgtype}) -> {guess}")
            if role and role != "ignore":
                roles[c.topic] = role
        # unlabelled pose topics: first -> left, second -> right
        free = sorted({c.topic for c in reader.connections if c.msgtype in (POSE, TRANSFORM)
                       and c.topic not in roles and c.topic not in roles_given})
        for topic, arm in zip(free, ("left", "right"), strict=False):
            roles[topic] = arm
            report.notes.append(f"{topic} -> {arm} (no arm in its name; pass --topic-map to choose)")
        skipped = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections if c.topic not in roles})
        if skipped:
            report.notes.append(f"topics not converted: {listed(skipped)}")
        if not roles:
            raise BadInputError(f"{', '.join(map(str, paths))}: no topic of a supported type "
                                f"(raven_state, JointState, PoseStamped, TransformStamped, Image, "
                                f"CompressedImage); topics: {listed(sorted(reader.topics))}")
        with LogWriter(dst, overwrite=force) as w:
            # pass 1: kinematics, collected per topic, arrays built once per topic
            kin_conns = [c for c in reader.connections if c.topic in roles
                         and not roles[c.topic].startswith("camera:")]
            col: dict[str, dict[str, list[Any]]] = {}
            fallback: set[str] = set()
            # (an empty connections list means "all" to rosbags: guard it)
            for conn, t_bag, raw in (reader.messages(connections=kin_conns) if kin_conns else ()):
                # rosbags types it object: the message class follows conn.msgtype at run time
                msg: Any = reader.deserialize(raw, conn.msgtype)
                d = col.setdefault(conn.topic, {"t": [], "type": [conn.msgtype]})
                st = _stamp(msg) if time_source == "stamp" else None
                if st is None or st == 0:
                    if time_source == "stamp":
                        fallback.add(conn.topic)
                    st = t_bag
                d["t"].append(st)
                if conn.msgtype in RAVEN_TYPES:
                    for f in ARRAY_WIDTH:
                        d.setdefault(f, []).append(getattr(msg, f))
                    d.setdefault("runlevel", []).append(msg.runlevel)
                    d.setdefault("seg_label", []).append(getattr(msg, "seg_label", -1))
                elif conn.msgtype == POSE:
                    p, q = msg.pose.position, msg.pose.orientation
                    d.setdefault("pos", []).append((p.x, p.y, p.z))
                    d.setdefault("quat", []).append((q.x, q.y, q.z, q.w))
                elif conn.msgtype == TRANSFORM:
                    p, q = msg.transform.translation, msg.transform.rotation
                    d.setdefault("pos", []).append((p.x, p.y, p.z))
                    d.setdefault("quat", []).append((q.x, q.y, q.z, q.w))
                elif conn.msgtype == JOINTS:
                    d.setdefault("jp", []).append(np.asarray(msg.position, np.float64))
                    d.setdefault("jv", []).append(np.asarray(msg.velocity, np.float64))
                    d.setdefault("names", [list(msg.name)])
            for topic in sorted(fallback):
                report.notes.append(f"{topic}: header stamps missing or zero, using bag receive time")
            arms: dict[str, dict[str, Any]] = {}
            # times in repair messages: seconds from the first stamp of any arm topic
            col_t = [int(min(d["t"])) for d in col.values() if d["t"]]
            t0 = min(col_t, default=0)
            for topic, d in col.items():
                t = np.asarray(d["t"], np.int64)
                order, n_back, n_dup, back_at, dup_at = dedupe_sort(t)
                if n_back:
                    repairs.add("sorted_timestamps", f"{topic}", f"{n_back} stamps go backwards "
                                f"(at {listed_s(back_at, t0)}); messages sorted by time")
                if n_dup:
                    repairs.add("dropped_duplicate_stamps", f"{topic}", f"dropped {n_dup} messages "
                                f"with a repeated stamp (at {listed_s(dup_at, t0)})")
                    report.dropped["duplicated stamps"] = report.dropped.get("duplicated stamps", 0) + n_dup
                t = t[order]
                mt = d["type"][0]
                if mt in RAVEN_TYPES:
                    arrays = {f: np.asarray(d[f], np.float64)[order] for f in ARRAY_WIDTH}
                    rl = np.asarray(d["runlevel"])[order]
                    seg = np.asarray(d["seg_label"], np.int64)[order]
                    if runlevels is not None:
                        keep = np.isin(rl, list(runlevels))
                        if (~keep).any():
                            report.dropped[f"runlevel not in {sorted(runlevels)}"] = int((~keep).sum())
                        t, seg = t[keep], seg[keep]
                        arrays = {f: a[keep] for f, a in arrays.items()}
                    if len(t) == 0:
                        continue
                    present = {f: set(range(ARRAY_WIDTH[f])) for f in ARRAY_WIDTH}
                    kins, bad = arm_kinematics(t, arrays, present, notes=report.notes)
                    for arm, kin in kins.items():
                        arms.setdefault(arm, {})["raven"] = (topic, kin)
                    for arm, b in bad.items():
                        if b.any():
                            repairs.add("non_orthonormal_rotation", f"{topic} ori ({arm})",
                                        f"{int(b.sum())} rotation matrices are not orthonormal at "
                                        f"{listed_s(t[b].tolist(), t0)}; projected onto the nearest rotation")
                    labels = Labels.from_samples(t, seg, dict(SUBTASK_NAMES))
                    if (seg >= 0).any():
                        w.write_labels(Topic.LABEL_SUBTASK, labels, kind="subtask",
                                       metadata={"source": f"{topic}.seg_label"})
                        report.rows[Topic.LABEL_SUBTASK] = len(labels.ids)
                elif mt in (POSE, TRANSFORM):
                    q = np.asarray(d["quat"], np.float64)[order]
                    q /= np.linalg.norm(q, axis=1, keepdims=True)
                    arms.setdefault(roles[topic], {})["pose"] = (topic, t, np.asarray(d["pos"])[order], q)
                elif mt == JOINTS:
                    lens = {len(a) for a in d["jp"]}
                    if len(lens) != 1:
                        raise BadInputError(f"{topic}: JointState messages carry {sorted(lens)} "
                                            f"joint positions (expected the same number in every message)")
                    jp = np.vstack(d["jp"])[order]
                    jv = np.vstack(d["jv"])[order] if {len(a) for a in d["jv"]} == lens else None
                    arms.setdefault(roles[topic], {})["joints"] = (topic, t, jp, jv, d["names"][0])
            for arm, parts in sorted(arms.items()):
                topic_out = Topic.kinematics(arm)
                meta: dict[str, str] = {"arm": arm}
                if "raven" in parts:
                    src_topic, kin = parts["raven"]
                    unused = [parts[k][0] for k in ("pose", "joints") if k in parts]
                    if unused:
                        report.notes.append(f"{arm}: kinematics from raven_state {src_topic}; "
                                            f"{', '.join(unused)} not used")
                    meta |= arm_metadata(arm, mean_rate(kin.t_ns), src_topic)
                elif "pose" in parts:
                    src_topic, t, pos, q = parts["pose"]
                    kw: dict[str, Any] = {"position": pos, "orientation": q}
                    if "joints" in parts:
                        jt, tj, jp, jv, names = parts["joints"]
                        i = np.clip(np.searchsorted(tj, t, side="right") - 1, 0, len(tj) - 1)
                        kw["joint_positions"] = jp[i]
                        if jv is not None:
                            kw["joint_velocities"] = jv[i]
                        meta["joint_names"] = ",".join(names)
                        report.notes.append(f"{arm}: joints from {jt} sampled at the pose times of "
                                            f"{src_topic} (last value held)")
                        src_topic = f"{src_topic}+{jt}"
                    kin = Kinematics(t_ns=t, **kw)
                    meta |= {"source": src_topic, "source_rate_hz": f"{mean_rate(t):.3f}"}
                else:
                    src_topic, t, jp, jv, names = parts["joints"]
                    kin = Kinematics(t_ns=t, joint_positions=jp, joint_velocities=jv)
                    meta |= {"source": src_topic, "joint_names": ",".join(names),
                             "source_rate_hz": f"{mean_rate(t):.3f}"}
                    report.notes.append(f"{arm}: only joint states ({src_topic}), no position")
                w.write_kinematics(topic_out, kin, meta)
                report.rows[topic_out] = len(kin)
                report.rate_hz[topic_out] = mean_rate(kin.t_ns)
                report.start_ns = min(report.start_ns or int(kin.t_ns[0]), int(kin.t_ns[0]))
                report.end_ns = max(report.end_ns, int(kin.t_ns[-1]))
            # pass 2: camera frames, streamed one by one
            cam_conns = [c for c in reader.connections if roles.get(c.topic, "").startswith("camera:")]
            params = [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality)]
            last: dict[str, int] = {}
            cam_times: dict[str, list[int]] = {}
            base: int | None = t0 if col_t else None  # messages give seconds from the first stamp
            for conn, t_bag, raw in (reader.messages(connections=cam_conns) if cam_conns else ()):
                cam: Any = reader.deserialize(raw, conn.msgtype)  # an Image or CompressedImage
                name = roles[conn.topic].split(":", 1)[1]
                topic_out = Topic.camera(name)
                st = _stamp(cam) if time_source == "stamp" else None
                t_frame = int(st) if st else int(t_bag)
                base = t_frame if base is None else base
                at = f"{conn.topic} at {listed_s([t_frame], base)}"
                if topic_out in last and t_frame <= last[topic_out]:
                    repairs.add("dropped_bad_frame_times", at, f"frame stamp repeats or goes backwards "
                                f"(previous {listed_s([last[topic_out]], base)}); dropped")
                    continue
                fmt = cam.format.lower() if conn.msgtype == COMPRESSED else ""
                if "jpeg" in fmt or "jpg" in fmt:
                    data = bytes(np.asarray(cam.data, np.uint8))
                else:
                    if conn.msgtype == COMPRESSED:
                        img = cv2.imdecode(np.asarray(cam.data, np.uint8), cv2.IMREAD_COLOR)
                        if img is None:
                            raise BadInputError(f"{at}: cannot decode {cam.format!r} image")
                    else:
                        img = _to_bgr(cam, at)
                    ok, jpg = cv2.imencode(".jpg", img, params)
                    data = jpg.tobytes()
                w.add_frame(topic_out, t_frame, data, frame_id=name, metadata={"source": conn.topic})
                last[topic_out] = t_frame
                cam_times.setdefault(topic_out, []).append(t_frame)
            for topic_out, ts in cam_times.items():
                report.rows[topic_out] = len(ts)
                report.rate_hz[topic_out] = mean_rate(np.asarray(ts))
            if not report.rows:
                raise BadInputError(f"{', '.join(map(str, paths))}: no messages left to convert")
            write_provenance(w, "rosbag1" if is_ros1 else "rosbag2", paths, converter="rosbag",
                             original_units={"raven_state.pos": "um", "raven_state.jpos": "deg",
                                             "geometry_msgs": "m", "JointState": "rad or m"},
                             original_rates_hz={t: round(r, 3) for t, r in report.rate_hz.items()},
                             time_source=time_source, topics={t: r for t, r in roles.items()},
                             notes=report.notes)
            repairs.write(w)
    finally:
        reader.close()
    report.repairs = repairs.items
    return report
