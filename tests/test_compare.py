"""codesign compare: every pair runs or is listed with the reason it does not apply."""

import csv
import json

from codesign.cli import main


def test_compare_lists_every_pair_with_results_or_reasons(tmp_path, capsys):
    code = main(["compare", "stochastic_lqr", "--solvers", "lqr,galerkin", "--out", str(tmp_path)])
    assert code == 0
    rows = {(r["solver"], r["strategy"]): r for r in json.loads((tmp_path / "comparison.json").read_text())["rows"]}
    assert len(rows) == 4
    for strategy in ("nested", "simultaneous"):
        lqr = rows[("lqr", strategy)]
        assert lqr["status"] == "success" and abs(lqr["rho"][0] - 0.97324755131957) < 1e-7
        assert lqr["V_rel_diff"] < 1e-10  # against the exact V
        lo, hi = lqr["J_sim_ci95"]
        assert lo <= 2.76549088673297 <= hi
        # degree 8 in five dimensions: applicable since the integrals are exact;
        # V is quadratic, in the basis, so the optimum is the closed-form one
        gal = rows[("galerkin", strategy)]
        assert gal["status"] == "success" and abs(gal["rho"][0] - 0.97324755131957) < 1e-7
    with open(tmp_path / "comparison.csv") as fh:
        table = list(csv.reader(fh))
    assert len(table) == 5 and table[0][:3] == ["solver", "strategy", "status"]
    md = (tmp_path / "comparison.md").read_text()
    assert md.count("\n| ") == 5
    assert (tmp_path / "comparison.png").stat().st_size > 10_000
    assert (tmp_path / "lqr-nested" / "result.json").is_file()


def test_compare_rejects_unknown_names(tmp_path, capsys):
    assert main(["compare", "planar", "--solvers", "lqr,magic", "--out", str(tmp_path)]) == 2
    assert "magic" in capsys.readouterr().err
