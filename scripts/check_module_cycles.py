#!/usr/bin/env python3
"""Module-level import cycles in a Rust crate's src/.

Nodes: top-level modules (src/x.rs or src/x/), and additionally the submodules of the
directories given with --split (default: every directory of src/), named "env::gridworld". A file's
dependencies are every `crate::a::b` path it mentions (in `use` items, incl. nested
`use crate::{a, b::c}` groups, and inline paths), plus `super::` / `self::` paths inside
split directories. Comments and string literals are stripped first. Reports every
strongly connected component with more than one node, and self-loops are ignored.
"""
import os, re, sys, argparse
from collections import defaultdict

ap = argparse.ArgumentParser()
ap.add_argument("src")
ap.add_argument("--split", action="append", default=None)
ap.add_argument("--edges", action="store_true")
args = ap.parse_args()
SRC = os.path.abspath(args.src)
SPLIT = set(args.split or [d for d in os.listdir(SRC) if os.path.isdir(os.path.join(SRC, d))])

def strip(text):
    # remove block comments, line comments, strings, char literals (roughly)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i); i = n if j < 0 else j; continue
        if c == 'r' and re.match(r'r#*"', text[i:]):
            m = re.match(r'r(#*)"', text[i:]); hashes = m.group(1)
            end = text.find('"' + hashes, i + len(m.group(0)))
            i = n if end < 0 else end + 1 + len(hashes); out.append('""'); continue
        if c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == '\\' else 1
            i = j + 1; out.append('""'); continue
        if c == "'" and re.match(r"'(\\.|[^\\'])'", text[i:]):
            m = re.match(r"'(\\.|[^\\'])'", text[i:]); i += len(m.group(0)); continue
        out.append(c); i += 1
    return "".join(out)

def node_of_file(path):
    rel = os.path.relpath(path, SRC)[:-3].split(os.sep)  # drop .rs
    if rel[-1] == "mod":
        rel = rel[:-1]
    if rel in (["lib"], ["main"]):
        return None, rel
    top = rel[0]
    if top in SPLIT and len(rel) >= 2:
        return f"{top}::{rel[1]}", rel
    return top, rel

def node_of_path(segs):
    """segs: absolute module path segments from crate root."""
    if not segs:
        return None
    top = segs[0]
    if top in SPLIT and len(segs) >= 2 and submods.get(top) and segs[1] in submods[top]:
        return f"{top}::{segs[1]}"
    return top if top in tops else None

tops = set()
submods = defaultdict(set)
files = []
for root, _, fs in os.walk(SRC):
    for f in fs:
        if f.endswith(".rs"):
            p = os.path.join(root, f); files.append(p)
            rel = os.path.relpath(p, SRC)[:-3].split(os.sep)
            if rel[-1] == "mod": rel = rel[:-1]
            if rel and rel[0] not in ("lib", "main"):
                tops.add(rel[0])
                if len(rel) >= 2: submods[rel[0]].add(rel[1])

def expand_use(body):
    """Expand a `use` tree (text after `use`) into lists of segments."""
    body = re.sub(r"\s+", "", body)
    res = []
    def rec(prefix, s):
        # split s at top-level commas
        parts, depth, cur = [], 0, ""
        for ch in s:
            if ch == "{": depth += 1
            if ch == "}": depth -= 1
            if ch == "," and depth == 0:
                parts.append(cur); cur = ""
            else:
                cur += ch
        if cur: parts.append(cur)
        for part in parts:
            if "{" in part:
                head, rest = part.split("{", 1)
                rest = rest[: rest.rfind("}")]
                hsegs = [x for x in head.split("::") if x]
                rec(prefix + hsegs, rest)
            else:
                segs = [x for x in part.split("::") if x]
                if segs:
                    segs[-1] = segs[-1].split("as")[0] if re.search(r"\bas\b", part) else segs[-1]
                res.append(prefix + segs)
    rec([], body)
    return res

