"""The console scripts' start (lsindy_torch.cli.collector_paused, lsindy_torch.cli.launch):
the libraries are imported with the garbage collector paused, the collector is as it was
afterwards, and only a process's own start freezes what it imported. Each case runs in a
fresh interpreter, so that this test process's collector is never touched."""
from __future__ import annotations

import importlib
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()


@pytest.mark.parametrize("freeze", [False, True])
@pytest.mark.parametrize("enabled", [True, False])
def test_the_collector_is_paused_in_the_block_and_as_it_was_after(freeze, enabled):
    got = _python(f"""
        import gc
        from lsindy_torch.cli import collector_paused
        if not {enabled}:
            gc.disable()
        kept = [[] for _ in range(1000)]  # tracked objects made before the block
        with collector_paused(freeze={freeze}):
            print(gc.isenabled())
        print(gc.isenabled(), gc.get_freeze_count() >= 1000)
    """)
    assert got == ["False", str(enabled), str(freeze)]


def test_the_collector_is_restored_when_the_block_raises():
    got = _python("""
        import gc
        from lsindy_torch.cli import collector_paused
        try:
            with collector_paused(freeze=False):
                raise ImportError("no such library")
        except ImportError:
            pass
        print(gc.isenabled(), gc.get_freeze_count())
    """)
    assert got == ["True", "0"]


@pytest.mark.parametrize("module", ["train", "rollout", "diagnose"])
def test_importing_an_entry_point_leaves_the_collector_alone(module):
    """A test or a user's program that imports an entry point's module: the collector on,
    nothing frozen (only the process's own start freezes)."""
    got = _python(f"""
        import gc
        import lsindy_torch.cli.{module}
        print(gc.isenabled(), gc.get_freeze_count())
    """)
    assert got == ["True", "0"]


def test_the_launcher_freezes_what_the_entry_point_imported():
    got = _python("""
        import gc
        from lsindy_torch.cli import launch
        seen = {}
        def fake_console():
            seen["state"] = (gc.isenabled(), gc.get_freeze_count() > 100_000)
        import lsindy_torch.cli.train as train
        train.console = fake_console  # the launcher runs the module's console
        launch.train()
        print(*seen["state"])
    """)
    assert got == ["True", "True"]


def test_every_console_script_is_a_launcher_of_its_entry_point():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    launched = {name: target for name, target in scripts.items()
                if target.startswith("lsindy_torch.cli.launch:")}
    assert set(launched) == {"lsindy-train", "lsindy-rollout", "lsindy-diagnose"}
    launch = importlib.import_module("lsindy_torch.cli.launch")
    for name, target in launched.items():
        func = target.split(":")[1]
        assert callable(getattr(launch, func)), name
        assert callable(importlib.import_module(f"lsindy_torch.cli.{func}").console), name
