"""Which Rust source files of the project depend on which, and the import cycles among them (issue 29).

`python3 tools/module_cycles.py` prints every cycle (a set of files each of which reaches the others) and exits
1 if there is one; `--edges` prints the whole graph instead. tools/tests/test_module_cycles.py keeps it at none.

The graph is between files of one crate (cargo keeps the crates themselves acyclic). A file depends on
  - each module it declares (`mod x;`: the child's file),
  - the file that defines each name it reaches by a path: `use` trees, and paths in its code that start at
    `crate`, `super`, `self` or a module in scope (`super::progress::Spinner::new`, `batch::parse_shard`).
Re-exports are followed to the file that defines the item: `crate::Mesh`, where lib.rs has `pub use
mesh::Mesh`, is mesh.rs, not lib.rs. A glob (`use super::*`) is the module's own file. Unit-test modules
(`#[cfg(test)] mod ...`) are left out: a test module using its parent's items is how Rust's unit tests are
written, not a dependency of the library. Inline modules (`mod x { ... }`) resolve paths like file modules
but belong to their file.

Not seen: names that reach another file without a path (method calls on a value, trait methods), and macros.
Both can only use what some path already brought in, except textually scoped `macro_rules!`, which the project
does not have.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

ITEM_KEYWORDS = {"fn", "struct", "enum", "trait", "type", "const", "static", "union"}


# --- tokens ------------------------------------------------------------------------------------------------------

def tokens(text: str) -> list[str]:
    """The identifiers and punctuation of Rust source: comments dropped, every literal one `"` token."""
    out: list[str] = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c.isspace():
            i += 1
        elif text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    i += 1
        elif m := re.compile(r'(?:b|c)?r(#*)"').match(text, i):
            close = '"' + m.group(1)
            j = text.find(close, m.end())
            i = n if j < 0 else j + len(close)
            out.append('"')
        elif c == '"' or (c in "bc" and text.startswith('"', i + 1)):
            i += 1 if c == '"' else 2
            while i < n and text[i] != '"':
                i += 2 if text[i] == "\\" else 1
            i += 1
            out.append('"')
        elif c == "'" or (c == "b" and text.startswith("'", i + 1)):
            j = i + (1 if c == "'" else 2)
            if text.startswith("\\", j):  # escaped char literal
                k = text.find("'", j + 2)
                i = n if k < 0 else k + 1
                out.append('"')
            elif j + 1 < n and text[j + 1] == "'":  # one-char literal
                i = j + 2
                out.append('"')
            else:  # a lifetime or label
                m = re.compile(r"[A-Za-z_][A-Za-z0-9_]*").match(text, j)
                i = m.end() if m else j
        elif m := re.compile(r"r#([A-Za-z_][A-Za-z0-9_]*)|[A-Za-z_][A-Za-z0-9_]*").match(text, i):
            out.append(m.group(1) or m.group(0))
            i = m.end()
        elif c.isdigit():
            m = re.compile(r"[0-9][0-9A-Za-z_]*(?:\.[0-9][0-9A-Za-z_]*)?").match(text, i)
            out.append("0")
            i = m.end()
        elif text.startswith("::", i):
            out.append("::")
            i += 2
        else:
            out.append(c)
            i += 1
    return out


# --- modules -----------------------------------------------------------------------------------------------------

@dataclass
class Module:
    file: Path
    parent: "Module | None"
    children: dict[str, "Module"] = field(default_factory=dict)
    items: set[str] = field(default_factory=set)
    # (name it binds, the path it names); globs have name "*"
    imports: list[tuple[str, list[str]]] = field(default_factory=list)
    # paths used in code, each a list of segments
    paths: list[list[str]] = field(default_factory=list)

    @property
    def root(self) -> "Module":
        return self if self.parent is None else self.parent.root


def use_tree(toks: list[str], i: int, prefix: list[str], out: list[tuple[str, list[str]]]) -> int:
    """Parses a use tree starting at toks[i] (after `use` or a `{`/`,`); appends (name, path); returns the index
    after it."""
    path = list(prefix)
    while i < len(toks):
        t = toks[i]
        if t == "::":
            i += 1
        elif t == "{":
            i += 1
            while toks[i] != "}":
                i = use_tree(toks, i, path, out)
                if toks[i] == ",":
                    i += 1
            return i + 1
        elif t == "*":
            out.append(("*", path))
            return i + 1
        elif t in (",", "}", ";"):
            break
        elif t == "as":
            out.append((toks[i + 1], path))
            return i + 2
        else:
            path = path + [t]
            i += 1
    if path and path != prefix:
        out.append((path[-1] if path[-1] != "self" else path[-2], path))
    return i


def child_file(parent: Module, name: str, inline_dirs: list[str]) -> Path | None:
    """The file of `mod name;` declared in `parent`'s file (inside the inline modules `inline_dirs`): next to a
    crate root or a mod.rs, else in the folder named after the file."""
    f = parent.file
    owns_folder = parent.root.file == f or f.name == "mod.rs"
    base = (f.parent if owns_folder else f.parent / f.stem).joinpath(*inline_dirs)
    for candidate in (base / f"{name}.rs", base / name / "mod.rs"):
        if candidate.exists():
            return candidate
    return None


def is_test_cfg(attribute: list[str]) -> bool:
    return attribute[:2] == ["cfg", "("] and "test" in attribute


def parse_file(module: Module, files: dict[Path, Module]) -> None:
    """Reads `module.file` into `module` (and its inline and declared child modules, recursively)."""
    files[module.file] = module
    toks = tokens(module.file.read_text(encoding="utf-8"))
    # (module, brace depth of its body, its path of inline module names within the file)
    stack: list[tuple[Module, int, list[str]]] = [(module, 0, [])]
    depth, i, test_attr = 0, 0, False
    while i < len(toks):
        t = toks[i]
        current, body, inline = stack[-1]
        if t == "#":
            j = i + 1 + (toks[i + 1] == "!")
            if j < len(toks) and toks[j] == "[":
                k, level = j, 0
                while True:
                    level += {"[": 1, "]": -1}.get(toks[k], 0)
                    if level == 0:
                        break
                    k += 1
                test_attr = test_attr or is_test_cfg(toks[j + 1:k])
                i = k + 1
                continue
        if t == "{":
            depth += 1
        elif t == "}":
            depth -= 1
            if depth < body:
                stack.pop()
        elif t == "mod" and depth == body and i + 2 < len(toks) and toks[i + 2] in (";", "{"):
            name, end = toks[i + 1], toks[i + 2]
            if test_attr:  # a unit-test module: skipped, inline or not
                if end == "{":
                    level, i = 1, i + 3
                    while level:
                        level += {"{": 1, "}": -1}.get(toks[i], 0)
                        i += 1
                    test_attr = False
                    continue
            elif end == ";":
                path = child_file(current, name, inline)
                if path is not None:
                    child = Module(path, current)
                    current.children[name] = child
                    parse_file(child, files)
            else:
                child = Module(current.file, current)
                current.children[name] = child
                depth += 1
                stack.append((child, depth, inline + [name]))
                i += 3
                test_attr = False
                continue
            test_attr = False
        elif t == "use" and (i == 0 or toks[i - 1] != "::"):
            j = i + 1
            if test_attr:
                while toks[j] != ";":
                    j += 1
            else:
                j = use_tree(toks, j, [], current.imports)
            i, test_attr = j, False
            continue
        elif depth == body and t in ITEM_KEYWORDS and i + 1 < len(toks) and re.match(r"[A-Za-z_]", toks[i + 1]) \
                and toks[i + 1] not in ITEM_KEYWORDS and toks[i + 1] != "_":
            current.items.add(toks[i + 1])
            test_attr = False
        elif t == "::" and i > 0 and re.match(r"[A-Za-z_]", toks[i - 1]) and (i < 2 or toks[i - 2] != "::"):
            # the start of a path in code: collect its segments
            path, j = [toks[i - 1]], i
            while j + 1 < len(toks) and toks[j] == "::" and re.match(r"[A-Za-z_]", toks[j + 1]):
                path.append(toks[j + 1])
                j += 2
            current.paths.append(path)
        elif t in (";", "}") or t in ITEM_KEYWORDS or t == "impl":
            test_attr = False
        i += 1


# --- resolution --------------------------------------------------------------------------------------------------

class Resolver:
    def __init__(self) -> None:
        self.active: set[tuple[int, str]] = set()

    def lookup(self, module: Module, name: str) -> tuple[Module, str | None] | None:
        """Where `name`, as seen inside `module`, lives: (the module, None) for a module, (the module that
        defines it, name) for an item; None when it is outside the crate (another crate, the prelude)."""
        if name in module.children:
            return module.children[name], None
        if name in module.items:
            return module, name
        key = (id(module), name)
        if key in self.active:
            return None
        self.active.add(key)
        try:
            for bound, path in module.imports:
                if bound == name:
                    found = self.resolve(module, path)
                    if found is not None:
                        return found
            for bound, path in module.imports:
                if bound == "*":
                    found = self.resolve(module, path)
                    if found is not None and found[1] is None:
                        inner = self.lookup(found[0], name)
                        if inner is not None:
                            return inner
        finally:
            self.active.discard(key)
        return None

    def resolve(self, module: Module, path: list[str]) -> tuple[Module, str | None] | None:
        """Where `path`, written inside `module`, leads (as `lookup`); a path that goes on past an item (an
        associated function, an enum variant) stops at the item."""
        at: Module = module
        first = True
        for seg in path:
            if seg == "crate" and first:
                at = module.root
            elif seg == "super" and (first or at is not module):
                if at.parent is None:
                    return None
                at = at.parent
            elif seg == "self" and first:
                pass
            elif seg == "self":
                return at, None
            else:
                found = self.lookup(at, seg)
                if found is None:
                    return None if first else (at, seg)
                at, item = found
                if item is not None:
                    return at, item
            first = False
        return at, None


def crate_roots(repo: Path) -> list[Path]:
    """The first file of every crate of the project: library, binaries, integration tests, examples, benches."""
    roots = []
    for manifest in sorted(repo.glob("**/Cargo.toml")):
        if "target" in manifest.relative_to(repo).parts:
            continue
        pkg = manifest.parent
        roots += [p for p in (pkg / "src" / "lib.rs", pkg / "src" / "main.rs") if p.exists()]
        for folder in ("src/bin", "tests", "examples", "benches"):
            roots += sorted((pkg / folder).glob("*.rs"))
    return roots


def graph(repo: Path = REPO) -> dict[str, set[str]]:
    """file -> the files it depends on (paths relative to `repo`), every crate of the project."""
    edges: dict[str, set[str]] = {}
    for root in crate_roots(repo):
        files: dict[Path, Module] = {}
        parse_file(Module(root, None), files)
        modules: list[Module] = []
        todo = [files[root]]
        while todo:
            m = todo.pop()
            modules.append(m)
            todo += m.children.values()
        resolver = Resolver()
        for m in modules:
            source = str(m.file.relative_to(repo))
            out = edges.setdefault(source, set())
            targets = [(c, None) for c in m.children.values()]
            for name, path in m.imports:
                targets.append(resolver.resolve(m, path))
            for path in m.paths:
                if path[0] in ("crate", "super", "self") or path[0] in m.children or any(
                        bound == path[0] for bound, _ in m.imports):
                    targets.append(resolver.resolve(m, path))
            for target in targets:
                if target is not None and target[0].file != m.file:
                    out.add(str(target[0].file.relative_to(repo)))
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one file (Tarjan), each sorted, sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edges", action="store_true", help="print every file's dependencies")
    args = parser.parse_args()
    edges = graph()
    if args.edges:
        for source in sorted(edges):
            print(f"{source} -> {', '.join(sorted(edges[source])) or '(none)'}")
        return 0
    found = cycles(edges)
    for component in found:
        print("cycle: " + " <-> ".join(component))
    print(f"{len(edges)} files, {sum(map(len, edges.values()))} dependencies, {len(found)} cycles")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
