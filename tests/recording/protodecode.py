"""Decode protobuf messages with the schema stored beside them (a FileDescriptorSet), as a viewer
does: independent of foxglove-sdk's own encoder."""

from __future__ import annotations

from functools import lru_cache

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


@lru_cache(maxsize=64)
def message_class(schema_name: str, schema_data: bytes):
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def decode(schema_name: str, schema_data: bytes, payload: bytes):
    """The message; raises if the payload does not parse under the schema, or if it holds fields
    the schema does not know (re-serialising then gives other bytes than the payload's length)."""
    cls = message_class(schema_name, bytes(schema_data))
    msg = cls.FromString(bytes(payload))
    if len(msg.SerializeToString()) != len(payload):
        raise ValueError(f"{schema_name}: the payload has fields its schema does not describe")
    return msg
