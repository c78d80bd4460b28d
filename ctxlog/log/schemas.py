"""Payload schemas and their units: the vocabulary of a canonical ctxlog log (names: names.py).

Every layer (converters, analysis, viewers) imports this module; it imports nothing above
``ctxlog.log``. See docs/log-format.md for the full layout.

Kinematics are protobuf messages (``ctxlog.Kinematics``) with a self-describing schema (a
FileDescriptorSet, as Foxglove and Rerun expect). ctxlog writes every field of a channel in a fixed
order with fixed-width encodings (``sfixed64``/``double``), so all messages of a channel have the
same byte layout; that lets :mod:`ctxlog.log.reader` decode a whole chunk with numpy instead of
one ``ParseFromString`` per sample. Messages written by other tools still decode (slow path).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

# Schema names (exactly as Foxglove expects for its own types).
KINEMATICS_SCHEMA = "ctxlog.Kinematics"
LABEL_SCHEMA = "ctxlog.Label"
SCALAR_SCHEMA = "ctxlog.Scalar"
IMAGE_SCHEMA = "foxglove.CompressedImage"
EVENT_SCHEMA = "foxglove.Event"
LOG_SCHEMA = "foxglove.Log"


# --------------------------------------------------------------------------------------------
# Kinematic fields: name, protobuf field number, width (doubles), unit, column names

VECTOR_FIELDS = ("x", "y", "z")
QUAT_FIELDS = ("x", "y", "z", "w")


@dataclass(frozen=True)
class FieldSpec:
    """One field of ``ctxlog.Kinematics``."""

    name: str
    number: int
    kind: str  # "vector3" | "quaternion" | "double" | "repeated"
    unit: str
    doc: str


KIN_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("position", 2, "vector3", "m", "measured tool-tip position in the robot base frame"),
    FieldSpec("orientation", 3, "quaternion", "1", "tool orientation, unit quaternion (x, y, z, w)"),
    FieldSpec("joint_positions", 4, "repeated", "rad (revolute) or m (prismatic)", "joint positions"),
    FieldSpec("grasper_angle", 5, "double", "rad", "grasper (jaw) opening angle; ~1.57 open, ~0.1 closed"),
    FieldSpec("position_desired", 6, "vector3", "m", "commanded tool-tip position (Raven pos_d)"),
    FieldSpec("linear_velocity", 7, "vector3", "m/s", "tool-tip translational velocity"),
    FieldSpec("angular_velocity", 8, "vector3", "rad/s", "tool rotational velocity"),
    FieldSpec("joint_velocities", 9, "repeated", "rad/s (revolute) or m/s (prismatic)", "joint velocities"),
    FieldSpec("force", 10, "vector3", "N", "tool-tip force"),
)
KIN_FIELD_BY_NAME = {f.name: f for f in KIN_FIELDS}
TIMESTAMP_FIELD_NUMBER = 1  # sfixed64 timestamp_ns: ns since the Unix epoch, same as log_time

KIN_UNITS = {f.name: f.unit for f in KIN_FIELDS} | {"timestamp_ns": "ns since Unix epoch"}

_COLUMN_PREFIX = {
    "position": ("x", "y", "z"),
    "orientation": ("qx", "qy", "qz", "qw"),
    "grasper_angle": ("grasper",),
    "position_desired": ("xd", "yd", "zd"),
    "linear_velocity": ("vx", "vy", "vz"),
    "angular_velocity": ("wx", "wy", "wz"),
    "force": ("fx", "fy", "fz"),
}


def _width(spec: FieldSpec, n_joints: int) -> int:
    return {"vector3": 3, "quaternion": 4, "double": 1}.get(spec.kind, n_joints)


@dataclass
class Kinematics:
    """Kinematic samples of one arm, as numpy arrays (SI units, int64 ns timestamps).

    Attributes:
        t_ns: int64[n], sample time in ns since the Unix epoch (the MCAP log_time).
        position: float64[n, 3], metres.
        orientation: float64[n, 4] unit quaternion (x, y, z, w), or None.
        joint_positions: float64[n, J], rad (or m for prismatic joints), or None.
        grasper_angle: float64[n], rad, or None.
        position_desired, linear_velocity (m/s), angular_velocity (rad/s): float64[n, 3] or None.
        joint_velocities: float64[n, J] or None.
        force: float64[n, 3] in newtons, or None.
    """

    t_ns: np.ndarray
    position: np.ndarray | None = None
    orientation: np.ndarray | None = None
    joint_positions: np.ndarray | None = None
    grasper_angle: np.ndarray | None = None
    position_desired: np.ndarray | None = None
    linear_velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    joint_velocities: np.ndarray | None = None
    force: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64).reshape(-1)
        n = self.t_ns.shape[0]
        for spec in KIN_FIELDS:
            v = getattr(self, spec.name)
            if v is None:
                continue
            a = np.asarray(v, dtype=np.float64)
            if spec.kind == "double":
                a = a.reshape(-1)
            elif a.ndim == 1 and spec.kind == "repeated":
                a = a.reshape(n, -1)
            if a.shape[0] != n:
                raise ValueError(f"{spec.name}: {a.shape[0]} rows, but {n} timestamps")
            setattr(self, spec.name, a)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def present(self) -> tuple[str, ...]:
        """Names of the fields this channel carries, in wire order."""
        return tuple(f.name for f in KIN_FIELDS if getattr(self, f.name) is not None)

    @property
    def n_joints(self) -> int:
        jp = self.joint_positions if self.joint_positions is not None else self.joint_velocities
        return 0 if jp is None else int(jp.shape[1])

    @property
    def t_s(self) -> np.ndarray:
        """Seconds since the first sample (float64)."""
        return (self.t_ns - self.t_ns[0]) / 1e9 if len(self) else np.zeros(0)

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns: x, y, z, qx..qw, grasper, j0..jJ-1, xd.., vx.., wx.., jv0.., fx.."""
        out: dict[str, np.ndarray] = {}
        for spec in KIN_FIELDS:
            v = getattr(self, spec.name)
            if v is None:
                continue
            if spec.name == "joint_positions":
                names: Iterable[str] = (f"j{i}" for i in range(v.shape[1]))
            elif spec.name == "joint_velocities":
                names = (f"jv{i}" for i in range(v.shape[1]))
            else:
                names = _COLUMN_PREFIX[spec.name]
            cols = v.reshape(len(self), -1)
            for i, nm in enumerate(names):
                out[nm] = cols[:, i]
        return out

    def select(self, mask_or_slice: Any) -> Kinematics:
        """Rows selected by a boolean mask, index array or slice."""
        kw = {f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[mask_or_slice])
              for f in KIN_FIELDS}
        return Kinematics(t_ns=self.t_ns[mask_or_slice], **kw)

    def copy(self) -> Kinematics:
        return dataclasses.replace(
            self, t_ns=self.t_ns.copy(),
            **{f.name: getattr(self, f.name).copy() for f in KIN_FIELDS if getattr(self, f.name) is not None},
        )

    @staticmethod
    def concatenate(parts: list[Kinematics]) -> Kinematics:
        if not parts:
            return Kinematics(t_ns=np.zeros(0, np.int64))
        kw: dict[str, Any] = {}
        for spec in KIN_FIELDS:
            vals = [getattr(p, spec.name) for p in parts]
            kw[spec.name] = None if any(v is None for v in vals) else np.concatenate(vals)
        return Kinematics(t_ns=np.concatenate([p.t_ns for p in parts]), **kw)


