import os

from opencood_radar.bench.weather_reference import BENCH_CONDITIONS, bench_weather, format_bench
from opencood_radar.weather.report import make_report


def test_make_report_writes_figures_and_tables(tmp_path, capsys):
    res = make_report(str(tmp_path), n_points=4000, camera=True)
    for f in res["figures"]:
        assert os.path.getsize(f) > 5000 and open(f, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "Ulbrich-Atlas" in out and "strong_advection" in out and "kept beyond MOR" in out
    assert all(abs(r["ratio"] - 1) < 0.25 for r in res["rain"])
    curves = res["retention"]["curves"]
    assert curves["fog (strong_advection)"]["total_kept"] < curves["soft_rain"]["total_kept"]


def test_bench_weather_returns_rates():
    res = bench_weather(n_points=2000, repeats=1, reference_points=20)
    assert all(res[c] > 0 for c in BENCH_CONDITIONS) and res["speedup_heavy_rain"] > 0
    assert "points/s" in format_bench(res)
