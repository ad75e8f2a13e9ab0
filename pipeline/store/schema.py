"""Protobuf schemas of the artifacts, derived from their dataclass fields.

Every artifact class ``X`` (``stages.artifacts``, and the model and gain classes of
each registered design) gets one protobuf message ``poilc.v1.X`` in the file
``poilc/v1/X.proto``.  Fields are numbered in declaration order:

- ``np.ndarray`` -> ``poilc.v1.Tensor`` (``repeated uint64 shape``, ``string dtype``
  in numpy's notation such as ``<f8``, ``bytes data`` in C order);
- ``float`` -> ``double``, ``int`` -> ``sint64``, ``str`` -> ``string``, ``bool`` -> ``bool``.

The schemas are embedded in the log as ``FileDescriptorSet``s, so any protobuf
MCAP reader decodes every message without this package.  Encoding is lossless:
``decode(type(a), encode(a)) == a`` bit for bit.
"""

from __future__ import annotations

from functools import cache
from typing import cast

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from stages.artifacts import Artifact, NextInput, Trial, TrialEnd, field_kinds
from stages.laws import DESIGNS

PACKAGE = "poilc.v1"
TENSOR_FILE = "poilc/v1/tensor.proto"
_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {float: _F.TYPE_DOUBLE, int: _F.TYPE_SINT64, str: _F.TYPE_STRING, bool: _F.TYPE_BOOL}

_pool = descriptor_pool.DescriptorPool()


def _tensor_file() -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name=TENSOR_FILE, package=PACKAGE, syntax="proto3")
    msg = fd.message_type.add(name="Tensor")
    msg.field.add(name="shape", number=1, type=_F.TYPE_UINT64, label=_F.LABEL_REPEATED)
    msg.field.add(name="dtype", number=2, type=_F.TYPE_STRING, label=_F.LABEL_OPTIONAL)
    msg.field.add(name="data", number=3, type=_F.TYPE_BYTES, label=_F.LABEL_OPTIONAL)
    return fd


_pool.Add(_tensor_file())
Tensor = message_factory.GetMessageClass(_pool.FindMessageTypeByName(f"{PACKAGE}.Tensor"))


def message_class(cls: type[Artifact]):
    """The protobuf message class of artifact class ``cls`` (built once)."""
    # a class is hashable; mypy takes the class's hash for its instances' (Artifact.__hash__ = None)
    return _message_class(cast(type, cls))


@cache
def _message_class(cls: type):
    fd = descriptor_pb2.FileDescriptorProto(
        name=f"poilc/v1/{cls.__name__}.proto", package=PACKAGE, syntax="proto3", dependency=[TENSOR_FILE]
    )
    msg = fd.message_type.add(name=cls.__name__)
    for number, (name, kind) in enumerate(field_kinds(cls).items(), start=1):
        if kind is np.ndarray:
            msg.field.add(
                name=name, number=number, type=_F.TYPE_MESSAGE, type_name=f".{PACKAGE}.Tensor", label=_F.LABEL_OPTIONAL
            )
        else:
            msg.field.add(name=name, number=number, type=_SCALARS[kind], label=_F.LABEL_OPTIONAL)
    _pool.Add(fd)
    return message_factory.GetMessageClass(_pool.FindMessageTypeByName(f"{PACKAGE}.{cls.__name__}"))


def schema_name(cls: type[Artifact]) -> str:
    """The full protobuf name, e.g. ``poilc.v1.Trial``."""
    return f"{PACKAGE}.{cls.__name__}"


def to_message(obj: Artifact):
    """The protobuf message holding artifact ``obj``."""
    cls = type(obj)
    msg = message_class(cls)()
    for name, kind in field_kinds(cls).items():
        value = getattr(obj, name)
        if kind is np.ndarray:
            t = getattr(msg, name)
            t.shape.extend(value.shape)
            t.dtype = value.dtype.str
            t.data = np.ascontiguousarray(value).tobytes()
        else:
            setattr(msg, name, value)
    return msg


def encode(obj: Artifact) -> bytes:
    """Serialise an artifact to protobuf bytes."""
    return to_message(obj).SerializeToString(deterministic=True)


def from_message(cls: type[Artifact], msg) -> Artifact:
    """The artifact of class ``cls`` held by a protobuf message (ours or a generic decoder's)."""
    values = {}
    for name, kind in field_kinds(cls).items():
        value = getattr(msg, name)
        if kind is np.ndarray:
            dtype = np.dtype(value.dtype)
            values[name] = np.frombuffer(value.data, dtype=dtype).reshape(tuple(value.shape))
        else:
            values[name] = value
    return cls(**values)


def decode(cls: type[Artifact], data: bytes) -> Artifact:
    """Parse protobuf bytes into an artifact of class ``cls``."""
    return from_message(cls, message_class(cls).FromString(data))


def artifact_classes() -> dict[str, type[Artifact]]:
    """Every artifact class the log may hold, by schema name."""
    from stages.measure import Provenance
    from stages.simulate import Realisation

    classes = [Trial, NextInput, TrialEnd, Provenance, Realisation]
    for spec in DESIGNS.values():
        classes += [spec.model, spec.gain]
    return {schema_name(c): c for c in classes}