# --------------------------------------------------------------------------------------------
# Fixed-layout wire encoding of ctxlog.Kinematics


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


_RECORD_DTYPES: dict[tuple[tuple[str, ...], int], np.dtype] = {}


@dataclass(frozen=True)
class KinLayout:
    """Byte layout of every message on one kinematics channel.

    ``template`` holds the constant bytes (tags and lengths); ``slots`` maps a field name to the
    byte offsets of its doubles; ``length`` is the message size in bytes.
    """

    fields: tuple[str, ...]
    n_joints: int
    template: np.ndarray = field(repr=False)
    slots: Mapping[str, tuple[int, ...]] = field(repr=False)
    const_mask: np.ndarray = field(repr=False)

    @property
    def length(self) -> int:
        return int(self.template.shape[0])

    @staticmethod
    def build(fields: Iterable[str], n_joints: int) -> KinLayout:
        fields = tuple(f.name for f in KIN_FIELDS if f.name in set(fields))
        buf = bytearray()
        slots: dict[str, tuple[int, ...]] = {}
        const: list[bool] = []

        def put_const(b: bytes) -> None:
            buf.extend(b)
            const.extend([True] * len(b))

        def put_double() -> int:
            off = len(buf)
            buf.extend(b"\0" * 8)
            const.extend([False] * 8)
            return off

        put_const(bytes([(TIMESTAMP_FIELD_NUMBER << 3) | 1]))  # sfixed64 -> wire type 1
        slots["timestamp_ns"] = (put_double(),)
        for name in fields:
            spec = KIN_FIELD_BY_NAME[name]
            if spec.kind == "double":
                put_const(_varint((spec.number << 3) | 1))
                slots[name] = (put_double(),)
            elif spec.kind in ("vector3", "quaternion"):
                k = 3 if spec.kind == "vector3" else 4
                put_const(_varint((spec.number << 3) | 2) + _varint(9 * k))
                offs = []
                for i in range(k):
                    put_const(_varint(((i + 1) << 3) | 1))
                    offs.append(put_double())
                slots[name] = tuple(offs)
            else:  # packed repeated double
                if n_joints <= 0:
                    raise ValueError(f"{name} needs n_joints > 0")
                put_const(_varint((spec.number << 3) | 2) + _varint(8 * n_joints))
                slots[name] = tuple(put_double() for _ in range(n_joints))
        return KinLayout(fields, n_joints, np.frombuffer(bytes(buf), np.uint8).copy(), slots,
                         np.array(const, dtype=bool))

    def record_dtype(self) -> np.dtype:
        """A structured dtype over one message (itemsize ``length``): one ``<f8`` field per
        double slot (a ``(k,)`` sub-array when the k doubles are contiguous, as packed joints)
        and ``timestamp_ns`` as ``<i8``; the constant bytes lie between the fields."""
        key = (self.fields, self.n_joints)
        dt = _RECORD_DTYPES.get(key)
        if dt is None:
            names, offsets = ["timestamp_ns"], [self.slots["timestamp_ns"][0]]
            formats: list[Any] = ["<i8"]
            for name in self.fields:
                offs = self.slots[name]
                if len(offs) > 1 and all(b - a == 8 for a, b in itertools.pairwise(offs)):
                    names.append(name)
                    formats.append(("<f8", (len(offs),)))
                    offsets.append(offs[0])
                    continue
                for i, off in enumerate(offs):
                    names.append(f"{name}.{i}")
                    formats.append("<f8")
                    offsets.append(off)
            dt = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                           "itemsize": self.length})
            _RECORD_DTYPES[key] = dt
        return dt

    def encode(self, kin: Kinematics) -> np.ndarray:
        """All messages of ``kin`` as a uint8[n, length] array (row i = message i)."""
        n = len(kin)
        out = np.empty((n, self.length), np.uint8)
        out[:] = self.template
        self.encode_into(kin, out)
        return out

    def check(self, kin: Kinematics) -> None:
        """Raise ValueError unless ``kin`` carries every field of this layout at its width."""
        for name in self.fields:
            v = getattr(kin, name)
            if v is None:
                raise ValueError(f"layout expects field {name!r}, which is missing")
            width = int(np.prod(v.shape[1:])) if v.ndim > 1 else 1
            if width != len(self.slots[name]):
                raise ValueError(f"{name}: {width} values per sample, layout expects "
                                 f"{len(self.slots[name])}")

    def encode_into(self, kin: Kinematics, out: np.ndarray, start: int = 0) -> None:
        """Write the variable bytes of samples ``start .. start + len(out)`` of ``kin`` into
        ``out`` (uint8[m, length], rows already holding :attr:`template`), one strided field copy
        per double slot."""
        self.check(kin)
        n = out.shape[0]
        rec = out.view(self.record_dtype()).reshape(n)
        dt = rec.dtype
        rec["timestamp_ns"] = kin.t_ns[start:start + n]
        for name in self.fields:
            cols = np.asarray(getattr(kin, name), dtype=np.float64)[start:start + n].reshape(n, -1)
            if name in (dt.names or ()):
                rec[name] = cols if len(self.slots[name]) > 1 else cols[:, 0]
            else:
                for i in range(len(self.slots[name])):
                    rec[f"{name}.{i}"] = cols[:, i]

    def decode(self, rows: np.ndarray, t_ns: np.ndarray | None = None) -> Kinematics:
        """Decode uint8[n, length] rows (validated with :meth:`matches`) into arrays: one
        strided field copy per double slot through :meth:`record_dtype` (rows may be a strided
        view of the chunk, as :meth:`LogReader.kinematics` passes them)."""
        n = rows.shape[0]
        if rows.strides[1] != 1:
            rows = np.ascontiguousarray(rows)
        rec = rows.view(self.record_dtype()).reshape(n)
        names = rec.dtype.names or ()
        kw: dict[str, Any] = {}
        for name in self.fields:
            k = len(self.slots[name])
            if name in names:  # contiguous doubles (packed joints): one sub-array field
                vals = np.array(rec[name], np.float64).reshape(n, k)
            else:
                vals = np.empty((n, k), np.float64)
                for i in range(k):
                    vals[:, i] = rec[f"{name}.{i}"]
            kw[name] = vals[:, 0].copy() if KIN_FIELD_BY_NAME[name].kind == "double" else vals
        if t_ns is None:
            t_ns = np.array(rec["timestamp_ns"], np.int64)
        return Kinematics(t_ns=t_ns, **kw)

    def matches(self, rows: np.ndarray) -> bool:
        """True when every row carries this layout's constant bytes (tags and lengths)."""
        return bool(rows.shape[1] == self.length
                    and (rows[:, self.const_mask] == self.template[self.const_mask]).all())

    def channel_metadata(self) -> dict[str, str]:
        units = ";".join(f"{k}={KIN_UNITS[k]}" for k in ("timestamp_ns", *self.fields))
        return {"fields": ",".join(self.fields), "n_joints": str(self.n_joints), "units": units,
                "layout": "ctxlog-fixed-v1"}

    @staticmethod
    def from_channel_metadata(meta: Mapping[str, str]) -> KinLayout | None:
        if "fields" not in meta:
            return None
        fields = [f for f in meta["fields"].split(",") if f]
        return KinLayout.build(fields, int(meta.get("n_joints", "0") or 0))


