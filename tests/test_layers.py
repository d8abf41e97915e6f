"""The layers: only dsreplay.cli imports typer; nothing is installed outside the dsreplay
namespace."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def imported(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_only_the_cli_imports_typer() -> None:
    lib = [p for p in (ROOT / "dsreplay").rglob("*.py") if "cli" not in p.relative_to(
        ROOT / "dsreplay").parts]
    assert lib and not [p for p in lib if "typer" in imported(p)]
    assert "typer" in imported(ROOT / "dsreplay" / "cli" / "main.py")


def test_the_package_installs_only_the_dsreplay_namespace() -> None:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert meta["tool"]["setuptools"]["packages"]["find"]["include"] == ["dsreplay*"]
    assert meta["project"]["scripts"]["dsreplay"].startswith("dsreplay.")
    assert not (ROOT / "cli").exists()
