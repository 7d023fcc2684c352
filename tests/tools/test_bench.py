import json

from hullsplat.tools.bench import Bench


def test_bench_json_schema_and_merge(tmp_path):
    lines = []
    bench = Bench(quick=True, echo=lines.append)
    calls = []
    bench.measure("demo/noop", lambda: calls.append(1), repeats=5, warmup=2)
    bench.metric("demo/value", 3.5)
    assert len(calls) == 1 + 3  # quick: one warm-up, three timed repeats
    path = tmp_path / "b.json"
    bench.save(path)
    other = Bench(quick=True, echo=lines.append)
    other.metric("other/value", 1.0)
    other.save(path)
    body = json.loads(path.read_text())
    assert set(body) == {"machine", "versions", "machine_speed", "results", "metrics"}
    assert body["machine_speed"] == {}  # quick runs skip the speed probe
    assert set(body["results"]["demo/noop"]) >= {"median_ms", "p90_ms", "n"}
    assert body["results"]["demo/noop"]["n"] == 3
    assert body["metrics"] == {"demo/value": 3.5, "other/value": 1.0}
    assert "numpy" in body["versions"]


def test_speed_probe_is_recorded_per_stage_and_merged(tmp_path):
    lines = []
    bench = Bench(echo=lines.append)
    bench.measure("alpha/noop", lambda: None, repeats=2, warmup=0)
    bench.measure("alpha/other", lambda: None, repeats=2, warmup=0)
    path = tmp_path / "b.json"
    bench.save(path)
    later = Bench(echo=lines.append)
    later.measure("beta/noop", lambda: None, repeats=2, warmup=0)
    later.save(path)
    speed = json.loads(path.read_text())["machine_speed"]
    assert set(speed) == {"alpha", "beta"}  # one probe per stage, both runs kept
    for probe in speed.values():
        assert probe["python_loop_ns"] > 0 and probe["sgemm_gflops"] > 0
        assert probe["copy_gb_per_s"] > 0 and probe["time"].endswith("+00:00")
    assert sum(line.startswith("machine speed (") for line in lines) == 2
