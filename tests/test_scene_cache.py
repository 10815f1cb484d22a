"""The content-keyed build cache: builders of one path take turns, the second uses the
first's result, and a finished folder (which another process may be reading) is never
rebuilt or replaced."""

import threading
import time

from deco_tools.scene_cache import cached_build


def test_concurrent_builders_build_once_and_never_replace_a_finished_folder(tmp_path):
    path = tmp_path / "scene-abc"
    calls = []

    def build(folder):
        calls.append(folder)
        folder.mkdir()
        time.sleep(0.3)  # the second builder arrives meanwhile
        (folder / "data.txt").write_text(f"built by {len(calls)}")

    results = []
    threads = [threading.Thread(target=lambda: results.append(cached_build(path, build))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert results == [path, path] and len(calls) == 1
    inode = (path / "data.txt").stat().st_ino

    def must_not_run(folder):
        raise AssertionError("a finished folder was rebuilt")

    assert cached_build(path, must_not_run) == path
    assert (path / "data.txt").stat().st_ino == inode and (path / "data.txt").read_text() == "built by 1"
    assert not list(tmp_path.glob("scene-abc.tmp*"))


def test_an_interrupted_build_never_looks_finished(tmp_path):
    path = tmp_path / "scene-x"

    def crash(folder):
        folder.mkdir()
        (folder / "half.txt").write_text("half")
        raise KeyboardInterrupt

    try:
        cached_build(path, crash)
    except KeyboardInterrupt:
        pass
    assert not path.exists()
    assert cached_build(path, lambda f: (f.mkdir(), (f / "ok.txt").write_text("ok"))) == path
    assert (path / "ok.txt").read_text() == "ok" and (path / ".complete").exists()
