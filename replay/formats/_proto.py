"""Protobuf and JSON schemas of the flexbearing strain-log format (``docs/log-format.md``).

The message classes are built at run time from a ``FileDescriptorProto`` (no ``protoc`` step) in a
private descriptor pool, so importing this module never clashes with other protobuf users. The
schema stored in the MCAP file is the serialized ``FileDescriptorSet`` of that one file; Foxglove,
Rerun and ``mcap_protobuf.decoder.DecoderFactory`` decode the messages from it.

Every message is a *block* of samples on a common time grid::

    t_i = start_time_ns * 1e-9 + i * sample_period_s             (no sample_time_offset_ns)
    t_i = (start_time_ns + sample_time_offset_ns[i]) * 1e-9      (offsets given, per-sample times)

Array fields are packed ``repeated double``; multi-dimensional arrays are row-major with the sample
index leading (``strain[i * n_gauges + j]`` is sample ``i`` of gauge ``j``).
"""

from __future__ import annotations

from dataclasses import dataclass

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

#: Protobuf package of all messages.
PACKAGE = "flexbearing.log.v1"
#: File name of the .proto inside the FileDescriptorSet.
PROTO_FILE = "flexbearing/log/v1/strain_log.proto"

_F = descriptor_pb2.FieldDescriptorProto

# Common header of every block message: (name, number, type, repeated, comment).
_HEADER = [
    ("start_time_ns", 1, _F.TYPE_UINT64, False,
     "Time of the first sample [ns]; the MCAP log_time of the message equals it."),
    ("sample_period_s", 2, _F.TYPE_DOUBLE, False,
     "Nominal sample period [s] (used when sample_time_offset_ns is empty)."),
    ("n_samples", 3, _F.TYPE_UINT32, False, "Number of samples in this block."),
    ("sample_time_offset_ns", 4, _F.TYPE_SINT64, True,
     "Optional per-sample times, offsets from start_time_ns [ns]; empty = uniform grid."),
]

#: message name -> (comment, data fields (name, number, type, repeated, comment)).
_MESSAGES: dict[str, tuple[str, list[tuple[str, int, int, bool, str]]]] = {
    "StrainBlock": ("Topic /strain: strain-gauge samples.", [
        ("n_gauges", 10, _F.TYPE_UINT32, False, "Number of gauges (columns)."),
        ("strain", 11, _F.TYPE_DOUBLE, True,
         "Row-major (n_samples, n_gauges); unit in the channel metadata 'units' (m/m or microstrain)."),
    ]),
    "ShaftBlock": ("Topic /shaft: shaft (inner ring) angle and speed, per sample or per block.", [
        ("angle_rad", 10, _F.TYPE_DOUBLE, True, "Shaft angle [rad], wrapped or continuous."),
        ("speed_rad_s", 11, _F.TYPE_DOUBLE, True, "Shaft speed [rad/s]."),
    ]),
    "LoadsBlock": ("Topic /truth/loads: applied bearing loads (simulated logs).", [
        ("fx", 10, _F.TYPE_DOUBLE, True, "Force x [N]."),
        ("fy", 11, _F.TYPE_DOUBLE, True, "Force y [N]."),
        ("fz", 12, _F.TYPE_DOUBLE, True, "Force z (axial) [N]."),
        ("mx", 13, _F.TYPE_DOUBLE, True, "Moment about x [N m]."),
        ("my", 14, _F.TYPE_DOUBLE, True, "Moment about y [N m]."),
    ]),
    "DisplacementBlock": ("Topic /truth/displacement: inner-ring displacement (simulated logs).", [
        ("dx", 10, _F.TYPE_DOUBLE, True, "Displacement x [m]."),
        ("dy", 11, _F.TYPE_DOUBLE, True, "Displacement y [m]."),
        ("dz", 12, _F.TYPE_DOUBLE, True, "Displacement z (axial) [m]."),
        ("gx", 13, _F.TYPE_DOUBLE, True, "Tilt about x [rad]."),
        ("gy", 14, _F.TYPE_DOUBLE, True, "Tilt about y [rad]."),
    ]),
    "ElementLoadsBlock": ("Topic /truth/element_loads: rolling-element contact loads (simulated).", [
        ("n_rows", 10, _F.TYPE_UINT32, False, "Number of rows."),
        ("n_balls", 11, _F.TYPE_UINT32, False, "Balls per row."),
        ("load", 12, _F.TYPE_DOUBLE, True, "Row-major (n_samples, n_rows, n_balls) contact load [N]."),
    ]),
    "CageBlock": ("Topic /truth/cage: cage angle and rate (simulated logs).", [
        ("angle_rad", 10, _F.TYPE_DOUBLE, True, "Cage angle [rad]."),
        ("rate_rad_s", 11, _F.TYPE_DOUBLE, True, "Cage angular rate [rad/s]."),
    ]),
}

_TYPE_NAMES = {_F.TYPE_UINT64: "uint64", _F.TYPE_DOUBLE: "double", _F.TYPE_UINT32: "uint32",
               _F.TYPE_SINT64: "sint64"}


