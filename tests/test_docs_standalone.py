"""The docs stand on their own: docs/architecture.md names every module, and nothing cites outside the repository."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("estimator", "hardware", "server", "bench")


def _modules() -> list[str]:
    python = [
        p.relative_to(ROOT).as_posix()
        for package in PACKAGES
        for p in (ROOT / package).rglob("*.py")
        if p.name != "__init__.py" and "__pycache__" not in p.parts
    ]
    scripts = [p.relative_to(ROOT).as_posix() for p in (ROOT / "webui" / "js").rglob("*.js")]
    return sorted(python + scripts)


def test_architecture_names_every_module_and_no_module_that_is_gone() -> None:
    text = (ROOT / "docs" / "architecture.md").read_text()
    named = set(re.findall(r"^\| `([\w/.]+\.(?:py|js))` \|", text, flags=re.MULTILINE))
    modules = set(_modules())
    assert not modules - named, f"modules missing from docs/architecture.md: {sorted(modules - named)}"
    assert not named - modules, f"docs/architecture.md names modules that do not exist: {sorted(named - modules)}"


def test_no_reference_points_outside_the_repository() -> None:
    # Spelled in two parts so that this file does not match itself.
    spec_section, shared_folder = "SPEC " + "\u00a7", "../" + "shared/"
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    offenders = []
    for name in tracked:
        path = ROOT / name
        if path.suffix not in {".py", ".md", ".js", ".html", ".toml", ".css"} or not path.is_file():
            continue
        text = path.read_text(errors="replace")
        if spec_section in text or shared_folder in text:
            offenders.append(name)
    assert not offenders, f"references to documents outside the repository in: {offenders}"
