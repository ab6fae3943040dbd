"""The README against the program: its example's printed figures, its install and test commands.

The golden test plans the README's example once and compares the summary the CLI prints with the
one the README shows, figure by figure, each within 1.5 units of the last digit the README prints
(integers exactly). Check values below 1e-3 are solver residuals, not figures: of those only the
verdict is compared. The timings and the plan id differ from run to run and are not compared.
The advice table the README lists for the same example is compared line by line the same way.
"""

from __future__ import annotations

import fnmatch
import re
import tomllib
from importlib import resources
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from schemas.plan import PlanRequest
from service.cli import DEFAULT_REQUEST, main
from service.examples import EXAMPLES_DIR

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
LOCK = (ROOT / "requirements.lock").read_text(encoding="utf-8")
BUNDLED = [
    "journey_150km.json",
    "journey_regional_60km.json",
    "line_100km_dry.json",
    "line_100km_wet.json",
    "short_line.json",
]

NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.(\d+))?(?:e([-+]\d+))?")
"""A printed number (not a digit inside a name such as relaxation_u2_b)."""
PLAN_ID = re.compile(r"\b[0-9a-f]{32}\b")
RESIDUAL = 1e-3
"""Check values below this are residuals of the solve, compared by verdict only."""
NOT_COMPARED = ("timings",)


def _block_after(marker: str) -> str:
    """The first fenced block of the README after the line that contains `marker`."""
    start = README.index(marker)
    match = re.compile(r"```[a-z]*\n(.*?)```", re.S).search(README, start)
    assert match, f"no fenced block after {marker!r}"
    return match.group(1)


def _tolerance(printed: re.Match[str]) -> float:
    """1.5 units of the printed number's last digit; 0 for an integer."""
    decimals, exponent = printed.group(1), printed.group(2)
    if decimals is None and exponent is None:
        return 0.0
    return 1.5 * 10.0 ** (int(exponent or 0) - len(decimals or ""))


def _assert_line_matches(shown: str, printed: str) -> None:
    shown, printed = PLAN_ID.sub("<id>", shown), PLAN_ID.sub("<id>", printed)

    def shape(line: str) -> str:
        return " ".join(NUMBER.sub("#", line).split())

    assert shape(printed) == shape(shown), f"{printed!r} vs {shown!r}"
    is_check = shown.startswith("  ")
    for k, (want, got) in enumerate(
        zip(NUMBER.finditer(shown), NUMBER.finditer(printed), strict=True)
    ):
        if is_check and k == 0 and abs(float(want.group())) < RESIDUAL:
            continue
        assert float(got.group()) == pytest.approx(float(want.group()), abs=_tolerance(want)), (
            f"{printed!r} vs the README's {shown!r}"
        )


@pytest.fixture(scope="module")
def readme_example() -> tuple[str, list[str]]:
    """The README's `eetc plan …` command and the summary lines it shows for it."""
    marker = re.search(r"`(eetc plan [^`]*)` prints", README)
    assert marker, "the README shows no `eetc plan …` output"
    return marker.group(1), _block_after(marker.group(0)).splitlines()


def test_readme_example_is_the_bundled_default(readme_example: tuple[str, list[str]]) -> None:
    command, _ = readme_example
    path = ROOT / command.split()[2]
    assert path.read_bytes() == DEFAULT_REQUEST.read_bytes()


def test_plan_prints_the_readme_figures(
    readme_example: tuple[str, list[str]],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _, shown = readme_example
    monkeypatch.chdir(tmp_path)  # the default request does not depend on the working directory
    assert main(["plan"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert [line[:20].strip() for line in printed] == [line[:20].strip() for line in shown]
    for want, got in zip(shown, printed, strict=True):
        if want[:20].strip() not in NOT_COMPARED:
            _assert_line_matches(want, got)


def test_bundled_examples_are_package_resources() -> None:
    root = resources.files("service.examples")
    found = sorted(p.name for p in root.iterdir() if p.name.endswith(".json"))
    assert found == BUNDLED
    assert Path(str(root)) == EXAMPLES_DIR
    assert DEFAULT_REQUEST == EXAMPLES_DIR / "line_100km_wet.json"
    for name in found:
        assert PlanRequest.model_validate_json((root / name).read_text(encoding="utf-8"))
    # What the wheel carries: the package data patterns take every bundled request.
    patterns = PYPROJECT["tool"]["setuptools"]["package-data"]["service.examples"]
    assert all(any(fnmatch.fnmatch(name, p) for p in patterns) for name in found)


def test_ci_runs_the_readme_test_command() -> None:
    command = _block_after("runs the whole test suite").strip()
    steps = command.split(" && ")
    ci = [
        line
        for line in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
        if line and not line.startswith("#")
    ]
    assert "set -euo pipefail" in ci
    positions = [ci.index(step) for step in steps]
    assert positions == sorted(positions), "CI runs the README's steps out of order"
    assert ci[-1] == steps[-1], "the tests are CI's last step"


def test_every_install_is_pinned_by_the_lock() -> None:
    for command in (_block_after("plans the bundled"), _block_after("runs the whole test suite")):
        assert "pip install -q -c requirements.lock -e " in command
    for installer in (ROOT / ".ci" / "run", ROOT / "Dockerfile"):
        pip = [s for s in installer.read_text().splitlines() if "pip install" in s]
        assert pip and all("-c requirements.lock" in s for s in pip), installer.name


def test_lock_pins_every_declared_requirement_within_its_range() -> None:
    pins = {
        m.group(1).lower().replace("_", "-"): m.group(2)
        for m in re.finditer(r"^([A-Za-z0-9._-]+)==(\S+)", LOCK, re.M)
    }
    project = PYPROJECT["project"]
    declared = [*project["dependencies"]]
    for extra in project["optional-dependencies"].values():
        declared += extra
    for text in declared:
        req = Requirement(text)
        name = req.name.lower().replace("_", "-")
        if name == project["name"]:
            continue
        assert name in pins, f"{name} is not in requirements.lock: regenerate it (README)"
        assert req.specifier.contains(pins[name]), f"{name}=={pins[name]} is not {req.specifier}"


def _seconds(clock: str) -> int:
    minutes, seconds = clock.split(":")
    return 60 * int(minutes) + int(seconds)


def test_plan_lists_the_readme_advice(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    shown = _block_after("--advice` lists them").splitlines()
    monkeypatch.chdir(tmp_path)
    assert main(["plan", "--advice"]) == 0
    printed = capsys.readouterr().out.splitlines()
    printed = printed[printed.index(shown[0]) :]
    assert len(printed) == len(shown)
    for want, got in zip(shown[1:], printed[1:], strict=True):
        w, g = want.split(), got.split()
        assert len(w) == len(g) and w[5] == g[5] and w[7] == g[7], (want, got)  # regime, why
        for k, tolerance in ((0, 0.015), (1, 0.015), (4, 0.15), (6, 1.0)):  # km, s, km/h
            assert float(g[k]) == pytest.approx(float(w[k]), abs=tolerance), (want, got)
        for k in (2, 3):  # the clock, rounded to the second
            assert abs(_seconds(g[k]) - _seconds(w[k])) <= 1, (want, got)
        if len(w) > 8:  # regen share (%)
            assert float(g[8]) == pytest.approx(float(w[8]), abs=1.5), (want, got)
