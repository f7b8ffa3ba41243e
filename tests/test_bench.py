"""The benchmark suite's --quick variant runs and writes bench.json in the documented
format (it never asserts a time: machines are shared and noisy)."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FIELDS = {"name", "peer", "ours_s", "peer_s", "ratio", "ours_J", "peer_J"}


def test_bench_quick_writes_entries_with_the_documented_fields(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--quick", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    data = json.loads((tmp_path / "bench.json").read_text())
    assert {"cpu", "cores", "jax", "python"} <= set(data["machine"])
    names = [e["name"] for e in data["entries"]]
    assert any(n.startswith("ilqr_iteration") for n in names)
    assert any(n.startswith("range_sweep_batched") for n in names)
    for e in data["entries"]:
        assert FIELDS <= set(e), e["name"]
        assert e["ours_s"] > 0
        if e["peer_s"] is not None:
            assert e["ratio"] > 0
    assert "peer/ours" in r.stdout or "ratio" in r.stdout
