"""A seeded, deterministic mutator of input files: random bytes, truncations, bit
flips, spliced chunks, and for text formats (YAML, JSON lines, CSV) wrong types and
extreme numbers in a parsed value, so that most mutants still parse and reach the
checks behind the parser. ``mutate(rng, data, fmt)`` returns the new bytes and a
short description of what was done (the case's name in a failure)."""

from __future__ import annotations

import json
import random

import yaml

EXTREMES = [0, -1, 1e308, -1e308, 1e-308, 2**63, -(2**63), 2**31, float("nan"), float("inf"), float("-inf"),
            -9999.0, 1e9, 3.7]
WRONG_TYPES = [None, True, "", "x" * 10_000, "\u00e9\u6f22", [], [1, 2], {}, {"a": 1}, "1e999", "nan"]


def _pick_value(rng: random.Random):
    return rng.choice(EXTREMES if rng.random() < 0.6 else WRONG_TYPES)


def random_bytes(rng: random.Random, data: bytes) -> tuple[bytes, str]:
    n = rng.choice([0, 1, 64, 3000, len(data)])
    return rng.randbytes(n), f"{n} random bytes"


def truncate(rng: random.Random, data: bytes) -> tuple[bytes, str]:
    at = rng.randrange(0, max(len(data), 1))
    return data[:at], f"truncated at {at} of {len(data)}"


def bit_flips(rng: random.Random, data: bytes) -> tuple[bytes, str]:
    if not data:
        return b"\xff", "one byte for an empty file"
    out = bytearray(data)
    k = rng.choice([1, 4, 64])
    for _ in range(k):
        i = rng.randrange(len(out))
        out[i] ^= 1 << rng.randrange(8)
    return bytes(out), f"{k} bit flips"