# --------------------------------------------------------------------------------------------
# Protobuf descriptors built at run time (no protoc step), with units as field comments


_PROTO_FILE = "ctxlog/kinematics.proto"
_F = descriptor_pb2.FieldDescriptorProto


def _file_descriptor(label_confidence: bool = True) -> descriptor_pb2.FileDescriptorProto:
    """The ctxlog.* types; ``label_confidence=False`` leaves ``Label.confidence`` out (the schema
    data of logs without it stays byte for byte what it was before the field was added)."""
    fdp = descriptor_pb2.FileDescriptorProto(name=_PROTO_FILE, package="ctxlog", syntax="proto3")
    fdp.options.java_package = "ctxlog"

    def msg(name: str, fields: list[tuple[str, int, int, int, str | None]]) -> None:
        m = fdp.message_type.add(name=name)
        for fname, num, ftype, label, tname in fields:
            f = m.field.add(name=fname, number=num, type=ftype, label=label)
            if tname:
                f.type_name = tname

    opt, rep = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED
    msg("Vector3", [(c, i + 1, _F.TYPE_DOUBLE, opt, None) for i, c in enumerate(VECTOR_FIELDS)])
    msg("Quaternion", [(c, i + 1, _F.TYPE_DOUBLE, opt, None) for i, c in enumerate(QUAT_FIELDS)])
    kin_fields: list[tuple[str, int, int, int, str | None]] = [
        ("timestamp_ns", 1, _F.TYPE_SFIXED64, opt, None)]
    for spec in KIN_FIELDS:
        if spec.kind == "vector3":
            kin_fields.append((spec.name, spec.number, _F.TYPE_MESSAGE, opt, ".ctxlog.Vector3"))
        elif spec.kind == "quaternion":
            kin_fields.append((spec.name, spec.number, _F.TYPE_MESSAGE, opt, ".ctxlog.Quaternion"))
        elif spec.kind == "double":
            kin_fields.append((spec.name, spec.number, _F.TYPE_DOUBLE, opt, None))
        else:
            kin_fields.append((spec.name, spec.number, _F.TYPE_DOUBLE, rep, None))
    msg("Kinematics", kin_fields)
    msg("Label", [("timestamp_ns", 1, _F.TYPE_SFIXED64, opt, None),
                  ("id", 2, _F.TYPE_SINT32, opt, None),
                  ("name", 3, _F.TYPE_STRING, opt, None)])
    if label_confidence:  # proto3 `optional double confidence = 4` (explicit presence)
        lab = next(m for m in fdp.message_type if m.name == "Label")
        lab.oneof_decl.add(name="_confidence")
        lab.field.add(name="confidence", number=4, type=_F.TYPE_DOUBLE, label=opt, oneof_index=0,
                      proto3_optional=True)
    msg("Scalar", [("timestamp_ns", 1, _F.TYPE_SFIXED64, opt, None),
                   ("value", 2, _F.TYPE_DOUBLE, opt, None)])
    # Units and meaning as leading comments (SourceCodeInfo), shown by schema-aware tools.
    kin_index = [m.name for m in fdp.message_type].index("Kinematics")
    docs = {"timestamp_ns": "ns since the Unix epoch (equals the MCAP log_time)"}
    docs |= {s.name: f"{s.doc} [{s.unit}]" for s in KIN_FIELDS}
    for fi, f in enumerate(fdp.message_type[kin_index].field):
        loc = fdp.source_code_info.location.add(path=[4, kin_index, 2, fi], span=[0, 0, 0])
        loc.leading_comments = " " + docs[f.name]
    if label_confidence:
        li = [m.name for m in fdp.message_type].index("Label")
        loc = fdp.source_code_info.location.add(path=[4, li, 2, 3], span=[0, 0, 0])
        loc.leading_comments = (" how sure the segmenter is of this label: mean posterior probability of the "
                                "decoded label over the segment [1, in 0..1]; absent on ground-truth labels")
    return fdp


