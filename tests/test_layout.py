"""The one-way dependency rule of docs/design.md, checked on the source:
``trackforce`` -> ``ingest``, ``estimator``, ``viz`` -> ``schemas``; no
``estimator`` module opens a file or imports ingest, viz or trackforce; ``viz``
computes no estimate (imports none of the estimator's chain)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: what each package may not import (its own floor and below are fine)
FORBIDDEN = {
    "schemas": ("ingest", "estimator", "viz", "trackforce", "samples"),
    "ingest": ("estimator", "viz", "trackforce", "samples"),
    "estimator": ("ingest", "viz", "trackforce", "samples"),
    "viz": (
        "ingest",
        "trackforce",
        "samples",
        # the estimate's chain: viz draws what a stage computed, never computes it
        "estimator.batch",
        "estimator.streaming",
        "estimator.calibration",
        "estimator.inputs",
        "estimator.models",
        "estimator.profile",
        "estimator.gridding",
        "estimator.linear",
        "estimator.reference",
    ),
}
#: modules that read or write files: none of them in estimator
FILE_IO_MODULES = (
    "pathlib",
    "os",
    "io",
    "shutil",
    "tempfile",
    "glob",
    "tomllib",
    "pickle",
    "schemas.atomic",
    "pyarrow.parquet",
    "pyarrow.csv",
    "pyarrow.json",
    "pyarrow.dataset",
    "pyarrow.feather",
)
FILE_IO_CALLS = {
    "open",
    "read_text",
    "write_text",
    "read_bytes",
    "write_bytes",
    "load",
    "save",
    "loadtxt",
    "savetxt",
}


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _imports(tree: ast.AST) -> list[tuple[str, list[str]]]:
    """(module, names imported from it) of every import statement, nested ones included."""
    out: list[tuple[str, list[str]]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [a.name for a in node.names]
            out.append((node.module, names))
            out += [(f"{node.module}.{n}", []) for n in names]  # `from estimator import batch`
    return out


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_dependencies_flow_one_way(package: str) -> None:
    bad = []
    for path in _modules(package):
        for module, _ in _imports(ast.parse(path.read_text(), str(path))):
            bad += [
                f"{path.relative_to(ROOT)} imports {module}" for p in FORBIDDEN[package] if _under(module, p)
            ]
    assert not bad, "\n".join(bad)


def test_estimator_opens_no_file() -> None:
    bad = []
    for path in _modules("estimator"):
        tree = ast.parse(path.read_text(), str(path))
        for module, names in _imports(tree):
            if any(_under(module, m) for m in FILE_IO_MODULES):
                bad.append(f"{path.relative_to(ROOT)} imports {module}")
            bad += [
                f"{path.relative_to(ROOT)} imports {module}.{n}"
                for n in names
                if n.startswith(("load_", "read_", "write_"))
            ]
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                if name in FILE_IO_CALLS:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} calls {name}()")
    assert not bad, "\n".join(bad)


def test_the_rule_check_catches_a_breach(tmp_path: Path) -> None:
    """The checks above see an import of a forbidden floor and a file opened,
    nested in a function too (a check that cannot fail promises nothing)."""
    src = "def f():\n    from ingest.run_reader import load_run\n    return open('x').read()\n"
    tree = ast.parse(src)
    modules = [m for m, _ in _imports(tree)]
    assert any(_under(m, "ingest") for m in modules)
    calls = [n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)]
    assert "open" in calls
