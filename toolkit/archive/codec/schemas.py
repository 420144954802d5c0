"""Schemas embedded in archives: FileDescriptorSets of the generated protobuf classes.

The generated classes come from ``schemas/*.proto`` (``make proto``), so the embedded schemas are the
``.proto`` files' own; ``foxglove.FrameTransform`` comes from Foxglove's published package.
"""

from __future__ import annotations

from functools import cache

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.message import Message

from toolkit.archive.codec import blocks as codec
from toolkit.archive.codec.pb.gyrofree.v1 import events_pb2, imu_pb2, orientation_pb2
from toolkit.archive.codec.pb.gyrofree.v2 import blocks_pb2
from toolkit.archive.codec.pb.gyrofree.v2 import events_pb2 as events_v2_pb2

TRANSFORM_SCHEMA = "foxglove.FrameTransform"

MESSAGE_CLASSES: dict[str, type[Message]] = {
    codec.IMU_SCHEMA: blocks_pb2.ImuBlock,
    codec.ORIENTATION_SCHEMA: blocks_pb2.OrientationBlock,
    codec.EVENT_SCHEMA: events_v2_pb2.EventBlock,
    codec.IMU_SCHEMA_V1: imu_pb2.ImuBlock,
    codec.ORIENTATION_SCHEMA_V1: orientation_pb2.OrientationBlock,
    codec.EVENT_SCHEMA_V1: events_pb2.EventBlock,
    TRANSFORM_SCHEMA: FrameTransform,
}


def _add_file(fd: FileDescriptor, out: descriptor_pb2.FileDescriptorSet, seen: set[str]) -> None:
    if fd.name in seen:
        return
    for dep in fd.dependencies:
        _add_file(dep, out, seen)
    seen.add(fd.name)
    proto = descriptor_pb2.FileDescriptorProto()
    fd.CopyToProto(proto)
    out.file.append(proto)


@cache
def file_descriptor_set(schema_name: str) -> bytes:
    """Serialized ``FileDescriptorSet`` (dependencies first) for one of :data:`MESSAGE_CLASSES`."""
    return descriptor_set_of(MESSAGE_CLASSES[schema_name])


def descriptor_set_of(cls: type[Message]) -> bytes:
    """Serialized ``FileDescriptorSet`` (dependencies first) of any generated protobuf message class."""
    fds = descriptor_pb2.FileDescriptorSet()
    _add_file(cls.DESCRIPTOR.file, fds, set())
    return fds.SerializeToString(deterministic=True)
