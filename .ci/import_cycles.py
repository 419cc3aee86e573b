#!/usr/bin/env python3
"""Find import circles between the files of each workspace crate (Python 3 stdlib only).

For every crate (a workspace member) it builds the graph "file X -> file Y" where X refers to
an item defined in Y: `use crate::..`, `use super::..`, `use self::..`, `use child::..`, inline
paths such as `crate::a::b::C` or `sibling::f()`, and `pub use` re-exports all count; a `mod`
declaration does not (a parent naming its child is not a reference to an item). A path is
followed through the module tree as far as it names modules, and the edge goes to the file of
the last module reached. Comments and string literals are ignored (doc links are not
imports); `--doc-links` counts intra-doc links in `///` and `//!` comments too.

Every target is read: src/ (lib, main, bin/), tests/, examples/, benches/ and the paths a
Cargo.toml names; `#[path = ".."]` is followed. It prints every cycle (as file paths) and exits
1 if there is one, otherwise 0 with a one-line summary.

    python3 .ci/import_cycles.py                     # every crate
    python3 .ci/import_cycles.py --crate core-server # one crate (its folder or package name)
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
# Inline paths: `a::b::c`, not preceded by a path separator, `$` (macro `$crate`) or a word.
PATH_RE = re.compile(rf"(?<![\w:$])(?:r#)?({IDENT}(?:\s*::\s*{IDENT})+)")
MOD_RE = re.compile(rf"\bmod\s+({IDENT})\s*([;{{])")
PATH_ATTR_RE = re.compile(r'#\[\s*path\s*=\s*"([^"]+)"\s*\]\s*$')
USE_RE = re.compile(r"\buse\s+([^;]*);")
DOC_LINK_RE = re.compile(rf"\[`?((?:crate|super|self|{IDENT})(?:::{IDENT})+)(?:\(\))?`?\]")


def strip(src: str, keep_docs: bool) -> str:
    """The source with comments and string/char literals blanked (same length, lines kept).

    With `keep_docs` the text of `///` and `//!` comments is kept (for their intra-doc links).
    """
    out = []
    i, n = 0, len(src)
    while i < n:
        c = src[i]
        if src.startswith("//", i):
            j = src.find("\n", i)
            j = n if j == -1 else j
            doc = src.startswith("///", i) or src.startswith("//!", i)
            if keep_docs and doc:
                # Keep only the doc links, as paths on their own, so nothing else is parsed.
                links = " ".join(m.group(1) for m in DOC_LINK_RE.finditer(src[i:j]))
                out.append((" " + links + " ").ljust(j - i) if links else " " * (j - i))
            else:
                out.append(" " * (j - i))
            i = j
        elif src.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if src.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif src.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(re.sub(r"[^\n]", " ", src[i:j]))
            i = j
        elif c == "r" and re.match(r'r#*"', src[i:i + 260]) and (i == 0 or not (src[i - 1].isalnum() or src[i - 1] == "_")):
            hashes = re.match(r'r(#*)"', src[i:]).group(1)
            end = src.find('"' + hashes, i + 2 + len(hashes))
            j = n if end == -1 else end + 1 + len(hashes)
            out.append(re.sub(r"[^\n]", " ", src[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and src[j] != '"':
                j += 2 if src[j] == "\\" else 1
            j = min(j + 1, n)
            out.append(re.sub(r"[^\n]", " ", src[i:j]))
            i = j
        elif c == "'":
            # A char literal ('a', '\n', '\u{1F}'), not a lifetime ('a).
            m = re.match(r"'(\\.[^']*|[^\\'])'", src[i:i + 12])
            if m:
                out.append(" " * len(m.group(0)))
                i += len(m.group(0))
            else:
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def expand_use(tree: str) -> list[list[str]]:
    """`a::{b, c::{d as e, self}}` -> [[a, b], [a, c, d], [a, c]] (aliases and globs dropped)."""
    tree = re.sub(r"\s+", "", tree)

    def parse(s: str, prefix: list[str]) -> list[list[str]]:
        out = []
        for part in split_top(s):
            if not part:
                continue
            if "{" in part:
                head, rest = part.split("{", 1)
                inner = rest[: rest.rfind("}")]
                segs = [x for x in head.split("::") if x]
                out.extend(parse(inner, prefix + segs))
            else:
                part = re.sub(r"as(?:[A-Za-z_][A-Za-z0-9_]*)$", "", part) if "as" in part else part
                segs = [x for x in part.split("::") if x]
                if segs and segs[-1] == "self":
                    segs = segs[:-1]
                if segs and segs[-1] == "*":
                    segs = segs[:-1]
                out.append(prefix + segs)
        return out

    return parse(tree, [])


def split_top(s: str) -> list[str]:
    parts, depth, cur = [], 0, []
    for ch in s:
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur))
    return parts


def use_alias(tree: str) -> list[tuple[list[str], str]]:
    """The names a `use` binds, with their paths: `a::b as c` binds c, `a::b` binds b."""
    tree = re.sub(r"\s+", " ", tree)
    out = []

    def parse(s: str, prefix: list[str]) -> None:
        for part in split_top(s):
            part = part.strip()
            if not part:
                continue
            if "{" in part:
                head, rest = part.split("{", 1)
                inner = rest[: rest.rfind("}")]
                parse(inner, prefix + [x.strip() for x in head.split("::") if x.strip()])
            else:
                m = re.match(rf"(.*?)\s+as\s+({IDENT})$", part)
                path, name = (m.group(1), m.group(2)) if m else (part, None)
                segs = [x.strip() for x in path.split("::") if x.strip()]
                if not segs or segs[-1] == "*":
                    continue
                if segs[-1] == "self":
                    segs = segs[:-1]
                    if not segs:
                        continue
                out.append((prefix + segs, name or segs[-1]))

    parse(tree, [])
    return out


class Module:
    def __init__(self, path: tuple[str, ...], file: Path, dir_for_children: Path):
        self.path = path
        self.file = file
        self.dir = dir_for_children
        self.children: dict[str, Module] = {}


class Crate:
    """One target's module tree, built from its root file."""

    def __init__(self, root_file: Path, keep_docs: bool):
        self.keep_docs = keep_docs
        self.files: dict[Path, str] = {}
        self.root = Module((), root_file, root_file.parent)
        self.by_file: dict[Path, list[Module]] = {}
        self.load(self.root)

    def text(self, f: Path) -> str:
        if f not in self.files:
            self.files[f] = strip(f.read_text(encoding="utf-8"), self.keep_docs)
        return self.files[f]

    def load(self, module: Module) -> None:
        self.by_file.setdefault(module.file, []).append(module)
        text = self.text(module.file)
        # Walk braces to know which inline module each `mod x;` sits in.
        stack: list[tuple[int, Module]] = []  # (brace depth at open, inline module)
        depth = 0
        pending_path = None
        pos = 0
        tokens = re.finditer(rf"[{{}}]|\bmod\s+{IDENT}\s*[;{{]|#\[\s*path\s*=\s*\"[^\"]*\"\s*\]", self.raw(module.file))
        # Tokens come from the raw text for #[path] (a string), from the stripped text otherwise.
        for m in tokens:
            s = m.start()
            if text[s] in " " and not m.group(0).startswith("#"):
                continue  # inside a comment or string
            tok = m.group(0)
            current = stack[-1][1] if stack else module
            if tok.startswith("#"):
                pending_path = re.search(r'"([^"]*)"', tok).group(1)
                continue
            if tok == "{":
                depth += 1
                continue
            if tok == "}":
                depth -= 1
                if stack and stack[-1][0] == depth:
                    stack.pop()
                continue
            mm = MOD_RE.match(tok)
            name, kind = mm.group(1), mm.group(2)
            if kind == "{":
                child = Module(current.path + (name,), module.file, current.dir / name)
                current.children[name] = child
                self.by_file[module.file].append(child)
                stack.append((depth, child))
                depth += 1
            else:
                if pending_path:
                    base = module.file.parent if current is module else current.dir
                    f = (base / pending_path).resolve()
                else:
                    cand = [current.dir / f"{name}.rs", current.dir / name / "mod.rs"]
                    f = next((c for c in cand if c.exists()), None)
                    if f is None:
                        pending_path = None
                        continue
                child_dir = f.parent if f.name == "mod.rs" else f.parent / f.stem
                child = Module(current.path + (name,), f, child_dir)
                current.children[name] = child
                self.load(child)
            pending_path = None
            pos = s
        del pos

    _raw: dict[Path, str] = {}

    def raw(self, f: Path) -> str:
        if f not in Crate._raw:
            Crate._raw[f] = f.read_text(encoding="utf-8")
        return Crate._raw[f]

    def find(self, path: tuple[str, ...]) -> Module | None:
        m = self.root
        for seg in path:
            m = m.children.get(seg)
            if m is None:
                return None
        return m

    def resolve(self, here: Module, segs: list[str], aliases: dict[str, Module]) -> Module | None:
        """The deepest module a path names, from module `here`; None for other crates."""
        found = self.walk(here, segs, aliases)
        return found[0] if found else None

    def walk(self, here: Module, segs: list[str], aliases: dict[str, Module]):
        """(deepest module named, whether every segment was a module), or None."""
        if not segs:
            return None
        first = segs[0]
        if first == "crate":
            m, rest = self.root, segs[1:]
        elif first in ("super", "self"):
            m, i = here, 0
            while i < len(segs) and segs[i] in ("super", "self"):
                if segs[i] == "super":
                    m = self.find(m.path[:-1]) if m.path else m
                i += 1
            rest = segs[i:]
        elif first in here.children:
            m, rest = here.children[first], segs[1:]
        elif first in aliases:
            m, rest = aliases[first], segs[1:]
        else:
            return None
        for k, seg in enumerate(rest):
            nxt = m.children.get(seg)
            if nxt is None:
                return m, False
            m = nxt
        return m, True

    def edges(self) -> set[tuple[Path, Path]]:
        out = set()
        for f, modules in self.by_file.items():
            text = self.text(f)
            # Which module each offset is in: the innermost inline module whose braces hold it.
            spans = self.module_spans(f, modules)

            def module_at(off: int) -> Module:
                best = spans[0]
                for start, end, m in spans:
                    if start <= off < end and len(m.path) >= len(best[2].path):
                        best = (start, end, m)
                return best[2]

            aliases: dict[str, Module] = {}
            uses = list(USE_RE.finditer(text))
            for u in uses:
                here = module_at(u.start())
                for segs, name in use_alias(u.group(1)):
                    found = self.walk(here, segs, aliases)
                    if found and found[1]:
                        aliases[name] = found[0]
            for u in uses:
                here = module_at(u.start())
                for segs in expand_use(u.group(1)):
                    target = self.resolve(here, segs, aliases)
                    if target is not None and target.file != f:
                        out.add((f, target.file))
            # Inline paths outside `use` statements.
            blank = list(text)
            for u in uses:
                for k in range(u.start(), u.end()):
                    if blank[k] != "\n":
                        blank[k] = " "
            body = "".join(blank)
            for p in PATH_RE.finditer(body):
                segs = [s.strip() for s in p.group(1).split("::")]
                here = module_at(p.start())
                target = self.resolve(here, segs, aliases)
                if target is not None and target.file != f:
                    out.add((f, target.file))
        return out

    def module_spans(self, f: Path, modules: list[Module]) -> list[tuple[int, int, Module]]:
        text = self.text(f)
        top = modules[0]
        spans = [(0, len(text) + 1, top)]
        for m in modules[1:]:
            name = m.path[-1]
            for mm in re.finditer(rf"\bmod\s+{name}\s*\{{", text):
                start = mm.end() - 1
                depth, j = 0, start
                while j < len(text):
                    if text[j] == "{":
                        depth += 1
                    elif text[j] == "}":
                        depth -= 1
                        if depth == 0:
                            break
                    j += 1
                spans.append((start, j, m))
        return spans


