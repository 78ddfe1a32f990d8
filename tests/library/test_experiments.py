"""Each experiment runs end to end in a reduced configuration and writes its outputs."""

import json

from robustlqr.experiments import adp, table1, table2


def test_table2_reduced_run_writes_json_table_and_plots(tmp_path, capsys):
    table2.main(["--seeds", "2", "--iterations", "3", "--out", str(tmp_path)])
    record = json.loads((tmp_path / "table2.json").read_text())
    assert record["seeds"] == 2 and len(record["runs"]) == 2
    run = record["runs"][0]
    for scenario in ("S1", "S2"):
        for layer in ("finite_horizon", "lmi", "robust"):
            assert "validation_cost" in run[scenario][layer], run[scenario][layer]
    assert len(run["S2"]["robust"]["history"]) == 3 and run["S1"]["lmi"]["history"] == []
    markdown = (tmp_path / "table2.md").read_text()
    assert markdown.count("| S1 |") == 4 and markdown.count("| S2 |") == 4
    for name in ("table2_S1_losses.png", "table2_S2_losses.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table1_prints_and_writes_every_row(capsys, tmp_path):
    table1.main(
        [
            "--repeats",
            "1",
            "--skip-defaults",
            "--sizes",
            "4x2",
            "--fit-iterations",
            "2",
            "--out",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr().out
    for row in ("dare_lqr", "lmi_lqr", "robust_lqr", "finite_horizon_lqr T=100", "lmi_lqr / dare_lqr"):
        assert f"| {row} |" in out
    for row in (
        "kkt, cold",
        "kkt, warm-started",
        "sdp",
        "one problem, n = 4, m = 2",
        "robust fit, 2 iterations",
    ):
        assert row in out
    record = json.loads((tmp_path / "table1.json").read_text())
    assert record["seconds"]["dare_lqr"]["forward_backward"] > 0
    assert (tmp_path / "table1.md").read_text().strip() in out
    assert (tmp_path / "table1.png").read_bytes()[:4] == b"\x89PNG"


def test_table2_report_rebuilds_the_table_from_json(tmp_path):
    table2.main(["--seeds", "1", "--iterations", "2", "--out", str(tmp_path)])
    assert table2.report(tmp_path) == (tmp_path / "table2.md").read_text().strip()


def test_adp_reduced_run_writes_json_table_and_plot(tmp_path):
    options = ["--seeds", "2", "--iterations", "2", "--every", "1", "--horizon", "3", "--batch", "4"]
    adp.main([*options, "--evaluation-runs", "8", "--out", str(tmp_path)])
    record = json.loads((tmp_path / "adp_T3.json").read_text())
    assert set(record["results"]) == set(adp.POLICIES)
    for runs in record["results"].values():
        assert len(runs) == 2 and len(runs[0]["curve"]) in (1, 2, 3)
    assert (tmp_path / "adp_T3.md").read_text().count("|") > 30
    assert (tmp_path / "adp_T3_cost.png").read_bytes()[:4] == b"\x89PNG"


def test_systems_reduced_run_writes_json_and_table(tmp_path, capsys):
    from robustlqr.experiments import systems

    systems.main(
        ["--systems", "double integrator", "--layers", "dare", "--iterations", "3", "--out", str(tmp_path)]
    )
    rows = json.loads((tmp_path / "systems.json").read_text())["rows"]
    assert [row["variant"] for row in rows] == ["minimal", "trajectory loss", "RMSprop"]
    assert all(row["stable"] and row["cost_ratio"] < 1.1 for row in rows)
    # One summary row for the system, then one row per fit.
    assert (tmp_path / "systems.md").read_text().count("| double integrator |") == 1 + 3
    assert "3 fits" in capsys.readouterr().out


def test_low_data_reduced_run_judges_every_candidate_on_the_truth(tmp_path, capsys):
    from robustlqr.experiments import low_data

    low_data.main(
        [
            "--systems",
            "double integrator",
            "--counts",
            "4",
            "--seeds",
            "1",
            "--iterations",
            "3",
            "--out",
            str(tmp_path),
        ]
    )
    (row,) = json.loads((tmp_path / "low_data.json").read_text())["rows"]
    assert set(row["candidates"]) == {*low_data.CANDIDATES, "expert"}
    assert row["candidates"]["expert"]["cost_ratio"] == 1.0
    assert row["recommended"] in low_data.CANDIDATES and isinstance(row["recommended_within"], bool)
    for judged in row["candidates"].values():
        assert 0 <= judged["stable_0.1"] <= 1 and 0 <= judged["stable_0.2"] <= 1
    assert (tmp_path / "low_data.md").read_text().count("| double integrator | 4 |") == 1
    assert (tmp_path / "low_data_double_integrator.png").stat().st_size > 0
    assert "1 cases" in capsys.readouterr().out
