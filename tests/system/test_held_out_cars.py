"""Held-out check: three cars unlike the bundled one (examples/cars/) through synthesize --params (the derived
spec, no --spec), check, and verify tip-out and sine with noise (seed 0). Targets: no certificate violated, every
check holds, T_hs max error <= 3 % of peak. Where a car misses a target today, the test pins it as a strict xfail
with the measured figure, so that a fix shows: a check that fails (CHECK_MISSES, one test per car) or an error
above the target (MISSES, one test per car and scenario)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

CARS = Path(__file__).resolve().parents[2] / "examples" / "cars"
CAR_NAMES = ["city_car_large_lash", "heavy_suv_stiff_shafts", "van_undamped_single_shaft"]
TARGET_PERCENT = 3.0
MISSES = {  # (car, scenario): the measured figure it misses the target by (docs/own-powertrain.md)
    ("heavy_suv_stiff_shafts", "sine"): "3.97 %: the largest error, 22 ms after the entry into negative contact",
    ("van_undamped_single_shaft", "tip-out"): "9.15 %: no Kalman design certifies (rebound stays, D = 8 ms)",
    ("van_undamped_single_shaft", "sine"): "14.2 %: the least-gain fallback's T_hs^ is noisy",
}
CHECK_MISSES: dict[str, tuple[str, str, str]] = {}
"""car: (the one check that fails, the reason its note and synthesize's warning give, the figure); none today (the
van's error band, once refused by the uniform margin before its invariance check, is certified with the shaped
one)."""


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hybridcert", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def synthesized(tmp_path_factory):
    """Per car: the gain file synthesize --params wrote, and what synthesize printed on stderr (its warnings)."""
    out = {}
    for car in sorted(CARS.glob("*.yaml")):
        gains = tmp_path_factory.mktemp(car.stem) / "gains.yaml"
        res = _run("synthesize", "--params", str(car), "-o", str(gains))
        assert res.returncode == 0, res.stderr
        assert "spec derived from" in res.stdout
        out[car.stem] = (gains, res.stderr)
    return out


@pytest.fixture(scope="module")
def gain_files(synthesized):
    return {car: gains for car, (gains, _) in synthesized.items()}


@pytest.mark.slow
@pytest.mark.parametrize("car", CAR_NAMES)
def test_held_out_check(synthesized, car):
    gains, warnings = synthesized[car]
    res = _run("check", str(gains))
    counts = re.search(r"(\d+) of (\d+) hold", res.stdout)
    assert counts is not None, res.stdout[-2000:] + res.stderr
    failed = re.findall(r"^FAILED (\S+): (.*)$", res.stdout, re.MULTILINE)
    if car in CHECK_MISSES:
        check_id, reason, figure = CHECK_MISSES[car]
        if res.returncode == 0:
            pytest.fail(f"check now holds ({counts.group(0)}): remove it from CHECK_MISSES")
        assert res.returncode == 1 and [f[0] for f in failed] == [check_id], res.stdout[-2000:]
        assert reason in failed[0][1], failed[0][1]
        assert f"warning: error band (discrete): not certified for this gain file: {reason}" in warnings, warnings
        pytest.xfail(figure)
    assert res.returncode == 0 and counts.group(1) == counts.group(2), res.stdout[-2000:]
    assert not failed and "warning: error band" not in warnings, warnings


@pytest.mark.slow
@pytest.mark.parametrize("car", CAR_NAMES)
@pytest.mark.parametrize("scenario", ["tip-out", "sine"])
def test_held_out_car(gain_files, tmp_path, car, scenario):
    res = _run("verify", str(gain_files[car]), "--scenario", scenario, "--noise", "--seed", "0",
               "--out", str(tmp_path / "v"))
    assert res.returncode == 0, res.stdout[-3000:]
    counts = re.search(r"(\d+) hold, (\d+) violated, (\d+) with an assumption not met, (\d+) not judged", res.stdout)
    assert counts is not None and int(counts.group(2)) == 0
    error = float(re.search(r"T_hs max error [\d.]+ N m = ([\d.]+) % of peak", res.stdout).group(1))
    if (car, scenario) in MISSES:
        if error <= TARGET_PERCENT:
            pytest.fail(f"now meets the target ({error} %): remove it from MISSES")
        pytest.xfail(MISSES[(car, scenario)])
    assert error <= TARGET_PERCENT