def target_roots(crate_dir: Path) -> list[Path]:
    roots = []
    for rel in ("src/lib.rs", "src/main.rs"):
        if (crate_dir / rel).exists():
            roots.append(crate_dir / rel)
    for sub in ("src/bin", "tests", "examples", "benches"):
        d = crate_dir / sub
        if d.is_dir():
            for p in sorted(d.iterdir()):
                if p.suffix == ".rs":
                    roots.append(p)
                elif (p / "main.rs").exists():
                    roots.append(p / "main.rs")
    manifest = tomllib.loads((crate_dir / "Cargo.toml").read_text(encoding="utf-8"))
    for key in ("lib",):
        if "path" in manifest.get(key, {}):
            roots.append(crate_dir / manifest[key]["path"])
    for key in ("bin", "test", "example", "bench"):
        for t in manifest.get(key, []):
            if "path" in t:
                roots.append(crate_dir / t["path"])
    seen, out = set(), []
    for r in roots:
        r = r.resolve()
        if r not in seen:
            seen.add(r)
            out.append(r)
    return out


def cycles(edges: set[tuple[Path, Path]]) -> list[list[Path]]:
    """Every elementary cycle's strongly connected component, and one cycle through each."""
    graph: dict[Path, set[Path]] = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)
        graph.setdefault(b, set())
    index, low, on, stack, sccs = {}, {}, set(), [], []
    counter = [0]

    sys.setrecursionlimit(10000)

    def visit(v: Path) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    # Within each tangle, list every shortest cycle through each edge's start (deduplicated).
    found: list[list[Path]] = []
    keys = set()
    for comp in sccs:
        members = set(comp)
        for start in sorted(comp):
            for nxt in sorted(graph[start] & members):
                path = shortest(graph, members, nxt, start)
                if path is None:
                    continue
                cyc = [start] + path[:-1]
                k = rotate(cyc)
                if k not in keys:
                    keys.add(k)
                    found.append(list(k))
    return found


