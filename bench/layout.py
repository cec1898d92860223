"""``python -m bench.layout [DIR]``: the ten largest modules and the ten longest functions of a
checkout's code folders (agents/ middleware/ world/ launch/), read with ast: the renovation's
before / after numbers (docs/ARCHITECTURE.md)."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

FOLDERS = ("agents", "middleware", "world", "launch")


def measure(root: Path, most: int = 10) -> dict[str, list[tuple[int, str]]]:
    """Largest files (lines) and longest functions (lines, ``file:name``) under ``root``."""
    files = [p for top in FOLDERS for p in sorted((root / top).rglob("*.py"))]
    sizes = sorted(
        ((len(p.read_text().splitlines()), p.relative_to(root).as_posix()) for p in files),
        reverse=True,
    )
    funcs = []
    for p in files:
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                funcs.append((n, f"{p.relative_to(root).as_posix()}:{node.name}"))
    funcs.sort(reverse=True)
    return {"files": sizes[:most], "functions": funcs[:most], "all": sizes}


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    m = measure(Path(args[0] if args else "."))
    print("largest files:", ", ".join(f"{n} {f}" for n, f in m["files"]))
    print("longest functions:", ", ".join(f"{n} {f}" for n, f in m["functions"]))
    print(f"files: {len(m['all'])}, lines: {sum(n for n, _ in m['all'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
