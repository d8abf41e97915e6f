"""Turn decoded messages into rows of numbers, per kind (the reference path).

Works on any object with attribute access: rosbags dataclasses, mcap dynamic messages and
JSON messages (converted to namespaces). ``field_path`` reaches into custom types, e.g.
``O_F_ext_hat_K`` (6 numbers -> a wrench) or ``O_T_EE`` (a column-major 4x4 transform ->
a pose: translation from elements 12, 13, 14, rotation converted to a quaternion).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsreplay.readers.errors import FieldPathError
from dsreplay.readers.model import (
    POSE_COLUMNS,
    TF_TYPES,
    TWIST_COLUMNS,
    WRENCH_COLUMNS,
    Kind,
)

FloatArray = NDArray[np.float64]

Row = tuple[int | None, Sequence[float], str, str]
"""(header stamp ns or None, values, frame_id, child frame or text)."""

_INDEX = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def stamp_ns(msg: Any) -> int | None:
    """Header stamp of ``msg`` in ns, ``None`` if it has no header."""
    header = getattr(msg, "header", None)
    return _time_ns(getattr(header, "stamp", None)) if header is not None else None


def _time_ns(st: Any) -> int | None:
    if st is None:
        return None
    sec = getattr(st, "sec", None)
    if sec is None:
        sec = getattr(st, "secs", None)
    ns = getattr(st, "nanosec", None)
    if ns is None:
        ns = getattr(st, "nsec", getattr(st, "nsecs", None))
    if sec is None or ns is None:
        return None
    return int(sec) * 1_000_000_000 + int(ns)


def _frame(msg: Any) -> str:
    header = getattr(msg, "header", None)
    return str(getattr(header, "frame_id", "") or "") if header is not None else ""


def _pose7(p: Any) -> tuple[float, ...]:
    a, q = p.position, p.orientation
    return (a.x, a.y, a.z, q.x, q.y, q.z, q.w)


def _tf7(tr: Any) -> tuple[float, ...]:
    a, q = tr.translation, tr.rotation
    return (a.x, a.y, a.z, q.x, q.y, q.z, q.w)


def _vec6(a: Any, b: Any) -> tuple[float, ...]:
    return (a.x, a.y, a.z, b.x, b.y, b.z)


def resolve(msg: Any, path: str) -> Any:
    """Follow a dotted path with optional indexes (``a.b[2].c``) into a message."""
    obj = msg
    for part in path.split("."):
        m = _INDEX.match(part.strip())
        if m is None:
            raise FieldPathError(f"field path {path!r}: {part!r} is not a field name")
        name, idx = m.group(1), m.group(2)
        if isinstance(obj, dict):
            if name not in obj:
                raise FieldPathError(f"field path {path!r}: no field {name!r}; fields: "
                                     f"{', '.join(sorted(obj))}")
            obj = obj[name]
        elif hasattr(obj, name):
            obj = getattr(obj, name)
        else:
            raise FieldPathError(f"field path {path!r}: no field {name!r}; fields: "
                                 f"{', '.join(fields_of(obj))}")
        for i in re.findall(r"\[(\d+)\]", idx):
            try:
                obj = obj[int(i)]
            except (IndexError, TypeError, KeyError):
                raise FieldPathError(f"field path {path!r}: index [{i}] out of range") from None
    return obj


def fields_of(obj: Any) -> list[str]:
    """Public field names of a decoded message (for error messages)."""
    slots = getattr(type(obj), "__dataclass_fields__", None)
    if slots:
        return [k for k in slots if not k.startswith("_")]
    names = getattr(obj, "__slots__", None)
    if names:
        return [str(k) for k in names if not str(k).startswith("_")]
    return sorted(k for k in vars(obj) if not k.startswith("_")) if hasattr(obj, "__dict__") else []


def _numbers(v: Any) -> list[float] | None:
    if isinstance(v, bool | int | float | np.integer | np.floating):
        return [float(v)]
    if isinstance(v, np.ndarray) and v.dtype.kind in "biuf":
        return [float(x) for x in v.ravel()]
    if isinstance(v, list | tuple) and all(
        isinstance(x, bool | int | float | np.integer | np.floating) for x in v
    ):
        return [float(x) for x in v]
    return None


def _structured(v: Any) -> tuple[list[float], str] | None:
    """Numbers of a geometry-like sub-message and what they are."""
    if hasattr(v, "position") and hasattr(v, "orientation"):
        return list(_pose7(v)), "pose"
    if hasattr(v, "translation") and hasattr(v, "rotation"):
        return list(_tf7(v)), "pose"
    if hasattr(v, "linear") and hasattr(v, "angular"):
        return list(_vec6(v.linear, v.angular)), "twist"
    if hasattr(v, "force") and hasattr(v, "torque"):
        return list(_vec6(v.force, v.torque)), "wrench"
    if all(hasattr(v, a) for a in ("x", "y", "z", "w")):
        return [v.x, v.y, v.z, v.w], "quaternion"
    if all(hasattr(v, a) for a in ("x", "y", "z")):
        return [v.x, v.y, v.z], "vector"
    return None


def numeric_fields(msg: Any, prefix: str = "", depth: int = 4) -> dict[str, list[int]]:
    """Field paths of the numbers in a decoded message and their shapes (``[]`` a scalar,
    ``[16]`` an array), for ``--pose-field`` / ``--twist-field`` / ``--wrench-field``.
    Geometry sub-messages (pose, twist, wrench, vectors) are listed by their own path too."""
    out: dict[str, list[int]] = {}
    for name in fields_of(msg):
        if name == "header" and not prefix:  # stamps and seq: not a stream
            continue
        v = getattr(msg, name, None)
        path = f"{prefix}{name}"
        nums = _numbers(v)
        if nums is not None:
            shape = list(np.shape(v)) if isinstance(v, np.ndarray) else (
                [len(nums)] if isinstance(v, list | tuple) else [])
            out[path] = shape
            continue
        st = _structured(v) if v is not None and not isinstance(v, str) else None
        if st is not None:
            out[path] = [len(st[0])]
        if depth > 1 and v is not None and not isinstance(v, str | bytes) and fields_of(v):
            out.update(numeric_fields(v, f"{path}.", depth - 1))
    return out


def matrix_to_pose(m: FloatArray) -> FloatArray:
    """(N, 16) column-major homogeneous transforms -> (N, 7) x, y, z, qx, qy, qz, qw.

    Rows that are not finite or whose rotation block is not a proper rotation come out NaN.
    """
    n = m.shape[0]
    out = np.full((n, 7), np.nan)
    if n == 0:
        return out
    mats = m.reshape(n, 4, 4).transpose(0, 2, 1)  # column-major -> [row, col]
    rot = mats[:, :3, :3]
    out[:, :3] = m[:, 12:15]
    ok: NDArray[np.bool_] = np.asarray(np.isfinite(m).all(axis=1), dtype=bool)
    if ok.any():
        det = np.linalg.det(np.where(ok[:, None, None], rot, np.eye(3)))
        ok &= det > 0.5
    if ok.any():
        from scipy.spatial.transform import Rotation

        out[ok, 3:] = Rotation.from_matrix(rot[ok]).as_quat()
    return out


@dataclass
class Plan:
    """How to read one topic as one kind."""

    kind: Kind
    rows: Callable[[Any], list[Row]]
    columns: tuple[str, ...] | None
    width: int | None = None
    finish: Callable[[FloatArray], FloatArray] | None = None
    tf: bool = False
    text: bool = False


def _std_plan(kind: Kind, msgtype: str) -> Plan | None:
    t = msgtype
    if kind == "pose":
        if t == "geometry_msgs/msg/PoseStamped":
            return Plan(kind, lambda m: [(stamp_ns(m), _pose7(m.pose), _frame(m), "")],
                        POSE_COLUMNS)
        if t == "geometry_msgs/msg/Pose":
            return Plan(kind, lambda m: [(None, _pose7(m), "", "")], POSE_COLUMNS)
        if t in ("geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry"):
            return Plan(kind, lambda m: [(stamp_ns(m), _pose7(m.pose.pose), _frame(m), "")],
                        POSE_COLUMNS)
        if t == "geometry_msgs/msg/TransformStamped":
            return Plan(kind, lambda m: [(stamp_ns(m), _tf7(m.transform), _frame(m),
                                          str(m.child_frame_id))], POSE_COLUMNS, tf=True)
        if t in TF_TYPES:
            return Plan(kind, lambda m: [
                (stamp_ns(x), _tf7(x.transform), _frame(x), str(x.child_frame_id))
                for x in m.transforms], POSE_COLUMNS, tf=True)
    if kind == "twist":
        if t == "geometry_msgs/msg/TwistStamped":
            return Plan(kind, lambda m: [(stamp_ns(m), _vec6(m.twist.linear, m.twist.angular),
                                          _frame(m), "")], TWIST_COLUMNS)
        if t == "geometry_msgs/msg/Twist":
            return Plan(kind, lambda m: [(None, _vec6(m.linear, m.angular), "", "")],
                        TWIST_COLUMNS)
        if t == "nav_msgs/msg/Odometry":
            return Plan(kind, lambda m: [(stamp_ns(m), _vec6(m.twist.twist.linear,
                                                             m.twist.twist.angular),
                                          str(m.child_frame_id), "")], TWIST_COLUMNS)
    if kind == "wrench":
        if t == "geometry_msgs/msg/WrenchStamped":
            return Plan(kind, lambda m: [(stamp_ns(m), _vec6(m.wrench.force, m.wrench.torque),
                                          _frame(m), "")], WRENCH_COLUMNS)
        if t == "geometry_msgs/msg/Wrench":
            return Plan(kind, lambda m: [(None, _vec6(m.force, m.torque), "", "")],
                        WRENCH_COLUMNS)
    if kind == "string" and t == "std_msgs/msg/String":
        return Plan(kind, lambda m: [(None, (), "", str(m.data))], (), width=0, text=True)
    if kind == "array":
        if t in ("std_msgs/msg/Int32", "std_msgs/msg/Int64", "std_msgs/msg/Float64",
                 "std_msgs/msg/Float32"):
            return Plan(kind, lambda m: [(None, (float(m.data),), "", "")], ("data",), width=1)
        if t in ("std_msgs/msg/Float64MultiArray", "std_msgs/msg/Float32MultiArray"):
            return Plan(kind, lambda m: [(None, [float(x) for x in m.data], "", "")], None)
    return None


def array_columns(label: str, width: int) -> tuple[str, ...]:
    """Column names of a multi-array: the label's comma-separated names when they fit
    (``"a,b,c"`` for 3 values), else ``label[i]`` (``data[i]`` without a label)."""
    names = [x.strip() for x in label.split(",")] if label else []
    if len(names) == width and all(names) and len(set(names)) == width:
        return tuple(names)
    return tuple(f"{label or 'data'}[{i}]" for i in range(width))


def _columns_for(kind: Kind, width: int, name: str) -> tuple[tuple[str, ...], Callable[
        [FloatArray], FloatArray] | None]:
    if kind == "pose":
        if width == 16:
            return POSE_COLUMNS, matrix_to_pose
        if width in (7, 3):
            return POSE_COLUMNS[:width], None
    elif kind == "twist" and width in (6, 3):
        return TWIST_COLUMNS[:width], None
    elif kind == "wrench" and width in (6, 3):
        return WRENCH_COLUMNS[:width], None
    elif kind in ("array", "joint_state"):
        if width == 1:
            return (name,), None
        return tuple(f"{name}[{i}]" for i in range(width)), None
    raise FieldPathError(
        f"field {name!r} holds {width} numbers, which cannot be read as a {kind} "
        "(pose: 3, 7 or a 4x4 matrix of 16; twist/wrench: 3 or 6)"
    )


def field_plan(kind: Kind, field_path: str, first: Any) -> Plan:
    """Plan for a custom type read through ``field_path`` (shape from the first message)."""
    value = resolve(first, field_path)
    name = field_path.rsplit(".", 1)[-1]
    nums = _numbers(value)
    if nums is None:
        st = _structured(value)
        if st is None:
            raise FieldPathError(f"field {field_path!r} is a {type(value).__name__}, not numbers "
                                 f"or a geometry message; its fields: "
                                 f"{', '.join(fields_of(value))}")
        width = len(st[0])

        def rows_s(m: Any) -> list[Row]:
            s = _structured(resolve(m, field_path))
            vals = s[0] if s is not None else [float("nan")] * width
            return [(stamp_ns(m), vals, _frame(m), "")]

        cols, fin = _columns_for(kind, width, name)
        return Plan(kind, rows_s, cols, width, fin)
    width = len(nums)

    def rows_n(m: Any) -> list[Row]:
        vals = _numbers(resolve(m, field_path))
        if vals is None or len(vals) != width:
            vals = [float("nan")] * width
        return [(stamp_ns(m), vals, _frame(m), "")]

    cols, fin = _columns_for(kind, width, name)
    return Plan(kind, rows_n, cols, width, fin)


def joint_plan(field: str, first: Any) -> Plan:
    """Plan for sensor_msgs/JointState: one column per joint of ``field`` (position ...)."""
    if field not in ("position", "velocity", "effort"):
        raise FieldPathError(f"JointState field must be position, velocity or effort, not "
                             f"{field!r}")
    names = [str(x) for x in getattr(first, "name", [])]
    if not names:
        names = [f"joint{i}" for i in range(len(getattr(first, field, [])))]
    index = {n: i for i, n in enumerate(names)}
    width = len(names)

    def rows(m: Any) -> list[Row]:
        vals = [float("nan")] * width
        data = getattr(m, field, [])
        mnames = [str(x) for x in getattr(m, "name", [])] or names[: len(data)]
        for n, v in zip(mnames, data, strict=False):
            i = index.get(n)
            if i is not None:
                vals[i] = float(v)
        return [(stamp_ns(m), vals, _frame(m), "")]

    return Plan("joint_state", rows, tuple(names), width)


def make_plan(kind: Kind, msgtype: str, first: Any, field_path: str | None) -> Plan:
    """Choose how to turn messages of ``msgtype`` into ``kind`` rows."""
    if kind == "joint_state":
        return joint_plan(field_path or "position", first)
    if field_path:
        return field_plan(kind, field_path, first)
    plan = _std_plan(kind, msgtype)
    if plan is None:
        raise FieldPathError(
            f"{msgtype} cannot be read as {kind!r} without a field path; its fields: "
            f"{', '.join(fields_of(first))} (e.g. field_path='O_F_ext_hat_K')"
        )
    if plan.columns is None:  # multi-arrays: width from the first message
        first_rows = plan.rows(first)
        width = len(first_rows[0][1]) if first_rows else 0
        label = ""
        dims = getattr(getattr(first, "layout", None), "dim", None) or []
        if dims:
            label = str(getattr(dims[0], "label", "") or "")
        plan.columns = array_columns(label, width)
        plan.width = width
    return plan


__all__ = ["Plan", "Row", "array_columns", "fields_of", "make_plan", "matrix_to_pose",
           "numeric_fields", "resolve", "stamp_ns"]
