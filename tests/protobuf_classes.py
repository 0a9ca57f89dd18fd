"""The message class a protobuf schema names, as a reader of helilab's files and of its Foxglove
server builds it: from the schema's file descriptor set (recordings' MCAP schemas, the Foxglove
channels' specs)."""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


def message_class(descriptor_set: bytes, name: str) -> type:
    """The class of message ``name`` (fully qualified) in the serialized FileDescriptorSet ``descriptor_set``."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
