"""The package as users install it: a wheel and an sdist built from this checkout, the wheel
installed into a fresh venv, and the README's commands run from there (issue 16).

The fresh venv gets the wheel's files (``pip install --no-deps``); its third-party
dependencies (torch, gymnasium, ...) come from the test's own environment through a ``.pth``
line appended after the venv's own site-packages, so ``import uavrl`` finds the wheel's copy,
never the checkout (checked), and the test needs no download.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import urllib.request
import zipfile
from pathlib import Path

import pytest

import uavrl

ROOT = Path(__file__).resolve().parents[1]
THREE = ROOT / "src" / "uavrl" / "viewer" / "node_modules" / "three"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory) -> dict[str, Path]:
    """The sdist and the wheel, built from a copy of the checkout (the build writes into its
    source tree) without build isolation (no download)."""
    if not (THREE / "build" / "three.module.js").is_file():
        pytest.skip("three.js is not installed here: `make test` installs it before pytest")
    pytest.importorskip("build")
    tmp = tmp_path_factory.mktemp("package")
    source = tmp / "source"
    top_level = {
        ".git", ".venv", "runs", "build", "dist", ".hypothesis", ".pytest_cache", ".ruff_cache",
        "docs", "benchmarks", "tests",
    }  # fmt: skip

    def ignore(folder: str, names: list[str]) -> set[str]:
        skipped = {n for n in names if n == "__pycache__" or n.endswith(".egg-info")}
        return skipped | (top_level & set(names) if Path(folder) == ROOT else set())

    shutil.copytree(ROOT, source, ignore=ignore)
    out = tmp / "dist"
    subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(source)],
        check=True,
        capture_output=True,
        text=True,
    )
    (wheel,) = out.glob("uavrl-*.whl")
    (sdist,) = out.glob("uavrl-*.tar.gz")
    return {"wheel": wheel, "sdist": sdist, "tmp": tmp}


def test_the_wheel_carries_three_js_its_licence_and_the_shipped_policies(artefacts):
    names = set(zipfile.ZipFile(artefacts["wheel"]).namelist())
    for path in (
        "uavrl/viewer/node_modules/three/build/three.module.js",
        "uavrl/viewer/node_modules/three/build/three.core.js",
        "uavrl/viewer/node_modules/three/LICENSE",
        "uavrl/viewer/static/index.html",
        "uavrl/viewer/static/viewer.js",
        "uavrl/data/policies/ddpg-sensing/model.safetensors",
        "uavrl/data/policies/ddpg-sensing/config.json",
    ):
        assert path in names, path
    metadata = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(artefacts["wheel"]).read(metadata).decode()
    assert "License-Expression: MIT" in text  # SPDX, not the deprecated licence table
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)


def test_twine_check_passes_on_the_wheel_and_the_sdist(artefacts):
    pytest.importorskip("twine")
    result = subprocess.run(
        [sys.executable, "-m", "twine", "check", str(artefacts["wheel"]), str(artefacts["sdist"])],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.count("PASSED") == 2, result.stdout


@pytest.fixture(scope="module")
def installed(artefacts) -> Path:
    """A fresh venv holding the wheel; returns its bin folder."""
    venv = artefacts["tmp"] / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index",
         str(artefacts["wheel"])],
        check=True,
    )  # fmt: skip
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # a plain path line: appended to sys.path, its own .pth files (the checkout's editable
    # install among them) are not processed
    Path(site, "zz_uavrl_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv / "bin"


def _run(bin_dir: Path, *args: str, **kwargs) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "UAVRL_THREE_DIR")}
    return subprocess.run(
        [str(bin_dir / "uavrl"), *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=bin_dir.parent,
        **kwargs,
    )


def test_the_installed_wheel_is_imported_not_the_checkout(installed):
    result = subprocess.run(
        [str(installed / "python"), "-c", "import uavrl; print(uavrl.__file__)"],
        capture_output=True,
        text=True,
        cwd=installed.parent,
        check=True,
    )
    assert str(installed.parent) in result.stdout, result.stdout
    assert str(ROOT / "src") not in result.stdout


def test_version_and_an_evaluation_run_from_the_installed_wheel(installed):
    version = _run(installed, "--version")
    assert version.returncode == 0, version.stderr
    assert uavrl.__version__ in version.stdout
    result = _run(
        installed, "eval", "urban-pursuit", "--policy", "shipped:ddpg-sensing",
        "--rounds", "1", "--trials", "2", "--densities", "40", "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert "ddpg-sensing" in json.dumps(report)


def test_play_from_the_installed_wheel_serves_the_page_and_three_js(installed):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "UAVRL_THREE_DIR")}
    process = subprocess.Popen(
        [str(installed / "uavrl"), "play", "urban-pursuit", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=installed.parent,
    )
    try:
        url = None
        for line in process.stdout:  # waits on the server's own announcement
            match = re.search(r"uavrl viewer: (http://\S+)", line)
            if match:
                url = match.group(1)
                break
        assert url, "the viewer never announced its URL"
        base = url.split("?")[0].rsplit("/", 1)[0]
        with urllib.request.urlopen(url) as page:
            html = page.read().decode()
        assert page.status == 200 and "viewer.js" in html
        for name in ("three.module.js", "three.core.js"):
            with urllib.request.urlopen(f"{base}/vendor/three/{name}") as response:
                assert response.status == 200
                assert len(response.read()) > 100_000, name
    finally:
        process.terminate()
        process.wait()


def test_the_readme_commands_run_from_the_installed_wheel(installed, tmp_path):
    """The README's other commands, each cut to seconds: train, eval of IoT, bench, trim,
    export (and record, the viewer's file path). ``score`` and the landing evaluation load
    nothing the others do not (their trim tables and the autoland are code) and would add
    most of this test's time, so the suite leaves them to tests/eval."""
    commands = [
        ["train", "urban-pursuit", "--algo", "ddpg", "--steps", "256", "--num-envs", "4",
         "--set", "learning_starts=64", "--set", "batch_size=32", "--out", str(tmp_path / "run")],
        ["eval", "iot-collection", "--policy", "planner,shipped:lstm-hppo", "--layouts", "A",
         "--episodes", "1", "--json"],
        ["bench", "env", "--task", "urban-pursuit", "--num-envs", "64", "--seconds", "1",
         "--json"],
        ["trim", "--aircraft", "aerosonde", "--airspeed", "25", "--json"],
        ["export", "--policy", "shipped:ddpg-sensing", "--out", str(tmp_path / "a.onnx")],
        ["record", "urban-pursuit", "--policy", "baseline", "--episodes", "1",
         "--out", str(tmp_path / "a.uavrl.gz")],
    ]  # fmt: skip
    for command in commands:
        result = _run(installed, *command)
        assert result.returncode == 0, (command, result.stderr[-2000:])
        if "--json" in command:
            json.loads(result.stdout)
    assert (tmp_path / "run" / "checkpoint" / "config.json").is_file()
    assert (tmp_path / "a.onnx").stat().st_size > 10_000
