"""Malformed ROS messages of any type, for the fuzzer (ROS message types only; no node, no graph).

:func:`cases` lists the malformed variants of one message type: the type-specific ones of the types of the graph
(:data:`SPECIFIC`: wrong image encodings and sizes, point clouds whose layout disagrees with their data,
wrong-length commands, joint states with mismatched arrays, degenerate quaternions, ...) followed by generic ones
found by walking the message's fields (every float: NaN, +-Inf, +-1e308, the smallest denormal; every integer:
its type's extremes; every string: empty, 10,000 characters, non-ASCII, a wrong frame id; every sequence: empty,
one element, ten times longer; and header stamps out of order, duplicated, far in the future, with an invalid
nanosecond field). Each case is ``(name, make)`` where ``make(base, rng, prev_stamp)`` returns a new message
built from a copy of ``base`` (a valid message: one seen on the graph, or :func:`default_base`).
"""
from __future__ import annotations

import importlib
import math
from typing import Callable, Iterator

import numpy as np

FLOATS = (math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324)
INT_RANGES = {'int8': (-2 ** 7, 2 ** 7 - 1), 'uint8': (0, 2 ** 8 - 1), 'int16': (-2 ** 15, 2 ** 15 - 1),
              'uint16': (0, 2 ** 16 - 1), 'int32': (-2 ** 31, 2 ** 31 - 1), 'uint32': (0, 2 ** 32 - 1),
              'int64': (-2 ** 63, 2 ** 63 - 1), 'uint64': (0, 2 ** 64 - 1), 'octet': (0, 255), 'char': (0, 255),
              'byte': (0, 255)}
FLOAT_TYPES = ('double', 'float')
STRINGS = ('', 'x' * 10_000, 'caf\u00e9 \u2603 \U0001F600', 'map')
#: the longest sequence a generic case builds (messages stay < ~1 MB)
MAX_SEQUENCE = 20_000

Make = Callable[[object, np.random.Generator, object], object]


def message_class(type_name: str):
    """``'sensor_msgs/msg/Image'`` -> the Python message class."""
    parts = type_name.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise ValueError(f'not a message type: {type_name!r}')
    return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])


def type_name_of(cls) -> str:
    mod = cls.__module__.split('.')
    return f'{mod[0]}/msg/{cls.__name__}'


def clone(msg):
    from rclpy.serialization import deserialize_message, serialize_message
    return deserialize_message(serialize_message(msg), type(msg))


# ------------------------------------------------------------------------------------------------ field paths
def _get(msg, path):
    for p in path:
        msg = msg[p] if isinstance(p, int) else getattr(msg, p)
    return msg


def _set(msg, path, value) -> None:
    parent = _get(msg, path[:-1])
    if isinstance(path[-1], int):
        parent[path[-1]] = value
    else:
        setattr(parent, path[-1], value)


def _is_msg(v) -> bool:
    return hasattr(v, 'get_fields_and_field_types')


def leaves(msg, prefix=()) -> Iterator[tuple[tuple, str]]:
    """``(path, field type)`` of every field below ``msg`` (into sub-messages and the first element of message
    sequences); message-valued fields themselves are listed too (type ``'msg'``)."""
    for name, ftype in msg.get_fields_and_field_types().items():
        val = getattr(msg, name)
        path = prefix + (name,)
        if _is_msg(val):
            yield path, 'msg'
            yield from leaves(val, path)
        else:
            yield path, ftype
            if ftype.startswith('sequence<') and len(val) and _is_msg(val[0]):
                yield from leaves(val[0], path + (0,))


def _elem_type(ftype: str) -> str:
    t = ftype.split('<', 1)[1].rstrip('>') if ftype.startswith('sequence<') else ftype.split('[', 1)[0]
    return t.split(',')[0].strip()


