"""An optional dependency that is missing gives an error naming the extra that installs it, and
every extra named that way really lists the package (pyproject.toml)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from kopt_gym.errors import InvalidArgumentError
from kopt_gym.optional import require

REPO = Path(__file__).resolve().parents[1]


def test_require_imports_or_names_the_extra():
    assert require("json", needed_by="x", extra="dev").__name__ == "json"
    with pytest.raises(InvalidArgumentError, match=r"Thing needs nopkg_.*kopt-gym\[planner\]"):
        require("nopkg_kopt_gym_test.sub", needed_by="Thing", extra="planner")


def test_every_extra_named_lists_its_package():
    text = (REPO / "pyproject.toml").read_text()
    section = text.split("[project.optional-dependencies]")[1].split("\n[")[0]
    extras = {  # (tomllib is Python >= 3.11; the package supports 3.10)
        name: re.findall(r'"([^"]+)"', body)
        for name, body in re.findall(r"^(\w+) = \[(.*?)\]", section, re.S | re.M)
    }
    calls = []
    for path in (REPO / "kopt_gym").rglob("*.py"), (REPO / "baselines").rglob("*.py"):
        for file in path:
            text = file.read_text()
            calls += re.findall(r'require\(\s*"([\w.]+)".*?extra="(\w+)"', text, re.S)
    assert len(calls) >= 5  # ray, ompl.base, ompl.geometric, mink twice
    for module, extra in calls:
        packages = {re.split(r"[<>=\[ ]", spec)[0] for spec in extras[extra]}
        assert module.split(".")[0] in packages, (module, extra, packages)