def _register() -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.Default()
    try:
        pool.FindFileByName(_PROTO_FILE)
    except KeyError:
        pool.Add(_file_descriptor())
    return pool


_POOL = _register()
KinematicsPB = message_factory.GetMessageClass(_POOL.FindMessageTypeByName(KINEMATICS_SCHEMA))
LabelPB = message_factory.GetMessageClass(_POOL.FindMessageTypeByName(LABEL_SCHEMA))
ScalarPB = message_factory.GetMessageClass(_POOL.FindMessageTypeByName(SCALAR_SCHEMA))


def file_descriptor_set_bytes(label_confidence: bool = False) -> bytes:
    """The schema data of the ctxlog.* types: a FileDescriptorSet (no dependencies).

    ``label_confidence=True`` declares ``Label.confidence`` (field 4); label channels that carry
    it (the segmenter's ``/ctxlog/subtask``) get a ``ctxlog.Label`` schema record of their own
    with this data, so every other channel keeps the original schema bytes."""
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(_file_descriptor(label_confidence))
    return fds.SerializeToString()


def kinematics_from_messages(msgs: list[Any], t_ns: np.ndarray) -> Kinematics:
    """Slow path: decoded ``ctxlog.Kinematics`` protobuf messages -> arrays."""
    n = len(msgs)
    kw: dict[str, Any] = {}
    for spec in KIN_FIELDS:
        if n == 0 or not _has(msgs[0], spec):
            continue
        if spec.kind == "vector3":
            kw[spec.name] = np.array([[getattr(m, spec.name).x, getattr(m, spec.name).y,
                                       getattr(m, spec.name).z] for m in msgs])
        elif spec.kind == "quaternion":
            kw[spec.name] = np.array([[m.orientation.x, m.orientation.y, m.orientation.z,
                                       m.orientation.w] for m in msgs])
        elif spec.kind == "double":
            kw[spec.name] = np.array([getattr(m, spec.name) for m in msgs])
        else:
            kw[spec.name] = np.array([list(getattr(m, spec.name)) for m in msgs])
    return Kinematics(t_ns=t_ns, **kw)