def _value_cases(path: tuple, ftype: str) -> list[tuple[str, Make]]:
    """Generic mutations of one field."""
    label = '.'.join(str(p) for p in path)
    out: list[tuple[str, Make]] = []

    def setter(value, what):
        def make(base, rng, prev):
            m = clone(base)
            _set(m, path, value)
            return m
        return f'{label}={what}', make

    if ftype in FLOAT_TYPES:
        out += [setter(v, repr(v)) for v in FLOATS]
    elif ftype in INT_RANGES:
        lo, hi = INT_RANGES[ftype]
        out += [setter(lo, str(lo)), setter(hi, str(hi))]
    elif ftype == 'string':
        out += [setter(s, f'{len(s)}-char string' if len(s) > 20 else repr(s)) for s in STRINGS]
    elif ftype.startswith('sequence<') or '[' in ftype:
        elem = _elem_type(ftype)
        fixed = not ftype.startswith('sequence<')

        def resize(kind):
            def make(base, rng, prev):
                m = clone(base)
                seq = list(_get(m, path))
                if kind == 'empty':
                    new = []
                elif kind == 'one':
                    new = seq[:1] if seq else [_fill(elem, rng)]
                else:   # longer
                    n = min(MAX_SEQUENCE, max(10, 10 * len(seq)))
                    new = (seq * (n // max(1, len(seq)) + 1))[:n] if seq else [_fill(elem, rng) for _ in range(n)]
                _set(m, path, bytes(new) if elem in ('uint8', 'octet', 'byte', 'char') else new)
                return m
            return f'{label}: {kind} sequence', make

        def poison(v, what):
            def make(base, rng, prev):
                m = clone(base)
                seq = _get(m, path)
                if len(seq):
                    seq[int(rng.integers(len(seq)))] = v
                else:
                    _set(m, path, [v] if not fixed else seq)
                return m
            return f'{label}[k]={what}', make

        if not fixed:
            out += [resize('empty'), resize('one'), resize('longer')]
        if elem in FLOAT_TYPES:
            out += [poison(v, repr(v)) for v in FLOATS[:4]]
        elif elem in INT_RANGES and elem not in ('uint8', 'octet', 'byte', 'char'):
            out += [poison(INT_RANGES[elem][1], 'max')]
        elif elem == 'string':
            out += [poison('', "''")]
    return out


def _fill(elem: str, rng):
    if elem in FLOAT_TYPES:
        return float(rng.normal())
    if elem in INT_RANGES:
        lo, hi = INT_RANGES[elem]
        return int(rng.integers(lo, min(hi, 2 ** 62) + 1)) if hi < 2 ** 63 else int(rng.integers(0, 2 ** 62))
    if elem == 'string':
        return 'x'
    if elem == 'boolean':
        return True
    if '/' in elem:
        pkg, name = elem.split('/')
        return getattr(importlib.import_module(f'{pkg}.msg'), name)()
    return 0


def _stamp_cases(path: tuple) -> list[tuple[str, Make]]:
    """Header stamp faults: back in time, duplicated, far future, negative, invalid nanoseconds."""
    label = '.'.join(str(p) for p in path)

    def stamp_case(what, fn):
        def make(base, rng, prev):
            m = clone(base)
            st = _get(m, path)
            sec, nsec = fn(st.sec, st.nanosec, prev)
            st.sec, st.nanosec = int(sec), int(nsec)
            return m
        return f'{label}: {what}', make

    return [
        stamp_case('back in time', lambda s, n, p: (max(0, s - 10), n)),
        stamp_case('zero', lambda s, n, p: (0, 0)),
        stamp_case('duplicate of the previous', lambda s, n, p: (p.sec, p.nanosec) if p is not None else (s, n)),
        stamp_case('far future', lambda s, n, p: (2 ** 31 - 1, 999_999_999)),
        stamp_case('negative', lambda s, n, p: (-1, 0)),
        stamp_case('nanosec >= 1e9', lambda s, n, p: (s, 2 ** 32 - 1)),
    ]


def generic_cases(base) -> list[tuple[str, Make]]:
    out: list[tuple[str, Make]] = []
    for path, ftype in leaves(base):
        if ftype == 'msg':
            if type(_get(base, path)).__name__ == 'Time':
                out += _stamp_cases(path)
            continue
        out += _value_cases(path, ftype)
    return out


# ------------------------------------------------------------------------------------------------ specific
def _case(name: str, fn) -> tuple[str, Make]:
    def make(base, rng, prev):
        m = clone(base)
        r = fn(m, rng)
        return m if r is None else r
    return name, make


def _image_cases() -> list[tuple[str, Make]]:
    def enc(e):
        return lambda m, r: setattr(m, 'encoding', e)

    def dims(h, w, data_len=None, step=None):
        def fn(m, r):
            m.height, m.width = h, w
            m.step = step if step is not None else w * max(1, len(m.data) // max(1, m.height * m.width or 1))
            if data_len is not None:
                m.data = bytes(data_len)
        return fn
    return [_case(f'encoding {e!r}', enc(e)) for e in ('rgb8', 'bgra8', '32FC1', 'mono8', '16UC3', 'bogus', '')] + [
        _case('width 2x the data', lambda m, r: setattr(m, 'width', 2 * m.width)),
        _case('height 2x the data', lambda m, r: setattr(m, 'height', 2 * m.height)),
        _case('0x0 empty', dims(0, 0, 0, 0)),
        _case('empty data', lambda m, r: setattr(m, 'data', b'')),
        _case('truncated data', lambda m, r: setattr(m, 'data', bytes(m.data[:len(m.data) // 2]))),
        _case('odd data length', lambda m, r: setattr(m, 'data', bytes(m.data) + b'\x00')),
        _case('step 1', lambda m, r: setattr(m, 'step', 1)),
        _case('step 2^32-1', lambda m, r: setattr(m, 'step', 2 ** 32 - 1)),
        _case('2^31 x 2^31 with small data', dims(2 ** 31, 2 ** 31, 64)),
        _case('8x8', dims(8, 8, 8 * 8 * 2, 16)),
        _case('1024x1024 32FC1 of NaN', lambda m, r: _float_image(m, 1024, math.nan)),
        _case('32FC1 of inf', lambda m, r: _float_image(m, max(8, m.width), math.inf)),
        _case('big-endian', lambda m, r: setattr(m, 'is_bigendian', 1)),
        _case('random bytes', lambda m, r: setattr(m, 'data', r.integers(0, 256, len(m.data), np.uint8).tobytes())),
    ]


def _float_image(m, n, value):
    m.height = m.width = n
    m.encoding, m.step = '32FC1', 4 * n
    m.data = np.full(n * n, value, np.float32).tobytes()


def _pointcloud_cases() -> list[tuple[str, Make]]:
    def field(attr, value):
        def fn(m, r):
            for f in m.fields:
                setattr(f, attr, value)
        return fn
    return [
        _case('no fields', lambda m, r: setattr(m, 'fields', [])),
        _case('point_step 0', lambda m, r: setattr(m, 'point_step', 0)),
        _case('row_step wrong', lambda m, r: setattr(m, 'row_step', m.row_step + 3)),
        _case('data truncated', lambda m, r: setattr(m, 'data', bytes(m.data[:len(m.data) // 2 + 1]))),
        _case('empty data', lambda m, r: setattr(m, 'data', b'')),
        _case('width 10x the data', lambda m, r: setattr(m, 'width', 10 * max(1, m.width))),
        _case('height 0', lambda m, r: setattr(m, 'height', 0)),
        _case('field offsets beyond point_step', field('offset', 10_000)),
        _case('field datatype 99', field('datatype', 99)),
        _case('field count 0', field('count', 0)),
        _case('field names unknown', field('name', 'bogus')),
        _case('big-endian', lambda m, r: setattr(m, 'is_bigendian', True)),
        _case('float data all NaN', lambda m, r: setattr(m, 'data', np.full(len(m.data) // 4, np.nan, np.float32)
                                                         .tobytes() + bytes(len(m.data) % 4))),
        _case('float data all inf', lambda m, r: setattr(m, 'data', np.full(len(m.data) // 4, np.inf, np.float32)
                                                         .tobytes() + bytes(len(m.data) % 4))),
    ]


def _joint_cases() -> list[tuple[str, Make]]:
    return [
        _case('names longer than positions', lambda m, r: setattr(m, 'position', list(m.position)[:1])),
        _case('positions longer than names', lambda m, r: setattr(m, 'position', list(m.position) + [0.0, 1.0])),
        _case('no names', lambda m, r: setattr(m, 'name', [])),
        _case('no arrays at all', lambda m, r: (setattr(m, 'name', []), setattr(m, 'position', []),
                                                setattr(m, 'velocity', []), setattr(m, 'effort', []))[0]),
        _case('unknown joint names', lambda m, r: setattr(m, 'name', ['a', 'b'][:len(m.name)] or ['a'])),
        _case('duplicate joint names', lambda m, r: setattr(m, 'name', [m.name[0]] * len(m.name) if m.name else [])),
        _case('velocity/effort wrong length', lambda m, r: (setattr(m, 'velocity', [0.0] * 7),
                                                            setattr(m, 'effort', [0.0]))[0]),
        _case('insertion jumps 1 km', lambda m, r: setattr(m, 'position', [1000.0] + list(m.position)[1:])),
    ]


def _command_cases() -> list[tuple[str, Make]]:
    def data(values):
        return lambda m, r: setattr(m, 'data', [float(v) for v in values])
    return [_case(f'data={v!r}' if len(v) <= 3 else f'data=[{len(v)} x {v[0]!r}]', data(v)) for v in (
        [], [0.01], [0.01, 0.0, 0.0], [0.0] * 1000, [math.nan, 0.0], [0.0, math.nan], [math.inf, 0.0],
        [0.0, -math.inf], [1e308, 0.0], [-1e308, 0.0], [0.0, 1e308], [1e300, 1e300], [5e-324, 5e-324],
        [10.0, 0.0], [-10.0, 100.0])] + [
        _case('layout dims nonsense', lambda m, r: setattr(m.layout, 'data_offset', 2 ** 32 - 1)),
    ]


def _path_cases() -> list[tuple[str, Make]]:
    def poses(fn):
        def f(m, r):
            m.poses = fn(list(m.poses), r)
        return f

    def each(attr_fn):
        def f(m, r):
            for p in m.poses:
                attr_fn(p.pose)
        return f
    return [
        _case('no poses', poses(lambda ps, r: [])),
        _case('one pose', poses(lambda ps, r: ps[:1])),
        _case('5000 poses', poses(lambda ps, r: (ps * (5000 // max(1, len(ps)) + 1))[:5000] if ps else ps)),
        _case('all poses at one point', each(lambda p: (setattr(p.position, 'x', 0.0), setattr(p.position, 'y', 0.0),
                                                        setattr(p.position, 'z', 0.0)))),
        _case('zero quaternions', each(lambda p: (setattr(p.orientation, 'w', 0.0), setattr(p.orientation, 'x', 0.0),
                                                  setattr(p.orientation, 'y', 0.0), setattr(p.orientation, 'z', 0.0)))),
        _case('a NaN pose', lambda m, r: setattr(m.poses[len(m.poses) // 2].pose.position, 'y', math.nan)
              if m.poses else None),
        _case('huge coordinates', each(lambda p: setattr(p.position, 'x', 1e300))),
        _case('reversed order', poses(lambda ps, r: ps[::-1])),
        _case("frame 'map'", lambda m, r: setattr(m.header, 'frame_id', 'map')),
    ]


def _marker_cases() -> list[tuple[str, Make]]:
    def each(fn):
        def f(m, r):
            for mk in m.markers:
                fn(mk)
        return f
    return [
        _case('no markers', lambda m, r: setattr(m, 'markers', [])),
        _case('ids +1000', each(lambda mk: setattr(mk, 'id', mk.id + 1000))),
        _case('duplicate ids', each(lambda mk: setattr(mk, 'id', 0))),
        _case('strips without points', each(lambda mk: setattr(mk, 'points', []))),
        _case('strips of one point', each(lambda mk: setattr(mk, 'points', list(mk.points)[:1]))),
        _case('one strip one point short', lambda m, r: setattr(m.markers[0], 'points', list(m.markers[0].points)[:-1])
              if m.markers else None),
        _case('NaN points', each(lambda mk: [setattr(p, 'x', math.nan) for p in mk.points])),
        _case('type SPHERE', each(lambda mk: setattr(mk, 'type', 2))),
        _case('action DELETEALL', each(lambda mk: setattr(mk, 'action', 3))),
        _case("frame 'map'", each(lambda mk: setattr(mk.header, 'frame_id', 'map'))),
        _case('points moved 1 km', each(lambda mk: [setattr(p, 'z', p.z + 1000.0) for p in mk.points])),
    ]


def _point_cases() -> list[tuple[str, Make]]:
    return [
        _case('point 1 km away', lambda m, r: setattr(m.point, 'x', m.point.x + 1000.0)),
        _case("frame 'map'", lambda m, r: setattr(m.header, 'frame_id', 'map')),
        _case('point NaN', lambda m, r: setattr(m.point, 'z', math.nan)),
    ]


def _transform_cases() -> list[tuple[str, Make]]:
    def rot(x, y, z, w):
        def f(m, r):
            q = m.transform.rotation
            q.x, q.y, q.z, q.w = x, y, z, w
        return f
    return [
        _case('zero quaternion', rot(0.0, 0.0, 0.0, 0.0)),
        _case('non-unit quaternion', rot(2.0, 0.0, 0.0, 0.0)),
        _case('NaN quaternion', rot(math.nan, 0.0, 0.0, 1.0)),
        _case('translation 1e300', lambda m, r: setattr(m.transform.translation, 'x', 1e300)),
        _case("child frame 'map'", lambda m, r: setattr(m, 'child_frame_id', 'map')),
        _case("frames swapped", lambda m, r: (setattr(m, 'child_frame_id', m.header.frame_id),
                                              setattr(m.header, 'frame_id', m.child_frame_id))[0]),
    ]


def _camera_cases() -> list[tuple[str, Make]]:
    def arr(attr, value):
        return lambda m, r: setattr(m, attr, np.full(len(getattr(m, attr)), value))
    return [
        _case('k all zero', arr('k', 0.0)), _case('k NaN', arr('k', math.nan)), _case('p inf', arr('p', math.inf)),
        _case('size 0x0', lambda m, r: (setattr(m, 'width', 0), setattr(m, 'height', 0))[0]),
        _case('size 65536x65536', lambda m, r: (setattr(m, 'width', 65536), setattr(m, 'height', 65536))[0]),
        _case('d of 100 coefficients', lambda m, r: setattr(m, 'd', [0.1] * 100)),
        _case("distortion model 'bogus'", lambda m, r: setattr(m, 'distortion_model', 'bogus')),
        _case('binning 0 / 2^32-1', lambda m, r: (setattr(m, 'binning_x', 0), setattr(m, 'binning_y', 2 ** 32 - 1))[0]),
    ]


def _clock_cases() -> list[tuple[str, Make]]:
    return [_case('clock back 1 h', lambda m, r: setattr(m.clock, 'sec', max(0, m.clock.sec - 3600)))]


#: type-specific cases by message type
SPECIFIC: dict[str, Callable[[], list]] = {
    'sensor_msgs/msg/Image': _image_cases, 'sensor_msgs/msg/PointCloud2': _pointcloud_cases,
    'sensor_msgs/msg/JointState': _joint_cases, 'std_msgs/msg/Float64MultiArray': _command_cases,
    'nav_msgs/msg/Path': _path_cases, 'visualization_msgs/msg/MarkerArray': _marker_cases,
    'geometry_msgs/msg/PointStamped': _point_cases, 'geometry_msgs/msg/TransformStamped': _transform_cases,
    'sensor_msgs/msg/CameraInfo': _camera_cases, 'rosgraph_msgs/msg/Clock': _clock_cases,
}


def cases(type_name: str, base) -> list[tuple[str, Make]]:
    """Type-specific cases (if any) then the generic ones of ``base``'s fields."""
    specific = SPECIFIC.get(type_name)
    return (specific() if specific else []) + generic_cases(base)


def describe(msg, limit: int = 300) -> str:
    """A short text of a message (for the report: the exact message that broke a node)."""
    text = repr(msg)
    return text if len(text) <= limit else text[:limit] + f'... ({len(text)} chars)'
