"""The CLI fuzz tier's machinery: a workspace of valid inputs, the commands that read
each input kind, one worker process under resource limits that runs them in-process
(tests/fuzz/worker.py), and the rules every run is checked against.

Rules (docs/testing.md): exit 0, or exit 2 with one line on stderr naming the mutated
file; no traceback; every file the user had is unchanged (hashed before and after), and
a refused run (exit 2) leaves no new file; no process of the run left behind; the run
stays under the memory limit and the time limit (a worker killed by either is a
finding)."""

from __future__ import annotations

import hashlib
import json
import os
import random
import resource
import selectors
import shutil
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from fuzz.mutate import fault_spec, mutate

MEMORY_LIMIT_BYTES = 12 << 30
"""Address space of the worker and everything it starts: onnxruntime and rclpy reserve
a few GiB of it; a command that grows past this is killed or gets a MemoryError."""
HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Target:
    """A command reading an input kind: ``file`` is the path (in the workspace) that
    the cases mutate, ``fmt`` how (yaml, jsonl, csv or binary), ``argv`` the command
    line ({ws} the case's workspace, {out} a path that does not exist yet)."""

    kind: str
    command: str
    file: str | None
    fmt: str
    argv: tuple[str, ...]
    timeout_s: float = 120.0
    names: tuple[str, ...] = ()
    """What else a refusal may name for the input: the folder given on the command line
    for a folder-shaped input (a bag, a map database), {ws} the workspace."""

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.command.replace(' ', '-')}"


@dataclass(frozen=True)
class Case:
    target: Target
    index: int
    what: str
    data: bytes


@dataclass
class Outcome:
    case: Case
    rc: int | None
    stderr: str
    violations: list[str] = field(default_factory=list)

    def line(self) -> str:
        last = self.stderr.strip().splitlines()[-1:] or [""]
        return (f"{self.case.target.name} #{self.case.index} ({self.case.what}): rc {self.rc}: "
                f"{'; '.join(self.violations)} | {last[0][:300]}")


def cases(target: Target, template: Path, seed: int, count: int) -> list[Case]:
    """``count`` mutants of the target's file (a fault spec: of the --fault argument,
    {mutant} in argv), the same for the same seed."""
    rng = random.Random(f"{seed}:{target.name}")
    if target.fmt == "fault":
        from deco_ros.ground.faults import KINDS

        return [Case(target, i, *reversed(fault_spec(rng, KINDS))) for i in range(count)]
    original = (template / target.file).read_bytes()
    out = []
    for i in range(count):
        data, what = mutate(rng, original, target.fmt)
        out.append(Case(target, i, what, data))
    return out


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def snapshot(root: Path) -> dict[str, str]:
    """Every regular file under ``root`` (symlinks as their target's path, not followed)."""
    found = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            found[rel] = "->" + os.readlink(p)
        elif p.is_file():
            found[rel] = _digest(p)
    return found


def tagged_processes(tag: str, exclude: set[int]) -> list[str]:
    """Processes whose environment carries ``tag`` (the run's, inherited by what it starts)."""
    needle = f"DECO_FUZZ_TAG={tag}".encode()
    left = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) in exclude:
            continue
        try:
            if needle in (d / "environ").read_bytes().split(b"\0"):
                cmdline = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                if "multiprocessing.resource_tracker" in cmdline:
                    continue  # the interpreter's own helper (Dask starts it): it ends with the worker, as with `deco`
                left.append(f"{d.name} {cmdline[:120]}")
        except OSError:
            continue
    return left


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))
    os.setsid()


