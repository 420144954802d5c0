"""The archive's protobuf schemas: the message classes, and the FileDescriptorSets embedded in archives.

The message classes are built at import from :data:`DESCRIPTOR_SET`, the ``FileDescriptorSet`` that
``make proto`` compiles from ``schemas/gyrofree/v*/*.proto`` (a test compiles them again and compares), so
the embedded schemas are the ``.proto`` files' own; ``foxglove.FrameTransform`` comes from Foxglove's
published package.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from functools import cache
from importlib.resources import files

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.message import Message

DESCRIPTOR_SET = "gyrofree.binpb"
"""Package data of this package: the compiled ``schemas/gyrofree/v*/*.proto`` (``protoc --include_imports
--descriptor_set_out``)."""
TRANSFORM_SCHEMA = "foxglove.FrameTransform"


def _fields(messages: Iterable[descriptor_pb2.DescriptorProto]) -> Iterator[descriptor_pb2.FieldDescriptorProto]:
    for m in messages:
        yield from m.field
        yield from _fields(m.nested_type)


def compiled_schemas() -> descriptor_pb2.FileDescriptorSet:
    """The shipped ``FileDescriptorSet`` as protoc wrote it."""
    return descriptor_pb2.FileDescriptorSet.FromString(files(__package__).joinpath(DESCRIPTOR_SET).read_bytes())


def _load_message_classes() -> dict[str, type[Message]]:
    fds = compiled_schemas()
    for f in fds.file:
        # protoc's descriptor set spells out each field's default JSON name, which the schemas v0.1 embedded
        # (from protoc's Python output) leave implicit; the .proto files set no json_name of their own.
        for field in _fields(f.message_type):
            field.ClearField("json_name")
    return message_factory.GetMessages(fds.file, pool=descriptor_pool.DescriptorPool())


MESSAGE_CLASSES: dict[str, type[Message]] = {**_load_message_classes(), TRANSFORM_SCHEMA: FrameTransform}
"""Message class by schema name (full protobuf name): every message of ``schemas/gyrofree/`` and
``foxglove.FrameTransform``."""


def message_class(schema_name: str) -> type[Message]:
    """The message class of schema ``schema_name`` (``gyrofree.v2.ImuBlock``, ...); KeyError if unknown."""
    return MESSAGE_CLASSES[schema_name]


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
    """Serialized ``FileDescriptorSet`` (dependencies first) of any protobuf message class."""
    fds = descriptor_pb2.FileDescriptorSet()
    _add_file(cls.DESCRIPTOR.file, fds, set())
    return fds.SerializeToString(deterministic=True)
