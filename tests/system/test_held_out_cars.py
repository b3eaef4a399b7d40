"""Held-out check: three cars unlike the bundled one (examples/cars/) through synthesize --params (the derived
spec, no --spec), check, and verify tip-out and sine with noise (seed 0). Targets: no certificate violated, every
check holds, T_hs max error <= 3 % of peak. Where a car misses a target today, the test pins it as a strict xfail
with the measured figure, so that a fix shows."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

CARS = Path(__file__).resolve().parents[2] / "examples" / "cars"
TARGET_PERCENT = 3.0
MISSES = {  # (car, scenario): the measured figure it misses the target by (docs/own-powertrain.md)
    ("heavy_suv_stiff_shafts", "sine"): "3.97 %: the first, slow lash crossing is identified 15.8 ms late",
    ("van_undamped_single_shaft", "tip-out"): "8.83 %: no Kalman design certifies (rebound stays, D = 8 ms)",
    ("van_undamped_single_shaft", "sine"): "14.2 %: the least-gain fallback's T_hs^ is noisy",
}


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hybridcert", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def gain_files(tmp_path_factory):
    out = {}
    for car in sorted(CARS.glob("*.yaml")):
        gains = tmp_path_factory.mktemp(car.stem) / "gains.yaml"
        res = _run("synthesize", "--params", str(car), "-o", str(gains))
        assert res.returncode == 0, res.stderr
        assert "spec derived from" in res.stdout
        check = _run("check", str(gains))
        assert check.returncode == 0, check.stdout[-2000:]
        assert re.search(r"(\d+) of \1 hold", check.stdout)
        out[car.stem] = gains
    return out


@pytest.mark.slow
@pytest.mark.parametrize("car", ["city_car_large_lash", "heavy_suv_stiff_shafts", "van_undamped_single_shaft"])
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
