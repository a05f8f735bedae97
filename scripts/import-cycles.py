#!/usr/bin/env python3
"""Lists import circles between the modules of each crate: module A names module B (`use
crate::b`, `crate::b::...`, `super::b` from a sibling) and B, directly or through others,
names A. A parent and the children it declares are not a circle. Exit 1 when any is found.

    scripts/import-cycles.py
"""

import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


def module_of(src: pathlib.Path, file: pathlib.Path) -> tuple:
    parts = list(file.relative_to(src).with_suffix("").parts)
    if parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return tuple(parts)


def strip_tests(text: str) -> str:
    # Tests may import whatever they check; only the code itself counts.
    at = text.find("#[cfg(test)]\nmod tests")
    return text if at < 0 else text[:at]


def references(module: tuple, text: str, known: set) -> set:
    found = set()
    for path in re.findall(r"\bcrate((?:::[a-z_][a-z0-9_]*)+)", text):
        parts = tuple(path.strip(":").split("::"))
        found |= {parts[:k] for k in range(1, len(parts) + 1) if parts[:k] in known}
    for path in re.findall(r"\bsuper((?:::[a-z_][a-z0-9_]*)+)", text):
        parts = module[:-1] + tuple(path.strip(":").split("::"))
        found |= {parts[:k] for k in range(1, len(parts) + 1) if parts[:k] in known}
    # Naming a module's descendant or ancestor is the parent/child relation, not a circle.
    return {m for m in found if m[: len(module)] != module and module[: len(m)] != m}


def cycles_in(src: pathlib.Path) -> list:
    files = sorted(src.rglob("*.rs"))
    modules = {module_of(src, f): strip_tests(f.read_text()) for f in files}
    known = set(modules)
    graph = {m: references(m, text, known) for m, text in modules.items()}
    found = []
    for start in graph:
        stack = [(start, [start])]
        seen = set()
        while stack:
            node, path = stack.pop()
            for nxt in graph.get(node, ()):
                if nxt == start:
                    found.append(path + [start])
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, path + [nxt]))
    unique = {}
    for c in found:
        unique.setdefault(frozenset(c), c)
    return list(unique.values())


def main() -> int:
    circles = 0
    for manifest in sorted(ROOT.glob("*/Cargo.toml")):
        src = manifest.parent / "src"
        if not src.is_dir():
            continue
        for cycle in cycles_in(src):
            circles += 1
            names = [("::".join(m) or "crate") for m in cycle]
            print(f"{manifest.parent.name}: {' -> '.join(names)}")
    print(f"{circles} import circle(s)")
    return 1 if circles else 0


if __name__ == "__main__":
    sys.exit(main())