def build_file_descriptor_proto(proto_file: str, package: str,
                                messages: dict) -> descriptor_pb2.FileDescriptorProto:
    """A proto3 ``FileDescriptorProto`` of block messages (the common header, then data fields).

    Parameters
    ----------
    proto_file
        File name of the .proto inside the FileDescriptorSet, e.g. ``PROTO_FILE``.
    package
        Protobuf package, e.g. ``PACKAGE``.
    messages
        Message name -> (comment, data fields ``(name, number, type, repeated, comment)``), as
        ``_MESSAGES``; every message gets the ``_HEADER`` fields 1-4 first.

    Returns
    -------
    descriptor_pb2.FileDescriptorProto
    """
    fdp = descriptor_pb2.FileDescriptorProto(name=proto_file, package=package, syntax="proto3")
    for msg_name, (_, fields) in messages.items():
        msg = fdp.message_type.add(name=msg_name)
        for name, number, ftype, repeated, _ in _HEADER + fields:
            msg.field.add(name=name, number=number, type=ftype,
                          label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL)
    return fdp


def build_message_classes(fdp: descriptor_pb2.FileDescriptorProto) -> dict:
    """Message name -> generated class, from ``fdp`` added to a private descriptor pool."""
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return {m.name: message_factory.GetMessageClass(
        pool.FindMessageTypeByName(f"{fdp.package}.{m.name}")) for m in fdp.message_type}


def descriptor_set_bytes(fdp: descriptor_pb2.FileDescriptorProto) -> bytes:
    """Serialized ``FileDescriptorSet`` holding the one file ``fdp``."""
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.add().CopyFrom(fdp)
    return fds.SerializeToString()


def render_proto(package: str, messages: dict) -> str:
    """``.proto`` source of ``messages`` (block messages as in :func:`build_file_descriptor_proto`)."""
    lines = ['syntax = "proto3";', "", f"package {package};", ""]
    for msg_name, (comment, fields) in messages.items():
        lines.append(f"// {comment}")
        lines.append(f"message {msg_name} {{")
        for name, number, ftype, repeated, fcomment in _HEADER + fields:
            rep = "repeated " if repeated else ""
            lines.append(f"  {rep}{_TYPE_NAMES[ftype]} {name} = {number};  // {fcomment}")
        lines.append("}")
        lines.append("")
    return "\n".join(lines)


_FDP = build_file_descriptor_proto(PROTO_FILE, PACKAGE, _MESSAGES)

#: message name -> generated message class.
MESSAGE_CLASSES = build_message_classes(_FDP)


def file_descriptor_set_bytes() -> bytes:
    """Serialized ``FileDescriptorSet`` (the MCAP schema data, encoding ``protobuf``)."""
    return descriptor_set_bytes(_FDP)


def proto_text() -> str:
    """The schema as ``.proto`` source (what ``docs/log-format.md`` shows)."""
    return render_proto(PACKAGE, _MESSAGES)


@dataclass(frozen=True)
class TopicSpec:
    """How one topic of the format is stored and exported."""

    #: MCAP topic name.
    topic: str
    #: Protobuf message name (without package).
    message: str
    #: Data fields in order: (proto field name, CSV column, unit). Empty for array topics.
    fields: tuple[tuple[str, str, str], ...]


#: The topics of the format. ``/strain`` and ``/truth/element_loads`` carry 2-D arrays; the others
#: carry one value per named field and sample.
TOPICS: dict[str, TopicSpec] = {
    spec.topic: spec for spec in [
        TopicSpec("/strain", "StrainBlock", ()),
        TopicSpec("/shaft", "ShaftBlock",
                  (("angle_rad", "angle_rad", "rad"), ("speed_rad_s", "speed_rad_s", "rad/s"))),
        TopicSpec("/truth/loads", "LoadsBlock",
                  (("fx", "Fx", "N"), ("fy", "Fy", "N"), ("fz", "Fz", "N"),
                   ("mx", "Mx", "N m"), ("my", "My", "N m"))),
        TopicSpec("/truth/displacement", "DisplacementBlock",
                  (("dx", "dx", "m"), ("dy", "dy", "m"), ("dz", "dz", "m"),
                   ("gx", "gx", "rad"), ("gy", "gy", "rad"))),
        TopicSpec("/truth/element_loads", "ElementLoadsBlock", ()),
        TopicSpec("/truth/cage", "CageBlock",
                  (("angle_rad", "angle_rad", "rad"), ("rate_rad_s", "rate_rad_s", "rad/s"))),
    ]
}

#: JSON Schema (draft 2020-12) of a JSON-encoded /strain message (message_encoding "json",
#: schema encoding "jsonschema", schema name "flexbearing.log.v1.StrainBlock").
STRAIN_JSON_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": f"{PACKAGE}.StrainBlock",
    "type": "object",
    "required": ["start_time_ns", "sample_period_s", "n_gauges", "strain"],
    "properties": {
        "start_time_ns": {"type": ["integer", "string"],
                          "description": "Time of the first sample [ns] (string allowed for > 2^53)."},
        "sample_period_s": {"type": "number", "exclusiveMinimum": 0},
        "n_gauges": {"type": "integer", "minimum": 1},
        "n_samples": {"type": "integer", "minimum": 0},
        "sample_time_offset_ns": {"type": "array", "items": {"type": ["integer", "string"]}},
        "strain": {
            "description": "n_samples rows of n_gauges values (or one flat row-major list); "
                           "null = missing sample.",
            "type": "array",
            "items": {"anyOf": [
                {"type": "array", "items": {"type": ["number", "null"]}},
                {"type": ["number", "null"]},
            ]},
        },
    },
}
