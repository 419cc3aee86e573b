import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def pytest_report_header(config):
    return f"xface repository: {ROOT}"


@pytest.fixture(scope="session")
def xface_eval() -> str:
    """The `xface-eval` binary, to compare `xface.evaluate` with (XFACE_EVAL, else the
    workspace's debug or release build). Missing: skipped, or a failure when
    XFACE_EXTERNAL=require (CI)."""
    candidates = [os.environ.get("XFACE_EVAL")]
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    candidates += [str(target / p / "xface-eval") for p in ("debug", "release")]
    candidates.append(shutil.which("xface-eval"))
    for c in candidates:
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return c
    if os.environ.get("XFACE_EXTERNAL") == "require":
        pytest.fail("xface-eval not found (cargo build -p xface-lab --bin xface-eval)")
    pytest.skip("xface-eval not built")


def need(module: str):
    """Imports an optional test dependency: skipped when missing, a failure when
    XFACE_EXTERNAL=require (CI installs them)."""
    if os.environ.get("XFACE_EXTERNAL") == "require":
        import importlib

        return importlib.import_module(module)
    return pytest.importorskip(module)
