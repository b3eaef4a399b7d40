"""The installed layout: one top-level package ``hybridcert``, its layer rules enforced by import-linter.

The repository keeps ``models/``, ``synthesis/``, ``certificates/`` and ``observer/`` at its top; ``pyproject.toml``
maps them to ``hybridcert.models`` and so on. These tests build the wheel, install it into a fresh virtual
environment outside the repository, and run the layer contracts on the tree the wheel unpacks to.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
SUBPACKAGES = ("models", "synthesis", "certificates", "observer")


def _run(*args, cwd, env=None, timeout=300):
    return subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, check=False)


def _source_copy(dest: Path) -> Path:
    """The working tree's files (tracked and new, not ignored) in ``dest``: a build leaves no ``build/`` here."""
    listed = _run("git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", cwd=REPO_ROOT)
    assert listed.returncode == 0, listed.stderr
    for name in filter(None, listed.stdout.split("\0")):
        src = REPO_ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def _build_wheel(out: Path, *extra: str):
    source = _source_copy(out / "source")
    # No build isolation: the build uses this environment's setuptools, so the test needs no network.
    return _run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", *extra, "-w", out, source,
                cwd=out)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    done = _build_wheel(out)
    assert done.returncode == 0, done.stdout + done.stderr
    (found,) = out.glob("hybridcert-*.whl")
    return found


@pytest.fixture(scope="module")
def unpacked(wheel, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("unpacked")
    with zipfile.ZipFile(wheel) as whl:
        whl.extractall(root)
    return root


@pytest.fixture(scope="module")
def fresh_venv(wheel, tmp_path_factory) -> Path:
    """A new venv with only the wheel installed; the third-party packages come from this environment."""
    venv = tmp_path_factory.mktemp("venv") / "fresh"
    done = _run(sys.executable, "-m", "venv", "--without-pip", venv, cwd=venv.parent)
    assert done.returncode == 0, done.stderr
    py = venv / "bin" / "python"
    site = Path(_run(py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))", cwd=venv).stdout.strip())
    # Plain path lines: the dependencies are importable, this environment's editable hook is not processed.
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    done = _run(sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", wheel, cwd=venv)
    assert done.returncode == 0, done.stdout + done.stderr
    return venv


def test_wheel_holds_one_top_level_package(wheel):
    with zipfile.ZipFile(wheel) as whl:
        names = whl.namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"hybridcert"}
    for sub in SUBPACKAGES:
        assert f"hybridcert/{sub}/__init__.py" in names
    # the data files travel with their packages
    assert "hybridcert/models/params/ev_powertrain.yaml" in names
    assert "hybridcert/synthesis/default_spec.yaml" in names
    assert "hybridcert/certificates/report/templates/report.html.j2" in names
    assert "hybridcert/certificates/report/templates/report.md.j2" in names


def test_build_prints_no_setuptools_warning(tmp_path):
    done = _build_wheel(tmp_path, "-v")
    assert done.returncode == 0, done.stderr
    text = done.stdout + done.stderr
    # setuptools warns with classes (SetuptoolsDeprecationWarning, BuildBackendWarning); 'warning:' is distutils'
    assert re.findall(r".*[A-Z]\w*Warning\b.*", text) == []


def test_installed_wheel_imports_its_own_packages_not_the_working_directorys(fresh_venv, tmp_path):
    py = fresh_venv / "bin" / "python"
    # A user's folder named like one of ours, in the working directory, must not shadow the toolkit's own.
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "__init__.py").write_text("raise ImportError('the user models package')\n")
    (tmp_path / "models" / "parameters.py").write_text("raise ImportError('the user parameters module')\n")
    code = ("import hybridcert.models, hybridcert.observer\n"
            "from hybridcert.models.parameters import load_params\n"
            "print(hybridcert.models.__file__)\n"
            "print(load_params().driveline.gear_ratio)\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = _run(py, "-c", code, cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr
    where, ratio = done.stdout.split()
    assert str(fresh_venv) in where and str(REPO_ROOT) not in where
    assert float(ratio) == pytest.approx(7.881)
    # Without a folder of that name, the generic name is not importable: only ``hybridcert`` is installed.
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    for generic in SUBPACKAGES:
        done = _run(py, "-c", f"import {generic}", cwd=elsewhere, env=env)
        assert done.returncode != 0 and "ModuleNotFoundError" in done.stderr, generic


def test_installed_console_script_synthesizes_and_checks(fresh_venv, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    script = fresh_venv / "bin" / "hybridcert"
    done = _run(script, "synthesize", "-o", tmp_path / "gains.yaml", cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    done = _run(script, "check", tmp_path / "gains.yaml", cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "hold" in done.stdout


# ---------------------------------------------------------------------------------------------------------------
# layer contracts (import-linter, configured in pyproject.toml)


def _lint_imports(tree: Path):
    env = {**os.environ, "PYTHONPATH": str(tree)}
    lint = Path(sys.executable).with_name("lint-imports")
    return _run(lint, "--no-cache", REPO_ROOT / "pyproject.toml", cwd=tree, env=env)


def test_layer_contracts_hold(unpacked):
    done = _lint_imports(unpacked)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "4 kept, 0 broken" in done.stdout


def test_the_certificates_mathematics_loads_no_heavy_package(tmp_path):
    """Importing bounds, records, check and closed_form loads neither matplotlib nor a solver nor pydantic."""
    heavy = ("matplotlib", "casadi", "cvxpy", "pydantic")
    code = ("import sys\n"
            "import hybridcert.certificates.bounds, hybridcert.certificates.records\n"
            "import hybridcert.certificates.check, hybridcert.certificates.closed_form\n"
            f"print(' '.join(m for m in {heavy!r} if m in sys.modules))\n")
    done = _run(sys.executable, "-c", code, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == []


@pytest.mark.parametrize(("module", "line", "contract"), [
    ("observer/runtime.py", "import casadi", "the runtime observer depends on no design-time package"),
    ("observer/gains.py", "from hybridcert.models import parameters", "the runtime observer depends on no"),
    ("models/plant.py", "from hybridcert.synthesis import spec", "synthesis above certificates above models"),
    ("certificates/verification/metrics.py", "from hybridcert.synthesis import lmi",
     "synthesis above certificates above models"),
    ("base.py", "from hybridcert.observer import logs", "the base layer imports nothing of ours"),
    ("certificates/records.py", "from hybridcert.certificates.report import figures",
     "the certificates' mathematics import numpy and scipy only"),
])
def test_a_wrong_import_breaks_a_contract(unpacked, tmp_path, module, line, contract):
    tree = tmp_path / "tree"
    subprocess.run(["cp", "-r", str(unpacked), str(tree)], check=True)
    target = tree / "hybridcert" / module
    target.write_text(target.read_text() + f"\n{line}  # deliberately wrong\n")
    done = _lint_imports(tree)
    assert done.returncode != 0
    assert "1 broken" in done.stdout and contract in done.stdout, done.stdout