def splice(rng: random.Random, data: bytes) -> tuple[bytes, str]:
    """A chunk zeroed, repeated or replaced by non-UTF-8 bytes."""
    if len(data) < 2:
        return data + b"\x80\xff", "non-UTF-8 bytes appended"
    i = rng.randrange(len(data) - 1)
    j = min(len(data), i + rng.choice([1, 16, 4096]))
    how = rng.choice(["zero", "repeat", "latin1"])
    chunk = {"zero": bytes(j - i), "repeat": data[i:j] * 3, "latin1": b"\xe9\xff\xfe" * ((j - i) // 3 + 1)}[how]
    return data[:i] + chunk + data[j:], f"bytes {i}:{j} {how}"


def _leaves(value, path=()):
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(value, list) and value:
        for i, v in enumerate(value):
            yield from _leaves(v, path + (i,))
    yield path


def _set(value, path, new):
    if not path:
        return new
    value[path[0]] = _set(value[path[0]], path[1:], new)
    return value


def _mutate_tree(rng: random.Random, tree) -> tuple[object, str]:
    paths = list(_leaves(tree))
    path = rng.choice(paths)
    how = rng.random()
    if how < 0.15 and path and isinstance(_parent(tree, path), dict):
        del _parent(tree, path)[path[-1]]
        return tree, f"{_name(path)} deleted"
    if how < 0.25 and path and isinstance(_parent(tree, path), dict):
        _parent(tree, path)[f"{path[-1]}e"] = 1  # a typo beside the key
        return tree, f"unknown key {_name(path)}e"
    new = _pick_value(rng)
    return _set(tree, path, new), f"{_name(path)} = {_short(new)}"


def _parent(tree, path):
    for k in path[:-1]:
        tree = tree[k]
    return tree


def _name(path) -> str:
    return ".".join(str(p) for p in path) or "<document>"


def _short(v) -> str:
    text = repr(v)
    return text if len(text) < 40 else text[:37] + "..."


def _dump_yaml(tree) -> bytes:
    return yaml.safe_dump(tree, allow_unicode=True, sort_keys=False).encode()


def _dump_json(tree) -> str:
    # NaN and Infinity as Python's json writes them: what a careless writer leaves
    return json.dumps(tree, allow_nan=True)


def structured(rng: random.Random, data: bytes, fmt: str) -> tuple[bytes, str]:
    """A value of the parsed file replaced by a wrong type or an extreme number (or a
    key deleted, or a typo added), written back in the same format."""
    text = data.decode("utf-8", "replace")
    if fmt == "yaml":
        tree = yaml.safe_load(text)
        if tree is None:
            tree = {}
        tree, what = _mutate_tree(rng, tree)
        return _dump_yaml(tree), what
    if fmt == "jsonl":
        lines = [ln for ln in text.splitlines() if ln.strip()]
        if not lines:
            return b"{}\n", "one empty object"
        k = rng.randrange(len(lines))
        how = rng.random()
        if how < 0.1:
            lines.insert(k, lines[k])
            return ("\n".join(lines) + "\n").encode(), f"line {k + 1} duplicated"
        if how < 0.2:
            del lines[k:]
            return ("\n".join(lines) + "\n").encode(), f"lines {k + 1}- deleted"
        tree, what = _mutate_tree(rng, json.loads(lines[k]))
        lines[k] = _dump_json(tree)
        return ("\n".join(lines) + "\n").encode(), f"line {k + 1}: {what}"
    if fmt == "csv":
        rows = [ln.split(",") for ln in text.splitlines()]
        r = rng.randrange(len(rows))
        c = rng.randrange(len(rows[r]))
        new = rng.choice(["nan", "inf", "-1e308", "", "x", "1e999", "9" * 40, "0x10", "-"])
        how = rng.random()
        if how < 0.15:
            rows[r] = rows[r][:c]
            what = f"row {r + 1} cut to {c} cells"
        elif how < 0.25 and r:
            rows.insert(r, rows[r])
            what = f"row {r + 1} duplicated"
        else:
            rows[r][c] = new
            what = f"row {r + 1} cell {c + 1} = {new!r}"
        return ("\n".join(",".join(row) for row in rows) + "\n").encode(), what
    raise ValueError(f"no structured mutation for {fmt!r}")


BYTE_MUTATORS = (random_bytes, truncate, bit_flips, splice)


def mutate(rng: random.Random, data: bytes, fmt: str) -> tuple[bytes, str]:
    """One mutant of ``data``; ``fmt`` yaml, jsonl or csv gets structured mutations
    half of the time, anything else (binary) byte-level ones only."""
    if fmt in ("yaml", "jsonl", "csv") and rng.random() < 0.5:
        try:
            return structured(rng, data, fmt)
        except (yaml.YAMLError, json.JSONDecodeError, UnicodeDecodeError, TypeError, KeyError):
            pass  # the original does not parse: mutate its bytes
    mutator = rng.choice(BYTE_MUTATORS)
    return mutator(rng, data)


SPEC_NUMBERS = ["0", "1", "-1", "1e9", "1e308", "-2e9", "1e10", "nan", "inf", "-inf", "0.5", "", "x", "1e-320"]


def fault_spec(rng: random.Random, kinds: dict[str, dict]) -> tuple[bytes, str]:
    """A `deco replay --fault` spec, KIND@SECONDS[:key=value,...], with extreme or
    malformed numbers, unknown keys or kinds, or parts missing."""
    kind = rng.choice(sorted(kinds) + ["no-such-fault", ""])
    keys = sorted(kinds.get(kind, {})) + ["bogus"]
    start = rng.choice(SPEC_NUMBERS)
    items = [f"{rng.choice(keys)}={rng.choice(SPEC_NUMBERS)}" for _ in range(rng.choice([0, 1, 2]))]
    spec = f"{kind}@{start}" if rng.random() < 0.9 else kind
    if items:
        spec += ":" + ",".join(items)
    return spec.encode(), f"--fault {spec}"
