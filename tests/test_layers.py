"""The package's dependency order, read from the source (imports inside functions included).

io, backend, errors, mesh, progress, plugins -> stage, scenes -> subject, hardware
-> render -> recon, meso, relight -> commands (the ``vhr`` command, the demo). A module
may import its own layer and those below, never above; peers of one layer (subject and
hardware; recon, meso and relight) do not import each other. No package binds a name
that is also one of its submodules (a function shadowing its module).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {
    "vhr": 0, "vhr.errors": 0, "vhr.progress": 0, "vhr.backend": 0, "vhr.io": 0, "vhr.mesh": 0,
    "vhr.plugins": 0,
    "vhr.stage": 1, "vhr.scenes": 1,
    "vhr.subject": 2, "vhr.hardware": 2,
    "vhr.render": 3,
    "vhr.recon": 4, "vhr.meso": 4, "vhr.relight": 4,
    "vhr.commands": 5, "vhr.cli": 5, "vhr.__main__": 5,
}
PEERS = {2, 4}  # layers whose packages must not import each other


def _sources():
    """(module name, path) of every module of the installed package, from the source tree
    (plugins/ and scenes/ install as vhr.plugins and vhr.scenes)."""
    roots = [(ROOT / "vhr", "vhr"), (ROOT / "plugins", "vhr.plugins"), (ROOT / "scenes", "vhr.scenes")]
    for base, name in roots:
        for p in sorted(base.rglob("*.py")):
            rel = p.relative_to(base).with_suffix("").parts
            mod = ".".join((name, *rel))
            yield mod.removesuffix(".__init__"), p


def _unit(mod: str) -> str:
    """The layer map's key for a module: its package under vhr (``vhr.render``) or itself."""
    parts = mod.split(".")
    for n in (2, 1):
        key = ".".join(parts[:n])
        if key in LAYERS:
            return key
    raise KeyError(mod)


def _imports(mod: str, path: Path):
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                names = [".".join(base + ([node.module] if node.module else []))]
            else:
                names = [node.module or ""]
        else:
            continue
        for name in names:
            if name == "vhr" or name.startswith("vhr."):
                yield node.lineno, name


def test_every_module_has_a_layer():
    missing = []
    for mod, _ in _sources():
        try:
            _unit(mod)
        except KeyError:
            missing.append(mod)
    assert not missing, f"modules outside the layer map: {missing}"


def test_imports_run_down_the_layers_only():
    bad = []
    for mod, path in _sources():
        me = _unit(mod)
        for line, target in _imports(mod, path):
            if target == "vhr":
                continue
            them = _unit(target)
            up = LAYERS[them] > LAYERS[me]
            peer = LAYERS[them] == LAYERS[me] and LAYERS[me] in PEERS and them != me
            if up or peer:
                bad.append(f"{path.relative_to(ROOT)}:{line} ({me}, layer {LAYERS[me]}) imports "
                           f"{target} ({them}, layer {LAYERS[them]}){' (a peer)' if peer else ''}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_the_checker_sees_imports_inside_functions(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from vhr.render import olat\n    import vhr.cli\n")
    assert [t for _, t in _imports("vhr.stage.m", p)] == ["vhr.render", "vhr.cli"]


def _bound_names(init: Path, package: str) -> set[str]:
    """Names a package's ``__init__`` binds to something other than its submodule of that
    name: imports, defs, classes, assignments and the keys of a lazy ``_LAZY`` table."""
    out: set[str] = set()
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.ImportFrom):
            own = (node.level == 1 and node.module is None) or (node.level == 0 and node.module == package)
            out |= {a.asname or a.name for a in node.names if not (own and (a.asname or a.name) == a.name)}
        elif isinstance(node, ast.Import):
            out |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                if isinstance(t, ast.Name):
                    out.add(t.id)
                    if t.id == "_LAZY" and isinstance(node.value, ast.Dict):
                        out |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
    return out


@pytest.mark.parametrize("init", sorted((ROOT / "vhr").rglob("__init__.py")), ids=lambda p: str(p.parent.name))
def test_no_name_shadows_a_submodule(init):
    subs = {p.stem for p in init.parent.glob("*.py") if p.stem != "__init__"}
    subs |= {p.name for p in init.parent.iterdir() if (p / "__init__.py").is_file()}
    package = ".".join(init.parent.relative_to(ROOT).parts)
    clash = sorted(_bound_names(init, package) & subs)
    assert not clash, f"{init.relative_to(ROOT)} binds names of its own submodules: {clash}"


def test_a_command_group_that_fails_to_import_is_an_error(monkeypatch):
    import vhr.cli

    monkeypatch.setattr(vhr.cli, "GROUPS", (*vhr.cli.GROUPS, "no_such_group"))
    with pytest.raises(ModuleNotFoundError, match="no_such_group"):
        vhr.cli.build_parser()


def test_every_command_group_is_in_the_parser():
    import vhr.cli
    from vhr.commands import GROUPS

    parser = vhr.cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(GROUPS) <= set(sub.choices), sorted(set(GROUPS) - set(sub.choices))
