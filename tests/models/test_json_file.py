"""``models.json_file.write_json``: the one atomic JSON writer, and that it is the only one."""

from __future__ import annotations

import ast
import json
import threading
from pathlib import Path

import pytest

from riskgame.models.json_file import write_json

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("models", "solvers", "planner", "sumo_scenarios", "experiments", "service", "benchmarks")
# os.replace outside the writer: netconvert's .net.xml output (not JSON) moved into the net cache
OTHER_REPLACERS = {"sumo_scenarios/netbuild.py"}


def test_writes_the_json_with_a_newline_and_the_options(tmp_path):
    obj = {"b": 1, "a": [1.5, None, "x"]}
    path = write_json(tmp_path / "sub" / "f.json", obj)  # the folder is created
    assert path == tmp_path / "sub" / "f.json"
    assert path.read_text() == json.dumps(obj) + "\n"
    write_json(path, obj, indent=2, sort_keys=True)
    assert path.read_text() == '{\n  "a": [\n    1.5,\n    null,\n    "x"\n  ],\n  "b": 1\n}\n'
    assert json.loads(path.read_text()) == obj


def test_replaces_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "f.json"
    write_json(path, {"v": 1})
    write_json(str(path), {"v": 2})
    assert json.loads(path.read_text()) == {"v": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json"]


@pytest.mark.parametrize("bad, kw, error", [({"v": object()}, {}, TypeError),
                                            ({"v": float("nan")}, {"allow_nan": False}, ValueError)])
def test_an_object_json_cannot_write_leaves_the_old_file(tmp_path, bad, kw, error):
    path = tmp_path / "f.json"
    write_json(path, {"v": 1})
    with pytest.raises(error):
        write_json(path, bad, **kw)
    assert json.loads(path.read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json"]


def test_concurrent_writers_never_leave_a_torn_file(tmp_path):
    path = tmp_path / "f.json"
    big = {f"k{i}": list(range(200)) for i in range(50)}  # large enough that a write is not one syscall's luck
    errors: list[BaseException] = []

    def writer(tag: int) -> None:
        try:
            for _ in range(20):
                write_json(path, {**big, "tag": tag})
                json.loads(path.read_text())  # a reader sees a whole file, whichever won
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(t,)) for t in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert json.loads(path.read_text())["tag"] in range(4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json"]


def _moves_a_file(node: ast.AST) -> bool:
    """``os.replace(a, b)``, ``os.rename(a, b)``, ``tempfile.mkstemp(...)`` or ``Path.replace(b)`` /
    ``Path.rename(b)`` (one positional argument, no keywords: not ``str.replace(a, b)`` nor
    ``dataclasses.replace(obj, **changes)``)."""
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
        return False
    attr, owner = node.func.attr, ast.unparse(node.func.value)
    if attr in ("replace", "rename") and owner == "os" or attr == "mkstemp":
        return True
    return attr in ("replace", "rename") and len(node.args) == 1 and not node.keywords


def test_it_is_the_only_atomic_writer():
    """No other module of the project moves a file into place (the issue: "the JSON writer exists once")."""
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel == "models/json_file.py" or rel in OTHER_REPLACERS:
                continue
            found += [f"{rel}:{node.lineno} {ast.unparse(node)}"
                      for node in ast.walk(ast.parse(path.read_text(), filename=rel)) if _moves_a_file(node)]
    assert not found, "\n".join(found)


def test_the_check_above_finds_the_old_writers():
    """The negative case: the three writers this one replaced are found."""
    old = ("tmp.replace(path)", "os.replace(tmp, path)", "tempfile.mkstemp(dir=path.parent, suffix='.tmp')")
    assert all(_moves_a_file(ast.parse(code).body[0].value) for code in old)
    assert not any(_moves_a_file(ast.parse(code).body[0].value)
                   for code in ("s.replace('%', '%%')", "dataclasses.replace(c, slack=slack)", "replace(p, **v)"))
