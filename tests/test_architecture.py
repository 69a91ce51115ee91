"""The layout's rules (docs/architecture.md), checked on the source: who may import whom, and module size."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ("fdi_monitor.errors", "fdi_monitor.model", "fdi_monitor.fdi", "fdi_monitor.control")
#: what the pure core may import besides itself: numerics and the standard library's pure parts
CORE_THIRD_PARTY = {"numpy", "scipy", "numba", "control"}
CORE_FORBIDDEN_STDLIB = {"asyncio", "socket", "selectors", "subprocess", "threading", "multiprocessing", "time",
                         "os", "io", "tomllib", "signal"}
#: modules allowed over the size limit, and why
LONG_MODULES: dict[str, str] = {
    "fdi_monitor/mavlink/link.py": "one class with four socket kinds; most of it is docstrings of the robustness rules",
    "fdi_monitor/model/scenario.py": "the scenario file's schema, one concept",
}
MAX_LINES = 560


def _modules(top: str) -> list[tuple[str, Path]]:
    out = []
    for path in sorted((ROOT / top).rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out.append((".".join(parts), path))
    return out


def _imports(path: Path, module: str) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the package
                base = module.split(".")[: -node.level] if path.name != "__init__.py" else module.split(".")
                found.add(".".join([*base, node.module or ""]).rstrip("."))
            elif node.module:
                found.add(node.module)
    return found


def _in(name: str, packages: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in packages)


@pytest.mark.parametrize(("module", "path"), [m for m in _modules("fdi_monitor") if _in(m[0], CORE)],
                         ids=lambda v: str(v) if isinstance(v, str) else "")
def test_the_core_is_pure(module: str, path: Path) -> None:
    assert _impurities(module, path) == set(), f"{module} imports outside the pure core"


def _impurities(module: str, path: Path) -> set[str]:
    bad = set()
    for name in _imports(path, module):
        top = name.split(".")[0]
        if top == "fdi_monitor":
            if not _in(name, CORE):
                bad.add(name)
        elif top in CORE_FORBIDDEN_STDLIB or not (top in CORE_THIRD_PARTY or _stdlib(top) or top == "__future__"):
            bad.add(name)
    return bad


def test_the_purity_check_sees_an_impure_module() -> None:
    """The check itself: the file-reading edge is not pure, and it says so."""
    assert _impurities("fdi_monitor.config", ROOT / "fdi_monitor" / "config.py") >= {"tomllib", "os"}
    assert _impurities("fdi_monitor.live.service", ROOT / "fdi_monitor" / "live" / "service.py") >= {"asyncio"}


def _stdlib(top: str) -> bool:
    import sys

    return top in sys.stdlib_module_names


def test_the_model_depends_on_nothing_above_it_and_control_not_on_the_fdi() -> None:
    for module, path in _modules("fdi_monitor/model"):
        above = {n for n in _imports(path, module) if _in(n, ("fdi_monitor.fdi", "fdi_monitor.control"))}
        assert above == set(), f"{module} imports {sorted(above)}"
    for module, path in _modules("fdi_monitor/control"):
        fdi = {n for n in _imports(path, module) if _in(n, ("fdi_monitor.fdi",))}
        assert fdi == set(), f"{module} imports {sorted(fdi)}: the controllers take the FDI's output as numbers"


def test_the_simulator_imports_neither_the_command_line_nor_the_runs() -> None:
    for module, path in _modules("sim_bridge"):
        bad = {n for n in _imports(path, module)
               if _in(n, ("fdi_monitor.cli", "fdi_monitor.runs", "fdi_monitor.live"))}
        assert bad == set(), f"{module} imports {sorted(bad)}"


def test_benchmarks_use_no_private_names_of_the_product() -> None:
    for module, path in _modules("benchmarks"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(("fdi_monitor", "sim_bridge")):
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{module} imports private {private} from {node.module}"


def test_modules_stay_small_or_say_why() -> None:
    too_long = {}
    for top in ("fdi_monitor", "sim_bridge"):
        for _, path in _modules(top):
            rel = str(path.relative_to(ROOT))
            n = len(path.read_text().splitlines())
            if n > MAX_LINES and rel not in LONG_MODULES:
                too_long[rel] = n
    assert too_long == {}, f"modules over {MAX_LINES} lines without a reason in LONG_MODULES: {too_long}"
