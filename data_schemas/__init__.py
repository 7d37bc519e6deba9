"""The versioned contract of every artifact that passes between stages.

One module per artifact; each registers a ``Schema`` (name, version, JSON Schema for
the metadata, array specs, cross-field rules) and offers ``save``/``load``. Loading
validates and raises ``SchemaError`` naming the file and the offending field.
See ``base`` for the on-disk layout (JSON + npz, atomic, hashed, with provenance).
"""
from .base import Artifact, SchemaError, load, save  # noqa: F401