class Worker:
    """deco commands run in one child process (its imports paid once), restarted after
    a run kills it."""

    def __init__(self):
        self.tag = uuid.uuid4().hex
        self.proc = None

    def _start(self) -> None:
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        path = os.pathsep.join(filter(None, [os.environ.get("PYTHONPATH"), str(HERE.parent)]))
        env = dict(os.environ, DECO_FUZZ_TAG=self.tag, PYTHONPATH=path)
        self.proc = subprocess.Popen([sys.executable, str(HERE / "worker.py"), str(to_child_r), str(from_child_w)],
                                     pass_fds=(to_child_r, from_child_w), env=env, preexec_fn=_limit_memory,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_child_r)
        os.close(from_child_w)
        self.requests = os.fdopen(to_child_w, "w")
        self.answers = os.fdopen(from_child_r, "r")
        assert self.answers.readline().strip() == "{}", "the fuzz worker did not start"

    def run(self, argv: list[str], cwd: Path, out: Path, err: Path, timeout_s: float) -> tuple[int | None, str]:
        """(exit code, what went wrong outside the command: '' when nothing)."""
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.requests.write(json.dumps({"argv": argv, "cwd": str(cwd), "out": str(out), "err": str(err)}) + "\n")
        self.requests.flush()
        with selectors.DefaultSelector() as sel:
            sel.register(self.answers, selectors.EVENT_READ)
            ready = sel.select(timeout_s)
        if not ready:
            self.kill()
            return None, f"ran over {timeout_s:g} s"
        line = self.answers.readline()
        if not line:
            code = self.proc.wait()
            self.proc = None
            return None, f"the process died (signal {-code})" if code < 0 else f"the process exited {code} outside main"
        answer = json.loads(line)
        return answer["rc"], "traceback" if answer["escaped"] else ""

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self.proc = None

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.requests.close()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.kill()
        self.proc = None


def _names_input(line: str, case: Case, ws: Path) -> bool:
    if case.target.fmt == "fault":
        return "--fault" in line or case.data.decode() in line
    file = case.target.file
    names = (file, Path(file).name, str(ws / file), *(n.format(ws=ws) for n in case.target.names))
    return any(s in line for s in names)


def run_case(worker: Worker, case: Case, template: Path, work: Path) -> Outcome:
    """Lay out the workspace with the mutant in place, run, check the rules."""
    ws = work / f"{case.target.name}-{case.index}"
    if ws.exists():
        shutil.rmtree(ws)
    shutil.copytree(template, ws, symlinks=True)
    if case.target.fmt != "fault":
        target = ws / case.target.file
        if target.is_symlink():
            target.unlink()
        target.write_bytes(case.data)
    out = work / f"{ws.name}.out"
    err = work / f"{ws.name}.err"
    before = snapshot(ws)
    argv = [a.format(ws=ws, out=ws / "new-output", mutant=case.data.decode(errors="replace"))
            for a in case.target.argv]
    rc, problem = worker.run(argv, ws, out, err, case.target.timeout_s)
    stderr = err.read_text(errors="replace") if err.exists() else ""
    stdout = out.read_text(errors="replace") if out.exists() else ""
    outcome = Outcome(case, rc, stderr)
    v = outcome.violations
    if problem:
        v.append(problem)
    if "Traceback (most recent call last)" in stderr + stdout and "traceback" not in v:
        v.append("traceback")
    if rc not in (0, 2, None):
        v.append(f"exit {rc}")
    if rc == 2:
        lines = [ln for ln in stderr.splitlines() if ln.strip()]
        message = [ln for ln in lines if not ln.startswith(("usage:", " "))]
        if len(message) != 1:
            v.append(f"{len(message)} lines on stderr")
        if not any(_names_input(ln, case, ws) for ln in message):
            v.append("the message does not name the input")
    after = snapshot(ws)
    changed = sorted(k for k in before if after.get(k) != before[k])
    if changed:
        v.append(f"changed or removed: {changed[:5]}")
    if rc == 2:
        # a map database's reader lock (deco_core.mapdb.database_lock) is shared by design
        new = sorted(k for k in after if k not in before and not (k.endswith(".lock") and not (ws / k).stat().st_size))
        if new:
            v.append(f"left new files on refusal: {new[:5]}")
    deadline = time.monotonic() + 10.0
    exclude = {worker.proc.pid} if worker.proc is not None else set()
    while (left := tagged_processes(worker.tag, exclude)) and time.monotonic() < deadline:
        time.sleep(0.2)
    if left:
        v.append(f"processes left running: {left[:3]}")
        for entry in left:
            try:
                os.kill(int(entry.split()[0]), signal.SIGKILL)
            except ProcessLookupError:
                pass
    if not v:
        shutil.rmtree(ws)
    return outcome
