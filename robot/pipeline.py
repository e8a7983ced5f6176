"""What dvc.yaml says about each stage, and whether it tells the truth about the code it runs.

dvc.yaml is the one list of every stage's params sections (:func:`stage_sections`, read by
``robot.tracking.stage_run``) and of its code deps. The code deps cannot be trusted by hand, so
:func:`missing_code_deps` derives what a stage really runs from its script's imports: every
``import``/``from ... import`` anywhere in the file (module level, inside functions, lazy
imports included), followed transitively through the project's own packages (``robot``,
``stages``, ``benchmarks``). A package's ``__init__.py`` counts only when it holds code beyond
a docstring and constants (imports, functions, classes). Dynamic imports (``importlib``) are
not seen: the project does not use them for its own code. Two kinds of import are not followed:

* ``if TYPE_CHECKING:`` blocks: they never run (the library names :class:`robot.params.Params` in
  annotations that way);
* the imports of the root params model (:data:`VALIDATION_ONLY`, ``robot/params.py``): every stage
  validates the whole tree with it, which only rejects; the file itself is a dep of the stage, the
  section modules it imports are not (a stage reads the sections of the modules it runs, which are
  followed as usual). docs/architecture.md, "Params".
"""

from __future__ import annotations

import ast
import re
from pathlib import Path
from typing import Any

import yaml

from robot.config import ParamsError, workdir_root

PROJECT_PACKAGES = ("robot", "stages", "benchmarks")
VALIDATION_ONLY = ("robot.params",)  # a dep itself, its imports not followed (the module docstring)
_SCRIPT = re.compile(r"python3?\s+(?:-m\s+)?(\S+\.py)")


def load_dvc_yaml(root: Path | None = None) -> dict[str, Any]:
    root = root or workdir_root()
    with open(root / "dvc.yaml") as f:
        return yaml.safe_load(f) or {}


def _base(stage: str) -> str:
    return stage.split("@", 1)[0]


def stage_sections(stage: str, root: Path | None = None) -> list[str]:
    """The params sections (dotted keys, e.g. ``sim.camera``) dvc.yaml declares for ``stage``.

    ``stage`` may be a DVC stage name with its matrix item (``train@hybrid``). A stage missing
    from dvc.yaml is an error: its run would hash no params and say nothing.
    """
    stages = load_dvc_yaml(root).get("stages") or {}
    name = _base(stage)
    if name not in stages:
        raise ParamsError(f"dvc.yaml: no stage {name!r} (stages: {', '.join(stages)})")
    out: list[str] = []
    for p in stages[name].get("params") or []:
        if isinstance(p, str):
            out.append(p)
        elif isinstance(p, dict):  # {params_file: [keys]}
            for keys in p.values():
                out.extend(keys or [])
    return out


def select_sections(params: dict[str, Any], sections: list[str], strict: bool = True) -> dict[str, Any]:
    """{dotted key: value} for each declared section; a key missing from params is an error
    (``strict``; DVC refuses to run such a stage anyway) or None (a partial params dict of a test)."""
    out: dict[str, Any] = {}
    for s in sections:
        node: Any = params
        for part in s.split("."):
            if not isinstance(node, dict) or part not in node:
                if strict:
                    raise ParamsError(f"params.yaml: no key {s!r} (declared in dvc.yaml)")
                node = None
                break
            node = node[part]
        out[s] = node
    return out


# --------------------------------------------------------------------------- import walking


def _module_file(module: str, root: Path) -> Path | None:
    parts = module.split(".")
    if parts[0] not in PROJECT_PACKAGES:
        return None
    base = root.joinpath(*parts)
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _has_code(tree: ast.Module) -> bool:
    for node in tree.body:
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue  # docstring
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Constant):
            continue  # __version__ = "..."
        if isinstance(node, ast.ImportFrom) and node.module == "__future__":
            continue
        return True
    return False


def _package_of(path: Path, root: Path) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _parse(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _imported_modules(path: Path, root: Path) -> set[str]:
    """Project modules a file imports anywhere in its body (absolute and relative imports)."""
    tree = _parse(path)
    pkg = _package_of(path, root)
    is_init = path.name == "__init__.py"
    mods: set[str] = set()
    for node in _run_nodes(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                mods.update(".".join(parts[: k + 1]) for k in range(len(parts)))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = pkg.split(".") if is_init else pkg.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            else:
                base = node.module or ""
            parts = base.split(".")
            mods.update(".".join(parts[: k + 1]) for k in range(len(parts)))
            mods.update(f"{base}.{a.name}" for a in node.names if a.name != "*")  # submodules
    return {m for m in mods if m.split(".")[0] in PROJECT_PACKAGES}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _run_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` outside ``if TYPE_CHECKING:`` bodies (their ``else`` runs)."""
    out: list[ast.AST] = []
    todo: list[ast.AST] = [tree]
    while todo:
        node = todo.pop()
        out.append(node)
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))
    return out


def code_files(script: str | Path, root: Path | None = None) -> set[str]:
    """Every project source file (relative posix paths) that running ``script`` can import."""
    root = (root or workdir_root()).resolve()
    start = (root / script).resolve()
    seen: set[Path] = set()
    todo = [start]
    needed: set[str] = {start.relative_to(root).as_posix()}
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        if _package_of(f, root) in VALIDATION_ONLY:
            continue
        for m in _imported_modules(f, root):
            p = _module_file(m, root)
            if p is None or p in seen:
                continue
            todo.append(p)
            if p.name != "__init__.py" or _has_code(_parse(p)):
                needed.add(p.relative_to(root).as_posix())
    return needed


def _covered(path: str, deps: list[str]) -> bool:
    return any(path == d or path.startswith(d.rstrip("/") + "/") for d in deps)


def stage_scripts(stage: dict[str, Any]) -> list[str]:
    cmds = stage.get("cmd") or []
    cmds = [cmds] if isinstance(cmds, str) else cmds
    return [m.group(1) for c in cmds for m in _SCRIPT.finditer(c)]


def missing_code_deps(root: Path | None = None) -> dict[str, list[str]]:
    """{stage: [project files its script imports but its deps do not cover]} (empty: truthful)."""
    root = root or workdir_root()
    out: dict[str, list[str]] = {}
    for name, st in (load_dvc_yaml(root).get("stages") or {}).items():
        deps = [d for d in (st.get("deps") or []) if isinstance(d, str)]
        scripts = stage_scripts(st)
        if not scripts:
            out[name] = ["<no `python <script>.py` in cmd: cannot derive its code>"]
            continue
        files = set().union(*(code_files(s, root) for s in scripts))
        miss = sorted(f for f in files if not _covered(f, deps))
        if miss:
            out[name] = miss
    return out
