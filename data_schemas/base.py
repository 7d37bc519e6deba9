"""The machinery every artifact schema shares: on-disk layout, validation, provenance.

An artifact is one JSON file (the metadata, validated by a JSON Schema) and, when it
carries arrays, one ``.npz`` beside it with the same stem. The JSON names the npz and
its SHA-256, so a stale or swapped array file is caught on load.

Why npz and not Parquet: the arrays here are dense tensors (frames x joints x 3,
cases x state), read whole by numpy/torch; npz stores them with dtype and shape and
needs nothing beyond numpy. Tabular artifacts (ball-log events) are stored as
columns of equal length in the same npz.

Writes are atomic: the npz is written to a temp file and renamed, then the JSON is,
and the JSON is the commit point, so a crash never leaves a loadable half artifact.
Everything is validated before it is written and again when it is read.

JSON layout::

    {"schema": "mocap_clip", "schema_version": 1, "code_version": "0.1.0+g1234abc",
     "inputs": [{"path": "...", "sha256": "..."}],
     "meta": {...},                          # validated by the artifact's JSON Schema
     "arrays": {"file": "x.npz", "sha256": "...",
                "shapes": {"name": [..]}, "dtypes": {"name": "float32"}}}
"""
from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import os
import subprocess
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np


class SchemaError(ValueError):
    """Bad artifact: names the file, the offending field and the problem."""

    def __init__(self, path: str | os.PathLike, field_name: str, problem: str):
        self.path, self.field, self.problem = str(path), field_name, problem
        # one line whatever the data put in a key or value (keys become field names)
        super().__init__(_one_line(f"{path}: {field_name}: {problem}"))


def _one_line(text: str) -> str:
    return text.replace("\r", "\\r").replace("\n", "\\n")


# ----------------------------------------------------------------------------- files


