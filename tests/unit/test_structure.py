"""The house's shape: few flat modules, no god classes, every package placed in the layers contract.

Why: a newcomer finds a concept in one hop from the top-level layout only while the flat modules
stay few and every package is named in the stack that ``lint-imports`` checks; and a class of a
thousand lines or a function of two hundred is read once and then edited blind. The limits are
counted from the ``def``/``class`` line to the last line (decorators left out, docstring in); a
numba-compiled kernel may be longer (one loop the compiler sees whole is what makes it fast).
"""

from __future__ import annotations

import ast
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("daqctl", "api")

MAX_FLAT_MODULES = 6
MAX_CLASS_LINES = 400
MAX_FUNCTION_LINES = 80
MAX_KERNEL_LINES = 120


@dataclass(frozen=True)
class Oversized:
    where: str
    lines: int
    limit: int

    def __str__(self) -> str:
        return f"{self.where}: {self.lines} lines (limit {self.limit})"


def _is_kernel(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """A numba-compiled function: decorated with ``njit``/``jit`` (called or not, any module path)."""
    for decorator in node.decorator_list:
        target = decorator.func if isinstance(decorator, ast.Call) else decorator
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
        if name in ("njit", "jit"):
            return True
    return False


def oversized(source: str, path: str) -> list[Oversized]:
    """Every class, function and method in ``source`` longer than its limit, nested ones included."""
    found: list[Oversized] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef):
                lines = (child.end_lineno or child.lineno) - child.lineno + 1
                if lines > MAX_CLASS_LINES:
                    found.append(Oversized(f"{path}:{prefix}{child.name}", lines, MAX_CLASS_LINES))
                visit(child, f"{prefix}{child.name}.")
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = (child.end_lineno or child.lineno) - child.lineno + 1
                limit = MAX_KERNEL_LINES if _is_kernel(child) else MAX_FUNCTION_LINES
                if lines > limit:
                    found.append(Oversized(f"{path}:{prefix}{child.name}", lines, limit))
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return found


def _sources() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (ROOT / package).rglob("*.py") if "__pycache__" not in p.parts)


def test_no_class_or_function_is_over_its_limit() -> None:
    found = [o for p in _sources() for o in oversized(p.read_text(encoding="utf-8"), str(p.relative_to(ROOT)))]
    assert not found, "split by responsibility:\n" + "\n".join(map(str, found))


def test_the_size_check_sees_a_long_class_a_long_method_and_a_long_kernel() -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    method_body = "\n".join(f"        x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    source = (
        "import numba\n"
        f"def long_function():\n{body}\n"
        f"@numba.njit(cache=True)\ndef kernel():\n{body}\n"
        "class Big:\n" + "".join(f"    def m{j}(self):\n{method_body}\n" for j in range(5))
    )
    found = {o.where.split(":", 1)[1]: o for o in oversized(source, "x.py")}
    assert set(found) == {"long_function", "Big", "Big.m0", "Big.m1", "Big.m2", "Big.m3", "Big.m4"}
    assert found["long_function"].lines == MAX_FUNCTION_LINES + 1
    # the kernel (81 lines) is within its own, longer limit
    assert "kernel" not in found


def test_at_most_six_modules_lie_flat_in_the_package() -> None:
    flat = sorted(p.name for p in (ROOT / "daqctl").glob("*.py"))
    assert len(flat) <= MAX_FLAT_MODULES, flat


def test_no_reference_copy_ships_inside_the_runtime_package() -> None:
    assert not [p for p in (ROOT / "daqctl").rglob("reference") if p.is_dir()]


def _contract(name_start: str) -> dict[str, object]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    contracts: list[dict[str, object]] = config["tool"]["importlinter"]["contracts"]
    (contract,) = [c for c in contracts if str(c["name"]).startswith(name_start)]
    return contract


def _children(package: str) -> set[str]:
    base = ROOT / package
    modules = {p.stem for p in base.glob("*.py") if p.stem != "__init__"}
    packages = {p.name for p in base.iterdir() if (p / "__init__.py").is_file()}
    return modules | packages


@pytest.mark.parametrize(("package", "contract_name"), [("daqctl", "daqctl's packages"), ("api", "api's modules")])
def test_every_package_is_placed_in_an_exhaustive_layers_contract(package: str, contract_name: str) -> None:
    contract = _contract(contract_name)
    assert contract["type"] == "layers" and contract["exhaustive"] is True
    assert contract["containers"] == [package]
    layers = contract["layers"]
    assert isinstance(layers, list)
    placed = {name.strip() for layer in layers for name in str(layer).split("|")}
    assert placed == _children(package)


def _faces() -> list[str]:
    """Every package of daqctl whose ``__init__`` names a public face (``__all__``)."""
    out = []
    for init in sorted((ROOT / "daqctl").rglob("__init__.py")):
        if "__all__" in init.read_text(encoding="utf-8"):
            out.append(".".join(init.relative_to(ROOT).parent.parts))
    return out


@pytest.mark.parametrize("package", _faces())
def test_every_name_of_a_package_face_resolves_and_none_is_a_submodule(package: str) -> None:
    """A face loads its names on first use; a name that is also a submodule's would be the module
    once that submodule is imported (the import system sets the attribute), not what the face named."""
    import importlib

    face = importlib.import_module(package)
    submodules = {p.stem for p in (ROOT.joinpath(*package.split("."))).glob("*.py")}
    for name in face.__all__:
        assert name not in submodules, f"{package}.{name} is also a submodule"
        assert getattr(face, name) is not None
