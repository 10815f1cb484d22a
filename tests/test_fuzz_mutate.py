"""The fuzz tier's mutator (tests/fuzz/mutate.py) is deterministic and reaches past the
parsers: the same seed gives the same mutants, and most structured mutants of a YAML,
JSON lines or CSV file still parse, so the checks behind the parser are what they test."""

import csv
import io
import json
import random
from pathlib import Path

import yaml

from fuzz.commands import Target, cases
from fuzz.mutate import fault_spec, mutate, structured

ROOT = Path(__file__).resolve().parents[1]
CONFIG = (ROOT / "config" / "deco.yaml").read_bytes()
JSONL = b'{"id": 0, "intrinsics": {"fx": 768.0, "width": 640}, "pose": [1.0, 2.0]}\n{"id": 1, "stamp_ns": 5}\n'
CSV = b"stamp_ns,qx,qy,qz,qw\n0,0,0,0,1\n5000000,0,0,0,1\n"


def test_the_same_seed_gives_the_same_mutants(tmp_path):
    (tmp_path / "c.yaml").write_bytes(CONFIG)
    target = Target("config", "config show", "c.yaml", "yaml", ("config", "show"))
    first, again, other = (cases(target, tmp_path, seed, 30) for seed in (1, 1, 2))
    assert [(c.what, c.data) for c in first] == [(c.what, c.data) for c in again]
    assert [c.data for c in first] != [c.data for c in other]
    assert len({c.data for c in first}) > 20, "mutants repeat"


def test_structured_mutants_still_parse_and_differ():
    rng = random.Random(5)
    parsers = {"yaml": (CONFIG, lambda b: yaml.safe_load(b.decode())),
               "jsonl": (JSONL, lambda b: [json.loads(ln) for ln in b.decode().splitlines() if ln.strip()]),
               "csv": (CSV, lambda b: list(csv.reader(io.StringIO(b.decode()))))}
    for fmt, (original, parse) in parsers.items():
        for _ in range(50):
            data, what = structured(rng, original, fmt)
            assert data != original or "deleted" in what, (fmt, what)
            parse(data)  # raises if the mutant is not the format any more


def test_byte_mutants_and_fault_specs_cover_their_kinds():
    rng = random.Random(9)
    whats = {mutate(rng, b"\x00\x01binary" * 100, "binary")[1].split()[-1] for _ in range(200)}
    assert {"bytes", "flips", "zero", "repeat", "latin1"} & whats and len(whats) > 5, whats
    specs = [fault_spec(rng, {"image-burst": {"rate": 5.0}})[0].decode() for _ in range(200)]
    assert any(s.startswith("image-burst@") for s in specs) and any("bogus" in s for s in specs)
    assert any(s.startswith("no-such-fault") for s in specs)
