"""`visgrasp schema [RECORD]`: the JSON schema of a record (default GraspResult), or of the video
mode's StreamFrame line, so that other programs can validate what `visgrasp run --json` prints.
"""

from __future__ import annotations

import json

from ..errors import VisgraspError


def register(sub) -> None:
    p = sub.add_parser("schema", help="print the JSON schema of a record (default GraspResult)")
    p.add_argument("record", nargs="?", default="GraspResult")
    p.set_defaults(func=_cmd_schema)


def _cmd_schema(args) -> int:
    from pydantic import BaseModel

    from ..records import RECORD_TYPES
    from ..stream import StreamFrame

    types: dict[str, type[BaseModel]] = {
        **RECORD_TYPES,
        "StreamFrame": StreamFrame,
    }  # the video mode's line (above the records)
    if args.record not in types:
        raise VisgraspError(f"unknown record '{args.record}'; choose from {sorted(types)}")
    print(json.dumps(types[args.record].model_json_schema(), indent=2))
    return 0
