import json

from tools.bench import Bench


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
    assert set(body) == {"machine", "versions", "results", "metrics"}
    assert set(body["results"]["demo/noop"]) >= {"median_ms", "p90_ms", "n"}
    assert body["results"]["demo/noop"]["n"] == 3
    assert body["metrics"] == {"demo/value": 3.5, "other/value": 1.0}
    assert "numpy" in body["versions"]
