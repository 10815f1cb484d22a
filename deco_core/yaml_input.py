"""Reading a YAML input file (a localizer config, a node parameter file, a scene's
scene.yaml): every way the file can be unusable is one line ``FILE[:LINE]: what``,
raised as the caller's error class, so a command prints it and exits 2."""

from __future__ import annotations

from pathlib import Path

import yaml


def one_line(text: str) -> str:
    return " ".join(str(text).split())


def read_yaml(path: str | Path, what: str, error: type[ValueError] = ValueError) -> object:
    """The document of the YAML file ``path`` (``what`` names its kind in messages:
    "config file", "parameter file"); an empty file is None."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: {what} is a directory")
    if not path.is_file():
        raise error(f"{path}: {what} does not exist")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: {what} is not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise error(f"{path}: {what} cannot be read: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        column = f" (column {mark.column + 1})" if mark is not None else ""
        problem = getattr(exc, "problem", None) or getattr(exc, "reason", None) or str(exc)
        raise error(f"{path}{where}: {what} is not valid YAML{column}: {one_line(problem)}") from None
    except RecursionError:
        raise error(f"{path}: {what} nests too deeply to be read") from None


def key_line(path: str | Path, keys: tuple[str, ...]) -> int | None:
    """The 1-based line of the mapping key ``keys`` (a path of nested keys) in the YAML
    file ``path``, None when it is not there; the file is known to parse."""
    try:
        node = yaml.compose(Path(path).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError):
        return None
    line = None
    for key in keys:
        if not isinstance(node, yaml.MappingNode):
            return line
        for k, v in node.value:
            if isinstance(k, yaml.ScalarNode) and k.value == str(key):
                line, node = k.start_mark.line + 1, v
                break
        else:
            return line
    return line
