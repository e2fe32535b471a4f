"""bench.py prints numbers and asserts none; this only checks that it still runs."""
import bench


def test_bench_tiny_runs_and_reports_every_number(capsys):
    bench.main(["--tiny", "--repeats", "1"])
    out = capsys.readouterr().out
    for text in ("update pixels", "update state", "CEM action", "agent steps/s", "peak memory"):
        assert text in out
