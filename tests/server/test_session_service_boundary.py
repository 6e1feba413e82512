"""The typed boundary between the server and the loop: routers never import ``hardware``, the
server's vocabularies are the channel's, and the recorded state codes cover every loop state."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import cast, get_args

import pytest

from hardware.assistance_profile import PROFILES
from hardware.channel import LoopState, SourceName
from server import schemas
from server.recording import STATE_CODES
from server.sessions.audit import audit_text

SERVER_DIR = Path(__file__).resolve().parents[2] / "server"


def _imported_modules(path: Path) -> list[tuple[str, int, bool]]:
    """(module, line, inside a function) of every import in a file, function-local ones included."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    local: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            local.update(id(inner) for inner in ast.walk(node) if inner is not node)
    found: list[tuple[str, int, bool]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((alias.name, node.lineno, id(node) in local) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.module, node.lineno, id(node) in local))
    return found


def _is_hardware(module: str) -> bool:
    return module == "hardware" or module.startswith("hardware.")


@pytest.mark.parametrize("path", sorted((SERVER_DIR / "routers").glob("*.py")), ids=lambda p: p.name)
def test_no_router_imports_hardware(path: Path) -> None:
    offending = [
        f"{path.name}:{line} imports {module}" for module, line, _ in _imported_modules(path) if _is_hardware(module)
    ]
    assert not offending, offending


@pytest.mark.parametrize("name", ["supervisor.py", "leg_view.py", "routers/sessions.py", "sessions/service.py"])
def test_hardware_is_imported_at_the_top_not_inside_functions(name: str) -> None:
    local = [
        f"{name}:{line} {module}"
        for module, line, inside in _imported_modules(SERVER_DIR / name)
        if inside and _is_hardware(module)
    ]
    assert not local, local


def test_every_loop_state_has_its_recorded_code() -> None:
    assert set(STATE_CODES) == set(LoopState)
    # Recordings on disk depend on these numbers.
    assert {str(state): code for state, code in STATE_CODES.items()} == {
        "disarmed": 0,
        "armed": 1,
        "faulted": 2,
        "stopped": 3,
        "paused": 4,
    }
    # A StrEnum member is its string: plain words still look up (the cast only says it is on purpose).
    assert STATE_CODES[cast(LoopState, "armed")] == 1


def test_the_api_vocabularies_are_the_channels() -> None:
    assert schemas.SourceName is SourceName and schemas.LoopState is LoopState
    assert get_args(schemas.AssistanceProfile) == PROFILES
    body = schemas.SessionCreate.model_validate({"participant_id": 1, "source": "replay"})
    assert body.source is SourceName.REPLAY
    assert body.model_dump(mode="json")["source"] == "replay"
    with pytest.raises(ValueError):
        schemas.SessionCreate.model_validate({"participant_id": 1, "source": "teleport"})


def test_openapi_lists_the_source_and_state_words() -> None:
    session_out = schemas.SessionOut.model_json_schema(mode="serialization")
    defs = session_out["$defs"]
    assert defs["SourceName"]["enum"] == [s.value for s in SourceName]
    assert defs["LoopState"]["enum"] == [s.value for s in LoopState]


def test_audit_stores_a_state_as_its_bare_word() -> None:
    assert audit_text(LoopState.ARMED) == "armed" and type(audit_text(LoopState.ARMED)) is str
    assert audit_text({"source": SourceName.SIMULATED}) == '{"source": "simulated"}'
    assert audit_text(None) is None and audit_text(0.25) == "0.25"
