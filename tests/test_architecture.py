"""The layering (pyproject.toml's import-linter contracts), checked on every test run: only dyngrasp.app imports
envs or policies, dyngrasp never imports pybullet, envs never imports torch, the RNGNet detector does not load
the training code, and no package has import cycles between its modules. grimp counts imports inside functions."""

import subprocess
import sys
from pathlib import Path

import grimp
import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]


def _contracts() -> list[dict]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]


def test_import_contracts_hold():
    lint = Path(sys.executable).with_name("lint-imports")
    res = subprocess.run([str(lint)], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
    assert "BROKEN" not in res.stdout


def test_root_contract_lists_every_module_but_the_root():
    """A new module under dyngrasp/ cannot slip past the composition-root contract."""
    contract = next(c for c in _contracts() if c["name"].startswith("only the composition root"))
    children = grimp.build_graph("dyngrasp").find_children("dyngrasp")
    assert set(contract["source_modules"]) == children - {"dyngrasp.app"}


def test_contracts_count_imports_inside_functions():
    """The contracts see lazy imports: dyngrasp.app.jobs imports envs and policies only inside functions."""
    g = grimp.build_graph("dyngrasp", "envs", "policies")
    assert g.direct_import_exists(importer="dyngrasp.app.jobs", imported="envs")
    assert g.direct_import_exists(importer="dyngrasp.app.jobs", imported="policies")
