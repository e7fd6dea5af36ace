"""Start this directory's long in-process runs as soon as the session is collected (see
:class:`tests.scenarios.scenario_helpers.Background`)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from tests.scenarios.scenario_helpers import BACKGROUND

HERE = Path(__file__).parent
_TMP: list[Path] = []


def pytest_collection_finish(session) -> None:
    if session.config.option.collectonly:
        return
    modules: dict[object, list] = {}
    for item in session.items:
        module = getattr(item, "module", None)
        if Path(item.path).parent == HERE and hasattr(module, "background_jobs"):
            modules.setdefault(module, []).append(item)
    for module, items in sorted(modules.items(), key=lambda m: m[0].__name__):  # the suite's order
        tmp = Path(tempfile.mkdtemp(prefix=f"palanquin-{module.__name__.rsplit('.', 1)[-1]}-"))
        _TMP.append(tmp)
        BACKGROUND.submit(module.background_jobs(items, tmp))


def pytest_sessionfinish(session, exitstatus) -> None:
    BACKGROUND.shutdown()
    for tmp in _TMP:
        shutil.rmtree(tmp, ignore_errors=True)