edges = defaultdict(lambda: defaultdict(list))  # a -> b -> [evidence]
for p in sorted(files):
    me, rel = node_of_file(p)
    if me is None:
        continue
    text = strip(open(p, encoding="utf-8").read())
    # module path of this file, for super:: resolution
    here = rel[:]
    # inline `mod name { ... }` blocks (test modules): paths inside resolve one level deeper
    inline = []
    for m in re.finditer(r"\bmod\s+(\w+)\s*\{", text):
        depth, j = 0, m.end() - 1
        while j < len(text):
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            if depth == 0: break
            j += 1
        inline.append((m.start(), j, m.group(1)))
    def base_at(pos):
        extra = [name for (a, b, name) in inline if a <= pos <= b]
        return here + extra
    paths = []
    for m in re.finditer(r"\bmod\s+(\w+)\s*;", text):
        paths.append(([m.group(1)], m.start()))
    for m in re.finditer(r"\buse\s+([^;]+);", text):
        for segs in expand_use(m.group(1)):
            paths.append((segs, m.start()))
    for m in re.finditer(r"(?<![\w:])((?:crate|super|self|\w+)(?:::\w+)+)", text):
        paths.append((m.group(1).split("::"), m.start()))
    for segs, pos in paths:
        if not segs: continue
        if segs[0] == "crate":
            absolute = segs[1:]
        elif segs[0] in ("super", "self"):
            base = base_at(pos)
            # in a mod.rs or x.rs, `self` is the module itself; super is parent
            k = 0
            while k < len(segs) and segs[k] in ("super", "self"):
                if segs[k] == "super": base = base[:-1]
                k += 1
            absolute = base + segs[k:]
        elif rel[-1:] != [] and segs[0] in submods.get(rel[0], ()) and len(rel) == 1:
            absolute = rel + segs  # a mod.rs naming its own child module
        else:
            continue
        target = node_of_path(absolute)
        if target and target != me and not (me.startswith(target + "::")):
            line = text.count("\n", 0, pos) + 1
            ev = f"{os.path.relpath(p, SRC)}:{line} {'::'.join(segs)}"
            if ev not in edges[me][target]:
                edges[me][target].append(ev)

def sccs_of(edges):
    nodes = sorted(set(edges) | {b for a in edges for b in edges[a]})
    index, low, on, st, out, cnt = {}, {}, set(), [], [], [0]
    def strong(v):
        index[v] = low[v] = cnt[0]; cnt[0] += 1; st.append(v); on.add(v)
        for w in sorted(edges.get(v, {})):
            if w not in index:
                strong(w); low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = st.pop(); on.discard(w); comp.append(w)
                if w == v: break
            out.append(sorted(comp))
    for v in nodes:
        if v not in index: strong(v)
    return nodes, [c for c in out if len(c) > 1]

def report(title, edges):
    nodes, cyc = sccs_of(edges)
    print(f"== {title}: {len(nodes)} modules, {sum(len(b) for b in edges.values())} edges")
    if not cyc:
        print("no cycles")
    for c in cyc:
        print("CYCLE among:", ", ".join(c))
        for a in c:
            for b in sorted(edges[a]):
                if b in c:
                    ev = edges[a][b]
                    print(f"  {a} -> {b}: " + "; ".join(ev[:3]) + (f" (+{len(ev) - 3} more)" if len(ev) > 3 else ""))
    if args.edges:
        for a in sorted(edges):
            print("  ", a, "->", ", ".join(sorted(edges[a])))
    return len(cyc)

# A: top-level modules (a split directory's submodules collapse into it).
top_edges = defaultdict(lambda: defaultdict(list))
for a in edges:
    for b in edges[a]:
        ta, tb = a.split("::")[0], b.split("::")[0]
        if ta != tb:
            top_edges[ta][tb].extend(edges[a][b])
n = report("top-level modules", top_edges)
# B: submodules of the split directories as their own nodes (a child's use of its parent,
# e.g. super::Env, is not counted: the parent mod.rs re-exports its children).
n += report(f"with the submodules of {', '.join(sorted(SPLIT))} split out", edges)
print(f"{len(files)} files scanned")
sys.exit(1 if n else 0)
