"""Generates the Python stubs of poms.v1 from ../../proto into ./generated (git-ignored).

Run once after installing requirements.txt (and after the protos change):

    python generate.py
"""

import pathlib
import sys

from grpc_tools import protoc

HERE = pathlib.Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent.parent / "proto"
OUT = HERE / "generated"


def main() -> int:
    OUT.mkdir(exist_ok=True)
    protos = sorted(str(p.relative_to(PROTO_ROOT)) for p in (PROTO_ROOT / "poms" / "v1").glob("*.proto"))
    if not protos:
        print(f"no .proto files under {PROTO_ROOT}", file=sys.stderr)
        return 1
    # grpc_tools ships the well-known types; its include path is added as protoc's own.
    status = protoc.main(
        ["grpc_tools.protoc", f"-I{PROTO_ROOT}", f"--python_out={OUT}", f"--grpc_python_out={OUT}", *protos]
    )
    if status != 0:
        print(f"protoc failed ({status})", file=sys.stderr)
        return status
    for package in (OUT / "poms", OUT / "poms" / "v1"):
        (package / "__init__.py").touch()
    print(f"generated {len(protos)} files' stubs into {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
