"""``slamkit compare``: a variant changes only what it names, the statistics decide only what the samples support,
the report and tables hold every run, a comparison resumes, bad input is one line, and Ray runs give the local
executor's results."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from slamkit.cli import main
from slamkit.tools.statistics import friedman, pairwise, samples_needed, summarize

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def two_recordings(tmp_path_factory):
    from slamkit.testing import make_tum_folder

    root = tmp_path_factory.mktemp("recs")
    a = make_tum_folder(root / "room_a", ["source.n_frames=6"])
    b = make_tum_folder(root / "room_b", ["source.n_frames=6", "source.seed=3"])
    return [a, b]


def _rows(out: Path) -> list[dict]:
    return json.loads((out / "results.json").read_text())


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("slamkit: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.slow
def test_compare_writes_every_output_and_resumes(two_recordings, tmp_path, capsys):
    out = tmp_path / "cmp"
    args = ["compare", *map(str, two_recordings), "--vary", "registration.type=gicp,point_to_plane", "-j", "2", "-q",
            "-o", str(out)]
    assert main(args) == 0
    said = capsys.readouterr().out  # the ranking, on the terminal as in the report
    assert "1. registration.type=" in said and "2. registration.type=" in said and "over 2 sample(s)" in said
    rows = _rows(out)
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    assert all(r["ate_cm"] < 2.0 and r["icp_median_ms"] > 0 and r["peak_rss_mb"] > 50 for r in rows)
    assert all(len(r["proc_ms"]) == r["frames"] and r["config"]["registration"]["type"] in r["variant"] for r in rows)
    assert (out / "results.csv").read_text().count("\n") == 5
    page = (out / "report.html").read_text()
    assert "<table>" in page and page.count("data:image/png;base64,") == 5 and "http" not in page.split("<body>")[1][:2000]
    assert sorted(p.name for p in (out / "plots").glob("*.png")) == [
        "ate.png", "room_a_trajectories.png", "room_b_trajectories.png", "runtime_vs_accuracy.png", "stages.png"]
    # interrupt-and-resume: drop one finished row; a rerun runs only that one
    lines = (out / "results.jsonl").read_text().splitlines()
    (out / "results.jsonl").write_text("\n".join(lines[:3]) + "\n")
    capsys.readouterr()
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "resuming: 3 runs done" in text and "[1/1]" in text and "[2/" not in text
    assert len(_rows(out)) == 4
    # another config into the same folder: nothing of the old one is resumed, or reported as the new one's
    other = tmp_path / "other.yaml"
    other.write_text("features:\n  max_features: 400\n")
    assert main([*args, "--config", str(other)]) == 0
    text = capsys.readouterr().out
    assert "4 run(s)" in text and "made with another config" in text and "resuming" not in text
    rows = _rows(out)
    assert len(rows) == 4 and all(r["config"]["features"]["max_features"] == 400 for r in rows)
    logged = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(logged) == 4 and all(r["config"]["features"]["max_features"] == 400 for r in logged)


def test_a_variant_changes_only_what_it_names(two_recordings, tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("registration:\n  voxel_m: 0.05\n")
    out = tmp_path / "cmp"
    assert main(["compare", str(two_recordings[0]), "--config", str(base), "--vary", "registration.type=gicp,irls",
                 "-q", "-o", str(out)]) == 0
    rows = _rows(out)
    assert {r["config"]["registration"]["type"]: r["config"]["registration"]["voxel_m"] for r in rows} == {
        "gicp": 0.05, "irls": 0.05}
    assert all(r["config"]["registration"]["pixel_stride"] == 4 for r in rows)  # the defaults' sampling, kept
    page = (out / "report.html").read_text()
    assert "registration.type: &#x27;gicp&#x27; \u2192 &#x27;irls&#x27;</td>" in page  # the only difference


def test_a_key_of_another_plugin_is_an_error_before_anything_runs(two_recordings, tmp_path, capsys):
    base = tmp_path / "base.yaml"
    base.write_text("registration:\n  type: gicp\n  method: GICP\n")
    out = tmp_path / "cmp"
    assert main(["compare", str(two_recordings[0]), "--config", str(base), "--vary", "registration.type=gicp,irls",
                 "-o", str(out)]) == 2
    line = _one_line_error(capsys)
    assert "variant 'registration.type=irls'" in line and "registration.method does not apply to registration 'irls'" in line
    assert not (out / "results.jsonl").exists()


def test_compare_rejects_unknown_variant_key_before_running(two_recordings, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", str(two_recordings[0]), "--vary", "registration.kernal=huber", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "variant 'registration.kernal=huber'" in err and "unknown key" in err and "max_iterations" in err
    assert not (out / "results.jsonl").exists()


def test_a_failing_recording_is_a_row_and_the_rest_goes_on(two_recordings, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(two_recordings[0], broken)
    for p in sorted((broken / "rgb").iterdir())[3:]:
        p.write_bytes(b"garbage")
    out = tmp_path / "cmp"
    # (by default the unreadable frames would only be lost: source.on_error=stop makes the run fail on them)
    assert main(["compare", str(broken), str(two_recordings[1]), "--vary", "source.on_error=stop", "-q", "-o", str(out)]) == 0
    rows = {r["recording"]: r for r in _rows(out)}
    assert rows["broken"]["status"] == "failed" and "frame 3" in rows["broken"]["error"]
    assert rows["room_b"]["status"] == "ok"
    assert "Failed runs" in (out / "report.html").read_text()


def test_recordings_of_one_name_in_two_places_are_kept_apart(two_recordings, tmp_path):
    a, b = tmp_path / "a" / "room", tmp_path / "b" / "room"
    shutil.copytree(two_recordings[0], a)
    shutil.copytree(two_recordings[1], b)
    out = tmp_path / "cmp"
    assert main(["compare", str(a), str(b), "-q", "-o", str(out)]) == 0
    rows = _rows(out)
    assert sorted(r["recording"] for r in rows) == ["a/room", "b/room"] and len({r["run_dir"] for r in rows}) == 2
    assert rows[0]["ate_cm"] != rows[1]["ate_cm"]


@pytest.mark.parametrize("args, says", [
    (["--jobs", "0"], "--jobs 0: at least one job"), (["--repeat", "0"], "--repeat 0: at least one run"),
    (["--starts", "-1"], "frame indices from 0"), (["--ship"], "--address and --ship are for --executor ray"),
])
def test_nonsense_options_are_one_line_errors(two_recordings, tmp_path, capsys, args, says):
    assert main(["compare", str(two_recordings[0]), "-o", str(tmp_path / "cmp"), *args]) == 2
    assert says in _one_line_error(capsys)


@pytest.mark.slow
def test_a_results_log_cut_short_is_run_again_and_a_damaged_one_is_an_error(two_recordings, tmp_path, capsys):
    out = tmp_path / "cmp"
    args = ["compare", str(two_recordings[0]), "--vary", "registration.type=gicp,point_to_plane", "-q", "-o", str(out)]
    assert main(args) == 0
    log = out / "results.jsonl"
    lines = log.read_text().splitlines()
    log.write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])  # killed while writing the last row
    capsys.readouterr()
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "its last line was cut short" in text and "[1/1]" in text and len(_rows(out)) == 2
    log.write_text("{not json\n" + log.read_text())
    assert main(args) == 2
    assert "results.jsonl: line 1 is damaged" in _one_line_error(capsys)


def _row(variant: str, rec: str, start: int, ate: float, ms: float = 10.0) -> dict:
    return {"variant": variant, "recording": rec, "recording_path": rec, "start": start, "repeat": 0, "status": "ok",
            "ate_cm": ate, "proc_ms": [ms, ms * 2], "lost": 0}


def test_the_paired_test_decides_only_what_the_samples_support():
    samples = [("r1", s) for s in range(4)] + [("r2", s) for s in range(4)]
    rows = [_row("a", r, s, 1.0 + 0.1 * i) for i, (r, s) in enumerate(samples)]
    rows += [_row("b", r, s, 1.5 + 0.1 * i, 30.0) for i, (r, s) in enumerate(samples)]  # worse on every sample
    rows += [_row("c", r, s, 1.0 + 0.1 * i + (0.01 if i % 2 else -0.01)) for i, (r, s) in enumerate(samples)]
    ranked = summarize(rows, ["a", "b", "c"])
    assert [s.variant for s in ranked][-1] == "b" and ranked[0].ate["mean"] == pytest.approx(1.35)
    assert ranked[0].proc_ms["p50"] == pytest.approx(15.0)
    tests = {(t.a, t.b): t for t in pairwise(rows, ["a", "b", "c"])}
    assert tests[("a", "b")].verdict.startswith("a is better") and tests[("a", "b")].n == 8
    assert "a lower on 8 of 8 samples" in tests[("a", "b")].verdict
    assert tests[("a", "b")].p_holm == pytest.approx(3 * 2 / 2 ** 8)  # exact p of 8 of 8 one way, Holm over 3
    assert tests[("a", "c")].verdict.startswith("no significant difference")
    few = pairwise([r for r in rows if r["start"] < 2 and r["recording"] == "r1"], ["a", "b"])
    assert few[0].verdict.startswith("too few samples to tell (a lower on 2 of 2 samples; n=2 gives p >= 0.5")
    assert samples_needed(1, 0.05) == 6 and samples_needed(28, 0.05) == 11  # 8 variants: 28 pairs
    n, _, p = friedman(rows, ["a", "b", "c"])
    assert n == 8 and p < 0.01  # b is worse on every sample


def test_the_thesis_study_is_the_thesis_config_with_its_icp_varied(tmp_path):
    from slamkit.session.session import Session
    from slamkit.tools.compare import base_config_file, load_study

    study = load_study(ROOT / "configs" / "studies" / "thesis.yaml")
    base = base_config_file(study, tmp_path)
    irls = next(v for v in study.variants if v.name == "irls")
    sample = ROOT / "recordings" / "sample_room"
    as_study = Session.open(sample, config=base, overrides=list(irls.overrides)).config.to_dict()
    assert as_study == Session.open(sample, config=ROOT / "configs" / "thesis.yaml").config.to_dict()
    for v in study.variants:  # every variant resolves, and differs from the base only in its ICP
        cfg = Session.open(sample, config=base, overrides=list(v.overrides)).config.to_dict()
        assert {k: cfg[k] for k in cfg if k != "registration"} == {k: as_study[k] for k in cfg if k != "registration"}
    assert study.reference and study.reference["best"] == "irls" and len(study.reference["among"]) == 4


def test_plugins_lists_what_a_run_uses(capsys):
    assert main(["plugins", "--kind", "registration", "--json"]) == 0
    irls = next(d for d in json.loads(capsys.readouterr().out) if d["name"] == "irls")
    voxel = irls["config"]["voxel_m"]
    defaults = yaml.safe_load((ROOT / "slamkit" / "contract" / "defaults.yaml").read_text())["registration"]
    assert voxel["value"] == defaults["voxel_m"] and voxel["default"] == 0.02
    assert main(["plugins", "--kind", "registration"]) == 0
    text = capsys.readouterr().out
    assert f"voxel_m: float = {defaults['voxel_m']}  (class default 0.02)" in text
    assert "so the sampling on" in text  # whole descriptions


@pytest.mark.slow
def test_ray_gives_the_local_executors_results(two_recordings, tmp_path, capsys):
    pytest.importorskip("ray")
    args = [*map(str, two_recordings), "--vary", "registration.type=gicp,point_to_plane", "-j", "2", "-q"]
    assert main(["compare", *args, "-o", str(tmp_path / "local")]) == 0
    assert "listens on every network interface" not in capsys.readouterr().err
    assert main(["compare", *args, "--executor", "ray", "--ship", "-o", str(tmp_path / "ray")]) == 0
    assert "warning: the Ray started for this comparison listens on every network interface" in capsys.readouterr().err
    local, ray = ({(r["recording"], r["variant"]): r for r in _rows(tmp_path / d)} for d in ("local", "ray"))
    assert local.keys() == ray.keys() and all(local[k]["ate_cm"] == ray[k]["ate_cm"] for k in local)
    for r in ray.values():  # each run's files came back into its run folder here
        assert (Path(r["run_dir"]) / "trajectory.txt").read_text() == (
            Path(local[(r["recording"], r["variant"])]["run_dir"]) / "trajectory.txt").read_text()


def test_the_report_draws_the_ground_truth_of_the_span_that_was_run():
    from slamkit.tools.report import in_span

    t_gt = np.arange(0.0, 10.0, 0.01)  # 10 s of ground truth; the runs cover 3.0-6.5 s
    inside = in_span(t_gt, [np.arange(3.0, 6.0, 0.033), np.arange(3.5, 6.5, 0.033)])
    assert t_gt[inside].min() >= 2.95 and t_gt[inside].max() <= 6.55
    assert inside.sum() == pytest.approx((6.5 - 3.0 + 0.1) / 0.01, abs=3)
    assert not in_span(t_gt, []).any()


def test_the_reference_verdict_does_not_outrun_its_samples():
    from slamkit.tools.statistics import PairTest, VariantSummary, reference_lines

    ranked = [VariantSummary("icp", 3, 0, {"mean": 1.0}), VariantSummary("irls", 3, 0, {"mean": 1.2})]
    ref = {"title": "The thesis", "says": "IRLS wins.", "best": "irls"}
    unsure = PairTest("icp", "irls", 3, -0.2, 0.25, 0.25, "too few samples to tell (icp lower on 3 of 3 samples)")
    line = reference_lines(ref, ranked, [unsure])[-1]
    assert "can neither confirm nor contradict it" in line and "does not agree" not in line
    sure = PairTest("icp", "irls", 9, -0.2, 0.004, 0.004, "icp is better (p=0.004 after Holm; icp lower on 9 of 9 samples)")
    assert "does not agree, significantly" in reference_lines(ref, ranked, [sure])[-1]


def _dies_on_b(task):
    """A run whose worker is killed (as out of memory would) for variant b; the others give a row."""
    import os
    import signal
    import time

    if task.variant == "b":
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.3)  # (so that b's death finds others running)
    return {**task.row(), "ate_cm": 1.0}


def test_a_dead_worker_fails_only_its_own_run(tmp_path):
    from slamkit.tools.executors import LocalExecutor, Task

    tasks = [Task("rec", "rec", 0, v, (), 0, str(tmp_path / v)) for v in "abcde"]
    rows = list(LocalExecutor(2, run=_dies_on_b).run(tasks))
    assert sorted(r["variant"] for r in rows) == list("abcde")
    assert {r["variant"]: r["status"] for r in rows} == {"a": "ok", "b": "failed", "c": "ok", "d": "ok", "e": "ok"}
    assert "died again when the run was run alone" in next(r["error"] for r in rows if r["variant"] == "b")
