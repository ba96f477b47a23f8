"""The audit on the published archives reports their known duplicates and the Dset-2.0 leakage (data README)."""

from __future__ import annotations

import json
import subprocess
import sys

from tinydrive.data.audit import audit


def test_audit_reports_the_dset20_duplicates_and_leakage(published):
    out = subprocess.run([sys.executable, "-m", "tinydrive.cli", "data", "audit", str(published / "Dset-2.0.tar.gz"),
                          str(published / "Dset-1.5.tar.gz"), str(published / "Dset-1.0.tar.gz"), "--json"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    d20, d15, d10 = report["datasets"]
    assert d20["splits"]["training"]["total"] == 7000 and d20["splits"]["test"]["total"] == 2567
    assert {"split": "training", "rows": 994, "groups": 225} in d20["duplicates_within"]
    assert {"a": "training", "b": "test", "rows": 1129, "unique_rows": 1065} in d20["duplicates_across"]
    for other in (d15, d10):
        (across,) = other["duplicates_across"]
        assert across["rows"] == 0  # Dset-1.5 and Dset-1.0 have no train/test overlap
    assert d10["splits"]["test"]["states"]["Crossing"] == 325
    assert report["bad_files"] == [] and report["ok"] is True


def test_audit_finds_the_leak_of_the_imitation_sets_into_dset20_test(published):
    report = audit([published / "Dset-2.0+I3.tar.gz", published / "Dset-2.0.tar.gz"])
    leaks = {(o["a"], o["b"]): o for o in report.across_datasets}
    leak = leaks[("Dset-2.0+I3/training", "Dset-2.0/test")]
    assert leak["rows"] == 1129 and leak["unique_rows"] == 1065  # README: 1065 identical rows
    assert report.datasets[0].splits["training"]["folder"] == "traning"
    assert report.datasets[0].splits["training"]["total"] == 13934
