"""The package installs as ``uas_sep_env`` (with ``uas_sep_env.wrappers`` and
``uas_sep_env.baselines``) in editable and wheel installs, never as top-level
``wrappers`` / ``baselines``."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import uas_sep_env

ROOT = Path(__file__).resolve().parents[1]
PROBE = (
    "import importlib.util, uas_sep_env, uas_sep_env.wrappers, uas_sep_env.baselines, gymnasium\n"
    "assert importlib.util.find_spec('wrappers') is None, 'top-level wrappers installed'\n"
    "assert importlib.util.find_spec('baselines') is None, 'top-level baselines installed'\n"
    "from uas_sep_env.scenario import default_scenario\n"
    "assert default_scenario().n_flights == 65\n"
    "env = gymnasium.make('UASSep-v0'); env.reset(seed=0)\n"
    "print(uas_sep_env.__file__)\n"
)


def test_current_install_imports_package_names() -> None:
    out = subprocess.run([sys.executable, "-c", PROBE], cwd="/", capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).parent == Path(uas_sep_env.__file__).parent


@pytest.mark.skipif(not (ROOT / "pyproject.toml").exists(), reason="needs the source tree")
def test_wheel_install(tmp_path: Path) -> None:
    wheels = tmp_path / "wheels"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(wheels), str(ROOT)], capture_output=True, text=True)
    if build.returncode != 0 and "No module named" in build.stderr:
        pytest.skip(f"cannot build without isolation here: {build.stderr[-200:]}")
    assert build.returncode == 0, build.stderr
    wheel = next(wheels.glob("uas_sep_env-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "uas_sep_env/py.typed" in names
    assert "uas_sep_env/scenarios/default.toml" in names
    assert not any(n.startswith(("wrappers/", "baselines/")) for n in names)
    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        capture_output=True, text=True)
    assert install.returncode == 0, install.stderr
    # -S skips site-packages' .pth files, so this interpreter has no editable finder; the
    # dependencies' site-packages directories are appended by hand after the wheel's copy.
    deps = [p for p in sys.path if p.endswith("site-packages")]
    setup = f"import sys; sys.path.insert(0, {str(target)!r}); sys.path.extend({deps!r})\n"
    out = subprocess.run([sys.executable, "-S", "-c", setup + PROBE], cwd="/",
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith(str(target))