def shortest(graph, members, a, b):
    from collections import deque

    prev = {a: None}
    q = deque([a])
    while q:
        v = q.popleft()
        if v == b:
            out = []
            while v is not None:
                out.append(v)
                v = prev[v]
            return out[::-1]
        for w in sorted(graph[v] & members):
            if w not in prev:
                prev[w] = v
                q.append(w)
    return None


def rotate(cyc: list[Path]) -> tuple[Path, ...]:
    i = cyc.index(min(cyc))
    return tuple(cyc[i:] + cyc[:i])


def members() -> list[tuple[str, Path]]:
    manifest = tomllib.loads((ROOT / "Cargo.toml").read_text(encoding="utf-8"))
    out = []
    for m in manifest["workspace"]["members"]:
        d = ROOT / m
        pkg = tomllib.loads((d / "Cargo.toml").read_text(encoding="utf-8"))["package"]["name"]
        out.append((m, pkg, d))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--crate", action="append", help="a member's folder or package name (repeatable)")
    ap.add_argument("--doc-links", action="store_true", help="count intra-doc links in doc comments")
    args = ap.parse_args()
    chosen = members()
    if args.crate:
        chosen = [c for c in chosen if c[0] in args.crate or c[1] in args.crate]
        if not chosen:
            print(f"no workspace member named {args.crate}", file=sys.stderr)
            return 2
    total_files, total_edges, bad = 0, 0, 0
    for folder, pkg, d in chosen:
        edges: set[tuple[Path, Path]] = set()
        files: set[Path] = set()
        for root in target_roots(d):
            crate = Crate(root, args.doc_links)
            edges |= crate.edges()
            files |= set(crate.by_file)
        total_files += len(files)
        total_edges += len(edges)
        found = cycles(edges)
        for cyc in found:
            bad += 1
            names = [os.path.relpath(p, ROOT) for p in cyc]
            print(f"{folder}: cycle: " + " -> ".join(names + [names[0]]))
    summary = f"{len(chosen)} crate(s), {total_files} files, {total_edges} file imports"
    if bad:
        print(f"import_cycles: {bad} cycle(s) in {summary}")
        return 1
    print(f"import_cycles: no cycle in {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
