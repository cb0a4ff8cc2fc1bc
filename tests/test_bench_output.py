"""`make bench` writes to out/ and touches the tracked docs only with --update-docs; its report
states the load it measured. No real benchmark runs here: a one-record case stands in (only
`bench pbd` runs, on a 4 x 4 cloth and a 10-particle rope, to check its record's arithmetic)."""
import pytest

import particlesim.benchmarks as B
from particlesim.benchmarks import suite
from particlesim.benchmarks.common import Recorder
from particlesim.benchmarks.report import load_sentence


def test_default_output_is_out_not_docs():
    docs = B.docs_dir()
    assert docs is not None and (docs / "accuracy.md").exists()     # tests run from a checkout
    out = B.output_dir()
    assert out == docs.parent / "out" / "bench"
    assert B.output_dir(update_docs=True) == docs
    assert B.output_dir("elsewhere").name == "elsewhere"
    with pytest.raises(ValueError, match="--update-docs"):
        B.output_dir(docs)                  # the tracked docs only with the explicit flag
    with pytest.raises(ValueError, match="not both"):
        B.output_dir("x", update_docs=True)


def test_a_run_writes_only_where_it_is_told(tmp_path, monkeypatch, capsys):
    docs = B.docs_dir()
    before = {p: p.read_bytes() for p in [docs / "accuracy.md", *(docs / "data").glob("*")]}

    def case_fake(out, quick=False):
        rec = Recorder("fake", out)
        rec.add("method", {"dt": 0.1}, 0.5, "a stand-in error", 1e-3, 1e-3, 1, 10, 2)
        return rec

    monkeypatch.setattr(suite, "CASES", {"fake": case_fake})
    monkeypatch.setattr(B, "default_out", lambda: tmp_path / "out" / "bench")
    assert B.main(["--only", "fake"]) == 0
    out = tmp_path / "out" / "bench"
    assert (out / "data" / "fake.jsonl").exists() and (out / "data" / "meta.json").exists()
    report = (out / "accuracy.md").read_text()
    assert "load: one-minute load average" in report and "core(s) available" in report
    assert "other jobs (other engineers' test runs) shared" not in report
    assert {p: p.read_bytes() for p in before} == before
    with pytest.raises(SystemExit):
        B.main(["--only", "fake", "--out", str(docs)])
    assert "--update-docs" in capsys.readouterr().err


def test_load_sentence_states_what_was_measured():
    meta = {"loadavg_before": [0.4, 0, 0], "loadavg_after": [0.9, 0, 0], "case_load": {"a": 1.1},
            "cores_available": 2, "threads": 1}
    s = load_sentence(meta)
    assert "0.40 before" in s and "0.90 after" in s and "highest 1.10" in s and "2 core(s)" in s
    assert "idle" in s
    busy = dict(meta, case_load={"a": 5.6})
    assert "exceeded the cores by up to 3.6" in load_sentence(busy)
    assert load_sentence({}) == "load: not recorded"


def test_bench_pbd_counts_particles_bonds_and_iterations():
    """`particlesim bench pbd`: the record's rates are its counts over its best wall time (a 4 x 4
    cloth: 24 structural, 18 shear and 16 bending bonds; a 10-particle rope: 9 links)."""
    from particlesim.bench import bench_pbd, format_pbd
    cloth = bench_pbd(n=16, steps=2, repeats=1, iterations=3, warmup=1)
    assert cloth["shape"] == [4, 4] and cloth["n"] == 16 and cloth["bonds"] == 24 + 18 + 16
    assert cloth["particle_steps_per_s"] == pytest.approx(16 * 2 / cloth["wall_s_min"])
    assert cloth["bond_projections_per_s"] == pytest.approx(58 * 3 * 2 / cloth["wall_s_min"])
    assert cloth["strain_max_after"] < 0.5     # the sheet is still whole after its steps
    line = format_pbd(cloth)
    assert "cloth 4 x 4 (16 particles, 58 bonds) iterations=3" in line and "bond projections/s" in line
    rope = bench_pbd(n=10, steps=2, body="rope", repeats=1, iterations=3, warmup=1)
    assert rope["n"] == 10 and rope["bonds"] == 9 and rope["shape"] == [10]
    with pytest.raises(ValueError, match="cloth' or 'rope"):
        bench_pbd(n=10, body="sheet")