def _has(m: Any, spec: FieldSpec) -> bool:
    if spec.kind == "repeated":
        return len(getattr(m, spec.name)) > 0
    # message fields have presence; a proto3 double without it counts as present (0.0)
    return bool(m.HasField(spec.name)) if m.DESCRIPTOR.fields_by_name[spec.name].has_presence else True


# --------------------------------------------------------------------------------------------
# Labels: state-change messages (a label holds from its time until the next message)


UNLABELLED = -1
UNLABELLED_NAME = "unlabelled"  # what a person reads for UNLABELLED (never "-1")

# JIGSAWS gesture vocabulary (Gao et al. 2014): id -> description; label names are "G<id>".
GESTURES = {
    1: "Reaching for needle with right hand", 2: "Positioning needle",
    3: "Pushing needle through tissue", 4: "Transferring needle from left to right",
    5: "Moving to center with needle in grip", 6: "Pulling suture with left hand",
    7: "Pulling suture with right hand", 8: "Orienting needle",
    9: "Using right hand to help tighten suture", 10: "Loosening more suture",
    11: "Dropping suture at end and moving to end points", 12: "Reaching for needle with left hand",
    13: "Making C loop around right hand", 14: "Reaching for suture with right hand",
    15: "Pulling suture with both hands"}


def readable_label(name: str | None, label_id: int | None = None) -> str:
    """The label as a person reads it: "G12 Reaching for needle with left hand" for a JIGSAWS
    gesture code, "unlabelled" for UNLABELLED / -1 / empty, else the name unchanged."""
    if label_id == UNLABELLED or name in (None, "", "-1", str(UNLABELLED)):
        return UNLABELLED_NAME
    m = name[1:] if name[:1] in ("G", "g") else ""
    if m.isdigit() and int(m) in GESTURES and not name[len(m) + 1:]:
        return f"G{int(m)} {GESTURES[int(m)]}"
    return name


