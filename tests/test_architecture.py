"""The house rules that keep the code readable: one direction of imports (import-linter's contracts in
pyproject.toml), no god module, a trainer that fits on a screen or two."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_hold():
    """``lint-imports`` against ``[tool.importlinter]``: envs never imports marl_trl; marl_trl's layers point down."""
    code = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
    out = subprocess.run([sys.executable, "-c", code, "--no-cache"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


def test_no_module_of_marl_trl_passes_400_lines():
    long = {str(p.relative_to(ROOT)): n for p in (ROOT / "marl_trl").rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 400}
    assert not long, f"split these by concept: {long}"


def test_train_reads_on_a_screen_or_two():
    tree = ast.parse((ROOT / "marl_trl" / "trainer" / "training.py").read_text())
    train = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "train")
    body = train.body[1:] if isinstance(train.body[0], ast.Expr) else train.body  # without the docstring
    lines = body[-1].end_lineno - body[0].lineno + 1
    assert lines <= 100, f"train() has {lines} lines of code; move a step into a named helper"
