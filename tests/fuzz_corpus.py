"""A seeded fuzz corpus of scenario files: hostile but realistic mutations of the shipped scenes.

``corpus(n, seed)`` returns n ``Case``s (name, file text): the issue-20 findings first (fixed
cases: huge sizes and counts, deep nesting, overflowing numbers, merge keys, ...), then seeded
random mutations of scenarios/*.yaml: a leaf set to an extreme or wrongly typed value, a key
deleted, renamed or added, a list item duplicated, the text cut or garbled. The same (n, seed)
gives the same files. Used by tests/test_fuzz.py (a fast subset) and scripts/fuzz.py (all).
"""

from __future__ import annotations

import copy
import random
from dataclasses import dataclass
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted((ROOT / "scenarios").glob("*.yaml"))
EXTREMES = (0, -1, 1, 2, 1e-300, 1e-7, 1e7, 1e12, 1e308, -1e308, 10**400, float("nan"),
            float("inf"), -float("inf"), 2.5, 10**6, "text", "", None, [], {}, True, [1, 2])


@dataclass(frozen=True)
class Case:
    name: str
    text: str


def _dump(data) -> str:
    return yaml.safe_dump(data, sort_keys=False, width=100)


def _load(path: Path) -> dict:
    return yaml.safe_load(path.read_text(encoding="utf-8"))