@dataclass
class Labels:
    """A piecewise-constant label track: ``ids[i]`` holds on [t_ns[i], t_ns[i+1]).

    ``names`` maps an id to its name (e.g. 2 -> "Grabbing the block", 13 -> "G13").
    The last message closes the track (its id is usually ``UNLABELLED``, -1).
    ``confidence`` (optional, float[len(ids)], unit 1 in 0..1, NaN where absent): how sure the
    segmenter that produced the track is of each label (``Label.confidence``); None for
    ground-truth tracks.
    """

    t_ns: np.ndarray
    ids: np.ndarray
    names: dict[int, str]
    confidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64)
        self.ids = np.asarray(self.ids, dtype=np.int64)
        if self.confidence is not None:
            self.confidence = np.asarray(self.confidence, dtype=np.float64)
            if self.confidence.shape != self.ids.shape:
                raise ValueError(f"Labels: {self.confidence.shape[0] if self.confidence.ndim else 0} confidence "
                                 f"values for {len(self.ids)} labels (expected one per label)")

    def at(self, t_ns: np.ndarray) -> np.ndarray:
        """The label id in force at each time (``UNLABELLED`` before the first change)."""
        i = np.searchsorted(self.t_ns, np.asarray(t_ns, np.int64), side="right") - 1
        out = np.where(i >= 0, self.ids[np.clip(i, 0, None)], UNLABELLED)
        return out.astype(np.int64)

    def spans(self) -> list[tuple[int, int, int]]:
        """(start_ns, end_ns, id) for every labelled span, end exclusive."""
        return [(int(self.t_ns[i]), int(self.t_ns[i + 1]), int(self.ids[i]))
                for i in range(len(self.ids) - 1) if self.ids[i] != UNLABELLED]

    @staticmethod
    def from_samples(t_ns: np.ndarray, ids: np.ndarray, names: dict[int, str],
                     end_ns: int | None = None) -> Labels:
        """Compress a per-sample label array into state changes (vectorized)."""
        t_ns = np.asarray(t_ns, np.int64)
        ids = np.asarray(ids, np.int64)
        if len(ids) == 0:
            return Labels(np.zeros(0, np.int64), np.zeros(0, np.int64), dict(names))
        change = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
        if end_ns is None:
            end_ns = int(t_ns[-1]) + (int(np.median(np.diff(t_ns))) if len(t_ns) > 1 else 1)
        return Labels(np.r_[t_ns[change], end_ns], np.r_[ids[change], UNLABELLED], dict(names))


def encode_label(t_ns: int, label_id: int, name: str, confidence: float | None = None) -> bytes:
    """One ``ctxlog.Label``; ``confidence`` (unit 1, 0..1) is written when given and finite."""
    msg = LabelPB(timestamp_ns=int(t_ns), id=int(label_id), name=name)
    if confidence is not None and np.isfinite(confidence):
        msg.confidence = float(confidence)
    return msg.SerializeToString()


def encode_scalars(t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``ctxlog.Scalar`` messages as uint8[n, 18] rows (fixed layout, vectorized)."""
    n = len(t_ns)
    out = np.empty((n, 18), np.uint8)
    out[:, 0] = 0x09
    out[:, 1:9] = np.ascontiguousarray(t_ns, "<i8").view(np.uint8).reshape(n, 8)
    out[:, 9] = 0x11
    out[:, 10:18] = np.ascontiguousarray(values, "<f8").view(np.uint8).reshape(n, 8)
    return out


def decode_scalars(rows: np.ndarray) -> np.ndarray | None:
    """Inverse of :func:`encode_scalars`, or None if the rows are not in the fixed layout."""
    if rows.shape[1] != 18 or not ((rows[:, 0] == 0x09) & (rows[:, 9] == 0x11)).all():
        return None
    return np.ascontiguousarray(rows[:, 10:18]).view("<f8").reshape(-1).copy()
