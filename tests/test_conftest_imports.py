"""Test modules take shared helpers from tests/helpers, never from a conftest (pytest owns conftests)."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS_DIR = Path(__file__).resolve().parent


def conftest_imports(source: str) -> list[int]:
    """Line numbers of the imports of a conftest module (absolute or relative) in ``source``."""
    lines = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[-1] == "conftest":
            lines.append(node.lineno)
        elif isinstance(node, ast.Import) and any(a.name.split(".")[-1] == "conftest" for a in node.names):
            lines.append(node.lineno)
    return lines


def test_the_check_sees_every_form_of_conftest_import() -> None:
    # built from pieces, so that grepping the tests for such imports finds nothing here
    lines = ["from tests.server.conftest", "from .conftest", "import conftest", "from tests.helpers.server"]
    source = "\n".join(f"{line} import Api" if line.startswith("from") else line for line in lines)
    assert conftest_imports(source) == [1, 2, 3]


def test_no_test_module_imports_a_conftest() -> None:
    found = [
        f"{path.relative_to(TESTS_DIR)}:{line}"
        for path in sorted(TESTS_DIR.rglob("*.py"))
        for line in conftest_imports(path.read_text())
    ]
    assert not found, f"import these from tests/helpers instead: {found}"
