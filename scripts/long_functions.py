"""List the functions in src/ longer than a limit (default 60 lines), longest first.

    python scripts/long_functions.py [--limit 60] [ROOT]

A function's length runs from its ``def`` (decorators excluded) to its last line; nested
functions count inside their parent and on their own. Exit status 1 when any is over.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path


def long_functions(root: Path, limit: int) -> list[tuple[int, str]]:
    found = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > limit:
                    found.append((length, f"{path}:{node.lineno} {node.name}"))
    return sorted(found, reverse=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", nargs="?", default="src", type=Path)
    parser.add_argument("--limit", type=int, default=60)
    args = parser.parse_args()
    found = long_functions(args.root, args.limit)
    for length, where in found:
        print(f"{length:4d} {where}")
    print(f"{len(found)} functions over {args.limit} lines under {args.root}")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
