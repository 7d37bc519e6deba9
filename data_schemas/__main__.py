"""Command line for the artifact schemas.

    python -m data_schemas list               every registered schema: name, version, description
    python -m data_schemas validate FILE...   load and validate artifacts by their own "schema" field
    python -m data_schemas export DIR         write each meta JSON Schema to DIR/<name>.v<version>.schema.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import base, checkpoint_meta, motion_library

# Checks beyond the artifact itself: the files it points at.
_DEEP_CHECKS = {
    "motion_library": motion_library.resolve,
    "checkpoint_meta": checkpoint_meta.verify_weights,
}


def _list(args) -> int:
    for name in sorted(base.REGISTRY):
        schema = base.REGISTRY[name]
        print(f"{name}\tv{schema.version}\t{schema.description}")
    return 0


def _validate(args) -> int:
    failed = 0
    for file in args.files:
        try:
            artifact = base.load(file)
            if not args.shallow and artifact.schema in _DEEP_CHECKS:
                _DEEP_CHECKS[artifact.schema](artifact)
        except (base.SchemaError, OSError) as exc:
            failed += 1
            print(f"FAIL {exc}")
            continue
        print(f"OK {file} ({artifact.schema} v{base.REGISTRY[artifact.schema].version})")
    return 1 if failed else 0


def _export(args) -> int:
    folder = Path(args.dir)
    for name in sorted(base.REGISTRY):
        schema = base.REGISTRY[name]
        doc = {"$schema": "https://json-schema.org/draft/2020-12/schema",
               "title": f"{name} v{schema.version} meta", "description": schema.description, **schema.meta}
        path = folder / f"{name}.v{schema.version}.schema.json"
        base.atomic_write_bytes(path, (json.dumps(doc, indent=1) + "\n").encode())
        print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m data_schemas", description="Inspect and validate artifacts.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the registered schemas").set_defaults(run=_list)
    check = sub.add_parser("validate", help="validate artifact JSON files (exit 1 if any fails)")
    check.add_argument("files", nargs="+", metavar="FILE")
    check.add_argument("--shallow", action="store_true",
                       help="skip checking the files an artifact points at (motion files, weights)")
    check.set_defaults(run=_validate)
    export = sub.add_parser("export", help="write every meta JSON Schema into DIR")
    export.add_argument("dir", metavar="DIR")
    export.set_defaults(run=_export)
    args = parser.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