def sha256_file(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write to a temp file in the target folder, fsync, then rename over the target."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        publish_file(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_npz_with_meta(path: str | os.PathLike, arrays: Mapping[str, np.ndarray], head: dict) -> Path:
    """One compressed .npz holding the arrays and a JSON ``meta`` record, written atomically
    (a stage's single-file tables: rollout tables, stroke logs)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, meta=np.array(json.dumps(head)), **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def read_npz_with_meta(path: str | os.PathLike, what: str) -> tuple[dict[str, np.ndarray], Any]:
    """(arrays, meta) of a file written by ``save_npz_with_meta``, no pickles; ValueError
    naming the file and the problem (``what``: the table's name in the message)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ValueError(f"{path}: no such {what}") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"{path}: not a {what} (.npz): {str(exc).splitlines()[0][:100]}") from None
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except (KeyError, ValueError):
        raise ValueError(f"{path}: no readable meta record") from None
    return arrays, meta


def atomic_write_with(path: str | os.PathLike, write: Callable[[Path], None]) -> None:
    """Let ``write(tmp_path)`` produce the file (for libraries that want a path), then
    fsync and rename. The temp name keeps the target's extension (libraries choose
    formats by it) after a ``.tmp`` marker, so ``remove_stale_temps`` knows it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f"{TEMP_MARK}{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        with open(tmp, "rb+") as fh:     # what the library wrote reaches the disk before the rename
            os.fsync(fh.fileno())
        publish_file(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


TEMP_MARK = ".tmp"


def is_temp_name(name: str) -> bool:
    """A temp file of the atomic writers: '.<name>.<random>.tmp' or '.<stem>.<random>.tmp<suffix>'."""
    if not name.startswith(".") or TEMP_MARK not in name:
        return False
    tail = name[name.rindex(TEMP_MARK) + len(TEMP_MARK):]
    return tail == "" or (tail.startswith(".") and "." not in tail[1:])


def remove_stale_temps(folder: str | os.PathLike) -> list[Path]:
    """Delete the temp files a killed writer left in ``folder`` (not recursive);
    returns what was removed. Call it only where no other writer is at work."""
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for entry in folder.iterdir():
        if entry.is_file() and is_temp_name(entry.name):
            entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed


def publish_file(tmp: str, path: Path) -> None:
    """Rename a finished temp file into place (the commit point of every atomic
    writer, streaming ones included), then fsync the folder so the rename itself
    survives a crash. mkstemp makes 0600 files; the result gets the permissions a
    plain open() would."""
    path = Path(path)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:      # some platforms cannot open a folder; the rename stands
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


@functools.cache
def code_version() -> str:
    """Package version plus the git commit of the working tree ('+dirty' if modified)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        base = version("tabletennis-anim")
    except PackageNotFoundError:
        base = "0+unknown"
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root,
                                capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", ""
    if not commit:
        return base
    return f"{base}+g{commit}{'.dirty' if dirty else ''}"


def input_record(path: str | os.PathLike) -> dict[str, str]:
    """Provenance of one input file: its path and content hash."""
    return {"path": str(path), "sha256": sha256_file(path)}


# ----------------------------------------------------------------------------- schema


@dataclass(frozen=True)
class ArraySpec:
    """Shape, dtype kind and NaN policy of one array.

    ``shape`` entries are ints (fixed), strings (a named dimension that must agree
    across arrays and with an integer meta field of that name if there is one), or
    None (any length).
    """

    shape: tuple[int | str | None, ...]
    kind: str = "f"  # numpy dtype kinds accepted: "f" float, "i" int, "b" bool, "U" str
    allow_nan: bool = False
    required: bool = True
    # plausible range: every finite value within [-max_abs, max_abs] (None: no bound);
    # a value past it is a unit mix-up or corrupt data, not a measurement
    max_abs: float | None = None
    unit: str = ""


@dataclass(frozen=True)
class Schema:
    name: str
    version: int
    meta: Mapping[str, Any]  # a JSON Schema (draft 2020-12) for the "meta" object
    arrays: Mapping[str, ArraySpec] = field(default_factory=dict)
    # Cross-field rules a JSON Schema cannot say; returns (field, problem) pairs.
    check: Callable[[dict, dict[str, np.ndarray]], Iterable[tuple[str, str]]] | None = None
    description: str = ""


@dataclass
class Artifact:
    schema: str
    meta: dict
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    inputs: list[dict[str, str]] = field(default_factory=list)
    code_version: str = ""
    path: Path | None = None


REGISTRY: dict[str, Schema] = {}


def register(schema: Schema) -> Schema:
    jsonschema.Draft202012Validator.check_schema(schema.meta)
    REGISTRY[schema.name] = schema
    return schema


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} is not allowed in JSON")


def _json_field(error: jsonschema.ValidationError) -> str:
    parts = ["meta", *[str(p) for p in error.absolute_path]]
    if error.validator == "required" and isinstance(error.instance, dict):
        missing = [p for p in error.validator_value if p not in error.instance]
        parts += missing[:1]  # name the missing field itself, not its parent object
    return ".".join(parts)


def validate(schema: Schema, meta: dict, arrays: Mapping[str, np.ndarray], where: str | os.PathLike) -> None:
    """Raise SchemaError for the first problem found in ``meta`` or ``arrays``."""
    validator = jsonschema.Draft202012Validator(schema.meta)
    errors = sorted(validator.iter_errors(meta), key=lambda e: list(map(str, e.absolute_path)))
    if errors:
        raise SchemaError(where, _json_field(errors[0]), errors[0].message)
    _check_finite_json(meta, "meta", where)

    dims: dict[str, int] = {}
    for name, spec in schema.arrays.items():
        if name not in arrays:
            if spec.required:
                raise SchemaError(where, f"arrays.{name}", "required array is missing")
            continue
        arr = np.asarray(arrays[name])
        label = f"arrays.{name}"
        if arr.dtype.kind not in spec.kind:
            raise SchemaError(where, label, f"dtype {arr.dtype} is not of kind {spec.kind!r}")
        if arr.ndim != len(spec.shape):
            raise SchemaError(where, label, f"expected {len(spec.shape)} dimensions {_shape_str(spec.shape)}, "
                                            f"got shape {arr.shape}")
        for axis, (want, got) in enumerate(zip(spec.shape, arr.shape)):
            if isinstance(want, int) and want != got:
                raise SchemaError(where, label, f"axis {axis} must be {want} {_shape_str(spec.shape)}, got shape {arr.shape}")
            if isinstance(want, str):
                bound = dims.setdefault(want, meta[want] if isinstance(meta.get(want), int) else got)
                if bound != got:
                    raise SchemaError(where, label, f"axis {axis} ({want}) is {got} but {want} = {bound} elsewhere")
        if arr.dtype.kind == "f" and not spec.allow_nan and arr.size and not np.isfinite(arr).all():
            bad = int(np.size(arr) - np.isfinite(arr).sum())
            raise SchemaError(where, label, f"{bad} non-finite value(s) (NaN/inf not allowed here)")
        if spec.max_abs is not None and arr.dtype.kind in "fi" and arr.size:
            with np.errstate(invalid="ignore"):
                past = np.abs(arr.astype(float)) > spec.max_abs     # NaN compares False
            if past.any():
                index = np.unravel_index(int(np.flatnonzero(past)[0]), arr.shape)
                raise SchemaError(where, label, f"row {int(index[0])}: {arr[index].item()!r} {spec.unit} is outside "
                                                f"the plausible range (|value| <= {spec.max_abs:g} {spec.unit})")
    unknown = set(arrays) - set(schema.arrays)
    if unknown:
        raise SchemaError(where, f"arrays.{sorted(unknown)[0]}", "array not declared by the schema")
    if schema.check is not None:
        for field_name, problem in schema.check(meta, dict(arrays)):
            raise SchemaError(where, field_name, problem)


def _shape_str(shape: tuple) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"


def _check_finite_json(value: Any, label: str, where: str | os.PathLike) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise SchemaError(where, label, "NaN/inf is not allowed")
    if isinstance(value, dict):
        for key, item in value.items():
            _check_finite_json(item, f"{label}.{key}", where)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_finite_json(item, f"{label}.{i}", where)


# ----------------------------------------------------------------------------- save / load


def save(schema: Schema, path: str | os.PathLike, meta: dict, arrays: Mapping[str, np.ndarray] | None = None,
         inputs: Iterable[str | os.PathLike | Mapping[str, str]] = ()) -> Path:
    """Validate, then write ``path`` (JSON) and its ``.npz`` atomically; returns the JSON path.

    ``inputs`` are the files the artifact came from (paths are hashed now) or
    ready-made provenance records.
    """
    path = Path(path)
    if path.suffix != ".json":
        raise ValueError(f"{path}: artifact metadata files end in .json")
    arrays = {k: np.asarray(v) for k, v in (arrays or {}).items()}
    meta = json.loads(json.dumps(meta, allow_nan=True, default=_to_json))  # plain types, tuples -> lists
    validate(schema, meta, arrays, path)
    records = [dict(i) if isinstance(i, Mapping) else input_record(i) for i in inputs]
    doc: dict[str, Any] = {"schema": schema.name, "schema_version": schema.version,
                           "code_version": code_version(), "inputs": records, "meta": meta}
    if arrays:
        npz_path = path.with_suffix(".npz")
        atomic_write_with(npz_path, lambda tmp: _savez(tmp, arrays))
        doc["arrays"] = {"file": npz_path.name, "sha256": sha256_file(npz_path),
                         "shapes": {k: list(v.shape) for k, v in arrays.items()},
                         "dtypes": {k: str(v.dtype) for k, v in arrays.items()}}
    atomic_write_bytes(path, (json.dumps(doc, indent=1, allow_nan=False) + "\n").encode())
    return path


def _savez(tmp: Path, arrays: Mapping[str, np.ndarray]) -> None:
    with open(tmp, "wb") as fh:  # a file object keeps numpy from appending ".npz"
        np.savez_compressed(fh, **arrays)


def _to_json(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store {type(value).__name__} in artifact metadata")


MAX_JSON_BYTES = 64 << 20    # an artifact's JSON is metadata: anything bigger is not one of ours
MAX_DEPTH = 32               # nesting of objects and lists in an artifact's JSON
MAX_INT = 2 ** 63 - 1        # integers must fit the int64 arrays and counters they feed


def load(path: str | os.PathLike, expect: Schema | str | None = None) -> Artifact:
    """Read and validate an artifact; ``expect`` pins which schema it must be."""
    path = Path(path)
    if not path.is_file():
        raise SchemaError(path, "file", "does not exist")
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise SchemaError(path, "file", f"{size} bytes, more than an artifact's metadata may be "
                                            f"({MAX_JSON_BYTES} bytes)")
        doc = json.loads(path.read_text(encoding="utf-8"), parse_constant=_reject_constant)
    except OSError as exc:
        raise SchemaError(path, "file", f"cannot read ({exc.strerror or exc})") from None
    except RecursionError:
        raise SchemaError(path, "file", f"nested too deeply (at most {MAX_DEPTH} levels)") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise SchemaError(path, "file", f"not valid JSON ({_short(exc)})") from None
    check_json_bounds(doc, path)
    if not isinstance(doc, dict):
        raise SchemaError(path, "file", "top level must be a JSON object")
    for key in ("schema", "schema_version", "meta", "inputs"):
        if key not in doc:
            raise SchemaError(path, key, "required field is missing")
    name = doc["schema"]
    if not isinstance(name, str):
        raise SchemaError(path, "schema", f"must be a string naming the artifact type, got {_kind(name)}")
    want = expect.name if isinstance(expect, Schema) else expect
    if want is not None and name != want:
        raise SchemaError(path, "schema", f"is {_clip(name)!r}, expected {want!r}")
    schema = REGISTRY.get(name)
    if schema is None:
        raise SchemaError(path, "schema", f"unknown artifact type {_clip(name)!r}; known: {', '.join(sorted(REGISTRY))}")
    version = doc["schema_version"]
    if isinstance(version, bool) or not isinstance(version, int):
        raise SchemaError(path, "schema_version", f"must be an integer, got {_kind(version)}")
    if version != schema.version:
        raise SchemaError(path, "schema_version", f"is {version!r}, this code reads version "
                                                  f"{schema.version} of {name!r}")
    if not isinstance(doc["meta"], dict):
        raise SchemaError(path, "meta", f"must be a JSON object, got {_kind(doc['meta'])}")
    if not isinstance(doc["inputs"], list) or not all(
            isinstance(i, dict) and isinstance(i.get("path"), str) and isinstance(i.get("sha256"), str)
            for i in doc["inputs"]):
        raise SchemaError(path, "inputs", "must be a list of {path, sha256} records")
    arrays = _load_arrays(path, doc.get("arrays"))
    validate(schema, doc["meta"], arrays, path)
    return Artifact(schema=name, meta=doc["meta"], arrays=arrays, inputs=doc["inputs"],
                    code_version=str(doc.get("code_version", "")), path=path)


def check_json_bounds(doc: Any, where: str | os.PathLike) -> None:
    """Nesting at most MAX_DEPTH, integers within +-MAX_INT (walked without recursion,
    so a hostile file cannot overflow the stack here or in the validators after)."""
    stack = [(doc, 0, "")]
    while stack:
        value, depth, label = stack.pop()
        if isinstance(value, (dict, list)):
            if depth >= MAX_DEPTH:
                raise SchemaError(where, label or "file", f"nested too deeply (at most {MAX_DEPTH} levels)")
            items = value.items() if isinstance(value, dict) else enumerate(value)
            stack.extend((item, depth + 1, f"{label}.{key}" if label else str(key)) for key, item in items)
        elif isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_INT:
            raise SchemaError(where, label or "file", f"integer with {len(str(abs(value)))} digits is out of "
                                                      "range (at most 2^63 - 1)")


def relative_path_problem(name: Any) -> str | None:
    """Why ``name``, a file referenced from an artifact, is not a relative path that
    stays inside the artifact's folder (absolute, a drive, '..', NUL); None if it is fine."""
    if not isinstance(name, str) or not name:
        return f"must be a non-empty relative path, got {_kind(name)}"
    parts = name.replace("\\", "/").split("/")
    if "\0" in name or name.startswith(("/", "\\")) or Path(name).is_absolute() or ".." in parts \
            or (len(name) > 1 and name[1] == ":"):
        return f"{_clip(name)!r} must be a relative path inside the artifact's folder (no absolute path, no '..')"
    return None


def safe_relative(path: str | os.PathLike, field_name: str, name: Any) -> str:
    """``name`` if relative_path_problem finds nothing; else SchemaError naming ``field_name``."""
    problem = relative_path_problem(name)
    if problem:
        raise SchemaError(path, field_name, problem)
    return name


def _kind(value: Any) -> str:
    return f"{type(value).__name__} {_clip(repr(value))}"


def _clip(text: Any, limit: int = 60) -> str:
    text = str(text)
    return text if len(text) <= limit else text[:limit] + "..."


def _short(exc: BaseException) -> str:
    return _clip(str(exc).splitlines()[0] if str(exc) else type(exc).__name__, 200)


def _load_arrays(path: Path, info: Any) -> dict[str, np.ndarray]:
    if info is None:
        return {}
    if not isinstance(info, dict) or not isinstance(info.get("file"), str) or not isinstance(info.get("sha256"), str):
        raise SchemaError(path, "arrays", "must name the array file and its sha256")
    npz_path = path.parent / safe_relative(path, "arrays.file", info["file"])
    if not npz_path.is_file():
        raise SchemaError(path, "arrays.file", f"array file {npz_path} does not exist")
    if sha256_file(npz_path) != info["sha256"]:
        raise SchemaError(path, "arrays.sha256", f"{npz_path.name} does not match the recorded hash "
                                                 "(stale or modified array file)")
    try:
        with np.load(npz_path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, KeyError, RuntimeError, NotImplementedError, zipfile.BadZipFile,
            zipfile.LargeZipFile) as exc:
        raise SchemaError(npz_path, "file", f"cannot read arrays ({_short(exc)})") from None