def _set(data, path: tuple, value):
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _leaves(node, path=()):
    """Every (path, value) of a leaf (scalar, or a list of numbers) under node."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(node, list) and node and not all(isinstance(x, (int, float)) for x in node):
        for i, v in enumerate(node):
            yield from _leaves(v, path + (i,))
    else:
        yield path, node


def _sphere(i: int) -> dict:
    return {"center": [float(10 * (i % 100)), float(10 * (i // 100)), 500.0], "radius": 1.0}


def fixed_cases() -> list[Case]:
    """The findings of issue 20 and later sessions, each as one file."""
    three = _load(ROOT / "scenarios" / "paper_three_spheres.yaml")
    out: list[Case] = []

    def case(label, **changes):
        d = copy.deepcopy(three)
        for dotted, value in changes.items():
            _set(d, tuple(int(k) if k.isdigit() else k for k in dotted.split("__")), value)
        out.append(Case(label, _dump(d)))

    case("noise_50_50", camera__noise={"std_px": 50, "clip_px": 50})
    # session 4: valid files whose job must fail cleanly (a noisy outline with s3 < 0)
    case("noise_500_1000", camera__noise={"std_px": 500, "clip_px": 1000})
    case("radius_1e-12", target__spheres__0__radius=1e-12)
    case("focal_1e-3", camera__K=[[1e-3, 0, 400], [0, 1e-3, 300], [0, 0, 1]])
    case("collocation_1e6", planner__collocation=1000000)
    case("dense_1e8", planner__dense_samples=100000000)
    case("dense_2", planner__dense_samples=2)
    case("degree_1000", planner__degree={"rotation": 1000, "translation": 1000})
    case("degree_1_1", planner__degree={"rotation": 1, "translation": 1})
    case("dt_1e-7", control={"dt": 1e-7})
    case("regulation_1e12", control={"regulation_time": 1e12})
    case("frames_1e8", control={"desired_frames": 100000000})
    case("lambda1_1e308", control={"lambda1": 1e308})
    case("rendered_1e5", camera__image_size=[100000, 100000],
         estimation={"measurement": "rendered"})
    case("rotvec_1e308", poses__desired__rotvec=[1e308, 0, 0])
    case("center_-1e308", target__spheres__0__center=[-10, -1e308, 20])
    case("int_10_400", planner__collocation=10**400)
    case("name_newline", name="two\nlines")
    case("enum_200kb", planner__solver="x" * 200_000)
    case("obstacles_1000", obstacles=[{"sphere": {"center": [1000.0 + 10 * i, 0, 0],
                                                  "radius": 1.0}} for i in range(1000)])
    d = copy.deepcopy(three)
    d["target"]["spheres"] = [_sphere(i) for i in range(10_000)]
    out.append(Case("spheres_10000", _dump(d)))
    d = copy.deepcopy(three)
    d["target"]["points"] = [[float(i % 100), float(i // 100), 500.0] for i in range(10_000)]
    out.append(Case("points_10000", _dump(d)))
    out.append(Case("nested_list_1000", "planner: " + "[" * 1000 + "]" * 1000 + "\n"))
    out.append(Case("nested_map_3000", "".join(" " * i + "k:\n" for i in range(3000))))
    text = (ROOT / "scenarios" / "paper_three_spheres.yaml").read_text(encoding="utf-8")
    merged = text.replace("    - {center: [-10, 2, 20], radius: 2}",
                          "    - &s0 {center: [-10, 2, 20], radius: 2}").replace(
        "    - {center: [5, 5, 20], radius: 2}", "    - {<<: *s0, center: [5, 5, 20]}")
    out.append(Case("merge_key", merged))
    out.append(Case("int_5000_digits", text + "\nseed: 1" + "0" * 5000 + "\n"))
    out.append(Case("empty", ""))
    out.append(Case("binary", "\x00\x01\x02garbage\xff"))
    return out


def _mutate(rng: random.Random, base: dict, text: str) -> tuple[str, str]:
    """(kind, new text) of one random mutation."""
    kind = rng.choice(("extreme", "extreme", "extreme", "delete", "unknown", "duplicate",
                       "truncate", "garble", "scale"))
    d = copy.deepcopy(base)
    leaves = list(_leaves(d))
    path, value = rng.choice(leaves)
    if kind == "extreme":
        _set(d, path, copy.deepcopy(rng.choice(EXTREMES)))
    elif kind == "scale":
        factor = rng.choice((1e-6, 1e-3, -1, 10, 1e3, 1e6))
        new = ([v * factor for v in value] if isinstance(value, list) and value else
               value * factor if isinstance(value, (int, float)) and not isinstance(value, bool)
               else value)
        _set(d, path, new)
    elif kind == "delete":
        _set(d, path, None) if rng.random() < 0.3 else _delete(d, path)
    elif kind == "unknown":
        parent = _parent(d, path)
        if isinstance(parent, dict):
            parent[rng.choice(("colocation", "seed_", "Noise", "extra"))] = 1
    elif kind == "duplicate":
        lists = [(p, v) for p, v in _leaves_lists(d)]
        if lists:
            p, v = rng.choice(lists)
            v.append(copy.deepcopy(v[0]))
    if kind == "truncate":
        return kind, text[: rng.randrange(len(text))]
    if kind == "garble":
        i = rng.randrange(len(text))
        junk = rng.choice(("\t", ": :", "[", "]", "{", "\x00", "&a", "*a", "!!python/object:os.system",
                           "- ", "\n  ", "'", '"', "%", "@"))
        return kind, text[:i] + junk + text[i:]
    return kind, _dump(d)


def _delete(d, path):
    parent = _parent(d, path)
    if isinstance(parent, dict):
        parent.pop(path[-1], None)
    elif isinstance(parent, list) and parent:
        parent.pop(path[-1])


def _parent(d, path):
    node = d
    for key in path[:-1]:
        node = node[key]
    return node


def _leaves_lists(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves_lists(v, path + (k,))
    elif isinstance(node, list):
        if node and all(isinstance(x, dict) or isinstance(x, list) for x in node):
            yield path, node
        for i, v in enumerate(node):
            if isinstance(v, (dict, list)):
                yield from _leaves_lists(v, path + (i,))


def corpus(n: int = 320, seed: int = 20) -> list[Case]:
    """n cases: the fixed findings, then seeded random mutations of the shipped scenes."""
    out = fixed_cases()
    rng = random.Random(seed)
    bases = [(p.stem, _load(p), p.read_text(encoding="utf-8")) for p in SCENES]
    k = 0
    while len(out) < n:
        stem, base, text = bases[k % len(bases)]
        kind, new = _mutate(rng, base, text)
        out.append(Case(f"{k:03d}_{stem}_{kind}", new))
        k += 1
    return out[:n]
